"""Tests for cosim.log.foxglove: viewer-compatible schemas, message builders, geometry and the layout."""

from __future__ import annotations

import json
import math
import random
from pathlib import Path

import numpy as np
import pytest

from cosim.log import foxglove as fx

from .helpers import require

LAYOUT_PATH = Path(__file__).resolve().parents[1] / "cosim" / "layouts" / "quadcopter.json"

#: Topics the recorder writes (the logging contract).
LOG_TOPICS = {
    "/trajectory/outputs",
    "/posture/inputs",
    "/posture/outputs",
    "/attitude/inputs",
    "/attitude/outputs",
    "/plant/inputs",
    "/plant/outputs",
    "/tf",
    "/scene",
    "/path/flown",
    "/path/desired",
    "/log",
}

#: Topics the shipped layout is meant to reference.
LAYOUT_EXPECTED = {
    "/plant/outputs",
    "/trajectory/outputs",
    "/posture/outputs",
    "/attitude/outputs",
    "/scene",
    "/path/flown",
    "/path/desired",
    "/log",
}

OUTPUT_FIELDS = {
    "/plant/outputs": set(
        "x y z vx vy vz phi theta psi phi_dot theta_dot psi_dot F tau_phi tau_theta tau_psi power energy".split()
    ),
    "/trajectory/outputs": {"x_d", "y_d", "z_d", "psi_d", "psi_d1", "psi_d2"}
    | {f"{a}_d{i}" for a in "xyz" for i in range(1, 5)},
    "/posture/outputs": set(
        "F phi_d theta_d psi_d phi_d1 theta_d1 psi_d1 phi_d2 theta_d2 psi_d2 r_x r_y r_z guard t_ss_min "
        "t_sample".split()
    ),
    "/attitude/outputs": set(
        "w1 w2 w3 w4 tau_phi tau_theta tau_psi saturated k1_phi k2_phi k1_theta k2_theta k1_psi k2_psi".split()
    ),
}

T_NS = 12_345_678_901


# ------------------------------------------------------------------------------------------------
# Schemas
# ------------------------------------------------------------------------------------------------


def _walk(schema, path="$"):
    """Yield (path, subschema) for every subschema."""
    yield path, schema
    if isinstance(schema, dict):
        for name, sub in schema.get("properties", {}).items():
            yield from _walk(sub, f"{path}.{name}")
        if "items" in schema:
            yield from _walk(schema["items"], f"{path}[]")


def _all_keys(obj):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield k
            yield from _all_keys(v)
    elif isinstance(obj, list):
        for v in obj:
            yield from _all_keys(v)


def test_schema_names():
    assert set(fx.SCHEMAS) == {
        "foxglove.FrameTransform",
        "foxglove.SceneUpdate",
        "foxglove.PosesInFrame",
        "foxglove.Log",
    }


@pytest.mark.parametrize("name", sorted(fx.SCHEMAS))
def test_schema_is_viewer_compatible(name):
    schema = fx.SCHEMAS[name]
    assert schema["type"] == "object"
    assert schema.get("title") == name
    keys = set(_all_keys(schema))
    for forbidden in ("$ref", "oneOf", "anyOf", "allOf", "$defs", "definitions"):
        assert forbidden not in keys, forbidden
    assert "null" not in json.dumps(schema)
    for path, sub in _walk(schema):
        assert isinstance(sub, dict), path
        assert "type" in sub, f"{path} has no type"
        assert isinstance(sub["type"], str), f"{path}: union type {sub['type']!r}"
        if sub["type"] == "object":
            assert sub.get("properties"), f"{path}: object without properties"
            assert set(sub.get("required", [])) <= set(sub["properties"]), path
        if sub["type"] == "array":
            assert "items" in sub, path
    json.dumps(schema, allow_nan=False)


def test_schema_timestamps_and_log_level():
    for name in ("foxglove.FrameTransform", "foxglove.PosesInFrame", "foxglove.Log"):
        ts = fx.SCHEMAS[name]["properties"]["timestamp"]
        assert ts["type"] == "object"
        assert ts["properties"]["sec"]["type"] == "integer"
        assert ts["properties"]["nsec"]["type"] == "integer"
    assert fx.SCHEMAS["foxglove.Log"]["properties"]["level"]["type"] == "integer"
    entity = fx.SCHEMAS["foxglove.SceneUpdate"]["properties"]["entities"]["items"]
    assert set(entity["required"]) == {
        "timestamp",
        "frame_id",
        "id",
        "lifetime",
        "frame_locked",
        "metadata",
        "arrows",
        "cubes",
        "spheres",
        "cylinders",
        "lines",
        "triangles",
        "texts",
        "models",
    }


# ------------------------------------------------------------------------------------------------
# Builders validate
# ------------------------------------------------------------------------------------------------


def _messages():
    return [
        ("foxglove.FrameTransform", fx.frame_transform(T_NS, 1.0, -2.0, 3.0, 0.1, -0.2, 0.3)),
        ("foxglove.SceneUpdate", fx.airframe_scene(T_NS, 0.225)),
        ("foxglove.SceneUpdate", fx.airframe_scene(T_NS, 0.225, [1.0, 2.0, 3.0, 4.0])),
        (
            "foxglove.SceneUpdate",
            fx.airframe_scene(
                T_NS, 0.225, [1.0, 2.0, 3.0, -4.0], thrust_scale=0.1, desired=(0.1, 0.2, 0.3), actual=(0.0, 0.1, -0.2)
            ),
        ),
        (
            "foxglove.SceneUpdate",
            fx.line_scene(
                T_NS, "desired_path", [(0, 0, 0), (1, 2, 3), (2, 2, 2)], color=(1.0, 0.5, 0.0, 0.8), thickness=0.01
            ),
        ),
        ("foxglove.SceneUpdate", fx.line_scene(0, "empty", [])),
        ("foxglove.PosesInFrame", fx.path_message(T_NS, [(0.0, 0.0, 0.0), (1.0, 1.0, 1.0)])),
        ("foxglove.PosesInFrame", fx.path_message(0, [])),
        ("foxglove.Log", fx.log_message(T_NS, 3, "plant", "hello", file="plant.c", line=42)),
        ("foxglove.Log", fx.log_message(0, fx.LOG_LEVELS["FATAL"], "master", "boom")),
    ]


@pytest.mark.parametrize("name,msg", _messages())
def test_messages_validate(name, msg):
    jsonschema = require("jsonschema")
    jsonschema.validate(msg, fx.SCHEMAS[name], cls=jsonschema.Draft7Validator)
    # Every required field present everywhere (Draft 7 checks it), and the JSON round-trips.
    assert json.loads(fx.dumps(msg)) == msg


@pytest.mark.parametrize("name,msg", _messages())
def test_messages_have_all_schema_fields(name, msg):
    """Messages carry every property of the schema (no reliance on defaults)."""

    def check(schema, value, path):
        if schema["type"] == "object":
            assert set(value) == set(schema["properties"]), path
            for k, sub in schema["properties"].items():
                check(sub, value[k], f"{path}.{k}")
        elif schema["type"] == "array":
            for i, item in enumerate(value):
                check(schema["items"], item, f"{path}[{i}]")

    check(fx.SCHEMAS[name], msg, "$")


def test_scene_entities_complete():
    scene = fx.airframe_scene(T_NS, 0.2, [1, 1, 1, 1], desired=(0, 0, 0), actual=(0, 0, 0))
    assert scene["deletions"] == []
    ids = [e["id"] for e in scene["entities"]]
    assert ids == ["airframe", "desired_attitude"]
    for e in scene["entities"]:
        assert e["frame_id"] == "base_link"
        assert e["frame_locked"] is True
        assert e["metadata"] == []
        assert e["lifetime"] == {"sec": 0, "nsec": 0}
        assert e["timestamp"] == {"sec": 12, "nsec": 345_678_901}
        for key in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts", "models"):
            assert isinstance(e[key], list)
    air = scene["entities"][0]
    assert len(air["cylinders"]) == 4
    assert len(air["cubes"]) == 2
    assert len(air["arrows"]) == 4
    assert fx.airframe_scene(0, 0.2)["entities"][0]["arrows"] == []
    assert len(fx.airframe_scene(0, 0.2)["entities"]) == 1


def test_airframe_argument_errors():
    with pytest.raises(ValueError):
        fx.airframe_scene(0, 0.2, [1.0, 2.0, 3.0])
    with pytest.raises(ValueError):
        fx.airframe_scene(0, 0.2, desired=(0.1, 0.0, 0.0))


def test_line_scene():
    pts = [(0.0, 0.0, 0.0), (1.0, 2.0, 3.0)]
    msg = fx.line_scene(T_NS, "p", pts, color=(0.1, 0.2, 0.3, 0.4), thickness=0.05, frame_id="world")
    (entity,) = msg["entities"]
    assert entity["id"] == "p" and entity["frame_id"] == "world"
    (line,) = entity["lines"]
    assert line["type"] == 0
    assert line["thickness"] == 0.05
    assert [(p["x"], p["y"], p["z"]) for p in line["points"]] == pts
    assert line["color"] == {"r": 0.1, "g": 0.2, "b": 0.3, "a": 0.4}


def test_path_message():
    msg = fx.path_message(T_NS, [(1, 2, 3), (4, 5, 6)])
    assert msg["frame_id"] == "world"
    assert [p["position"] for p in msg["poses"]] == [{"x": 1.0, "y": 2.0, "z": 3.0}, {"x": 4.0, "y": 5.0, "z": 6.0}]
    assert all(p["orientation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0} for p in msg["poses"])


def test_log_message():
    msg = fx.log_message(T_NS, 2, "posture", "text")
    assert msg == {
        "timestamp": {"sec": 12, "nsec": 345_678_901},
        "level": 2,
        "message": "text",
        "name": "posture",
        "file": "",
        "line": 0,
    }
    with pytest.raises(ValueError):
        fx.log_message(0, 6, "x", "y")


def test_frame_transform():
    msg = fx.frame_transform(T_NS, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0)
    assert msg["timestamp"] == {"sec": 12, "nsec": 345_678_901}
    assert msg["parent_frame_id"] == "world" and msg["child_frame_id"] == "base_link"
    assert msg["translation"] == {"x": 1.0, "y": 2.0, "z": 3.0}
    assert msg["rotation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    msg = fx.frame_transform(0, 0, 0, 0, 0.1, 0.2, 0.3, parent="map", child="body")
    q = fx.quaternion_from_euler(0.1, 0.2, 0.3)
    assert (msg["parent_frame_id"], msg["child_frame_id"]) == ("map", "body")
    assert [msg["rotation"][k] for k in "xyzw"] == list(q)


def test_timestamp():
    assert fx.timestamp(0) == {"sec": 0, "nsec": 0}
    assert fx.timestamp(999_999_999) == {"sec": 0, "nsec": 999_999_999}
    assert fx.timestamp(1_000_000_000) == {"sec": 1, "nsec": 0}
    assert fx.timestamp(np.int64(2_500_000_000)) == {"sec": 2, "nsec": 500_000_000}
    assert type(fx.timestamp(np.int64(5))["sec"]) is int
    with pytest.raises(ValueError):
        fx.timestamp(-1)
    with pytest.raises(TypeError):
        fx.timestamp(1.5)


def test_dumps():
    assert fx.dumps({"a": 1, "b": [1.5, "x"]}) == b'{"a":1,"b":[1.5,"x"]}'
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises(ValueError):
            fx.dumps({"v": bad})
    with pytest.raises(ValueError):
        fx.dumps(fx.frame_transform(0, math.nan, 0, 0, 0, 0, 0))


def test_dumps_writes_null_only_for_none():
    # orjson writes NaN as null: dumps checks whenever "null" appears, and lets None and text pass
    assert fx.dumps({"a": None, "m": "null is text"}) == b'{"a":null,"m":"null is text"}'
    with pytest.raises(ValueError):
        fx.dumps({"m": "null", "v": [1.0, math.nan]})
    assert json.loads(fx.dumps({"v": 1e-5, "w": 2.5e-7, "x": 0.1})) == {"v": 1e-5, "w": 2.5e-7, "x": 0.1}


def test_path_encoder_gives_the_path_message_of_its_last_points():
    rng = random.Random(3)
    points = [(rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(0, 3)) for _ in range(40)]
    enc = fx.PathEncoder(25)
    assert json.loads(enc.encode(0)) == fx.path_message(0, [])
    for i, p in enumerate(points):
        enc.append(*p)
        t_ns = 1_000_000_000 * i + 123
        assert json.loads(enc.encode(t_ns)) == fx.path_message(t_ns, points[max(0, i - 24) : i + 1])
    assert len(enc) == 25
    jsonschema = require("jsonschema")
    jsonschema.validate(json.loads(enc.encode(5)), fx.SCHEMAS["foxglove.PosesInFrame"], cls=jsonschema.Draft7Validator)
    with pytest.raises(ValueError):
        enc.append(0.0, math.nan, 0.0)
    assert len(enc) == 25


# ------------------------------------------------------------------------------------------------
# The schemas against foxglove-sdk's definitions of the same messages
# ------------------------------------------------------------------------------------------------


def _varint(b: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        byte = b[i]
        i += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, i
        shift += 7


def _pb_fields(b: bytes):
    """(field number, value) of a protobuf message's bytes (varints as int, the rest as bytes)."""
    i = 0
    while i < len(b):
        key, i = _varint(b, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(b, i)
        elif wire == 2:
            n, i = _varint(b, i)
            value, i = b[i : i + n], i + n
        elif wire in (1, 5):
            n = 8 if wire == 1 else 4
            value, i = b[i : i + n], i + n
        else:
            raise ValueError(f"wire type {wire}")
        yield number, value


def _sdk_types(descriptor_set: bytes) -> tuple[dict, dict]:
    """Messages ``{".pkg.Name": [(field, type, label, type_name)]}`` and enums ``{".pkg.Name": [numbers]}``
    of a protobuf FileDescriptorSet (descriptor.proto's field numbers)."""
    messages, enums = {}, {}

    def enum(data, prefix):
        name = next(v.decode() for n, v in _pb_fields(data) if n == 1)
        values = [dict(_pb_fields(v)).get(2, 0) for n, v in _pb_fields(data) if n == 2]
        enums[f"{prefix}.{name}"] = values

    def message(data, prefix):
        name = next(v.decode() for n, v in _pb_fields(data) if n == 1)
        full = f"{prefix}.{name}"
        fields = []
        for n, v in _pb_fields(data):
            if n == 2:
                f = dict(_pb_fields(v))
                fields.append((f[1].decode(), f.get(5), f.get(4), f.get(6, b"").decode()))
            elif n == 3:
                message(v, full)
            elif n == 4:
                enum(v, full)
        messages[full] = fields

    for n, file in _pb_fields(descriptor_set):
        if n == 1:
            parts = list(_pb_fields(file))
            package = "." + next((v.decode() for k, v in parts if k == 2), "")
            for k, v in parts:
                if k == 4:
                    message(v, package)
                elif k == 5:
                    enum(v, package)
    return messages, enums


_PB_NUMBER, _PB_BOOL, _PB_STRING, _PB_MESSAGE, _PB_BYTES, _PB_ENUM, _PB_REPEATED = {1, 2}, 8, 9, 11, 12, 14, 3
_PB_TIMES = (".google.protobuf.Timestamp", ".google.protobuf.Duration")


def _compare(schema: dict, type_name: str, messages: dict, enums: dict, where: str) -> list[str]:
    """Where the JSON Schema of an object differs from the SDK's protobuf message ``type_name``."""
    problems = []
    props = schema["properties"]
    if type_name in _PB_TIMES:  # JSON has sec / nsec where protobuf has seconds / nanos
        if set(props) != {"sec", "nsec"} or any(p["type"] != "integer" for p in props.values()):
            problems.append(f"{where}: a time is {{sec, nsec}} integers")
        return problems
    sdk = {name: (kind, label, ref) for name, kind, label, ref in messages[type_name]}
    if set(props) != set(sdk):
        problems.append(f"{where}: fields {sorted(props)} != SDK {sorted(sdk)}")
    for name in sorted(set(props) & set(sdk)):
        kind, label, ref = sdk[name]
        prop, at = props[name], f"{where}.{name}"
        if label == _PB_REPEATED:
            if prop.get("type") != "array":
                problems.append(f"{at}: repeated in the SDK, not an array")
                continue
            prop = prop["items"]
        expected = (
            "number"
            if kind in _PB_NUMBER
            else "boolean"
            if kind == _PB_BOOL
            else "string"
            if kind in (_PB_STRING, _PB_BYTES)
            else "object"
            if kind == _PB_MESSAGE
            else "integer"
        )
        if prop.get("type") != expected:
            problems.append(f"{at}: {prop.get('type')} where the SDK's type {kind} is {expected}")
        elif kind == _PB_BYTES and prop.get("contentEncoding") != "base64":
            problems.append(f"{at}: bytes are base64 text")
        elif kind == _PB_ENUM and (prop.get("minimum"), prop.get("maximum")) != (min(enums[ref]), max(enums[ref])):
            problems.append(f"{at}: range {prop.get('minimum')}..{prop.get('maximum')} != SDK enum {enums[ref]}")
        elif kind == _PB_MESSAGE:
            problems += _compare(prop, ref, messages, enums, at)
    return problems


@pytest.mark.parametrize(
    "name", ["foxglove.FrameTransform", "foxglove.SceneUpdate", "foxglove.PosesInFrame", "foxglove.Log"]
)
def test_schemas_have_the_fields_of_foxglove_sdk_messages(name):
    """Our JSON Schemas against the protobuf definitions foxglove-sdk ships for the same names.

    foxglove-sdk's Python package gives each message class only ``get_schema()`` (a protobuf
    FileDescriptorSet) and ``encode()`` (protobuf bytes): no JSON Schema and no JSON (cosim.log.foxglove
    docstring). Its definitions are still the reference: same field names, JSON types matching
    the protobuf types, enumerations with the SDK's range, recursively.
    """
    messages_mod = require("foxglove.messages", "foxglove-sdk (the 'live' extra)")
    cls = getattr(messages_mod, name.split(".", 1)[1])
    sdk_schema = cls.get_schema()
    assert (sdk_schema.name, sdk_schema.encoding) == (name, "protobuf")
    messages, enums = _sdk_types(sdk_schema.data)
    assert f".{name}" in messages
    assert _compare(fx.SCHEMAS[name], f".{name}", messages, enums, name) == []


# ------------------------------------------------------------------------------------------------
# Geometry
# ------------------------------------------------------------------------------------------------


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _matrix(q):
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _qdict(d):
    return (d["x"], d["y"], d["z"], d["w"])


def test_quaternion_matches_paper_matrix():
    rng = random.Random(1234)
    for _ in range(500):
        phi, theta, psi = (rng.uniform(-math.pi, math.pi) for _ in range(3))
        q = fx.quaternion_from_euler(phi, theta, psi)
        assert abs(sum(c * c for c in q) - 1.0) < 1e-12
        expected = _rx(phi) @ _ry(theta) @ _rz(psi)
        np.testing.assert_allclose(_matrix(q), expected, rtol=0, atol=1e-12)


def test_quaternion_multiply_composes_rotations():
    rng = random.Random(7)
    for _ in range(100):
        a = fx.quaternion_from_euler(*(rng.uniform(-3, 3) for _ in range(3)))
        b = fx.quaternion_from_euler(*(rng.uniform(-3, 3) for _ in range(3)))
        np.testing.assert_allclose(_matrix(fx.quaternion_multiply(a, b)), _matrix(a) @ _matrix(b), atol=1e-12)
        np.testing.assert_allclose(_matrix(fx.quaternion_conjugate(a)), _matrix(a).T, atol=1e-12)


def _arrow_direction(arrow):
    return _matrix(_qdict(arrow["pose"]["orientation"])) @ np.array([1.0, 0.0, 0.0])


@pytest.mark.parametrize("scale", [0.05, 0.1])
def test_thrust_arrows(scale):
    arm = 0.225
    thrusts = [1.0, 2.5, 4.0, 0.0]
    scene = fx.airframe_scene(0, arm, thrusts, thrust_scale=scale)
    arrows = scene["entities"][0]["arrows"]
    rotors = fx.rotor_positions(arm)
    assert len(arrows) == 4
    for arrow, f, (rx, ry, _) in zip(arrows, thrusts, rotors, strict=True):
        assert arrow["shaft_length"] + arrow["head_length"] == pytest.approx(scale * f, abs=1e-15)
        assert arrow["shaft_length"] >= 0 and arrow["head_length"] >= 0
        np.testing.assert_allclose(_arrow_direction(arrow), [0.0, 0.0, 1.0], atol=1e-12)
        pos = arrow["pose"]["position"]
        assert (pos["x"], pos["y"]) == pytest.approx((rx, ry))
        assert pos["z"] >= 0.0


def test_negative_thrust_arrow_points_down():
    arrows = fx.airframe_scene(0, 0.2, [-2.0, 0.0, 0.0, 0.0], thrust_scale=0.05)["entities"][0]["arrows"]
    assert arrows[0]["shaft_length"] + arrows[0]["head_length"] == pytest.approx(0.1)
    np.testing.assert_allclose(_arrow_direction(arrows[0]), [0.0, 0.0, -1.0], atol=1e-12)


def test_rotor_positions_give_paper_torques():
    arm = 0.3
    rng = random.Random(3)
    discs = fx.airframe_scene(0, arm)["entities"][0]["cylinders"]
    positions = [np.array([c["pose"]["position"][k] for k in "xyz"]) for c in discs]
    for p, r in zip(positions, fx.rotor_positions(arm), strict=True):
        assert (p[0], p[1]) == pytest.approx(r[:2])
        assert math.hypot(p[0], p[1]) == pytest.approx(arm)
    for _ in range(50):
        f = [rng.uniform(0.0, 10.0) for _ in range(4)]
        tau = sum(np.cross(p, [0.0, 0.0, fi]) for p, fi in zip(positions, f, strict=True))
        assert tau[0] == pytest.approx(arm * (f[1] - f[0]), abs=1e-12)
        assert tau[1] == pytest.approx(arm * (f[3] - f[2]), abs=1e-12)
        assert tau[2] == pytest.approx(0.0, abs=1e-12)


def test_desired_attitude_orientation_in_world():
    rng = random.Random(11)
    for _ in range(50):
        actual = tuple(rng.uniform(-1, 1) for _ in range(3))
        desired = tuple(rng.uniform(-1, 1) for _ in range(3))
        scene = fx.airframe_scene(0, 0.2, desired=desired, actual=actual)
        entity = scene["entities"][1]
        assert entity["id"] == "desired_attitude"
        assert entity["frame_id"] == "base_link"
        r_actual = _matrix(fx.quaternion_from_euler(*actual))
        r_desired = _rx(desired[0]) @ _ry(desired[1]) @ _rz(desired[2])
        triad = entity["arrows"]
        assert len(triad) == 3
        for arrow, axis in zip(triad, np.eye(3), strict=True):
            # body-frame direction, mapped to the world by the actual attitude
            np.testing.assert_allclose(r_actual @ _arrow_direction(arrow), r_desired @ axis, atol=1e-12)
            assert arrow["color"]["a"] < 1.0


# ------------------------------------------------------------------------------------------------
# Layout
# ------------------------------------------------------------------------------------------------


def _layout():
    return json.loads(LAYOUT_PATH.read_text())


def test_layout_structure():
    layout = _layout()
    assert set(layout) == {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    cfg = layout["configById"]
    three_d = [k for k in cfg if k.startswith("3D!")]
    assert three_d == ["3D!quadcopter"]
    panel = cfg["3D!quadcopter"]
    assert panel["followTf"] == "base_link"
    for topic in ("/scene", "/path/flown", "/path/desired"):
        assert panel["topics"][topic]["visible"] is True
    assert any(k.startswith("RosOut!") and v["topicToRender"] == "/log" for k, v in cfg.items())
    for key, value in cfg.items():
        if key.startswith("Plot!"):
            assert value["paths"]
            for p in value["paths"]:
                assert set(p) >= {"value", "enabled", "timestampMethod"}
                assert p["enabled"] is True and p["timestampMethod"] == "receiveTime"

    # every panel in the mosaic tree is configured and vice versa
    def leaves(node):
        if isinstance(node, str):
            return [node]
        return leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(cfg)


def test_layout_topics_of_shipped_layout():
    topics = fx.layout_topics(_layout())
    assert topics == LAYOUT_EXPECTED
    assert topics <= LOG_TOPICS


def test_layout_plot_fields_exist():
    for config in _layout()["configById"].values():
        for p in config.get("paths", []):
            topic, _, field = p["value"].partition(".")
            assert field in OUTPUT_FIELDS[topic], p["value"]


def test_layout_topics_parsing():
    layout = {
        "configById": {
            "Plot!a": {
                "paths": [
                    {"value": "/a.b.c"},
                    {"value": '"/quoted.topic".x'},
                    {"value": "/arr[0].v"},
                    {"value": "/f{id==1}.v"},
                    {"value": "1.5"},
                    {"value": ""},
                ]
            },
            "3D!b": {"topics": {"/t1": {"visible": True}}},
            "RosOut!c": {"topicToRender": "/rosout"},
            "RawMessages!d": {"topicPath": "/raw.field"},
        }
    }
    assert fx.layout_topics(layout) == {"/a", "/quoted.topic", "/arr", "/f", "/t1", "/rosout", "/raw"}


def test_the_airframe_encoder_writes_the_scene_of_airframe_scene(monkeypatch):
    """The recorder's /scene messages come from AirframeEncoder, which encodes the airframe's
    parts that depend on the arm alone once: the bytes must stay those of the message builder,
    also when the arm length changes between messages, and a non-finite value is refused."""
    enc = fx.AirframeEncoder()
    cases = [
        (0, 0.225, None, None, None),
        (20_000_000, 0.225, [1.0, 2.0, -3.0, 4.5], None, None),
        (40_000_000, 0.225, [1.0, 2.0, 3.0, 4.0], (0.1, -0.2, 0.3), (0.0, 0.05, 0.7)),
        (60_000_000, 0.3, [0.0, 0.0, 0.0, 0.0], (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),  # another arm
        (80_000_000, 0.225, [1e-7, 2.0, 3.0, 4.0], (0.1, 0.2, 0.3), (0.3, 0.2, 0.1)),  # and back
    ]
    expected = [fx.dumps(fx.airframe_scene(t, a, f, desired=d, actual=q)) for t, a, f, d, q in cases]
    from cosim.log.foxglove import messages

    def builder_called(*args, **kwargs):
        raise AssertionError("a finite scene took the builder's way, not the encoder's")

    with monkeypatch.context() as m:
        m.setattr(messages, "airframe_scene", builder_called)
        for (t, arm, thrusts, desired, actual), want in zip(cases, expected):
            assert enc.encode(t, arm, thrusts, desired=desired, actual=actual) == want
    with pytest.raises(ValueError):
        enc.encode(0, 0.225, [1.0, float("nan"), 3.0, 4.0])
    with pytest.raises(ValueError):
        enc.encode(0, float("inf"), None)
