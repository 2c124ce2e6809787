"""Tests of cosim.log.reader and cosim.analysis.plot on synthetic MCAP logs written with mcap's own Writer.

The logs imitate the recorder: zstd chunks, one JSON channel per instance and direction with a
JSON Schema, log_time = publish_time = simulation time in integer nanoseconds, plant at 1 kHz,
attitude at 500 Hz, posture and trajectory at 100 Hz, the paper's circle as the trajectory.
"""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from cosim.analysis.plot import plot_log
from cosim.log.reader import Series, read_topics, summary_info

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
NS = 1_000_000_000
H_NS = 1_000_000  # plant step, 1 ms
#: Instance -> plant steps per communication point (1 kHz base).
DECIMATION = {"plant": 1, "attitude": 2, "posture": 10, "trajectory": 10}


def _desired(t: float) -> dict[str, float]:
    w = 2 * math.pi / 20
    zd = 3 / 30**2 * t**2 - 2 / 30**3 * t**3 if t < 30 else 1.0
    return {
        "x_d": -2 + 2 * math.cos(w * t),
        "x_d1": -2 * w * math.sin(w * t),
        "y_d": 2 * math.sin(w * t),
        "y_d1": 2 * w * math.cos(w * t),
        "z_d": zd,
        "z_d1": 6 / 30**2 * t - 6 / 30**3 * t**2,
        "psi_d": 0.0,
    }


def _state(t: float) -> dict[str, float]:
    d, decay = _desired(t), math.exp(-t)
    return {
        "x": d["x_d"] + 0.1 * decay,
        "y": d["y_d"] - 0.05 * decay,
        "z": d["z_d"] - 0.02 * decay,
        "phi": 0.01 * math.sin(3 * t),
        "theta": -0.02 * math.sin(2 * t),
        "psi": math.pi / 4 * decay,
    }


def _messages(instance: str, direction: str, t: float) -> dict[str, float]:
    """One message of ``/<instance>/<direction>`` at simulation time t [s]."""
    d, s = _desired(t), _state(t)
    att_d = {"phi_d": 0.012 * math.sin(3 * t), "theta_d": -0.018 * math.sin(2 * t), "psi_d": 0.0}
    w = {f"w{i}": 400.0 + 10 * i + math.sin(t) for i in range(1, 5)}
    if (instance, direction) == ("trajectory", "outputs"):
        return d
    if (instance, direction) == ("posture", "inputs"):
        return {**s, **d, "airframe_m": 1.0}
    if (instance, direction) == ("posture", "outputs"):
        return {"F": 9.81 + 0.1 * math.cos(t), **att_d, "guard": 0}
    if (instance, direction) == ("attitude", "inputs"):
        return {**s, **att_d, "F": 9.81 + 0.1 * math.cos(t)}
    if (instance, direction) == ("attitude", "outputs"):
        tau = {"tau_phi": 0.01 * t, "tau_theta": -0.01 * t, "tau_psi": 0.001}
        return {**w, **tau, "saturated": 0}
    if (instance, direction) == ("plant", "inputs"):
        return w
    return {**s, "energy": 5.0 * t}  # plant outputs


def _schema(example: dict[str, float]) -> bytes:
    props = {k: {"type": "number"} for k in example}
    return json.dumps({"type": "object", "properties": props}).encode()


class LogWriter:
    """Write a synthetic run step by step; ``expected`` holds what was written per topic."""

    def __init__(self, stream, instances=tuple(DECIMATION), extra_channels=True):
        self.stream = stream
        self.writer = Writer(stream, compression=CompressionType.ZSTD)
        self.writer.start(profile="", library="test_plot")
        self.channels: dict[str, tuple[int, str, str]] = {}
        self.expected: dict[str, tuple[list[int], list[dict]]] = {}
        self.step = 0
        for instance in instances:
            for direction in ("inputs", "outputs"):
                topic = f"/{instance}/{direction}"
                schema_id = self.writer.register_schema(
                    name=f"{instance}.{direction}",
                    encoding="jsonschema",
                    data=_schema(_messages(instance, direction, 0.0)),
                )
                cid = self.writer.register_channel(topic, "json", schema_id)
                self.channels[topic] = (cid, instance, direction)
                self.expected[topic] = ([], [])
        self.extra: dict[str, int] = {}
        if extra_channels:
            # Not numeric: a nested JSON object (like foxglove.FrameTransform) and a string field.
            sid = self.writer.register_schema("foxglove.FrameTransform", "jsonschema", b"{}")
            self.extra["/tf"] = self.writer.register_channel("/tf", "json", sid)
            sid = self.writer.register_schema("bad.outputs", "jsonschema", b"{}")
            self.extra["/bad/outputs"] = self.writer.register_channel("/bad/outputs", "json", sid)

    def run(self, seconds: float) -> None:
        """Write `seconds` more of simulation, every instance at its own rate."""
        for _ in range(round(seconds * NS / H_NS)):
            t_ns = self.step * H_NS
            t = t_ns / NS
            for topic, (cid, instance, direction) in self.channels.items():
                if self.step % DECIMATION[instance]:
                    continue
                msg = _messages(instance, direction, t)
                self.writer.add_message(cid, t_ns, json.dumps(msg).encode(), t_ns)
                self.expected[topic][0].append(t_ns)
                self.expected[topic][1].append(msg)
            if self.extra and self.step % 20 == 0:
                tf = {"timestamp": {"sec": 0, "nsec": t_ns}, "translation": {"x": t}}
                self.writer.add_message(self.extra["/tf"], t_ns, json.dumps(tf).encode(), t_ns)
                bad = {"x": t, "label": "oops"}
                self.writer.add_message(self.extra["/bad/outputs"], t_ns, json.dumps(bad).encode(), t_ns)
            self.step += 1

    def counts(self) -> dict[str, int]:
        return {topic: len(times) for topic, (times, _) in self.expected.items()}


def _write_complete(path: Path, seconds: float = 2.0, **kwargs) -> LogWriter:
    with open(path, "wb") as f:
        log = LogWriter(f, **kwargs)
        log.run(seconds)
        log.writer.finish()
    return log


@pytest.fixture(scope="module")
def complete_log(tmp_path_factory) -> tuple[Path, LogWriter]:
    path = tmp_path_factory.mktemp("logs") / "run.mcap"
    return path, _write_complete(path)


def _unfinished(tmp_path: Path, *, cut_in_chunk: bool) -> tuple[Path, dict[str, int]]:
    """A log whose writer flushed after 1 s, then kept writing and was never finished.

    With `cut_in_chunk`, a second chunk was started on disk and cut in its middle, as when a
    process dies while writing.
    """
    buf = io.BytesIO()
    log = LogWriter(buf)
    log.run(1.0)
    log.writer.flush()
    flushed = buf.getvalue()
    counts = log.counts()
    log.run(0.5)
    data = flushed
    if cut_in_chunk:
        log.writer.flush()
        second = buf.getvalue()
        assert len(second) > len(flushed)
        data = second[: len(flushed) + (len(second) - len(flushed)) // 2]
    path = tmp_path / "unfinished.mcap"
    path.write_bytes(data)
    return path, counts


# ---------------------------------------------------------------------------------- logread


def test_read_topics_counts_times_values(complete_log):
    path, log = complete_log
    logs = read_topics(path)
    assert set(logs) == set(log.expected)  # /tf and /bad/outputs skipped silently
    assert {t: len(s) for t, s in logs.items()} == {
        "/plant/inputs": 2000,
        "/plant/outputs": 2000,
        "/attitude/inputs": 1000,
        "/attitude/outputs": 1000,
        "/posture/inputs": 200,
        "/posture/outputs": 200,
        "/trajectory/inputs": 200,
        "/trajectory/outputs": 200,
    }
    for topic, (times, msgs) in log.expected.items():
        series = logs[topic]
        assert isinstance(series, Series)
        assert series.t.dtype == np.float64
        np.testing.assert_array_equal(series.t, np.asarray(times) / 1e9)
        assert list(series.fields) == list(msgs[0])
        for name, values in series.fields.items():
            assert values.dtype == np.float64
            np.testing.assert_array_equal(values, [m[name] for m in msgs])
    plant = logs["/plant/outputs"]
    assert plant.t[1] - plant.t[0] == pytest.approx(1e-3)
    assert logs["/attitude/outputs"].t[1] == pytest.approx(2e-3)
    np.testing.assert_array_equal(plant["x"], plant.fields["x"])
    with pytest.raises(KeyError, match="no field 'nope'"):
        plant["nope"]


def test_read_topics_selection_and_errors(complete_log, tmp_path):
    path, log = complete_log
    logs = read_topics(path, ["/posture/inputs", "/not/there"])
    assert list(logs) == ["/posture/inputs"]
    assert len(logs["/posture/inputs"]) == 200
    assert list(read_topics(path, "/trajectory/outputs")) == ["/trajectory/outputs"]
    with pytest.raises(ValueError, match="'/tf'"):
        read_topics(path, ["/tf"])
    with pytest.raises(ValueError, match="'/bad/outputs'.*'label'"):
        read_topics(path, ["/plant/outputs", "/bad/outputs"])

    not_mcap = tmp_path / "not.mcap"
    not_mcap.write_text("hello, not an mcap file\n")
    with pytest.raises(ValueError, match="not an MCAP file"):
        read_topics(not_mcap)
    with pytest.raises(ValueError, match="not an MCAP file"):
        summary_info(not_mcap)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match="not an MCAP file"):
        read_topics(empty)


def test_read_topics_orders_by_log_time_and_fills_missing_fields(tmp_path):
    path = tmp_path / "odd.mcap"
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start()
        sid = w.register_schema("odd", "jsonschema", _schema({"a": 0.0, "b": 0.0}))
        cid = w.register_channel("/odd/outputs", "json", sid)
        empty = w.register_channel("/idle/outputs", "json", sid)
        assert empty
        for t_ns, msg in [(20, {"a": 2}), (10, {"a": 1, "b": True}), (30, {"a": 3.5})]:
            w.add_message(cid, t_ns, json.dumps(msg).encode(), t_ns)
        w.finish()
    logs = read_topics(path)
    odd = logs["/odd/outputs"]
    np.testing.assert_array_equal(odd.t, [10e-9, 20e-9, 30e-9])
    np.testing.assert_array_equal(odd["a"], [1.0, 2.0, 3.5])
    np.testing.assert_array_equal(odd["b"], [1.0, np.nan, np.nan])
    idle = logs["/idle/outputs"]  # a channel without messages: empty arrays named by the schema
    assert len(idle) == 0 and sorted(idle.fields) == ["a", "b"]
    info = summary_info(path)
    assert info["topics"] == {"/odd/outputs": 3, "/idle/outputs": 0}
    assert (info["start_ns"], info["end_ns"]) == (10, 30)


def test_summary_info_complete(complete_log):
    path, log = complete_log
    info = summary_info(path)
    assert info["complete"] is True
    assert info["topics"] == {**log.counts(), "/tf": 100, "/bad/outputs": 100}
    assert info["start_ns"] == 0
    assert info["end_ns"] == 1999 * H_NS
    assert info["schemas"]["/plant/outputs"] == "plant.outputs"
    assert info["schemas"]["/tf"] == "foxglove.FrameTransform"


@pytest.mark.parametrize("cut_in_chunk", [False, True], ids=["after-flush", "mid-chunk"])
def test_unfinished_file_is_still_read(tmp_path, cut_in_chunk):
    path, counts = _unfinished(tmp_path, cut_in_chunk=cut_in_chunk)
    info = summary_info(path)
    assert info["complete"] is False
    assert info["topics"] == {**counts, "/tf": 50, "/bad/outputs": 50}
    assert info["start_ns"] == 0
    assert info["end_ns"] == 999 * H_NS
    assert info["schemas"]["/attitude/outputs"] == "attitude.outputs"

    logs = read_topics(path)
    assert {t: len(s) for t, s in logs.items()} == counts
    plant = logs["/plant/outputs"]
    t_ns = np.arange(1000) * H_NS
    np.testing.assert_array_equal(plant.t, t_ns / 1e9)
    np.testing.assert_array_equal(plant["x"], [_state(int(k) / NS)["x"] for k in t_ns])
    with pytest.raises(ValueError, match="'/tf'"):
        read_topics(path, ["/tf"])


def test_finished_file_without_summary(tmp_path):
    """A finished file whose footer is cut off reads like an unfinished one."""
    path = tmp_path / "run.mcap"
    log = _write_complete(path, seconds=0.5)
    data = path.read_bytes()
    path.write_bytes(data[:-30])
    info = summary_info(path)
    assert info["complete"] is False
    assert {t: info["topics"][t] for t in log.expected} == log.counts()
    assert {t: len(s) for t, s in read_topics(path).items()} == log.counts()


# ------------------------------------------------------------------------------------- plot

FIGURE_NAMES = ["fig3_path.png", "fig4_states.png", "fig5_errors.png", "fig6_inputs.png"]


def _assert_png(path: Path) -> None:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC, path
    assert len(data) > 10_000, (path, len(data))


def test_plot_log_writes_the_four_figures(complete_log, tmp_path):
    path, _ = complete_log
    out = tmp_path / "plots" / "nested"
    written = plot_log(path, out)
    assert written == [out / name for name in FIGURE_NAMES]
    for png in written:
        _assert_png(png)


def test_plot_log_prefix(complete_log, tmp_path):
    path, _ = complete_log
    written = plot_log(path, tmp_path, prefix="run1_")
    assert [p.name for p in written] == [f"run1_{name}" for name in FIGURE_NAMES]
    assert all(p.is_file() for p in written)


def test_plot_log_skips_figures_with_missing_topics(tmp_path):
    path = tmp_path / "no_attitude.mcap"
    _write_complete(path, seconds=1.0, instances=("plant", "posture", "trajectory"))
    written = plot_log(path, tmp_path / "out")
    assert [p.name for p in written] == ["fig3_path.png", "fig4_states.png"]
    for png in written:
        _assert_png(png)
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [p.name for p in written]

    plant_only = tmp_path / "plant_only.mcap"
    _write_complete(plant_only, seconds=0.2, instances=("plant",), extra_channels=False)
    assert plot_log(plant_only, tmp_path / "none") == []


def test_plot_log_unfinished_file(tmp_path):
    path, _ = _unfinished(tmp_path, cut_in_chunk=True)
    written = plot_log(path, tmp_path / "out")
    assert [p.name for p in written] == FIGURE_NAMES


def test_plot_does_not_import_pyplot():
    code = "import sys, cosim.analysis.plot\nassert 'matplotlib.pyplot' not in sys.modules, 'pyplot imported'\n"
    root = Path(__file__).resolve().parents[1]
    subprocess.run([sys.executable, "-c", code], check=True, cwd=root)


def _figure_pass_peak(path: Path, columns: int):
    """(peak bytes traced during collect_log, its FigureData)."""
    import tracemalloc

    from cosim.analysis.plot import collect_log

    tracemalloc.start()
    try:
        data = collect_log(path, columns=columns)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    return peak, data


@pytest.mark.slow
def test_the_figure_pass_holds_the_same_whatever_the_length_of_the_log(tmp_path, monkeypatch):
    """Memory of the figure pass does not grow with the log: counted, and measured by tracemalloc."""
    from cosim.log import reader as logread

    monkeypatch.setattr(logread, "STREAM_BATCH", 256)  # steady state reached in the short log too
    cols = 64
    short, long = tmp_path / "short.mcap", tmp_path / "long.mcap"
    _write_complete(short, seconds=3.0, extra_channels=False)
    _write_complete(long, seconds=12.0, extra_channels=False)
    (peak_short, a), (peak_long, b) = _figure_pass_peak(short, cols), _figure_pass_peak(long, cols)
    assert b.counts["/plant/outputs"] == 4 * a.counts["/plant/outputs"] == 12_000
    # counted: no trace keeps more than its criteria times the columns, in the short and the long log
    for data in (a, b):
        assert data.paper and set(data.traces) and data.held > 0
        for (topic, key), (t, v) in data.traces.items():
            assert len(t) <= (2 + 2 * v.shape[1]) * cols, (topic, key)
    bound = sum((2 + 2 * v.shape[1]) * cols for _, v in b.traces.values())
    assert a.held <= bound and b.held <= bound
    # measured: four times the messages, not four times the memory (decoding all at once: ~4x)
    assert peak_long < 1.3 * peak_short, (peak_short, peak_long)


def test_the_papers_figures_are_each_drawn_once(complete_log, tmp_path, monkeypatch):
    """Fixed margins: no layout pass that draws a figure once more before it is saved."""
    from matplotlib.figure import Figure

    from cosim.analysis.plot import collect_log, plot_data

    data = collect_log(complete_log[0])
    draws = []
    real_draw = Figure.draw

    def draw(self, renderer):
        draws.append(self)
        return real_draw(self, renderer)

    monkeypatch.setattr(Figure, "draw", draw)
    written = plot_data(data, tmp_path).written
    assert len(written) == 4
    assert len(draws) == 4 and len(set(map(id, draws))) == 4


@pytest.mark.parametrize("source", ["synthetic", pytest.param("paper", marks=pytest.mark.slow)])  # paper: the 60 s run
def test_the_papers_figure_texts_stay_inside_the_figure(complete_log, source, request):
    """Every title, label, tick label and legend text of figures 3-6 is inside its canvas."""
    from matplotlib.text import Text

    from cosim.analysis.plot import FIGURES, collect_log

    if source == "paper":  # the paper's own run: its tick labels (-0.0125 N m) are the widest
        _, log, _ = request.getfixturevalue("paper_run")
    else:
        log = complete_log[0]
    data = collect_log(log)
    for name, draw, _ in FIGURES:
        fig = draw(data)
        fig.canvas.draw()
        renderer = fig.canvas.get_renderer()
        width, height = fig.canvas.get_width_height()
        # an axis keeps the labels of ticks outside its view (a 3D one places them far off): not drawn
        off_view = {
            id(label)
            for ax in fig.axes
            for axis in (ax.xaxis, ax.yaxis, getattr(ax, "zaxis", ax.yaxis))
            for tick in axis.get_major_ticks() + axis.get_minor_ticks()
            if not axis.get_view_interval().min() <= tick.get_loc() <= axis.get_view_interval().max()
            for label in (tick.label1, tick.label2)
        }
        for text in fig.findobj(Text):
            if not text.get_visible() or not text.get_text().strip() or id(text) in off_view:
                continue
            box = text.get_window_extent(renderer)
            inside = box.x0 >= -1 and box.y0 >= -1 and box.x1 <= width + 1 and box.y1 <= height + 1
            assert inside, f"{name}: {text.get_text()!r} at {box.bounds} outside {width} x {height}"
