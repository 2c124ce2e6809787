"""The MCAP recorder: every signal of a run, the 3D scene and the log, for Foxglove-compatible viewers.

Channels
--------
``/<instance>/outputs``, ``/<instance>/inputs`` (**contract**)
    One JSON message per communication point of the instance (N + 1 for N steps), flat numeric
    fields named like the FMU variables, with a JSON Schema (type object, every property typed).
``/tf``
    ``foxglove.FrameTransform`` world -> base_link from the vehicle's x, y, z, phi, theta, psi.
``/scene``
    ``foxglove.SceneUpdate``: the airframe with a thrust arrow per rotor, and the desired attitude.
``/path/flown``, ``/path/desired``
    ``foxglove.PosesInFrame``: the flown and the desired path, a point every 0.1 s, the last
    200 s of it.
``/log``
    ``foxglove.Log``: FMU log messages and master events (start, finish, errors).
``/events``
    Scenario events as applied (cosim.events), one message per variable changed, with the time
    it took effect, the time it was scheduled for, the variable and its value (``value`` as a
    number, Booleans 0/1; ``value_text`` as given); only in runs that have events.

Every message's ``log_time`` and ``publish_time`` are simulation time in integer nanoseconds
from the start of the run, never the wall clock. Chunks are zstd-compressed; the file is indexed
and has a summary once finished. A chunk is closed every ``flush_interval`` of simulated time, so
that a killed run keeps all but the last moments; :meth:`McapRecorder.finish` runs on every exit
path of the master. JSON never holds NaN or Infinity: a non-finite value is an error.

Life cycle: ``McapRecorder(path)`` -> ``start(execution)`` (``<path>.partial`` claimed under an
exclusive lock and its header flushed, channels registered) -> ``sample(...)`` per communication
point -> ``finish(execution, error)`` (summary written, file fsynced and renamed onto ``path``,
lock released). A second writer of the same path fails in ``start`` with
:class:`cosim.logfile.LogBusyError`; a finished log is replaced only by another finished one
(:mod:`cosim.logfile`). :meth:`log` may be called at any time between start and finish.
"""

from __future__ import annotations

import json
import math
import threading
import weakref
from pathlib import Path

import orjson
from mcap.writer import CompressionType, Writer

from . import foxglove, logfile
from .master import NS, Execution, Observer, RunInterrupted, Slot

VEHICLE_POSE = ("x", "y", "z", "phi", "theta", "psi")
REFERENCE_POSITION = ("x_d", "y_d", "z_d")
DESIRED_ATTITUDE = ("phi_d", "theta_d", "psi_d")
ROTORS = ("w1", "w2", "w3", "w4")

PATH_POINTS = 2000
LOG_LEVELS = {"OK": 2, "Warning": 3, "Discard": 3, "Error": 4, "Fatal": 5, "Pending": 2}


#: Recorders between start and finish (the stop watchdog finishes them when a step hangs).
_active: weakref.WeakSet = weakref.WeakSet()


def active_recorders() -> list:
    return list(_active)


class RecorderError(RuntimeError):
    """A value cannot be written (non-finite) or the file cannot be written."""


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


def _signal_schema(title: str, names: list[str], types: list[str] | None = None) -> bytes:
    types = types or ["Real"] * len(names)
    schema = {
        "title": title,
        "type": "object",
        "properties": {n: {"type": JSON_TYPES[t]} for n, t in zip(names, types)},
    }
    return json.dumps(schema).encode()


class _Tee:
    """The mcap Writer's interface, fanned out to the file's writer and to other sinks.

    A sink is any object with mcap's ``Writer`` methods ``start``, ``add_metadata``,
    ``register_schema``, ``register_channel``, ``add_message``, ``flush`` and ``finish`` (the live
    WebSocket server implements them). Ids handed out are the tee's own; each sink keeps its own.
    """

    def __init__(self, writers: list):
        self.writers = writers
        self._schemas: list[list[int]] = []
        self._channels: list[list[int]] = []

    def start(self, profile: str = "", library: str = "") -> None:
        for w in self.writers:
            w.start(profile=profile, library=library)

    def add_metadata(self, name: str, data: dict) -> None:
        for w in self.writers:
            w.add_metadata(name, data)

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        self._schemas.append([w.register_schema(name=name, encoding=encoding, data=data) for w in self.writers])
        return len(self._schemas)

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        ids = self._schemas[schema_id - 1]
        self._channels.append(
            [
                w.register_channel(topic=topic, message_encoding=message_encoding, schema_id=i)
                for w, i in zip(self.writers, ids)
            ]
        )
        return len(self._channels)

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int) -> None:
        for w, i in zip(self.writers, self._channels[channel_id - 1]):
            w.add_message(i, log_time, data, publish_time)

    def flush(self) -> None:
        for w in self.writers:
            w.flush()

    def finish(self) -> None:
        errors = []
        for w in self.writers:
            try:
                w.finish()
            except Exception as e:  # finish every sink, then report
                errors.append(e)
        if errors:
            raise errors[0]


class _Channel:
    """A per-instance JSON channel (encoding, not writing, is the cost of MCAP: PITFALLS 6)."""

    __slots__ = ("id", "names", "topic")

    def __init__(self, writer: Writer, topic: str, names: list[str], types: list[str] | None = None):
        self.topic = topic
        self.names = names
        sid = writer.register_schema(
            name=f"cosim{topic.replace('/', '.')}", encoding="jsonschema", data=_signal_schema(topic, names, types)
        )
        self.id = writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)


class McapRecorder(Observer):
    """Observer that writes a run to an MCAP file (channels and life cycle in the module docstring).

    Parameters
    ----------
    path : path or None
        The .mcap file to write (its folder is created); None: only the sinks.
    flush_interval : float
        Simulated seconds between chunk flushes (bounds what a killed run loses).
    scene_rate : float
        Rate of ``/tf`` and ``/scene`` [Hz].
    path_rate : float
        Rate of the ``/path/*`` messages [Hz]; their points are taken every 0.1 s.
    chunk_size : int
        Chunk size [bytes] before a chunk is closed regardless of the flush interval.
    metadata : dict, optional
        Written as an MCAP metadata record named ``cosim`` (scenario, parameters).
    sinks : list, optional
        More writers with mcap's ``Writer`` interface that get every message too (live view).
    """

    def __init__(
        self,
        path: str | Path | None,
        *,
        flush_interval: float = 1.0,
        scene_rate: float = 50.0,
        path_rate: float = 2.0,
        chunk_size: int = 4 * 1024 * 1024,
        metadata: dict[str, str] | None = None,
        sinks: list | None = None,
    ):
        self.path = Path(path) if path is not None else None
        self.sinks = list(sinks or [])
        self.flush_ns = round(flush_interval * NS)
        self.scene_ns = round(NS / scene_rate)
        self.path_ns = round(NS / path_rate)
        self.point_ns = NS // 10
        self.chunk_size = chunk_size
        self.metadata = metadata or {}
        self._claim = None
        self._writer: Writer | None = None
        self.messages = 0
        self.finished = False
        self._stepping = -1  # the instance last sampled: the one stepping now (a hung step is named)
        self._finish_lock = threading.Lock()

    # -- life cycle -----------------------------------------------------------------------------

    def start(self, ex: Execution) -> None:
        writers = list(self.sinks)
        if self.path is not None:
            # written as <path>.partial under an exclusive lock, renamed onto <path> by finish()
            self._claim = logfile.claim(self.path)
            self._claim.written = True
            writers.insert(0, Writer(self._claim.file, chunk_size=self.chunk_size, compression=CompressionType.ZSTD))
        w = self._writer = writers[0] if len(writers) == 1 else _Tee(writers)
        w.start(profile="", library="quadcopter-cosim")
        if self.metadata:
            w.add_metadata("cosim", {k: str(v) for k, v in self.metadata.items()})
        if self._claim is not None:  # header and metadata on disk at once: a killed run's file is MCAP
            self._claim.file.flush()
        _active.add(self)
        self._start_ns = ex.start_ns
        self._next_flush = ex.start_ns + self.flush_ns
        self._out: dict[int, _Channel] = {}
        self._in: dict[int, _Channel] = {}
        # per instance and channel: the Real values and the other types' (values, is Boolean);
        # the fields of a message are the Real ones first, then Integer, Boolean, String
        others = {}
        for s in ex.slots:
            for kind, store, ports in (("outputs", self._out, s.other_outputs), ("inputs", self._in, s.other_inputs)):
                signals = s.signals(kind)
                if signals:
                    names = [n for n, _, _, _ in signals]
                    store[s.index] = _Channel(w, f"/{s.name}/{kind}", names, [t for _, t, _, _ in signals])
                others[(s.index, kind)] = tuple((p.values, p.type == "Boolean") for p in ports)
        fx = {}
        for name in ("foxglove.FrameTransform", "foxglove.SceneUpdate", "foxglove.PosesInFrame", "foxglove.Log"):
            fx[name] = w.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(foxglove.SCHEMAS[name]).encode()
            )
        self._log_ch = w.register_channel("/log", "json", fx["foxglove.Log"])
        # per instance, the channels it feeds and the buffers they read (views on the master's arrays)
        self._by_slot = [
            [
                (ch, buf, others[(s.index, kind)])
                for ch, buf, kind in (
                    (self._out.get(s.index), s.outputs, "outputs"),
                    (self._in.get(s.index), s.inputs, "inputs"),
                )
                if ch
            ]
            for s in ex.slots
        ]
        self._scene = self._find_scene_sources(ex)
        self._vehicle = self._scene["vehicle"] if self._scene is not None else -1
        if self._scene is not None:
            self._tf_ch = w.register_channel("/tf", "json", fx["foxglove.FrameTransform"])
            self._scene_ch = w.register_channel("/scene", "json", fx["foxglove.SceneUpdate"])
            self._flown_ch = w.register_channel("/path/flown", "json", fx["foxglove.PosesInFrame"])
            self._desired_ch = w.register_channel("/path/desired", "json", fx["foxglove.PosesInFrame"])
            self._next_scene = self._next_path = self._next_point = ex.start_ns
            # the paths keep their last PATH_POINTS points (every 0.1 s): memory and message
            # size stay flat on long runs, and 200 s of path is more than a viewer shows
            # (each point encoded once: the cost of a path message does not grow as it fills)
            self._flown = foxglove.PathEncoder(PATH_POINTS)
            self._desired = foxglove.PathEncoder(PATH_POINTS)
        for s in ex.slots:
            s.instance.on_log = self._on_fmu_log
        self._ex = ex
        self.log(
            ex.start_ns,
            2,
            "cosim",
            f"run started: {len(ex.slots)} instances, coupling {ex.coupling.value}, stop time {ex.stop_time:g} s",
        )

    def _find_scene_sources(self, ex: Execution):
        """The vehicle (an instance with x..psi outputs) and, if present, reference and rotors."""
        vehicle = next((s for s in ex.slots if all(n in s.output_names for n in VEHICLE_POSE)), None)
        if vehicle is None:
            return None
        pose = [vehicle.output_names.index(n) for n in VEHICLE_POSE]
        ref = next((s for s in ex.slots if all(n in s.output_names for n in REFERENCE_POSITION)), None)
        att = next((s for s in ex.slots if all(n in s.output_names for n in DESIRED_ATTITUDE)), None)
        thrusts = (
            [vehicle.output_names.index(f"f{i}") for i in range(1, 5)]
            if all(f"f{i}" in vehicle.output_names for i in range(1, 5))
            else None
        )
        rotors = (
            [vehicle.input_names.index(n) for n in ROTORS] if all(n in vehicle.input_names for n in ROTORS) else None
        )
        k = vehicle.output_names.index("airframe_k") if "airframe_k" in vehicle.output_names else None
        l = vehicle.output_names.index("airframe_l") if "airframe_l" in vehicle.output_names else None
        return {
            "vehicle": vehicle.index,
            "pose": pose,
            "ref": (ref.index, [ref.output_names.index(n) for n in REFERENCE_POSITION]) if ref else None,
            "att": (att.index, [att.output_names.index(n) for n in DESIRED_ATTITUDE]) if att else None,
            "rotors": rotors,
            "thrusts": thrusts,
            "k": k,
            "l": l,
        }

    def finish(self, ex: Execution, error: BaseException | None, *, message: str | None = None) -> None:
        """Write the last ``/log`` message and the summary, and move the file into place.

        ``message`` replaces the default last message (the watchdog that abandons a hung step
        says so). If the file cannot be written to the end, the ``.partial`` file keeps what was
        written and the OSError is raised as :class:`~cosim.logfile.CannotWrite`.
        """
        with self._finish_lock:
            if self._writer is None or self.finished:
                return
            self.finished = True
            _active.discard(self)
            try:
                t = ex.time_ns
                try:
                    if message is not None:
                        self.log(t, 4, "cosim", message)
                    elif error is not None:
                        interrupted = isinstance(error, (KeyboardInterrupt, RunInterrupted))
                        self.log(
                            t,
                            3 if interrupted else 5,
                            "cosim",
                            f"run stopped at t = {(t - ex.start_ns) / NS:g} s: {type(error).__name__}: {error}",
                        )
                    elif getattr(ex, "terminated", None) is not None:
                        e = ex.terminated
                        self.log(
                            t,
                            3,
                            "cosim",
                            f"run finished at t = {(t - ex.start_ns) / NS:g} s, before the stop time "
                            f"{ex.stop_time:g} s: instance {e.instance!r} asked to terminate the simulation "
                            "(fmi2DoStep returned Discard, fmi2GetBooleanStatus(fmi2Terminated) is true)",
                        )
                    else:
                        self.log(t, 2, "cosim", f"run finished at t = {(t - ex.start_ns) / NS:g} s")
                    self._writer.finish()
                except OSError as e:
                    if self._claim is not None:
                        raise logfile.CannotWrite(self.path, logfile.reason(e), e.errno) from None
                    raise
                if self._claim is not None:
                    self._claim.commit()
            finally:
                for s in ex.slots:
                    s.instance.on_log = None
                if self._claim is not None:
                    self._claim.release()  # after a failure: unlocked, the partial file kept

    @property
    def committed(self) -> bool:
        """Whether the finished log was moved into place."""
        return self._claim is not None and self._claim.committed

    def stepping(self, ex: Execution) -> str | None:
        """The instance whose step the run is in (the last one sampled), if known."""
        return ex.slots[self._stepping].name if 0 <= self._stepping < len(ex.slots) else None

    # -- messages -------------------------------------------------------------------------------

    def _write(self, channel_id: int, t_ns: int, data: bytes) -> None:
        rel = t_ns - self._start_ns
        self._writer.add_message(channel_id, rel, data, rel)
        self.messages += 1

    def _encode(self, ch: _Channel, values, t_ns: int) -> bytes:
        vals = values.tolist()  # the Real fields (the first len(values) names)
        if not math.isfinite(sum(vals)):  # orjson would write null for NaN: refuse instead
            bad = [n for n, v in zip(ch.names, vals) if not math.isfinite(v)]
            if bad:
                raise RecorderError(
                    f"non-finite value of {ch.topic} field {bad[0]} at t = {(t_ns - self._start_ns) / NS:g} s"
                )
        # orjson writes the shortest representation that round-trips every double exactly,
        # six times faster than float.__repr__ on 60 fields
        return orjson.dumps(dict(zip(ch.names, vals)))

    def sample(self, ex: Execution, slot: Slot, t_ns: int) -> None:
        # the hot path of logging: one or two messages per communication point of every instance
        channels = self._by_slot[slot.index]
        self._stepping = slot.index
        rel = t_ns - self._start_ns
        add = self._writer.add_message
        for ch, values, others in channels:
            vals = values.tolist()
            if not math.isfinite(sum(vals)):  # orjson would write null for NaN: refuse instead
                self._encode(ch, values, t_ns)  # raises, naming the field
            if others:  # Integer, Boolean (JSON true/false), String fields after the Real ones
                for arr, is_bool in others:
                    vals += (arr != 0).tolist() if is_bool else arr.tolist()
            # orjson writes the shortest representation that round-trips every double exactly,
            # six times faster than float.__repr__ on 60 fields
            add(ch.id, rel, orjson.dumps(dict(zip(ch.names, vals))), rel)
        self.messages += len(channels)
        if slot.index == self._vehicle:
            self._scene_sample(ex, slot, t_ns)
        if t_ns >= self._next_flush:
            self._writer.flush()
            while self._next_flush <= t_ns:
                self._next_flush += self.flush_ns

    def _scene_sample(self, ex: Execution, vehicle: Slot, t_ns: int) -> None:
        sc = self._scene
        out = vehicle.outputs
        rel = t_ns - self._start_ns
        if t_ns >= self._next_point:
            self._next_point += self.point_ns
            self._flown.append(*(float(out[j]) for j in sc["pose"][:3]))
            if sc["ref"] is not None:
                ref_slot, idx = sc["ref"]
                r = ex.slots[ref_slot].outputs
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
                thrusts = [k * float(vehicle.inputs[j]) ** 2 for j in sc["rotors"]]
            arm = float(out[sc["l"]]) if sc["l"] is not None else 0.225
            desired = None
            if sc["att"] is not None:
                att_slot, idx = sc["att"]
                a = ex.slots[att_slot].outputs
                desired = tuple(float(a[j]) for j in idx)
            scene = foxglove.airframe_scene(rel, arm, thrusts, desired=desired, actual=(phi, theta, psi))
            self._write(self._scene_ch, t_ns, foxglove.dumps(scene))
        if t_ns >= self._next_path or t_ns >= ex.stop_ns:
            self._next_path += self.path_ns
            self._write(self._flown_ch, t_ns, self._flown.encode(rel))
            if self._desired:
                self._write(self._desired_ch, t_ns, self._desired.encode(rel))

    def _on_fmu_log(self, instance: str, status: str, category: str, message: str) -> None:
        if self._writer is not None and not self.finished:
            self.log(self._ex.time_ns, LOG_LEVELS.get(status, 2), instance, message)

    def event(self, applied) -> None:
        """Record one applied scenario event (a cosim.events.Applied) on ``/events`` and ``/log``."""
        if self._writer is None or self.finished:
            return
        if not hasattr(self, "_events_ch"):
            sid = self._writer.register_schema(name="cosim.events", encoding="jsonschema", data=EVENT_SCHEMA)
            self._events_ch = self._writer.register_channel("/events", "json", sid)
        v = applied.value
        number = float(v) if isinstance(v, (bool, int, float)) else 0.0
        message = {
            "time": applied.time,
            "scheduled": applied.scheduled,
            "variable": applied.variable,
            "value": number if math.isfinite(number) else 0.0,
            "value_text": str(v).lower() if isinstance(v, bool) else str(v),
            "ramp": applied.ramp,
        }
        t_ns = self._ex.time_ns
        self._write(self._events_ch, t_ns, json.dumps(message).encode())
        ramp = f", ramp over {applied.ramp:g} s" if applied.ramp else ""
        self.log(
            t_ns,
            2,
            "cosim",
            f"event: {applied.variable} = {message['value_text']} at t = {applied.time:g} s "
            f"(scheduled {applied.scheduled:g} s{ramp})",
        )

    def log(self, t_ns: int, level: int, name: str, message: str) -> None:
        """Write one ``foxglove.Log`` message at simulation time ``t_ns`` (absolute ns)."""
        rel = t_ns - self._start_ns
        self._write(self._log_ch, t_ns, foxglove.dumps(foxglove.log_message(rel, level, name, message)))
