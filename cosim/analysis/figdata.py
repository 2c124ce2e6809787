"""What the figures draw, collected in memory independent of the run's length: the traces (a
field, or a value computed per message such as ``x - x_d``), one
:class:`cosim.log.decimate.Envelope` each, fed by a :class:`FigureCollector` from either source:
a log streamed in batches (:func:`collect_log`), the run itself (:class:`FigureObserver`) or
arrays already read (:func:`collect_series`). :mod:`cosim.analysis.figures` draws the result.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from quadmodel.params import ROTORS

from cosim.log.decimate import COLUMNS, Envelope
from cosim.log.decode import Series
from cosim.log.reader import IO_TOPIC, iter_batches
from cosim.log.summary import summary_info

PLANT_OUT = "/plant/outputs"


TRAJ_OUT = "/trajectory/outputs"


POSTURE_IN = "/posture/inputs"


POSTURE_OUT = "/posture/outputs"


ATTITUDE_IN = "/attitude/inputs"


ATTITUDE_OUT = "/attitude/outputs"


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


def paper_figures(catalog: Mapping[str, TopicInfo]) -> tuple[bool, list[str]]:
    """Whether the paper's figures are drawn from these topics (some paper figure can be, or
    every instance is one of the paper's), and the figures whose needs the topics meet."""
    predicted = [name for name, needs in FIGURE_NEEDS.items() if _predicted(catalog, needs)]
    instances = {t.split("/")[1] for t in catalog if IO_TOPIC.match(t)}
    return bool(predicted) or bool(instances and instances <= PAPER_INSTANCES), predicted


def _predicted(catalog: Mapping[str, TopicInfo], needs: Mapping[str, Sequence[str]]) -> bool:
    for topic, fields in needs.items():
        info = catalog.get(topic)
        if info is None or info.count == 0:
            return False
        if info.fields is not None and any(f not in info.fields for f in fields):
            return False
    return True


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
        self.paper, predicted = paper_figures(self.catalog)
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


def collect_log(
    path: str | os.PathLike[str], *, columns: int = COLUMNS, catalog: dict[str, TopicInfo] | None = None
) -> FigureData:
    """The figures' data from an MCAP log, in one streaming pass (memory independent of its length).

    ``catalog``: the log's :func:`log_catalog`, if the caller has it. Raises ValueError if `path`
    is not MCAP, or a topic a paper figure needs is not a JSON channel of flat numbers.
    """
    catalog = log_catalog(path) if catalog is None else catalog
    collector = FigureCollector(catalog, columns)
    wanted = collector.wanted
    errors: dict[str, str] | None = None if collector.paper else collector.errors
    for topic, t_ns, cols in iter_batches(path, wanted, errors=errors):
        collector.add(topic, t_ns, cols)
    if "/events" in catalog:
        for t, label in _events(path):
            collector.event(t, label)
    return collector.result()


def log_catalog(path: str | os.PathLike[str]) -> dict[str, TopicInfo]:
    """What the log says of each topic before its messages: count, fields, JSON types."""
    info = _topics(path)
    catalog = {}
    for topic, count in info["topics"].items():
        types = info["fields"].get(topic)
        fields = [k for k, v in types.items()] if types else None
        catalog[topic] = TopicInfo(count, fields, dict(types or {}))
    return catalog


def _topics(path) -> dict:
    """``topics`` (message count per topic) and ``fields`` (JSON types per topic) of a log.

    From the summary of a finished log (:func:`cosim.log.reader.summary_info` would also decompress
    every chunk to check it, which the streaming pass does anyway); else by summary_info.
    """
    from cosim.log.decode import schema_field_types
    from cosim.log.index import _indexed_summary
    from cosim.log.records import _check_magic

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

    reads_only = True  # beside it the recorder may sample in C (cosim.core.hooks.Observer)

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


#: The traces each figure draws (their fields are the figure's needs).
FIGURE_TRACES: dict[str, tuple[Trace, ...]] = {
    "fig3_path.png": _FIG3,
    "fig4_states.png": _FIG4,
    "fig5_errors.png": _FIG5,
    "fig6_inputs.png": _FIG6,
}

#: What each figure needs, in paper order: {topic: fields}; a figure is drawn only when the log
#: has every one of them with at least one message.
FIGURE_NEEDS: dict[str, dict[str, tuple[str, ...]]] = {
    "fig3_path.png": {PLANT_OUT: ("x", "y", "z"), TRAJ_OUT: ("x_d", "y_d", "z_d")},
    "fig4_states.png": {
        PLANT_OUT: ("x", "y", "z", "phi", "theta", "psi"),
        TRAJ_OUT: ("x_d", "y_d", "z_d"),
        POSTURE_OUT: ("phi_d", "theta_d", "psi_d"),
    },
    "fig5_errors.png": {
        POSTURE_IN: ("x", "y", "z", "x_d", "y_d", "z_d"),
        ATTITUDE_IN: ("phi", "theta", "psi", "phi_d", "theta_d", "psi_d"),
    },
    "fig6_inputs.png": {
        POSTURE_OUT: ("F",),
        ATTITUDE_OUT: ("tau_phi", "tau_theta", "tau_psi", "w1", "w2", "w3", "w4"),
    },
}


PAPER_INSTANCES = frozenset({"trajectory", "posture", "attitude", "plant"})


_OUTPUTS = re.compile(r"^/([^/]+)/outputs$")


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
        pass
    return out
