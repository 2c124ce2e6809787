"""The MCAP log's messages, and the process that encodes and writes them beside the simulation.

Two parts:

:class:`Encoder`
    Turns the values of a run into the log's messages (channels, schemas, JSON encoding, scene,
    paths, ``/log``, ``/events``, a chunk per ``flush_interval`` of simulated time: the channels
    of :mod:`cosim.log.recorder`) and hands them to an mcap ``Writer``. It reads the values from
    arrays it was given once; whoever fills those arrays decides where the work runs.

:class:`WriterProcess` (the default path of :class:`cosim.log.recorder.McapRecorder`)
    A second process (``python -m cosim.log.writer``) runs the Encoder and the mcap Writer with
    its zstd compression. The simulation hands each communication point over in bulk: the
    recorder copies the instance's buffers (float64 Reals, int64 for the other numeric types)
    with a few numpy slice assignments into one record of a ring in shared memory (no Python
    object per value, nothing encoded), and tells the writer how far the ring is filled every
    ``publish_bytes``. The writer copies each record into the arrays its Encoder reads and
    encodes it exactly as the recorder would in the simulation's own process, so the file is
    the same, byte for byte (tests/test_logwriter.py). Rare calls (``/log`` messages, events,
    finish) go through the same ring as pickled records, in order with the samples.

Why a process and not a thread (measured on the 2-core machine this was built on, paper
scenario, 5 s simulated, cProfile of the synchronous recorder): of the 4.9 s the recorder
cost, the zstd compression (the only part that releases the GIL) took 0.27 s (6 %); mcap's
``Writer.add_message`` 2.5 s, the JSON encoding and the dictionaries 1.2 s, the scene and
path messages (``json.dumps``) 0.3 s, all holding the GIL. A writer thread would have taken at
most the 6 % off the simulation's path and made the two threads take turns for the rest; a
process takes all of it. The simulation's share is the record copy: about 5 us per
communication point (a microbenchmark on the loaded machine), where encoding and writing its
two messages cost about 30 us there.

Measured with ``cosim bench --repeat 3 --json --stop-time 10`` (runs 1 and 1b side by side in
one process, the machine's two cores shared with other work at a load average of 7): the
simulation's own CPU time with the writer process 1.46 s, without a log 1.56 s, with the log
written inline 3.07 s; the writer process 1.05 s (its ``add_message`` writes mcap's bytes in
two writes, :func:`fast_writer`). Wall time 6.53 s, inline 7.57 s, no log 3.96 s: with no idle
core the writer's CPU time still comes out of the two the simulation shares, so the wall-time
ratio (1.65, inline 1.91) falls to the CPU-time ratio of the simulation (0.94) only when a core
is free for the writer. At a load average of 3 (20 minutes later): wall 2.59 s, inline 2.62 s,
no log 0.98 s; CPU 1.36 s, inline 2.48 s, no log 0.96 s, writer 1.07 s. In a run of the
same 10 s (load 1.5-2) the simulation was off its core for 2 s it did not wait for the writer
(``log_wait_s`` 0): with other work on the second core the simulation and its writer take
turns on one. The writer needs about as much CPU as the simulation itself (1.1-1.6 s per
10 simulated seconds), so with a free core the logged run's wall time is the simulation's.

Backpressure: the ring holds ``buffer_bytes`` (default 8 MiB, about ten simulated seconds of the
paper's signals); when it is full the simulation waits for the writer (counted: ``waits``,
``wait_s``), so nothing is dropped and the memory is bounded by the ring.

Failures: an error inside the writer (a non-finite value, a full disk) is reported back; the
simulation stops at its next hand-over with that error, and the writer finishes the log with
what it had encoded before. A writer that dies (killed) is noticed at the next hand-over
(:class:`LogWriterDied`); the recorder then finishes the log itself from the complete chunks
the writer had written (:func:`salvage`). If the simulation's process dies instead (killed,
an FMU that ends the process, a segfault), the writer sees its socket close, takes every record
the simulation committed to the ring (the simulation stores how far it has written in a word
after the ring, :data:`HEAD_BYTES`, after each record, so the writer knows even what was never
handed over), writes a last ``/log`` message that says so and finishes the file: the
``.partial`` file is then a finished log (``cosim info`` reads it, ``cosim recover`` copies it)
that keeps the name ``.partial``, since the run did not end.

Channel to the writer: a Unix socket pair (positions of the ring one way, acknowledgements and
errors the other, the log's file descriptor passed once with ``SCM_RIGHTS``), so a dead peer
is an end of file on either side, and each hand-over is a system call, which orders the
memory of the ring between the two processes on every architecture.
"""

from __future__ import annotations

import io
import json
import math
import mmap
import os
import pickle
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import orjson

from cosim.log import foxglove
from cosim.util.units import NS

PATH_POINTS = 2000
DEFAULT_BUFFER = 8 * 1024 * 1024
MIN_BUFFER = 64 * 1024
PUBLISH_BYTES = 256 * 1024  # the ring is handed over at least this often, and every PUBLISH_NS
PUBLISH_NS = NS // 4  # of simulated time (a small system's records are few bytes)

#: Record tags (the second int64 word of a record; >= 0: a sample of that instance).
WRAP = -1
CALL = -2  # CALL - n: a pickled call of n bytes follows the header

_Q = struct.Struct("<q")

#: After the ring: the simulation's count of words committed (int64), stored after each record.
HEAD_BYTES = 64


class RecorderError(RuntimeError):
    """A value cannot be written (non-finite) or the file cannot be written."""


class LogWriterDied(RecorderError):
    """The log writer's process ended before the log was finished."""


class LogWriterStalled(LogWriterDied):
    """The log writer did not answer within the stop grace after a stop was requested (a hung
    disk, a stopped process); it was killed, ``reason`` is the stop's (``SIGINT``, ``SIGTERM``)."""

    def __init__(self, message: str, reason: str):
        self.reason = reason
        super().__init__(message)


def _stop_reason() -> str | None:
    """The stop the run was asked for (SIGINT, SIGTERM), if any (looked up, not imported: a
    process that never loaded the master has no stop request)."""
    hooks = sys.modules.get("cosim.core.hooks")
    return hooks.pending_stop(first=True) if hooks is not None else None


def stall_grace() -> float:
    """Seconds the simulation waits for a silent writer after a stop request: half of
    ``COSIM_STOP_GRACE`` (default 1 s), so that the log is finished before the stop's watchdog
    gives the run up."""
    try:
        value = float(os.environ.get("COSIM_STOP_GRACE", "1.0"))
    except ValueError:
        value = 1.0
    return value / 2 if math.isfinite(value) and value >= 0 else 0.5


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


_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log and publish time
_MESSAGE_OPCODE = 0x05


def fast_writer(output, **kwargs):
    """An mcap ``Writer`` whose ``add_message`` writes the same bytes with one ``struct.pack``.

    mcap's own ``add_message`` builds a Message object and writes it field by field through
    its RecordBuilder (seven writes and two seeks), and each message index entry in two more:
    together three quarters of the encoder's time. This one updates the same statistics, chunk
    bounds and message index, appends the record to the chunk in progress in two writes and
    packs a chunk's message index at once. It relies on the Writer's private state
    (mcap 1.x); where that is not there, mcap's own method is used. The writer process's file
    is compared byte for byte with one written by mcap's own method (tests/test_logwriter.py).
    """
    from mcap.opcode import Opcode
    from mcap.records import MessageIndex
    from mcap.writer import Writer

    class _FastIndex(MessageIndex):
        def write(self, stream):  # the same record, its entries packed at once
            records = self.records
            stream.start_record(Opcode.MESSAGE_INDEX)
            stream.write2(self.channel_id)
            stream.write4(len(records) * 16)
            stream.write(struct.pack(f"<{2 * len(records)}Q", *[v for entry in records for v in entry]))
            stream.finish_record()

    class _FastWriter(Writer):
        def add_message(self, channel_id, log_time, data, publish_time, sequence=0):
            cb = self._Writer__chunk_builder
            st = self._Writer__statistics
            if st.message_count == 0 or log_time < st.message_start_time:
                st.message_start_time = log_time
            if log_time > st.message_end_time:
                st.message_end_time = log_time
            st.channel_message_counts[channel_id] += 1
            st.message_count += 1
            buf = cb.record_writer._buffer
            pos = buf.tell()
            if cb.num_messages == 0 or log_time < cb.message_start_time:
                cb.message_start_time = log_time
            if log_time > cb.message_end_time:
                cb.message_end_time = log_time
            index = cb.message_indices.get(channel_id)
            if index is None:
                index = cb.message_indices[channel_id] = _FastIndex(channel_id=channel_id, records=[])
            index.records.append((log_time, pos))
            cb.num_messages += 1
            buf.write(_MESSAGE_HEAD.pack(_MESSAGE_OPCODE, 22 + len(data), channel_id, sequence, log_time, publish_time))
            buf.write(data)
            if buf.tell() > self._Writer__chunk_size:
                self._Writer__finalize_chunk()

    w = _FastWriter(output, **kwargs)
    try:
        cb = w._Writer__chunk_builder
        ok = (
            cb is not None
            and hasattr(cb.record_writer, "_buffer")
            and hasattr(w, "_Writer__statistics")
            and hasattr(w, "_Writer__chunk_size")
            and hasattr(w, "_Writer__finalize_chunk")
        )
    except AttributeError:
        ok = False
    if not ok:  # pragma: no cover - another mcap: its own method
        return Writer(output, **kwargs)
    return w


def plan_of(ex, scene: dict | None, *, flush_ns: int, scene_ns: int, path_ns: int, metadata: dict) -> dict:
    """What the Encoder needs to know of an execution, as plain data (it crosses to the writer).

    ``slots[i]``: the instance's name, its number of Real outputs and inputs, its other ports
    (FMI type, size) and per kind the channel's field names and types (None: no channel).
    """
    slots = []
    for s in ex.slots:
        entry = {"name": s.name, "n_out": int(s.outputs.size), "n_in": int(s.inputs.size)}
        for kind, ports in (("outputs", s.other_outputs), ("inputs", s.other_inputs)):
            entry[f"{kind}_ports"] = [(p.type, len(p.names)) for p in ports]
            signals = s.signals(kind)
            entry[kind] = ([n for n, _, _, _ in signals], [t for _, t, _, _ in signals]) if signals else None
        slots.append(entry)
    return {
        "start_ns": ex.start_ns,
        "stop_ns": ex.stop_ns,
        "flush_ns": flush_ns,
        "scene_ns": scene_ns,
        "path_ns": path_ns,
        "point_ns": NS // 10,
        "metadata": {k: str(v) for k, v in metadata.items()},
        "slots": slots,
        "scene": scene,
    }


class Encoder:
    """The log's messages from the values in ``arrays`` (module docstring).

    Parameters
    ----------
    writer
        An mcap ``Writer`` or anything with its interface (:class:`cosim.log.recorder._Tee`).
    plan : dict
        From :func:`plan_of`.
    arrays : list
        Per instance ``(outputs, inputs, other_outputs, other_inputs)``: the Real arrays and a
        list of arrays per other port, read at each :meth:`sample` of that instance.
    ref, att : (array, indices) or None
        Where the scene reads the reference position and the desired attitude when the vehicle
        is sampled.
    """

    def __init__(self, writer, plan: dict, arrays: list, ref=None, att=None):
        self.w = writer
        self.plan = plan
        self.arrays = arrays
        self.start_ns = plan["start_ns"]
        self.stop_ns = plan["stop_ns"]
        self.flush_ns = plan["flush_ns"]
        self.scene_ns = plan["scene_ns"]
        self.path_ns = plan["path_ns"]
        self.point_ns = plan["point_ns"]
        self._ref = ref
        self._att = att
        self.messages = 0

    def open(self, after_header=None) -> None:
        """Start the file: header, metadata (then ``after_header()``), schemas and channels."""
        w = self.w
        plan = self.plan
        w.start(profile="", library="quadcopter-cosim")
        if plan["metadata"]:
            w.add_metadata("cosim", plan["metadata"])
        if after_header is not None:
            after_header()
        self._next_flush = self.start_ns + self.flush_ns
        # per instance, the channels it feeds and the arrays they read; the fields of a message
        # are the Real ones first, then Integer, Boolean, String
        self._by_slot = []
        for spec, (outputs, inputs, other_out, other_in) in zip(plan["slots"], self.arrays):
            channels = []
            for kind, values, others in (("outputs", outputs, other_out), ("inputs", inputs, other_in)):
                fields = spec[kind]
                if fields:
                    ch = _Channel(w, f"/{spec['name']}/{kind}", fields[0], fields[1])
                    ports = spec[f"{kind}_ports"]
                    channels.append((ch, values, tuple((a, t == "Boolean") for a, (t, _) in zip(others, ports))))
            self._by_slot.append(channels)
        fx = {}
        for name in FOXGLOVE_SCHEMAS:
            fx[name] = w.register_schema(
                name=name, encoding="jsonschema", data=json.dumps(foxglove.SCHEMAS[name]).encode()
            )
        self._log_ch = w.register_channel("/log", "json", fx["foxglove.Log"])
        sc = self._scene = plan["scene"]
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
        self.messages += len(channels)
        if index == self._vehicle:
            self._scene_sample(t_ns)
        if t_ns >= self._next_flush:
            self.w.flush()
            while self._next_flush <= t_ns:
                self._next_flush += self.flush_ns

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
            scene = foxglove.airframe_scene(rel, arm, thrusts, desired=desired, actual=(phi, theta, psi))
            self._write(self._scene_ch, t_ns, foxglove.dumps(scene))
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


# -- the simulation's side ----------------------------------------------------------------------


def record_layout(plan: dict) -> list[tuple[int, list, int]]:
    """Per instance: the record's length in 8-byte words, the (start, stop, is_int) of its parts
    after the two header words (Real outputs, Real inputs, other output ports, other input
    ports), and where the vehicle's scene values start (-1: none). Lengths are even (16 bytes)."""
    sc = plan["scene"]
    out = []
    for i, spec in enumerate(plan["slots"]):
        parts = []
        k = 2
        for n in (spec["n_out"], spec["n_in"]):
            parts.append((k, k + n, False))
            k += n
        for kind in ("outputs", "inputs"):
            for _, n in spec[f"{kind}_ports"]:
                parts.append((k, k + n, True))
                k += n
        aux = -1
        if sc is not None and i == sc["vehicle"]:
            aux = k
            k += 6  # reference position (3), desired attitude (3), as the vehicle is sampled
        out.append((k + (k & 1), parts, aux))
    return out


def _ring_fd(size: int) -> int:
    if hasattr(os, "memfd_create"):
        fd = os.memfd_create("cosim-log-ring", os.MFD_CLOEXEC)
    else:  # pragma: no cover - not Linux
        f = tempfile.TemporaryFile(prefix="cosim-log-ring-")
        fd = os.dup(f.fileno())
        f.close()
    try:
        os.ftruncate(fd, size)  # EFBIG under a file size limit below the ring's size
    except OSError:
        os.close(fd)
        raise
    return fd


def _describe_exit(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


class WriterProcess:
    """The simulation's end of the log writer (module docstring): the ring and the socket.

    The process starts in the constructor (its imports overlap the loading of the FMUs) and
    waits for :meth:`open`. The hot path is the caller's: :meth:`reserve` a record, fill the
    views ``f64``/``i64`` at the returned word offset, :meth:`commit` it.
    """

    def __init__(self, buffer_bytes: int = DEFAULT_BUFFER, publish_bytes: int = PUBLISH_BYTES):
        size = max(MIN_BUFFER, int(buffer_bytes)) // 16 * 16
        self.buffer_bytes = size
        self.words = size // 8
        self.publish_words = max(2, min(publish_bytes, size // 4) // 8)
        fd = _ring_fd(size + HEAD_BYTES)
        try:
            self._map = mmap.mmap(fd, size + HEAD_BYTES)
            ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                env = dict(os.environ)
                root = str(Path(__file__).resolve().parents[2])  # so that the child imports this cosim
                env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
                self.proc = subprocess.Popen(
                    [sys.executable, "-m", "cosim.log.writer", str(theirs.fileno()), str(fd), str(size)],
                    pass_fds=(theirs.fileno(), fd),
                    stdin=subprocess.DEVNULL,
                    env=env,
                )
            except BaseException:
                ours.close()
                self._map.close()
                raise
            finally:
                theirs.close()
        finally:
            os.close(fd)
        self.sock = ours
        self.f64 = np.frombuffer(self._map, dtype=np.float64, count=self.words)
        self.i64 = np.frombuffer(self._map, dtype=np.int64, count=self.words)
        self.u8 = np.frombuffer(self._map, dtype=np.uint8, count=size)
        #: words committed, for the writer to drain if this process dies (set after each record)
        self.head = np.frombuffer(self._map, dtype=np.int64, count=1, offset=size)
        self.W = 0  # words written (monotonic; position W % words)
        self.R = 0  # words the writer has acknowledged
        self.published = 0
        self.waits = 0
        self.wait_s = 0.0
        self.max_backlog = 0
        self.error: BaseException | None = None  # the writer's, raised once at a hand-over
        self._raised = False
        self.finished_messages: int | None = None
        self.failed_finish: BaseException | None = None
        self.ready = False
        self.writer_cpu_s: float | None = None
        self.dead = False
        self._inbox = b""

    @property
    def pid(self) -> int:
        return self.proc.pid

    def stats(self) -> dict:
        out = {
            "mode": "process",
            "buffer_bytes": self.buffer_bytes,
            "max_backlog_bytes": self.max_backlog * 8,
            "waits": self.waits,
            "wait_s": self.wait_s,
        }
        if self.writer_cpu_s is not None:
            out["writer_cpu_s"] = self.writer_cpu_s
        return out

    def wait_ready(self) -> None:
        """Wait until the writer has imported what it needs (it starts in the constructor)."""
        while not self.ready:
            self._receive(block=True)
            self._check()

    # -- hand-over ------------------------------------------------------------------------------

    def open(self, plan: dict, file) -> None:
        """Send the plan and the log's file descriptor; the writer starts the file."""
        data = pickle.dumps(plan, protocol=pickle.HIGHEST_PROTOCOL)
        try:
            socket.send_fds(self.sock, [_Q.pack(len(data))], [file.fileno()])
            self.sock.sendall(data)
        except OSError:
            self._died()

    def reserve(self, n: int) -> int:
        """Word offset of a free record of ``n`` words (waits while the ring is full)."""
        W = self.W
        loc = W % self.words
        if loc + n > self.words:  # no room before the end: a wrap marker, then from the start
            skip = self.words - loc
            if W + skip + n - self.R > self.words:
                self._wait_for(W + skip + n)
            self.i64[loc + 1] = WRAP
            self.W = W = W + skip
            loc = 0
        elif W + n - self.R > self.words:
            self._wait_for(W + n)
        return loc

    def commit(self, n: int) -> None:
        self.W += n
        self.head[0] = self.W
        if self.W - self.published >= self.publish_words:
            self.publish()

    def call(self, *call) -> None:
        """A rare call for the Encoder (``("log", t, level, name, text)``, ...), in order."""
        data = pickle.dumps(call, protocol=pickle.HIGHEST_PROTOCOL)
        n = 2 + (len(data) + 7) // 8
        n += n & 1
        p = self.reserve(n)
        self.i64[p + 1] = CALL - len(data)
        self.u8[(p + 2) * 8 : (p + 2) * 8 + len(data)] = np.frombuffer(data, dtype=np.uint8)
        self.commit(n)

    def publish(self) -> None:
        """Tell the writer how far the ring is filled; take its acknowledgements; raise its error."""
        backlog = self.W - self.R
        if backlog > self.max_backlog:
            self.max_backlog = backlog
        try:
            self.sock.send(_Q.pack(self.W))
        except OSError:
            self._died()
        self.published = self.W
        self._receive(block=False)
        self._check()

    def _check(self) -> None:
        if self.error is not None and not self._raised:
            self._raised = True
            raise self.error

    def _wait_for(self, end: int) -> None:
        """Backpressure: the simulation waits until the writer has freed the ring up to ``end``."""
        self.publish()
        if end - self.R <= self.words:
            return
        self.waits += 1
        t0 = time.perf_counter()
        try:
            while end - self.R > self.words:
                self._receive(block=True)
                self._check()
        finally:
            self.wait_s += time.perf_counter() - t0

    def settle(self) -> BaseException | None:
        """Wait until the writer has taken every record handed over; return its error that was
        not raised yet (the run's last hand-over came before it), if any."""
        pending = None
        while True:
            try:
                if self.published < self.W:
                    self.publish()
                while self.R < self.W:
                    self._receive(block=True)
                    self._check()
                return pending
            except LogWriterDied:
                raise
            except Exception as e:  # the writer's error: it goes on taking records
                pending = pending or e

    def finish(self) -> int:
        """Ask the writer to finish the file, wait for it, return the number of messages in it.

        Raises the writer's error if the file could not be finished (OSError: the disk).
        """
        self.error, self._raised = None, False
        self.call("finish")
        self.publish()
        while self.finished_messages is None:
            self._receive(block=True)
            if self.failed_finish is not None:
                raise self.failed_finish
        return self.finished_messages

    def _receive(self, block: bool) -> None:
        if self.dead:
            self._died()
        try:
            if block:
                self._await_writer()
            data = self.sock.recv(65536, 0 if block else socket.MSG_DONTWAIT)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._died()
        buf = self._inbox + data
        k = 0
        while len(buf) - k >= 9:
            kind = buf[k : k + 1]
            (value,) = _Q.unpack_from(buf, k + 1)
            if kind == b"R":
                self.R = value
                k += 9
            elif kind == b"H":  # the writer has its modules: ready for a plan
                self.ready = True
                k += 9
            elif kind == b"C":  # the writer's CPU time from ready to finished [us]
                self.writer_cpu_s = value / 1e6
                k += 9
            elif kind == b"F":
                self.finished_messages = value
                k += 9
            elif kind in (b"E", b"X"):  # an error while writing (the writer goes on), or finishing
                if len(buf) - k - 9 < value:
                    break
                e = _rebuild_error(pickle.loads(buf[k + 9 : k + 9 + value]))
                if kind == b"X":
                    self.failed_finish = e
                elif self.error is None:
                    self.error = e
                k += 9 + value
            else:  # pragma: no cover - a protocol error
                raise RecorderError(f"the log writer sent {kind!r}")
        self._inbox = buf[k:]

    def _await_writer(self) -> None:
        """Wait until the writer has something to say. Unbounded while the run goes on (the
        backpressure of a slow disk); once a stop is requested, at most :func:`stall_grace`
        more seconds, then the writer is killed (:class:`LogWriterStalled`)."""
        since = None
        while True:
            ready, _, _ = select.select([self.sock], [], [], 0.1)
            if ready:
                return
            reason = _stop_reason()
            if reason is None:
                continue
            now = time.monotonic()
            if since is None:
                since = now
            elif now - since > stall_grace():
                self._stalled(reason, now - since)

    def _stalled(self, reason: str, waited: float):
        self.dead = True
        try:
            self.proc.kill()  # also a stopped process
            self.proc.wait(timeout=5)
        except (OSError, subprocess.TimeoutExpired):
            pass
        self.error = LogWriterStalled(
            f"the log writer (process {self.proc.pid}) did not answer for {waited:.1f} s after {reason} "
            "(a hung disk or a stopped process) and was killed",
            reason,
        )
        self._raised = True
        raise self.error

    def _died(self):
        if isinstance(self.error, LogWriterStalled):
            raise self.error
        self.dead = True
        try:
            code = self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            code = None
        self.error = LogWriterDied(f"the log writer (process {self.proc.pid}) ended: {_describe_exit(code)}")
        self._raised = True
        raise self.error

    def close(self) -> None:
        """Close the socket (the writer leaves) and reap the process."""
        try:
            self.sock.close()
        except OSError:
            pass
        try:  # after a stop, a writer that does not leave is not waited for long
            self.proc.wait(timeout=stall_grace() if _stop_reason() else 30)
        except subprocess.TimeoutExpired:  # a writer that hangs
            self.proc.kill()
            self.proc.wait()
        self.f64 = self.i64 = self.u8 = self.head = None
        try:
            self._map.close()
        except BufferError:  # pragma: no cover - a view still held somewhere
            pass


#: Where a log is encoded and written (:class:`~cosim.log.recorder.McapRecorder`'s ``writer``):
#: "process" (beside the simulation) or "inline" (in its loop).
WRITER_MODES = ("process", "inline")
WRITER_ENV = "COSIM_LOG_WRITER"


def writer_mode(writer: str | None = None) -> str:
    """Where a log is written: ``writer``, else ``$COSIM_LOG_WRITER``, else ``"process"``."""
    mode = writer if writer is not None else (os.environ.get(WRITER_ENV) or "process")
    if mode not in WRITER_MODES:
        raise ValueError(f"log writer {mode!r}: expected one of {', '.join(WRITER_MODES)}")
    return mode


def start_writer_process(writer: str | None = None, buffer_bytes: int = DEFAULT_BUFFER) -> WriterProcess | None:
    """A writer process started now, for a :class:`~cosim.log.recorder.McapRecorder` made later (``writer_process``).

    None where the log would be written inline (``writer_mode``) or no process can be had (the
    recorder then says why). The caller closes it (:meth:`WriterProcess.close`, which may be
    called again) when it leaves without a recorder having taken it.
    """
    if writer_mode(writer) != "process":
        return None
    try:
        return WriterProcess(buffer_bytes)
    except OSError:
        return None


def _rebuild_error(err: tuple) -> BaseException:
    kind, args = err
    if kind == "RecorderError":
        return RecorderError(*args)
    if kind == "OSError":
        return OSError(*args)
    return RecorderError(f"the log writer failed: {kind}: {args[0] if args else ''}")


# -- salvage: a dead writer's file, finished by the recorder --------------------------------------


def salvage(partial: Path, dest: Path, note: tuple[int, int, str, str] | None = None) -> int:
    """Copy what ``partial`` (an unfinished MCAP file) holds intact into a finished ``dest``.

    :func:`cosim.log.mcapio.copy_intact`, as ``cosim recover`` does: the header, the run's
    metadata, schemas, channels with their metadata and the messages of every intact chunk; a
    damaged chunk is skipped, a chunk cut short left out. ``note`` ``(log_time, level, name,
    message)`` is appended on ``/log``. Returns the number of messages in ``dest``.
    """
    from cosim.log.files import create_replacing_stale
    from cosim.log.mcapio import copy_intact

    with open(partial, "rb") as src, os.fdopen(create_replacing_stale(dest), "wb") as out:
        copied = copy_intact(src, out, note=note)
        out.flush()
        os.fsync(out.fileno())
    return copied.messages + (note is not None and copied.log_channel is not None)


# -- the writer's side ----------------------------------------------------------------------------


def _send(sock: socket.socket, kind: bytes, value: int, payload: bytes = b"") -> None:
    sock.sendall(kind + _Q.pack(value) + payload)


def _error_tuple(e: BaseException) -> tuple:
    if isinstance(e, RecorderError):
        return ("RecorderError", (str(e),))
    if isinstance(e, OSError):
        return ("OSError", (e.errno, e.strerror or str(e)))
    return (type(e).__name__, (str(e),))


def _receive_plan(sock: socket.socket):
    head, fds, _, _ = socket.recv_fds(sock, 8, 1)
    if not head:
        return None, None
    while len(head) < 8:
        more = sock.recv(8 - len(head))
        if not more:
            return None, None
        head += more
    (size,) = _Q.unpack(head)
    data = bytearray()
    while len(data) < size:
        more = sock.recv(min(1 << 20, size - len(data)))
        if not more:
            return None, None
        data += more
    return pickle.loads(bytes(data)), fds[0]


def serve(sock: socket.socket, ring: mmap.mmap) -> int:
    """The writer's loop: records from the ring into the Encoder until ``finish`` or the end.

    If the simulation's process goes away before ``finish`` (its socket ends, or a send to it
    fails), every record it committed to the ring is taken (:data:`HEAD_BYTES`), a last ``/log``
    message says what happened and the file is finished (module docstring, "Failures").
    """
    from mcap.writer import CompressionType

    fast_writer(io.BytesIO())  # its imports, before the simulation hands anything over
    _try_send(sock, b"H", 0)  # the simulation may be gone already: its plan is still in the socket
    cpu0 = time.process_time()
    plan, fd = _receive_plan(sock)
    if plan is None:
        return 0  # the recorder never started
    words = (len(ring) - HEAD_BYTES) // 8
    f64 = np.frombuffer(ring, dtype=np.float64, count=words)
    i64 = np.frombuffer(ring, dtype=np.int64, count=words)
    head = np.frombuffer(ring, dtype=np.int64, count=1, offset=words * 8)
    u8 = memoryview(ring)
    layout = record_layout(plan)
    # per instance, its own copy of the last record and the arrays the Encoder reads in it
    local = []
    arrays = []
    for (n, parts, _), spec in zip(layout, plan["slots"]):
        buf = np.zeros(n, dtype=np.float64)
        ints = buf.view(np.int64)
        views = [ints[a:b] if is_int else buf[a:b] for a, b, is_int in parts]
        k = 2 + len(spec["outputs_ports"])
        local.append(buf)
        arrays.append((views[0], views[1], views[2:k], views[k:]))
    ref = att = None
    sc = plan["scene"]
    if sc is not None:
        aux = layout[sc["vehicle"]][2]
        vbuf = local[sc["vehicle"]]
        if sc["ref"] is not None:
            ref = (vbuf[aux : aux + 3], [0, 1, 2])
        if sc["att"] is not None:
            att = (vbuf[aux + 3 : aux + 6], [0, 1, 2])
    file = os.fdopen(fd, "wb")
    writer = fast_writer(file, chunk_size=plan.get("chunk_size", 4 * 1024 * 1024), compression=CompressionType.ZSTD)
    enc = Encoder(writer, plan, arrays, ref, att)
    state = {"failed": False, "R": 0, "t_ns": None}
    try:
        enc.open(after_header=file.flush)
    except Exception as e:
        state["failed"] = True
        _send_error(sock, e)
    lengths = [n for n, _, _ in layout]

    def take(W: int):
        """Records up to word ``W`` into the Encoder; the finish call's exit code when it comes."""
        R = state["R"]
        while R < W:
            loc = R % words
            tag = int(i64[loc + 1])
            if tag >= 0:
                n = lengths[tag]
                if not state["failed"]:
                    local[tag][:] = f64[loc : loc + n]
                    try:
                        state["t_ns"] = int(i64[loc])
                        enc.sample(tag, state["t_ns"])
                    except Exception as e:
                        state["failed"] = True  # later samples are dropped; calls still go in
                        _send_error(sock, e)
                R += n
            elif tag == WRAP:
                R += words - loc
            else:
                size = CALL - tag
                call = pickle.loads(u8[(loc + 2) * 8 : (loc + 2) * 8 + size])
                n = 2 + (size + 7) // 8
                R += n + (n & 1)
                state["R"] = R
                if call[0] == "finish":
                    try:
                        enc.finish()
                        file.flush()
                    except Exception as e:
                        _send_error(sock, e, b"X")
                        return 1
                    _try_send(sock, b"C", round((time.process_time() - cpu0) * 1e6))
                    _try_send(sock, b"F", enc.messages)
                    return 0
                try:
                    getattr(enc, call[0])(*call[1:])
                except Exception as e:
                    if not state["failed"]:
                        state["failed"] = True
                        _send_error(sock, e)
        state["R"] = R
        return None

    inbox = b""
    while True:
        try:
            data = sock.recv(65536)
        except OSError:
            data = b""
        if not data:
            break  # the simulation's process went away without finishing
        inbox += data
        k = len(inbox) // 8 * 8
        if k == 0:
            continue
        (W,) = _Q.unpack_from(inbox, k - 8)
        inbox = inbox[k:]
        code = take(W)
        if code is not None:
            return code
        if not _try_send(sock, b"R", state["R"]):
            break
    # what the simulation committed, also what it never handed over: the process is gone, so
    # every store it made to the ring is visible here
    code = take(max(state["R"], int(head[0])))
    if code is not None:
        return code
    if not state["failed"]:
        try:
            t = state["t_ns"] if state["t_ns"] is not None else enc.start_ns
            enc.log(
                t,
                4,
                "cosim",
                f"the simulation's process ended before the run finished (last record at t = "
                f"{(t - enc.start_ns) / NS:g} s); the log writer finished this file with every "
                "record the simulation had committed",
            )
            enc.finish()
            file.flush()
            os.fsync(file.fileno())
        except Exception:
            try:
                writer.flush()  # at least the complete chunks
                file.flush()
            except Exception:
                pass
    return 1


def _try_send(sock: socket.socket, kind: bytes, value: int) -> bool:
    """Send to the simulation; False if it is gone."""
    try:
        _send(sock, kind, value)
        return True
    except OSError:
        return False


def _send_error(sock: socket.socket, e: BaseException, kind: bytes = b"E") -> None:
    data = pickle.dumps(_error_tuple(e))
    try:
        _send(sock, kind, len(data), data)
    except OSError:
        pass


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    sock_fd, ring_fd, size = (int(a) for a in argv)
    # a Ctrl-C or a termination of the process group is the simulation's to handle (it finishes
    # the log through this process); this process ends when the simulation's socket closes
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    sock = socket.socket(fileno=sock_fd)
    ring = mmap.mmap(ring_fd, size + HEAD_BYTES)
    os.close(ring_fd)
    try:
        return serve(sock, ring)
    except (BrokenPipeError, ConnectionResetError):
        return 1


if __name__ == "__main__":
    sys.exit(main())
