"""The paper's figures 3-6 as PNG files, drawn from the MCAP log of a run or from the run itself.

Figures (Section 4 of the paper, "Numerical simulation"):

- ``fig3_path.png``: the flown path (plant x, y, z) and the desired trajectory
  (x_d, y_d, z_d) in space.
- ``fig4_states.png``: position xi = (x, y, z) and attitude eta = (phi, theta, psi) over time,
  desired values dashed (x_d, y_d, z_d from the trajectory, phi_d, theta_d, psi_d from the posture
  controller's outputs).
- ``fig5_errors.png``: position errors x - x_d, ... as the posture controller saw them
  (``/posture/inputs``) and attitude errors phi - phi_d, ... as the attitude controller saw them
  (``/attitude/inputs``).
- ``fig6_inputs.png``: the control inputs: thrust F (``/posture/outputs``), torques tau_phi,
  tau_theta, tau_psi and rotor speeds w1..w4 (``/attitude/outputs``).

Scenario events (``/events``, cosim.core.events) are marked in the figures over time as dotted
vertical lines at the times they took effect, named on the top axes.

A figure is drawn only when every topic and field it plots is in the log with at least one
message; otherwise it is skipped.

Memory independent of the run's length. Every plotted quantity (a field, or one computed per
message such as ``x - x_d``) goes through a :class:`cosim.log.decimate.Envelope` of ``columns``
time buckets (2048 by default, about twice the widest axis in pixels): each line is drawn
through the first, last, smallest and largest sample of every bucket, which looks the same as
the line through every sample at the figure's width (peaks included), and at most
``4 * columns`` points per line are held, whatever the length of the run (a path in space:
``8 * columns``, the extremes of x, y and z). The samples come from either source, through the
same :class:`FigureCollector`:

- a log, streamed in batches (:func:`cosim.log.reader.iter_batches`): :func:`plot_log`,
  :func:`plot_report`, ``cosim plot FILE.mcap``;
- the run itself, :class:`FigureObserver` beside the recorder (it sees the very values the
  recorder writes): ``run_scenario(..., figures=True)`` then :func:`plot_data`. This is what
  ``cosim run`` needs for an hour-long run: reading an hour's log back (JSON decoding of millions
  of messages) takes minutes, the run's own observer nothing after the run.

Both give the same figures (tests/test_figures.py checks it; the PNG files of a simulated hour
drawn both ways are identical).

What that costs for an hour's run, drawn both ways, is measured in docs/speed.md ("Long runs
stay flat").

Other systems: a log whose instances are not (a part of) the paper's system (``trajectory``,
``posture``, ``attitude``, ``plant``) and from which no paper figure can be drawn gets one
figure per instance instead, ``<instance>_outputs.png``: every numeric output channel field
over simulation time (Real as lines, Integer and Boolean as steps, since they hold between
communication points). What cannot be drawn (String fields, channels without messages or not
of flat numbers) is said in :attr:`PlotReport.notes`; :func:`plot_report` returns both. Drawing uses matplotlib's object API with the Agg canvas
(:class:`matplotlib.figure.Figure` and ``FigureCanvasAgg``), never ``pyplot``, so it leaves the
global backend and figure state of the process alone.

Modules: :mod:`cosim.analysis.figdata` collects what the figures draw, :mod:`cosim.analysis.figures`
draws and saves them; this one plans what to draw (:func:`plan_figures`), where, and says what
could not be drawn.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.analysis.figdata import (
    _OUTPUTS,
    FIGURE_NEEDS,
    FigureCollector,
    FigureData,
    FigureObserver,
    TopicInfo,
    collect_log,
    collect_series,
    log_catalog,
    paper_figures,
)
from cosim.log.decimate import COLUMNS

__all__ = [
    "COLUMNS",
    "FIGURES",  # noqa: F822 - a lazy attribute (the module's __getattr__): it imports matplotlib
    "FigureCollector",
    "FigureData",
    "FigureObserver",
    "PlotReport",
    "collect_log",
    "collect_series",
    "plot_data",
    "plot_log",
    "plot_report",
]


def __getattr__(name: str):
    """:data:`cosim.analysis.figures.FIGURES`, importable from here too, imported when first asked
    for: it imports matplotlib (half a second), which planning the figures (:func:`plan_figures`)
    and a run's own process, whose figures are drawn by other processes
    (:mod:`cosim.analysis.drawer`), never need."""
    if name == "FIGURES":
        from cosim.analysis.figures import FIGURES

        return FIGURES
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def plot_log(
    path: str | os.PathLike[str], out_dir: str | os.PathLike[str], *, prefix: str | None = None, columns: int = COLUMNS
) -> list[Path]:
    """Draw the paper's figures 3-6 from an MCAP log and write them as PNG files.

    Parameters
    ----------
    path : str or os.PathLike
        MCAP log of a run (finished or not; see :func:`cosim.log.reader.read_topics`).
    out_dir : str or os.PathLike
        Directory for the PNG files; created if missing.
    prefix : str, optional
        Prepended as is to every file name (``prefix="run1_"`` gives ``run1_fig3_path.png``).
    columns : int
        Time buckets per line (module docstring); the memory held does not depend on the log.

    Returns
    -------
    list of pathlib.Path
        The files written, in figure order. A figure whose topics or fields are missing from the
        log (or have no message) is skipped and not listed.

    Raises
    ------
    ValueError
        If `path` is not an MCAP file, or a topic a figure needs is not a JSON channel of flat
        numeric objects.

    Examples
    --------
    >>> plot_log("logs/paper.mcap", "logs/plots")  # doctest: +SKIP
    [PosixPath('logs/plots/fig3_path.png'), ..., PosixPath('logs/plots/fig6_inputs.png')]
    """
    return plot_report(path, out_dir, prefix=prefix, columns=columns).written


@dataclass
class PlotReport:
    """What :func:`plot_report` drew and what it could not.

    Attributes
    ----------
    written : list of pathlib.Path
        The PNG files written.
    notes : list of str
        One line per thing that could not be drawn, naming it and why.
    paper : bool
        Whether the log was treated as the paper's system (figures 3-6) or generically.
    """

    written: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    paper: bool = True


def plot_report(
    path: str | os.PathLike[str], out_dir: str | os.PathLike[str], *, prefix: str | None = None, columns: int = COLUMNS
) -> PlotReport:
    """Draw what can be drawn from a log: the paper's figures, or one figure per instance.

    The paper's figures 3-6 (as :func:`plot_log` documents) when the log is of the paper's
    system: some paper figure can be drawn, or every instance in the log is one of the paper's.
    Otherwise every numeric field of every ``/<instance>/outputs`` channel over time, one figure
    per instance (``<prefix><instance>_outputs.png``). Raises ValueError if `path` is not MCAP,
    and :class:`PlotLimitError` (a ValueError) when the log holds more to draw than the caps allow
    (:func:`check_limits`), before any message is read.
    """
    catalog = log_catalog(path)
    check_limits(path, catalog)
    return plot_data(collect_log(path, columns=columns, catalog=catalog), out_dir, prefix=prefix)


#: The caps on what :func:`plot_report` draws from a log of another system, and their variables:
#: ``/<instance>/outputs`` channels (one figure each), and the characters of a drawn channel's
#: topic or field name (a title, a file name, a label). ``0`` lifts a cap.
PLOT_CAPS = {"COSIM_PLOT_MAX_CHANNELS": 100, "COSIM_PLOT_MAX_NAME": 256}


class PlotLimitError(ValueError):
    """A log holds more to draw than a cap of :data:`PLOT_CAPS` allows, or a cap's value is bad."""


def plot_cap(name: str) -> int | None:
    """The cap ``name`` of :data:`PLOT_CAPS` from the environment (None: lifted)."""

    raw = os.environ.get(name, "").strip()
    if not raw:
        return PLOT_CAPS[name]
    if not raw.isdigit():
        raise PlotLimitError(f"{name}={raw!r} is not a whole number >= 0 (default {PLOT_CAPS[name]}; 0: no cap)")
    return int(raw) or None


def check_limits(path, catalog: Mapping[str, TopicInfo]) -> None:
    """Raise :class:`PlotLimitError` if the log holds more to draw than the caps allow: the paper's
    figures read fixed topics, a log of another system is drawn one figure per output channel."""
    if paper_figures(catalog)[0]:
        return
    drawn = [t for t in catalog if _OUTPUTS.match(t)]
    channels, longest = plot_cap("COSIM_PLOT_MAX_CHANNELS"), plot_cap("COSIM_PLOT_MAX_NAME")
    if channels is not None and len(drawn) > channels:
        raise PlotLimitError(
            f"{path}: {len(drawn)} /<instance>/outputs channels to draw, one figure each: more than "
            f"cosim plot draws (at most {channels}; COSIM_PLOT_MAX_CHANNELS raises the cap, 0 lifts it)"
        )
    if longest is None:
        return
    for topic in drawn:
        for kind, name in [("topic", topic), *(("field", f) for f in catalog[topic].fields or ())]:
            if len(name) > longest:
                raise PlotLimitError(
                    f"{path}: a {kind} name of {len(name)} characters ({name[:40]!r}...), longer than "
                    f"cosim plot draws (at most {longest}; COSIM_PLOT_MAX_NAME raises the cap, 0 lifts it)"
                )


def plot_data(data: FigureData, out_dir: str | os.PathLike[str], *, prefix: str | None = None) -> PlotReport:
    """Draw the figures from collected data (:func:`collect_log`, :class:`FigureObserver`)."""
    jobs, report = plan_figures(data, out_dir, prefix=prefix)
    for job in jobs:
        report.written.append(draw_figure(data, job))
    return report


@dataclass(frozen=True)
class FigureJob:
    """One figure to draw and its file: a paper figure (``name`` of :data:`FIGURES`) or, for
    another system, the figure of one ``/<instance>/outputs`` channel (``topic``, ``fields``)."""

    target: Path
    name: str
    topic: str | None = None
    fields: tuple[str, ...] = ()


def plan_figures(
    data: FigureData, out_dir: str | os.PathLike[str], *, prefix: str | None = None
) -> tuple[list[FigureJob], PlotReport]:
    """The figures the data gives, in order (each drawn by :func:`draw_figure`), and a report
    that notes what cannot be drawn (its ``written`` is empty)."""
    out = Path(out_dir)
    report = PlotReport(paper=data.paper)
    jobs: list[FigureJob] = []
    if data.paper:
        for name, needs in FIGURE_NEEDS.items():  # FIGURES' names and needs, in paper order
            missing = _missing(data, needs)
            if missing:
                report.notes.append(f"{name}: not drawn, the log lacks {'; '.join(missing)}")
                continue
            jobs.append(FigureJob(out / f"{prefix or ''}{name}", name))
        return jobs, report
    topics = [t for t in data.topics if _OUTPUTS.match(t)]
    if not topics:
        report.notes.append("the log has no /<instance>/outputs channel: nothing to draw")
        return jobs, report
    for topic in topics:
        instance = _OUTPUTS.match(topic).group(1)
        types = data.types.get(topic, {})
        if topic in data.errors:
            report.notes.append(f"{topic}: not drawn ({data.errors[topic]})")
            continue
        if data.counts.get(topic, 0) == 0:
            report.notes.append(f"{topic}: not drawn, the channel has no message")
            continue
        for name in (n for n, kind in types.items() if kind == "string"):
            report.notes.append(f"{topic} field {name!r}: not drawn, it is a String")
        names = [k for (t, k), (_, v) in data.traces.items() if t == topic and not np.all(np.isnan(v))]
        if not names:
            report.notes.append(f"{topic}: not drawn, it has no numeric field")
            continue
        jobs.append(FigureJob(out / f"{prefix or ''}{instance}_outputs.png", instance, topic, tuple(names)))
    return jobs, report


def draw_figure(data: FigureData, job: FigureJob) -> Path:
    """Draw one figure of :func:`plan_figures` and write its PNG file (its folder made first)."""
    from cosim.analysis import figures

    job.target.parent.mkdir(parents=True, exist_ok=True)
    if job.topic is None:
        fig = {name: draw for name, draw, _ in figures.FIGURES}[job.name](data)
        if data.events and job.name != "fig3_path.png":
            figures._mark_events(fig, data.events)
    else:
        topic, fields = job.topic, list(job.fields)
        fig = figures._instance_figure(job.name, data, topic, fields, data.types.get(topic, {}))
    figures._save_png(fig, job.target)
    return job.target


def _missing(data: FigureData, needs: Mapping[str, Sequence[str]]) -> list[str]:
    """What a figure needs that the data lacks, one ``"topic fields"`` entry per topic."""
    missing = []
    for topic, fields in needs.items():
        present = data.present.get(topic)
        if present is None:
            missing.append(f"{topic} {', '.join(fields)}")
            continue
        lacking = [f for f in fields if f not in present]
        if lacking or data.counts.get(topic, 0) == 0:
            missing.append(f"{topic} {', '.join(lacking) or '(no messages)'}")
    return missing
