"""What every build step shares: the build's error and fmpy's validation of a built FMU."""

from __future__ import annotations

from pathlib import Path


class BuildError(RuntimeError):
    """An FMU could not be built or did not validate."""


def check_fmu(fmu: Path) -> list[str]:
    """fmpy's validation of one FMU (schema, variable names, ModelStructure, start values, units):
    every problem it reports, empty when there is none."""
    from fmpy.validation import validate_fmu

    return list(validate_fmu(str(fmu)))


#: The name scripts used before (there were three functions called ``validate``).
validate = check_fmu
