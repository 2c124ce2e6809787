"""Follow one ``--set`` value from the command line to the FMU: how often it is converted, how
often the run is resolved.

``python -m tests.parameter_path`` runs ``cosim run paper --set plant.m=1.2`` (0.05 s, its own
default log, in a temporary folder) and ``cosim check --set plant.m=1.2`` in this process and prints, per
command, the calls of the one conversion function (``cosim.core.wiring.coerce``) that saw the
value, by the function that made them, and the calls of the functions that resolve a run (and of ``FmuLibrary.load``, which reads an
FMU's variables, cached per file).
``tests/test_validate.py`` pins the counts (docs/design.md, "A parameter's path").
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
from collections import Counter
from pathlib import Path

#: What the value is on the command line, and as its FMI type (plant.m is a Real).
TEXT, TYPED = "1.2", 1.2

#: The functions that resolve a run (or a part of it): module, attribute.
RESOLUTIONS = (
    ("cosim.scenario.resolve", "resolve_run"),
    ("cosim.scenario.resolve", "resolve_system"),
    ("cosim.scenario.validate", "check_values"),
    ("cosim.scenario.validate", "typed_values"),
    ("cosim.analysis.stability", "design_from_system"),
)

#: Modules that hold ``coerce`` under their own name (``from cosim.core.wiring import coerce``).
_HOLDERS = (
    "cosim.core.wiring",
    "cosim.core.master",
    "cosim.core.events",
    "cosim.scenario.validate",
    "cosim.analysis.stability",
)


@contextlib.contextmanager
def counting():
    """Yield ``(conversions, resolutions)``, two Counters filled while the block runs.

    ``conversions`` counts the calls of ``coerce`` that saw the value, as ``(caller, "text")``
    for the command line's string and ``(caller, "typed")`` for the typed value.
    """
    import importlib

    from cosim.core import wiring

    conversions: Counter = Counter()
    resolutions: Counter = Counter()
    original = wiring.coerce

    def coerce(value, fmi_type, **kwargs):
        if value == TEXT or (isinstance(value, float) and value == TYPED):
            caller = sys._getframe(1)
            where = f"{caller.f_globals['__name__']}.{caller.f_code.co_name}"
            conversions[(where, "text" if isinstance(value, str) else "typed")] += 1
        return original(value, fmi_type, **kwargs)

    saved = []
    holders = [importlib.import_module(name) for name in _HOLDERS]  # each binds the original first
    for module in holders:
        if getattr(module, "coerce", None) is original:
            saved.append((module, "coerce", original))
            module.coerce = coerce
    for name, attr in RESOLUTIONS:
        module = importlib.import_module(name)
        fn = getattr(module, attr, None)
        if fn is None:  # a function an earlier version of the code does not have
            continue

        def counted(*args, _fn=fn, _key=attr, **kwargs):
            resolutions[_key] += 1
            return _fn(*args, **kwargs)

        saved.append((module, attr, fn))
        setattr(module, attr, counted)
    from cosim.core.fmu_library import FmuLibrary

    load = FmuLibrary.__dict__["load"]

    def counted_load(cls, path):
        resolutions["FmuLibrary.load"] += 1
        return load.__func__(cls, path)

    FmuLibrary.load = classmethod(counted_load)
    try:
        yield conversions, resolutions
    finally:
        FmuLibrary.load = load
        for module, attr, fn in reversed(saved):
            setattr(module, attr, fn)


def follow(argv: list[str]) -> tuple[int, Counter, Counter]:
    """Run the command line ``argv`` in this process; its exit code and the two counters."""
    from cosim.cli import run_cli

    with counting() as (conversions, resolutions):
        code = run_cli(argv)
    return code, conversions, resolutions


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        os.environ.setdefault("COSIM_FMU_DIR", str(Path(tmp) / "fmus"))
        os.chdir(tmp)  # the run's default log, logs/paper-<hash>.mcap, goes there
        commands = (
            ["run", "paper", "--set", f"plant.m={TEXT}", "--stop-time", "0.05", "--no-plot", "--json"],
            ["check", "--set", f"plant.m={TEXT}", "--json"],
        )
        for argv in commands:
            with open(os.devnull, "w") as quiet, contextlib.redirect_stdout(quiet):
                code, conversions, resolutions = follow(argv)
            print(f"cosim {' '.join(argv[:4])}: exit {code}")
            print(f"  conversions of plant.m: {sum(conversions.values())}")
            for (where, kind), n in sorted(conversions.items()):
                print(f"    {n} x {where} ({kind})")
            names = [k for _, k in RESOLUTIONS] + ["FmuLibrary.load"]
            print("  resolutions: " + ", ".join(f"{k} {resolutions[k]}" for k in names))
    return 0


if __name__ == "__main__":
    sys.exit(main())
