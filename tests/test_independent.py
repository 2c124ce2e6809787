"""The model package against the independent reference (tests/independent.py), function by function.

Each test evaluates a ``quadmodel`` function and the reference's version of the same equation at
many seeded random states, far from hover (angles up to 0.6 rad, rates up to 2 rad/s) and with an
airframe whose three inertias differ, so that a swapped axis, a flipped sign or a wrong factor
in one term shows. The references agree with the model package to round-off (measured: 1e-13
relative or better), so the tolerances are 1e-9 relative.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from quadmodel import attitude, dynamics, gains, posture, trajectory
from quadmodel.params import get_preset

from . import independent as ind

N = 60
RTOL = 1e-9

# an airframe with three different inertias and k != b, in both forms
ASYM = ind.Airframe(m=0.7, Jxx=4.1e-3, Jyy=5.3e-3, Jzz=9.7e-3, l=0.21, k=3.1e-6, b=1.3e-7, g=9.81)


def _model_airframe(a: ind.Airframe):
    return get_preset("f450").with_overrides(m=a.m, Jxx=a.Jxx, Jyy=a.Jyy, Jzz=a.Jzz, l=a.l, k=a.k, b=a.b)


AF = _model_airframe(ASYM)


def _states(seed: int, n: int = N):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        s = np.concatenate(
            [
                rng.uniform(-3, 3, 3),
                rng.uniform(-2, 2, 3),
                rng.uniform(-0.6, 0.6, 2),
                rng.uniform(-math.pi, math.pi, 1),
                rng.uniform(-2, 2, 3),
            ]
        )
        yield s, rng


def _close(a, b, rtol=RTOL, atol=1e-12):
    np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=rtol, atol=atol)


# -- the reference's own arithmetic ---------------------------------------------------------


def test_taylor_series_arithmetic_against_closed_forms():
    t = ind.Jet.of([0.3, 1.0, 0.0, 0.0, 0.0])
    s, c = ind.sin_cos(t * 2.0)
    _close(
        s.derivatives(), [math.sin(0.6), 2 * math.cos(0.6), -4 * math.sin(0.6), -8 * math.cos(0.6), 16 * math.sin(0.6)]
    )
    q = (t * t) / (t + 1.0)  # t^2 / (t + 1): derivatives at 0.3 by hand
    u = 1.3
    _close(q.derivatives()[:3], [0.09 / u, 1 - 1 / u**2, 2 / u**3])
    a = ind.atan2(t, ind.Jet.of([1.0, 0.0, 0.0, 0.0, 0.0]))  # atan(t)
    _close(a.derivatives()[:3], [math.atan(0.3), 1 / 1.09, -2 * 0.3 / 1.09**2])


def test_reference_rotation_is_the_printed_product_and_orthonormal():
    R = ind.rotation(0.3, -0.2, 1.1)
    _close(R @ R.T, np.eye(3), atol=1e-15)
    # psi does not enter the thrust direction (the point of the printed order, docs/paper.md, 3.1)
    _close(ind.rotation(0.3, -0.2, 1.1)[:, 2], ind.rotation(0.3, -0.2, -2.0)[:, 2])


# -- gains and trajectory --------------------------------------------------------------------


@pytest.mark.parametrize("mu", [(2.0, 2.0, 2.0), (0.5, 7.0, 30.0), (1e-3, 1.0, 1e3)])
def test_posture_gains_equal_the_riccati_solution(mu):
    k1, k2 = ind.axis_gains(mu)
    g = gains.posture_gains(*mu)
    _close([g.k1_x, g.k1_y, g.k1_z], k1)
    _close([g.k2_x, g.k2_y, g.k2_z], k2)
    # (27), (28)
    for i, a in enumerate("xyz"):
        assert g.t_ss(a) == pytest.approx(10.0 / k2[i], rel=RTOL)
        assert g.zeta(a) == pytest.approx(k2[i] / (2 * math.sqrt(k1[i])), rel=RTOL)
    assert g.t_ss_min == pytest.approx(min(10.0 / k2), rel=RTOL)


def test_paper_numbers_from_the_riccati_solution():
    """docs/paper.md, section 1: k1 = 0.70710678, k2 = 1.38355107, k2_att = 6.91775535, k1_att = 1.85980582."""
    k1, k2 = ind.axis_gains()
    _close(k1, [0.70710678] * 3, rtol=1e-8)
    _close(k2, [1.38355107] * 3, rtol=1e-8)
    k1a, k2a = ind.attitude_gains(k2, 0.2)
    assert k2a == pytest.approx(6.91775535, rel=1e-8) and k1a == pytest.approx(1.85980582, rel=1e-8)


@pytest.mark.parametrize("t_ss, rho", [(7.2277780, 0.2), (3.0, 0.5), (12.0, 0.1)])
def test_attitude_gains_follow_30_and_31(t_ss, rho):
    g = gains.attitude_gains(t_ss, rho, "paper")
    k1a, k2a = ind.attitude_gains([10.0 / t_ss], rho)
    assert g.k2 == pytest.approx(k2a, rel=RTOL) and g.k1 == pytest.approx(k1a, rel=RTOL)
    z = gains.attitude_gains(t_ss, rho, "zeta", 0.8)
    assert z.k2 == pytest.approx(k2a, rel=RTOL)
    assert z.k2 / (2 * math.sqrt(z.k1)) == pytest.approx(0.8, rel=RTOL)  # damping of s^2 + k2 s + k1


def test_paper_trajectory_equals_the_papers_formulas():
    tr = trajectory.PaperTrajectory()
    for t in np.concatenate([np.linspace(0.0, 60.0, 97), [29.999, 30.0, 30.001]]):
        ref = np.array(tr.evaluate(float(t)))
        _close(ref[:15].reshape(3, 5), ind.trajectory(float(t)), atol=1e-12)
        assert ref[15:] == pytest.approx([0.0, 0.0, 0.0])


# -- the plant ------------------------------------------------------------------------------


def test_mixer_and_its_inverse():
    for _, rng in _states(1):
        w = rng.uniform(300, 900, 4)
        wrench = dynamics.mix(*w, AF.l, AF.k, AF.b)
        _close(wrench, ind.wrench(w, ASYM))
        _close(dynamics.unmix_squared(*wrench, AF.l, AF.k, AF.b), w**2)
        _close(dynamics.unmix_squared(*wrench, AF.l, AF.k, AF.b), ind.rotor_speeds_squared(wrench[0], wrench[1:], ASYM))
        _close(np.array(dynamics.mixer_matrix(AF.l, AF.k, AF.b)) @ (AF.k * w**2), ind.wrench(w, ASYM))


def test_rotation_and_euler_rate_matrices():
    for s, _ in _states(2):
        _close(dynamics.rotation(*s[6:9]), ind.rotation(*s[6:9]), atol=1e-15)
        _close(dynamics.euler_rate_matrix(s[6], s[7]), ind._value(ind.euler_rate_matrix(s[6], s[7])), atol=1e-15)
        Wj = ind.euler_rate_matrix(*ind.jets(s[6:8], s[9:11]))
        _close(dynamics.euler_rate_matrix_dot(s[6], s[7], s[9], s[10]), ind._coeff(Wj, 1), atol=1e-15)


@pytest.mark.parametrize("body", ["paper", "rigid"])
def test_plant_derivative_equals_newton_euler(body):
    for s, rng in _states(3 if body == "paper" else 4):
        w = rng.uniform(300, 900, 4)
        F, tp, tt, ty = dynamics.mix(*w, AF.l, AF.k, AF.b)
        expected = ind.plant_rhs(s, w, ASYM, body=body)
        if body == "paper":
            _close(dynamics.plant_derivative(s, F, tp, tt, ty, AF), expected)
        opts = dict(rigid=body == "rigid", drag=0.0, wind=(0.0, 0.0, 0.0), motor_tau=0.0)
        _close(dynamics.extended_derivative(list(s), tuple(w), AF, **opts), expected)


def test_rigid_angular_acceleration_has_the_gyroscopic_term():
    """Euler's equations J Omega' = tau - Omega x J Omega, against the function alone."""
    for s, rng in _states(5):
        tau = rng.uniform(-0.05, 0.05, 3)
        got = dynamics.rigid_angular_acceleration(*tau, *s[6:12], AF.Jxx, AF.Jyy, AF.Jzz)
        _close(got, ind.rigid_angular_acceleration(tau, s[6:9], s[9:12], ASYM))
    # the gyroscopic term matters here: without it the result is different
    s = np.array([0, 0, 0, 0, 0, 0, 0.2, 0.1, 0.3, 1.5, -1.2, 2.0])
    no_gyro = ind.Airframe(Jxx=ASYM.Jxx, Jyy=ASYM.Jxx, Jzz=ASYM.Jxx)  # symmetric: Omega x J Omega = 0
    a = ind.rigid_angular_acceleration([0, 0, 0], s[6:9], s[9:12], ASYM)
    b = ind.rigid_angular_acceleration([0, 0, 0], s[6:9], s[9:12], no_gyro)
    assert np.abs(a - b).max() > 1.0  # measured 3.4 rad/s^2


def test_paper_angular_acceleration_solves_6():
    for s, rng in _states(6):
        tau = rng.uniform(-0.05, 0.05, 3)
        got = dynamics.angular_acceleration(*tau, s[6], s[7], *s[9:12], AF.Jxx, AF.Jyy, AF.Jzz)
        _close(got, ind.paper_angular_acceleration(tau, s[6:9], s[9:12], ASYM))


@pytest.mark.parametrize("drag", [0.25, 1.7])
def test_drag_acts_on_the_airspeed_with_its_coefficient(drag):
    wind = (2.0, -1.0, 0.5)
    for s, rng in _states(7, 20):
        w = rng.uniform(300, 900, 4)
        for rigid in (False, True):
            got = dynamics.extended_derivative(list(s), tuple(w), AF, rigid=rigid, drag=drag, wind=wind, motor_tau=0.0)
            body = "rigid" if rigid else "paper"
            _close(got, ind.plant_rhs(s, w, ASYM, body=body, drag=drag, wind=wind))
    # the drag force itself, at rest in the wind: m a = -c (v - wind) on top of (5)
    s = np.zeros(12)
    w = np.full(4, math.sqrt(ASYM.m * ASYM.g / (4 * ASYM.k)))
    got = dynamics.extended_derivative(list(s), tuple(w), AF, rigid=False, drag=drag, wind=wind, motor_tau=0.0)
    _close(np.array(got[3:6]) * ASYM.m, drag * np.array(wind), atol=1e-12)


def test_rk4_step_converges_to_the_reference_flow():
    """RK4 of the model package against the reference's derivative integrated tightly (fixed w)."""
    from scipy.integrate import solve_ivp

    s0 = np.array([0.1, -0.2, 0.3, 0.5, -0.4, 0.2, 0.3, -0.2, 0.5, 0.8, -0.6, 0.4])
    w = np.array([640.0, 600.0, 610.0, 630.0])
    wrench = dynamics.mix(*w, AF.l, AF.k, AF.b)
    s = list(s0)
    h = 1e-3
    for _ in range(100):
        s = dynamics.rk4_step(s, *wrench, AF, h)
    sol = solve_ivp(lambda t, y: ind.plant_rhs(y, w, ASYM), (0, 0.1), s0, rtol=1e-12, atol=1e-13, method="DOP853")
    _close(s, sol.y[:, -1], rtol=0, atol=1e-10)


def test_shaft_power_and_hover_speed():
    af = get_preset("f450")
    assert dynamics.hover_rotor_speed(af) == pytest.approx(
        math.sqrt(ind.F450.m * ind.F450.g / (4 * ind.F450.k)), rel=RTOL
    )
    w = (600.0, -610.0, 620.0, 630.0)
    assert dynamics.shaft_power(*w, af.b) == pytest.approx(ind.F450.b * sum(abs(v) ** 3 for v in w), rel=RTOL)


# -- the controllers --------------------------------------------------------------------------


@pytest.mark.parametrize("feedforward", ["state", "reduced", "none"])
@pytest.mark.parametrize("thrust_angles", ["desired", "measured"])
def test_posture_law_equals_the_reference(feedforward, thrust_angles):
    mu = (1.5, 2.0, 3.0)
    c = ind.Controller(af=ASYM, mu=mu, thrust_angles=thrust_angles, feedforward=feedforward)
    g = gains.posture_gains(*mu)
    gt = (g.k1_x, g.k2_x, g.k1_y, g.k2_y, g.k1_z, g.k2_z)
    tr = trajectory.PaperTrajectory()
    for s, rng in _states(8, 40):
        t = float(rng.uniform(0, 60))
        s[:6] = s[:6] * 0.2  # keep r_z + g well above the guard
        out = posture.posture_law(
            *s[0:6], s[6], s[7], s[9], s[10], tr.evaluate(t), gt, AF.m, AF.g, feedforward, thrust_angles
        )
        p = c.posture(s, ind.trajectory(t))
        assert out[13] == 0.0, "a guard fired"
        _close(out[0], p["F"])
        _close(out[1:4], p["eta_d"])
        _close(out[4:7], p["eta_d1"], atol=1e-11)
        _close(out[7:10], p["eta_d2"], atol=1e-10)
        _close(out[10:13], p["r"])


def test_attitude_law_equals_the_reference():
    c = ind.Controller(af=ASYM, rho=0.3)
    ag = gains.attitude_gains(min(10.0 / c.k2), 0.3)
    for s, rng in _states(9):
        s[6:8] *= 0.3
        s[9:12] *= 0.3
        eta_d = rng.uniform(-0.3, 0.3, 3)
        d1, d2 = rng.uniform(-0.5, 0.5, 3), rng.uniform(-1, 1, 3)
        F = ASYM.m * ASYM.g * rng.uniform(0.8, 1.5)
        out = attitude.attitude_law(
            *s[6:12], *eta_d, *d1, *d2, F, ag.k1, ag.k2, AF.Jxx, AF.Jyy, AF.Jzz, AF.l, AF.k, AF.b
        )
        ref = c.attitude(s, F, eta_d, d1, d2)
        _close(out[4:7], ref["tau"])
        _close(out[:4], ref["w"])
        assert out[7] == float(np.sum(ref["w2"] < 0))


def test_attitude_law_saturates_negative_squares_and_counts_them():
    af = get_preset("f450")
    # a roll torque demand beyond what a small thrust allows: two rotors would need w^2 < 0
    out = attitude.attitude_law(
        0.5, 0, 0, 0, 0, 0, *[0.0] * 9, 0.5, 200.0, 6.92, af.Jxx, af.Jyy, af.Jzz, af.l, af.k, af.b
    )
    c = ind.Controller()
    object.__setattr__(c, "k_att", (200.0, 6.92))
    ref = c.attitude(np.r_[np.zeros(6), 0.5, 0, 0, 0, 0, 0], 0.5, np.zeros(3), np.zeros(3), np.zeros(3))
    assert out[7] == float(np.sum(ref["w2"] < 0)) == 1.0
    _close(out[:4], ref["w"])


def test_yaw_error_is_wrapped():
    assert attitude.wrap_angle(3 * math.pi / 2) == pytest.approx(-math.pi / 2)
    assert attitude.wrap_angle(-3 * math.pi / 2) == pytest.approx(math.pi / 2)
    assert attitude.wrap_angle(-math.pi) == pytest.approx(math.pi)
    assert attitude.wrap_angle(7 * math.pi) == pytest.approx(math.pi)
    assert attitude.wrap_angle(0.5) == 0.5
