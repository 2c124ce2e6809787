"""Real-time pacing: an observer that keeps simulated time from running ahead of wall time."""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from cosim.core.master import NS, Execution, Observer, Slot


class RealtimePacer(Observer):
    """Observer that keeps simulated time from running ahead of wall time.

    At every communication point at least ``interval`` of simulated time after the previous
    check (and at every ``advanced`` call) it sleeps until the wall clock has caught up with
    ``(t - t0) / speed``. When the run is more than ``tolerance`` behind, it cannot keep up:
    the deficit is added to :attr:`behind_s`, and pacing restarts from the current instant (the
    run does not race to recover lost time, which a viewer would see as fast forward).

    Parameters
    ----------
    speed : float
        Simulated seconds per wall second (1: real time).
    interval : float
        Simulated seconds between checks (pacing resolution; 0.02 s is about 50 frames/s).
    tolerance : float
        Wall seconds the run may lag before it counts as not keeping up.
    clock, sleep : callable, optional
        ``time.monotonic`` and ``time.sleep`` (replaceable in tests).

    Attributes
    ----------
    behind_s : float
        Total wall seconds by which the run fell behind (0 when it kept up).
    max_lag_s : float
        Largest lag seen at a check [s].
    late : int
        Number of times the run fell more than ``tolerance`` behind.
    """

    def __init__(
        self,
        speed: float = 1.0,
        *,
        interval: float = 0.02,
        tolerance: float = 0.1,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        if not (math.isfinite(speed) and speed > 0):
            raise ValueError(f"speed = {speed!r} must be a finite number > 0")
        if not (math.isfinite(interval) and interval > 0):
            raise ValueError(f"interval = {interval!r} s must be > 0")
        self.speed = float(speed)
        self.interval_ns = round(interval * NS)
        self.tolerance = float(tolerance)
        self._clock = clock
        self._sleep = sleep
        self._reset()

    def _reset(self) -> None:
        self.behind_s = 0.0
        self.max_lag_s = 0.0
        self.late = 0
        self.checks = 0
        self._wall0: float | None = None
        self._wall_start: float | None = None
        self._wall_end: float | None = None
        self._sim0 = 0
        self._t_first = 0
        self._t_last = 0
        self._next = 0

    def start(self, ex: Execution) -> None:
        self._reset()
        self._next = ex.start_ns

    def finish(self, ex: Execution, error: BaseException | None) -> None:
        self._wall_end = self._clock()

    def sample(self, ex: Execution, slot: Slot, t_ns: int) -> None:
        if t_ns >= self._next:
            self._pace(t_ns)

    def advanced(self, ex: Execution, t_ns: int) -> None:
        self._pace(t_ns)

    def _pace(self, t_ns: int) -> None:
        now = self._clock()
        self._next = t_ns + self.interval_ns
        if self._wall0 is None:  # the first communication point: initialization is behind us
            self._wall0 = self._wall_start = now
            self._sim0 = self._t_first = self._t_last = t_ns
            return
        self._t_last = max(self._t_last, t_ns)
        self.checks += 1
        ahead = self._wall0 + (t_ns - self._sim0) / NS / self.speed - now
        if ahead > 0:
            self._sleep(ahead)
            return
        lag = -ahead
        self.max_lag_s = max(self.max_lag_s, lag)
        if lag > self.tolerance:
            self.late += 1
            self.behind_s += lag
            self._wall0, self._sim0 = now, t_ns

    @property
    def kept_up(self) -> bool:
        """True if the run never fell more than ``tolerance`` behind."""
        return self.late == 0

    def report(self) -> dict:
        """What happened: ``speed``, ``kept_up``, ``behind_s``, ``max_lag_s``, ``late``, ``sim_s``, ``wall_s``."""
        end = self._wall_end if self._wall_end is not None else self._clock()
        wall = (end - self._wall_start) if self._wall_start is not None else 0.0
        return {
            "speed": self.speed,
            "kept_up": self.kept_up,
            "behind_s": self.behind_s,
            "max_lag_s": self.max_lag_s,
            "late": self.late,
            "sim_s": (self._t_last - self._t_first) / NS,
            "wall_s": wall,
        }

    def warning(self) -> str | None:
        """A sentence for the user when the run could not keep up, else None."""
        if self.kept_up:
            return None
        r = self.report()
        return (
            f"the run could not keep up with {'real time' if self.speed == 1 else f'{self.speed:g} x real time'}: "
            f"it fell behind {self.late} time(s), {r['behind_s']:.2f} s in total (largest lag {r['max_lag_s']:.2f} s); "
            f"{r['sim_s']:.2f} s simulated in {r['wall_s']:.2f} s"
        )
