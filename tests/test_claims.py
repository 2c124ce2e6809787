"""The README's claims, row by row: each table row and each "measured" sentence that a run can check.

Each claim is compared at the precision the README prints it (half a unit of its last digit).
Sixty-second runs of the paper scenario: the ``slow`` set (README, Tests), which CI runs.
Wall-clock claims (the bench and sweep timings) are reported by their commands, never asserted.
"""

from __future__ import annotations

import math

import pytest

from cosim.run import run_scenario
from cosim.scenario import load_scenario, with_overrides

pytestmark = pytest.mark.slow

NOISE = [
    "plant.noise_position=0.01",
    "plant.noise_velocity=0.02",
    "plant.noise_angle=0.002",
    "plant.noise_rate=0.01",
    "plant.seed=1",
]

# README "Energy, flight time and a less ideal plant": final error [m], RMS error [m],
# max tilt [rad], energy [J], flight time [min], each as printed
PLANT_ROWS = {
    "rigid body": (["plant.body=rigid"], "0.00033", "0.245", "0.031", "6542", "7.53"),
    "motor lag, rotor limits": (
        ["plant.motor_tau=0.03", "plant.rotor_limits=true"],
        "0.00028",
        "0.241",
        "0.033",
        "6542",
        "7.53",
    ),
    "linear drag": (["plant.drag=0.25"], "1.0", "1.06", "0.034", "6551", "7.51"),
    "drag, wind, gusts": (
        ["plant.drag=0.25", "plant.wind_speed=2.0", "plant.wind_direction=0.785", "plant.gust_intensity=0.5"],
        "9.0",
        "8.2",
        "0.151",
        "6523",
        "7.55",
    ),
    "sensor noise": (NOISE, "0.023", "0.245", "0.033", "6542", "7.53"),
}


def _agrees(measured: float, printed: str) -> bool:
    """measured rounds to the printed value (half a unit of its last digit, and a hair more)."""
    decimals = len(printed.split(".")[1]) if "." in printed else 0
    return abs(measured - float(printed)) <= 0.5 * 10.0**-decimals * (1 + 1e-9)


def _metrics(fmu_dir, sets, scenario="paper", stop_time=None):
    sc = with_overrides(load_scenario(scenario), sets=sets, stop_time=stop_time)
    return run_scenario(sc, record=False, fmu_dir=fmu_dir).summary["metrics"]


def _check_row(m, printed):
    final, rms, tilt, energy, flight = printed
    got = (
        m["final_position_error_m"],
        m["rms_position_error_m"],
        m["max_tilt_rad"],
        m["energy_J"],
        m["flight_time_min"],
    )
    bad = [(p, g) for p, g in zip(printed, got) if not _agrees(g, p)]
    assert not bad, f"printed vs measured: {bad}"


def test_paper_row_of_the_plant_table(paper_run):
    _check_row(paper_run[0]["metrics"], ("0.00033", "0.245", "0.033", "6542", "7.53"))


@pytest.mark.parametrize("row", list(PLANT_ROWS))
def test_plant_table_row(fmu_dir, row):
    sets, *printed = PLANT_ROWS[row]
    _check_row(_metrics(fmu_dir, sets), printed)


def test_paper_realistic_row(fmu_dir):
    _check_row(_metrics(fmu_dir, [], scenario="paper-realistic"), ("7.0", "7.2", "0.136", "6813", "7.23"))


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
    """PAPER_NOTES 6: with an exact model the tracking does not depend on m, J, l, k, b."""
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
    """PAPER_NOTES 3.4: thrust at the measured angles converges as well; transients differ by centimetres."""
    m = _metrics(fmu_dir, ["posture.thrust_angles=measured"])
    f450 = paper_run[0]["metrics"]
    assert m["final_position_error_m"] < 4.3e-4  # the default run's bound (test_reference)
    diff = abs(m["position_error_at_20s_m"] - f450["position_error_at_20s_m"])
    assert diff < 0.05
    assert m["rms_position_error_m"] != f450["rms_position_error_m"]  # a different law, not the same run


@pytest.mark.xfail(
    strict=True,
    reason="README claim not reproduced: the mu = 1 run at rho = 0.2 has an RMS error of 0.221 m, not 0.19 m "
    "(measured 2026-12-16); which rho of the sweep the sentence means is to be settled",
)
def test_sweep_example_end_points(fmu_dir):
    """README (sweeps): RMS error 0.19 m at mu = 1 and 0.53 m at mu = 50; energy 6542.1 J and 6541.8 J."""
    lo = _metrics(fmu_dir, [f"posture.mu_{a}=1.0" for a in "xyz"])
    hi = _metrics(fmu_dir, [f"posture.mu_{a}=50.0" for a in "xyz"])
    assert _agrees(lo["rms_position_error_m"], "0.19") and _agrees(hi["rms_position_error_m"], "0.53")
    assert _agrees(lo["energy_J"], "6542.1") and _agrees(hi["energy_J"], "6541.8")


def test_log_rate_and_size_per_simulated_second(paper_run):
    """README (speed): 3405 messages and 460 kB of MCAP per simulated second, full logging (measured 460.4)."""
    summary, log, _ = paper_run
    assert math.isclose(summary["log_messages"] / 60.0, 3405, abs_tol=1.0)
    assert abs(log.stat().st_size / 60.0 / 1e3 - 460) < 2.5  # zstd chunk sizes vary a little with the values
