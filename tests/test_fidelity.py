"""Beyond the paper: energy, the realistic plant's effects, seeds, trajectories (through the FMUs)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from quadmodel import trajectory
from quadmodel.environment import induced_power
from quadmodel.params import get_preset

from cosim.run.runner import run_scenario
from cosim.scenario.load import load_scenario, with_overrides

from .helpers import SampleCollector

HOVER = ["trajectory.kind=hover", "trajectory.climb_height=0", "plant.psi0=0"]


def _run(fmu_dir, sets, stop, instances=("plant",), scenario="paper"):
    c = SampleCollector(list(instances))
    s = run_scenario(
        with_overrides(load_scenario(scenario), sets=sets, stop_time=stop),
        record=False,
        fmu_dir=fmu_dir,
        extra_observers=[c],
    ).summary
    return s, c


def test_energy_of_a_hover_is_4_b_w_cubed_times_the_duration(fmu_dir):
    s, c = _run(fmu_dir, HOVER, 5.0)
    af = get_preset("f450")
    expected = 4 * af.b * af.hover_speed**3 * 5.0
    assert s["metrics"]["energy_J"] == pytest.approx(expected, rel=1e-6)
    assert s["metrics"]["mean_power_W"] == pytest.approx(expected / 5.0, rel=1e-6)
    ideal = 4 * induced_power(af.m * af.g / 4, af.rotor_radius)
    assert s["metrics"]["figure_of_merit"] == pytest.approx(ideal / (expected / 5.0), rel=1e-6)
    usable = af.battery_capacity * af.battery_voltage * 3600 * af.battery_usable
    assert s["metrics"]["flight_time_min"] == pytest.approx(usable / (expected / 5.0 / af.efficiency) / 60, rel=1e-6)


@pytest.mark.slow
def test_larger_mu_spends_less_energy(fmu_dir):
    """The paper's claim, measured: mu from 2 to 20 lowers the rotor effort, and slows convergence."""
    e = {}
    for mu in (2.0, 20.0):
        sets = [f"posture.mu_{a}={mu}" for a in "xyz"]
        s, _ = _run(fmu_dir, sets, 20.0, instances=())
        e[mu] = s["metrics"]
    assert e[20.0]["energy_J"] < e[2.0]["energy_J"]
    assert e[20.0]["max_rotor_speed_rad_s"] < e[2.0]["max_rotor_speed_rad_s"]
    assert e[20.0]["rms_position_error_m"] > e[2.0]["rms_position_error_m"]


@pytest.mark.parametrize(
    "sets",
    [
        ["plant.wind_speed=1.0", "plant.gust_intensity=0.5", "plant.drag=0.25"],
        ["plant.noise_position=0.01", "plant.noise_angle=0.002", "plant.noise_rate=0.01", "plant.noise_velocity=0.02"],
    ],
    ids=["gusts", "noise"],
)
def test_each_disturbance_is_reproducible_from_its_seed(fmu_dir, sets):
    runs = [_run(fmu_dir, [*sets, f"plant.seed={seed}"], 1.0)[1] for seed in (7, 7, 8)]
    x = [r.series("plant", "x_m" if "noise" in sets[0] else "x")[1] for r in runs]
    assert np.array_equal(x[0], x[1])
    assert not np.array_equal(x[0], x[2])


def test_sensor_noise_has_the_configured_spread_and_leaves_the_state_alone(fmu_dir):
    _, c = _run(
        fmu_dir,
        [
            *HOVER,
            "plant.noise_position=0.01",
            "plant.seed=3",
            "posture.mu_x=1000",
            "posture.mu_y=1000",
            "posture.mu_z=1000",
        ],
        2.0,
    )
    _, xm = c.series("plant", "x_m")
    _, x = c.series("plant", "x")
    assert np.std(xm - x) == pytest.approx(0.01, rel=0.05)
    assert np.all(np.abs(x) < 2e-3)  # the state itself stays near hover


def test_gusts_are_a_stationary_process_of_the_configured_intensity():
    """Dryden-like gusts: standard deviation sigma and autocorrelation exp(-lag / tau), tau = L / V."""
    from quadmodel.environment import Wind

    wind = Wind(speed=2.0, direction=0.0, intensity=0.5, scale_length=0.2, rng=np.random.default_rng(5))
    h = 0.01  # tau = 0.1 s: 10 steps per correlation time, 20 000 correlation times
    samples = np.array([wind.step(h) for _ in range(200_000)])
    gust = samples - np.array(wind.mean)
    assert np.std(gust, axis=0) == pytest.approx([0.5, 0.5, 0.5], rel=0.03)
    for axis in range(3):
        g = gust[:, axis]
        r = np.corrcoef(g[:-10], g[10:])[0, 1]
        assert r == pytest.approx(math.exp(-1), abs=0.03)
    assert np.mean(samples[:, 0]) == pytest.approx(2.0, abs=0.02)


def test_gusts_reach_the_plant(fmu_dir):
    _, c = _run(fmu_dir, [*HOVER, "plant.gust_intensity=0.5", "plant.gust_length=0.5", "plant.seed=11"], 5.0)
    _, w = c.series("plant", "wind_x")
    assert 0.2 < np.std(w[1:]) < 0.8


def test_rotor_limits_clamp_count_and_log(fmu_dir, tmp_path):
    from cosim.log.reader import read_topics

    log = tmp_path / "limits.mcap"
    sets = ["plant.rotor_limits=true", "plant.w_min=610", "posture.mu_x=0.05", "posture.mu_y=0.05"]
    s = run_scenario(with_overrides(load_scenario("paper"), sets=sets, stop_time=2.0), log=log, fmu_dir=fmu_dir).summary
    assert s["metrics"]["rotor_saturations"] > 0
    import json

    from mcap.reader import make_reader

    with open(log, "rb") as f:
        texts = [json.loads(m.data)["message"] for _, ch, m in make_reader(f).iter_messages(topics=["/log"])]
    assert any("rotor limits" in t and "clamped" in t for t in texts)
    w = read_topics(log, ["/plant/outputs"])["/plant/outputs"]
    assert np.all(w["w1_act"] >= 610 - 1e-9)


def test_motor_lag_is_first_order():
    """A step of the rotor speed command: the actual speed follows w_c + (w_0 - w_c) exp(-t / tau)."""
    from quadmodel.dynamics import rk4_step_extended

    af = get_preset("f450")
    tau, h = 0.03, 0.001
    s = [0.0] * 12 + [600.0] * 4
    cmd = [700.0] * 4
    opts = dict(rigid=False, drag=0.0, wind=(0.0, 0.0, 0.0), motor_tau=tau)
    for k in range(1, 101):
        s = rk4_step_extended(s, cmd, af, h, **opts)
        assert s[12] == pytest.approx(700 - 100 * math.exp(-k * h / tau), rel=1e-9)


def test_motor_lag_and_limits_keep_the_paper_loop_flying(fmu_dir):
    s, c = _run(fmu_dir, ["plant.motor_tau=0.03", "plant.rotor_limits=true"], 30.0)
    assert s["metrics"]["final_position_error_m"] < 5e-3
    t, w = c.series("plant", "w1_act")
    _, cmd = c.series("plant", "w1")
    assert np.max(np.abs(w - cmd)) > 1.0  # the rotors lag their commands


def test_rigid_body_matches_the_paper_model_without_rotation_coupling(fmu_dir):
    """At small angles and rates both attitude models give nearly the same flight."""
    _, paper = _run(fmu_dir, [], 10.0)
    _, rigid = _run(fmu_dir, ["plant.body=rigid"], 10.0)
    for name in ("x", "y", "z"):
        a, b = paper.series("plant", name)[1], rigid.series("plant", name)[1]
        assert np.max(np.abs(a - b)) < 0.02


def test_drag_in_wind_pushes_downwind(fmu_dir):
    s, c = _run(fmu_dir, [*HOVER, "plant.drag=0.25", "plant.wind_speed=2", "plant.wind_direction=0"], 20.0)
    _, x = c.series("plant", "x")
    assert x[-1] > 0.5  # the LQR has no integral action: a steady offset downwind


@pytest.mark.parametrize(
    "kind", ["hover", *(pytest.param(k, marks=pytest.mark.slow) for k in ("helix", "figure8", "waypoints"))]
)
def test_every_trajectory_is_tracked(fmu_dir, kind):
    s, _ = _run(fmu_dir, [f"trajectory.kind={kind}", "trajectory.heading=path"], 40.0, instances=())
    assert s["metrics"]["final_position_error_m"] < 2e-3
    assert s["metrics"]["max_tilt_rad"] < 0.1


@pytest.mark.parametrize(
    "tr",
    [
        trajectory.Hover(),
        trajectory.Helix(),
        trajectory.FigureEight(),
        trajectory.Waypoints(),
        trajectory.PaperTrajectory(),
    ],
    ids=lambda t: type(t).__name__,
)
def test_trajectory_derivatives_match_finite_differences(tr):
    h = 1e-4
    for t in np.linspace(0.37, 47.3, 25):
        v0, vp, vm = (np.array(tr.evaluate(s)) for s in (t, t + h, t - h))
        for axis in range(3):
            for order in range(4):
                i = 5 * axis + order
                assert (vp[i] - vm[i]) / (2 * h) == pytest.approx(v0[i + 1], abs=1e-6), (t, axis, order)


def test_heading_along_the_path_is_continuous_and_its_derivatives_match():
    tr = trajectory.PaperTrajectory()
    prev = None
    values = []
    for t in np.arange(0.0, 45.0, 0.01):
        ref = trajectory.heading_along_path(tr.evaluate(t), prev)
        prev = ref[15]
        values.append(ref[15:18])
    v = np.array(values)
    assert np.max(np.abs(np.diff(v[:, 0]))) < 0.05  # unwrapped: no 2 pi jumps
    d1 = np.gradient(v[:, 0], 0.01)
    assert np.allclose(d1[5:-5], v[5:-5, 1], atol=1e-4)
    assert v[-1, 0] > 4 * math.pi  # two turns and more
