"""What a run is, as data: the configuration that names its log and identifies a sweep's run.

:func:`configuration` turns a scenario into plain JSON data with every value converted to the
FMI type of its variable (the master's own conversion, :func:`cosim.core.wiring.coerce`), so
that spellings of one value are one configuration: ``rho=0.1`` and ``rho=0.10``, ``mu_x=2`` and
``mu_x=2.0``, ``extrapolate=1`` and ``extrapolate=true``. It holds the parameters, the events
(scenario file, ``--event``, ``--scenario-events`` and sweep fields alike: time, ramp, action and
typed values, in order), the stop time, the coupling, the step sizes and the system file.

:func:`digest` is a short hash of that data. Values that do not convert are kept as written:
the run refuses them anyway (:mod:`cosim.scenario.validate`).
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

from cosim.scenario.load import BUILTIN_DIR, Scenario, builtin_names


def _variables(system) -> dict[str, dict]:
    """``instance -> {name: Variable}`` of the system's FMUs (those that load)."""
    from cosim.core.fmi import FmuLibrary

    out = {}
    for c in system.components if system is not None else ():
        try:
            out[c.name] = FmuLibrary.load(c.source).variables
        except Exception:  # an unreadable FMU: its values stay as written (the run reports it)
            out[c.name] = {}
    return out


def _typed(key: str, value: object, variables: dict[str, dict]) -> object:
    from cosim.core.wiring import coerce

    instance, _, name = key.partition(".")
    v = variables.get(instance, {}).get(name)
    if v is not None:
        try:
            value = coerce(value, v.type, variable=v)
        except ValueError:
            pass
    return _json(value)


def _json(value: object) -> object:
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)  # JSON has no NaN; the run refuses it anyway
    return value


def configuration(scenario: Scenario, system=None, *, typed: dict | None = None, libraries: dict | None = None) -> dict:
    """The scenario as JSON data with typed values (module docstring).

    ``system`` (a :class:`cosim.core.system.System`) gives the variables' types; without it the
    values stay as written. ``typed``: ``{"instance.variable": value}`` already converted to its
    FMI type (:meth:`cosim.scenario.resolve.ResolvedRun.flat_parameters`), taken as it is;
    ``libraries``: the system's FMUs already read, by instance.
    """
    typed = typed or {}
    if libraries is not None:
        variables = {name: lib.variables for name, lib in libraries.items()}
    else:
        variables = _variables(system)
    parameters = {
        k: _json(typed[k]) if k in typed else _typed(k, v, variables)
        for k, v in sorted(scenario.flat_parameters().items())
    }
    events = [
        {
            "time": float(e.time),
            "ramp": float(e.ramp),
            "action": e.action,
            "set": {k: _typed(k, v, variables) for k, v in sorted(e.values.items())},
        }
        for e in scenario.events
    ]
    return {
        "system": str(Path(scenario.system).resolve()) if scenario.system is not None else None,
        "stop_time": scenario.stop_time,
        "coupling": scenario.coupling,
        "step_sizes": dict(sorted(scenario.step_sizes.items())),
        "parameters": parameters,
        "events": events,
    }


def digest(data: dict, length: int = 8) -> str:
    """The first ``length`` hex digits of the SHA-256 of ``data`` as canonical JSON."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:length]


def is_builtin(scenario: Scenario) -> bool:
    """Whether ``scenario`` was read from the built-in file of its name."""
    own = BUILTIN_DIR / f"{scenario.name}.toml"
    return scenario.source is not None and own.exists() and Path(scenario.source).resolve() == own.resolve()


def log_tag(base: Scenario, scenario: Scenario, system=None, *, resolved=None) -> str | None:
    """The hash in a run's default log name ``logs/<name>-<tag>.mcap``, or None for ``logs/<name>.mcap``.

    ``base`` is the scenario as written, ``scenario`` the run (``--set``, ``--event``,
    ``--scenario-events``, ``--stop-time`` applied). None when the run is the scenario as written,
    also when only its stop time differs (a shorter run of it). A tag otherwise, computed over the
    whole typed configuration (stop time included); and always for a scenario that takes a
    built-in scenario's name without being that built-in (a copy of ``paper.toml`` that keeps
    ``name = "paper"``): the built-in names are reserved for the built-in scenarios' own logs.

    ``resolved`` (the run's :class:`~cosim.scenario.resolve.ResolvedRun`) gives the system, its
    FMUs and the run's typed values, taken as they are; only the scenario's own values that the
    run overrides are converted here.
    """
    typed, libraries = {}, None
    if resolved is not None:
        system, libraries = resolved.system, resolved.libraries
        typed = resolved.flat_parameters()
    mine = configuration(scenario, system, typed=typed, libraries=libraries)
    reserved = scenario.name in builtin_names() and not is_builtin(base)
    current = scenario.flat_parameters()
    unchanged = {
        k: typed[k]
        for k, v in base.flat_parameters().items()
        if k in typed and k in current and type(current[k]) is type(v) and current[k] == v
    }
    as_written = configuration(base, system, typed=unchanged, libraries=libraries)
    if not reserved and {**mine, "stop_time": None} == {**as_written, "stop_time": None}:
        return None
    return digest(mine)
