"""Foxglove message builders and JSON Schemas for the MCAP log (standard library and orjson).

The messages are plain ``dict`` objects that follow the Foxglove schemas
(https://github.com/foxglove/foxglove-sdk, ``schemas/jsonschema/``) and are written to MCAP with
``encoding="json"``. The schemas in :data:`SCHEMAS` are inlined versions of the official ones,
restricted to what Foxglove Studio and Lichtblick accept for JSON-encoded channels: root
``"type": "object"``, every object with ``properties``, every field typed, no ``$ref``, no unions
(enumerations are plain integers) and no ``null``. The optional ``message_id``/``lineage`` fields of
recent schema versions are left out.

Frames: ``world`` is the earth frame (z up) and ``base_link`` the body frame of the vehicle.
The body-to-earth rotation is ``R = Rx(phi) @ Ry(theta) @ Rz(psi)`` (see
:func:`quaternion_from_euler`).

Times are integer nanoseconds of simulation time; :func:`dumps` refuses NaN and Infinity, which
viewers cannot decode. :func:`dumps` encodes with orjson (shortest round-trip floats, as
``float.__repr__``, though spelt differently: ``1e-05`` is ``0.00001``; non-ASCII text as UTF-8,
not ``\\u`` escapes: the same JSON values); :class:`PathEncoder` keeps a path's points encoded.

Why not foxglove-sdk's message classes (foxglove-sdk 0.30.3, the ``live`` extra).
``foxglove.messages.FrameTransform`` and the others have exactly two methods: ``get_schema()``,
a ``Schema`` with ``encoding="protobuf"`` and a protobuf FileDescriptorSet as data, and
``encode()``, protobuf bytes; their fields cannot be read back and the package holds no JSON
Schema of them (the only JSON Schema in its binary is its own ``foxglove.SystemInfo``; Foxglove's
documentation says to copy the JSON Schema files from the repository). So the SDK gives neither
the JSON Schemas nor JSON messages: using it for ``/tf``, ``/scene``, ``/path/*`` and ``/log``
would make those channels protobuf, which changes the log (``message_encoding``, what
``cosim info --json`` reports, every reader of the JSON) rather than producing today's, and it
would make foxglove-sdk a dependency of every run instead of the live view's. Nor is it faster,
measured per message (the builders timed in a loop, best of 5, on the project's loaded 2-core
machine, in microseconds): FrameTransform 13 build + 4 orjson here against 19 for the SDK's objects
and ``encode()``; Log 2 + 1 against 4; PosesInFrame of 2000 points 7700 + 2000 against 9200, and
0.5 ms with :class:`PathEncoder`; the old ``json.dumps`` of these dicts took 51, 18 and 34 000.
The SDK's definitions are still the reference: tests/test_foxglove.py decodes its
FileDescriptorSets and checks that :data:`SCHEMAS` have the same fields, recursively, with the
JSON types of their protobuf types and the ranges of their enumerations. Protobuf would write
about a third of the bytes (FrameTransform 92 against 244, PosesInFrame 84 kB against 244 kB);
an option for that belongs with the recorder's encodings.
"""

from __future__ import annotations

import json
import math
import operator
from collections import deque
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import orjson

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
    "dumps",
    "layout_topics",
]

#: ``foxglove.LogLevel`` values by name.
LOG_LEVELS: dict[str, int] = {"UNKNOWN": 0, "DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4, "FATAL": 5}

Quaternion = tuple[float, float, float, float]
Point = tuple[float, float, float]
Color = tuple[float, float, float, float]

# --------------------------------------------------------------------------------------------------
# JSON Schemas
# --------------------------------------------------------------------------------------------------


def _obj(properties: dict[str, dict], description: str = "", title: str | None = None) -> dict:
    schema: dict[str, Any] = {"type": "object"}
    if title is not None:
        schema["title"] = title
    if description:
        schema["description"] = description
    schema["properties"] = properties
    schema["required"] = list(properties)
    return schema


def _num(description: str = "") -> dict:
    return {"type": "number", "description": description} if description else {"type": "number"}


def _str(description: str = "") -> dict:
    return {"type": "string", "description": description} if description else {"type": "string"}


def _bool(description: str = "") -> dict:
    return {"type": "boolean", "description": description} if description else {"type": "boolean"}


def _array(items: dict, description: str = "") -> dict:
    schema: dict[str, Any] = {"type": "array", "items": items}
    if description:
        schema["description"] = description
    return schema


def _time(description: str) -> dict:
    return _obj(
        {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
        },
        description,
        title="time",
    )


def _duration(description: str) -> dict:
    return _obj(
        {
            "sec": {"type": "integer"},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
        },
        description,
        title="duration",
    )


def _vector3(description: str) -> dict:
    return _obj(
        {"x": _num("x coordinate length"), "y": _num("y coordinate length"), "z": _num("z coordinate length")},
        description,
        title="foxglove.Vector3",
    )


def _point3(description: str = "A point representing a position in 3D space") -> dict:
    return _obj(
        {"x": _num("x coordinate position"), "y": _num("y coordinate position"), "z": _num("z coordinate position")},
        description,
        title="foxglove.Point3",
    )


def _quaternion(description: str = "Quaternion denoting orientation in 3D space") -> dict:
    return _obj(
        {"x": _num("x value"), "y": _num("y value"), "z": _num("z value"), "w": _num("w value")},
        description,
        title="foxglove.Quaternion",
    )


def _pose(description: str) -> dict:
    return _obj(
        {"position": _vector3("Point denoting position in 3D space"), "orientation": _quaternion()},
        description,
        title="foxglove.Pose",
    )


def _color(description: str = "A color in RGBA format") -> dict:
    return _obj(
        {
            "r": _num("Red value between 0 and 1"),
            "g": _num("Green value between 0 and 1"),
            "b": _num("Blue value between 0 and 1"),
            "a": _num("Alpha value between 0 and 1"),
        },
        description,
        title="foxglove.Color",
    )


def _indices() -> dict:
    return _array(
        {"type": "integer", "minimum": 0},
        "Indices into the `points` and `colors` attribute arrays; empty means no indexing",
    )


def _scene_entity() -> dict:
    arrow = _obj(
        {
            "pose": _pose(
                "Position of the arrow's tail and orientation of the arrow. Identity orientation means "
                "the arrow points in the +x direction."
            ),
            "shaft_length": _num("Length of the arrow shaft"),
            "shaft_diameter": _num("Diameter of the arrow shaft"),
            "head_length": _num("Length of the arrow head"),
            "head_diameter": _num("Diameter of the arrow head"),
            "color": _color("Color of the arrow"),
        },
        "A primitive representing an arrow",
        title="foxglove.ArrowPrimitive",
    )
    cube = _obj(
        {
            "pose": _pose("Position of the center of the cube and orientation of the cube"),
            "size": _vector3("Size of the cube along each axis"),
            "color": _color("Color of the cube"),
        },
        "A primitive representing a cube or rectangular prism",
        title="foxglove.CubePrimitive",
    )
    sphere = _obj(
        {
            "pose": _pose("Position of the center of the sphere and orientation of the sphere"),
            "size": _vector3("Size (diameter) of the sphere along each axis"),
            "color": _color("Color of the sphere"),
        },
        "A primitive representing a sphere or ellipsoid",
        title="foxglove.SpherePrimitive",
    )
    cylinder = _obj(
        {
            "pose": _pose(
                "Position of the center of the cylinder and orientation of the cylinder. The flat "
                "face(s) are perpendicular to the z-axis."
            ),
            "size": _vector3("Size of the cylinder's bounding box"),
            "bottom_scale": _num(
                "0-1, ratio of the diameter of the cylinder's bottom face (min z) to the bottom of the bounding box"
            ),
            "top_scale": _num(
                "0-1, ratio of the diameter of the cylinder's top face (max z) to the top of the bounding box"
            ),
            "color": _color("Color of the cylinder"),
        },
        "A primitive representing a cylinder, elliptic cylinder, or truncated cone",
        title="foxglove.CylinderPrimitive",
    )
    line = _obj(
        {
            "type": {
                "type": "integer",
                "minimum": 0,
                "maximum": 2,
                "description": "foxglove.LineType: 0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST",
            },
            "pose": _pose("Origin of lines relative to reference frame"),
            "thickness": _num("Line thickness"),
            "scale_invariant": _bool("Whether `thickness` is in screen pixels (true) or world units (false)"),
            "points": _array(_point3(), "Points along the line"),
            "color": _color("Solid color to use for the whole line. Ignored if `colors` is non-empty."),
            "colors": _array(_color(), "Per-point colors (if non-empty, must have the same length as `points`)."),
            "indices": _indices(),
        },
        "A primitive representing a series of points connected by lines",
        title="foxglove.LinePrimitive",
    )
    triangles = _obj(
        {
            "pose": _pose("Origin of triangles relative to reference frame"),
            "points": _array(_point3(), "Vertices to use for triangles, interpreted as a list of triples"),
            "color": _color("Solid color to use for the whole shape. Ignored if `colors` is non-empty."),
            "colors": _array(_color(), "Per-vertex colors (if specified, must have the same length as `points`)."),
            "indices": _indices(),
        },
        "A primitive representing a set of triangles or a surface tiled by triangles",
        title="foxglove.TriangleListPrimitive",
    )
    text = _obj(
        {
            "pose": _pose("Position of the center of the text box and orientation of the text"),
            "billboard": _bool(
                "Whether the text should respect `pose.orientation` (false) or always face the camera (true)"
            ),
            "font_size": _num("Font size (height of one line of text)"),
            "scale_invariant": _bool("Whether `font_size` is in screen pixels (true) or world units (false)"),
            "color": _color("Color of the text"),
            "text": _str("Text"),
        },
        "A primitive representing a text label",
        title="foxglove.TextPrimitive",
    )
    model = _obj(
        {
            "pose": _pose("Origin of model relative to reference frame"),
            "scale": _vector3("Scale factor to apply to the model along each axis"),
            "color": _color("Solid color to use for the whole model if `override_color` is true."),
            "override_color": _bool(
                "Whether to use the color specified in `color` instead of any materials embedded in the original model."
            ),
            "url": _str("URL pointing to model file. One of `url` or `data` should be non-empty."),
            "media_type": _str("Media type of embedded model (e.g. `model/gltf-binary`)"),
            "data": {"type": "string", "contentEncoding": "base64", "description": "Embedded model"},
        },
        "A primitive representing a 3D model file loaded from an external URL or embedded data",
        title="foxglove.ModelPrimitive",
    )
    key_value = _obj(
        {"key": _str("Key"), "value": _str("Value")}, "A key with its associated value", title="foxglove.KeyValuePair"
    )
    return _obj(
        {
            "timestamp": _time("Timestamp of the entity"),
            "frame_id": _str("Frame of reference"),
            "id": _str(
                "Identifier for the entity. A entity will replace any prior entity on the same topic with "
                "the same `id`."
            ),
            "lifetime": _duration(
                "Length of time (relative to `timestamp`) after which the entity should be "
                "automatically removed. Zero value indicates the entity should remain visible "
                "until it is replaced or deleted."
            ),
            "frame_locked": _bool(
                "Whether the entity should keep its location in the fixed frame (false) or "
                "follow the frame specified in `frame_id` as it moves relative to the fixed "
                "frame (true)"
            ),
            "metadata": _array(key_value, "Additional user-provided metadata associated with the entity."),
            "arrows": _array(arrow, "Arrow primitives"),
            "cubes": _array(cube, "Cube primitives"),
            "spheres": _array(sphere, "Sphere primitives"),
            "cylinders": _array(cylinder, "Cylinder primitives"),
            "lines": _array(line, "Line primitives"),
            "triangles": _array(triangles, "Triangle list primitives"),
            "texts": _array(text, "Text primitives"),
            "models": _array(model, "Model primitives"),
        },
        "A visual element in a 3D scene. An entity may be composed of multiple primitives which all share the "
        "same frame of reference.",
        title="foxglove.SceneEntity",
    )


def _build_schemas() -> dict[str, dict]:
    frame_transform_schema = _obj(
        {
            "timestamp": _time("Timestamp of transform"),
            "parent_frame_id": _str("Name of the parent frame"),
            "child_frame_id": _str("Name of the child frame"),
            "translation": _vector3(
                "Translation component of the transform, representing the position of the "
                "child frame's origin in the parent frame."
            ),
            "rotation": _quaternion(
                "Rotation component of the transform, representing the orientation of the "
                "child frame in the parent frame"
            ),
        },
        "A transform between two reference frames in 3D space",
        title="foxglove.FrameTransform",
    )
    deletion = _obj(
        {
            "timestamp": _time(
                "Timestamp of the deletion. Only matching entities earlier than this timestamp will be deleted."
            ),
            "type": {
                "type": "integer",
                "minimum": 0,
                "maximum": 1,
                "description": "foxglove.SceneEntityDeletionType: 0 MATCHING_ID, 1 ALL",
            },
            "id": _str("Identifier which must match if `type` is `MATCHING_ID`."),
        },
        "Command to remove previously published entities",
        title="foxglove.SceneEntityDeletion",
    )
    scene_update_schema = _obj(
        {
            "deletions": _array(deletion, "Scene entities to delete"),
            "entities": _array(_scene_entity(), "Scene entities to add or replace"),
        },
        "An update to the entities displayed in a 3D scene",
        title="foxglove.SceneUpdate",
    )
    poses_in_frame_schema = _obj(
        {
            "timestamp": _time("Timestamp of pose"),
            "frame_id": _str("Frame of reference for pose position and orientation"),
            "poses": _array(
                _pose("A position and orientation for an object or reference frame in 3D space"),
                "Poses in 3D space",
            ),
        },
        "An array of timestamped poses for an object or reference frame in 3D space",
        title="foxglove.PosesInFrame",
    )
    log_schema = _obj(
        {
            "timestamp": _time("Timestamp of log message"),
            "level": {
                "type": "integer",
                "minimum": 0,
                "maximum": 5,
                "description": "foxglove.LogLevel: 0 UNKNOWN, 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL",
            },
            "message": _str("Log message"),
            "name": _str("Process or node name"),
            "file": _str("Filename"),
            "line": {"type": "integer", "minimum": 0, "description": "Line number in the file"},
        },
        "A log message",
        title="foxglove.Log",
    )
    return {
        "foxglove.FrameTransform": frame_transform_schema,
        "foxglove.SceneUpdate": scene_update_schema,
        "foxglove.PosesInFrame": poses_in_frame_schema,
        "foxglove.Log": log_schema,
    }


#: JSON Schemas (inlined, viewer-compatible) by Foxglove schema name; register them under exactly
#: these names with ``encoding="jsonschema"`` so that the built-in panels recognise the topics.
SCHEMAS: dict[str, dict] = _build_schemas()

# --------------------------------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------------------------------

_IDENTITY_Q: Quaternion = (0.0, 0.0, 0.0, 1.0)
_S = math.sqrt(0.5)
#: Rotation turning an arrow's +x direction into +z (rotation of -90 degrees about y).
_X_TO_Z: Quaternion = (0.0, -_S, 0.0, _S)
#: Rotation turning +x into -z (rotation of +90 degrees about y).
_X_TO_MINUS_Z: Quaternion = (0.0, _S, 0.0, _S)
#: Rotation turning +x into +y (rotation of +90 degrees about z).
_X_TO_Y: Quaternion = (0.0, 0.0, _S, _S)


def timestamp(t_ns: int) -> dict:
    """Split integer nanoseconds into a Foxglove ``time`` object.

    Parameters
    ----------
    t_ns : int
        Simulation time in nanoseconds, non-negative. Floats are refused (use integer ns).

    Returns
    -------
    dict
        ``{"sec": int, "nsec": int}`` with ``0 <= nsec < 1e9``.

    Raises
    ------
    TypeError
        If ``t_ns`` is not an integer.
    ValueError
        If ``t_ns`` is negative.
    """
    t = operator.index(t_ns)
    if t < 0:
        raise ValueError(f"timestamp must be non-negative, got {t} ns")
    sec, nsec = divmod(t, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def quaternion_multiply(a: Sequence[float], b: Sequence[float]) -> Quaternion:
    """Hamilton product ``a * b`` of quaternions given as ``(x, y, z, w)``.

    The rotation of the product is ``R(a) @ R(b)``.
    """
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def quaternion_conjugate(q: Sequence[float]) -> Quaternion:
    """Conjugate (inverse, for a unit quaternion) of ``q = (x, y, z, w)``."""
    x, y, z, w = q
    return (-x, -y, -z, w)


def quaternion_from_euler(phi: float, theta: float, psi: float) -> Quaternion:
    """Unit quaternion of the body-to-earth rotation ``R = Rx(phi) @ Ry(theta) @ Rz(psi)``.

    This is the rotation matrix printed in the paper, in exactly this order (not the aerospace
    z-y-x convention): ``q = qx(phi) * qy(theta) * qz(psi)`` with Hamilton products, where
    ``qx(a) = (sin(a/2), 0, 0, cos(a/2))`` and likewise for y and z. A vector ``v_b`` in body
    coordinates has earth coordinates ``R @ v_b``.

    Parameters
    ----------
    phi, theta, psi : float
        Roll, pitch and yaw angles in radians.

    Returns
    -------
    tuple of float
        ``(x, y, z, w)``, as used by ``foxglove.Quaternion``.
    """
    sx, cx = math.sin(0.5 * phi), math.cos(0.5 * phi)
    sy, cy = math.sin(0.5 * theta), math.cos(0.5 * theta)
    sz, cz = math.sin(0.5 * psi), math.cos(0.5 * psi)
    # (qx * qy) * qz expanded.
    return (
        sx * cy * cz + cx * sy * sz,
        cx * sy * cz - sx * cy * sz,
        cx * cy * sz + sx * sy * cz,
        cx * cy * cz - sx * sy * sz,
    )


def rotor_positions(arm_length: float) -> tuple[Point, Point, Point, Point]:
    """Rotor hub positions in the body frame (x forward, y left, z up), rotors 1 to 4.

    Chosen so that a thrust ``f_i`` along +z at rotor ``i`` gives the paper's mixer torques
    ``tau_phi = l (f2 - f1)`` and ``tau_theta = l (f4 - f3)`` (torque ``r x f``, so about +x it is
    ``y f`` and about +y it is ``-x f``):

    - rotor 1 at ``(0, -l, 0)``
    - rotor 2 at ``(0, +l, 0)``
    - rotor 3 at ``(+l, 0, 0)``
    - rotor 4 at ``(-l, 0, 0)``

    Parameters
    ----------
    arm_length : float
        Distance ``l`` from the centre of mass to each rotor, in metres.
    """
    arm = float(arm_length)
    return ((0.0, -arm, 0.0), (0.0, arm, 0.0), (arm, 0.0, 0.0), (-arm, 0.0, 0.0))


def _vec(x: float, y: float, z: float) -> dict:
    return {"x": float(x), "y": float(y), "z": float(z)}


def _quat(q: Sequence[float]) -> dict:
    return {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}


def _pose_dict(position: Sequence[float] = (0.0, 0.0, 0.0), orientation: Sequence[float] = _IDENTITY_Q) -> dict:
    return {"position": _vec(*position), "orientation": _quat(orientation)}


def _rgba(c: Sequence[float]) -> dict:
    r, g, b, a = c
    return {"r": float(r), "g": float(g), "b": float(b), "a": float(a)}


def _entity(t_ns: int, entity_id: str, frame_id: str, *, frame_locked: bool = True, **primitives: list) -> dict:
    entity: dict[str, Any] = {
        "timestamp": timestamp(t_ns),
        "frame_id": frame_id,
        "id": entity_id,
        "lifetime": {"sec": 0, "nsec": 0},
        "frame_locked": frame_locked,
        "metadata": [],
    }
    for name in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
        entity[name] = primitives.pop(name, [])
    if primitives:
        raise TypeError(f"unknown primitive arrays: {sorted(primitives)}")
    return entity


def _arrow(
    position: Sequence[float], orientation: Sequence[float], length: float, diameter: float, color: Sequence[float]
) -> dict:
    head = 0.25 * length
    return {
        "pose": _pose_dict(position, orientation),
        "shaft_length": float(length - head),
        "shaft_diameter": float(diameter),
        "head_length": float(head),
        "head_diameter": float(2.0 * diameter),
        "color": _rgba(color),
    }


# --------------------------------------------------------------------------------------------------
# Message builders
# --------------------------------------------------------------------------------------------------


def frame_transform(
    t_ns: int,
    x: float,
    y: float,
    z: float,
    phi: float,
    theta: float,
    psi: float,
    *,
    parent: str = "world",
    child: str = "base_link",
) -> dict:
    """``foxglove.FrameTransform`` placing the body frame in the world frame.

    Parameters
    ----------
    t_ns : int
        Simulation time in nanoseconds; also the message's own ``timestamp`` field, which the 3D
        panel uses to place the frame.
    x, y, z : float
        Position of the centre of mass in the world frame, metres.
    phi, theta, psi : float
        Attitude angles in radians; rotation ``Rx(phi) @ Ry(theta) @ Rz(psi)``
        (:func:`quaternion_from_euler`).
    parent, child : str
        Frame names.

    Returns
    -------
    dict
        The message.
    """
    return {
        "timestamp": timestamp(t_ns),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": _vec(x, y, z),
        "rotation": _quat(quaternion_from_euler(phi, theta, psi)),
    }


#: Thrust arrows of rotors 1-4: the front rotor's (rotor 3, at +x) red like its disc, the others orange.
FRONT_RED = (0.85, 0.15, 0.15, 0.9)
THRUST_COLORS = ((1.0, 0.6, 0.0, 0.9), (1.0, 0.6, 0.0, 0.9), FRONT_RED, (1.0, 0.6, 0.0, 0.9))


def airframe_scene(
    t_ns: int,
    arm_length: float,
    thrusts: Sequence[float] | None = None,
    *,
    thrust_scale: float = 0.05,
    desired: Sequence[float] | None = None,
    actual: Sequence[float] | None = None,
    frame_id: str = "base_link",
) -> dict:
    """``foxglove.SceneUpdate`` drawing the quadcopter in its body frame.

    Entity ``"airframe"`` (in ``frame_id``, frame-locked) holds two arms (cubes along body x and
    y), a hub (sphere), four rotor discs (cylinders) and, when ``thrusts`` is given, one arrow per
    rotor pointing along body +z with total length ``thrust_scale * thrust`` (a negative thrust
    points along -z with length ``thrust_scale * |thrust|``). Rotor positions, see
    :func:`rotor_positions`:

    - rotor 1 at ``(0, -l, 0)``, rotor 2 at ``(0, +l, 0)`` (``tau_phi = l (f2 - f1)``),
    - rotor 3 at ``(+l, 0, 0)`` (front, drawn red), rotor 4 at ``(-l, 0, 0)``
      (``tau_theta = l (f4 - f3)``).

    When ``desired`` is given, entity ``"desired_attitude"`` is a semi-transparent arrow triad at
    the vehicle (body x red, y green, z blue) oriented by the desired attitude relative to the
    world: its pose in the body frame has orientation ``q(actual)^-1 * q(desired)``.

    Parameters
    ----------
    t_ns : int
        Simulation time in nanoseconds.
    arm_length : float
        Arm length ``l`` in metres; all sizes scale with it.
    thrusts : sequence of 4 float, optional
        Rotor thrusts ``f1..f4`` in newtons.
    thrust_scale : float
        Arrow length per newton, metres.
    desired : (phi_d, theta_d, psi_d), optional
        Desired attitude in radians.
    actual : (phi, theta, psi), optional
        Actual attitude in radians; required with ``desired``.
    frame_id : str
        Body frame name.

    Returns
    -------
    dict
        The message.

    Raises
    ------
    ValueError
        If ``thrusts`` does not have 4 values, or ``desired`` is given without ``actual``.
    """
    arm = float(arm_length)
    rotors = rotor_positions(arm)
    arm_width = 0.08 * arm
    disc_diameter = 0.8 * arm
    disc_height = 0.04 * arm
    disc_z = 0.5 * arm_width + 0.5 * disc_height
    grey = (0.25, 0.25, 0.28, 1.0)
    cubes = [
        {"pose": _pose_dict(), "size": _vec(2.0 * arm, arm_width, arm_width), "color": _rgba(grey)},
        {"pose": _pose_dict(), "size": _vec(arm_width, 2.0 * arm, arm_width), "color": _rgba(grey)},
    ]
    spheres = [{"pose": _pose_dict(), "size": _vec(0.3 * arm, 0.3 * arm, 0.15 * arm), "color": _rgba(grey)}]
    rotor_colors = [
        (0.55, 0.55, 0.6, 0.6),
        (0.55, 0.55, 0.6, 0.6),
        (0.85, 0.15, 0.15, 0.6),  # rotor 3 is at +x, the front
        (0.55, 0.55, 0.6, 0.6),
    ]
    cylinders = [
        {
            "pose": _pose_dict((rx, ry, rz + disc_z)),
            "size": _vec(disc_diameter, disc_diameter, disc_height),
            "bottom_scale": 1.0,
            "top_scale": 1.0,
            "color": _rgba(c),
        }
        for (rx, ry, rz), c in zip(rotors, rotor_colors, strict=True)
    ]
    arrows = []
    if thrusts is not None:
        fs = [float(f) for f in thrusts]
        if len(fs) != 4:
            raise ValueError(f"thrusts must have 4 values, got {len(fs)}")
        for i, ((rx, ry, rz), f) in enumerate(zip(rotors, fs, strict=True)):
            length = float(thrust_scale) * abs(f)
            arrows.append(
                _arrow(
                    (rx, ry, rz + disc_z + 0.5 * disc_height),
                    _X_TO_Z if f >= 0.0 else _X_TO_MINUS_Z,
                    length,
                    0.05 * arm,
                    THRUST_COLORS[i],
                )
            )
    entities = [_entity(t_ns, "airframe", frame_id, arrows=arrows, cubes=cubes, spheres=spheres, cylinders=cylinders)]
    if desired is not None:
        if actual is None:
            raise ValueError("desired attitude needs the actual attitude (actual=(phi, theta, psi))")
        q_rel = quaternion_multiply(
            quaternion_conjugate(quaternion_from_euler(*actual)), quaternion_from_euler(*desired)
        )
        length = 1.3 * arm
        triad = [
            _arrow((0.0, 0.0, 0.0), quaternion_multiply(q_rel, axis), length, 0.03 * arm, color)
            for axis, color in (
                (_IDENTITY_Q, (1.0, 0.2, 0.2, 0.45)),
                (_X_TO_Y, (0.2, 1.0, 0.2, 0.45)),
                (_X_TO_Z, (0.3, 0.4, 1.0, 0.45)),
            )
        ]
        entities.append(_entity(t_ns, "desired_attitude", frame_id, arrows=triad))
    return {"deletions": [], "entities": entities}


def path_message(t_ns: int, points: Iterable[Sequence[float]], frame_id: str = "world") -> dict:
    """``foxglove.PosesInFrame`` through ``points`` with identity orientations.

    Parameters
    ----------
    t_ns : int
        Simulation time in nanoseconds.
    points : iterable of (x, y, z)
        Positions in ``frame_id``, metres.
    frame_id : str
        Frame of the positions.

    Returns
    -------
    dict
        The message.
    """
    return {
        "timestamp": timestamp(t_ns),
        "frame_id": frame_id,
        "poses": [_pose_dict(p) for p in points],
    }


def line_scene(
    t_ns: int,
    entity_id: str,
    points: Iterable[Sequence[float]],
    *,
    color: Sequence[float] = (0.2, 0.6, 1.0, 1.0),
    thickness: float = 0.02,
    frame_id: str = "world",
) -> dict:
    """``foxglove.SceneUpdate`` with one entity holding one LINE_STRIP through ``points``.

    Parameters
    ----------
    t_ns : int
        Simulation time in nanoseconds.
    entity_id : str
        Entity id; a later message with the same id replaces it.
    points : iterable of (x, y, z)
        Vertices in ``frame_id``, metres.
    color : (r, g, b, a)
        Line colour, components in 0..1.
    thickness : float
        Line thickness in metres (not scale invariant).
    frame_id : str
        Frame of the points.

    Returns
    -------
    dict
        The message.
    """
    line = {
        "type": 0,
        "pose": _pose_dict(),
        "thickness": float(thickness),
        "scale_invariant": False,
        "points": [_vec(*p) for p in points],
        "color": _rgba(color),
        "colors": [],
        "indices": [],
    }
    return {"deletions": [], "entities": [_entity(t_ns, entity_id, frame_id, lines=[line])]}


def log_message(t_ns: int, level: int, name: str, message: str, file: str = "", line: int = 0) -> dict:
    """``foxglove.Log`` message.

    Parameters
    ----------
    t_ns : int
        Simulation time in nanoseconds.
    level : int
        ``foxglove.LogLevel``: 0 UNKNOWN, 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL
        (see :data:`LOG_LEVELS`).
    name : str
        Source (FMU instance or ``master``).
    message : str
        Text.
    file : str
        Source file, if any.
    line : int
        Line number in ``file``, 0 if unknown.

    Returns
    -------
    dict
        The message.

    Raises
    ------
    ValueError
        If ``level`` is not 0..5 or ``line`` is negative.
    """
    lvl = operator.index(level)
    if not 0 <= lvl <= 5:
        raise ValueError(f"log level must be 0..5, got {lvl}")
    ln = operator.index(line)
    if ln < 0:
        raise ValueError(f"line must be non-negative, got {ln}")
    return {
        "timestamp": timestamp(t_ns),
        "level": lvl,
        "message": str(message),
        "name": str(name),
        "file": str(file),
        "line": ln,
    }


class PathEncoder:
    """The last ``maxlen`` points of a path as a ``foxglove.PosesInFrame``, each point encoded once.

    ``encode(t_ns)`` gives the bytes of ``dumps(path_message(t_ns, points))`` for the points
    appended so far (the oldest dropped beyond ``maxlen``), decoded to the same JSON; the cost of
    a message is a join of the stored poses, not the encoding of ``maxlen`` dicts (a path of 2000
    points: 0.1 ms instead of about 12 ms with dicts and orjson, 45 ms with ``json.dumps``, which
    made a long run slower as its path filled).

    Raises ValueError in :meth:`append` for a non-finite coordinate.
    """

    __slots__ = ("_poses", "_head")

    def __init__(self, maxlen: int, frame_id: str = "world"):
        self._poses: deque[bytes] = deque(maxlen=maxlen)
        self._head = b',"frame_id":' + orjson.dumps(str(frame_id)) + b',"poses":['

    def append(self, x: float, y: float, z: float) -> None:
        x, y, z = float(x), float(y), float(z)
        if not math.isfinite(x + y + z):
            raise ValueError(f"path point ({x}, {y}, {z}) is not finite")
        self._poses.append(orjson.dumps(_pose_dict((x, y, z))))

    def __len__(self) -> int:
        return len(self._poses)

    def encode(self, t_ns: int) -> bytes:
        """The ``foxglove.PosesInFrame`` message at simulation time ``t_ns`` [ns] as JSON bytes."""
        return b'{"timestamp":' + orjson.dumps(timestamp(t_ns)) + self._head + b",".join(self._poses) + b"]}"


def dumps(obj: Any) -> bytes:
    """Compact UTF-8 JSON for an MCAP message (orjson: shortest round-trip floats).

    Raises
    ------
    ValueError
        If ``obj`` contains NaN or an infinity, which JSON cannot represent.
    """
    data = orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY)
    # orjson writes NaN and infinities as null, as it writes None: only then is the slow check run
    if b"null" in data:
        json.dumps(obj, allow_nan=False)  # raises ValueError for NaN / Infinity
    return data


# --------------------------------------------------------------------------------------------------
# Layouts
# --------------------------------------------------------------------------------------------------


def _path_topic(path: str) -> str | None:
    """Topic of a Foxglove message path (``/topic.field``, ``"/quoted.topic".field``)."""
    path = path.strip()
    if not path:
        return None
    if path.startswith('"'):
        end = path.find('"', 1)
        return path[1:end] if end > 0 else None
    for i, ch in enumerate(path):
        if ch in ".[{":
            return path[:i] or None
    return path


def layout_topics(layout: Mapping[str, Any]) -> set[str]:
    """Every topic a Foxglove / Lichtblick layout references.

    Looks at each panel config in ``configById``: message paths (``paths[].value`` and
    ``xAxisPath.value`` of Plot panels, ``topicPath``), the ``topics`` mapping of 3D panels and
    ``topicToRender`` of Log panels. Numeric plot paths (reference lines) are ignored.

    Parameters
    ----------
    layout : mapping
        A layout as accepted by "Import layout from file".

    Returns
    -------
    set of str
        Topic names.
    """
    topics: set[str] = set()

    def add_path(value: Any) -> None:
        if not isinstance(value, str):
            return
        try:
            float(value)
            return  # reference line
        except ValueError:
            pass
        topic = _path_topic(value)
        if topic:
            topics.add(topic)

    for config in layout.get("configById", {}).values():
        if not isinstance(config, Mapping):
            continue
        for entry in config.get("paths", []) or []:
            if isinstance(entry, Mapping):
                add_path(entry.get("value"))
        x_axis = config.get("xAxisPath")
        if isinstance(x_axis, Mapping):
            add_path(x_axis.get("value"))
        add_path(config.get("topicPath"))
        panel_topics = config.get("topics")
        if isinstance(panel_topics, Mapping):
            topics.update(str(t) for t in panel_topics)
        render = config.get("topicToRender")
        if isinstance(render, str) and render:
            topics.add(render)
    return topics
