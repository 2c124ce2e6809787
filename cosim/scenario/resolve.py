"""A scenario's system: its own system file, or the project's quadcopter system, built if missing or stale."""

from __future__ import annotations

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
