"""A scenario's system: its own system file, or the project's quadcopter system, built if missing or stale.

:func:`resolve_run` does it once per command: the build check, the system file, the check of
every value and its one conversion to its FMI type; the command hands its :class:`ResolvedRun` to
the log's identity, the stability analysis and the master, which take the typed values as they are
instead of each resolving the system and converting the values again (docs/design.md, "A
parameter's path").
"""

from __future__ import annotations

from dataclasses import dataclass, field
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
    """A scenario whose system is resolved and whose every value was checked against it.

    ``scenario`` is the scenario as given (its values as written: the log's metadata records
    them so); ``parameters`` its overrides converted to their FMI types (what the master sets),
    ``values`` every instance's effective values converted (the system file's, then the
    overrides: what the design analysis reads), ``libraries`` the FMUs read for it, by instance.
    """

    scenario: Scenario
    system: System
    parameters: dict = field(default_factory=dict)
    values: dict = field(default_factory=dict)
    libraries: dict = field(default_factory=dict)

    def flat_parameters(self) -> dict[str, object]:
        """The typed overrides as ``{"instance.variable": value}`` (as Scenario.flat_parameters)."""
        return {f"{i}.{n}": v for i, values in self.parameters.items() for n, v in values.items()}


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
    values, libraries = validate_scenario(scenario, system)
    # a value of an FMU that cannot be read stays as written: the master names that FMU
    parameters = {
        inst: {k: values.get(inst, {}).get(k, v) for k, v in given.items()}
        for inst, given in scenario.parameters.items()
    }
    return ResolvedRun(scenario, system, parameters, values, libraries)
