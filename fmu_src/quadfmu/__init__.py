"""FMI plumbing shared by the four slaves: variable declaration, fast get/set, ModelStructure.

This package is bundled into every FMU next to :mod:`quadmodel`; it is the only place that knows
pythonfmu. See :class:`QuadSlave` for the life cycle.
"""

from .slave import ParameterError, QuadSlave

__all__ = ["QuadSlave", "ParameterError"]
