"""fmpy's own SSP runner on the project's system: every FMU stepped at one rate by fmpy.

fmpy's ``simulate_ssp`` sets every connected input from a value of 0 before the first exchange
(it reads no output before the first step), so the controllers see a zero airframe and a zero
outer settling time at their first step.
"""

from __future__ import annotations

import math

import numpy as np
import pytest


def simulate(fmu_dir, stop_time):
    from fmpy.ssp.simulation import simulate_ssp  # fmpy.ssp.simulate parses sys.argv when imported

    return simulate_ssp(str(fmu_dir / "quadcopter.ssp"), stop_time=stop_time, step_size=0.001)


def test_fmpys_ssp_runner_runs_the_system(fmu_dir):
    r = simulate(fmu_dir, 0.05)
    assert len(r) == pytest.approx(50, abs=1)
    assert all(math.isfinite(v) for v in r[-1].tolist()[1:] if isinstance(v, float))
    assert r["posture.F"][-1] > 0 and r["attitude.w1"][-1] > 0  # flying from the second step on
    assert r["posture.F"][0] == 0.0  # the first step: no airframe yet, no command


@pytest.mark.slow
def test_fmpys_ssp_runner_flies_the_paper_for_60_s(fmu_dir):
    """Every FMU at 1 ms (fmpy's one rate): measured 8.0e-5 m off the path in x-y and 7e-8 m in z
    at 60 s, a tilt of at most 0.0252 rad; the bounds are 1.3 times that (43 s to 3 minutes here,
    with and without load)."""
    r = simulate(fmu_dir, 60.0)
    assert r["time"][-1] == pytest.approx(60.0, abs=0.0011)
    error = np.hypot(r["plant.x_m"][-1] - r["trajectory.x_d"][-1], r["plant.y_m"][-1] - r["trajectory.y_d"][-1])
    assert error < 1.05e-4 and abs(r["plant.z_m"][-1] - r["trajectory.z_d"][-1]) < 1e-7
    tilt = max(np.max(np.abs(r["plant.phi_m"])), np.max(np.abs(r["plant.theta_m"])))
    assert tilt < 0.033


@pytest.mark.parametrize("model", ["posture", "attitude"])
def test_zeros_from_the_host_are_accepted_at_the_start_time_only(model):
    from quadfmu import ParameterError

    from fmu_src import attitude_fmu, posture_fmu

    if model == "posture":
        cls, names, command = posture_fmu.PostureController, ("airframe_m", "airframe_g"), "F"
    else:
        cls, names, command = attitude_fmu.AttitudeController, attitude_fmu.EXCHANGED, "w1"
    s = cls(instance_name=model)
    if model == "attitude":
        s.F = 4.6  # a thrust demand, so that the rotors turn
    s.setup_experiment(2.0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    assert getattr(s, command) > 0  # the start values: a hovering command
    vrs = [vr for vr, v in s.vars.items() if v.name in names]
    s.set_real(vrs, [0.0] * len(vrs))  # what fmpy's simulate_ssp hands at its first step
    s.do_step(2.0, 0.001)
    assert getattr(s, command) == 0.0
    assert any("not exchanged yet" in m.msg for m in s.log_queue)
    s.set_real(vrs, [0.0] * len(vrs))  # after the start time a 0 is a broken connection
    with pytest.raises(ParameterError, match="must be > 0" if model == "posture" else "t_ss_outer"):
        s.do_step(2.001, 0.001)
