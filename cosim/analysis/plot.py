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

Measured on the project's loaded 2-core machine: ``cosim run paper --stop-time 3600`` with the
figures from its observer peaks at 234 MB resident and draws them in 6.5 s (the 600 s run before:
2.2 GB and 422 s, reading the log into arrays); ``cosim plot`` of that hour's 1.7 GB log takes
3 min 45 s at 160 MB (JSON decoding of 12 million messages is most of it).

Other systems: a log whose instances are not (a part of) the paper's system (``trajectory``,
``posture``, ``attitude``, ``plant``) and from which no paper figure can be drawn gets one
figure per instance instead, ``<instance>_outputs.png``: every numeric output channel field
over simulation time (Real as lines, Integer and Boolean as steps, since they hold between
communication points). What cannot be drawn (String fields, channels without messages or not
of flat numbers) is said in :attr:`PlotReport.notes`; :func:`plot_report` returns both. Drawing uses matplotlib's object API with the Agg canvas
(:class:`matplotlib.figure.Figure` and ``FigureCanvasAgg``), never ``pyplot``, so it leaves the
global backend and figure state of the process alone.
"""

from __future__ import annotations

import io
import os
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from quadmodel.params import ROTORS

from cosim.log.decimate import COLUMNS, Envelope
from cosim.log.reader import IO_TOPIC, Series, iter_batches, summary_info

__all__ = [
    "COLUMNS",
    "FIGURES",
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

PLANT_OUT = "/plant/outputs"
TRAJ_OUT = "/trajectory/outputs"
POSTURE_IN = "/posture/inputs"
POSTURE_OUT = "/posture/outputs"
ATTITUDE_IN = "/attitude/inputs"
ATTITUDE_OUT = "/attitude/outputs"

_DPI = 120
_DESIRED = {"linestyle": "--", "linewidth": 1.2}
#: Rotors 1-4 in figure 6: a colour and a line style each, so that overlapping curves stay apart.
ROTOR_STYLES = (
    {"color": "tab:red", "linestyle": "-", "linewidth": 1.4},
    {"color": "tab:blue", "linestyle": "--", "linewidth": 1.4},
    {"color": "tab:green", "linestyle": ":", "linewidth": 1.8},
    {"color": "tab:purple", "linestyle": "-.", "linewidth": 1.4},
)
_ACTUAL = {"linewidth": 1.2}


# ------------------------------------------------------------------------------------------------
# What is plotted: traces, one envelope each
# ------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Trace:
    """One plotted quantity of one topic: its fields, or a value computed per message from them.

    ``compute(columns)`` returns an array of shape ``(n,)`` or ``(n, k)`` from the batch's
    ``{field: array}``; None: the fields themselves as ``k = len(fields)`` keys.
    """

    topic: str
    key: str
    fields: tuple[str, ...]
    compute: Callable[[Mapping[str, np.ndarray]], np.ndarray] | None = None

    def values(self, columns: Mapping[str, np.ndarray]) -> np.ndarray:
        if self.compute is None:
            return np.column_stack([columns[f] for f in self.fields])
        return self.compute(columns)


def _field(topic: str, name: str) -> Trace:
    return Trace(topic, name, (name,))


def _error(topic: str, name: str) -> Trace:
    """``name - name_d`` per message: what the controller saw as its error."""
    d = f"{name}_d"
    return Trace(topic, f"{name} - {d}", (name, d), lambda c: c[name] - c[d])


def _rotor_deviation(name: str) -> Trace:
    def compute(c):
        mean = (c["w1"] + c["w2"] + c["w3"] + c["w4"]) / 4.0
        return c[name] - mean

    return Trace(ATTITUDE_OUT, f"{name} - mean", ROTORS, compute)


_FIG3 = (Trace(PLANT_OUT, "x, y, z", ("x", "y", "z")), Trace(TRAJ_OUT, "x_d, y_d, z_d", ("x_d", "y_d", "z_d")))
_FIG4 = (
    *(_field(PLANT_OUT, n) for n in ("x", "y", "z", "phi", "theta", "psi")),
    *(_field(TRAJ_OUT, n) for n in ("x_d", "y_d", "z_d")),
    *(_field(POSTURE_OUT, n) for n in ("phi_d", "theta_d", "psi_d")),
)
_FIG5 = (
    *(_error(POSTURE_IN, n) for n in ("x", "y", "z")),
    *(_error(ATTITUDE_IN, n) for n in ("phi", "theta", "psi")),
)
_FIG6 = (
    _field(POSTURE_OUT, "F"),
    *(_field(ATTITUDE_OUT, n) for n in ("tau_phi", "tau_theta", "tau_psi", *ROTORS)),
    *(_rotor_deviation(n) for n in ROTORS),
)


@dataclass
class FigureData:
    """What the figures draw: each trace's decimated samples, and what the log holds.

    Attributes
    ----------
    traces : dict
        ``(topic, key)`` -> ``(t [s], values (n, k))``, the samples kept in time order.
    counts : dict
        Messages per topic.
    present : dict
        Fields per topic (in message order): those of its schema, or, without one, those seen
        with a number.
    types : dict
        JSON type per field per topic, from the channels' schemas.
    events : list of (time [s], label)
        Scenario events as applied.
    errors : dict
        Topics that could not be decoded, with the reason.
    paper : bool
        Whether the paper's figures are drawn (else one figure per instance).
    topics : list of str
        Every topic, in the log's order.
    held : int
        The most samples held by the envelopes at once (bounded by columns, not by the run).
    """

    traces: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    present: dict[str, list[str]] = field(default_factory=dict)
    types: dict[str, dict[str, str]] = field(default_factory=dict)
    events: list[tuple[float, str]] = field(default_factory=list)
    errors: dict[str, str] = field(default_factory=dict)
    paper: bool = True
    topics: list[str] = field(default_factory=list)
    held: int = 0

    def line(self, topic: str, key: str) -> tuple[np.ndarray, np.ndarray]:
        """``(t, v)`` of a one-key trace."""
        t, v = self.traces[(topic, key)]
        return t, v[:, 0]

    def points(self, topic: str, key: str) -> tuple[np.ndarray, np.ndarray]:
        """``(t, values (n, k))`` of a trace."""
        return self.traces[(topic, key)]


@dataclass(frozen=True)
class TopicInfo:
    """What is known of a topic before its messages: count (None: unknown), fields, JSON types."""

    count: int | None
    fields: list[str] | None
    types: dict[str, str]


class FigureCollector:
    """Feeds batches of a run's samples into the envelopes of the traces the figures need.

    Parameters
    ----------
    catalog : dict of str to TopicInfo
        The topics (in order) and what is known of them before the samples; decides whether the
        paper's figures are drawn or one figure per instance.
    columns : int
        Buckets per trace (:class:`cosim.log.decimate.Envelope`).
    """

    def __init__(self, catalog: Mapping[str, TopicInfo], columns: int = COLUMNS):
        self.catalog = dict(catalog)
        self.columns = columns
        self.counts = {t: 0 for t in self.catalog}
        self.finite: dict[str, dict[str, None]] = {t: {} for t in self.catalog}
        self.errors: dict[str, str] = {}
        self.events: list[tuple[float, str]] = []
        self._held = 0
        self._topic_held: dict[str, int] = {}
        instances = {t.split("/")[1] for t in self.catalog if IO_TOPIC.match(t)}
        predicted = [name for name, _, needs in FIGURES if self._predicted(needs)]
        self.paper = bool(predicted) or bool(instances and instances <= PAPER_INSTANCES)
        self._envelopes: dict[str, dict[str, tuple[Trace, Envelope]]] = {}
        if self.paper:
            for name in predicted:
                for trace in FIGURE_TRACES[name]:
                    self._envelopes.setdefault(trace.topic, {})[trace.key] = (
                        trace,
                        Envelope(len(trace.fields) if trace.compute is None else 1, columns),
                    )
        else:
            for topic, info in self.catalog.items():
                if _OUTPUTS.match(topic):
                    self._envelopes[topic] = {}
                    for name in info.fields or ():
                        if info.types.get(name) != "string":
                            self._envelopes[topic][name] = (_field(topic, name), Envelope(1, columns))

    def _predicted(self, needs: Mapping[str, Sequence[str]]) -> bool:
        for topic, fields in needs.items():
            info = self.catalog.get(topic)
            if info is None or info.count == 0:
                return False
            if info.fields is not None and any(f not in info.fields for f in fields):
                return False
        return True

    @property
    def wanted(self) -> dict[str, list[str] | None]:
        """The fields to deliver per topic (None: every numeric field, learnt from the messages)."""
        out: dict[str, list[str] | None] = {}
        for topic, traces in self._envelopes.items():
            if not self.paper and self.catalog[topic].fields is None:
                out[topic] = None
            else:
                out[topic] = list(dict.fromkeys(f for trace, _ in traces.values() for f in trace.fields))
        return out

    def add(self, topic: str, t_ns: np.ndarray, columns: Mapping[str, np.ndarray]) -> None:
        """One batch of a topic's messages: times [ns from the run's start] and field arrays."""
        traces = self._envelopes.get(topic)
        if traces is None or len(t_ns) == 0:
            return
        self.counts[topic] = self.counts.get(topic, 0) + len(t_ns)
        finite = self.finite.setdefault(topic, {})
        for name, col in columns.items():
            if name not in finite and not np.all(np.isnan(col)):
                finite[name] = None
            if not self.paper and name not in traces:  # a field first seen now (no schema)
                traces[name] = (_field(topic, name), Envelope(1, self.columns))
        for trace, env in traces.values():
            if all(f in columns for f in trace.fields):
                env.add(t_ns, trace.values(columns))
        self._topic_held[topic] = sum(env.held() for _, env in traces.values())
        self._held = max(self._held, sum(self._topic_held.values()))

    def event(self, time: float, label: str) -> None:
        self.events.append((float(time), label))

    def held(self) -> int:
        """Samples held by the envelopes now."""
        return sum(env.held() for ts in self._envelopes.values() for _, env in ts.values())

    def result(self) -> FigureData:
        """The decimated traces and what is known of the topics."""
        data = FigureData(paper=self.paper, topics=list(self.catalog), errors=dict(self.errors))
        data.events = list(self.events)
        data.held = max(self._held, self.held())
        for topic, info in self.catalog.items():
            data.counts[topic] = self.counts.get(topic, 0)
            data.types[topic] = dict(info.types)
            seen = self.finite.get(topic, {})
            if info.fields is not None:
                data.present[topic] = list(info.fields)
            else:
                data.present[topic] = list(seen)
        for traces in self._envelopes.values():
            for trace, env in traces.values():
                if env.count:
                    t, v = env.result()
                    data.traces[(trace.topic, trace.key)] = (t / 1e9, v)
        return data


# ------------------------------------------------------------------------------------------------
# Sources: a log, a run, arrays
# ------------------------------------------------------------------------------------------------


def collect_log(path: str | os.PathLike[str], *, columns: int = COLUMNS) -> FigureData:
    """The figures' data from an MCAP log, in one streaming pass (memory independent of its length).

    Raises ValueError if `path` is not MCAP, or a topic a paper figure needs is not a JSON
    channel of flat numbers.
    """
    info = _topics(path)
    catalog = {}
    for topic, count in info["topics"].items():
        types = info["fields"].get(topic)
        fields = [k for k, v in types.items()] if types else None
        catalog[topic] = TopicInfo(count, fields, dict(types or {}))
    collector = FigureCollector(catalog, columns)
    wanted = collector.wanted
    errors: dict[str, str] | None = None if collector.paper else collector.errors
    for topic, t_ns, cols in iter_batches(path, wanted, errors=errors):
        collector.add(topic, t_ns, cols)
    if "/events" in info["topics"]:
        for t, label in _events(path):
            collector.event(t, label)
    return collector.result()


def _topics(path) -> dict:
    """``topics`` (message count per topic) and ``fields`` (JSON types per topic) of a log.

    From the summary of a finished log (:func:`cosim.log.reader.summary_info` would also decompress
    every chunk to check it, which the streaming pass does anyway); else by summary_info.
    """
    from cosim.log.reader import _check_magic, _indexed_summary, schema_field_types

    with open(path, "rb") as f:
        _check_magic(f, path)
        summary = _indexed_summary(f)
    if summary is None or summary.statistics is None:
        return summary_info(path)
    topics: dict[str, int] = {}
    fields: dict[str, dict[str, str]] = {}
    for channel in summary.channels.values():
        topics.setdefault(channel.topic, 0)
        types = schema_field_types(summary.schemas.get(channel.schema_id))
        if types is not None:
            fields.setdefault(channel.topic, types)
    for channel_id, count in summary.statistics.channel_message_counts.items():
        topics[summary.channels[channel_id].topic] += count
    return {"topics": topics, "fields": fields}


def collect_series(logs: Mapping[str, Series], *, columns: int = COLUMNS) -> FigureData:
    """The figures' data from arrays already read (:func:`cosim.log.reader.read_topics`)."""
    catalog = {t: TopicInfo(len(s), list(s.fields), {}) for t, s in logs.items()}
    collector = FigureCollector(catalog, columns)
    for topic, s in logs.items():
        if len(s):
            collector.add(topic, np.round(np.asarray(s.t) * 1e9).astype(np.int64), s.fields)
    return collector.result()


class FigureObserver:
    """Observer that collects the figures' data while the run goes, beside the recorder.

    It sees every sample the recorder writes (the same ``/<instance>/<kind>`` fields, at the same
    times relative to the run's start), copies only the fields the figures need into a
    preallocated block and hands full blocks to a :class:`FigureCollector`; :meth:`data` after
    the run gives what :func:`collect_log` would read back from the log.
    """

    BLOCK = 2048

    def __init__(self, columns: int = COLUMNS):
        self.columns = columns
        self.collector: FigureCollector | None = None
        self._taps: list[list] = []

    def start(self, ex) -> None:
        from cosim.log.encoder import JSON_TYPES

        catalog = {}
        for s in ex.slots:
            for kind in ("outputs", "inputs"):
                signals = s.signals(kind)
                if signals:
                    catalog[f"/{s.name}/{kind}"] = TopicInfo(
                        None, [n for n, _, _, _ in signals], {n: JSON_TYPES[t] for n, t, _, _ in signals}
                    )
        self.collector = FigureCollector(catalog, self.columns)
        wanted = self.collector.wanted
        self._start_ns = ex.start_ns
        self._taps: list[list[_Tap]] = [[] for _ in ex.slots]
        for s in ex.slots:
            for kind in ("outputs", "inputs"):
                topic = f"/{s.name}/{kind}"
                if topic not in wanted:
                    continue
                signals = {n: (t, values, j) for n, t, values, j in s.signals(kind)}
                names = [n for n in (wanted[topic] or signals) if n in signals and signals[n][0] != "String"]
                if names:
                    self._taps[s.index].append(_Tap(topic, names, signals, s.inputs if kind == "inputs" else s.outputs))

    def sample(self, ex, slot, t_ns: int) -> None:
        for tap in self._taps[slot.index]:
            i = tap.i
            tap.block[i, : tap.n_real] = tap.source  # the whole Real array: one copy, columns picked later
            for col, values, j in tap.others:
                tap.block[i, col] = values[j]
            tap.times[i] = t_ns
            tap.i = i + 1
            if i + 1 == _Tap.BLOCK:
                self._flush(tap)

    def _flush(self, tap: _Tap) -> None:
        n = tap.i
        if n:
            block = tap.block[:n]
            columns = {name: block[:, c] for name, c in tap.columns.items()}
            self.collector.add(tap.topic, tap.times[:n] - self._start_ns, columns)
            tap.i = 0

    def advanced(self, ex, t_ns: int) -> None:
        pass

    def finish(self, ex, error) -> None:
        for taps in self._taps:
            for tap in taps:
                self._flush(tap)

    def event(self, applied) -> None:
        """Listener of scenario events (cosim.core.events): marks them like the log's ``/events``."""
        if self.collector is not None:
            self.collector.event(applied.time, _event_label(applied.variable, applied.value))

    def data(self) -> FigureData:
        for taps in self._taps:
            for tap in taps:
                self._flush(tap)
        return self.collector.result()


class _Tap:
    """One ``/<instance>/<kind>`` the figures need: a block of rows, one per sample, of its values."""

    BLOCK = 4096
    __slots__ = ("topic", "source", "n_real", "others", "columns", "block", "times", "i")

    def __init__(self, topic: str, names: list[str], signals: dict, source: np.ndarray):
        self.topic, self.source, self.n_real = topic, source, len(source)
        other = [n for n in names if signals[n][0] != "Real"]
        # block columns: every Real value of the instance (by index), then the wanted others
        self.others = [(self.n_real + k, signals[n][1], signals[n][2]) for k, n in enumerate(other)]
        self.columns = {n: (signals[n][2] if signals[n][0] == "Real" else self.n_real + other.index(n)) for n in names}
        self.block = np.empty((self.BLOCK, self.n_real + len(other)))
        self.times = np.empty(self.BLOCK, np.int64)
        self.i = 0


def _event_label(variable: str, value: object) -> str:
    text = str(value).lower() if isinstance(value, bool) else str(value)
    return f"{variable.split('.', 1)[-1]} = {text}"


# ------------------------------------------------------------------------------------------------
# The figures
# ------------------------------------------------------------------------------------------------


def _fig3(data: FigureData) -> Figure:
    _, flown = data.points(PLANT_OUT, "x, y, z")
    _, desired = data.points(TRAJ_OUT, "x_d, y_d, z_d")
    fig = _figure((7.0, 6.0), margins={"left": 0.0, "right": 1.0, "bottom": 0.03, "top": 0.93})
    ax = fig.add_subplot(projection="3d")
    ax.plot(flown[:, 0], flown[:, 1], flown[:, 2], label="flown (x, y, z)", **_ACTUAL)
    ax.plot(desired[:, 0], desired[:, 1], desired[:, 2], label="desired (x_d, y_d, z_d)", **_DESIRED)
    ax.scatter([flown[0, 0]], [flown[0, 1]], [flown[0, 2]], marker="o", label="start")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(loc="upper left")
    ax.set_title("Fig. 3. Trajectory of the quadcopter in space")
    return fig


def _fig4(data: FigureData) -> Figure:
    fig = _figure((10.0, 7.5), margins=_GRID_3X2)
    axes = fig.subplots(3, 2, sharex=True)
    rows = [
        (("x", "m", TRAJ_OUT, "x_d"), ("phi", "rad", POSTURE_OUT, "phi_d")),
        (("y", "m", TRAJ_OUT, "y_d"), ("theta", "rad", POSTURE_OUT, "theta_d")),
        (("z", "m", TRAJ_OUT, "z_d"), ("psi", "rad", POSTURE_OUT, "psi_d")),
    ]
    for row, cells in zip(axes, rows, strict=True):
        for ax, (name, unit, ref, ref_name) in zip(row, cells, strict=True):
            ax.plot(*data.line(PLANT_OUT, name), label=_greek(name), **_ACTUAL)
            ax.plot(*data.line(ref, ref_name), label=_greek(ref_name), **_DESIRED)
            ax.set_ylabel(f"{_greek(name)} [{unit}]")
            ax.legend(loc="best", fontsize="small")
            ax.grid(True, alpha=0.3)
    axes[0][0].set_title("position ξ")
    axes[0][1].set_title("attitude η")
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle("Fig. 4. Graphics of ξ and η (desired dashed)")
    return fig


def _fig5(data: FigureData) -> Figure:
    fig = _figure((10.0, 7.5), margins=_GRID_3X2)
    axes = fig.subplots(3, 2, sharex=True)
    rows = [(("x", "m"), ("phi", "rad")), (("y", "m"), ("theta", "rad")), (("z", "m"), ("psi", "rad"))]
    for row, cells in zip(axes, rows, strict=True):
        for ax, (name, unit) in zip(row, cells, strict=True):
            src = POSTURE_IN if unit == "m" else ATTITUDE_IN
            ax.plot(*data.line(src, f"{name} - {name}_d"), **_ACTUAL)
            ax.axhline(0.0, color="0.5", linewidth=0.8)
            ax.set_ylabel(f"e_{_greek(name)} [{unit}]")
            ax.grid(True, alpha=0.3)
    axes[0][0].set_title("posture errors e = ξ - ξ_d")
    axes[0][1].set_title("orientation errors e = η - η_d")
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle("Fig. 5. Graphics of posture and orientation errors")
    return fig


def _fig6(data: FigureData) -> Figure:
    fig = _figure((9.0, 10.0), margins={"left": 0.13, "right": 0.98, "bottom": 0.05, "top": 0.95, "hspace": 0.1})
    ax_f, ax_tau, ax_w, ax_dw = fig.subplots(4, 1, sharex=True)
    ax_f.plot(*data.line(POSTURE_OUT, "F"), label="F", **_ACTUAL)
    ax_f.set_ylabel("thrust F [N]")
    for name in ("tau_phi", "tau_theta", "tau_psi"):
        ax_tau.plot(*data.line(ATTITUDE_OUT, name), label=_greek(name), **_ACTUAL)
    ax_tau.set_ylabel("torque [N m]")
    # near hover the four speeds lie within a few rad/s of each other: each rotor has its own
    # colour and line style, and the panel below shows each one's difference from their mean
    for name, style in zip(ROTORS, ROTOR_STYLES, strict=True):
        ax_w.plot(*data.line(ATTITUDE_OUT, name), label=name, **style)
        ax_dw.plot(*data.line(ATTITUDE_OUT, f"{name} - mean"), label=f"{name} - mean", **style)
    ax_w.set_ylabel("rotor speed [rad/s]")
    ax_dw.set_ylabel("w_i - mean [rad/s]")
    ax_dw.set_xlabel("time [s]")
    for ax in (ax_f, ax_tau, ax_w, ax_dw):
        ax.legend(loc="best", fontsize="small", ncol=4)
        ax.grid(True, alpha=0.3)
    fig.suptitle("Fig. 6. Graphics of control inputs")
    return fig


#: (file name, drawing function, {topic: fields it needs}) for each figure, in paper order.
FIGURES: tuple[tuple[str, Callable[[FigureData], Figure], dict[str, tuple[str, ...]]], ...] = (
    (
        "fig3_path.png",
        _fig3,
        {PLANT_OUT: ("x", "y", "z"), TRAJ_OUT: ("x_d", "y_d", "z_d")},
    ),
    (
        "fig4_states.png",
        _fig4,
        {
            PLANT_OUT: ("x", "y", "z", "phi", "theta", "psi"),
            TRAJ_OUT: ("x_d", "y_d", "z_d"),
            POSTURE_OUT: ("phi_d", "theta_d", "psi_d"),
        },
    ),
    (
        "fig5_errors.png",
        _fig5,
        {
            POSTURE_IN: ("x", "y", "z", "x_d", "y_d", "z_d"),
            ATTITUDE_IN: ("phi", "theta", "psi", "phi_d", "theta_d", "psi_d"),
        },
    ),
    (
        "fig6_inputs.png",
        _fig6,
        {
            POSTURE_OUT: ("F",),
            ATTITUDE_OUT: ("tau_phi", "tau_theta", "tau_psi", "w1", "w2", "w3", "w4"),
        },
    ),
)

#: The traces each figure draws (their fields are the figure's needs).
FIGURE_TRACES: dict[str, tuple[Trace, ...]] = {
    "fig3_path.png": _FIG3,
    "fig4_states.png": _FIG4,
    "fig5_errors.png": _FIG5,
    "fig6_inputs.png": _FIG6,
}


# ------------------------------------------------------------------------------------------------
# Writing the files
# ------------------------------------------------------------------------------------------------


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


PAPER_INSTANCES = frozenset({"trajectory", "posture", "attitude", "plant"})
_OUTPUTS = re.compile(r"^/([^/]+)/outputs$")
_MAX_LINES_PER_AXIS = 6


def plot_report(
    path: str | os.PathLike[str], out_dir: str | os.PathLike[str], *, prefix: str | None = None, columns: int = COLUMNS
) -> PlotReport:
    """Draw what can be drawn from a log: the paper's figures, or one figure per instance.

    The paper's figures 3-6 (as :func:`plot_log` documents) when the log is of the paper's
    system: some paper figure can be drawn, or every instance in the log is one of the paper's.
    Otherwise every numeric field of every ``/<instance>/outputs`` channel over time, one figure
    per instance (``<prefix><instance>_outputs.png``). Raises ValueError if `path` is not MCAP.
    """
    return plot_data(collect_log(path, columns=columns), out_dir, prefix=prefix)


def _save_png(fig, target: Path) -> None:
    """The figure as PNG at ``target``, created without following a link (CannotWrite, an OSError)."""
    from cosim.log.files import write_atomically

    buf = io.BytesIO()
    fig.savefig(buf, dpi=_DPI, format="png", pil_kwargs=_PNG)
    write_atomically(target, buf.getvalue())


def plot_data(data: FigureData, out_dir: str | os.PathLike[str], *, prefix: str | None = None) -> PlotReport:
    """Draw the figures from collected data (:func:`collect_log`, :class:`FigureObserver`)."""
    out = Path(out_dir)
    report = PlotReport(paper=data.paper)
    if data.paper:
        for name, draw, needs in FIGURES:
            missing = _missing(data, needs)
            if missing:
                report.notes.append(f"{name}: not drawn, the log lacks {'; '.join(missing)}")
                continue
            out.mkdir(parents=True, exist_ok=True)
            target = out / f"{prefix or ''}{name}"
            fig = draw(data)
            if data.events and name != "fig3_path.png":
                _mark_events(fig, data.events)
            _save_png(fig, target)
            report.written.append(target)
        return report
    topics = [t for t in data.topics if _OUTPUTS.match(t)]
    if not topics:
        report.notes.append("the log has no /<instance>/outputs channel: nothing to draw")
        return report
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
        out.mkdir(parents=True, exist_ok=True)
        target = out / f"{prefix or ''}{instance}_outputs.png"
        _save_png(_instance_figure(instance, data, topic, names, types), target)
        report.written.append(target)
    return report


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


def _instance_figure(instance: str, data: FigureData, topic: str, names: list[str], types: dict[str, str]) -> Figure:
    """One axis per field up to eight fields, else up to six fields per axis."""
    per_axis = 1 if len(names) <= 8 else _MAX_LINES_PER_AXIS
    groups = [names[i : i + per_axis] for i in range(0, len(names), per_axis)]
    fig = _figure((9.0, 1.2 + 1.6 * len(groups)))
    axes = fig.subplots(len(groups), 1, sharex=True, squeeze=False)[:, 0]
    for ax, group in zip(axes, groups, strict=True):
        for name in group:
            kind = types.get(name, "number")
            style = {"drawstyle": "steps-post"} if kind in ("integer", "boolean") else {}
            label = f"{name} ({kind})" if kind != "number" else name
            ax.plot(*data.line(topic, name), label=label, **_ACTUAL, **style)
        if per_axis == 1:
            ax.set_ylabel(group[0], rotation=0, ha="right")
            if types.get(group[0]) == "boolean":
                ax.set_yticks([0, 1], ["false", "true"])
        ax.legend(loc="best", fontsize="small", ncol=3)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"/{instance}/outputs")
    return fig


def _events(path) -> list[tuple[float, str]]:
    """(time [s], "variable = value") of each applied event in the log's /events channel."""
    import json

    from mcap.reader import make_reader

    out = []
    try:
        with open(path, "rb") as f:
            for _, _, m in make_reader(f).iter_messages(topics=["/events"]):
                e = json.loads(m.data)
                out.append((float(e["time"]), f"{e['variable'].split('.', 1)[-1]} = {e['value_text']}"))
    except Exception:  # an unfinished log: the figures are still drawn, without the marks
        return out
    return out


def _mark_events(fig: Figure, events: Iterable[tuple[float, str]]) -> None:
    for i, ax in enumerate(fig.axes):
        for t, label in events:
            ax.axvline(t, color="0.35", linestyle=":", linewidth=1.0)
            if i == 0:
                ax.annotate(
                    label,
                    (t, 1.0),
                    xycoords=("data", "axes fraction"),
                    fontsize=7,
                    rotation=90,
                    va="top",
                    ha="right",
                    color="0.35",
                )


def _figure(size: tuple[float, float], margins: dict[str, float] | None = None) -> Figure:
    """A figure on the Agg canvas: with ``margins`` (``subplots_adjust``'s) fixed, else laid out.

    The paper's figures have fixed margins, chosen once for their fixed labels: matplotlib's
    constrained layout measures every label by drawing the figure once more before it is
    saved, half of the drawing time (tests/test_plot.py checks that the labels stay inside).
    The per-instance figures of other systems, whose labels are the variables' names, are laid
    out by it.
    """
    fig = Figure(figsize=size, layout=None if margins is not None else "constrained")
    if margins is not None:
        fig.subplots_adjust(**margins)
    FigureCanvasAgg(fig)
    return fig


#: The margins of the paper's 3 x 2 grids of time plots (figures 4 and 5).
_GRID_3X2 = {"left": 0.1, "right": 0.98, "bottom": 0.07, "top": 0.9, "wspace": 0.25, "hspace": 0.12}

#: PNG compression of the figures: zlib level 1 (the default, 6, took a fifth of the drawing
#: time for files 0 to 20 % smaller: the paper's four, 524 kB against 580 kB).
_PNG = {"compress_level": 1}


_GREEK = {"phi": "φ", "theta": "θ", "psi": "ψ", "tau": "τ"}


def _greek(name: str) -> str:
    """``"tau_phi"`` -> ``"τ_φ"``, ``"x"`` -> ``"x"``."""
    return "_".join(_GREEK.get(part, part) for part in name.split("_"))
