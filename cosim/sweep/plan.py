"""A sweep's plan: its runs, each a scenario with ``--set`` values, checked against the FMUs, and the FMU bundle."""

from __future__ import annotations

import hashlib
import itertools
import tempfile
import types
from dataclasses import dataclass, replace
from pathlib import Path

from cosim.scenario.load import Scenario, ScenarioError, load_scenario, with_overrides
from cosim.util.problems import with_article

from .results import RESULTS_FILE, TAIL_COLUMNS
from .spec import SweepError, SweepSpec


@dataclass(frozen=True)
class Run:
    """One co-simulation of a sweep.

    Parameters
    ----------
    index : int
        Position in the expanded spec.
    run_id : str
        ``<index>-<hash>``; the hash identifies the run's configuration (used by ``--resume``).
    values : dict
        Column of results.csv -> value, as in the spec (or as drawn).
    sets : tuple of str
        The ``--set NAME=VALUE`` strings of the run (fixed parameters first).
    scenario : Scenario
        The scenario with the overrides applied: what ``cosim run`` would run.
    """

    index: int
    run_id: str
    values: dict[str, object]
    sets: tuple[str, ...]
    scenario: Scenario

    @property
    def key(self) -> str:
        """The configuration hash part of :attr:`run_id`."""
        return self.run_id.partition("-")[2]


@dataclass(frozen=True)
class FmuBundle:
    """A system and its FMU files as bytes, to ship to workers (see the module docstring)."""

    digest: str
    ssd: bytes
    files: tuple[tuple[str, bytes], ...]


@dataclass(frozen=True)
class SweepPlan:
    """A validated, expanded sweep: what :func:`run_sweep` runs."""

    spec: SweepSpec
    scenario: Scenario
    runs: tuple[Run, ...]
    bundle: FmuBundle


def _set_text(value: object) -> str:
    """A coerced value as a ``--set`` string that converts back to exactly the same value."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def cell(value: object) -> str:
    """A value as written in results.csv (floats round-trip; booleans as in TOML)."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def _run_key(scenario: Scenario, system=None) -> str:
    """The hash of a run's typed configuration: parameters, event fields, stop time, rates.

    Not the system file's path: a sweep folder resumed from another checkout keeps its run ids.
    """
    from cosim.scenario.identity import configuration, digest

    return digest({**configuration(scenario, system), "scenario": scenario.name, "system": None}, length=10)


def _resolve_scenario(spec: SweepSpec) -> str:
    ref = spec.scenario
    path = Path(ref)
    if path.suffix.lower() in (".toml", ".ssd", ".ssp") and not path.is_absolute() and spec.base is not None:
        return str(spec.base / path)
    return ref


def make_bundle(system) -> FmuBundle:
    """Pack a :class:`~cosim.core.system.System` (its .ssd as the master reads it and its FMU files)."""
    from cosim.core.system import write_ssd

    names: dict[Path, str] = {}
    components = []
    for c in system.components:
        src = Path(c.source).resolve()
        if src not in names:
            name = src.name
            if name in names.values():
                name = f"{c.name}-{name}"
            names[src] = name
        components.append(replace(c, source=Path(names[src])))
    with tempfile.TemporaryDirectory(prefix="cosim-sweep-") as tmp:
        ssd = write_ssd(replace(system, components=components), Path(tmp) / "system.ssd", source_prefix="").read_bytes()
    files = tuple(sorted((name, src.read_bytes()) for src, name in names.items()))
    h = hashlib.sha256(ssd)
    for name, data in files:
        h.update(b"\0" + name.encode() + b"\0")
        h.update(hashlib.sha256(data).digest())
    return FmuBundle(h.hexdigest(), ssd, files)


def prepare(spec: SweepSpec, *, fmu_dir: str | Path | None = None) -> SweepPlan:
    """Check every name and value of ``spec`` against the FMUs and expand it into runs.

    Builds the project's FMUs when the scenario uses them (missing or stale ones only).

    Parameters
    ----------
    spec : SweepSpec
    fmu_dir : path, optional
        Where the project's FMUs are built (default ``build_fmu.default_out_dir()``).

    Returns
    -------
    SweepPlan

    Raises
    ------
    SweepError
        With every problem found: unknown scenario, instances, variables; variables that are not
        parameters; values of the wrong type; random ranges on non-numeric variables.
    build_fmu.BuildError
        If the FMUs cannot be built.
    """
    from cosim.core.system import SystemFileError
    from cosim.scenario.resolve import resolve_system

    try:
        base = load_scenario(_resolve_scenario(spec))
        base = with_overrides(base, stop_time=spec.stop_time)
    except ScenarioError as e:
        raise SweepError(spec.source, [f"scenario {spec.scenario!r}: {p}" for p in e.problems]) from None
    try:
        system = resolve_system(base, fmu_dir)
    except SystemFileError as e:
        raise SweepError(spec.source, [f"scenario {spec.scenario!r}: {p}" for p in e.problems]) from None
    names = _Names(base, system)
    if base.stop_time is None and system.stop_time is None:
        names.problems.append(f"no stop time: scenario {spec.scenario!r} has none; add stop_time to the sweep")
    if names.problems:
        raise SweepError(spec.source, names.problems)
    fixed_sets = []
    for name, value in spec.parameters.items():
        where = f"parameters.{name!r}"
        fixed_sets += names.sets(names.find([name], where), value, where)
    grid_texts = []  # per grid axis, per value: its --set strings
    for axis in spec.grid:
        where = f"grid.{axis.key!r}"
        found = names.find(axis.names, where)
        grid_texts.append([names.sets(found, value, where) for value in axis.values])
    random_types = [names.random_type(a) for a in spec.random]
    if names.problems:
        raise SweepError(spec.source, names.problems)
    draws = _draws(spec, random_types)
    runs = []
    for point in itertools.product(*(range(len(a.values)) for a in spec.grid)):
        for draw in draws:
            values = {a.key: a.values[i] for a, i in zip(spec.grid, point, strict=True)}
            sets = list(fixed_sets)
            for axis_texts, i in zip(grid_texts, point, strict=True):
                sets += axis_texts[i]
            for axis, value in zip(spec.random, draw, strict=True):
                values[axis.key] = value
                sets += [f"{n}={_set_text(value)}" for n in axis.names]
            scenario = with_overrides(base, sets=sets)
            index = len(runs)
            runs.append(Run(index, f"{index:04d}-{_run_key(scenario, system)}", values, tuple(sets), scenario))
    problems = _value_problems(spec, base, system, runs)
    if problems:
        raise SweepError(spec.source, problems)
    return SweepPlan(spec, base, tuple(runs), make_bundle(system))


class _Names:
    """The spec's keys looked up in the FMUs and its values converted; ``problems`` collects what is wrong."""

    def __init__(self, base: Scenario, system):
        from cosim.core.fmi import FmuError, FmuLibrary

        self.base, self.system = base, system
        self.problems: list[str] = []
        self.variables = {}
        for c in system.components:
            try:
                self.variables[c.name] = FmuLibrary.load(c.source).variables
            except FmuError as e:
                self.problems.append(f"component {c.name!r}: {e}")
            except Exception as e:  # fmpy raises plain exceptions for unreadable files
                self.problems.append(f"component {c.name!r}: cannot read FMU {c.source}: {e}")

    def lookup(self, name: str, where: str):
        """The variable (or event field) ``name`` sets, or None with the problem noted."""
        if name.startswith("events."):  # a field of the scenario's events (cosim.core.events.override)
            return self._event_field(name, where)
        instance, _, var = name.partition(".")
        if instance not in self.variables:
            self.problems.append(
                f"{where}: unknown instance {instance!r} in {name}; the system has {', '.join(self.system.names)}"
            )
            return None
        variables = self.variables[instance]
        v = variables.get(var)
        if v is None or v.causality not in ("parameter", "input"):
            settable = ", ".join(sorted(n for n, x in variables.items() if x.causality == "parameter"))
            what = (
                f"unknown variable {name}" if v is None else f"{name} is {with_article(v.causality)}, not a parameter"
            )
            self.problems.append(f"{where}: {what}; the parameters of {instance!r} are {settable}")
            return None
        return v

    def _event_field(self, name: str, where: str):
        from cosim.core.events import override

        _, problems_here = override(self.base.events, {name[len("events.") :]: 0.0})
        if problems_here:
            self.problems.extend(f"{where}: {p}" for p in problems_here)
            return None
        target = name.split(".", 3)[3] if name.split(".")[2] == "set" else None
        if target is None:
            return _EVENT_TIME
        return self.lookup(target, where)

    def find(self, names: list[str], where: str) -> list[tuple[str, object]]:
        """``(name, variable)`` of each of ``names`` that is found (the others noted as problems)."""
        return [(n, v) for n in names if (v := self.lookup(n, where)) is not None]

    def sets(self, found: list[tuple[str, object]], value: object, where: str) -> list[str]:
        """The ``--set`` strings that give every variable of ``found`` the value ``value``, converted."""
        from cosim.core.wiring import coerce

        texts = []
        for name, v in found:
            try:  # the type here; bounds, enumeration items and model rules: cosim.scenario.validate, all at once
                texts.append(f"{name}={_set_text(coerce(value, v.type))}")
            except ValueError as e:
                self.problems.append(f"{where}: {name} = {value!r}: {e} ({name} is {v.type})")
        return texts

    def random_type(self, axis) -> str | None:
        """The FMI type a random axis draws (Real or Integer), or None with the problem noted."""
        where = f"random.{axis.key!r}"
        types = {v.type for v in (self.lookup(n, where) for n in axis.names) if v is not None}
        if len(types) > 1:
            self.problems.append(f"{where}: tied parameters must have one type, not {', '.join(sorted(types))}")
        t = types.pop() if len(types) == 1 else None
        if t is not None and t not in ("Real", "Integer"):
            self.problems.append(f"{where}: a random draw needs a Real or Integer variable, not {t}")
        if t == "Integer" and not all(isinstance(b, int) for b in (axis.low, axis.high)):
            self.problems.append(f"{where}: the variables are Integer, so low and high must be integers")
        return t


def _draws(spec: SweepSpec, random_types: list[str | None]) -> list[list[object]]:
    """The seeded random draws (one empty draw without a random table), the same for every grid point."""
    if not spec.random:
        return [[]]
    import numpy as np

    rng = np.random.default_rng(spec.seed)
    draws = []
    for _ in range(spec.n_random):
        draw = []
        for axis, t in zip(spec.random, random_types, strict=True):
            if t == "Integer":
                draw.append(int(rng.integers(axis.low, axis.high, endpoint=True)))
            else:
                draw.append(float(rng.uniform(axis.low, axis.high)))
        draws.append(draw)
    return draws


def _value_problems(spec: SweepSpec, base: Scenario, system, runs) -> list[str]:
    """Every value a run would be refused for (:mod:`cosim.scenario.validate`), named by its spec key."""
    from cosim.scenario.validate import check_values, locate_print_problems

    origin = {n: f"parameters.{n!r}" for n in spec.parameters}
    for axis in spec.grid:
        origin.update({n: f"grid.{axis.key!r}" for n in axis.names})
    for axis in spec.random:
        origin.update({n: f"random.{axis.key!r}" for n in axis.names})
    seen: dict[str, None] = {}
    for run in runs:
        for p in check_values(system, run.scenario.parameters):
            if p.key in origin:
                seen[f"{origin[p.key]}: {p.text}"] = None
            else:  # a value of the scenario itself
                for m in locate_print_problems(base, system, [p]):
                    seen[f"scenario {spec.scenario!r}: {m}"] = None
    return list(seen)


def format_plan(plan: SweepPlan, out_dir: Path) -> str:
    """What ``cosim sweep --dry-run`` prints: the runs, the columns of results.csv, where they go."""
    spec = plan.spec
    stop = plan.scenario.stop_time
    lines = [
        f"sweep {spec.name}: {len(plan.runs)} runs of scenario {spec.scenario!r}"
        + (f", {stop:g} s each" if stop is not None else "")
        + "; every value checked, nothing run (--dry-run)",
        f"results: {out_dir / RESULTS_FILE}",
        "columns: run_id, "
        + ", ".join(spec.columns)
        + ", status, error, the summary metrics, "
        + ", ".join(TAIL_COLUMNS),
    ]
    if spec.parameters:
        lines.append("fixed: " + ", ".join(f"{k}={_set_text(v)}" for k, v in spec.parameters.items()))
    lines.append("runs:")
    for run in plan.runs:
        lines.append(f"  {run.run_id}  " + "  ".join(f"{k}={cell(v)}" for k, v in run.values.items()))
    return "\n".join(lines)


_EVENT_TIME = types.SimpleNamespace(type="Real", min=None, max=None, items=None)  # events.N.time, .ramp
