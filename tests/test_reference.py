"""The co-simulated paper scenario against the independent continuous-time loop (docs/paper.md, sections 4 and 5).

Bounds are about 1.3 times the measured values, each measured by ``python -m tests.measure``
(the values of its JSON report are quoted next to each bound). The Jacobi run (one step of delay
per connection) must break them: a bound that a whole step of extra delay does not break would
not catch a timing bug.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cosim.run.runner import run_scenario
from cosim.scenario.load import load_scenario, with_overrides

from .helpers import SampleCollector
from .independent import trajectory
from .measure import against_reference, paper_cosimulation, reference_facts
from .reference import closed_loop_solution

pytestmark = pytest.mark.slow

# python -m tests.measure, "gauss-seidel": max_deviation_m 3.15e-3, final_position_error_m 3.29e-4,
# max_abs_phi_minus_reference_rad 8.2e-5, energy_minus_reference_J 1.03e-3
BOUNDS = {
    "max_deviation_m": 4.1e-3,
    "final_position_error_m": 4.3e-4,
    "max_abs_phi_minus_reference_rad": 1.1e-4,
    "energy_minus_reference_J": 1.35e-3,
}
# "extrapolate" (attitude.extrapolate = true): max_deviation_m 6.85e-4, final_position_error_m 1.47e-5
BOUNDS_EXTRAPOLATED = {"max_deviation_m": 9.0e-4, "final_position_error_m": 1.9e-5}


def _violations(measured: dict, bounds: dict) -> list[str]:
    return [f"{k} = {measured[k]:.3g} > {b:.3g}" for k, b in bounds.items() if abs(measured[k]) > b]


@pytest.fixture(scope="module")
def model_reference():
    return closed_loop_solution(60.0)


def test_independent_loop_reproduces_docs_paper_section_4(independent_loop):
    """docs/paper.md, section 4: state feedforward, paper gains: about 1e-2 m at 20 s, 2e-7 m at 60 s, tilt about 0.025 rad.

    python -m tests.measure, "continuous": 9.23e-3 m, 1.73e-7 m, max |phi| 0.02514, max |theta| 0.02226,
    max tilt 0.0325 rad (the README's continuous loop: 0.0251, 0.0223, 0.032), energy 6542.0 J.
    """
    f = reference_facts(independent_loop)
    assert 7e-3 < f["position_error_at_20s_m"] < 1.2e-2
    assert f["position_error_at_60s_m"] < 2.3e-7
    assert f["max_abs_phi_rad"] == pytest.approx(0.0251, abs=5e-5)
    assert f["max_abs_theta_rad"] == pytest.approx(0.0223, abs=5e-5)
    assert f["max_tilt_rad"] == pytest.approx(0.032, abs=5e-4)
    # the energy is that of holding the weight for 60 s plus a little (README: 6542 J, 109 W)
    w_hover = np.sqrt(0.468 * 9.81 / (4 * 2.98e-6))
    hover = 4 * 1.14e-7 * w_hover**3 * 60.0
    assert hover < f["energy_J"] < 1.001 * hover
    assert round(f["energy_J"]) == 6542


def test_independent_loop_converges_exponentially(independent_loop):
    """Qualitative facts of the paper's figures: the error decays, the altitude ends at 1 m, psi goes to 0."""
    t = np.arange(0.0, 60.01, 5.0)
    y = independent_loop(t)
    err = [np.linalg.norm(y[:3, i] - trajectory(float(ti))[:, 0]) for i, ti in enumerate(t)]
    assert all(b < a for a, b in zip(err[3:], err[4:]))  # monotonic once the transient is over
    assert y[2, -1] == pytest.approx(1.0, abs=1e-6)
    assert abs(y[8, -1]) < 1e-6 and y[8, 0] == pytest.approx(np.pi / 4)


def test_model_packages_continuous_loop_equals_the_independent_one(model_reference, independent_loop):
    """The model package's laws integrated continuously against the independent ones: measured 3.0e-11 m."""
    t = np.linspace(0.0, 60.0, 6001)
    a, b = model_reference(t), independent_loop(t)
    assert np.abs(a[:3] - b[:3]).max() < 4e-11
    assert np.abs(a[6:9] - b[6:9]).max() < 1e-9


def test_cosimulation_is_within_the_bounds(paper_run, independent_loop):
    summary, _, collector = paper_run
    measured = against_reference(summary, collector, independent_loop)
    assert collector.series("plant", "x")[0][-1] == pytest.approx(60.0)
    assert not _violations(measured, BOUNDS), measured
    # README table: 9.0e-3 m at 20 s (measured 8.98e-3), max |phi| 0.0252, |theta| 0.0223, tilt 0.033
    assert measured["position_error_at_20s_m"] == pytest.approx(9.0e-3, abs=5e-5)
    assert measured["max_abs_phi_rad"] == pytest.approx(0.0252, abs=5e-5)
    assert measured["max_abs_theta_rad"] == pytest.approx(0.0223, abs=5e-5)
    assert measured["max_tilt_rad"] == pytest.approx(0.033, abs=5e-4)


def test_jacobi_coupling_breaks_the_bounds(fmu_dir, independent_loop):
    """One step of delay per connection: measured 10.8 mm, 1.16e-3 m, 2.9e-4 rad, 3.6e-3 J: each bound fails."""
    measured = against_reference(*paper_cosimulation(fmu_dir, coupling="jacobi"), independent_loop)
    broken = _violations(measured, BOUNDS)
    assert len(broken) == len(BOUNDS), measured
    assert measured["max_deviation_m"] > 2 * BOUNDS["max_deviation_m"]


def test_setpoint_extrapolation_cuts_the_deviation(fmu_dir, independent_loop):
    """README: 3.2 mm -> 0.7 mm with attitude.extrapolate (measured 3.15 mm -> 0.685 mm)."""
    measured = against_reference(*paper_cosimulation(fmu_dir, sets=["attitude.extrapolate=true"]), independent_loop)
    assert not _violations(measured, BOUNDS_EXTRAPOLATED), measured
    assert measured["max_deviation_m"] == pytest.approx(0.7e-3, abs=0.05e-3)
    assert measured["max_deviation_m"] < BOUNDS["max_deviation_m"] / 4


def test_deviation_shrinks_as_the_rates_rise(fmu_dir, independent_loop):
    """README: the 3.3e-4 m of the co-simulation is the hold of the outer loop and halves when all rates double."""
    devs, finals = [], []
    for factor in (1, 2):
        scenario = with_overrides(load_scenario("paper"), sets=["plant.substeps=1"], stop_time=20.0)
        scenario = replace(scenario, step_sizes={k: v / factor for k, v in scenario.step_sizes.items()})
        collector = SampleCollector(["plant"])
        s = run_scenario(scenario, record=False, fmu_dir=fmu_dir, extra_observers=[collector]).summary
        devs.append(against_reference(s, collector, independent_loop)["max_deviation_m"])
        finals.append(s["metrics"]["final_position_error_m"])
    assert devs[1] == pytest.approx(devs[0] / 2, rel=0.15), devs
