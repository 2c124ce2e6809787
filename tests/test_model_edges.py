"""Edges of the model package that the flights never reach, found by mutation testing (tests/MUTANTS.md):
rotor saturation of each rotor, motor lag per rotor, validation messages, dictionaries of gains,
the induced power, sensor noise, airframe overrides and limits, the body-rate matrix.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from quadmodel import attitude, dynamics, environment, gains, params

from . import independent as ind

AF = params.get_preset("f450")


def test_each_rotor_saturates_alone_and_is_counted():
    """Roll and pitch torques of both signs beyond what a small thrust allows: one rotor each."""
    zeros = set()
    c = ind.Controller()
    object.__setattr__(c, "k_att", (200.0, 6.92))
    for axis in (0, 1):
        for sign in (-1.0, 1.0):
            angle = [0.0, 0.0, 0.0]
            angle[axis] = sign * 0.5
            out = attitude.attitude_law(
                *angle, 0, 0, 0, *[0.0] * 9, 0.5, 200.0, 6.92, AF.Jxx, AF.Jyy, AF.Jzz, AF.l, AF.k, AF.b
            )
            ref = c.attitude(np.r_[np.zeros(6), angle, np.zeros(3)], 0.5, np.zeros(3), np.zeros(3), np.zeros(3))
            w = np.array(out[:4])
            assert out[7] == 1.0
            (i,) = np.flatnonzero(ref["w2"] < 0)
            assert w[i] == 0.0 and np.all(np.delete(w, i) > 0)
            np.testing.assert_allclose(w, ref["w"], rtol=1e-9)
            zeros.add(int(i))
    assert zeros == {0, 1, 2, 3}


def test_small_positive_squares_are_not_saturated_and_zero_thrust_is_not_counted():
    # F = 4 k s gives w_i^2 = s for every rotor: s = 0.5 rad^2/s^2 is kept, not clipped
    s = 0.5
    out = attitude.attitude_law(*[0.0] * 15, 4 * AF.k * s, 1.86, 6.92, AF.Jxx, AF.Jyy, AF.Jzz, AF.l, AF.k, AF.b)
    assert out[:4] == pytest.approx([math.sqrt(s)] * 4, rel=1e-12) and out[7] == 0.0
    out = attitude.attitude_law(*[0.0] * 15, 0.0, 1.86, 6.92, AF.Jxx, AF.Jyy, AF.Jzz, AF.l, AF.k, AF.b)
    assert out[:4] == (0.0, 0.0, 0.0, 0.0) and out[7] == 0.0


def test_motor_lag_acts_per_rotor_with_the_actual_speeds():
    s = [0.1, 0.2, 0.3, 0.4, -0.3, 0.2, 0.2, -0.1, 0.4, 0.5, -0.4, 0.3, 610.0, 620.0, 630.0, 640.0]
    cmd = (700.0, 500.0, 800.0, 450.0)
    tau = 0.03
    out = dynamics.extended_derivative(s, cmd, AF, rigid=False, drag=0.0, wind=(0.0, 0.0, 0.0), motor_tau=tau)
    a = ind.Airframe(m=AF.m, Jxx=AF.Jxx, Jyy=AF.Jyy, Jzz=AF.Jzz, l=AF.l, k=AF.k, b=AF.b)
    np.testing.assert_allclose(out[:12], ind.plant_rhs(s[:12], s[12:], a), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(out[12:], (np.array(cmd) - np.array(s[12:])) / tau, rtol=1e-12)


def test_body_rate_matrix_maps_euler_rates_to_the_body_rates_of_the_printed_rotation():
    rng = np.random.default_rng(4)
    for _ in range(20):
        eta, rates = rng.uniform(-1, 1, 3), rng.uniform(-2, 2, 3)
        W = np.array(dynamics.body_rate_matrix(*eta))
        omega = [o.c[0] for o in ind.body_rates(ind.jets(eta, rates))]
        np.testing.assert_allclose(W @ rates, omega, rtol=1e-12, atol=1e-14)


def test_attitude_design_problems_name_each_value():
    assert gains.attitude_gain_problems(7.2, 0.2, "paper", 1.0) == []
    assert gains.attitude_gain_problems(7.2, 0.2, "paper", -1.0) == []  # zeta unused by the paper rule
    p = gains.attitude_gain_problems(-1.0, 0.2, "paper", 1.0)
    assert len(p) == 1 and p[0].startswith("t_ss_outer = -1.0")
    p = gains.attitude_gain_problems(7.2, "0.2", "paper", 1.0)
    assert len(p) == 1 and p[0].startswith("rho = '0.2'")
    for rho in (0.0, 1.0, math.nan):
        assert len(gains.attitude_gain_problems(7.2, rho, "paper", 1.0)) == 1
    p = gains.attitude_gain_problems(7.2, 0.2, "other", 1.0)
    assert p == ["gain_rule = 'other' must be one of paper, zeta"]
    p = gains.attitude_gain_problems(7.2, 0.2, "zeta", 0.0)
    assert len(p) == 1 and p[0].startswith("zeta = 0.0")
    with pytest.raises(ValueError, match="rho = 2.0.*; gain_rule"):
        gains.attitude_gains(7.2, 2.0, "x")
    assert gains.attitude_gains(5.0, 0.5, "zeta", 2.0).k1 == pytest.approx((4.0 / 4.0) ** 2)


def test_posture_design_problems_name_each_value():
    assert gains.posture_gain_problems(2.0, 1e-6, 1e6) == []
    p = gains.posture_gain_problems(0.0, 2e6, "2")
    assert p[0].startswith("mu_x = 0.0") and "finite and > 0" in p[0]
    assert p[1] == "mu_y = 2000000.0 must be in [1e-06, 1e+06]"
    assert p[2].startswith("mu_z = '2'") and len(p) == 3
    assert gains.posture_gain_problems(math.inf, 1e-7, 2.0)[1] == "mu_y = 1e-07 must be in [1e-06, 1e+06]"
    with pytest.raises(ValueError, match="mu_x = -1.*; mu_z = 0"):
        gains.posture_gains(-1.0, 2.0, 0.0)


def test_gain_dictionaries_carry_every_fmu_name():
    g = gains.posture_gains(1.0, 4.0, 9.0)
    d = g.as_dict()
    for i, a in enumerate("xyz"):
        mu = (1.0, 4.0, 9.0)[i]
        assert d[f"k1_{a}"] == pytest.approx(1 / math.sqrt(mu), rel=1e-9)
        assert d[f"k2_{a}"] == pytest.approx(math.sqrt((1 + 2 * math.sqrt(mu)) / mu), rel=1e-9)
        assert d[f"t_ss_{a}"] == pytest.approx(10 / d[f"k2_{a}"], rel=1e-12)
        assert d[f"zeta_{a}"] == pytest.approx(d[f"k2_{a}"] / (2 * math.sqrt(d[f"k1_{a}"])), rel=1e-12)
    assert len(d) == 12
    a = gains.AttitudeGains(k1=1.5, k2=6.0).as_dict()
    assert a == {f"k{i}_{n}": v for n in ("phi", "theta", "psi") for i, v in ((1, 1.5), (2, 6.0))}


def test_induced_power_is_momentum_theory():
    assert environment.induced_power(0.0, 0.12) == 0.0 and environment.induced_power(-1.0, 0.12) == 0.0
    assert environment.induced_power(2.0, 0.12) == pytest.approx(
        2.0**1.5 / math.sqrt(2 * 1.225 * math.pi * 0.0144), rel=1e-12
    )
    assert environment.induced_power(2.0, 0.12, rho_air=1.0) == pytest.approx(
        2.0**1.5 / math.sqrt(2 * math.pi * 0.0144), rel=1e-12
    )


def test_sensor_noise_per_quantity_and_seeded():
    state = list(np.arange(12, dtype=float))
    off = environment.SensorNoise(0.0, 0.0, 0.0, 0.0, np.random.default_rng(1))
    assert not off.active and off.measure(state) == state and off.measure(state) is not state
    sigmas = (0.01, 0.02, 0.003, 0.04)
    n = environment.SensorNoise(*sigmas, np.random.default_rng(2))
    assert n.active
    samples = np.array([n.measure(state) for _ in range(20000)]) - np.array(state)
    expected = np.repeat(sigmas, 3)
    np.testing.assert_allclose(samples.std(axis=0), expected, rtol=0.03)
    np.testing.assert_allclose(samples.mean(axis=0), 0.0, atol=3 * 0.04 / math.sqrt(20000) * 1.5)
    only_angles = environment.SensorNoise(0.0, 0.0, 0.01, 0.0, np.random.default_rng(3))
    m = np.array(only_angles.measure(state)) - state
    assert np.all(m[[0, 1, 2, 3, 4, 5, 9, 10, 11]] == 0.0) and np.all(m[6:9] != 0.0)
    a = environment.SensorNoise(*sigmas, np.random.default_rng(5)).measure(state)
    b = environment.SensorNoise(*sigmas, np.random.default_rng(5)).measure(state)
    assert a == b


def test_wind_mean_direction_and_calm_gusts():
    w = environment.Wind(
        speed=2.0, direction=math.pi / 2, intensity=0.0, scale_length=8.0, rng=np.random.default_rng(0)
    )
    assert w.step(0.001) == pytest.approx((0.0, 2.0, 0.0), abs=1e-12)
    assert w.tau == 4.0 and w.gust == [0.0, 0.0, 0.0]
    slow = environment.Wind(speed=0.5, direction=0.0, intensity=0.3, scale_length=8.0, rng=np.random.default_rng(0))
    assert slow.tau == 8.0  # the airspeed scale is at least 1 m/s
    x = [slow.step(0.01) for _ in range(3)]
    assert len({v[0] for v in x}) == 3


def test_airframe_overrides_and_limits():
    assert AF.with_overrides() is AF
    c = AF.with_overrides(m=1.0, k=4e-6)
    assert c.name == "f450+custom" and c.m == 1.0 and c.k == 4e-6 and c.Jxx == AF.Jxx
    # w_max of the presets assumes a thrust-to-weight ratio of 2: sqrt(2) times the hover speed
    for name in ("f450", "os4"):
        p = params.get_preset(name)
        assert p.w_max == pytest.approx(math.sqrt(2) * p.hover_speed, rel=1e-12)
    assert params._limit(1.0, 1e-5) == pytest.approx(math.sqrt(2 * 9.81 / 4e-5), rel=1e-12)
    assert params._limit(1.0, 1e-5, g=10.0, thrust_to_weight=3.0) == pytest.approx(math.sqrt(30 / 4e-5), rel=1e-12)


def test_airframe_problems_name_each_bad_field():
    assert AF.problems() == []
    with pytest.raises(ValueError) as e:
        AF.with_overrides(m=-1.0, battery_usable=1.5, efficiency=0.0)
    msg = str(e.value)
    assert "m = -1.0 kg must be finite and > 0" in msg
    assert "battery_usable = 1.5 must be in (0, 1]" in msg
    assert "efficiency = 0.0 1 must be finite and > 0" in msg
    with pytest.raises(ValueError, match="k = nan"):
        AF.with_overrides(k=math.nan)
    with pytest.raises(ValueError, match="Jzz = 'x'"):
        AF.with_overrides(Jzz="x")
    assert AF.with_overrides(w_max=math.inf).problems() == []
    assert AF.with_overrides(efficiency=1.0).problems() == []
    with pytest.raises(ValueError, match="preset = 'nope' is not a known airframe; choose one of crazyflie, f450, os4"):
        params.get_preset("nope")
    assert params.get_preset("os4").name == "os4"


def test_trajectory_problems_name_each_bad_parameter():
    from quadmodel import trajectory as tr

    assert tr.PaperTrajectory().problems() == []
    p = tr.PaperTrajectory(
        radius=math.nan, period=0.0, center_x=math.inf, center_y=-math.inf, climb_height=math.nan, climb_time=-1.0
    ).problems()
    assert p == [
        "radius = nan must be finite",
        "center_x = inf must be finite",
        "center_y = -inf must be finite",
        "climb_height = nan must be finite",
        "period = 0.0 s must be finite and > 0",
        "climb_time = -1.0 s must be finite and > 0",
    ]
    assert tr.PaperTrajectory(period=math.inf).problems() == ["period = inf s must be finite and > 0"]
    assert tr.Hover().problems() == [] and tr.Hover(climb_time=0.0).problems() != []
    for name, value in (("x", math.nan), ("y", math.inf), ("climb_height", math.nan)):
        assert tr.Hover(**{name: value}).problems() == [f"{name} = {value!r} must be finite"]
    assert tr.Helix().problems() == [] and tr.Helix(period=-1.0).problems() == [
        "period = -1.0 s must be finite and > 0"
    ]
    assert tr.Helix(radius=math.nan).problems() == ["radius = nan must be finite"]
    assert tr.FigureEight().problems() == []
    assert tr.FigureEight(climb_time=0.0).problems() == ["climb_time = 0.0 s must be finite and > 0"]
    assert tr.FigureEight(center_y=math.nan, climb_height=math.inf).problems() == [
        "center_y = nan must be finite",
        "climb_height = inf must be finite",
    ]
    assert tr.Waypoints().problems() == []
    assert tr.Waypoints(segment_time=0.0).problems() == ["segment_time = 0.0 s must be finite and > 0"]
    assert tr.Waypoints(segment_time=math.nan).problems() == ["segment_time = nan s must be finite and > 0"]
    assert tr.Waypoints(points=((0.0, 0.0, 0.0),)).problems() == [
        "waypoints = ((0.0, 0.0, 0.0),) must be at least two points"
    ]


def test_waypoints_parse_and_its_messages():
    from quadmodel.trajectory import Waypoints

    assert Waypoints.parse("0,0,1; 1, 2, 3\n4,5,6;") == ((0.0, 0.0, 1.0), (1.0, 2.0, 3.0), (4.0, 5.0, 6.0))
    with pytest.raises(ValueError, match=r"^waypoint 2 '1,2' must be 'x,y,z'$"):
        Waypoints.parse("0,0,0; 1,2")
    with pytest.raises(ValueError, match=r"^waypoint 1 'a,b,c' is not three numbers$"):
        Waypoints.parse(" a,b,c ;1,2,3")
    with pytest.raises(ValueError, match=r"^waypoint 2 '1,nan,3' must be finite$"):
        Waypoints.parse("0,0,0;1,nan,3")
    with pytest.raises(ValueError, match=r"^waypoints need at least two points 'x,y,z; x,y,z'$"):
        Waypoints.parse("0,0,0;;")


def test_the_presets_rule_is_one_function():
    """0 (or absent) keeps the preset's value, a positive value replaces it: the plant FMU and the
    stability check both fly get_preset(p).with_overrides(**preset_overrides(values))."""
    from quadmodel.params import AIRFRAME_NAMES, get_preset, preset_overrides

    values = {"m": 0.0, "k": 3e-6, "w_max": 900, "efficiency": 0.0, "g": 5.0}
    assert preset_overrides(values) == {"k": 3e-6, "w_max": 900.0}
    af = get_preset("f450").with_overrides(**preset_overrides(values))
    assert (af.m, af.k, af.w_max) == (get_preset("f450").m, 3e-6, 900.0)
    assert set(AIRFRAME_NAMES) >= {"m", "Jxx", "Jyy", "Jzz", "l", "k", "b", "w_max"} and "g" not in AIRFRAME_NAMES
