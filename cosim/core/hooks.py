"""What watches and changes a run from outside the algorithm: observers, manipulators, stop
requests, and the errors a run ends with. The master calls these; they never call the master
back except through :meth:`Execution.set_input`.
"""

from __future__ import annotations

import ctypes
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from cosim.core.master import Execution
    from cosim.core.slot import Slot


class NonFiniteError(RuntimeError):
    """An output that feeds a connection or the log is NaN or infinite."""

    def __init__(self, instance: str, signal: str, value: float, time: float):
        self.instance, self.signal, self.value, self.time = instance, signal, value, time
        super().__init__(
            f"non-finite value {value!r} of {instance}.{signal} (produced by instance {instance!r}) at t = {time:.6g} s"
        )


class RunInterrupted(Exception):
    """The run was asked to stop (SIGINT, SIGTERM) and stopped between two ticks."""

    def __init__(self, reason: str, time: float):
        self.reason, self.time = reason, time
        super().__init__(f"stopped by {reason} at t = {time:.6g} s")


_stop_request: list[str] = []


#: Nonzero while a stop is requested: what the compiled tick loop (cosim.core.cloop) reads.
_stop_flag = ctypes.c_int(0)


def request_stop(reason: str) -> None:
    """Ask every running execution to stop at its next tick (safe to call from a signal handler).

    Stopping between ticks, not inside an FMU call, matters for pythonfmu FMUs: a Python
    exception raised inside the FMU's own code would come back as fmi2Fatal instead.
    """
    _stop_request.append(reason)
    _stop_flag.value = 1


def pending_stop(first: bool = False) -> str | None:
    """The reason of a stop request not yet cleared (the last one, or the ``first``), else None."""
    if not _stop_request:
        return None
    return _stop_request[0] if first else _stop_request[-1]


def clear_stop_request() -> None:
    _stop_request.clear()
    _stop_flag.value = 0


class Observer:
    """Watches an execution; override what you need. Called by the master, never the reverse.

    Call order: ``start`` once before initialization (instances and variables are known, values
    are not yet); ``sample`` at every communication point of
    every instance (only for observers that override it); ``advanced`` every ``progress_interval``
    of simulated time; ``finish`` exactly once, also when the run fails (``error`` set).

    ``reads_only``: set it True on an observer whose ``sample`` changes no value (of a slot, the
    bus or another observer's view): then the compiled tick loop may make the MCAP recorder's
    samples in C beside it, since no order between them can change what either sees.
    """

    reads_only = False

    def start(self, ex: Execution) -> None:
        """The run is about to initialize; instances and their variables are known."""

    def sample(self, ex: Execution, slot: Slot, t_ns: int) -> None:
        """``slot.inputs`` / ``slot.outputs`` hold the values of the instance at ``t_ns``."""

    def advanced(self, ex: Execution, t_ns: int) -> None:
        """Simulated time reached ``t_ns``."""

    def finish(self, ex: Execution, error: BaseException | None) -> None:
        """The run ended (``error`` is None on success)."""


class Manipulator:
    """Changes an execution before a tick (scenario events, overrides)."""

    def before_tick(self, ex: Execution, n: int, t_ns: int) -> None:
        """Called before tick ``n`` at time ``t_ns``; may call :meth:`Execution.set_input`."""

    def next_tick(self, ex: Execution, n: int) -> int | None:
        """The first tick from ``n`` on whose ``before_tick`` may change anything (None: none).

        The compiled tick loop calls :meth:`before_tick` only at those ticks; the default, ``n``,
        means every tick (such a manipulator runs with the Python loop)."""
        return n
