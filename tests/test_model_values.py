"""Model functions checked value by value where the flights leave them loose (tests/MUTANTS.md).

Written from mutmut's survivors in ``quadmodel.environment``, ``params``, ``posture`` and
``trajectory``. Every expected value is computed here in another form than the module's: the
trajectories from complex exponentials and numpy polynomials, the heading from the complex
velocity, the random processes replayed from a scripted generator, the guard branches from the
paper's formulas with r_z + g held at its bound.
"""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest
from numpy.polynomial import Polynomial
from quadmodel import dynamics, environment, gains, params, posture, trajectory

# -- a generator with known numbers ---------------------------------------------------------------


class ScriptedRng:
    """Stands in for numpy's Generator: ``standard_normal(n)`` returns the next n numbers of :func:`num`."""

    def __init__(self):
        self.pos = 0
        self.requests = []

    def standard_normal(self, n):
        self.requests.append(n)
        out = [num(k) for k in range(self.pos, self.pos + n)]
        self.pos += n
        return np.array(out)


NUMBERS = [0.3, -1.2, 0.7, 2.0, -0.4, 1.1, -0.9, 0.25, 1.6, -2.2, 0.05, 0.8, -0.6, 1.3, -1.7, 0.45]


def num(k: int) -> float:
    """The k-th scripted number: all distinct."""
    return NUMBERS[k % 16] + 0.01 * (k // 16)


def test_normal_stream_returns_every_number_once_in_order_across_blocks():
    rng = ScriptedRng()
    stream = environment.NormalStream(rng, block=4)
    assert [stream.next() for _ in range(10)] == NUMBERS[:10]
    assert rng.requests == [4, 4, 4]


def test_normal_stream_default_block_is_4096():
    rng = ScriptedRng()
    stream = environment.NormalStream(rng)
    assert [stream.next() for _ in range(3)] == NUMBERS[:3]
    assert rng.requests == [4096]


def test_wind_starts_stationary_and_steps_as_the_discrete_gauss_markov_process():
    speed, direction, sigma, length, h = 3.0, 0.6, 0.8, 12.0, 0.01
    wind = environment.Wind(speed, direction, sigma, length, ScriptedRng())
    mean = (3.0 * math.cos(0.6), 3.0 * math.sin(0.6), 0.0)
    assert wind.mean == mean
    assert wind.tau == 4.0  # L / V with V = speed (above 1 m/s)
    gust = [0.8 * 0.3, 0.8 * -1.2, 0.8 * 0.7]  # the first three numbers, times sigma
    assert wind.gust == gust
    a = math.exp(-0.01 / 4.0)
    b = 0.8 * math.sqrt(1.0 - a * a)
    k = 3
    for _ in range(3):
        gust = [a * gust[i] + b * num(k + i) for i in range(3)]
        k += 3
        out = wind.step(h)
        assert out == pytest.approx(tuple(mean[i] + gust[i] for i in range(3)), rel=1e-14, abs=1e-15)
        assert len(out) == 3


def test_slow_wind_uses_one_metre_per_second_for_the_correlation_time():
    wind = environment.Wind(0.25, 0.0, 0.5, 6.0, ScriptedRng())
    assert wind.tau == 6.0
    assert len(wind.gust) == 3


def test_calm_wind_draws_no_numbers_and_returns_the_mean():
    rng = ScriptedRng()
    wind = environment.Wind(2.0, math.pi / 2, 0.0, 8.0, rng)
    assert wind.gust == [0.0, 0.0, 0.0] and rng.requests == []
    assert wind.step(0.01) == (2.0 * math.cos(math.pi / 2), 2.0, 0.0)


def test_sensor_noise_draws_only_for_the_noisy_quantities():
    rng = ScriptedRng()
    noise = environment.SensorNoise(0.0, 0.5, 0.0, 0.2, rng)
    assert noise.sigma == (0.0,) * 3 + (0.5,) * 3 + (0.0,) * 3 + (0.2,) * 3
    state = [float(i) for i in range(12)]
    out = noise.measure(state)
    n = iter(NUMBERS)
    expected = state[:3] + [state[i] + 0.5 * next(n) for i in (3, 4, 5)] + state[6:9]
    expected += [state[i] + 0.2 * next(n) for i in (9, 10, 11)]
    assert out == expected


def test_induced_power_below_and_at_one_newton():
    r = 0.127
    area = math.pi * r * r
    for f in (0.25, 1.0, 2.5):
        assert environment.induced_power(f, r) == pytest.approx(math.sqrt(f**3 / (2 * 1.225 * area)), rel=1e-12)
    assert environment.induced_power(0.0, r) == 0.0
    assert environment.induced_power(-1.0, r) == 0.0


# -- airframes ---------------------------------------------------------------------------------


def test_thrust_limit_is_the_speed_of_twice_the_weight():
    # w_max = sqrt(T/W * m g / (4 k)); m = 2 kg keeps m from cancelling
    assert params._limit(2.0, 1e-5) == pytest.approx(math.sqrt(2.0 * 2.0 * 9.81 / 4e-5), rel=1e-15)
    assert params._limit(2.0, 1e-5, g=10.0, thrust_to_weight=3.0) == pytest.approx(math.sqrt(60.0 / 4e-5), rel=1e-15)


def test_airframe_message_lists_every_problem_with_semicolons():
    base = params.get_preset("f450")
    with pytest.raises(ValueError) as err:
        base.with_overrides(m=-1.0, efficiency=1.5)
    assert str(err.value) == (
        "invalid airframe 'f450+custom': m = -1.0 kg must be finite and > 0; efficiency = 1.5 must be in (0, 1]"
    )


def test_infinite_w_max_skips_only_itself_and_a_finite_bad_w_max_is_reported():
    base = params.get_preset("f450")
    af = base.with_overrides(w_max=math.inf)
    assert af.problems() == []
    object.__setattr__(af, "efficiency", 2.0)
    object.__setattr__(af, "battery_usable", 1.5)
    assert af.problems() == ["battery_usable = 1.5 must be in (0, 1]", "efficiency = 2.0 must be in (0, 1]"]
    object.__setattr__(af, "w_max", -3.0)
    assert af.problems()[0] == "w_max = -3.0 rad/s must be finite and > 0"


# -- posture law: defaults and guard branches ----------------------------------------------------

GAINS = (1.2, 2.1, 1.4, 2.3, 1.9, 2.6)
REF = (0.3, -0.2, 0.4, 0.1, -0.05, -0.4, 0.25, -0.3, 0.2, 0.07, 0.8, 0.1, 0.05, -0.02, 0.01, 0.2, 0.1, -0.03)
STATE = (0.35, -0.45, 0.75, -0.1, 0.3, 0.15, 0.05, -0.04, 0.2, -0.3)


def test_posture_law_defaults_are_state_feedforward_and_desired_angles():
    out = posture.posture_law(*STATE, REF, GAINS, 0.468, 9.81)
    assert out == posture.posture_law(*STATE, REF, GAINS, 0.468, 9.81, "state", "desired")
    assert out != posture.posture_law(*STATE, REF, GAINS, 0.468, 9.81, "reduced", "desired")
    assert out != posture.posture_law(*STATE, REF, GAINS, 0.468, 9.81, "state", "measured")


def test_rz_plus_g_exactly_at_its_bound_is_no_guard():
    # every error zero: r = xi_d'' = 0, so r_z + g = g = W_MIN
    ref = (0.0,) * 18
    out = posture.posture_law(*(0.0,) * 10, ref, GAINS, 0.5, posture.W_MIN)
    assert out[-1] == 0.0
    assert out[0] == 0.5 * posture.W_MIN


def test_guarded_rz_plus_g_holds_the_bound_and_its_derivatives_zero():
    """r_z + g below W_MIN: w = W_MIN and w' = w'' = 0, so phi_d = atan(-r_y / W_MIN) alone moves."""
    k1x, k2x, k1y, k2y, k1z, k2z = GAINS
    ref = list(REF)
    ref[12] = -9.5  # z_d'' = -9.5 m/s2: r_z + g = 0.31 + feedback < W_MIN
    x, y, z, vx, vy, vz = STATE[:6]
    out = posture.posture_law(*STATE, ref, GAINS, 0.468, 9.81, "reduced", "desired")
    W = posture.W_MIN
    e = [x - ref[0], y - ref[5], z - ref[10]]
    ev = [vx - ref[1], vy - ref[6], vz - ref[11]]
    rx = ref[2] - k2x * ev[0] - k1x * e[0]
    ry = ref[7] - k2y * ev[1] - k1y * e[1]
    rz = ref[12] - k2z * ev[2] - k1z * e[2]
    assert rz + 9.81 < W and out[-1] == 1.0
    assert out[10:13] == pytest.approx((rx, ry, rz), rel=1e-14)
    # reduced feedforward: xi'' = r, xi''' = r'
    rx1 = ref[3] - k2x * (rx - ref[2]) - k1x * ev[0]
    ry1 = ref[8] - k2y * (ry - ref[7]) - k1y * ev[1]
    rz1 = ref[13] - k2z * (rz - ref[12]) - k1z * ev[2]
    assert rz1 != 0.0
    ry2 = ref[9] - k2y * (ry1 - ref[8]) - k1y * (ry - ref[7])
    rx2 = ref[4] - k2x * (rx1 - ref[3]) - k1x * (rx - ref[2])
    # phi_d = atan(u), u = -r_y / W: phi' = u' / (1 + u^2), phi'' = (u'' (1 + u^2) - 2 u u'^2) / (1 + u^2)^2
    u, u1, u2 = -ry / W, -ry1 / W, -ry2 / W
    phi1 = u1 / (1 + u * u)
    phi2 = (u2 * (1 + u * u) - 2 * u * u1 * u1) / (1 + u * u) ** 2
    assert out[1] == pytest.approx(math.atan(u), rel=1e-14)
    assert out[4] == pytest.approx(phi1, rel=1e-12)
    assert out[7] == pytest.approx(phi2, rel=1e-12)
    # theta_d = atan(v), v = r_x cos(phi_d) / W
    c, s = math.cos(out[1]), math.sin(out[1])
    v = rx * c / W
    v1 = (rx1 * c - rx * s * phi1) / W
    v2 = (rx2 * c - 2 * rx1 * s * phi1 - rx * (c * phi1 * phi1 + s * phi2)) / W
    assert out[5] == pytest.approx(v1 / (1 + v * v), rel=1e-12)
    assert out[8] == pytest.approx((v2 * (1 + v * v) - 2 * v * v1 * v1) / (1 + v * v) ** 2, rel=1e-12)
    assert out[0] == pytest.approx(0.468 * W / (math.cos(out[1]) * math.cos(out[2])), rel=1e-14)


def test_measured_tilt_beyond_84_degrees_bounds_the_thrust():
    state = list(STATE)
    state[7] = 1.5  # theta: cos(1.5) cos(phi) < 0.1
    out = posture.posture_law(*state, REF, GAINS, 0.468, 9.81, "none", "measured")
    w = out[12] + 9.81
    assert out[-1] == 1.0
    assert out[0] == pytest.approx(0.468 * w / posture.COS_MIN, rel=1e-14)


def test_measured_tilt_exactly_at_the_bound_is_no_guard():
    theta = 1.4706289056333368  # cos(theta) == 0.1 exactly
    assert math.cos(theta) == posture.COS_MIN
    out = posture.posture_law(0, 0, 0, 0, 0, 0, 0.0, theta, 0, 0, (0.0,) * 18, GAINS, 0.5, 9.81, "none", "measured")
    assert out[-1] == 0.0 and out[0] == 0.5 * 9.81 / 0.1


def test_desired_tilt_beyond_84_degrees_bounds_the_thrust():
    ref = [0.0] * 18
    ref[7] = -20.0  # r_y = -20 m/s2 against r_z + g = 1: phi_d = atan(20), cos = 0.05
    out = posture.posture_law(*(0.0,) * 10, ref, GAINS, 0.5, 1.0, "none", "desired")
    assert out[-1] == 1.0
    assert out[1] == pytest.approx(math.atan(20.0), rel=1e-14)
    assert out[0] == pytest.approx(0.5 * 1.0 / posture.COS_MIN, rel=1e-14)


def test_desired_tilt_exactly_at_the_bound_is_no_guard():
    ref = [0.0] * 18
    ref[7] = -9.9498743710662  # cos(atan2(9.9498743710662, 1)) == 0.1 exactly
    out = posture.posture_law(*(0.0,) * 10, ref, GAINS, 0.5, 1.0, "none", "desired")
    assert math.cos(out[1]) * math.cos(out[2]) == posture.COS_MIN
    assert out[-1] == 0.0 and out[0] == 0.5 / 0.1


# -- trajectories against other forms --------------------------------------------------------------


def _circle(R, w, t, k, phase=0.0):
    """k-th derivative of R e^{i (w t + phase)}: R (i w)^k e^{i (w t + phase)} (complex)."""
    return R * (1j * w) ** k * cmath.exp(1j * (w * t + phase))


def _climb(t, H, Tc):
    p = Polynomial([0.0, 0.0, 3.0 * H / Tc**2, -2.0 * H / Tc**3])
    if t >= Tc:
        return [H, 0.0, 0.0, 0.0, 0.0]
    return [p.deriv(k)(t) if k else p(t) for k in range(5)]


TIMES = (0.0, 3.7, 11.2, 24.9, 31.0)


@pytest.mark.parametrize("t", TIMES)
def test_paper_trajectory_is_the_circle_and_the_cubic(t):
    tr = trajectory.PaperTrajectory(1.5, 17.0, -1.0, 0.5, 2.0, 28.0)
    w = 2 * math.pi / 17.0
    got = tr.evaluate(t)
    x = [(-1.0 if k == 0 else 0.0) + _circle(1.5, w, t, k).real for k in range(5)]
    y = [(0.5 if k == 0 else 0.0) + _circle(1.5, w, t, k).imag for k in range(5)]
    np.testing.assert_allclose(got, x + y + _climb(t, 2.0, 28.0) + [0, 0, 0], rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("t", TIMES)
def test_hover_holds_xy_and_climbs(t):
    got = trajectory.Hover(0.7, -0.3, 2.5, 20.0).evaluate(t)
    np.testing.assert_allclose(got, [0.7, 0, 0, 0, 0, -0.3, 0, 0, 0, 0] + _climb(t, 2.5, 20.0) + [0, 0, 0], atol=1e-14)


def test_climb_at_its_end_has_no_acceleration():
    z = trajectory.Hover(0.0, 0.0, 2.0, 10.0).evaluate(10.0)[10:15]
    assert z == (2.0, 0.0, 0.0, 0.0, 0.0)
    z = trajectory.PaperTrajectory(climb_height=2.0, climb_time=10.0).evaluate(10.0)[10:15]
    assert z == (2.0, 0.0, 0.0, 0.0, 0.0)


@pytest.mark.parametrize("t", TIMES)
def test_helix_is_the_circle_with_a_constant_climb(t):
    got = trajectory.Helix(1.5, 17.0, -1.0, 0.5, 0.08).evaluate(t)
    w = 2 * math.pi / 17.0
    x = [(-1.0 if k == 0 else 0.0) + _circle(1.5, w, t, k).real for k in range(5)]
    y = [(0.5 if k == 0 else 0.0) + _circle(1.5, w, t, k).imag for k in range(5)]
    np.testing.assert_allclose(got, x + y + [0.08 * t, 0.08, 0, 0, 0, 0, 0, 0], rtol=1e-12, atol=1e-13)


@pytest.mark.parametrize("t", TIMES)
def test_figure_eight_is_gerono_lemniscate(t):
    got = trajectory.FigureEight(1.5, 17.0, 0.4, -0.2, 2.0, 28.0).evaluate(t)
    w = 2 * math.pi / 17.0
    x = [(0.4 if k == 0 else 0.0) + _circle(1.5, w, t, k).imag for k in range(5)]
    y = [(-0.2 if k == 0 else 0.0) + _circle(0.75, 2 * w, t, k).imag for k in range(5)]
    np.testing.assert_allclose(got, x + y + _climb(t, 2.0, 28.0) + [0, 0, 0], rtol=1e-12, atol=1e-13)


def test_trajectory_problems_name_each_bad_parameter():
    assert trajectory.Helix(period=0.0).problems() == ["period = 0.0 s must be finite and > 0"]
    assert trajectory.Helix(radius=math.nan).problems() == ["radius = nan must be finite"]
    assert trajectory.Hover(climb_time=0.0).problems() == ["climb_time = 0.0 s must be finite and > 0"]
    assert trajectory.Hover(x=math.inf).problems() != []
    assert trajectory.Hover(climb_time=1e-9).problems() == []
    assert trajectory.FigureEight(climb_time=-1.0).problems() == ["climb_time = -1.0 s must be finite and > 0"]
    assert trajectory.PaperTrajectory(climb_height=math.inf, period=math.inf).problems() == [
        "climb_height = inf must be finite",
        "period = inf s must be finite and > 0",
    ]
    assert trajectory.Waypoints(segment_time=0.0).problems() == ["segment_time = 0.0 s must be finite and > 0"]
    assert trajectory.Waypoints(segment_time=math.inf).problems() == ["segment_time = inf s must be finite and > 0"]
    assert trajectory.Waypoints(points=((0.0, 0.0, 0.0),)).problems() == [
        "waypoints = ((0.0, 0.0, 0.0),) must be at least two points"
    ]
    assert trajectory.Waypoints(points=((0.0, 0.0, 0.0),) * 2, segment_time=1e-9).problems() == []


SEPTIC = Polynomial([0, 0, 0, 0, 35.0, -84.0, 70.0, -20.0])
POINTS = ((0.0, 0.0, 0.0), (1.0, -2.0, 0.5), (3.0, -1.0, 2.0))


@pytest.mark.parametrize("t", (-1.0, 0.0, 1.3, 5.0, 6.9, 7.0, 9.4, 14.0, 20.0))
def test_waypoints_follow_the_septic_segments(t):
    T = 7.0
    got = trajectory.Waypoints(POINTS, T).evaluate(t)
    i = min(max(int(t // T), 0), 2)
    if i == 2:
        p = POINTS[-1]
        assert got == (p[0], 0, 0, 0, 0, p[1], 0, 0, 0, 0, p[2], 0, 0, 0, 0, 0, 0, 0)
        return
    s = max((t - i * T) / T, 0.0)
    expected = []
    for axis in range(3):
        a, b = POINTS[i][axis], POINTS[i + 1][axis]
        expected += [a + (b - a) * SEPTIC(s)] + [(b - a) * SEPTIC.deriv(k)(s) / T**k for k in range(1, 5)]
    np.testing.assert_allclose(got, expected + [0, 0, 0], rtol=1e-11, atol=1e-12)


def test_waypoints_parse_reads_points_and_names_the_bad_one():
    assert trajectory.Waypoints.parse(" 0,0,0 ; 1, 2 ,3\n4,5,6.5;") == (
        (0.0, 0.0, 0.0),
        (1.0, 2.0, 3.0),
        (4.0, 5.0, 6.5),
    )
    with pytest.raises(ValueError, match=r"^waypoint 2 '1,2' must be 'x,y,z'$"):
        trajectory.Waypoints.parse("0,0,0; 1,2")
    with pytest.raises(ValueError, match=r"^waypoint 2 '1,a,3' is not three numbers$"):
        trajectory.Waypoints.parse("0,0,0; 1,a,3 ")
    with pytest.raises(ValueError, match=r"^waypoint 1 '0,nan,0' must be finite$"):
        trajectory.Waypoints.parse("0,nan,0; 1,2,3")
    with pytest.raises(ValueError, match=r"^waypoints need at least two points 'x,y,z; x,y,z'$"):
        trajectory.Waypoints.parse("0,0,0;")


def _heading(ref):
    """psi = arg v with v = x' + i y': psi' = Im(v'/v), psi'' = Im(v''/v - (v'/v)^2)."""
    v, v1, v2 = complex(ref[1], ref[6]), complex(ref[2], ref[7]), complex(ref[3], ref[8])
    q = v1 / v
    return cmath.phase(v), q.imag, (v2 / v - q * q).imag


# ref with distinct values everywhere (x_d3 != x_d4 and y_d3 != y_d4 matter)
REF_H = (9.0, -0.8, 0.3, 0.45, -7.0, 8.0, 0.6, -0.25, 0.9, 5.0, 1.0, 0.1, 0.2, 0.3, 0.4, 0.7, 0.0, 0.0)


def test_heading_along_path_from_the_complex_velocity():
    got = trajectory.heading_along_path(REF_H, None)
    assert got[:15] == REF_H[:15]
    np.testing.assert_allclose(got[15:], _heading(REF_H), rtol=1e-13)


def test_heading_is_unwrapped_against_the_previous_value():
    psi, psi1, psi2 = _heading(REF_H)
    got = trajectory.heading_along_path(REF_H, psi + 2 * math.pi + 0.1)
    assert got[15] == pytest.approx(psi + 2 * math.pi, rel=1e-14)
    assert got[16:] == pytest.approx((psi1, psi2), rel=1e-13)
    got = trajectory.heading_along_path(REF_H, psi - 4 * math.pi - 0.2)
    assert got[15] == pytest.approx(psi - 4 * math.pi, rel=1e-14)


def test_heading_is_held_below_the_minimum_speed_and_computed_at_it():
    slow = list(REF_H)
    slow[1], slow[6] = 1e-4, -2e-4
    assert trajectory.heading_along_path(tuple(slow), 1.25) == tuple(slow[:15]) + (1.25, 0.0, 0.0)
    assert trajectory.heading_along_path(tuple(slow), None) == tuple(slow[:15]) + (0.7, 0.0, 0.0)
    at = list(REF_H)
    at[1], at[6] = 1e-3, 0.0  # v^2 == min_speed^2 exactly: computed, not held
    got = trajectory.heading_along_path(tuple(at), None)
    np.testing.assert_allclose(got[15:], _heading(at), rtol=1e-12)
    assert got[16] != 0.0


def test_trajectory_problems_edges():
    assert trajectory.Helix(center_x=math.nan).problems() == ["center_x = nan must be finite"]
    assert trajectory.Helix(center_y=math.inf).problems() == ["center_y = inf must be finite"]
    assert trajectory.PaperTrajectory(period=0.5, climb_time=1.0).problems() == []  # > 0, not > 1
    assert trajectory.Waypoints.parse("0,0,0; 1,2,3") == ((0.0, 0.0, 0.0), (1.0, 2.0, 3.0))  # two are enough


def test_mix_health_scales_each_rotors_thrust_and_drag_torque():
    """Rotor i gives h_i k w_i^2 of thrust and h_i b w_i^2 of drag torque; the arms are (10)'s."""
    w = (600.0, 620.0, 640.0, 660.0)
    h = (1.0, 0.5, 0.25, 0.8)
    l, k, b = 0.225, 2.98e-6, 1.14e-7
    f = [hi * k * wi * wi for hi, wi in zip(h, w)]
    q = [hi * b * wi * wi for hi, wi in zip(h, w)]
    F, tp, tt, ty = dynamics.mix_health(*w, l, k, b, h)
    assert F == pytest.approx(sum(f), rel=1e-14)
    assert tp == pytest.approx(l * (f[1] - f[0]), rel=1e-12)
    assert tt == pytest.approx(l * (f[3] - f[2]), rel=1e-12)
    assert ty == pytest.approx(-q[0] - q[1] + q[2] + q[3], rel=1e-12)
    assert dynamics.mix_health(*w, l, k, b, (1.0,) * 4) == pytest.approx(dynamics.mix(*w, l, k, b), rel=1e-15)


def test_short_waypoint_segments_are_indexed_before_the_first_second():
    T = 0.4
    got = trajectory.Waypoints(POINTS, T).evaluate(0.5)  # segment 1 at s = 0.25
    s = 0.25
    expected = []
    for axis in range(3):
        a, b = POINTS[1][axis], POINTS[2][axis]
        expected += [a + (b - a) * SEPTIC(s)] + [(b - a) * SEPTIC.deriv(k)(s) / T**k for k in range(1, 5)]
    np.testing.assert_allclose(got, expected + [0, 0, 0], rtol=1e-11, atol=1e-12)


def test_damaged_rotors_act_as_slower_intact_ones():
    """Health h_i scales rotor i's thrust and drag torque, both k w^2 / b w^2: the same as an intact
    rotor at sqrt(h_i) w_i, which the independent Newton-Euler plant takes (tests/independent.py)."""
    from . import independent as ind

    af = params.get_preset("f450")
    a = ind.Airframe(m=af.m, Jxx=af.Jxx, Jyy=af.Jyy, Jzz=af.Jzz, l=af.l, k=af.k, b=af.b)
    s = [0.1, 0.2, 0.3, 0.4, -0.3, 0.2, 0.2, -0.1, 0.4, 0.5, -0.4, 0.3]
    w = np.array([610.0, 640.0, 600.0, 655.0])
    h = np.array([1.0, 0.5, 0.8, 0.3])
    out = dynamics.extended_derivative(
        s, list(w), af, rigid=False, drag=0.0, wind=(0.0, 0.0, 0.0), motor_tau=0.0, health=tuple(h)
    )
    np.testing.assert_allclose(out, ind.plant_rhs(s, np.sqrt(h) * w, a), rtol=1e-9, atol=1e-12)


def test_zeta_rule_defaults_to_critical_damping():
    g = gains.attitude_gains(7.0, 0.2, "zeta")
    k2 = 10.0 / (0.2 * 7.0)
    assert g.k2 == pytest.approx(k2, rel=1e-15) and g.k1 == pytest.approx((k2 / 2.0) ** 2, rel=1e-15)
