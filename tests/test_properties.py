"""Property-based tests (hypothesis): the model package over its domain, and scenario parsing."""

from __future__ import annotations

import math
import string

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from quadmodel import attitude, dynamics, gains, posture
from quadmodel.params import PRESETS

from cosim.scenario.load import ScenarioError, from_dict, load_scenario, parse_set

angles = st.floats(-1.4, 1.4)
rates = st.floats(-5.0, 5.0)
presets = st.sampled_from(sorted(PRESETS))
log_mu = st.floats(-6.0, 6.0)


@given(presets, st.lists(st.floats(0.0, 1.0), min_size=4, max_size=4))
def test_mixer_inverse_round_trips(name, fractions):
    af = PRESETS[name]
    w = [f * af.w_max for f in fractions]
    wrench = dynamics.mix(*w, af.l, af.k, af.b)
    w2 = dynamics.unmix_squared(*wrench, af.l, af.k, af.b)
    scale = af.w_max**2
    for a, b in zip(w2, w):
        assert a == pytest.approx(b * b, abs=1e-9 * scale)


@given(angles, angles, st.floats(-math.pi, math.pi))
def test_rotation_is_orthonormal_and_psi_free_in_the_thrust_axis(phi, theta, psi):
    R = np.array(dynamics.rotation(phi, theta, psi))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-13)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-13)
    np.testing.assert_allclose(R[:, 2], np.array(dynamics.rotation(phi, theta, 0.0))[:, 2], atol=1e-15)


@given(angles, angles, st.floats(-math.pi, math.pi), rates, rates, rates)
def test_body_rates_invert(phi, theta, psi, dphi, dtheta, dpsi):
    W = np.array(dynamics.body_rate_matrix(phi, theta, psi))
    assert np.linalg.det(W) == pytest.approx(math.cos(theta), abs=1e-12)
    Wn = np.array(dynamics.euler_rate_matrix(phi, theta))
    assert np.linalg.det(Wn) == pytest.approx(math.cos(theta), abs=1e-12)


@settings(max_examples=40, deadline=None)
@given(log_mu, log_mu, log_mu)
def test_lqr_gains_have_the_closed_form_over_the_domain(a, b, c):
    mus = [10.0**a, 10.0**b, 10.0**c]
    g = gains.posture_gains(*mus)
    for axis, mu in zip("xyz", mus):
        assert getattr(g, f"k1_{axis}") == pytest.approx(1 / math.sqrt(mu), rel=1e-7)
        assert getattr(g, f"k2_{axis}") == pytest.approx(math.sqrt((1 + 2 * math.sqrt(mu)) / mu), rel=1e-7)
        assert g.zeta(axis) > 1 / math.sqrt(2) - 1e-9  # LQR on a double integrator: zeta >= 0.707


@given(st.floats(0.1, 100.0), st.floats(0.01, 0.99), st.floats(0.1, 3.0))
def test_attitude_gain_rules(t_ss, rho, zeta):
    p = gains.attitude_gains(t_ss, rho, "paper")
    assert p.k2 == pytest.approx(10 / (rho * t_ss), rel=1e-12)
    assert p.k1 == pytest.approx(math.sqrt(p.k2 / 2), rel=1e-12)
    z = gains.attitude_gains(t_ss, rho, "zeta", zeta)
    assert z.k2 / (2 * math.sqrt(z.k1)) == pytest.approx(zeta, rel=1e-12)


@given(st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5)))
def test_gain_domain_is_enforced(value):
    valid = isinstance(value, (int, float)) and math.isfinite(value) and gains.MU_MIN <= value <= gains.MU_MAX
    if valid:
        gains.posture_gains(value, 1.0, 1.0)
    else:
        with pytest.raises(ValueError, match="mu_x"):
            gains.posture_gains(value, 1.0, 1.0)


@given(
    st.lists(st.floats(-3.0, 3.0), min_size=10, max_size=10), st.lists(st.floats(-2.0, 2.0), min_size=18, max_size=18)
)
def test_posture_law_outputs_are_always_finite(state, ref):
    g = gains.posture_gains(2, 2, 2)
    gt = (g.k1_x, g.k2_x, g.k1_y, g.k2_y, g.k1_z, g.k2_z)
    for mode in posture.FEEDFORWARD_MODES:
        for angles_mode in posture.THRUST_ANGLE_MODES:
            out = posture.posture_law(*state, ref, gt, 0.468, 9.81, mode, angles_mode)
            assert all(math.isfinite(v) for v in out)
            assert out[0] > 0  # thrust points up: the guards bound it
            assert abs(out[1]) < math.pi / 2 and abs(out[2]) < math.pi / 2


@given(
    st.lists(st.floats(-1.0, 1.0), min_size=6, max_size=6),
    st.lists(st.floats(-3.0, 3.0), min_size=9, max_size=9),
    st.floats(0.0, 20.0),
)
def test_attitude_law_rotor_speeds_are_real(meas, sp, F):
    af = PRESETS["f450"]
    out = attitude.attitude_law(*meas, *sp, F, 1.86, 6.92, af.Jxx, af.Jyy, af.Jzz, af.l, af.k, af.b)
    assert all(v >= 0 and math.isfinite(v) for v in out[:4])


# -- scenario parsing -----------------------------------------------------------------------

scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**6), 10**6),
    st.floats(allow_nan=True),
    st.text(max_size=20),
    st.lists(st.integers(), max_size=3),
)
keys = st.one_of(
    st.sampled_from(
        ["name", "description", "system", "stop_time", "coupling", "step_sizes", "parameters", "posture.mu_x", "colour"]
    ),
    st.text(string.ascii_letters + "._", max_size=12),
)
tables = st.recursive(scalars, lambda children: st.dictionaries(keys, children, max_size=5), max_leaves=12)


@pytest.mark.slow
@settings(max_examples=300, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(keys, tables, max_size=8))
def test_any_parsed_table_gives_a_scenario_or_a_scenario_error(data):
    data = {k: v for k, v in data.items() if v is not None}
    try:
        s = from_dict(data, source="random.toml")
    except ScenarioError as e:
        assert e.problems and all(isinstance(p, str) and p for p in e.problems)
    else:
        assert isinstance(s.parameters, dict)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_random_files_never_crash_the_parser(tmp_path_factory, content):
    path = tmp_path_factory.mktemp("random") / "s.toml"
    path.write_bytes(content)
    try:
        load_scenario(path)
    except ScenarioError as e:
        assert e.problems


@given(st.lists(st.text(max_size=30), max_size=5))
def test_set_parsing_raises_only_scenario_errors(items):
    try:
        out = parse_set(items)
    except ScenarioError as e:
        assert e.problems
    else:
        for inst, values in out.items():
            assert inst and all(values)
