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
    Scenario events as applied (cosim.core.events), one message per variable changed, with the time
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
:class:`cosim.log.files.LogBusyError`; a finished log is replaced only by another finished one
(:mod:`cosim.log.files`). :meth:`log` may be called at any time between start and finish.

Where the work runs (``writer``): by default a writer process beside the simulation encodes,
compresses and writes (:mod:`cosim.log.writer`, which says why a process and not a thread); the
simulation's ``sample`` only copies the instance's values into a shared ring, and waits when
the ring is full (``writer_stats``: ``waits``, ``wait_s``). ``writer="inline"`` (or
``COSIM_LOG_WRITER=inline``) encodes and writes in the simulation's loop, as before; the two
write the same file, byte for byte. A run with sinks (the live view: they are objects of this
process) or String signals is written inline. A writer process that dies stops the run at the
next hand-over with :class:`LogWriterDied`; ``finish`` then writes the finished log itself
from the complete chunks the writer had written.
"""

from __future__ import annotations

import threading
import weakref
from pathlib import Path

import numpy as np

from cosim.core.master import NS, Execution, Observer, Slot
from cosim.log import files as logfile
from cosim.log.encoder import Encoder, Plan, RecorderError, plan_of
from cosim.log.mcapwrite import chunk_writer
from cosim.log.protocol import record_layout
from cosim.log.ring import PUBLISH_NS, LogWriterDied, WriterProcess, writer_mode
from cosim.log.runlog import event_message, final_message
from cosim.log.scene import scene_sources
from cosim.log.tee import _Tee
from cosim.log.writer import salvage

#: The foxglove.LogLevel of an FMU message by its FMI status (foxglove.LOG_LEVELS names the levels).
STATUS_LOG_LEVELS = {"OK": 2, "Warning": 3, "Discard": 3, "Error": 4, "Fatal": 5, "Pending": 2}

#: Recorders between start and finish (the stop watchdog finishes them when a step hangs).
_active: weakref.WeakSet = weakref.WeakSet()


#: Recorders inside finish (the watchdog says where their data is if they do not get done).
_finishing: weakref.WeakSet = weakref.WeakSet()


def active_recorders() -> list:
    return list(_active)


def finishing_recorders() -> list:
    return list(_finishing)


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
        With sinks, messages are encoded in the simulation's loop (``writer="inline"``): the
        sinks live in this process.
    writer : "process", "inline" or None
        Where encoding, compression and writing run: ``"process"``, a writer process beside the
        simulation fed through shared memory (:mod:`cosim.log.writer`); ``"inline"``, in the
        simulation's loop (the file is the same). None: ``$COSIM_LOG_WRITER``, else
        ``"process"``. A run with String signals or sinks is written inline, and so is one
        where the ring or the process cannot be created (``writer_stats["fallback"]`` says why).
    buffer_bytes : int
        Size of the shared ring of the writer process; when it is full the simulation waits.
    writer_process : WriterProcess, optional
        A writer process the caller started earlier (:func:`start_writer_process`), so that its
        start-up overlaps the caller's own checks: used instead of starting one (its ring size
        counts, not ``buffer_bytes``); closed at once if this log is written inline.

    Attributes
    ----------
    messages : int
        Messages written (with the writer process: known once finished).
    writer_stats : dict
        ``mode`` ("process" or "inline"); with the writer process also ``buffer_bytes``,
        ``max_backlog_bytes`` (most of the ring in use at a hand-over), ``waits`` (times the
        simulation waited for the writer), ``wait_s`` (the time it waited) and, once finished,
        ``writer_cpu_s`` (the writer's CPU time from its start-up to the finished file).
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
        writer: str | None = None,
        buffer_bytes: int = 8 * 1024 * 1024,
        writer_process: WriterProcess | None = None,
    ):
        self.path = Path(path) if path is not None else None
        self.sinks = list(sinks or [])
        self.flush_ns = round(flush_interval * NS)
        self.scene_ns = round(NS / scene_rate)
        self.path_ns = round(NS / path_rate)
        self.point_ns = NS // 10
        self.chunk_size = chunk_size
        self.metadata = metadata or {}
        mode = writer_mode(writer)
        self._claim = None
        self._writer = None
        self._enc: Encoder | None = None
        self._rw: WriterProcess | None = None
        self._fallback = None
        if mode == "process" and self.path is not None and not self.sinks:
            if writer_process is not None:  # started by the caller, earlier still
                self._rw = writer_process
                weakref.finalize(self, WriterProcess.close, self._rw)
            else:
                # started now, so that its imports overlap the loading of the FMUs
                try:
                    self._rw = WriterProcess(buffer_bytes)
                except OSError as e:  # no shared memory or no process to be had (a file size limit)
                    self._fallback = f"no writer process: {logfile.reason(e)}"
                else:
                    weakref.finalize(self, WriterProcess.close, self._rw)
        elif writer_process is not None:
            writer_process.close()
        self.messages = 0
        self.finished = False
        self._started = False
        self._stepping = -1  # the instance last sampled: the one stepping now (a hung step is named)
        self._handover = None  # the compiled tick loop's view of the ring (cosim.log.handover)
        self._finish_lock = threading.Lock()

    @property
    def mode(self) -> str:
        return "process" if self._rw is not None else "inline"

    @property
    def writer_stats(self) -> dict:
        if self._rw is not None:
            return self._rw.stats()
        return {"mode": "inline"} if self._fallback is None else {"mode": "inline", "fallback": self._fallback}

    def wait_ready(self) -> None:
        """Wait until the writer process is ready (a benchmark's clock starts after it)."""
        if self._rw is not None:
            self._rw.wait_ready()

    # -- life cycle -----------------------------------------------------------------------------

    def start(self, ex: Execution) -> None:
        if self._rw is not None and any(p.type == "String" for s in ex.slots for p in s.other_outputs + s.other_inputs):
            self._rw.close()  # Strings are Python objects: they are encoded where they are
            self._rw = None
        if self.path is not None:
            # written as <path>.partial under an exclusive lock, renamed onto <path> by finish()
            self._claim = logfile.claim(self.path)
            self._claim.written = True
        self._started = True
        _active.add(self)
        self._start_ns = ex.start_ns
        self._scene = scene_sources(ex)
        self._vehicle = self._scene["vehicle"] if self._scene is not None else -1
        plan = plan_of(
            ex,
            self._scene,
            flush_ns=self.flush_ns,
            scene_ns=self.scene_ns,
            path_ns=self.path_ns,
            metadata=self.metadata,
            point_ns=self.point_ns,
            chunk_size=self.chunk_size,
        )
        if self._rw is None:
            self._start_inline(ex, plan)
        else:
            self._start_process(ex, plan)
        for s in ex.slots:
            s.instance.on_log = self._on_fmu_log
        self._ex = ex
        self.log(
            ex.start_ns,
            2,
            "cosim",
            f"run started: {len(ex.slots)} instances, coupling {ex.coupling.value}, stop time {ex.stop_time:g} s",
        )

    def _start_inline(self, ex: Execution, plan: Plan) -> None:
        writers = list(self.sinks)
        if self._claim is not None:
            writers.insert(0, chunk_writer(self._claim.file, self.chunk_size))
        w = self._writer = writers[0] if len(writers) == 1 else _Tee(writers)
        arrays = [
            (s.outputs, s.inputs, [p.values for p in s.other_outputs], [p.values for p in s.other_inputs])
            for s in ex.slots
        ]
        sc = self._scene
        ref = att = None
        if sc is not None:
            if sc["ref"] is not None:
                ref = (ex.slots[sc["ref"][0]].outputs, sc["ref"][1])
            if sc["att"] is not None:
                att = (ex.slots[sc["att"][0]].outputs, sc["att"][1])
        self._enc = Encoder(w, plan, arrays, ref, att)
        # header and metadata on disk at once: a killed run's file is MCAP
        self._enc.open(after_header=self._claim.file.flush if self._claim is not None else None)

    def _start_process(self, ex: Execution, plan: Plan) -> None:
        rw = self._rw
        rw.open(plan, self._claim.file)
        # per instance: record length, the copies (target view, start, stop, source) and the scene's
        layout = record_layout(plan)
        self._records = []
        for s, (n, parts, aux) in zip(ex.slots, layout):
            sources = [s.outputs, s.inputs] + [p.values for p in s.other_outputs] + [p.values for p in s.other_inputs]
            ops = tuple(
                (rw.i64 if is_int else rw.f64, a, b, src) for (a, b, is_int), src in zip(parts, sources) if b > a
            )
            self._records.append((n, ops, aux))
        sc = self._scene
        self._aux_ref = self._aux_att = None
        if sc is not None:
            if sc["ref"] is not None:
                self._aux_ref = (ex.slots[sc["ref"][0]].outputs, np.array(sc["ref"][1], dtype=np.intp))
            if sc["att"] is not None:
                self._aux_att = (ex.slots[sc["att"][0]].outputs, np.array(sc["att"][1], dtype=np.intp))
            # the Encoder reads the reference at its path points and the attitude at its scene
            # times: the same schedule here says when to hand them over with the vehicle's record
            self._next_point = self._next_scene = ex.start_ns
        self._publish_at = ex.start_ns + PUBLISH_NS
        self.sample = self._sample_process  # the instance's own: no dispatch in the hot path

    def finish(self, ex: Execution, error: BaseException | None, *, message: str | None = None) -> None:
        """Write the last ``/log`` message and the summary, and move the file into place.

        ``message`` replaces the default last message (the watchdog that abandons a hung step
        says so). If the file cannot be written to the end, the ``.partial`` file keeps what was
        written and the OSError is raised as :class:`~cosim.log.files.CannotWrite`. With the
        writer process, an error the writer reported after the run's last hand-over is raised
        here, after the log is finished; a writer that died is replaced by :func:`salvage`.
        """
        with self._finish_lock:
            if not self._started or self.finished:
                return
            self.finished = True
            _active.discard(self)
            _finishing.add(self)
            pending = None
            try:
                try:
                    if self._rw is None:
                        level, text = final_message(ex, error, message)
                        self.log(ex.time_ns, level, "cosim", text)
                        self._writer.finish()
                        self.messages = self._enc.messages
                    else:
                        pending = self._finish_process(ex, error, message)
                except OSError as e:
                    if self._claim is not None:
                        raise logfile.CannotWrite(self.path, logfile.reason(e), e.errno) from None
                    raise
                if self._claim is not None:
                    self._claim.commit()
            finally:
                for s in ex.slots:
                    s.instance.on_log = None
                if self._rw is not None:
                    self._rw.close()
                if self._claim is not None:
                    self._claim.release()  # after a failure: unlocked, the partial file kept
                _finishing.discard(self)
            if pending is not None:
                raise pending

    def _finish_process(self, ex: Execution, error: BaseException | None, message: str | None):
        """Finish through the writer process; the writer's error the run has not seen yet."""
        rw = self._rw
        pending = None
        h = self._handover
        if h is not None and h.running:  # a stop's watchdog, while the compiled loop is inside a step
            h.from_c()
        try:
            # the writer may still be behind: its error on a record the run handed over before
            # it ended is the run's error, and the last /log line says so
            pending = rw.settle()
            level, text = final_message(ex, error or pending, message)
            rw.call("log", ex.time_ns, level, "cosim", text)
            self.messages = rw.finish()
            return pending
        except LogWriterDied as died:
            # the writer's file ends with its last complete chunk: a finished copy of that
            # replaces it, with a last /log message that says so
            level, text = final_message(ex, error or pending, message)
            claim = self._claim
            copy = self._salvage_path()
            note = f"{text}; {died}: the log holds what it had written, finished by the recorder"
            try:
                self.messages = salvage(claim.partial, copy, (ex.time_ns - ex.start_ns, 5, "cosim", note))
                claim.commit_copy(copy)
            finally:
                copy.unlink(missing_ok=True)
            return None if isinstance(error, LogWriterDied) else died  # the run's error, or a new one

    def kill_writer(self) -> None:
        """End the writer process at once (the watchdog, leaving): its file stays as written, a
        finished copy in progress (:func:`salvage`) is removed."""
        rw = self._rw
        if rw is not None:
            try:
                rw.proc.kill()
            except OSError:
                pass
        if self._claim is not None:
            self._salvage_path().unlink(missing_ok=True)

    def _salvage_path(self) -> Path:
        return self._claim.partial.with_name(self._claim.partial.name + ".salvage")

    @property
    def committed(self) -> bool:
        """Whether the finished log was moved into place."""
        return self._claim is not None and self._claim.committed

    def stepping(self, ex: Execution) -> str | None:
        """The instance whose step the run is in (the last one sampled), if known."""
        h = self._handover
        if h is not None and h.running:  # the compiled tick loop samples
            i = h.stepping()
            return ex.slots[i].name if 0 <= i < len(ex.slots) else None
        return ex.slots[self._stepping].name if 0 <= self._stepping < len(ex.slots) else None

    # -- messages -------------------------------------------------------------------------------

    def c_sampler(self, ex: Execution):
        """What the compiled tick loop needs to make this recorder's samples in C
        (:class:`cosim.log.handover.RingHandover`), or None: samples written inline need Python."""
        if self._rw is None or self.sample != self._sample_process:
            return None
        if self._handover is None:
            from cosim.log.handover import RingHandover

            self._handover = RingHandover(self, ex)
        return self._handover

    def sample(self, ex: Execution, slot: Slot, t_ns: int) -> None:
        self._stepping = slot.index
        self._enc.sample(slot.index, t_ns)

    def _sample_process(self, ex: Execution, slot: Slot, t_ns: int) -> None:
        # the hot path with the writer process: the instance's values copied into one record
        i = slot.index
        self._stepping = i
        rw = self._rw
        n, ops, aux = self._records[i]
        W = rw.W
        words = rw.words
        p = W % words
        if p + n > words or W + n - rw.R > words:  # at the ring's end, or the ring full: wait
            p = rw.reserve(n)
            W = rw.W
        i64 = rw.i64
        i64[p] = t_ns
        i64[p + 1] = i
        for dst, a, b, src in ops:
            dst[p + a : p + b] = src
        if aux >= 0:
            due = False
            if t_ns >= self._next_point:
                self._next_point += self.point_ns
                due = True
            if t_ns >= self._next_scene:
                self._next_scene += self.scene_ns
                due = True
            if due:
                f64 = rw.f64
                if self._aux_ref is not None:
                    src, idx = self._aux_ref
                    f64[p + aux : p + aux + 3] = src[idx]
                if self._aux_att is not None:
                    src, idx = self._aux_att
                    f64[p + aux + 3 : p + aux + 6] = src[idx]
        rw.W = W = W + n
        rw.head[0] = W  # committed: the writer drains up to here if this process dies
        if W - rw.published >= rw.publish_words or t_ns >= self._publish_at:
            # every publish_bytes, and every PUBLISH_NS of simulated time: a killed run's
            # writer has all but the last moments
            self._publish_at = t_ns + PUBLISH_NS
            rw.publish()

    def _on_fmu_log(self, instance: str, status: str, category: str, message: str) -> None:
        if self._started and not self.finished:
            try:
                self.log(self._ex.time_ns, STATUS_LOG_LEVELS.get(status, 2), instance, message)
            except RecorderError:
                pass  # the writer's error stops the run at its next hand-over

    def event(self, applied) -> None:
        """Record one applied scenario event (a cosim.core.events.Applied) on ``/events`` and ``/log``."""
        if not self._started or self.finished:
            return
        message, text = event_message(applied)
        t_ns = self._ex.time_ns
        if self._rw is None:
            self._enc.event(t_ns, message)
        else:
            self._rw.call("event", t_ns, message)
        self.log(t_ns, 2, "cosim", text)

    def log(self, t_ns: int, level: int, name: str, message: str) -> None:
        """Write one ``foxglove.Log`` message at simulation time ``t_ns`` (absolute ns)."""
        if self._rw is None:
            self._enc.log(t_ns, level, name, message)
            return
        h = self._handover
        if h is None:
            self._rw.call("log", t_ns, level, name, message)
            return
        with h.python_side():  # an FMU's message may come from inside a tick of the C loop
            self._rw.call("log", t_ns, level, name, message)
