"""The paper's figures plot what the log holds: every Line2D's data against the log, read directly with mcap.

The figures are drawn by the public :func:`cosim.plot.plot_log`; the test keeps each Figure it
saves and compares the data of its lines with the log's messages, decoded here without the
project's reader.
"""

from __future__ import annotations

import json
from collections import defaultdict

import numpy as np
import pytest
from matplotlib.figure import Figure
from mcap.reader import make_reader

from cosim.run import run_scenario
from cosim.scenario import load_scenario, with_overrides


@pytest.fixture(scope="module")
def short_paper_log(fmu_dir, tmp_path_factory):
    log = tmp_path_factory.mktemp("fig") / "paper.mcap"
    run_scenario(with_overrides(load_scenario("paper"), stop_time=3.0), log=log, fmu_dir=fmu_dir)
    return log


def _log_series(path) -> dict[str, dict[str, np.ndarray]]:
    """{topic: {"t": seconds, field: values}} from the raw MCAP messages."""
    rows = defaultdict(list)
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if channel.topic.endswith(("/inputs", "/outputs")):
                rows[channel.topic].append((message.log_time, json.loads(message.data)))
    out = {}
    for topic, items in rows.items():
        fields = {k for _, d in items for k in d}
        out[topic] = {"t": np.array([t for t, _ in items]) / 1e9}
        for k in fields:
            out[topic][k] = np.array([d.get(k, np.nan) for _, d in items], dtype=float)
    return out


@pytest.fixture(scope="module")
def drawn(short_paper_log, tmp_path_factory):
    from cosim.plot import plot_log

    figures = {}
    original = Figure.savefig

    def keep(self, fname, *args, **kwargs):
        figures[str(fname).rsplit("/", 1)[-1]] = self
        return original(self, fname, *args, **kwargs)

    mp = pytest.MonkeyPatch()
    mp.setattr(Figure, "savefig", keep)
    try:
        written = plot_log(short_paper_log, tmp_path_factory.mktemp("png"))
    finally:
        mp.undo()
    assert [p.name for p in written] == ["fig3_path.png", "fig4_states.png", "fig5_errors.png", "fig6_inputs.png"]
    return figures, _log_series(short_paper_log)


def _lines_by_label(ax):
    return {line.get_label(): line for line in ax.get_lines()}


def _same(a, b):
    np.testing.assert_array_equal(np.asarray(a, float), np.asarray(b, float))


def test_fig3_plots_the_flown_and_the_desired_path(drawn):
    figures, log = drawn
    ax = figures["fig3_path.png"].axes[0]
    lines = _lines_by_label(ax)
    plant, traj = log["/plant/outputs"], log["/trajectory/outputs"]
    x, y, z = lines["flown (x, y, z)"].get_data_3d()
    _same(x, plant["x"]), _same(y, plant["y"]), _same(z, plant["z"])
    xd, yd, zd = lines["desired (x_d, y_d, z_d)"].get_data_3d()
    _same(xd, traj["x_d"]), _same(yd, traj["y_d"]), _same(zd, traj["z_d"])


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
                t, v = lines[label].get_data()
                _same(t, plant["t"]), _same(v, plant[name])
                td, vd = lines[f"{label}_d"].get_data()
                _same(td, ref["t"]), _same(vd, ref[f"{name}_d"])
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
        _same(t, src["t"])
        _same(v, src[name] - src[f"{name}_d"])
        assert np.abs(v).max() > 0  # an error that is plotted, not a flat line
    assert not expected


def test_fig6_plots_thrust_torques_and_rotor_speeds(drawn):
    figures, log = drawn
    pout, aout = log["/posture/outputs"], log["/attitude/outputs"]
    ax_f, ax_tau, ax_w, ax_dw = figures["fig6_inputs.png"].axes
    t, v = _lines_by_label(ax_f)["F"].get_data()
    _same(t, pout["t"]), _same(v, pout["F"])
    taus = _lines_by_label(ax_tau)
    for name, label in (("tau_phi", "τ_φ"), ("tau_theta", "τ_θ"), ("tau_psi", "τ_ψ")):
        _same(taus[label].get_data()[1], aout[name])
    ws, dws = _lines_by_label(ax_w), _lines_by_label(ax_dw)
    mean = np.mean([aout[n] for n in ("w1", "w2", "w3", "w4")], axis=0)
    for name in ("w1", "w2", "w3", "w4"):
        t, v = ws[name].get_data()
        _same(t, aout["t"]), _same(v, aout[name])
        _same(dws[f"{name} - mean"].get_data()[1], np.asarray(aout[name]) - mean)
    # the paper's Fig. 6: the rotor speeds settle near hover (620.6 rad/s for the f450 preset)
    assert np.abs(aout["w1"][-1] - 620.6) < 20
