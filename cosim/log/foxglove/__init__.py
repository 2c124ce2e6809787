"""Foxglove's side of the log: JSON Schemas (data files), geometry, message builders, layouts.

- :mod:`.schemas`: :data:`SCHEMAS`, read from ``jsonschema/*.json``;
- :mod:`.geometry`: quaternions and the rotor positions;
- :mod:`.messages`: the messages as dicts and :func:`dumps`, their JSON encoding;
- :mod:`.layout`: the topics a layout refers to.

The names below are the package's API (``from cosim.log import foxglove as fx``).
"""

from cosim.log.foxglove.geometry import (
    quaternion_conjugate,
    quaternion_from_euler,
    quaternion_multiply,
    rotor_positions,
)
from cosim.log.foxglove.layout import layout_topics
from cosim.log.foxglove.messages import (
    LOG_LEVELS,
    AirframeEncoder,
    PathEncoder,
    airframe_scene,
    dumps,
    frame_transform,
    line_scene,
    log_message,
    path_message,
    timestamp,
)
from cosim.log.foxglove.schemas import SCHEMAS

__all__ = [
    "SCHEMAS",
    "LOG_LEVELS",
    "timestamp",
    "quaternion_from_euler",
    "quaternion_multiply",
    "quaternion_conjugate",
    "rotor_positions",
    "frame_transform",
    "airframe_scene",
    "path_message",
    "line_scene",
    "log_message",
    "PathEncoder",
    "AirframeEncoder",
    "dumps",
    "layout_topics",
]
