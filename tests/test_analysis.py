"""``cosim check``: the eigenvalue table of docs/paper.md, section 4, and the co-simulation agreeing with it."""

from __future__ import annotations

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from cosim.analysis.stability import Design, check
from cosim.core.fmi import FmuError
from cosim.core.master import NonFiniteError
from cosim.run.runner import run_scenario
from cosim.scenario.load import load_scenario, with_overrides

from .helpers import SampleCollector
from .test_cli import cosim

OUTER = [complex(-0.6918, 0.4781), complex(-0.6918, -0.4781)]


def _has(eigs, value, tol=1e-2):
    return any(abs(e - value) < tol for e in eigs)


@pytest.mark.parametrize(
    "feedforward, rule, zeta, expected, stable",
    [
        ("state", "paper", 1.0, [-6.64, -0.28] + OUTER, True),
        ("reduced", "paper", 1.0, [0.996, -6.53] + OUTER, False),
        ("none", "paper", 1.0, [complex(0.107, 0.661), complex(0.107, -0.661)], False),
        ("state", "zeta", 1.0, [-3.4588] + OUTER, True),
        ("reduced", "zeta", 1.0, [-4.78, -0.75] + OUTER, True),
        ("none", "zeta", 1.0, OUTER, True),
        ("state", "zeta", 0.707, OUTER, True),
        ("reduced", "zeta", 0.707, OUTER, True),
        ("none", "zeta", 0.707, OUTER, True),
    ],
)
def test_eigenvalue_table_of_docs_paper(feedforward, rule, zeta, expected, stable):
    st = check(Design(feedforward=feedforward, gain_rule=rule, zeta=zeta))
    for value in expected:
        assert _has(st.eigenvalues, value), (value, st.eigenvalues)
    assert st.stable is stable
    assert st.sampled_stable is stable  # at the default rates the sampled loop agrees


def test_slowest_modes_and_ratio_of_the_paper_design():
    st = check(Design())
    assert st.slowest("inner").real == pytest.approx(-0.2802, abs=1e-3)
    assert st.slowest("outer").real == pytest.approx(-0.6918, abs=1e-3)
    assert st.ratio == pytest.approx(0.2802 / 0.6918, abs=1e-3)
    assert any("slower than the slowest outer" in n for n in st.notes())
    assert check(Design(gain_rule="zeta", zeta=1.0)).ratio == pytest.approx(5.0, rel=1e-3)


def test_sampled_radius_matches_the_continuous_rate_when_rates_are_fast():
    st = check(Design(feedforward="reduced"))
    assert math.log(st.spectral_radius) / st.period == pytest.approx(0.996, rel=1e-2)


def _hover(sets, stop, fmu_dir, instances=("posture",)):
    scenario = with_overrides(
        load_scenario("paper"),
        sets=["trajectory.kind=hover", "trajectory.climb_height=0", "plant.psi0=0", "plant.x0=0.001", *sets],
        stop_time=stop,
    )
    c = SampleCollector(list(instances))
    run_scenario(scenario, record=False, fmu_dir=fmu_dir, extra_observers=[c])
    return c


def test_unstable_design_grows_at_the_rate_the_check_gives(fmu_dir):
    """Paper gains with reduced feedforward: the co-simulated error grows like exp(0.996 t)."""
    st = check(Design(feedforward="reduced"))
    rate = math.log(st.spectral_radius) / st.period
    c = _hover(["posture.feedforward=reduced"], 8.0, fmu_dir)
    t, x = c.series("posture", "x")
    _, xd = c.series("posture", "x_d")
    e = np.abs(x - xd)
    window = (t > 3.0) & (t < 7.5)
    slope = np.polyfit(t[window], np.log(e[window]), 1)[0]
    assert slope == pytest.approx(rate, rel=0.03)
    assert e[-1] > 100 * e[0]


def test_stable_design_decays_at_the_rate_the_check_gives(fmu_dir):
    """Paper gains with state feedforward: the slowest mode (-0.28 rad/s) governs the decay."""
    c = _hover([], 30.0, fmu_dir)
    t, x = c.series("posture", "x")
    e = np.abs(x)
    window = (t > 15.0) & (t < 30.0)
    slope = np.polyfit(t[window], np.log(e[window]), 1)[0]
    assert slope == pytest.approx(-0.2802, rel=0.03)


def _critical_rho(**kw):
    lo, hi = 0.005, 0.008  # unstable at lo, stable at hi (10 ms inner step)
    assert not check(Design(rho=lo, **kw)).sampled_stable and check(Design(rho=hi, **kw)).sampled_stable
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        if check(Design(rho=mid, **kw)).sampled_stable:
            hi = mid
        else:
            lo = mid
    return hi


def test_sampled_instability_boundary_is_where_the_cosimulation_diverges(fmu_dir):
    """A fast inner design at a slow inner rate: continuous-stable, sampled-unstable below rho*.

    The co-simulation starts at hover with a small roll rate (the linear regime the check
    describes) and either settles or diverges on the side of rho* that the check says.
    """
    kw = dict(gain_rule="zeta", zeta=1.0, inner_step=0.01)
    rho_c = _critical_rho(**kw)
    assert check(Design(rho=0.97 * rho_c, **kw)).stable  # the continuous loop does not see it
    sets = [
        "trajectory.kind=hover",
        "trajectory.climb_height=0",
        "plant.psi0=0",
        "plant.phi_dot0=0.001",
        "attitude.gain_rule=zeta",
        "attitude.zeta=1.0",
    ]

    def fly(rho):
        scenario = with_overrides(load_scenario("paper"), sets=[*sets, f"attitude.rho={rho!r}"], stop_time=3.0)
        scenario = replace(scenario, step_sizes={**scenario.step_sizes, "attitude": 0.01})
        c = SampleCollector(["plant"])
        try:
            run_scenario(scenario, record=False, fmu_dir=fmu_dir, extra_observers=[c])
        except (NonFiniteError, FmuError):
            return math.inf
        return float(np.max(np.abs(c.series("plant", "phi_dot")[1][-100:])))

    assert fly(1.03 * rho_c) < 1e-4  # stable: the roll rate dies out
    assert fly(0.97 * rho_c) > 0.1  # unstable: 100 times the initial rate and growing (or non-finite)


def test_check_cli_json_contract(fmu_dir):
    r = cosim("check", "paper", "--set", "posture.feedforward=reduced", "--json", fmu_dir=fmu_dir)
    assert r.returncode == 4, r.stderr  # unstable: the check's own exit code
    d = json.loads(r.stdout)
    assert d["stable"] is False and d["sampled_stable"] is False
    assert all(len(p) == 2 for p in d["eigenvalues"])
    assert _has([complex(*p) for p in d["eigenvalues"]], 0.996)
    assert d["spectral_radius"] > 1


def test_run_warns_before_flying_an_unstable_design(tmp_path, fmu_dir):
    r = cosim(
        "run",
        "paper",
        "--set",
        "posture.feedforward=reduced",
        "--stop-time",
        "1",
        "--no-log",
        "--json",
        fmu_dir=fmu_dir,
    )
    assert r.returncode == 0, r.stderr
    assert "warning: the continuous closed loop is UNSTABLE" in r.stderr
    assert json.loads(r.stdout)["stability"]["stable"] is False
    ok = cosim("run", "paper", "--stop-time", "0.5", "--no-log", fmu_dir=fmu_dir)
    assert "warning" not in ok.stderr
