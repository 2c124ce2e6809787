"""The words of the run's own records: the last ``/log`` message of a run (how it ended), and an
applied scenario event as its ``/events`` message and its ``/log`` line. The recorder writes
them (:mod:`cosim.log.recorder`), inline or through the writer process alike.
"""

from __future__ import annotations

import math

from cosim.core.master import NS, Execution, RunInterrupted


def final_message(ex: Execution, error: BaseException | None, message: str | None) -> tuple[int, str]:
    """``(foxglove.LogLevel, text)`` of the run's last ``/log`` message: ``message`` when given
    (the watchdog that abandons a hung step), else how the run ended."""
    t = ex.time_ns
    if message is not None:
        return 4, message
    if error is not None:
        interrupted = isinstance(error, (KeyboardInterrupt, RunInterrupted))
        return (
            3 if interrupted else 5,
            f"run stopped at t = {(t - ex.start_ns) / NS:g} s: {type(error).__name__}: {error}",
        )
    if getattr(ex, "terminated", None) is not None:
        e = ex.terminated
        return (
            3,
            f"run finished at t = {(t - ex.start_ns) / NS:g} s, before the stop time "
            f"{ex.stop_time:g} s: instance {e.instance!r} asked to terminate the simulation "
            "(fmi2DoStep returned Discard, fmi2GetBooleanStatus(fmi2Terminated) is true)",
        )
    return 2, f"run finished at t = {(t - ex.start_ns) / NS:g} s"


def event_message(applied) -> tuple[dict, str]:
    """The ``/events`` message of one applied event (a :class:`cosim.core.events.Applied`), and
    its ``/log`` line. ``value`` is a number (Booleans 0/1, 0 for a text); ``value_text`` as given."""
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
    ramp = f", ramp over {applied.ramp:g} s" if applied.ramp else ""
    text = (
        f"event: {applied.variable} = {message['value_text']} at t = {applied.time:g} s "
        f"(scheduled {applied.scheduled:g} s{ramp})"
    )
    return message, text
