"""The paper's figures plot what the log holds: every Line2D's data against the log, read directly with mcap.

The figures are drawn by the public :func:`cosim.analysis.plot.plot_log`; the test keeps each Figure it
saves and compares the data of its lines with the log's messages, decoded here without the
project's reader. The lines are decimated (cosim.log.decimate): the check is the envelope rule,
computed here independently from the raw messages. With buckets of ``2**p`` ns (``p`` the
smallest with every log time below ``COLS * 2**p``), each plotted point is a sample of the log
(its time and value exactly), and in every bucket the plotted points include the bucket's first
and last sample and reach exactly its minimum and its maximum, so no peak is lost; at most
``4 * COLS`` points per line (``8 * COLS`` for the path in space).
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from cosim.run.runner import run_scenario
from cosim.scenario.load import load_scenario, with_overrides

#: Buckets per line in the figures checked: few enough that the 1 kHz plant is decimated
#: about four to one over the 3 s run (3001 samples, buckets of 2**24 ns).
COLS = 256


@pytest.fixture(scope="module")
def short_paper_run(fmu_dir, tmp_path_factory):
    log = tmp_path_factory.mktemp("fig") / "paper.mcap"
    result = run_scenario(with_overrides(load_scenario("paper"), stop_time=3.0), log=log, fmu_dir=fmu_dir, figures=True)
    return log, result


@pytest.fixture(scope="module")
def short_paper_log(short_paper_run):
    return short_paper_run[0]


def _log_series(path) -> dict[str, dict[str, np.ndarray]]:
    """{topic: {"t_ns": ns, "t": seconds, field: values}} from the raw MCAP messages."""
    rows = defaultdict(list)
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if channel.topic.endswith(("/inputs", "/outputs")):
                rows[channel.topic].append((message.log_time, json.loads(message.data)))
    out = {}
    for topic, items in rows.items():
        fields = {k for _, d in items for k in d}
        t_ns = np.array([t for t, _ in items], dtype=np.int64)
        out[topic] = {"t_ns": t_ns, "t": t_ns / 1e9}
        for k in fields:
            out[topic][k] = np.array([d.get(k, np.nan) for _, d in items], dtype=float)
    return out


def _capture(draw):
    """Run draw() with the figures' one way to a PNG file recording each figure by file name."""
    from cosim.analysis import figures as drawing

    figures = {}
    original = drawing._save_png

    def keep(fig, target, *args, **kwargs):
        figures[Path(target).name] = fig
        return original(fig, target, *args, **kwargs)

    mp = pytest.MonkeyPatch()
    mp.setattr(drawing, "_save_png", keep)
    try:
        written = draw()
    finally:
        mp.undo()
    return figures, written


@pytest.fixture(scope="module")
def drawn(short_paper_log, tmp_path_factory):
    from cosim.analysis.plot import plot_log

    figures, written = _capture(lambda: plot_log(short_paper_log, tmp_path_factory.mktemp("png"), columns=COLS))
    assert [p.name for p in written] == ["fig3_path.png", "fig4_states.png", "fig5_errors.png", "fig6_inputs.png"]
    return figures, _log_series(short_paper_log)


def _lines_by_label(ax):
    return {line.get_label(): line for line in ax.get_lines()}


def _shift(t_ns: np.ndarray, cols: int = COLS) -> int:
    p = 0
    while int(t_ns.max()) >> p >= cols:
        p += 1
    return p


def _check_envelope(t_plot, values_plot, t_ns, values, *, cols: int = COLS, per_bucket: int = 4) -> None:
    """The plotted points of one line against the log's samples of the same quantity.

    ``values_plot`` / ``values``: arrays of shape (n, k), k keys (1 for a time series).
    """
    t_plot = np.asarray(t_plot, dtype=float)
    vp = np.asarray(values_plot, dtype=float).reshape(len(t_plot), -1)
    v = np.asarray(values, dtype=float).reshape(len(t_ns), -1)
    index = {float(t): i for i, t in enumerate(t_ns / 1e9)}
    rows = np.array([index[float(t)] for t in t_plot])  # KeyError: a plotted time that is no sample
    np.testing.assert_array_equal(vp, v[rows])  # every plotted point is that sample, exactly
    assert np.all(np.diff(rows) > 0), "plotted in time order, each sample once"
    assert len(t_plot) <= per_bucket * cols
    p = _shift(t_ns, cols)
    bucket = t_ns >> p
    plotted = np.zeros(len(t_ns), bool)
    plotted[rows] = True
    starts = np.flatnonzero(np.r_[True, bucket[1:] != bucket[:-1]])
    ends = np.r_[starts[1:], len(t_ns)]
    for a, b in zip(starts, ends):
        assert plotted[a] and plotted[b - 1], f"first and last sample of bucket {bucket[a]}"
        mine = v[a:b][plotted[a:b]]
        np.testing.assert_array_equal(mine.min(axis=0), v[a:b].min(axis=0))
        np.testing.assert_array_equal(mine.max(axis=0), v[a:b].max(axis=0))


def test_the_plant_lines_are_decimated(drawn):
    figures, log = drawn
    ax = figures["fig4_states.png"].axes[0]
    t, _ = _lines_by_label(ax)["x"].get_data()
    n = len(log["/plant/outputs"]["t"])
    assert n == 3001 and len(t) < n / 3  # so that the checks below check a decimation


def test_fig3_plots_the_flown_and_the_desired_path(drawn):
    figures, log = drawn
    ax = figures["fig3_path.png"].axes[0]
    lines = _lines_by_label(ax)
    for label, topic, names in (
        ("flown (x, y, z)", "/plant/outputs", ("x", "y", "z")),
        ("desired (x_d, y_d, z_d)", "/trajectory/outputs", ("x_d", "y_d", "z_d")),
    ):
        src = log[topic]
        xyz = np.column_stack(lines[label].get_data_3d())
        samples = np.column_stack([src[n] for n in names])
        at = {tuple(row): t for row, t in zip(samples.tolist(), src["t"])}
        assert len(at) == len(samples)  # a point in space names its sample
        t_plot = [at[tuple(row)] for row in xyz.tolist()]
        _check_envelope(t_plot, xyz, src["t_ns"], samples, per_bucket=8)
    plant = log["/plant/outputs"]
    start = ax.collections[0]._offsets3d
    assert [float(c[0]) for c in start] == [plant["x"][0], plant["y"][0], plant["z"][0]]


def test_fig4_plots_states_and_setpoints_over_time(drawn):
    figures, log = drawn
    plant, traj, posture = log["/plant/outputs"], log["/trajectory/outputs"], log["/posture/outputs"]
    greek = {"phi": "φ", "theta": "θ", "psi": "ψ"}
    seen = 0
    for ax in figures["fig4_states.png"].axes:
        lines = _lines_by_label(ax)
        for name, ref in (
            ("x", traj),
            ("y", traj),
            ("z", traj),
            ("phi", posture),
            ("theta", posture),
            ("psi", posture),
        ):
            label = greek.get(name, name)
            if label in lines:
                _check_envelope(*lines[label].get_data(), plant["t_ns"], plant[name])
                _check_envelope(*lines[f"{label}_d"].get_data(), ref["t_ns"], ref[f"{name}_d"])
                seen += 1
    assert seen == 6


def test_fig5_plots_the_errors_the_controllers_saw(drawn):
    figures, log = drawn
    pin, ain = log["/posture/inputs"], log["/attitude/inputs"]
    expected = {
        "e_x [m]": (pin, "x"),
        "e_y [m]": (pin, "y"),
        "e_z [m]": (pin, "z"),
        "e_φ [rad]": (ain, "phi"),
        "e_θ [rad]": (ain, "theta"),
        "e_ψ [rad]": (ain, "psi"),
    }
    for ax in figures["fig5_errors.png"].axes:
        src, name = expected.pop(ax.get_ylabel())
        t, v = ax.get_lines()[0].get_data()
        # the error of each message, decimated: not the difference of two decimated lines
        _check_envelope(t, v, src["t_ns"], src[name] - src[f"{name}_d"])
        assert np.abs(v).max() > 0  # an error that is plotted, not a flat line
    assert not expected


def test_fig6_plots_thrust_torques_and_rotor_speeds(drawn):
    figures, log = drawn
    pout, aout = log["/posture/outputs"], log["/attitude/outputs"]
    ax_f, ax_tau, ax_w, ax_dw = figures["fig6_inputs.png"].axes
    _check_envelope(*_lines_by_label(ax_f)["F"].get_data(), pout["t_ns"], pout["F"])
    taus = _lines_by_label(ax_tau)
    for name, label in (("tau_phi", "τ_φ"), ("tau_theta", "τ_θ"), ("tau_psi", "τ_ψ")):
        _check_envelope(*taus[label].get_data(), aout["t_ns"], aout[name])
    ws, dws = _lines_by_label(ax_w), _lines_by_label(ax_dw)
    mean = (aout["w1"] + aout["w2"] + aout["w3"] + aout["w4"]) / 4.0
    for name in ("w1", "w2", "w3", "w4"):
        _check_envelope(*ws[name].get_data(), aout["t_ns"], aout[name])
        _check_envelope(*dws[f"{name} - mean"].get_data(), aout["t_ns"], aout[name] - mean)
    # the paper's Fig. 6: the rotor speeds settle near hover (620.6 rad/s for the f450 preset)
    assert np.abs(aout["w1"][-1] - 620.6) < 20


def test_the_run_collects_the_same_figures_as_the_log_gives(short_paper_run, tmp_path):
    """``run_scenario(..., figures=True)``: what the run's observer kept is what the log gives."""
    from cosim.analysis.plot import collect_log, plot_data

    log, result = short_paper_run
    from_run, from_log = result.figures, collect_log(log)
    assert from_run.paper and from_log.paper
    assert sorted(from_run.traces) == sorted(from_log.traces)
    for key, (t, v) in from_log.traces.items():
        t_run, v_run = from_run.traces[key]
        np.testing.assert_array_equal(t_run, t, err_msg=str(key))
        np.testing.assert_array_equal(v_run, v, err_msg=str(key))
    for topic in ("/plant/outputs", "/trajectory/outputs", "/posture/inputs", "/attitude/outputs"):
        assert from_run.counts[topic] == from_log.counts[topic] > 0, topic
    figures, report = _capture(lambda: plot_data(from_run, tmp_path))
    assert [p.name for p in report.written] == [
        "fig3_path.png",
        "fig4_states.png",
        "fig5_errors.png",
        "fig6_inputs.png",
    ]
    # and the figure drawn from the run holds the log's samples, by the envelope rule at full width
    from cosim.analysis.plot import COLUMNS

    plant = _log_series(log)["/plant/outputs"]
    t, v = _lines_by_label(figures["fig4_states.png"].axes[0])["x"].get_data()
    _check_envelope(t, v, plant["t_ns"], plant["x"], cols=COLUMNS)
