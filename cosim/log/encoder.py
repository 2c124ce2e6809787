"""The log's messages: :class:`Encoder` turns the values of a run into them and hands them to an
mcap ``Writer``.

The channels of :mod:`cosim.log.recorder` (``/<instance>/outputs`` and ``inputs`` with their JSON
Schemas, the 3D scene and paths, ``/log``, ``/events``), the JSON encoding, a chunk per
``flush_interval`` of simulated time. It reads the values from arrays it was given once; whoever
fills those arrays decides where the work runs: the recorder in the simulation's process
(``--log-writer inline``) or the log writer process (:mod:`cosim.log.writer`). :func:`plan_of`
(a :class:`Plan`) is everything it needs to know of a run, as plain data that crosses to that process.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass

import orjson

from cosim.log import foxglove
from cosim.util.units import NS

PATH_POINTS = 2000


EVENT_SCHEMA = json.dumps(
    {
        "title": "/events",
        "type": "object",
        "properties": {
            "time": {"type": "number", "description": "when it took effect [s]"},
            "scheduled": {"type": "number", "description": "when the scenario asked for it [s]"},
            "variable": {"type": "string", "description": "instance.variable"},
            "value": {"type": "number", "description": "the value set (Booleans 0/1)"},
            "value_text": {"type": "string", "description": "the value set, as text"},
            "ramp": {"type": "number", "description": "ramp duration [s] (0: a step)"},
        },
    }
).encode()


#: JSON Schema type of each FMI 2 type (Enumeration values are their integers).
JSON_TYPES = {
    "Real": "number",
    "Integer": "integer",
    "Enumeration": "integer",
    "Boolean": "boolean",
    "String": "string",
}


FOXGLOVE_SCHEMAS = ("foxglove.FrameTransform", "foxglove.SceneUpdate", "foxglove.PosesInFrame", "foxglove.Log")


def _signal_schema(title: str, names: list[str], types: list[str] | None = None) -> bytes:
    types = types or ["Real"] * len(names)
    schema = {
        "title": title,
        "type": "object",
        "properties": {n: {"type": JSON_TYPES[t]} for n, t in zip(names, types)},
    }
    return json.dumps(schema).encode()


class _Channel:
    """A per-instance JSON channel (encoding, not writing, is the cost of MCAP: docs/pitfalls.md, MCAP 4)."""

    __slots__ = ("id", "names", "topic")

    def __init__(self, writer, topic: str, names: list[str], types: list[str] | None = None):
        self.topic = topic
        self.names = names
        sid = writer.register_schema(
            name=f"cosim{topic.replace('/', '.')}", encoding="jsonschema", data=_signal_schema(topic, names, types)
        )
        self.id = writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)


@dataclass(frozen=True)
class SlotPlan:
    """What the log needs to know of one instance: its name, its numbers of Real outputs and
    inputs, its other ports per kind (FMI type, size), and per kind its channel's field names and
    types (None: no channel)."""

    name: str
    n_out: int
    n_in: int
    outputs_ports: tuple[tuple[str, int], ...]
    inputs_ports: tuple[tuple[str, int], ...]
    outputs: tuple[list[str], list[str]] | None
    inputs: tuple[list[str], list[str]] | None

    def ports(self, kind: str) -> tuple[tuple[str, int], ...]:
        """The other ports (FMI type, size) of ``kind``, ``"outputs"`` or ``"inputs"``."""
        return self.outputs_ports if kind == "outputs" else self.inputs_ports

    def fields(self, kind: str) -> tuple[list[str], list[str]] | None:
        """The channel's (field names, field types) of ``kind``, or None without a channel."""
        return self.outputs if kind == "outputs" else self.inputs


@dataclass(frozen=True)
class Plan:
    """Everything the :class:`Encoder` needs to know of a run, as plain data that crosses to the
    writer process (pickled): the run's times [ns], the periods of the chunks, the scene, the
    paths and their points [ns], the chunk size [bytes], the ``cosim`` metadata record, one
    :class:`SlotPlan` per instance, and the scene's sources (:func:`cosim.log.scene.scene_sources`)."""

    start_ns: int
    stop_ns: int
    flush_ns: int
    scene_ns: int
    path_ns: int
    point_ns: int
    chunk_size: int
    metadata: dict[str, str]
    slots: tuple[SlotPlan, ...]
    scene: dict | None


def plan_of(
    ex,
    scene: dict | None,
    *,
    flush_ns: int,
    scene_ns: int,
    path_ns: int,
    metadata: dict,
    point_ns: int = NS // 10,
    chunk_size: int = 4 * 1024 * 1024,
) -> Plan:
    """The :class:`Plan` of an execution."""
    slots = []
    for s in ex.slots:
        ports, fields = {}, {}
        for kind, others in (("outputs", s.other_outputs), ("inputs", s.other_inputs)):
            ports[kind] = tuple((p.type, len(p.names)) for p in others)
            signals = s.signals(kind)
            fields[kind] = ([n for n, _, _, _ in signals], [t for _, t, _, _ in signals]) if signals else None
        slots.append(
            SlotPlan(
                name=s.name,
                n_out=int(s.outputs.size),
                n_in=int(s.inputs.size),
                outputs_ports=ports["outputs"],
                inputs_ports=ports["inputs"],
                outputs=fields["outputs"],
                inputs=fields["inputs"],
            )
        )
    return Plan(
        start_ns=ex.start_ns,
        stop_ns=ex.stop_ns,
        flush_ns=flush_ns,
        scene_ns=scene_ns,
        path_ns=path_ns,
        point_ns=point_ns,
        chunk_size=chunk_size,
        metadata={k: str(v) for k, v in metadata.items()},
        slots=tuple(slots),
        scene=scene,
    )


class Encoder:
    """The log's messages from the values in ``arrays`` (module docstring).

    Parameters
    ----------
    writer
        An mcap ``Writer`` or anything with its interface (:class:`cosim.log.tee._Tee`).
    plan : Plan
        From :func:`plan_of`.
    arrays : list
        Per instance ``(outputs, inputs, other_outputs, other_inputs)``: the Real arrays and a
        list of arrays per other port, read at each :meth:`sample` of that instance.
    ref, att : (array, indices) or None
        Where the scene reads the reference position and the desired attitude when the vehicle
        is sampled.
    """

    def __init__(self, writer, plan: Plan, arrays: list, ref=None, att=None):
        self.w = writer
        self.plan = plan
        self.arrays = arrays
        self.start_ns = plan.start_ns
        self.stop_ns = plan.stop_ns
        self.flush_ns = plan.flush_ns
        self.scene_ns = plan.scene_ns
        self.path_ns = plan.path_ns
        self.point_ns = plan.point_ns
        self._ref = ref
        self._att = att
        self.messages = 0

    def open(self, after_header=None) -> None:
        """Start the file: header, metadata (then ``after_header()``), schemas and channels."""
        w = self.w
        plan = self.plan
        w.start(profile="", library="quadcopter-cosim")
        if plan.metadata:
            w.add_metadata("cosim", plan.metadata)
        if after_header is not None:
            after_header()
        self._next_flush = self.start_ns + self.flush_ns
        # per instance, the channels it feeds and the arrays they read; the fields of a message
        # are the Real ones first, then Integer, Boolean, String
        self._by_slot = []
        for spec, (outputs, inputs, other_out, other_in) in zip(plan.slots, self.arrays):
            channels = []
            for kind, values, others in (("outputs", outputs, other_out), ("inputs", inputs, other_in)):
                fields = spec.fields(kind)
                if fields:
                    ch = _Channel(w, f"/{spec.name}/{kind}", fields[0], fields[1])
                    ports = spec.ports(kind)
                    channels.append((ch, values, tuple((a, t == "Boolean") for a, (t, _) in zip(others, ports))))
            self._by_slot.append(channels)
        fx = {}
        for name in FOXGLOVE_SCHEMAS:
            fx[name] = w.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(foxglove.SCHEMAS[name]).encode()
            )
        self._log_ch = w.register_channel("/log", "json", fx["foxglove.Log"])
        sc = self._scene = plan.scene
        self._vehicle = sc["vehicle"] if sc is not None else -1
        if sc is not None:
            self._veh_out, self._veh_in = self.arrays[self._vehicle][:2]
            self._tf_ch = w.register_channel("/tf", "json", fx["foxglove.FrameTransform"])
            self._scene_ch = w.register_channel("/scene", "json", fx["foxglove.SceneUpdate"])
            self._flown_ch = w.register_channel("/path/flown", "json", fx["foxglove.PosesInFrame"])
            self._desired_ch = w.register_channel("/path/desired", "json", fx["foxglove.PosesInFrame"])
            self._next_scene = self._next_path = self._next_point = self.start_ns
            # the paths keep their last PATH_POINTS points (every 0.1 s): memory and message
            # size stay flat on long runs, and 200 s of path is more than a viewer shows
            # (each point encoded once: the cost of a path message does not grow as it fills)
            self._flown = foxglove.PathEncoder(PATH_POINTS)
            self._desired = foxglove.PathEncoder(PATH_POINTS)
            self._airframe = foxglove.AirframeEncoder()  # the airframe's fixed parts encoded once
        self._events_ch = None

    # -- messages -------------------------------------------------------------------------------

    def _write(self, channel_id: int, t_ns: int, data: bytes) -> None:
        rel = t_ns - self.start_ns
        self.w.add_message(channel_id, rel, data, rel)
        self.messages += 1

    def _non_finite(self, ch: _Channel, vals: list, t_ns: int) -> None:
        bad = [n for n, v in zip(ch.names, vals) if not math.isfinite(v)]
        if bad:
            raise RecorderError(
                f"non-finite value of {ch.topic} field {bad[0]} at t = {(t_ns - self.start_ns) / NS:g} s"
            )

    def sample(self, index: int, t_ns: int) -> None:
        """The messages of instance ``index`` at ``t_ns`` from its arrays (the hot path of logging)."""
        channels = self._by_slot[index]
        rel = t_ns - self.start_ns
        add = self.w.add_message
        for ch, values, others in channels:
            vals = values.tolist()
            if not math.isfinite(sum(vals)):  # orjson would write null for NaN: refuse instead
                self._non_finite(ch, vals, t_ns)
            if others:  # Integer, Boolean (JSON true/false), String fields after the Real ones
                for arr, is_bool in others:
                    vals += (arr != 0).tolist() if is_bool else arr.tolist()
            # orjson writes the shortest representation that round-trips every double exactly,
            # six times faster than float.__repr__ on 60 fields
            add(ch.id, rel, orjson.dumps(dict(zip(ch.names, vals))), rel)
            self.messages += 1  # counted as written: a later channel of this sample may be refused
        self.after_sample(index, t_ns)

    def after_sample(self, index: int, t_ns: int) -> None:
        """What follows the messages of a sample of instance ``index`` at ``t_ns``: the scene's
        messages when it is the vehicle, the chunk's end when the flush interval is over."""
        if index == self._vehicle:
            self._scene_sample(t_ns)
        if t_ns >= self._next_flush:
            self.w.flush()
            while self._next_flush <= t_ns:
                self._next_flush += self.flush_ns

    def due(self) -> tuple[int, int | None]:
        """From when :meth:`after_sample` has work: for any instance (the flush), and for the
        vehicle (its scene's next point, frame or path, or the run's end; None: no scene)."""
        if self._scene is None:
            return self._next_flush, None
        return self._next_flush, min(self._next_point, self._next_scene, self._next_path, self.stop_ns)

    def _scene_sample(self, t_ns: int) -> None:
        sc = self._scene
        out = self._veh_out
        rel = t_ns - self.start_ns
        if t_ns >= self._next_point:
            self._next_point += self.point_ns
            self._flown.append(*(float(out[j]) for j in sc["pose"][:3]))
            if self._ref is not None:
                r, idx = self._ref
                self._desired.append(*(float(r[j]) for j in idx))
        if t_ns >= self._next_scene:
            self._next_scene += self.scene_ns
            x, y, z, phi, theta, psi = (float(out[j]) for j in sc["pose"])
            self._write(self._tf_ch, t_ns, foxglove.dumps(foxglove.frame_transform(rel, x, y, z, phi, theta, psi)))
            thrusts = None
            if sc["thrusts"] is not None:  # the thrust the plant applies (after limits and lag)
                thrusts = [float(out[j]) for j in sc["thrusts"]]
            elif sc["rotors"] is not None and sc["k"] is not None:
                k = float(out[sc["k"]])
                thrusts = [k * float(self._veh_in[j]) ** 2 for j in sc["rotors"]]
            arm = float(out[sc["l"]]) if sc["l"] is not None else 0.225
            desired = None
            if self._att is not None:
                a, idx = self._att
                desired = tuple(float(a[j]) for j in idx)
            scene = self._airframe.encode(rel, arm, thrusts, desired=desired, actual=(phi, theta, psi))
            self._write(self._scene_ch, t_ns, scene)
        if t_ns >= self._next_path or t_ns >= self.stop_ns:
            self._next_path += self.path_ns
            self._write(self._flown_ch, t_ns, self._flown.encode(rel))
            if self._desired:
                self._write(self._desired_ch, t_ns, self._desired.encode(rel))

    def event(self, t_ns: int, message: dict) -> None:
        """One applied scenario event on ``/events`` (the ``/log`` line is the recorder's)."""
        if self._events_ch is None:
            sid = self.w.register_schema(name="cosim.events", encoding="jsonschema", data=EVENT_SCHEMA)
            self._events_ch = self.w.register_channel("/events", "json", sid)
        self._write(self._events_ch, t_ns, json.dumps(message).encode())

    def log(self, t_ns: int, level: int, name: str, message: str) -> None:
        """One ``foxglove.Log`` message at simulation time ``t_ns`` (absolute ns)."""
        rel = t_ns - self.start_ns
        self._write(self._log_ch, t_ns, foxglove.dumps(foxglove.log_message(rel, level, name, message)))

    def finish(self) -> None:
        self.w.finish()


class RecorderError(RuntimeError):
    """A value cannot be written (non-finite) or the file cannot be written."""
