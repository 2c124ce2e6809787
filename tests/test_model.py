"""The model package alone: gains against the paper, kinematics, mixer, laws, trajectory."""

from __future__ import annotations

import math

import numpy as np
import pytest
from quadmodel import attitude, dynamics, gains, posture, trajectory
from quadmodel.params import PRESETS, Airframe, get_preset

# docs/paper.md, section 1: exact values and the paper's printed (truncated) ones.
EXACT = {
    "k1": 0.70710678,
    "k2": 1.38355107,
    "t_ss": 7.22777801,
    "zeta": 0.82266439,
    "k2_att": 6.91775535,
    "k1_att": 1.85980582,
}
PRINTED = {"k1": 0.7071, "k2": 1.3836, "t_ss": 7.2278, "zeta": 0.8227, "k2_att": 6.9177, "k1_att": 1.8597}


def test_posture_gains_match_the_paper():
    g = gains.posture_gains(2.0, 2.0, 2.0)
    for axis in "xyz":
        values = {
            "k1": getattr(g, f"k1_{axis}"),
            "k2": getattr(g, f"k2_{axis}"),
            "t_ss": g.t_ss(axis),
            "zeta": g.zeta(axis),
        }
        for key, value in values.items():
            assert value == pytest.approx(EXACT[key], abs=1e-6), key
            assert value == pytest.approx(PRINTED[key], abs=2e-4), key


def test_attitude_gains_match_the_paper():
    g = gains.attitude_gains(gains.posture_gains(2, 2, 2).t_ss_min, 0.2, "paper")
    assert g.k2 == pytest.approx(EXACT["k2_att"], abs=1e-6)
    assert g.k1 == pytest.approx(EXACT["k1_att"], abs=1e-6)
    assert g.k2 == pytest.approx(PRINTED["k2_att"], abs=2e-4)
    assert g.k1 == pytest.approx(PRINTED["k1_att"], abs=2e-4)


@pytest.mark.parametrize("mu", [0.01, 0.5, 1.0, 2.0, 10.0, 1000.0])
def test_lqr_gains_have_the_closed_form(mu):
    g = gains.posture_gains(mu, 2.0 * mu, 3.0 * mu)
    for axis, m in zip("xyz", (mu, 2 * mu, 3 * mu)):
        assert getattr(g, f"k1_{axis}") == pytest.approx(1 / math.sqrt(m), rel=1e-9)
        assert getattr(g, f"k2_{axis}") == pytest.approx(math.sqrt((1 + 2 * math.sqrt(m)) / m), rel=1e-9)


def test_zeta_rule_gives_the_damping_ratio():
    g = gains.attitude_gains(7.0, 0.2, "zeta", zeta=0.707)
    assert g.k2 / (2 * math.sqrt(g.k1)) == pytest.approx(0.707, rel=1e-12)
    crit = gains.attitude_gains(7.0, 0.2, "zeta", zeta=1.0)
    assert crit.k1 == pytest.approx(crit.k2**2 / 4, rel=1e-12)


@pytest.mark.parametrize(
    "args, word",
    [
        ((0.0, 2.0, 2.0), "mu_x"),
        ((2.0, -1.0, 2.0), "mu_y"),
        ((2.0, 2.0, math.nan), "mu_z"),
        ((2.0, 2.0, math.inf), "mu_z"),
    ],
)
def test_bad_mu_is_rejected_with_its_name(args, word):
    with pytest.raises(ValueError, match=word):
        gains.posture_gains(*args)


@pytest.mark.parametrize("rho", [0.0, 1.0, -0.5, math.nan])
def test_bad_rho_is_rejected(rho):
    with pytest.raises(ValueError, match=r"rho .* \(0, 1\)"):
        gains.attitude_gains(7.0, rho)


def _rx(a):
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def _ry(a):
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def _rz(a):
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def test_rotation_is_the_printed_matrix_rx_ry_rz():
    rng = np.random.default_rng(1)
    for phi, theta, psi in rng.uniform(-1.5, 1.5, size=(20, 3)):
        R = np.array(dynamics.rotation(phi, theta, psi))
        np.testing.assert_allclose(R, _rx(phi) @ _ry(theta) @ _rz(psi), atol=1e-15)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)


def test_psi_does_not_enter_the_translational_accelerations():
    """(8): with the printed rotation the yaw angle vanishes from xi''."""
    rng = np.random.default_rng(2)
    for phi, theta in rng.uniform(-1.0, 1.0, size=(10, 2)):
        ref = np.array(dynamics.rotation(phi, theta, 0.0)) @ np.array([0, 0, 1.0])
        for psi in rng.uniform(-3, 3, size=5):
            col = np.array(dynamics.rotation(phi, theta, psi)) @ np.array([0, 0, 1.0])
            np.testing.assert_allclose(col, ref, atol=1e-15)
        a = dynamics.translational_acceleration(5.0, phi, theta, 0.5, 9.81)
        np.testing.assert_allclose(a, 5.0 / 0.5 * ref - np.array([0, 0, 9.81]), atol=1e-13)


def test_euler_rate_matrix_and_its_derivative():
    rng = np.random.default_rng(3)
    for phi, theta, dphi, dtheta in rng.uniform(-1, 1, size=(10, 4)):
        h = 1e-6
        W = lambda t: np.array(dynamics.euler_rate_matrix(phi + dphi * t, theta + dtheta * t))  # noqa: E731
        fd = (W(h) - W(-h)) / (2 * h)
        np.testing.assert_allclose(np.array(dynamics.euler_rate_matrix_dot(phi, theta, dphi, dtheta)), fd, atol=1e-8)
        assert np.linalg.det(W(0)) == pytest.approx(math.cos(theta), abs=1e-14)


def test_angular_acceleration_inverts_the_attitude_law():
    """(6) driven by (7) gives eta'' = tau~ exactly: the attitude law linearizes the plant."""
    af = get_preset("f450")
    rng = np.random.default_rng(4)
    for _ in range(20):
        eta = rng.uniform(-0.6, 0.6, 3)
        rates = rng.uniform(-2, 2, 3)
        sp = rng.uniform(-0.5, 0.5, 9)
        F = 5.0
        out = attitude.attitude_law(*eta, *rates, *sp, F, 1.3, 4.1, af.Jxx, af.Jyy, af.Jzz, af.l, af.k, af.b)
        tau = out[4:7]
        acc = dynamics.angular_acceleration(*tau, eta[0], eta[1], *rates, af.Jxx, af.Jyy, af.Jzz)
        err = eta - sp[0:3]
        err[2] = attitude.wrap_angle(err[2])
        expected = sp[6:9] - 4.1 * (rates - sp[3:6]) - 1.3 * err
        np.testing.assert_allclose(acc, expected, atol=1e-9)


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_mixer_and_its_inverse_round_trip(name):
    af = PRESETS[name]
    M = np.array(dynamics.mixer_matrix(af.l, af.k, af.b))
    assert M[2].tolist() == [0.0, 0.0, -af.l, af.l]  # erratum 3: the third row corrected
    rng = np.random.default_rng(5)
    for w in rng.uniform(0.5, 1.0, size=(10, 4)) * af.hover_speed:
        wrench = dynamics.mix(*w, af.l, af.k, af.b)
        np.testing.assert_allclose(wrench, M @ (af.k * w**2), rtol=1e-12, atol=1e-15)
        w2 = dynamics.unmix_squared(*wrench, af.l, af.k, af.b)
        np.testing.assert_allclose(np.sqrt(w2), w, rtol=1e-10)
        np.testing.assert_allclose(np.array(w2), np.linalg.solve(M, np.array(wrench)) / af.k, rtol=1e-9)


def test_hover_speed_is_mg_over_4k():
    af = get_preset("f450")
    assert af.hover_speed == pytest.approx(620.6108, abs=1e-3)  # docs/paper.md, section 6
    F, tp, tt, ty = dynamics.mix(*(4 * [af.hover_speed]), af.l, af.k, af.b)
    assert F == pytest.approx(af.m * af.g, rel=1e-14)
    assert (tp, tt, ty) == (0.0, 0.0, 0.0)


def test_presets_are_validated_records():
    with pytest.raises(ValueError, match="m = -1"):
        Airframe(name="x", source="test", m=-1.0, Jxx=1, Jyy=1, Jzz=1, l=1, k=1, b=1)
    with pytest.raises(ValueError, match="unknown|not a known"):
        get_preset("f451")
    af = get_preset("f450")
    with pytest.raises(AttributeError):
        af.m = 2.0  # frozen


def test_trajectory_derivatives_match_finite_differences():
    tr = trajectory.PaperTrajectory()
    for t in (0.5, 3.0, 12.7, 29.0, 31.0, 45.2):
        h = 1e-4
        v0, vp, vm = (np.array(tr.evaluate(s)) for s in (t, t + h, t - h))
        for axis in range(3):
            for order in range(4):
                i = 5 * axis + order
                fd = (vp[i] - vm[i]) / (2 * h)
                assert fd == pytest.approx(v0[i + 1], abs=1e-6), (t, axis, order)
        fd = (vp[15] - vm[15]) / (2 * h)
        assert fd == pytest.approx(v0[16], abs=1e-9)


def test_trajectory_is_the_papers():
    tr = trajectory.PaperTrajectory()
    v = tr.evaluate(0.0)
    assert v[0] == 0.0 and v[5] == 0.0 and v[10] == 0.0  # xi_d(0) = xi(0) = 0
    v = tr.evaluate(7.0)
    assert v[0] == pytest.approx(-2 + 2 * math.cos(2 * math.pi * 7 / 20), abs=1e-15)
    assert v[5] == pytest.approx(2 * math.sin(2 * math.pi * 7 / 20), abs=1e-15)
    assert v[10] == pytest.approx(3 * 49 / 900 - 2 * 343 / 27000, abs=1e-15)
    below, above = tr.evaluate(30.0 - 1e-9), tr.evaluate(30.0)
    assert below[10] == pytest.approx(above[10], abs=1e-9) and below[11] == pytest.approx(0.0, abs=1e-9)
    assert below[12] == pytest.approx(-1 / 150, abs=1e-9) and above[12] == 0.0  # the acceleration jump


def _hover_inputs():
    ref = trajectory.PaperTrajectory(radius=0.0, center_x=0.0, climb_height=0.0).evaluate(0.0)
    return ref, gains.posture_gains(2, 2, 2)


@pytest.mark.parametrize("mode", posture.FEEDFORWARD_MODES)
def test_posture_law_at_hover_commands_weight_and_level(mode):
    ref, g = _hover_inputs()
    gt = (g.k1_x, g.k2_x, g.k1_y, g.k2_y, g.k1_z, g.k2_z)
    out = dict(zip(posture.OUTPUT_NAMES, posture.posture_law(*([0.0] * 10), ref, gt, 0.468, 9.81, mode)))
    assert out["F"] == pytest.approx(0.468 * 9.81, rel=1e-15)
    for n in ("phi_d", "theta_d", "phi_d1", "theta_d1", "phi_d2", "theta_d2"):
        assert out[n] == 0.0
    assert out["guard"] == 0.0


def test_state_feedforward_derivatives_are_the_time_derivatives_of_the_setpoint():
    """Along a motion that obeys (8), phi_d' and phi_d'' of 'state' mode equal the derivatives of phi_d."""
    g = gains.posture_gains(2, 2, 2)
    gt = (g.k1_x, g.k2_x, g.k1_y, g.k2_y, g.k1_z, g.k2_z)
    tr = trajectory.PaperTrajectory()
    af = get_preset("f450")
    # a smooth attitude history; the translational state is integrated exactly enough by RK4 at 1e-4
    ang = lambda t: (0.02 * math.sin(1.3 * t), -0.015 * math.cos(0.7 * t))  # noqa: E731
    dang = lambda t: (0.026 * math.cos(1.3 * t), 0.0105 * math.sin(0.7 * t))  # noqa: E731

    def law(t, s):
        phi, theta = ang(t)
        return posture.posture_law(*s, phi, theta, *dang(t), tr.evaluate(t), gt, af.m, af.g, "state")

    def deriv(t, s):
        out = law(t, s)
        phi, theta = ang(t)
        a = dynamics.translational_acceleration(out[0], phi, theta, af.m, af.g)
        return np.array([s[3], s[4], s[5], *a])

    h, t = 1e-4, 5.0
    s = np.array([0.1, -0.2, 0.05, 0.3, 0.1, 0.0])
    hist = []
    for _ in range(5):
        hist.append((t, law(t, s)))
        k1 = deriv(t, s)
        k2 = deriv(t + h / 2, s + h / 2 * k1)
        k3 = deriv(t + h / 2, s + h / 2 * k2)
        k4 = deriv(t + h, s + h * k3)
        s = s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += h
    (_, o0), (_, o1), (_, o2), (_, o3), (_, o4) = hist
    for i_ang, i_d1, i_d2 in ((1, 4, 7), (2, 5, 8)):
        d1 = (o3[i_ang] - o1[i_ang]) / (2 * h)
        d2 = (o3[i_ang] - 2 * o2[i_ang] + o1[i_ang]) / h**2
        assert o2[i_d1] == pytest.approx(d1, abs=1e-7)
        assert o2[i_d2] == pytest.approx(d2, abs=1e-4)


def test_singularity_guard_saturates_instead_of_flipping():
    ref, g = _hover_inputs()
    gt = (g.k1_x, g.k2_x, g.k1_y, g.k2_y, g.k1_z, g.k2_z)
    # far above the reference and climbing fast: r_z + g < 0
    out = dict(zip(posture.OUTPUT_NAMES, posture.posture_law(0, 0, 30.0, 0, 0, 5.0, 0, 0, 0, 0, ref, gt, 0.468, 9.81)))
    assert out["guard"] == 1.0
    assert out["F"] == pytest.approx(0.468 * posture.W_MIN)
    assert all(math.isfinite(v) for v in out.values())


def test_wrap_angle():
    assert attitude.wrap_angle(0.3) == 0.3
    assert attitude.wrap_angle(2 * math.pi + 0.1) == pytest.approx(0.1)
    assert attitude.wrap_angle(-math.pi) == math.pi
    assert attitude.wrap_angle(3 * math.pi) == pytest.approx(math.pi)


@pytest.mark.parametrize("mu", np.logspace(-4, 4, 17).tolist())
def test_closed_form_gains_equal_control_lqr(mu):
    """The FMUs' closed form against the design tool, python-control's Riccati solution, per axis."""
    mus = (mu, 3.0 * mu, 0.5 * mu)
    exact = gains.posture_gains(*mus).as_dict()
    lqr = gains.posture_gains_lqr(*mus).as_dict()
    for name, value in exact.items():
        assert value == pytest.approx(lqr[name], rel=1e-12, abs=0.0), name


@pytest.mark.parametrize("mu", [gains.MU_MIN, 3e-6, 3e5, gains.MU_MAX])
def test_closed_form_is_exact_where_the_riccati_solver_loses_digits(mu):
    """At the ends of the domain control.lqr drifts to about 5e-11; the closed form still solves the
    per-axis Riccati equations (P = mu [[k1 k2, k1], [k1, k2]]) to rounding."""
    g = gains.posture_gains(mu, mu, mu)
    lqr = gains.posture_gains_lqr(mu, mu, mu)
    assert g.k1_x == pytest.approx(lqr.k1_x, rel=1e-10) and g.k2_x == pytest.approx(lqr.k2_x, rel=1e-10)
    p12, p22, p11 = mu * g.k1_x, mu * g.k2_x, mu * g.k1_x * g.k2_x
    assert 1.0 - p12 * p12 / mu == pytest.approx(0.0, abs=1e-15)
    assert (p11 - p12 * p22 / mu) / p11 == pytest.approx(0.0, abs=1e-15)
    assert (2.0 * p12 + 1.0 - p22 * p22 / mu) / (2.0 * p12 + 1.0) == pytest.approx(0.0, abs=1e-15)


def test_the_written_out_rk4_step_is_the_plain_one_bit_for_bit():
    """rk4_step, the plant's inner loop written out for 12 states, against its plain form
    (rk4_step_reference: stages as lists, the derivative of (5)-(6) called four times): equal
    to the last bit over random states, wrenches, step sizes and airframes, every component."""
    import random

    from quadmodel.params import get_preset

    rng = random.Random(27)
    frames = [get_preset(name) for name in ("f450", "os4")]
    for _ in range(20000):
        s = [rng.uniform(-5.0, 5.0) for _ in range(12)]
        s[7] = rng.uniform(-1.5, 1.5)  # theta away from the singularity at pi/2
        wrench = (rng.uniform(0.0, 40.0), rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-1, 1))
        h = rng.choice([1e-4, 1e-3, 5e-3, 0.1])
        af = rng.choice(frames)
        assert dynamics.rk4_step(s, *wrench, af, h) == dynamics.rk4_step_reference(s, *wrench, af, h)
    longer = [0.1] * 16  # a state with more than the 12 rigid-body elements takes the plain form
    assert dynamics.rk4_step(longer, 10.0, 0.0, 0.0, 0.0, frames[0], 1e-3) == dynamics.rk4_step_reference(
        longer, 10.0, 0.0, 0.0, 0.0, frames[0], 1e-3
    )
