"""Build and validate the project's FMUs and write the system files (``cosim build``)."""

from .builder import BuildResult, build, build_slave, default_out_dir, source_hash
from .validation import BuildError, check_fmu, validate

__all__ = [
    "BuildError",
    "BuildResult",
    "build",
    "build_slave",
    "check_fmu",
    "default_out_dir",
    "source_hash",
    "validate",
]
