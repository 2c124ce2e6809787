"""The README's claims, row by row: each table row and each "measured" sentence that a run can check.

Each claim is compared at the precision the README prints it (half a unit of its last digit).
Sixty-second runs of the paper scenario: the ``slow`` set (README, Tests), which CI runs.
Wall-clock claims (the bench and sweep timings) are reported by their commands, never asserted.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from cosim.run.runner import run_scenario
from cosim.scenario.load import load_scenario, with_overrides

pytestmark = pytest.mark.slow

README = (Path(__file__).resolve().parent.parent / "README.md").read_text()


def _agrees(measured: float, printed: str) -> bool:
    """measured rounds to the printed value (half a unit of its last digit, and a hair more)."""
    decimals = len(printed.split(".")[1]) if "." in printed else 0
    return abs(measured - float(printed)) <= 0.5 * 10.0**-decimals * (1 + 1e-9)


def _metrics(fmu_dir, sets, scenario="paper", stop_time=None):
    sc = with_overrides(load_scenario(scenario), sets=sets, stop_time=stop_time)
    return run_scenario(sc, record=False, fmu_dir=fmu_dir).summary["metrics"]


# The effects table's rows, paper-realistic included, are run from the README's own commands:
# tests/test_readme.py::test_table_rows_reproduce_from_their_commands.


def test_realistic_run_without_feedforward_ends_072_m_off(fmu_dir):
    """README: with feedforward=none and critically damped inner gains the realistic run ends 0.72 m off."""
    sets = ["posture.feedforward=none", "attitude.gain_rule=zeta", "attitude.zeta=1.0"]
    m = _metrics(fmu_dir, sets, scenario="paper-realistic")
    assert _agrees(m["final_position_error_m"], "0.72"), m["final_position_error_m"]


def test_figure_of_merit_of_the_presets(paper_run, fmu_dir):
    """README: the f450's figure of merit is 0.13, the crazyflie's 0.07 (flown, not computed)."""
    assert _agrees(paper_run[0]["metrics"]["figure_of_merit"], "0.13")
    m = _metrics(fmu_dir, ["plant.preset=crazyflie"])
    assert _agrees(m["figure_of_merit"], "0.07"), m["figure_of_merit"]


@pytest.mark.parametrize("preset", ["os4", "crazyflie"])
def test_every_preset_flies_the_paper_like_the_f450(paper_run, fmu_dir, preset):
    """docs/paper.md, section 6: with an exact model the tracking does not depend on m, J, l, k, b."""
    m = _metrics(fmu_dir, [f"plant.preset={preset}"])
    f450 = paper_run[0]["metrics"]
    # measured (this test, os4 and crazyflie): differences from the f450 below 1e-9 m
    assert m["final_position_error_m"] == pytest.approx(f450["final_position_error_m"], abs=1e-8)
    assert m["rms_position_error_m"] == pytest.approx(f450["rms_position_error_m"], abs=1e-8)
    assert m["saturated_steps"] == 0
    # energy scales with the airframe: 4 b w_hover^3 per second near hover
    from quadmodel.params import get_preset

    af = get_preset(preset)
    hover_power = 4 * af.b * af.hover_speed**3
    assert hover_power * 60 < m["energy_J"] < 1.01 * hover_power * 60


def test_tilt_compensated_thrust_converges_too(paper_run, fmu_dir):
    """docs/paper.md, 3.4: thrust at the measured angles converges as well; transients differ by centimetres."""
    m = _metrics(fmu_dir, ["posture.thrust_angles=measured"])
    f450 = paper_run[0]["metrics"]
    assert m["final_position_error_m"] < 4.3e-4  # the default run's bound (test_reference)
    diff = abs(m["position_error_at_20s_m"] - f450["position_error_at_20s_m"])
    assert diff < 0.05
    assert m["rms_position_error_m"] != f450["rms_position_error_m"]  # a different law, not the same run


def test_sweep_example_end_points(fmu_dir):
    """README (sweeps), at rho = 0.2: RMS error from 0.221 m (mu = 1) to 0.464 m (mu = 50), energy from
    6542.03 J to 6541.83 J."""
    lo = _metrics(fmu_dir, [f"posture.mu_{a}=1.0" for a in "xyz"])
    hi = _metrics(fmu_dir, [f"posture.mu_{a}=50.0" for a in "xyz"])
    assert _agrees(lo["rms_position_error_m"], "0.221") and _agrees(hi["rms_position_error_m"], "0.464")
    assert _agrees(lo["energy_J"], "6542.03") and _agrees(hi["energy_J"], "6541.83")
    assert "from 0.221 m (mu = 1) to 0.464 m (mu = 50)" in " ".join(README.split())


def test_log_rate_and_size_per_simulated_second(paper_run):
    """README (speed): 3405 messages and 422 kB of MCAP per simulated second, full logging, the
    chunks at zstd level 1 (measured 421.8; 460 at zstandard's default level 3)."""
    summary, log, _ = paper_run
    assert math.isclose(summary["log_messages"] / 60.0, 3405, abs_tol=1.0)
    assert abs(log.stat().st_size / 60.0 / 1e3 - 422) < 2.5  # zstd chunk sizes vary a little with the values
