"""The log writer process: ``python -m cosim.log.writer``, started by
:class:`cosim.log.ring.WriterProcess`, encodes and writes a run's log beside the simulation.

It receives the run's plan and the log's file descriptor over its socket, then reads each record
the simulation put into the shared ring (:mod:`cosim.log.ring`) into the arrays its
:class:`~cosim.log.encoder.Encoder` reads, and encodes it exactly as the recorder would in the
simulation's own process: the file is the same, byte for byte (tests/test_logwriter.py). Rare
calls (``/log`` messages, events, finish) arrive through the same ring as pickled records, in
order with the samples.

Failures: an error inside the writer (a non-finite value, a full disk) is reported back; the
simulation stops at its next hand-over with that error, and the writer finishes the log with what
it had encoded before. A writer that dies is noticed by the simulation at the next hand-over
(:class:`~cosim.log.ring.LogWriterDied`); the recorder then finishes the log itself from what the
writer had written (:func:`salvage`, :func:`cosim.log.mcapio.copy_intact`). If the simulation's
process dies instead (killed, an FMU that ends the process, a segfault), the writer sees its
socket close, takes every record the simulation committed to the ring (the simulation stores how
far it has written in a word after the ring, :data:`~cosim.log.ring.HEAD_BYTES`, after each
record, so the writer knows even what was never handed over), writes a last ``/log`` message that
says so and finishes the file: the ``.partial`` file is then a finished log that keeps the name
``.partial``, since the run did not end. Why a process and not a thread, measured: docs/design.md,
"The log writer process".
"""

from __future__ import annotations

import io
import mmap
import os
import pickle
import signal
import socket
import sys
import time
from pathlib import Path

import numpy as np

from cosim.log import jsonrows
from cosim.log.batch import Blocks
from cosim.log.encoder import Encoder, RecorderError
from cosim.log.mcapwrite import fast_writer
from cosim.log.protocol import Reply, record_layout
from cosim.log.ring import _Q, CALL, HEAD_BYTES, WRAP
from cosim.util.units import NS

# -- the simulation's side ----------------------------------------------------------------------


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


def _send(sock: socket.socket, kind: Reply, value: int, payload: bytes = b"") -> None:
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
    fast_writer(io.BytesIO())  # its imports, before the simulation hands anything over
    jsonrows._lib()  # and the row filler, loaded (or compiled into the cache once) now
    _try_send(sock, Reply.READY, 0)  # the simulation may be gone already: its plan is still in the socket
    cpu0 = time.process_time()
    plan, fd = _receive_plan(sock)
    if plan is None:
        return 0  # the recorder never started
    session = _Session(sock, ring, plan, fd, cpu0)
    code = session.follow()
    return code if code is not None else session.orphaned()


class _Session:
    """One log written from the ring: the ring's views, a copy of each instance's last record
    (the arrays its :class:`~cosim.log.encoder.Encoder` reads), and how far the ring was read."""

    def __init__(self, sock: socket.socket, ring: mmap.mmap, plan, fd: int, cpu0: float):
        from mcap.writer import CompressionType

        self.sock, self.cpu0 = sock, cpu0
        self.words = words = (len(ring) - HEAD_BYTES) // 8
        self.f64 = np.frombuffer(ring, dtype=np.float64, count=words)
        self.i64 = np.frombuffer(ring, dtype=np.int64, count=words)
        self.head = np.frombuffer(ring, dtype=np.int64, count=1, offset=words * 8)
        self.u8 = memoryview(ring)
        self.q = self.u8[: words * 8].cast("q")  # the words as Python ints, the cheapest to walk
        layout = record_layout(plan)
        self.lengths = [n for n, _, _ in layout]
        self.local, arrays = _record_arrays(layout, plan)
        ref = att = None
        sc = plan.scene
        if sc is not None:
            aux = layout[sc["vehicle"]][2]
            vbuf = self.local[sc["vehicle"]]
            if sc["ref"] is not None:
                ref = (vbuf[aux : aux + 3], [0, 1, 2])
            if sc["att"] is not None:
                att = (vbuf[aux + 3 : aux + 6], [0, 1, 2])
        self.file = os.fdopen(fd, "wb")
        self.writer = fast_writer(self.file, chunk_size=plan.chunk_size, compression=CompressionType.ZSTD)
        self.enc = Encoder(self.writer, plan, arrays, ref, att)
        self.blocks = None
        self.failed = False  # after an error: later samples are dropped, calls still go in
        self.in_blocks = 0  # samples taken a block at a time (Reply.BLOCKS)
        self.R = 0
        self.t_ns: int | None = None
        try:
            self.enc.open(after_header=self.file.flush)
            self.blocks = Blocks(self.enc, layout, self.f64, self.i64, self.local)
        except Exception as e:
            self._fail(e)

    def _fail(self, e: BaseException) -> None:
        if not self.failed:
            self.failed = True
            _send_error(self.sock, e)

    def follow(self) -> int | None:
        """Take the records up to each position the simulation hands over, and acknowledge them;
        the exit code once the finish call is taken, None when the simulation went away."""
        inbox = b""
        while True:
            try:
                data = self.sock.recv(65536)
            except OSError:
                data = b""
            if not data:
                return None  # the simulation's process went away without finishing
            inbox += data
            k = len(inbox) // 8 * 8
            if k == 0:
                continue
            (W,) = _Q.unpack_from(inbox, k - 8)
            inbox = inbox[k:]
            code = self.take(W)
            if code is not None:
                return code
            if not _try_send(self.sock, Reply.READ, self.R):
                return None

    def take(self, W: int) -> int | None:
        """Records up to word ``W`` into the Encoder; the finish call's exit code when it comes.

        The samples between two calls are taken as one block (:class:`~cosim.log.batch.Blocks`),
        or one by one when the block says so."""
        R, words, q = self.R, self.words, self.q
        lengths = self.lengths
        while R < W:
            locs, tags = [], []
            while R < W:  # the samples up to the next call: where each starts, and whose
                loc = R % words
                tag = q[loc + 1]
                if tag >= 0:
                    locs.append(loc)
                    tags.append(tag)
                    R += lengths[tag]
                elif tag == WRAP:
                    R += words - loc
                else:
                    break
            if locs and not self.failed:
                self.t_ns = q[locs[-1]]
                try:
                    if self.blocks.take(locs, tags):
                        self.in_blocks += len(locs)
                    else:
                        self._one_by_one(locs, tags)
                except Exception as e:
                    self._fail(e)
            if R < W:  # a call
                loc = R % words
                size = CALL - q[loc + 1]
                call = pickle.loads(self.u8[(loc + 2) * 8 : (loc + 2) * 8 + size])
                n = 2 + (size + 7) // 8
                R += n + (n & 1)
                self.R = R
                if call[0] == "finish":
                    return self._finish()
                try:
                    getattr(self.enc, call[0])(*call[1:])
                except Exception as e:
                    self._fail(e)
        self.R = R
        return None

    def _one_by_one(self, locs: list[int], tags: list[int]) -> None:
        """Samples through the Encoder one at a time (its error at the record that has it)."""
        local, lengths, f64, q, enc = self.local, self.lengths, self.f64, self.q, self.enc
        for loc, tag in zip(locs, tags):
            local[tag][:] = f64[loc : loc + lengths[tag]]
            enc.sample(tag, q[loc])

    def _finish(self) -> int:
        try:
            self.enc.finish()
            self.file.flush()
        except Exception as e:
            _send_error(self.sock, e, Reply.FAILED)
            return 1
        _try_send(self.sock, Reply.CPU, round((time.process_time() - self.cpu0) * 1e6))
        _try_send(self.sock, Reply.BLOCKS, self.in_blocks)
        _try_send(self.sock, Reply.FINISHED, self.enc.messages)
        return 0

    def orphaned(self) -> int:
        """The simulation's process is gone: every record it committed to the ring (also what it
        never handed over: every store it made is visible here) into the file, a last ``/log``
        message that says so, and the file finished."""
        code = self.take(max(self.R, int(self.head[0])))
        if code is not None:
            return code
        if not self.failed:
            enc = self.enc
            try:
                t = self.t_ns if self.t_ns is not None else enc.start_ns
                enc.log(
                    t,
                    4,
                    "cosim",
                    f"the simulation's process ended before the run finished (last record at t = "
                    f"{(t - enc.start_ns) / NS:g} s); the log writer finished this file with every "
                    "record the simulation had committed",
                )
                enc.finish()
                self.file.flush()
                os.fsync(self.file.fileno())
            except Exception:
                try:
                    self.writer.flush()  # at least the complete chunks
                    self.file.flush()
                except Exception:
                    pass
        return 1


def _record_arrays(layout, plan) -> tuple[list[np.ndarray], list[tuple]]:
    """Per instance, a buffer for a copy of its last record, and the views of it the Encoder
    reads: ``(outputs, inputs, other outputs, other inputs)``."""
    local, arrays = [], []
    for (n, parts, _), spec in zip(layout, plan.slots):
        buf = np.zeros(n, dtype=np.float64)
        ints = buf.view(np.int64)
        views = [ints[a:b] if is_int else buf[a:b] for a, b, is_int in parts]
        k = 2 + len(spec.outputs_ports)
        local.append(buf)
        arrays.append((views[0], views[1], views[2:k], views[k:]))
    return local, arrays


def _try_send(sock: socket.socket, kind: Reply, value: int) -> bool:
    """Send to the simulation; False if it is gone."""
    try:
        _send(sock, kind, value)
        return True
    except OSError:
        return False


def _send_error(sock: socket.socket, e: BaseException, kind: Reply = Reply.ERROR) -> None:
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
