"""The recorder's hand-over to the compiled tick loop: its records of the writer's ring in C.

With the writer process (:mod:`cosim.log.ring`), a sample is a copy of the instance's buffers
into one record of the shared ring (:meth:`McapRecorder._sample_process
<cosim.log.recorder.McapRecorder>`). The compiled tick loop (:mod:`cosim.core.cloop`) makes the
same copies in C; :class:`RingHandover` tells it where (the ring, each instance's record layout,
the scene values' schedule) and moves the positions between the recorder and the C loop, which
share them in one int64 array while the C loop runs. What stays in Python: a record that needs a
wrap or a wait for the writer (the C loop leaves that tick to Python), the hand-over of the ring
to the writer (after the tick that makes it due), and every rarer call (``/log``, ``/events``).
"""

from __future__ import annotations

import contextlib

import numpy as np

from cosim.core import cloop
from cosim.log.ring import PUBLISH_NS

#: The shared positions, in the order of tickloop.c's Ring.state.
W, R, PUBLISHED, PUBLISH_AT, NEXT_POINT, NEXT_SCENE, STEPPING = range(7)


class RingHandover:
    """The C loop's view of one recorder's ring (module docstring)."""

    def __init__(self, recorder, ex):
        self.rec = rec = recorder
        self.rw = rw = recorder._rw
        self.state = np.zeros(7, dtype=np.int64)
        self.running = False
        #: per instance: (words, [(is_int, start, stop, source array)], scene word or -1)
        self.records = [
            (n, [(dst is rw.i64, a, b, src) for dst, a, b, src in ops], aux) for n, ops, aux in rec._records
        ]
        self._ex = ex

    def struct(self) -> cloop.Ring:
        rw, rec = self.rw, self.rec
        r = cloop.Ring(f64=rw.f64.ctypes.data, i64=rw.i64.ctypes.data, words=rw.words)
        r.state, r.head = self.state.ctypes.data, rw.head.ctypes.data
        r.publish_words, r.publish_ns = rw.publish_words, PUBLISH_NS
        r.point_ns, r.scene_ns = rec.point_ns, rec.scene_ns
        self._keep = []
        for name, aux in (("ref", rec._aux_ref), ("att", rec._aux_att)):
            if aux is not None:
                src, idx = aux
                idx = np.ascontiguousarray(idx, dtype=np.intp)
                self._keep += [src, idx]
                setattr(r, f"{name}_src", src.ctypes.data)
                setattr(r, f"{name}_idx", idx.ctypes.data)
        return r

    def to_c(self) -> None:
        """The positions from the recorder and the writer's end into the shared array."""
        rw, rec = self.rw, self.rec
        start = self._ex.start_ns
        self.state[:] = (
            rw.W,
            rw.R,
            rw.published,
            rec._publish_at,
            getattr(rec, "_next_point", start),
            getattr(rec, "_next_scene", start),
            rec._stepping,
        )
        self.running = True

    def from_c(self) -> None:
        """The positions the C loop moved back into the recorder and the writer's end."""
        rw, rec, st = self.rw, self.rec, self.state
        self.running = False
        rw.W = int(st[W])
        rec._publish_at = int(st[PUBLISH_AT])
        if hasattr(rec, "_next_point"):
            rec._next_point, rec._next_scene = int(st[NEXT_POINT]), int(st[NEXT_SCENE])
        rec._stepping = int(st[STEPPING])

    @contextlib.contextmanager
    def python_side(self):
        """The positions in Python for what is inside (an FMU's message, a hand-over, from inside a
        tick of the C loop), and back in the C loop's after it, when the C loop had them."""
        running = self.running
        if running:
            self.from_c()
        try:
            yield
        finally:
            if running:
                self.to_c()

    def stepping(self) -> int:
        """The index of the instance the C loop sampled last (whose step the run is in)."""
        return int(self.state[STEPPING])

    def publish(self) -> None:
        self.rw.publish()
