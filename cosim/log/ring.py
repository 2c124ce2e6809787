"""The simulation's side of the log writer process: :class:`WriterProcess` starts it and hands it
each communication point through a ring in shared memory.

The recorder copies an instance's buffers (float64 Reals, int64 for the other numeric types) with
a few numpy slice assignments into one record of the ring (no Python object per value, nothing
encoded), and tells the writer how far the ring is filled every ``PUBLISH_BYTES`` and every
``PUBLISH_NS`` of simulated time. Backpressure: the ring holds ``buffer_bytes`` (default 8 MiB,
about ten simulated seconds of the paper's signals); when it is full the simulation waits for the
writer (counted: ``waits``, ``wait_s``), so nothing is dropped and the memory is bounded. A
writer that stalls (a hung disk) is given up after ``COSIM_STOP_GRACE`` seconds once a stop is
asked for (:class:`LogWriterStalled`).

Channel to the writer: a Unix socket pair (positions of the ring one way, acknowledgements and
errors the other, the log's file descriptor passed once with ``SCM_RIGHTS``), so a dead peer is
an end of file on either side, and each hand-over is a system call, which orders the memory of
the ring between the two processes on every architecture.
"""

from __future__ import annotations

import math
import mmap
import os
import pickle
import select
import socket
import struct
import subprocess
import sys
import tempfile
import time

import numpy as np

from cosim.log.encoder import RecorderError
from cosim.log.protocol import Reply
from cosim.util.processes import child_env, describe_exit
from cosim.util.units import NS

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
                self.proc = subprocess.Popen(
                    [sys.executable, "-m", "cosim.log.writer", str(theirs.fileno()), str(fd), str(size)],
                    pass_fds=(theirs.fileno(), fd),
                    stdin=subprocess.DEVNULL,
                    env=child_env(),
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
        self._unsent = b""  # the tail of a position the socket took only in part
        self.waits = 0
        self.wait_s = 0.0
        self.max_backlog = 0
        self.error: BaseException | None = None  # the writer's, raised once at a hand-over
        self._raised = False
        self.finished_messages: int | None = None
        self.failed_finish: BaseException | None = None
        self.ready = False
        self.writer_cpu_s: float | None = None
        self.block_samples: int | None = None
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
        if self.block_samples is not None:
            out["block_samples"] = self.block_samples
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
        """Tell the writer how far the ring is filled; take its acknowledgements; raise its error.

        Never blocks: the writer reads only the last position it was told, so when the socket's
        buffer is full (a writer that stopped reading: a hung disk, a stopped process) this
        position is not sent and ``published`` stays behind; the next call, and every wait for
        the writer, tells it again. A blocking send here would hold the run, and its stop, for as
        long as the writer does not read."""
        backlog = self.W - self.R
        if backlog > self.max_backlog:
            self.max_backlog = backlog
        if self._unsent:  # the rest of a position that went only in part: the stream stays aligned
            self._unsent = self._unsent[self._send(self._unsent) :]
        if not self._unsent:
            W = self.W  # read once: a record committed meanwhile (another thread) is told next time
            position = _Q.pack(W)
            n = self._send(position)
            if n == len(position):
                self.published = W
            elif n:
                self._unsent = position[n:]  # this position is sent whole later, then W again
        self._receive(block=False)
        self._check()

    def _send(self, data: bytes) -> int:
        """Send what fits in the socket now; the number of bytes sent (0 when it is full)."""
        try:
            return self.sock.send(data, socket.MSG_DONTWAIT)
        except BlockingIOError:
            return 0
        except OSError:
            self._died()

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
            self._until(lambda: end - self.R <= self.words)
        finally:
            self.wait_s += time.perf_counter() - t0

    def _until(self, done) -> None:
        """Take the writer's replies until ``done()``: the position is told again while it has not
        fitted in the socket (which also takes the replies that came meanwhile); the writer's
        error is raised."""
        while not done():
            if self.published < self.W:
                self.publish()
                if done():
                    break
            self._receive(block=True)
            self._check()

    def settle(self) -> BaseException | None:
        """Wait until the writer has taken every record handed over; return its error that was
        not raised yet (the run's last hand-over came before it), if any."""
        pending = None
        while True:
            try:
                self._until(lambda: self.R >= self.W)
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
            if kind == Reply.READ:
                self.R = value
                k += 9
            elif kind == Reply.READY:
                self.ready = True
                k += 9
            elif kind == Reply.CPU:
                self.writer_cpu_s = value / 1e6
                k += 9
            elif kind == Reply.BLOCKS:
                self.block_samples = value
                k += 9
            elif kind == Reply.FINISHED:
                self.finished_messages = value
                k += 9
            elif kind in (Reply.ERROR, Reply.FAILED):
                if len(buf) - k - 9 < value:
                    break
                e = _rebuild_error(pickle.loads(buf[k + 9 : k + 9 + value]))
                if kind == Reply.FAILED:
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
        self.error = LogWriterDied(f"the log writer (process {self.proc.pid}) ended: {describe_exit(code)}")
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
