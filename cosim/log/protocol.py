"""The socket protocol between the simulation (:mod:`cosim.log.ring`) and the log writer process
(:mod:`cosim.log.writer`): the one definition both sides import.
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
    FINISHED = b"F"
    ERROR = b"E"
    FAILED = b"X"
