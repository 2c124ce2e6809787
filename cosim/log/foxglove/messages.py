"""Foxglove messages as plain dicts, and their JSON encoding (orjson).

The messages follow the Foxglove schemas (:mod:`cosim.log.foxglove.schemas`) and are written to
MCAP with ``encoding="json"``. Times are integer nanoseconds of simulation time. :func:`dumps`
refuses NaN and Infinity, which viewers cannot decode; it encodes with orjson (shortest
round-trip floats, the values of ``float.__repr__`` though spelt differently: ``1e-05`` is
``0.00001``; non-ASCII text as UTF-8, not ``\\u`` escapes). :class:`PathEncoder` keeps a path's
points encoded. Why JSON and not foxglove-sdk's protobuf classes: docs/design.md, "The log's
encoding".
"""

from __future__ import annotations

import json
import math
import operator
from collections import deque
from collections.abc import Iterable, Sequence
from typing import Any

import orjson

from cosim.log.foxglove.geometry import (
    _IDENTITY_Q,
    _X_TO_MINUS_Z,
    _X_TO_Y,
    _X_TO_Z,
    quaternion_conjugate,
    quaternion_from_euler,
    quaternion_multiply,
    rotor_positions,
)

Color = tuple[float, float, float, float]

#: ``foxglove.LogLevel`` values by name.
LOG_LEVELS: dict[str, int] = {"UNKNOWN": 0, "DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4, "FATAL": 5}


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


#: The scene's defaults, which :class:`AirframeEncoder` draws with too: arrow metres per newton, the body frame.
THRUST_SCALE, BODY_FRAME = 0.05, "base_link"


def airframe_scene(
    t_ns: int,
    arm_length: float,
    thrusts: Sequence[float] | None = None,
    *,
    thrust_scale: float = THRUST_SCALE,
    desired: Sequence[float] | None = None,
    actual: Sequence[float] | None = None,
    frame_id: str = BODY_FRAME,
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
    cubes, spheres, cylinders = _airframe_body(arm)
    return _airframe(t_ns, arm, (cubes, spheres, cylinders), thrusts, thrust_scale, desired, actual, frame_id)


def _disc(arm: float) -> tuple[float, float]:
    """A rotor disc's height and the height of its centre above the arms."""
    disc_height = 0.04 * arm
    return disc_height, 0.5 * (0.08 * arm) + 0.5 * disc_height


def _airframe_body(arm: float) -> tuple[list, list, list]:
    """What of the airframe depends on the arm length alone: the arms (cubes), the hub (a
    sphere) and the rotor discs (cylinders)."""
    rotors = rotor_positions(arm)
    arm_width = 0.08 * arm
    disc_diameter = 0.8 * arm
    disc_height, disc_z = _disc(arm)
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
    return cubes, spheres, cylinders


def _airframe(t_ns, arm, body, thrusts, thrust_scale, desired, actual, frame_id) -> dict:
    """:func:`airframe_scene` from the airframe's ``body`` (:func:`_airframe_body`, or its encoded
    parts): the thrust arrows and the desired attitude's triad added."""
    cubes, spheres, cylinders = body
    arrows = []
    if thrusts is not None:
        fs = [float(f) for f in thrusts]
        if len(fs) != 4:
            raise ValueError(f"thrusts must have 4 values, got {len(fs)}")
        disc_height, disc_z = _disc(arm)
        for i, ((rx, ry, rz), f) in enumerate(zip(rotor_positions(arm), fs, strict=True)):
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


class AirframeEncoder:
    """``dumps(airframe_scene(t_ns, arm, thrusts, desired=..., actual=...))``, the same bytes, with
    the parts that depend on the arm length alone (arms, hub, rotor discs and their colours)
    encoded once per arm length (``orjson.Fragment``): about half of a scene message.

    Raises ValueError as :func:`dumps` does for a non-finite value.
    """

    __slots__ = ("_arm", "_body")

    def __init__(self):
        self._arm: float | None = None
        self._body: tuple | None = None

    def encode(self, t_ns: int, arm_length: float, thrusts=None, *, desired=None, actual=None) -> bytes:
        arm = float(arm_length)
        if self._body is None or arm != self._arm:
            self._body = tuple(orjson.Fragment(orjson.dumps(part)) for part in _airframe_body(arm))
            self._arm = arm
        data = orjson.dumps(_airframe(t_ns, arm, self._body, thrusts, THRUST_SCALE, desired, actual, BODY_FRAME))
        if b"null" in data:  # a non-finite value: refused with dumps's own error
            return dumps(airframe_scene(t_ns, arm, thrusts, desired=desired, actual=actual))
        return data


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
