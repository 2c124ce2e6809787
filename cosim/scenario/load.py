"""Scenarios: what to run (a system), for how long, at which rates, with which parameters.

A scenario is a TOML file::

    name = "paper"                       # used for the default log name logs/<name>.mcap
    description = "..."
    system = "my_system.ssd"             # optional: .ssd or .ssp, relative to this file;
                                         # default: the project's quadcopter system
    stop_time = 60.0                     # [s]
    coupling = "gauss-seidel"            # or "jacobi"

    [step_sizes]                         # [s] per instance, optional
    plant = 0.001

    [parameters]                         # "instance.variable" = value
    "posture.mu_x" = 2.0

    [[events]]                           # timed changes during the run (cosim.core.events)
    time = 30.0
    set = { "plant.rotor_health_1" = 0.6 }

Built-in scenarios live in ``cosim/scenario/builtin/`` and are named without the extension
(``paper``). ``--set instance.variable=value`` and ``--stop-time`` override a scenario; a value
given on the command line is converted to the variable's FMI type when the FMUs are loaded
(:func:`cosim.core.wiring.coerce`: Booleans as true/false/1/0, Enumerations by item name or value,
Integers within int32 and every value within its declared min/max; every problem listed).
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

from cosim.util.limits import ConfigFileError, read_config
from cosim.util.problems import AtLine, ProblemsError, located

BUILTIN_DIR = Path(__file__).resolve().parent / "builtin"
KEYS = {"name", "description", "system", "stop_time", "coupling", "step_sizes", "parameters", "events"}
COUPLINGS = ("gauss-seidel", "jacobi")


class ScenarioError(ProblemsError):
    """A scenario or an override is invalid; ``problems`` lists every problem found."""

    def __init__(self, source: str, problems: list[str]):
        super().__init__(problems, source)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario (see the module docstring for the file format)."""

    name: str
    description: str = ""
    system: Path | None = None
    stop_time: float | None = None
    coupling: str = "gauss-seidel"
    step_sizes: dict[str, float] = field(default_factory=dict)
    parameters: dict[str, dict[str, object]] = field(default_factory=dict)
    source: Path | None = None
    events: tuple = ()  # cosim.core.events.Event, in the order given

    def flat_parameters(self) -> dict[str, object]:
        """``{"instance.variable": value}``."""
        return {f"{i}.{n}": v for i, values in self.parameters.items() for n, v in values.items()}


#: Longest simulated time [s]: int64 nanoseconds hold 292 years; a year is more than any run.
MAX_TIME_S = 365 * 86400.0


def _time_problem(seconds: float, what: str) -> str:
    """Why ``seconds`` is not a usable time of the master (integer ns, bounded), or ''."""
    if seconds > MAX_TIME_S:
        return f"{what} = {seconds!r} s is more than a year of simulated time ({MAX_TIME_S:g} s)"
    ns = round(seconds * 1e9)
    if ns < 1 or abs(ns - seconds * 1e9) > 1e-9 * seconds * 1e9 + 1e-6:
        return f"{what} = {seconds!r} s is not a whole number of nanoseconds (the master's time unit)"
    return ""


def builtin_names() -> list[str]:
    """Names of the built-in scenarios."""
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.toml"))


#: The built-in sweeps (:mod:`cosim.sweep.spec` reads them; listed here, where the command line
#: lists them without importing the sweep package).
SWEEPS_DIR = BUILTIN_DIR.parent / "sweeps"


def builtin_sweeps() -> list[str]:
    """Names of the built-in sweeps (``cosim/scenario/sweeps/*.toml``)."""
    return sorted(p.stem for p in SWEEPS_DIR.glob("*.toml"))


def _split_name(key: str, where: str, problems: list[str]) -> tuple[str, str] | None:
    instance, dot, var = key.partition(".")
    if not dot or not instance or not var:
        problems.append(f"{where}: {key!r} must be instance.variable, e.g. posture.mu_x")
        return None
    return instance, var


def _line_of(text: str | None, key: str) -> int | None:
    """1-based line of ``key`` (bare, quoted, or as a [table]) in a TOML text, if found."""
    if not text:
        return None
    parts = key.split(".", 1)
    candidates = [key, parts[-1]] if len(parts) > 1 else [key]
    for cand in candidates:
        pattern = re.compile(r'^\s*(\[\s*)?["\']?' + re.escape(cand) + r'["\']?\s*(=|\])', re.M)
        m = pattern.search(text)
        if m:
            return text.count("\n", 0, m.start()) + 1
    return None


def from_dict(
    data: dict, *, source: str, base: Path | None = None, default_name: str = "scenario", text: str | None = None
) -> Scenario:
    """Validate a parsed scenario table; every problem is reported at once (ScenarioError).

    With the file's ``text``, each problem names its line.
    """
    problems: list[str] = []

    def bad(key: str, message: str) -> None:
        line = _line_of(text, key)
        problems.append(AtLine(line, message) if line else message)

    for key in data:
        if key not in KEYS:
            bad(key, f"unknown key {key!r}; allowed: {', '.join(sorted(KEYS))}")
    name = data.get("name", default_name)
    if not isinstance(name, str) or not name or "/" in name or "\0" in name or name in (".", ".."):
        bad("name", f"name = {name!r} must be a non-empty string without '/' or NUL (it names the log file)")
    description = data.get("description", "")
    if not isinstance(description, str):
        bad("description", "description must be a string")
    system_path = _system_path(data.get("system"), base, bad)
    stop = data.get("stop_time")
    if stop is not None and (
        isinstance(stop, bool) or not isinstance(stop, (int, float)) or not math.isfinite(stop) or stop <= 0
    ):
        bad("stop_time", f"stop_time = {stop!r} must be a number of seconds > 0")
    elif stop is not None and (problem := _time_problem(float(stop), "stop_time")):
        bad("stop_time", problem)
    coupling = data.get("coupling", "gauss-seidel")
    if coupling not in COUPLINGS:
        bad("coupling", f"coupling = {coupling!r} must be one of {', '.join(COUPLINGS)}")
    step_sizes = _step_sizes(data.get("step_sizes", {}), bad)
    parameters = _parameters(data.get("parameters", {}), bad)
    events = []
    if "events" in data:
        events, event_problems = _events(data["events"], source, text)
        problems += event_problems
    if problems:
        raise ScenarioError(source, problems)
    return Scenario(
        events=tuple(events),
        name=name,
        description=description,
        system=system_path,
        stop_time=float(stop) if stop is not None else None,
        coupling=coupling,
        step_sizes=step_sizes,
        parameters=parameters,
        source=Path(source) if source and Path(source).exists() else None,
    )


def _system_path(system, base: Path | None, bad) -> Path | None:
    """The scenario's ``system`` key as a path (relative to the scenario file), or None."""
    if system is None:
        return None
    if not isinstance(system, str):
        bad("system", "system must be a path (string) to an .ssd or .ssp file")
        return None
    system_path = (base / system) if base is not None and not Path(system).is_absolute() else Path(system)
    if system_path.suffix.lower() not in (".ssd", ".ssp"):
        bad("system", f"system = {system!r} must be an .ssd or .ssp file")
    elif not system_path.exists():
        bad("system", f"system file {system_path} does not exist")
    return system_path


def _step_sizes(steps, bad) -> dict[str, float]:
    """``[step_sizes]``: instance -> seconds > 0."""
    step_sizes = {}
    if not isinstance(steps, dict):
        bad("step_sizes", "[step_sizes] must be a table of instance = seconds")
        return step_sizes
    for inst, h in steps.items():
        if isinstance(h, bool) or not isinstance(h, (int, float)) or not math.isfinite(h) or h <= 0:
            bad(inst, f"step_sizes.{inst} = {h!r} must be a number of seconds > 0")
        else:
            step_sizes[inst] = float(h)
    return step_sizes


def _parameters(params, bad) -> dict[str, dict[str, object]]:
    """``[parameters]``: instance -> {variable: value} (values as written)."""
    parameters: dict[str, dict[str, object]] = {}
    if not isinstance(params, dict):
        bad("parameters", '[parameters] must be a table of "instance.variable" = value')
        return parameters
    for key, value in params.items():
        if isinstance(value, dict):
            # TOML dotted keys without quotes (posture.mu_x = 2) arrive as nested tables
            for var, v in value.items():
                if isinstance(v, (dict, list)):
                    bad(f"{key}.{var}", f"parameters.{key}.{var} must be a number, boolean or string")
                else:
                    parameters.setdefault(key, {})[var] = v
            continue
        instance, dot, var = key.partition(".")
        if not dot or not instance or not var:
            bad(key, f"parameters: {key!r} must be instance.variable, e.g. posture.mu_x")
            continue
        if isinstance(value, list):
            bad(key, f"parameters.{key} must be a number, boolean or string, not a list")
            continue
        parameters.setdefault(instance, {})[var] = value
    return parameters


def _events(table, source: str, text: str | None) -> tuple[list, list[str]]:
    """``[[events]]``, each located by its table's line in ``text``; and their problems."""
    from cosim.core.events import parse_event, parse_table

    headers = [m.start() for m in re.finditer(r"^[ \t]*\[\[[ \t]*events[ \t]*\]\]", text or "", re.M)]
    if not isinstance(table, list):
        return parse_table(table, lambda i: f"events[{i}]")
    events, problems = [], []
    for i, item in enumerate(table):  # each problem carries its event's line
        line = text.count(chr(10), 0, headers[i]) + 1 if i < len(headers) else None
        event, bad = parse_event(item, f"events[{i}]")
        found = [event] if event is not None else []
        problems += [AtLine(line, p) if line else p for p in bad]
        # the events keep their place with the file's name: their later problems (checked
        # against the FMUs) and warnings are printed as they are, without this file's context
        events += [replace(e, where=located(source, AtLine(line, e.where) if line else e.where)) for e in found]
    return events, problems


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name, a TOML scenario file, or an .ssd/.ssp system run as it is."""
    text = str(name_or_path)
    path = Path(text)
    if path.suffix.lower() in (".ssd", ".ssp"):
        if not path.exists():
            raise ScenarioError(text, [f"no such system file {path}"])
        return Scenario(name=path.stem, system=path, source=path)
    if path.suffix.lower() != ".toml":
        builtin = BUILTIN_DIR / f"{text}.toml"
        if not builtin.exists():
            raise ScenarioError(
                text,
                [f"not a built-in scenario ({', '.join(builtin_names())}) and not a .toml, .ssd or .ssp file"],
            )
        path = builtin
    if not path.exists():
        raise ScenarioError(text, [f"no such scenario file {path}"])
    try:
        text = read_config(path, "a scenario (.toml)").decode()
    except ConfigFileError as e:
        raise ScenarioError(str(path), [str(e)]) from None
    except (OSError, UnicodeDecodeError) as e:
        raise ScenarioError(str(path), [f"cannot read the scenario: {e}"]) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(str(path), [f"not valid TOML: {e}"]) from None
    except RecursionError:
        raise ScenarioError(str(path), ["nested too deeply to read (arrays or tables inside each other)"]) from None
    return from_dict(data, source=str(path), base=path.parent, default_name=path.stem, text=text)


def parse_set(items: list[str]) -> dict[str, dict[str, object]]:
    """``["posture.mu_x=5", ...]`` -> ``{"posture": {"mu_x": "5"}}`` (values stay strings)."""
    problems: list[str] = []
    out: dict[str, dict[str, object]] = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq:
            problems.append(f"--set {item!r} must be NAME=VALUE, e.g. posture.mu_x=5")
            continue
        split = _split_name(key.strip(), "--set", problems)
        if split is not None:
            out.setdefault(split[0], {})[split[1]] = value.strip()
    if problems:
        raise ScenarioError("command line", problems)
    return out


def with_overrides(
    scenario: Scenario,
    *,
    sets: list[str] | None = None,
    stop_time: float | None = None,
    events: list[str] | None = None,
) -> Scenario:
    """The scenario with ``--set`` values, a stop time and ``--event`` options (added after the
    scenario's own events) applied."""
    if events:
        from cosim.core.events import parse_option

        extra, problems = parse_option(events)
        if problems:
            raise ScenarioError("command line", problems)
        scenario = replace(scenario, events=tuple(scenario.events) + tuple(extra))
    params = {k: dict(v) for k, v in scenario.parameters.items()}
    overrides = parse_set(sets or [])
    if "events" in overrides:  # events.N.time=... : a field of the scenario's events (sweeps)
        from cosim.core.events import override

        events, problems = override(scenario.events, overrides.pop("events"))
        if problems:
            raise ScenarioError("command line", problems)
        scenario = replace(scenario, events=events)
    for inst, values in overrides.items():
        params.setdefault(inst, {}).update(values)
    if stop_time is not None and (not math.isfinite(stop_time) or stop_time <= 0):
        raise ScenarioError("command line", [f"--stop-time {stop_time!r} must be a number of seconds > 0"])
    if stop_time is not None and (problem := _time_problem(stop_time, "--stop-time")):
        raise ScenarioError("command line", [problem])
    return replace(scenario, parameters=params, stop_time=stop_time if stop_time is not None else scenario.stop_time)
