"""One SIGINT or SIGTERM stops every command within about a second (exit 130 / 143).

Two ways to stop, chosen by what the main thread is doing:

immediate (the default)
    The signal handler raises :class:`Interrupted` (a KeyboardInterrupt) wherever the main thread
    is: a sweep waiting for its workers, a plot, a recovery, the stability check, a blocking
    read of a FIFO. ``finally`` blocks close what was open.
cooperative (inside :func:`cooperative`: a run, a replay)
    FMU code may be running on the main thread, and pythonfmu turns an exception raised inside
    it into fmi2Fatal, so the handler only asks the master to stop at its next tick
    (:func:`cosim.core.master.request_stop`); the master unwinds and the recorder finishes the log.

deferred (inside :func:`deferred`: the start-up's imports and the parser)
    The handler only notes the signal (and asks a master to stop); it is raised as
    :class:`Interrupted` when the block ends, so no import is cut in half (a half-imported
    extension module cannot be imported again in the same process) and no signal is lost in
    code that swallows exceptions. The command line installs the handler in this mode as its
    very first statement.

Either way a watchdog thread starts with the first signal. If the command has not returned
after :data:`GRACE_S` (cooperative; an FMU step that does not return) or :data:`CLEANUP_S`
(immediate; a cleanup that hangs), it finishes every open log itself, saying in ``/log`` which
step was abandoned, removes the run's temporary folder and leaves the process with the signal's
exit code: a thread stuck inside a C call cannot be unwound, only left. A second signal stops at
once (it raises in cooperative mode too).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
import threading

from cosim.util.units import NS

# cosim.core.master (numpy) is imported lazily: the handler is installed first thing in ``cosim``'s
# main, and a signal during the imports that follow must not meet a half-imported module.

EXIT_CODES = {"SIGINT": 130, "SIGTERM": 143}

_ENV_PROBLEMS: list[str] = []


def _seconds(name: str, default: float) -> float:
    """A number of seconds >= 0 from the environment; a bad value is noted (:func:`env_problems`)
    and the default used, so that the module always imports."""
    raw = os.environ.get(name, "").strip()
    if not raw:
        return default
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value >= 0):
        _ENV_PROBLEMS.append(f"{name}={raw!r} must be a number of seconds >= 0, e.g. {name}={default:g}")
        return default
    return value


def env_problems() -> list[str]:
    """The environment variables of this module with values that are not numbers of seconds."""
    return list(_ENV_PROBLEMS)


#: Seconds a run may take to reach its next tick after a signal before its step is abandoned.
GRACE_S = _seconds("COSIM_STOP_GRACE", 1.0)
#: Seconds the cleanup after an immediate stop may take before the process leaves regardless.
CLEANUP_S = _seconds("COSIM_STOP_CLEANUP", 5.0)

_cooperative = 0
_deferred = 0
_early = [False]  # install_early's deferral is pending
_signals: list[str] = []
_done = threading.Event()
_watchdog: threading.Thread | None = None


class Interrupted(KeyboardInterrupt):
    """The command was stopped by a signal; ``reason`` is ``SIGINT`` or ``SIGTERM``."""

    def __init__(self, reason: str):
        self.reason = reason
        super().__init__(reason)


def exit_code(reason: str | None) -> int:
    return EXIT_CODES.get(reason or "", 130)


@contextlib.contextmanager
def cooperative():
    """While inside, a first signal asks the run to stop at its next tick instead of raising."""
    global _cooperative
    _cooperative += 1
    try:
        yield
    finally:
        _cooperative -= 1


@contextlib.contextmanager
def deferred():
    """While inside, a signal is noted, not raised; it is raised when the block ends."""
    global _deferred
    _deferred += 1
    try:
        yield
    finally:
        _deferred -= 1
        if _early[0]:  # the command line's start-up deferral ends with its first block
            _early[0] = False
            _deferred -= 1
    if _signals and not _deferred and not _cooperative:
        raise Interrupted(_signals[0])


_NAMES = {signal.SIGINT: "SIGINT", signal.SIGTERM: "SIGTERM"}


def handler(signum, frame) -> None:
    """The SIGINT / SIGTERM handler of ``cosim`` (module docstring)."""
    name = _NAMES.get(signum) or f"signal {signum}"
    first = not _signals
    _signals.append(name)
    master = sys.modules.get("cosim.core.master")
    request = getattr(master, "request_stop", None) if master is not None else None
    if request is not None:
        request(name)
    if _deferred and len(_signals) == 1:
        return  # raised when the start-up's block ends
    if first:
        _start_watchdog(name, GRACE_S if _cooperative else CLEANUP_S)
        if _cooperative:
            return
    raise Interrupted(name)


def install_early() -> None:
    """The handler, at once, in deferred mode (the command line's first statement)."""
    global _deferred
    if signal.getsignal(signal.SIGINT) is handler:
        return
    _deferred += 1  # until the end of the first :func:`deferred` block (run_cli's)
    _early[0] = True
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, handler)


def install() -> dict:
    """Install the handler for SIGINT and SIGTERM; return the previous handlers.

    Already installed (:func:`install_early`, or the command line's ``main`` before ``run_cli``):
    a signal that came meanwhile is kept, not cleared, and stays deferred until the caller's
    :func:`deferred` block ends.
    """
    if signal.getsignal(signal.SIGINT) is handler and signal.getsignal(signal.SIGTERM) is handler:
        return {s: handler for s in (signal.SIGINT, signal.SIGTERM)}
    master = sys.modules.get("cosim.core.master")
    if master is not None and hasattr(master, "clear_stop_request"):
        master.clear_stop_request()
    _signals.clear()
    _done.clear()
    return {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}


def restore(previous: dict) -> None:
    """The command returned: disarm the watchdog and put the previous handlers back."""
    _done.set()
    for sig, h in previous.items():
        signal.signal(sig, h)


def _start_watchdog(reason: str, grace: float) -> None:
    global _watchdog
    if _watchdog is not None and _watchdog.is_alive():
        return
    _watchdog = threading.Thread(target=_watch, args=(reason, grace), name="cosim-stop-watchdog", daemon=True)
    _watchdog.start()


def _watch(reason: str, grace: float) -> None:
    if _done.wait(grace):
        return
    abandon(reason, grace)


def abandon(reason: str, grace: float) -> None:
    """Finish every open log, say what was abandoned, clean up and leave with the signal's code."""
    from cosim.log import files as logfile
    from cosim.log.recorder import active_recorders, finishing_recorders
    from cosim.util import scratch

    lines = []
    for rec in active_recorders():
        ex = rec._ex
        inst = rec.stepping(ex)
        t = (ex.time_ns - ex.start_ns) / NS
        what = f"instance {inst!r} did not return from its step" if inst else "the run did not reach its next tick"
        msg = f"stopped by {reason}: {what} at t = {t:g} s within {grace:g} s; the step was abandoned"
        try:
            rec.finish(ex, None, message=msg)
            lines.append(f"{msg}; the log {rec.path} is finished and readable" if rec.path else msg)
        except Exception as e:  # report and leave regardless
            lines.append(f"{msg}; the log could not be finished: {e}")
    for rec in finishing_recorders():  # stuck finishing (a writer that does not answer)
        rec.kill_writer()
        claim = rec._claim
        if claim is not None and claim.committed:
            continue
        where = ""
        if claim is not None:
            where = f"; what was written is in {claim.partial} ('cosim recover {claim.partial}' indexes it)"
        lines.append(f"stopped by {reason}: the log could not be finished within {grace:g} s{where}")
    if not lines:
        lines.append(f"stopped by {reason}: the command did not stop within {grace:g} s and was abandoned")
    for line in lines:
        _write_err(f"cosim: {line}\n")
    logfile.release_all()  # a log claimed but never started: its empty partial file goes
    scratch.cleanup()
    _write_err("")
    os._exit(exit_code(reason))


def _write_err(text: str) -> None:
    try:
        if text:
            sys.stderr.write(text)
        sys.stderr.flush()
        if sys.stdout is not None:
            sys.stdout.flush()
    except (OSError, ValueError):
        pass
