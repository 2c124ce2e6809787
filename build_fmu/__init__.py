"""Build and validate the project's FMUs and write the system files (``cosim build``)."""

from .builder import BuildError, BuildResult, build, build_slave, default_out_dir, source_hash, validate

__all__ = ["BuildError", "BuildResult", "build", "build_slave", "default_out_dir", "source_hash", "validate"]
