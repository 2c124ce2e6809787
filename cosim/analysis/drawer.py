"""A run's figures drawn by processes started with the run, off the run's critical path.

Drawing the paper's four figures takes about 1.5 s of CPU after a 60 s run, and importing
matplotlib another half second; a run that drew them in its own process kept its user waiting
for both after the loop. :class:`FigureDrawers` starts :data:`PROCESSES` processes
(``python -m cosim.analysis.drawer``) when the run starts: each imports matplotlib and draws a
small figure once (fonts, the Agg canvas) while the FMUs load and the loop runs, at a lower
priority (``os.nice(NICE)``) so that it takes what the simulation and its log writer leave of the
cores; when the run ends they get the run's priority back, still importing or not (Linux
grants that to root and within ``RLIMIT_NICE``; otherwise they draw at the lower one), since
then the user waits for them. :meth:`FigureDrawers.draw` plans the figures in the run's process
(:func:`cosim.analysis.plot.plan_figures`: the same names and notes), hands each process the
collected data (:class:`cosim.analysis.figdata.FigureData`, pickled through its standard input)
and a share of the figures, round robin in figure order, and waits for their answers. The files
are the ones :func:`cosim.analysis.plot.plot_data` writes in process (the same drawing code:
tests/test_figure_drawers.py compares their pixels).

Failures are reported as before: a figure that cannot be written is the same
:class:`~cosim.log.files.CannotWrite` (or OSError) raised in the caller, the first in figure order;
a process that dies or answers nothing is :class:`FigureDrawingFailed`, naming how it ended. A
process that cannot be started at all leaves the drawing to the caller's process.

No process outlives the run: :meth:`FigureDrawers.close` (idempotent, in every ``finally``) kills
and reaps them, each asks the kernel for SIGTERM when its parent dies (``PR_SET_PDEATHSIG``: a
run killed with SIGKILL), and one that finds its standard input closed before its data leaves.
They ignore SIGINT (a Ctrl-C at the terminal reaches the whole process group): the run acts on
the signal, finishes its log and ends them.
"""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import threading
from pathlib import Path

from cosim.util.processes import child_env, describe_exit

#: Drawing processes per run: this project's machines have two cores, and the four paper figures
#: split into two halves of about the same cost (figures 3 and 5, 4 and 6).
PROCESSES = 2

#: How much lower the drawing processes' priority is (``os.nice``): they import while the
#: simulation and its log writer fill the cores, and must not slow them down.
NICE = 10


class FigureDrawingFailed(OSError):
    """A drawing process ended without drawing its figures (killed, crashed, or an error that is
    not a file's): an OSError, so that a run reports it as a figure it cannot write
    (``strerror`` says how, no file name)."""

    def __init__(self, message: str):
        super().__init__(0, message)


class FigureDrawers:
    """The drawing processes of one run (module docstring): started here, used once by
    :meth:`draw`, ended by :meth:`close`."""

    def __init__(self, processes: int = PROCESSES):
        self.procs: list[subprocess.Popen] = []
        env = child_env()
        try:
            for _ in range(max(1, processes)):
                self.procs.append(
                    subprocess.Popen(
                        [sys.executable, "-m", "cosim.analysis.drawer", str(os.getpid())],
                        stdin=subprocess.PIPE,
                        stdout=subprocess.PIPE,
                        stderr=subprocess.PIPE,
                        env=env,
                    )
                )
        except OSError:  # no process to be had (a process limit): the caller's process draws
            self.close()

    def draw(self, data, out_dir, *, prefix: str | None = None):
        """Draw the figures of ``data`` into ``out_dir``: a :class:`cosim.analysis.plot.PlotReport`
        as :func:`cosim.analysis.plot.plot_data` returns. Raises CannotWrite / OSError for a figure
        that cannot be written, :class:`FigureDrawingFailed` for a process that died. The
        processes are ended on the way out, whatever happens."""
        from cosim.analysis.plot import draw_figure, plan_figures

        try:
            jobs, report = plan_figures(data, out_dir, prefix=prefix)
            procs = self.procs[: len(jobs)]
            if not procs:  # nothing to draw, or no process: what there is, drawn here
                report.written += [draw_figure(data, job) for job in jobs]
                return report
            shares = [jobs[i :: len(procs)] for i in range(len(procs))]
            self._restore_priority()
            answers = self._exchange(procs, [pickle.dumps((data, s), protocol=pickle.HIGHEST_PROTOCOL) for s in shares])
            done: dict[int, Path] = {}
            failure: tuple[int, BaseException] | None = None
            for proc, share, (out, err) in zip(procs, shares, answers, strict=True):
                results = _results(proc, out, err)
                for k, (kind, value) in enumerate(results):
                    index = jobs.index(share[k])
                    if kind == "written":
                        done[index] = Path(value)
                    elif failure is None or index < failure[0]:
                        failure = (index, _error(value))
                        break
            if failure is not None:
                raise failure[1]
            report.written += [done[i] for i in sorted(done)]
            return report
        finally:
            self.close()

    def _restore_priority(self) -> None:
        """The run has ended and its user waits for the figures: the processes get the run's
        priority back, whether they still import or wait for their data (granted to root and
        within ``RLIMIT_NICE``; else they draw at the lower one)."""
        mine = os.getpriority(os.PRIO_PROCESS, 0)
        for proc in self.procs:
            try:
                os.setpriority(os.PRIO_PROCESS, proc.pid, mine)
            except OSError:  # not allowed, or it has ended (then draw says how)
                pass

    def _exchange(self, procs, payloads) -> list[tuple[bytes, bytes]]:
        """Each process its payload, and its answer (stdout, stderr) once it has ended."""
        answers: list[tuple[bytes, bytes] | None] = [None] * len(procs)

        def talk(i: int) -> None:
            try:
                answers[i] = procs[i].communicate(payloads[i])
            except (OSError, ValueError):  # the process was ended under us (close)
                answers[i] = (b"", b"")

        threads = [threading.Thread(target=talk, args=(i,), daemon=True) for i in range(len(procs))]
        for t in threads:
            t.start()
        for t in threads:
            while t.is_alive():  # a short wait at a time: a signal is acted on at once
                t.join(0.05)
        return [a or (b"", b"") for a in answers]

    def close(self) -> None:
        """Kill and reap every drawing process still running (may be called again)."""
        for proc in self.procs:
            if proc.poll() is None:
                proc.kill()
            for stream in (proc.stdin, proc.stdout, proc.stderr):
                try:
                    if stream is not None:
                        stream.close()
                except OSError:
                    pass
            proc.wait()
        self.procs = []


def draw_figures(data, out_dir, drawers: FigureDrawers | None = None, *, prefix: str | None = None):
    """The figures of ``data`` drawn by ``drawers`` when they have processes, else in this
    process (:func:`cosim.analysis.plot.plot_data`): the same report and files either way."""
    if drawers is not None and drawers.procs:
        return drawers.draw(data, out_dir, prefix=prefix)
    from cosim.analysis.plot import plot_data

    return plot_data(data, out_dir, prefix=prefix)


def _results(proc, out: bytes, err: bytes) -> list[tuple[str, object]]:
    """A process's answer: ``("written", path)`` per figure, or ``("error", (kind, ...))`` last
    (kind ``CannotWrite``, ``OSError`` or ``error``); raises :class:`FigureDrawingFailed` when it
    gave none."""
    try:
        return pickle.loads(out)
    except Exception:
        lines = err.decode(errors="replace").strip().splitlines()
        last = f": {lines[-1]}" if lines else ""
        raise FigureDrawingFailed(
            f"the drawing process {proc.pid} ended without drawing its figures ({describe_exit(proc.poll())}){last}"
        ) from None


def _error(value) -> BaseException:
    """The exception a process reported, for the caller: a file's error as it was raised."""
    kind, *args = value
    if kind == "CannotWrite":
        from cosim.log.files import CannotWrite

        return CannotWrite(*args)
    if kind == "OSError":
        errno_, strerror, filename = args
        return OSError(errno_, strerror, filename) if filename is not None else OSError(errno_, strerror)
    return FigureDrawingFailed(f"drawing a figure failed: {args[0]}")


def _die_with_parent(parent: int) -> None:
    """SIGTERM when the parent dies (Linux); leave now if it is gone already."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # pragma: no cover - not Linux
        pass
    if os.getppid() != parent:
        os._exit(0)


def _warm_up() -> None:
    """Draw a small figure once: the fonts and the canvas are loaded before the data comes."""
    import io

    from cosim.analysis.figures import _figure

    fig = _figure((2.0, 1.5), margins={})
    ax = fig.add_subplot()
    ax.plot([0.0, 1.0], [0.0, 1.0], label="φ")
    ax.set_xlabel("time [s]")
    ax.legend(fontsize="small")
    fig.savefig(io.BytesIO(), dpi=60, format="png")


def _draw(data, jobs) -> list[tuple[str, object]]:
    from cosim.analysis.plot import draw_figure
    from cosim.log.files import CannotWrite

    results: list[tuple[str, object]] = []
    for job in jobs:
        try:
            results.append(("written", str(draw_figure(data, job))))
        except CannotWrite as e:
            results.append(("error", ("CannotWrite", e.path, e.reason, e.errno)))
            break
        except OSError as e:
            results.append(("error", ("OSError", e.errno, e.strerror or str(e), e.filename)))
            break
        except Exception as e:  # a drawing bug: reported by the run as a figure failure
            results.append(("error", ("error", f"{type(e).__name__}: {e}")))
            break
    return results


def main(argv: list[str]) -> int:
    """The drawing process: import, warm up, read ``(data, jobs)`` from stdin, draw, answer."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(int(argv[1]))
    try:
        os.nice(NICE)
    except OSError:  # pragma: no cover - not allowed: draw at the same priority
        pass
    _warm_up()
    raw = sys.stdin.buffer.read()
    if not raw:  # the run ended without figures
        return 0
    data, jobs = pickle.loads(raw)
    answer = pickle.dumps(_draw(data, jobs))
    try:
        sys.stdout.buffer.write(answer)
        sys.stdout.buffer.flush()
    except BrokenPipeError:  # the run is gone
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
