"""A progress bar for runs longer than a couple of seconds (tqdm, on stderr)."""

from __future__ import annotations

from cosim.core.master import NS, Execution, Observer


class ProgressBar(Observer):
    """Shows simulated time against the stop time; appears only after ``delay`` wall seconds."""

    def __init__(self, *, delay: float = 2.0, desc: str = "simulating"):
        self.delay = delay
        self.desc = desc
        self._bar = None

    def start(self, ex: Execution) -> None:
        from tqdm import tqdm

        self._t0 = ex.start_ns
        self._bar = tqdm(
            total=round(ex.duration, 6),
            unit="s",
            unit_scale=False,
            delay=self.delay,
            desc=self.desc,
            leave=False,
            dynamic_ncols=True,
            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} s sim [{elapsed}<{remaining}]",
        )

    def advanced(self, ex: Execution, t_ns: int) -> None:
        bar = self._bar
        if bar is not None:
            bar.n = (t_ns - self._t0) / NS
            bar.refresh() if bar.n >= bar.total else bar.update(0)

    def finish(self, ex: Execution, error: BaseException | None) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None
