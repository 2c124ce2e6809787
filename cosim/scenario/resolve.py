"""A scenario's system: its own system file, or the project's quadcopter system, built if missing or stale.

:func:`resolve_run` does it once per command: the build check, the system file and the check of
every value; the command hands its :class:`ResolvedRun` to the stability analysis and the master
instead of each resolving the system again.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from cosim.core.system import System, load_system
from cosim.scenario.load import Scenario


def resolve_system(scenario: Scenario, fmu_dir: str | Path | None = None, *, announce=None) -> System:
    """The scenario's system file, or the project's quadcopter system (built if missing or stale).

    ``announce(message)`` is called before a build starts (the command line prints it).
    """
    if scenario.system is not None:
        return load_system(scenario.system)
    from build_fmu import build

    result = build(fmu_dir, announce=announce)
    return load_system(result.system)


@dataclass(frozen=True)
class ResolvedRun:
    """A scenario whose system is resolved and whose every value was checked against it."""

    scenario: Scenario
    system: System


def resolve_run(scenario: Scenario, fmu_dir: str | Path | None = None, *, announce=None) -> ResolvedRun:
    """Resolve the scenario's system (:func:`resolve_system`) and check every value on it.

    Raises
    ------
    cosim.scenario.validate.ValidationError
        With every located problem of the scenario's values.
    SystemFileError, BuildError
        From :func:`resolve_system`.
    """
    from cosim.scenario.validate import validate_scenario

    system = resolve_system(scenario, fmu_dir, announce=announce)
    validate_scenario(scenario, system)
    return ResolvedRun(scenario, system)
