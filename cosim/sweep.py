"""Parameter sweeps on Dask: many co-simulations of one scenario, one row of results per run.

``cosim sweep SPEC.toml`` expands a sweep specification into runs, co-simulates them on Dask's
distributed scheduler (a local cluster of worker processes, or an existing cluster) and writes
``results.csv`` as the runs finish. ``cosim sweep-plot DIR`` draws the trade-off
(:mod:`cosim.sweep_plot`).

Command line
------------
::

    cosim sweep SPEC.toml [--out DIR] [--workers N] [--scheduler ADDRESS] [--logs]
                          [--resume] [--force] [--strict] [--fmu-dir DIR] [--dry-run]
    cosim sweep-plot DIR [--out FILE.png] [--color PARAM]

``--dry-run`` checks the spec and every run's values and prints the plan (the runs with their
values, the columns of results.csv) without starting Dask (:func:`format_plan`).

SPEC is a sweep file or a built-in sweep name (``mu_rho``, in ``cosim/sweeps/``); DIR defaults
to ``logs/<name>-sweep``. Without ``--scheduler`` a local cluster of ``N`` worker processes
(default: the number of cores), one thread each, bound to 127.0.0.1, is started and stopped;
with it, the runs go to an existing cluster. A progress bar shows runs done, failed and the time
left; the Dask dashboard's address is printed when there is one (bokeh installed). Exit codes:
0 the sweep ran (failed runs are rows of the table, not a failure of the sweep; ``--strict``
makes any failed run exit 1); 1 the sweep failed (no scheduler, workers without this project,
FMUs that do not build, or every run failed, counting the ok rows a ``--resume`` kept); 2 bad
input (every problem of the spec listed, also every value a run would be refused for:
:mod:`cosim.validate`); 3 Dask is not installed (the ``sweep`` extra, :mod:`cosim.extras`);
130 interrupted (the finished rows are kept; ``--resume`` continues).

Specification (TOML)
--------------------
::

    name = "mu_rho"                # optional, default: the file's stem (default output folder)
    description = "..."            # optional
    scenario = "paper"             # a built-in scenario name, or a scenario/.ssd/.ssp file
                                   # (relative to the spec's folder)
    stop_time = 20.0               # optional override [s]

    [parameters]                   # optional: fixed overrides for every run
    "attitude.gain_rule" = "paper"

    [grid]                         # every combination of these lists
    "posture.mu_x" = [1.0, 2.0, 5.0]
    "attitude.rho" = [0.1, 0.2]
    "posture.mu_y,posture.mu_z" = [1.0, 2.0]   # tied: one value sets both (one column)

    [random]                       # optional: n seeded draws, uniform in [low, high]
    n = 10
    seed = 1                       # default 0
    "plant.wind_speed" = [0.0, 5.0]

A key names one ``instance.variable``; setting ``posture.mu_x`` alone means that parameter alone.
A key listing several names separated by commas (*tied parameters*) sets all of them to the same
value; its column in ``results.csv`` is the key as written. Random draws are uniform in
``[low, high]``: real numbers for Real variables, integers (both ends included) for Integer
variables (seeds of a disturbance model, say); they come from
``numpy.random.default_rng(seed)``, draw by draw, key by key in the order written, so the same
spec always gives the same runs. With both tables, every grid point is combined with each of the
``n`` draws (the same draws for every grid point: grid points are compared under the same
disturbances); runs are numbered grid point by grid point, the last grid key varying fastest.

Every name and value is checked against the FMUs' model descriptions before anything is run,
and every problem is reported at once (:class:`SweepError`). Values are converted to each
variable's FMI type; a run is exactly ``cosim run SCENARIO --stop-time T --set NAME=VALUE ...``
with the fixed parameters and the run's values as ``--set`` strings (floats as ``repr``, which
round-trips exactly).

Results
-------
``DIR/results.csv`` (**contract**): one row per run, with ``run_id`` (index in the expanded spec
and a hash of everything that defines the run: the scenario's effective parameters, stop time,
coupling and step sizes), a column per varied parameter (named as in the spec), ``status``
(``ok`` or ``failed``), ``error`` (for a failed run: the FMU's own message, naming the
parameter), a column per summary metric (named as in the ``metrics`` of ``cosim run --json``),
then ``wall_s`` (the run's wall time), ``worker`` (host:pid) and, with ``--logs``, ``log``.
Rows are appended and flushed as runs finish, so an interrupted sweep keeps every finished run;
``--resume`` keeps the ``ok`` rows, drops the failed ones and runs everything else again. A
finished sweep rewrites the file in run order. ``DIR/sweep.json`` records the spec, the runs'
``--set`` strings and the FMUs' digest. With ``--logs`` each run's MCAP log is
``DIR/logs/<run_id>.mcap`` (failed runs too: finished, holding everything up to the failure).

How the FMUs reach the workers
------------------------------
The driver builds the FMUs once (:func:`build_fmu.build`) and packs the system it resolved (the
.ssd as the master reads it, and every FMU file, about 3 MB for the quadcopter) into an
:class:`FmuBundle`. The bundle is shipped **through Dask** (``Client.scatter(...,
broadcast=True)``: each worker receives it once, as data, and every run task depends on it), and
each worker writes it to a per-host cache folder keyed by the bundle's SHA-256
(``$TMPDIR/cosim-sweep-fmus-<uid>/<digest>/``, atomically), so that the worker processes of one
host share one copy and each process loads every FMU library once. No shared filesystem is
needed, workers never build FMUs, and a rebuilt FMU is a new bundle (never a stale cache). Before
the runs, one warm-up task per worker instantiates and initializes the system once (the
pythonfmu slaves import numpy, scipy and python-control in the worker's interpreter), so that the
first run of a worker costs what the others cost. With ``--logs`` on an existing cluster the
MCAP files come back to the driver as task results; on the local cluster the workers write them
into ``DIR/logs`` directly.

What the workers need
---------------------
This project installed (``pip install quadcopter-cosim``, the same version as the driver: the
master runs on the workers; this brings fmpy, pythonfmu 0.7, python-control, numpy and scipy,
which the pythonfmu FMUs import inside the worker's own interpreter), the same Dask and
distributed versions as the driver, and the same Python minor version, on a platform the FMU
binaries support (pythonfmu ships linux64 and win64). Start them with one thread each and one
process per core (``dask worker ADDRESS --nworkers N --nthreads 1``): pythonfmu FMUs share one
interpreter per process, so runs in one worker process are serialized anyway. The local cluster
also turns off the workers' statistical profiler (a few per cent per run); on a cluster of your
own, ``DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False`` does the same.

Worker processes that loaded pythonfmu's own binary (FMUs built without the project's FMI
library) can abort at interpreter exit ("corrupted double-linked list", PITFALLS pythonfmu 9); a
worker that ran such FMUs therefore leaves with ``os._exit`` once its interpreter starts to shut
down (an ``atexit`` hook), so the shutdown of a cluster prints nothing and never changes the
driver's exit code. With the project's library the workers exit normally.
"""

from __future__ import annotations

import argparse
import atexit
import csv
import hashlib
import io
import itertools
import json
import math
import os
import socket
import sys
import tempfile
import threading
import time
import types
from dataclasses import dataclass, field, replace
from pathlib import Path

from .scenario import Scenario, ScenarioError, load_scenario, with_overrides

BUILTIN_DIR = Path(__file__).resolve().parent / "sweeps"
SPEC_KEYS = ("name", "description", "scenario", "stop_time", "parameters", "grid", "random")
RESULTS_FILE = "results.csv"
MANIFEST_FILE = "sweep.json"
LOGS_DIR = "logs"
STATUS_OK = "ok"
STATUS_FAILED = "failed"
#: Columns after the metric columns of results.csv.
TAIL_COLUMNS = ("wall_s", "worker", "log")

EXIT_FAILED = 1
EXIT_USAGE = 2


class SweepError(ValueError):
    """A sweep specification or its output folder is invalid; ``problems`` lists every problem."""

    def __init__(self, source: str, problems: list[str]):
        self.source = source
        self.problems = problems
        super().__init__(f"{source}: " + "; ".join(problems))


class SweepRunError(RuntimeError):
    """The sweep could not be run: no scheduler, workers without this project, lost cluster."""


# -- specification ----------------------------------------------------------------------------


@dataclass(frozen=True)
class Axis:
    """One key of ``[grid]`` or ``[random]``.

    Parameters
    ----------
    key : str
        The key as written (the column of results.csv).
    names : tuple of str
        The ``instance.variable`` names it sets (several for tied parameters).
    values : tuple
        Grid values (empty for a random axis).
    low, high : float or int, optional
        Bounds of a random axis.
    """

    key: str
    names: tuple[str, ...]
    values: tuple = ()
    low: float | int | None = None
    high: float | int | None = None


@dataclass(frozen=True)
class SweepSpec:
    """A sweep specification whose structure is valid (names are checked by :func:`prepare`)."""

    name: str
    scenario: str
    description: str = ""
    stop_time: float | None = None
    parameters: dict[str, object] = field(default_factory=dict)
    grid: tuple[Axis, ...] = ()
    random: tuple[Axis, ...] = ()
    n_random: int = 0
    seed: int = 0
    base: Path | None = None
    source: str = "sweep"

    @property
    def columns(self) -> list[str]:
        """The varied-parameter columns of results.csv: grid keys, then random keys."""
        return [a.key for a in self.grid + self.random]

    @property
    def n_runs(self) -> int:
        """How many runs the spec expands to."""
        n = math.prod(len(a.values) for a in self.grid) if self.grid else 1
        return n * (self.n_random if self.random else 1)


def builtin_sweeps() -> list[str]:
    """Names of the built-in sweeps (``cosim/sweeps/*.toml``)."""
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.toml"))


def _is_scalar(v) -> bool:
    return isinstance(v, (bool, int, float, str)) and not (isinstance(v, float) and not math.isfinite(v))


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _flatten(table: dict, where: str, problems: list[str], *, skip: tuple[str, ...] = ()) -> list[tuple[str, object]]:
    """``(key, value)`` pairs of a table; unquoted dotted keys (TOML nested tables) are joined."""
    out = []
    for key, value in table.items():
        if key in skip:
            continue
        if isinstance(value, dict):
            for var, v in value.items():
                if isinstance(v, dict):
                    problems.append(f'{where}: {key}.{var} is nested too deeply; write "instance.variable"')
                else:
                    out.append((f"{key}.{var}", v))
        else:
            out.append((key, value))
    return out


def _split_key(key: str, where: str, problems: list[str]) -> tuple[str, ...] | None:
    names = tuple(part.strip() for part in key.split(","))
    bad = False
    for n in names:
        instance, dot, var = n.partition(".")
        if not dot or not instance or not var:
            problems.append(f"{where}: {n!r} in key {key!r} must be instance.variable, e.g. posture.mu_x")
            bad = True
    if len(set(names)) != len(names):
        problems.append(f"{where}: key {key!r} names a parameter twice")
        bad = True
    return None if bad else names


def spec_from_dict(
    data: dict, *, source: str = "sweep", base: Path | None = None, default_name: str = "sweep"
) -> SweepSpec:
    """Validate the structure of a parsed sweep table (module docstring); every problem at once.

    Parameters
    ----------
    data : dict
        The parsed TOML.
    source : str
        Where it came from (for messages).
    base : path, optional
        Folder that a relative ``scenario`` path is resolved against.
    default_name : str
        Name when the table has none.

    Raises
    ------
    SweepError
        With every structural problem (unknown keys, lists that are not lists, bad ranges, a
        parameter named twice, nothing to vary).
    """
    problems: list[str] = []
    for key in data:
        if key not in SPEC_KEYS:
            problems.append(f"unknown key {key!r}; allowed: {', '.join(SPEC_KEYS)}")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name or "/" in name or "\\" in name:
        problems.append(f"name = {name!r} must be a non-empty string without '/'")
    description = data.get("description", "")
    if not isinstance(description, str):
        problems.append("description must be a string")
    scenario = data.get("scenario")
    if not isinstance(scenario, str) or not scenario:
        problems.append('scenario must name a scenario: a built-in name ("paper") or a file')
    stop = data.get("stop_time")
    if stop is not None and (not _is_number(stop) or stop <= 0):
        problems.append(f"stop_time = {stop!r} must be a number of seconds > 0")

    seen: dict[str, str] = {}

    def claim(names: tuple[str, ...], where: str) -> None:
        for n in names:
            if n in seen:
                problems.append(f"{where}: {n} is already set by {seen[n]}")
            else:
                seen[n] = where

    fixed: dict[str, object] = {}
    params = data.get("parameters", {})
    if not isinstance(params, dict):
        problems.append('[parameters] must be a table of "instance.variable" = value')
    else:
        for key, value in _flatten(params, "parameters", problems):
            names = _split_key(key, "parameters", problems)
            if names is None:
                continue
            if not _is_scalar(value):
                problems.append(f"parameters.{key} = {value!r} must be a finite number, a boolean or a string")
                continue
            claim(names, f"parameters.{key!r}")
            for n in names:
                fixed[n] = value

    grid: list[Axis] = []
    table = data.get("grid", {})
    if not isinstance(table, dict):
        problems.append('[grid] must be a table of "instance.variable" = [values]')
    else:
        for key, values in _flatten(table, "grid", problems):
            names = _split_key(key, "grid", problems)
            if names is None:
                continue
            if not isinstance(values, list) or not values:
                problems.append(f"grid.{key!r} = {values!r} must be a non-empty list of values")
                continue
            bad = [v for v in values if not _is_scalar(v)]
            if bad:
                problems.append(f"grid.{key!r}: {bad[0]!r} is not a finite number, a boolean or a string")
                continue
            if len({json.dumps(v) for v in values}) != len(values):
                problems.append(f"grid.{key!r}: a value is listed twice (two identical runs)")
                continue
            claim(names, f"grid.{key!r}")
            grid.append(Axis(key, names, tuple(values)))

    random_axes: list[Axis] = []
    n_random, seed = 0, 0
    table = data.get("random")
    if table is not None and not isinstance(table, dict):
        problems.append('[random] must be a table with n, seed and "instance.variable" = [low, high]')
    elif table is not None:
        n_random = table.get("n")
        if isinstance(n_random, bool) or not isinstance(n_random, int) or n_random < 1:
            problems.append(f"random.n = {n_random!r} must be an integer >= 1 (the number of draws)")
            n_random = 0
        seed = table.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            problems.append(f"random.seed = {seed!r} must be an integer >= 0")
            seed = 0
        for key, bounds in _flatten(table, "random", problems, skip=("n", "seed")):
            names = _split_key(key, "random", problems)
            if names is None:
                continue
            if not (isinstance(bounds, list) and len(bounds) == 2 and all(_is_number(b) for b in bounds)):
                problems.append(f"random.{key!r} = {bounds!r} must be [low, high], two finite numbers")
                continue
            low, high = bounds
            if low > high:
                problems.append(f"random.{key!r} = {bounds!r}: low must be <= high")
                continue
            claim(names, f"random.{key!r}")
            random_axes.append(Axis(key, names, (), low, high))
        if not random_axes:
            problems.append('[random] has no parameter to draw; add "instance.variable" = [low, high]')
    if not grid and not random_axes and not problems:
        problems.append("nothing to vary: give a [grid] or a [random] table")
    if problems:
        raise SweepError(source, problems)
    return SweepSpec(
        name=name,
        scenario=scenario,
        description=description,
        stop_time=float(stop) if stop is not None else None,
        parameters=fixed,
        grid=tuple(grid),
        random=tuple(random_axes),
        n_random=n_random if random_axes else 0,
        seed=seed,
        base=base,
        source=source,
    )


def load_spec(name_or_path: str | Path) -> SweepSpec:
    """A sweep file, or a built-in sweep by name (:func:`builtin_sweeps`).

    Raises
    ------
    SweepError
        If the file is missing, not TOML, or its structure is invalid.
    """
    import tomllib

    text = str(name_or_path)
    path = Path(text)
    if not path.exists() and path.suffix.lower() != ".toml" and (BUILTIN_DIR / f"{text}.toml").exists():
        path = BUILTIN_DIR / f"{text}.toml"
    if not path.exists():
        raise SweepError(text, [f"no such sweep file (built-in sweeps: {', '.join(builtin_sweeps()) or 'none'})"])
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise SweepError(str(path), [f"not valid TOML: {e}"]) from None
    except OSError as e:
        raise SweepError(str(path), [f"cannot read: {e}"]) from None
    return spec_from_dict(data, source=str(path), base=path.resolve().parent, default_name=path.stem)


# -- runs ---------------------------------------------------------------------------------------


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


def _run_key(scenario: Scenario) -> str:
    text = json.dumps(
        {
            "scenario": scenario.name,
            "stop_time": scenario.stop_time,
            "coupling": scenario.coupling,
            "step_sizes": scenario.step_sizes,
            "parameters": {k: str(v) for k, v in scenario.flat_parameters().items()},
        },
        sort_keys=True,
    )
    return hashlib.sha256(text.encode()).hexdigest()[:10]


def _resolve_scenario(spec: SweepSpec) -> str:
    ref = spec.scenario
    path = Path(ref)
    if path.suffix.lower() in (".toml", ".ssd", ".ssp") and not path.is_absolute() and spec.base is not None:
        return str(spec.base / path)
    return ref


def make_bundle(system) -> FmuBundle:
    """Pack a :class:`~cosim.system.System` (its .ssd as the master reads it and its FMU files)."""
    from .system import write_ssd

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
    from .fmi import FmuError, FmuLibrary
    from .master import coerce
    from .run import resolve_system
    from .system import SystemFileError

    try:
        base = load_scenario(_resolve_scenario(spec))
        base = with_overrides(base, stop_time=spec.stop_time)
    except ScenarioError as e:
        raise SweepError(spec.source, [f"scenario {spec.scenario!r}: {p}" for p in e.problems]) from None
    try:
        system = resolve_system(base, fmu_dir)
    except SystemFileError as e:
        raise SweepError(spec.source, [f"scenario {spec.scenario!r}: {p}" for p in e.problems]) from None
    problems: list[str] = []
    if base.stop_time is None and system.stop_time is None:
        problems.append(f"no stop time: scenario {spec.scenario!r} has none; add stop_time to the sweep")
    variables = {}
    for c in system.components:
        try:
            variables[c.name] = FmuLibrary.load(c.source).variables
        except FmuError as e:
            problems.append(f"component {c.name!r}: {e}")
        except Exception as e:  # fmpy raises plain exceptions for unreadable files
            problems.append(f"component {c.name!r}: cannot read FMU {c.source}: {e}")
    if problems:
        raise SweepError(spec.source, problems)

    def lookup(name: str, where: str):
        if name.startswith("events."):  # a field of the scenario's events (cosim.events.override)
            return event_field(name, where)
        instance, _, var = name.partition(".")
        if instance not in variables:
            problems.append(
                f"{where}: unknown instance {instance!r} in {name}; the system has {', '.join(system.names)}"
            )
            return None
        v = variables[instance].get(var)
        if v is None or v.causality not in ("parameter", "input"):
            settable = ", ".join(sorted(n for n, x in variables[instance].items() if x.causality == "parameter"))
            what = f"unknown variable {name}" if v is None else f"{name} is a {v.causality}, not a parameter"
            problems.append(f"{where}: {what}; the parameters of {instance!r} are {settable}")
            return None
        return v

    def event_field(name: str, where: str):
        from .events import override

        _, problems_here = override(base.events, {name[len("events.") :]: 0.0})
        if problems_here:
            problems.extend(f"{where}: {p}" for p in problems_here)
            return None
        target = name.split(".", 3)[3] if name.split(".")[2] == "set" else None
        if target is None:
            return _EVENT_TIME
        return lookup(target, where)

    def convert(name: str, v, value: object, where: str):
        try:  # the type here; bounds, enumeration items and model rules: cosim.validate, all at once
            return coerce(value, v.type)
        except ValueError as e:
            problems.append(f"{where}: {name} = {value!r}: {e} ({name} is {v.type})")
            return None

    fixed_sets = []
    for name, value in spec.parameters.items():
        v = lookup(name, f"parameters.{name!r}")
        if v is not None:
            c = convert(name, v, value, f"parameters.{name!r}")
            if c is not None:
                fixed_sets.append(f"{name}={_set_text(c)}")
    grid_texts: list[list[list[str]]] = []  # per axis, per value: the --set strings
    for axis in spec.grid:
        where = f"grid.{axis.key!r}"
        found = [(n, lookup(n, where)) for n in axis.names]
        per_value = []
        for value in axis.values:
            texts = []
            for n, v in found:
                if v is not None:
                    c = convert(n, v, value, where)
                    if c is not None:
                        texts.append(f"{n}={_set_text(c)}")
            per_value.append(texts)
        grid_texts.append(per_value)
    random_types = []
    for axis in spec.random:
        where = f"random.{axis.key!r}"
        types = {v.type for v in (lookup(n, where) for n in axis.names) if v is not None}
        if len(types) > 1:
            problems.append(f"{where}: tied parameters must have one type, not {', '.join(sorted(types))}")
        t = types.pop() if len(types) == 1 else None
        if t is not None and t not in ("Real", "Integer"):
            problems.append(f"{where}: a random draw needs a Real or Integer variable, not {t}")
        if t == "Integer" and not all(isinstance(b, int) for b in (axis.low, axis.high)):
            problems.append(f"{where}: the variables are Integer, so low and high must be integers")
        random_types.append(t)
    if problems:
        raise SweepError(spec.source, problems)

    draws: list[list[object]] = [[]]
    if spec.random:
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
    runs = []
    index = 0
    grid_indices = itertools.product(*(range(len(a.values)) for a in spec.grid))
    for point in grid_indices:
        for draw in draws:
            values = {a.key: a.values[i] for a, i in zip(spec.grid, point, strict=True)}
            sets = list(fixed_sets)
            for axis_texts, i in zip(grid_texts, point, strict=True):
                sets += axis_texts[i]
            for axis, value in zip(spec.random, draw, strict=True):
                values[axis.key] = value
                sets += [f"{n}={_set_text(value)}" for n in axis.names]
            scenario = with_overrides(base, sets=sets)
            runs.append(Run(index, f"{index:04d}-{_run_key(scenario)}", values, tuple(sets), scenario))
            index += 1
    problems = _value_problems(spec, base, system, runs)
    if problems:
        raise SweepError(spec.source, problems)
    return SweepPlan(spec, base, tuple(runs), make_bundle(system))


def _value_problems(spec: SweepSpec, base: Scenario, system, runs) -> list[str]:
    """Every value a run would be refused for (:mod:`cosim.validate`), named by its spec key."""
    from .validate import check_values, locate_scenario_problems

    origin = {n: f"parameters.{n!r}" for n in spec.parameters}
    for axis in spec.grid:
        origin.update({n: f"grid.{axis.key!r}" for n in axis.names})
    for axis in spec.random:
        origin.update({n: f"random.{axis.key!r}" for n in axis.names})
    seen: dict[str, None] = {}
    for run in runs:
        for p in check_values(system, run.scenario.parameters):
            if p.key in origin:
                text = f"{p.instance}.{p.message}" if p.name and p.message.startswith(p.name) else p.message
                seen[f"{origin[p.key]}: {text}"] = None
            else:  # a value of the scenario itself
                for m in locate_scenario_problems(base, system, [p]):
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


# -- worker side --------------------------------------------------------------------------------

_EVENT_TIME = types.SimpleNamespace(type="Real", min=None, max=None, items=None)  # events.N.time, .ramp

_RUN_LOCK = threading.Lock()
_MATERIALIZED: dict[str, Path] = {}
_QUIET_EXIT = []


def _quiet_exit() -> None:
    from .fmi import FmuLibrary

    if not FmuLibrary.needs_hard_exit():
        return
    try:
        from . import scratch

        scratch.cleanup()  # the FMUs this worker extracted
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(0)


def _install_quiet_exit() -> None:
    """In a Dask worker process: leave with os._exit at interpreter exit (module docstring).

    Also keeps the worker from logging a warning for each run cancelled by an interrupted sweep.
    """
    if _QUIET_EXIT:
        return
    try:
        from distributed import get_worker

        get_worker()
    except (ImportError, ValueError):
        return  # not inside a worker (a task run in-process, say)
    import logging

    _QUIET_EXIT.append(True)
    atexit.register(_quiet_exit)  # registered last, runs first
    logging.getLogger("distributed.worker.state_machine").setLevel(logging.ERROR)


def cache_root() -> Path:
    """The per-host folder where workers keep shipped FMU bundles."""
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"cosim-sweep-fmus-{uid}"


def materialize(bundle: FmuBundle) -> Path:
    """Write ``bundle`` to the cache (once per host) and return its system file."""
    cached = _MATERIALIZED.get(bundle.digest)
    if cached is not None and cached.exists():
        return cached
    root = cache_root()
    target = root / bundle.digest[:24]
    ssd = target / "system.ssd"
    if not ssd.exists():
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".partial-", dir=root))
        for name, data in bundle.files:
            (tmp / Path(name).name).write_bytes(data)
        (tmp / "system.ssd").write_bytes(bundle.ssd)
        try:
            os.rename(tmp, target)
        except OSError:  # another worker of this host was first
            import shutil

            shutil.rmtree(tmp, ignore_errors=True)
        if not ssd.exists():
            raise OSError(f"could not write the FMU cache {target}")
    _MATERIALIZED[bundle.digest] = ssd
    return ssd


def _project_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("quadcopter-cosim")
    except PackageNotFoundError:
        return "unknown"


def worker_info() -> dict:
    """What the driver checks on every worker before the sweep (versions), and shows (host, pid)."""
    return {
        "cosim": _project_version(),
        "python": "{}.{}".format(*sys.version_info[:2]),
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }


def warm_up(bundle: FmuBundle, scenario: Scenario) -> str:
    """Run on each worker before the sweep: cache the FMUs, instantiate and initialize them once.

    Loading the libraries and initializing the instances imports what the slaves import (the
    pythonfmu FMUs run in the worker's own interpreter), so that the first run of the sweep is as
    fast as the others. The instances are terminated and freed; no step is taken.

    Returns
    -------
    str
        Empty, or why the warm-up failed (not fatal: the runs report their own errors).
    """
    from .master import Execution
    from .system import load_system

    with _RUN_LOCK:
        _install_quiet_exit()
        try:
            ex = Execution(
                load_system(materialize(bundle)),
                stop_time=scenario.stop_time,
                coupling=scenario.coupling,
                step_sizes=scenario.step_sizes,
                parameters=scenario.parameters,
            )
            try:
                ex.initialize()
            finally:
                ex.close()
        except Exception as e:
            return describe_error(e)
    return ""


def describe_error(e: BaseException) -> str:
    """One line saying why a run failed; an FMU's own error lines (naming the parameter) first."""
    from .fmi import FmuError

    if isinstance(e, FmuError):
        errors = [line.partition("] ")[2] for line in e.log if line.startswith("[Error]")]
        head = str(e).splitlines()[0]
        if errors:
            return "; ".join(errors) + f" ({head})"
    problems = getattr(e, "problems", None)
    if problems:
        return "; ".join(str(p) for p in problems)
    text = " | ".join(line.strip() for line in str(e).splitlines() if line.strip())
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def execute_run(bundle: FmuBundle, scenario: Scenario, *, logs: bool = False, log_path: str | None = None) -> dict:
    """Run one scenario on a worker; never raises for a failed run.

    Parameters
    ----------
    bundle : FmuBundle
        The system to run (cached on first use).
    scenario : Scenario
        The run's scenario (its ``system`` is replaced by the bundle's).
    logs : bool
        Record an MCAP log.
    log_path : str, optional
        Where to write it; None: a temporary file whose bytes are returned as ``log_bytes``.

    Returns
    -------
    dict
        ``status``, ``error``, ``metrics``, ``wall_s``, ``worker`` and, for a log sent back,
        ``log_bytes``.
    """
    from .run import run_scenario

    with _RUN_LOCK:
        _install_quiet_exit()
        t0 = time.perf_counter()
        out: dict = {"worker": f"{socket.gethostname()}:{os.getpid()}"}
        log = None
        try:
            ssd = materialize(bundle)
            if logs:
                if log_path is not None:
                    log = Path(log_path)
                else:
                    fd, name = tempfile.mkstemp(prefix="cosim-sweep-", suffix=".mcap")
                    os.close(fd)
                    log = Path(name)
            result = run_scenario(replace(scenario, system=ssd), log=log, record=logs)
            out.update(status=STATUS_OK, error="", metrics=result.summary["metrics"])
        except Exception as e:
            out.update(status=STATUS_FAILED, error=describe_error(e), metrics={})
        out["wall_s"] = time.perf_counter() - t0
        if log is not None and log_path is None:
            try:
                if log.exists() and log.stat().st_size:
                    out["log_bytes"] = log.read_bytes()
            finally:
                log.unlink(missing_ok=True)
        return out


# -- results ------------------------------------------------------------------------------------


class ResultsTable:
    """results.csv, appended and flushed row by row (module docstring, "Results").

    Columns: ``run_id``, the parameter columns, ``status``, ``error``, the metric columns in the
    order first seen, then :data:`TAIL_COLUMNS` that occur. A row with a column not yet in the
    file (the first ``ok`` row after failed ones brings the metrics) rewrites the file with the
    wider header, atomically.
    """

    def __init__(self, path: Path, params: list[str], rows: list[dict[str, str]] | None = None):
        self.path = path
        self.params = list(params)
        self.rows: list[dict[str, str]] = []
        self.columns = ["run_id", *self.params, "status", "error"]
        self._file = None
        for row in rows or []:
            self._widen(row)
            self.rows.append(row)
        self._rewrite()

    def _widen(self, row: dict) -> bool:
        extra = [c for c in row if c not in self.columns]
        if not extra:
            return False
        head = ["run_id", *self.params, "status", "error"]
        others = [c for c in self.columns + extra if c not in head and c not in TAIL_COLUMNS]
        tail = [c for c in TAIL_COLUMNS if c in self.columns or c in extra]
        self.columns = head + others + tail
        return True

    def _rewrite(self) -> None:
        if self._file is not None:
            self._file.close()
        partial = self.path.with_name(self.path.name + ".partial")
        with open(partial, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.columns, restval="")
            w.writeheader()
            w.writerows(self.rows)
        os.replace(partial, self.path)
        self._file = open(self.path, "a", newline="")
        self._writer = csv.DictWriter(self._file, fieldnames=self.columns, restval="")

    def append(self, row: dict[str, str]) -> None:
        """Add one row and flush it to disk."""
        self.rows.append(row)
        if self._widen(row):
            self._rewrite()
        else:
            self._writer.writerow(row)
            self._file.flush()

    def sort(self) -> None:
        """Rewrite the file in run order."""
        self.rows.sort(key=lambda r: r.get("run_id", ""))
        self._rewrite()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def read_results(path: str | Path) -> tuple[list[str], list[dict[str, str]]]:
    """The header and rows of a results.csv (values as strings).

    A last row cut off by a killed sweep (the file does not end with a newline, or the row has
    fewer fields than the header) is left out: its run counts as not done.
    """
    with open(path, newline="") as f:
        text = f.read()
    reader = csv.DictReader(io.StringIO(text, newline=""))
    rows = list(reader)
    header = list(reader.fieldnames or [])
    if rows and not text.endswith(("\n", "\r")):
        rows.pop()  # written up to the middle of its line
    rows = [r for r in rows if None not in r.values() and None not in r]
    return header, rows


def _write_json(path: Path, data: dict) -> None:
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(partial, path)


# -- driver -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepStart:
    """What :func:`run_sweep` reports once the workers are ready (``on_start``)."""

    n_runs: int
    n_skipped: int
    n_todo: int
    workers: int
    where: str
    dashboard: str | None
    warnings: tuple[str, ...] = ()


@dataclass
class SweepResult:
    """What :func:`run_sweep` did; times in seconds (setup: cluster start and worker preparation)."""

    out_dir: Path
    results: Path
    n_runs: int
    n_skipped: int = 0
    n_ok: int = 0
    n_failed: int = 0
    workers: int = 0
    dashboard: str | None = None
    setup_s: float = 0.0
    run_s: float = 0.0
    wall_s: float = 0.0


def _dashboard_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("bokeh") is not None


def local_security():
    """Per-sweep TLS credentials for a local cluster (``Security.temporary()``).

    The scheduler, the workers and the driver share a self-signed certificate made for this
    sweep and held only in their memory, and every connection needs it (``require_encryption``):
    another local user or process cannot join the cluster and have it run code.
    """
    from distributed.security import Security

    try:
        return Security.temporary()
    except ImportError as e:  # Security.temporary needs the cryptography package
        raise SweepRunError(
            f"the local Dask cluster runs with TLS, which needs the cryptography package ({e}): "
            "pip install cryptography"
        ) from None


def _start_local(workers: int):
    import logging

    import dask
    from distributed import Client, LocalCluster

    security = local_security()

    # one retry for a run whose worker died; no statistical profiler sampling the runs' stacks
    # every 10 ms (it slows a run by a few per cent and only feeds the dashboard's profile page)
    with dask.config.set({"distributed.scheduler.allowed-failures": 1, "distributed.worker.profile.enabled": False}):
        try:
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                protocol="tls://",
                security=security,
                dashboard_address="127.0.0.1:0" if _dashboard_available() else None,
                silence_logs=logging.WARNING,
            )
        except Exception as e:  # distributed wraps every start-up failure in RuntimeError
            raise SweepRunError(f"could not start a local Dask cluster of {workers} workers: {e}") from None
        try:
            client = Client(cluster, security=security, set_as_default=False)
        except BaseException:
            cluster.close()
            raise
    return cluster, client


def _connect(address: str):
    """A client of the scheduler at ``address`` with the cluster's own security settings.

    ``distributed.security.Security()`` reads them from Dask's configuration
    (``distributed.comm.tls.*``, ``distributed.comm.require-encryption``; the environment
    variables ``DASK_DISTRIBUTED__COMM__TLS__CA_FILE`` and so on, or a YAML file in
    ``~/.config/dask``), the same settings the cluster's scheduler and workers are started with.
    """
    from distributed import Client
    from distributed.security import Security

    try:
        return Client(address, timeout="15s", security=Security(), set_as_default=False)
    except TypeError as e:  # a tls:// address without TLS settings: distributed wants an SSLContext
        raise SweepRunError(
            f"cannot connect to the Dask scheduler at {address}: it speaks TLS and no TLS credentials are "
            "configured (set distributed.comm.tls.ca-file, .client.cert and .client.key, e.g. as "
            f"DASK_DISTRIBUTED__COMM__TLS__CA_FILE=...): {e}"
        ) from None
    except (OSError, TimeoutError) as e:
        raise SweepRunError(f"cannot connect to the Dask scheduler at {address}: {e}") from None
    except ValueError as e:
        raise SweepError("--scheduler", [f"{address!r} is not a scheduler address (tcp://host:8786): {e}"]) from None


def _check_workers(client) -> dict[str, dict]:
    try:
        infos = client.run(worker_info)
    except ModuleNotFoundError as e:
        raise SweepRunError(
            f"the Dask workers cannot import this project ({e}); install it on every worker "
            f"(pip install quadcopter-cosim=={_project_version()})"
        ) from None
    except Exception as e:
        raise SweepRunError(f"asking the workers for their versions failed: {describe_error(e)}") from None
    if not infos:
        raise SweepRunError("the Dask cluster has no workers")
    mine = worker_info()
    bad = [
        f"{addr}: cosim {i['cosim']}, Python {i['python']}"
        for addr, i in infos.items()
        if i["cosim"] != mine["cosim"] or i["python"] != mine["python"]
    ]
    if bad:
        raise SweepRunError(
            f"workers differ from this driver (cosim {mine['cosim']}, Python {mine['python']}): " + "; ".join(bad)
        )
    return infos


def _warm_up_workers(client, addresses, bundle_ref, scenario: Scenario, token: str) -> list[str]:
    futures = [
        client.submit(
            warm_up,
            bundle_ref,
            scenario,
            workers=[a],
            allow_other_workers=False,
            pure=False,
            key=f"cosim-warm-up-{i}-{token}",
        )
        for i, a in enumerate(addresses)
    ]
    warnings = []
    for a, fut in zip(addresses, futures, strict=True):
        try:
            msg = fut.result()
        except Exception as e:
            msg = describe_error(e)
        if msg:
            warnings.append(f"warm-up on worker {a} failed: {msg}")
        fut.release()
    return warnings


def _resume_rows(results: Path, manifest: Path, plan: SweepPlan) -> list[dict[str, str]]:
    header, rows = read_results(results)
    params = None
    if manifest.exists():
        try:
            params = json.loads(manifest.read_text()).get("parameters")
        except (OSError, ValueError):
            params = None
    if params is None:
        params = [c for c in header if "." in c]
    if list(params) != plan.spec.columns:
        raise SweepError(
            str(results),
            [
                f"written by a sweep over {', '.join(params) or 'nothing'}, not {', '.join(plan.spec.columns)}; "
                "resume with the same spec, or choose another --out"
            ],
        )
    keys = {r.key for r in plan.runs}
    # keep every ok row; a failed row of a run in this plan is replaced by its new attempt
    return [r for r in rows if r.get("status") == STATUS_OK or r.get("run_id", "").partition("-")[2] not in keys]


def run_sweep(
    plan: SweepPlan,
    out_dir: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    client=None,
    logs: bool = False,
    resume: bool = False,
    force: bool = False,
    on_start=None,
    on_result=None,
) -> SweepResult:
    """Run every run of ``plan`` on Dask and write ``out_dir/results.csv`` as they finish.

    Parameters
    ----------
    plan : SweepPlan
        From :func:`prepare`.
    out_dir : path
        Output folder (created).
    workers : int, optional
        Worker processes of the local cluster (default: the number of cores, at most the number
        of runs); not with ``scheduler`` or ``client``.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``).
    client : distributed.Client, optional
        An existing client to use (it is not closed).
    logs : bool
        Write an MCAP log per run to ``out_dir/logs/<run_id>.mcap``.
    resume : bool
        Keep the ``ok`` rows of an existing results.csv and skip their runs.
    force : bool
        Replace an existing results.csv.
    on_start : callable, optional
        ``on_start(SweepStart)`` once the workers are ready.
    on_result : callable, optional
        ``on_result(row, result)`` after each row is written (``row`` as in results.csv).

    Returns
    -------
    SweepResult

    Raises
    ------
    SweepError
        If results.csv exists without ``resume`` or ``force``, or was written by another sweep.
    SweepRunError
        If the scheduler cannot be reached or the workers cannot run this project.
    """
    wall0 = time.perf_counter()
    out_dir = Path(out_dir)
    results = out_dir / RESULTS_FILE
    manifest = out_dir / MANIFEST_FILE
    if sum(x is not None for x in (workers, scheduler, client)) > 1:
        raise SweepError("run_sweep", ["give at most one of workers, scheduler and client"])
    if workers is not None and workers < 1:
        raise SweepError("--workers", [f"{workers} must be >= 1"])
    kept: list[dict[str, str]] = []
    if results.exists():
        if resume:
            kept = _resume_rows(results, manifest, plan)
        elif not force:
            raise SweepError(
                str(results), ["exists; use --resume to continue that sweep, --force to replace it, or another --out"]
            )
    done = {r["run_id"].partition("-")[2] for r in kept if r.get("status") == STATUS_OK}
    todo = [r for r in plan.runs if r.key not in done]
    spec = plan.spec
    summary = SweepResult(out_dir, results, len(plan.runs), n_skipped=len(plan.runs) - len(todo))
    cluster = own_client = None
    table = None
    futures = []

    def open_table() -> ResultsTable:
        # only once the workers are ready: a sweep that cannot start leaves no files behind
        out_dir.mkdir(parents=True, exist_ok=True)
        if logs:
            (out_dir / LOGS_DIR).mkdir(exist_ok=True)
        _write_json(
            manifest,
            {
                "name": spec.name,
                "description": spec.description,
                "spec": spec.source,
                "scenario": spec.scenario,
                "stop_time": plan.scenario.stop_time,
                "parameters": spec.columns,
                "fixed": spec.parameters,
                "random": {"n": spec.n_random, "seed": spec.seed} if spec.random else None,
                "runs": {r.run_id: list(r.sets) for r in plan.runs},
                "fmu_digest": plan.bundle.digest,
                "cosim_version": _project_version(),
            },
        )
        return ResultsTable(results, spec.columns, kept)

    try:
        if not todo:
            table = open_table()
            table.sort()
            return summary
        if client is None:
            if scheduler is not None:
                client = own_client = _connect(scheduler)
                where = f"scheduler {scheduler}"
            else:
                n = max(1, min(workers or os.cpu_count() or 1, len(todo)))
                cluster, client = _start_local(n)
                own_client = client
                where = f"local cluster on 127.0.0.1 ({n} worker processes)"
        else:
            where = "the given client"
        infos = _check_workers(client)
        n_workers = len(infos)
        token = hashlib.sha256(f"{time.time_ns()}-{os.getpid()}".encode()).hexdigest()[:8]
        bundle_ref = client.scatter(plan.bundle, broadcast=True)
        warnings = _warm_up_workers(client, list(infos), bundle_ref, plan.scenario, token)
        dashboard = None
        try:
            if "dashboard" in client.scheduler_info().get("services", {}):
                dashboard = client.dashboard_link
        except Exception:  # a scheduler without the dashboard, or an old one
            dashboard = None
        summary.workers, summary.dashboard = n_workers, dashboard
        table = open_table()
        summary.setup_s = time.perf_counter() - wall0
        if on_start is not None:
            on_start(
                SweepStart(len(plan.runs), summary.n_skipped, len(todo), n_workers, where, dashboard, tuple(warnings))
            )
        from distributed import as_completed

        direct_logs = logs and cluster is not None  # same filesystem: workers write the logs
        t_run = time.perf_counter()
        by_key = {}
        for run in todo:
            log_path = str((out_dir / LOGS_DIR / f"{run.run_id}.mcap").resolve()) if direct_logs else None
            fut = client.submit(
                execute_run,
                bundle_ref,
                run.scenario,
                logs=logs,
                log_path=log_path,
                key=f"cosim-run-{run.run_id}-{token}",
                pure=False,
                retries=0,
            )
            futures.append(fut)
            by_key[fut.key] = run
        for fut in as_completed(futures, loop=client.loop):
            run = by_key[fut.key]
            try:
                out = fut.result()
            except Exception as e:  # the worker died (KilledWorker), or the task could not start
                out = {
                    "status": STATUS_FAILED,
                    "error": f"the task failed on the cluster: {describe_error(e)}",
                    "metrics": {},
                }
            fut.release()
            row = {
                "run_id": run.run_id,
                **{k: cell(v) for k, v in run.values.items()},
                "status": out["status"],
                "error": out.get("error", ""),
            }
            row.update({k: cell(v) for k, v in out.get("metrics", {}).items()})
            row["wall_s"] = cell(out.get("wall_s"))
            row["worker"] = out.get("worker", "")
            if logs:
                log = out_dir / LOGS_DIR / f"{run.run_id}.mcap"
                if "log_bytes" in out:  # written beside and moved into place: never half a log
                    partial = log.with_name(log.name + ".partial")
                    partial.write_bytes(out["log_bytes"])
                    os.replace(partial, log)
                row["log"] = f"{LOGS_DIR}/{log.name}" if log.exists() else ""
            table.append(row)
            if out["status"] == STATUS_OK:
                summary.n_ok += 1
            else:
                summary.n_failed += 1
            if on_result is not None:
                on_result(row, summary)
        summary.run_s = time.perf_counter() - t_run
        table.sort()
    except KeyboardInterrupt:  # stopped by a signal: the rows written are kept, the runs dropped
        if cluster is not None:
            _kill_local_workers(cluster)  # a graceful close waits for the runs in progress
        raise
    finally:
        if table is not None:
            table.close()
        if futures and client is not None and cluster is None:
            try:
                client.cancel([f for f in futures if not f.done()])
            except Exception:
                pass
        if own_client is not None:
            own_client.close(timeout=5 if cluster is None else 2)
        if cluster is not None:
            cluster.close(timeout=5)
        summary.wall_s = time.perf_counter() - wall0
    return summary


def _kill_local_workers(cluster) -> None:
    """SIGKILL the worker processes of a local cluster (their runs' results are not wanted)."""
    import signal

    for nanny in list(getattr(cluster, "workers", {}).values()):
        pid = getattr(getattr(getattr(nanny, "process", None), "process", None), "pid", None)
        if pid:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass


# -- command line -------------------------------------------------------------------------------


def _err(msg: str) -> None:
    from .cli import _err as err  # one place formats the command line's messages

    err(msg)


def cmd_sweep(args) -> int:
    """``cosim sweep``: run a sweep; exit 0 done, 1 the sweep failed, 2 bad input."""
    from build_fmu import BuildError

    from .extras import require

    if args.scheduler and args.workers is not None:
        _err("--workers sets the size of the local cluster; with --scheduler the cluster has its own workers")
        return EXIT_USAGE
    if args.workers is not None and args.workers < 1:
        _err(f"--workers {args.workers} must be >= 1")
        return EXIT_USAGE
    if args.resume and args.force:
        _err("--resume continues a sweep, --force replaces it: give one")
        return EXIT_USAGE
    try:
        spec = load_spec(args.spec)
        plan = prepare(spec, fmu_dir=args.fmu_dir)
    except SweepError as e:
        for p in e.problems:
            _err(f"{e.source}: {p}")
        return EXIT_USAGE
    except BuildError as e:
        _err(str(e))
        return EXIT_FAILED
    out = Path(args.out) if args.out else Path("logs") / f"{spec.name}-sweep"
    if args.dry_run:
        print(format_plan(plan, out))
        return 0
    require("distributed", "sweep")  # MissingExtra: the command line names the extra, exit 3
    bar = None

    def on_start(s: SweepStart) -> None:
        nonlocal bar
        skipped = f", {s.n_skipped} already done" if s.n_skipped else ""
        _err(f"sweep {spec.name}: {s.n_todo} runs{skipped} on {s.where}; FMUs shipped to the workers through Dask")
        for w in s.warnings:
            _err(w)
        if s.dashboard:
            _err(f"Dask dashboard: {s.dashboard}")
        from tqdm import tqdm

        bar = tqdm(
            total=s.n_todo,
            desc="sweep",
            unit="run",
            file=sys.stderr,
            dynamic_ncols=True,
            disable=None,
            postfix="0 failed",
            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} runs{postfix} "
            "[{elapsed} elapsed, {remaining} left]",
        )

    def on_result(row: dict, r: SweepResult) -> None:
        if bar is not None:
            bar.set_postfix_str(f"{r.n_failed} failed", refresh=False)
            bar.update(1)

    try:
        result = run_sweep(
            plan,
            out,
            workers=args.workers,
            scheduler=args.scheduler,
            logs=args.logs,
            resume=args.resume,
            force=args.force,
            on_start=on_start,
            on_result=on_result,
        )
    except SweepError as e:
        for p in e.problems:
            _err(f"{e.source}: {p}")
        return EXIT_USAGE
    except SweepRunError as e:
        _err(f"sweep failed: {e}")
        return EXIT_FAILED
    except KeyboardInterrupt as e:
        if bar is not None:
            bar.close()
        reason = getattr(e, "reason", "SIGINT")
        _err(f"stopped by {reason}; the finished runs are in {out / RESULTS_FILE}; --resume continues")
        return 143 if reason == "SIGTERM" else 130
    finally:
        if bar is not None:
            bar.close()
    ran = result.n_ok + result.n_failed
    skipped = f", {result.n_skipped} skipped (already ok)" if result.n_skipped else ""
    print(
        f"sweep {spec.name}: {ran} runs, {result.n_ok} ok, {result.n_failed} failed{skipped} "
        f"in {result.wall_s:.1f} s; results: {result.results}"
    )
    if result.n_failed:
        runs = "run" if result.n_failed == 1 else "runs"
        _err(f"{result.n_failed} {runs} failed; the error column of {result.results} says why")
    if ran and result.n_ok == 0 and result.n_skipped == 0:
        _err("every run failed: check the error column (a wrong parameter range, or workers that cannot run the FMUs)")
        return EXIT_FAILED
    if args.strict and result.n_failed:
        return EXIT_FAILED
    return 0


def cmd_sweep_plot(args) -> int:
    """``cosim sweep-plot``: energy against RMS tracking error, Pareto front marked, as PNG."""
    from .sweep_plot import pareto_rows, plot_sweep

    folder = Path(args.dir)
    if not (folder / RESULTS_FILE).exists():
        _err(f"no {RESULTS_FILE} in {folder}; give the --out folder of a cosim sweep")
        return EXIT_USAGE
    try:
        path = plot_sweep(folder, args.out, color=args.color)
    except ValueError as e:
        _err(str(e))
        return EXIT_USAGE
    print(path)
    front = pareto_rows(folder)
    if front:
        print("Pareto front (lowest energy for its RMS error):")
        for row in front:
            print("  " + row)
    return 0


def add_cli(subparsers) -> None:
    """Register ``cosim sweep`` and ``cosim sweep-plot`` on an argparse subparsers object."""
    s = subparsers.add_parser(
        "sweep",
        help="run many co-simulations of a scenario on Dask, results to a CSV table",
        description="Expand SPEC (grid and seeded random draws over FMU parameters) into runs, co-simulate them on "
        "a local Dask cluster (or an existing one) and write DIR/results.csv as they finish.",
    )
    s.add_argument(
        "spec", metavar="SPEC.toml", help=f"a sweep file, or a built-in sweep ({', '.join(builtin_sweeps())})"
    )
    s.add_argument("--out", metavar="DIR", help="output folder (default: logs/<name>-sweep)")
    s.add_argument("--workers", type=int, metavar="N", help="worker processes of the local cluster (default: cores)")
    s.add_argument("--scheduler", metavar="ADDRESS", help="use an existing Dask cluster, e.g. tcp://10.0.0.5:8786")
    s.add_argument("--logs", action="store_true", help="write an MCAP log per run to DIR/logs/<run_id>.mcap")
    s.add_argument("--resume", action="store_true", help="keep the ok rows of DIR/results.csv, run the rest")
    s.add_argument("--force", action="store_true", help="replace an existing DIR/results.csv")
    s.add_argument("--strict", action="store_true", help="exit 1 when any run failed (default: only when all did)")
    s.add_argument("--fmu-dir", metavar="DIR", help="where the FMUs are built (default: build/fmus)")
    s.add_argument(
        "--dry-run", action="store_true", help="check the spec and print the plan (runs, columns) without running"
    )
    s.set_defaults(func=cmd_sweep)

    p = subparsers.add_parser(
        "sweep-plot", help="plot energy against RMS tracking error of a sweep, Pareto front marked"
    )
    p.add_argument("dir", metavar="DIR", help="the output folder of cosim sweep")
    p.add_argument("--out", metavar="FILE.png", help="image to write (default: DIR/tradeoff.png)")
    p.add_argument("--color", metavar="PARAM", help="colour by this varied parameter only (default: one panel each)")
    p.set_defaults(func=cmd_sweep_plot)


# -- benchmark ----------------------------------------------------------------------------------


_BARE_CHILD = """
import os, pickle, sys, time
from cosim.run import run_scenario
with open(sys.argv[1], "rb") as f:
    scenarios = pickle.load(f)
run_scenario(scenarios[0], record=False)
print("ready", flush=True)
sys.stdin.readline()
t0 = time.perf_counter()
for s in scenarios:
    run_scenario(s, record=False)
print(time.perf_counter() - t0, flush=True)
from cosim.fmi import FmuLibrary
if FmuLibrary.needs_hard_exit():
    os._exit(0)
"""


def _bare_processes(scenarios: list[Scenario], n: int, tmp: Path) -> float:
    """Wall time of ``scenarios`` split over ``n`` plain processes started together (no Dask)."""
    import pickle
    import subprocess

    procs = []
    for k in range(n):
        part = tmp / f"bare-{k}.pkl"
        part.write_bytes(pickle.dumps(scenarios[k::n]))
        procs.append(
            subprocess.Popen(
                [sys.executable, "-c", _BARE_CHILD, str(part)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
            )
        )
    try:
        for p in procs:
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError("a bare benchmark process failed to start")
        for p in procs:
            p.stdin.write("go\n")
            p.stdin.flush()
        times = []
        for p in procs:
            line = p.stdout.readline().strip()
            try:
                times.append(float(line))
            except ValueError:
                raise RuntimeError(f"a bare benchmark process failed: {line!r}") from None
        return max(times)
    finally:
        for p in procs:
            p.wait(timeout=60)


def _require_all_ok(result, n_runs: int, where: str) -> None:
    """A benchmark of a sweep with a failed run would time different work: refuse it."""
    if result.n_ok != n_runs or result.n_failed:
        errors = sorted({row.get("error", "") for row in read_results(result.results)[1] if row.get("status") != "ok"})
        raise RuntimeError(f"benchmark {where}: {result.n_ok} of {n_runs} runs ok, {result.n_failed} failed: {errors}")


def benchmark_sweep(
    *,
    n_runs: int = 16,
    stop_time: float = 10.0,
    worker_counts: tuple[int, ...] = (2, 1),
    repeats: int = 1,
    scenario: str = "paper",
    fmu_dir: str | Path | None = None,
    progress=None,
) -> dict:
    """Time a sweep of ``n_runs`` runs on local clusters of each size, and the same runs bare.

    ``progress(message)``, if given, is called before each measurement (``python -m cosim.sweep``
    prints it on stderr: the benchmark takes minutes).

    The runs vary ``posture.mu_x`` (``n_runs`` values from 1.5). For each worker count the
    cluster is started and its workers warmed up (``setup_s``), then the runs are timed from
    submission to the last row written (``run_s``); every run must succeed (RuntimeError
    otherwise: a failed run is less work). The bare runs are the same scenarios run with
    :func:`~cosim.run.run_scenario` in plain processes without Dask, each process warmed up by
    one run first and all started together: in one process (``bare_s``) and split over as many
    processes as the largest worker count (``bare_parallel_s``: what the machine gives without
    Dask). Both are measured the same way, so their ratio is the machine's own ceiling. Each round runs every
    configuration back to back; with ``repeats`` rounds the summary numbers are medians over the
    rounds (other processes on the machine disturb single measurements).

    Returns
    -------
    dict
        ``rounds`` (per round: per worker count setup_s, run_s, wall_s, ok, failed, task_s,
        scheduling_per_run_s; bare_s, bare_parallel_s), and medians over the rounds: ``run_s``,
        ``wall_s``, ``setup_s``, ``task_s`` (a run's mean wall time inside its worker) and
        ``scheduling_per_run_s`` (worker time per run not spent in the run: run_s * workers /
        n_runs - task_s, measured within one sweep, so robust to load that changes between
        configurations) per worker count; ``bare_s``, ``bare_per_run_s``; ``speedup`` (run_s of
        the fewest over the most workers, per round), ``speedup_wall`` (the same including
        setup), ``speedup_bare_processes`` (bare_s over bare_parallel_s: the machine's own
        ceiling), ``overhead_per_run_s`` (run_s on one worker minus bare_s, per run) and
        ``overhead_fraction`` (that over bare_per_run_s).
    """
    import statistics

    say = progress or (lambda message: None)
    mus = [1.5 + 0.5 * i for i in range(n_runs)]
    spec = spec_from_dict(
        {"name": "benchmark", "scenario": scenario, "stop_time": stop_time, "grid": {"posture.mu_x": mus}},
        source="benchmark",
    )
    plan = prepare(spec, fmu_dir=fmu_dir)  # builds the FMUs before anything is loaded here
    lo, hi = min(worker_counts), max(worker_counts)
    rounds = []
    system = materialize(plan.bundle)
    scenarios = [replace(run.scenario, system=system) for run in plan.runs]
    with tempfile.TemporaryDirectory(prefix="cosim-bench-") as tmp:
        for k in range(repeats):
            rnd: dict = {}
            for n in worker_counts:
                say(f"round {k + 1}/{repeats}: {n_runs} runs of {stop_time:g} s on {n} worker(s)")
                r = run_sweep(plan, Path(tmp) / f"r{k}-w{n}", workers=n)
                _require_all_ok(r, n_runs, f"round {k}, {n} workers")
                task = sum(float(row["wall_s"]) for row in read_results(r.results)[1]) / n_runs
                rnd[n] = {
                    "setup_s": r.setup_s,
                    "run_s": r.run_s,
                    "wall_s": r.wall_s,
                    "ok": r.n_ok,
                    "failed": r.n_failed,
                    "task_s": task,
                    "scheduling_per_run_s": r.run_s * n / n_runs - task,
                }
            say(f"round {k + 1}/{repeats}: the same runs in {hi} plain processes, then in this one")
            rnd["bare_parallel_s"] = _bare_processes(scenarios, hi, Path(tmp))
            rnd["bare_s"] = _bare_processes(scenarios, 1, Path(tmp))
            rounds.append(rnd)
    med = statistics.median
    out: dict = {"n_runs": n_runs, "stop_time": stop_time, "repeats": repeats, "rounds": rounds}
    for key in ("run_s", "wall_s", "setup_s", "task_s", "scheduling_per_run_s"):
        out[key] = {n: med(r[n][key] for r in rounds) for n in worker_counts}
    out["bare_s"] = med(r["bare_s"] for r in rounds)
    out["bare_parallel_s"] = med(r["bare_parallel_s"] for r in rounds)
    out["bare_per_run_s"] = out["bare_s"] / n_runs
    out["speedup"] = med(r[lo]["run_s"] / r[hi]["run_s"] for r in rounds)
    out["speedup_wall"] = med(r[lo]["wall_s"] / r[hi]["wall_s"] for r in rounds)
    out["speedup_bare_processes"] = med(r["bare_s"] / r["bare_parallel_s"] for r in rounds)
    if 1 in worker_counts:
        out["overhead_per_run_s"] = med((r[1]["run_s"] - r["bare_s"]) / n_runs for r in rounds)
        out["overhead_fraction"] = out["overhead_per_run_s"] / out["bare_per_run_s"]
    return out


def _benchmark_main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m cosim.sweep", description="Time a sweep on 1 and 2 workers.")
    p.add_argument("--runs", type=int, default=16)
    p.add_argument("--stop-time", type=float, default=10.0)
    p.add_argument("--workers", type=int, nargs="+", default=[2, 1])
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--fmu-dir")
    args = p.parse_args(argv)
    result = benchmark_sweep(
        n_runs=args.runs,
        stop_time=args.stop_time,
        worker_counts=tuple(args.workers),
        repeats=args.repeats,
        fmu_dir=args.fmu_dir,
        progress=lambda message: print(f"cosim.sweep benchmark: {message}", file=sys.stderr, flush=True),
    )
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":  # pragma: no cover
    # the importable module, not __main__: tasks must pickle by reference to cosim.sweep
    from cosim.fmi import FmuLibrary
    from cosim.sweep import _benchmark_main as _main

    code = _main()
    sys.stdout.flush()
    sys.stderr.flush()
    if FmuLibrary.needs_hard_exit():
        os._exit(code)  # this process ran pythonfmu's binary (PITFALLS pythonfmu 9)
    sys.exit(code)
