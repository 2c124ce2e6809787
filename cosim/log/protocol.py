"""The protocol between the simulation (:mod:`cosim.log.ring`) and the log writer process
(:mod:`cosim.log.writer`), the one definition both sides import: the writer's replies over the
socket (:class:`Reply`) and how an instance's sample is laid out in the ring
(:func:`record_layout`).
"""

from __future__ import annotations

import enum


class Reply(bytes, enum.Enum):
    """What the writer process sends the simulation over the socket: this one byte, then an int64
    value, then (errors only) a pickled ``(type name, args)`` of ``value`` bytes.

    ========  =====  ======================================================================
    member    byte   meaning, and its value
    ========  =====  ======================================================================
    READY     ``H``  the writer has its modules and waits for the plan (0)
    READ      ``R``  the writer has taken the ring up to this word (its position)
    CPU       ``C``  the writer's CPU time from ready to the finished file (microseconds)
    BLOCKS    ``B``  how many samples it took a block at a time (the others: one by one)
    FINISHED  ``F``  the log is finished (its number of messages)
    ERROR     ``E``  an error while writing: later samples are dropped, calls still go in
    FAILED    ``X``  an error while finishing the file: the writer has ended
    ========  =====  ======================================================================

    The simulation sends the other way the plan (an int64 size, the pickled plan, the log's file
    descriptor with ``SCM_RIGHTS``), then int64 positions: how far the ring is filled.
    """

    READY = b"H"
    READ = b"R"
    CPU = b"C"
    BLOCKS = b"B"
    FINISHED = b"F"
    ERROR = b"E"
    FAILED = b"X"


def record_layout(plan) -> list[tuple[int, list, int]]:
    """Per instance: the record's length in 8-byte words, the (start, stop, is_int) of its parts
    after the two header words (Real outputs, Real inputs, other output ports, other input
    ports), and where the vehicle's scene values start (-1: none). Lengths are even (16 bytes)."""
    sc = plan.scene
    out = []
    for i, spec in enumerate(plan.slots):
        parts = []
        k = 2
        for n in (spec.n_out, spec.n_in):
            parts.append((k, k + n, False))
            k += n
        for kind in ("outputs", "inputs"):
            for _, n in spec.ports(kind):
                parts.append((k, k + n, True))
                k += n
        aux = -1
        if sc is not None and i == sc["vehicle"]:
            aux = k
            k += 6  # reference position (3), desired attitude (3), as the vehicle is sampled
        out.append((k + (k & 1), parts, aux))
    return out
