"""The measured values behind the tests' bounds, against the independent reference.

``python -m tests.measure`` (from the repository root, in the project's environment) co-simulates
the paper scenario at the default rates with Gauss-Seidel coupling, with setpoint extrapolation,
and with Jacobi coupling, and prints for each what the tests bound: the largest deviation of the
flown path from the independent continuous-time loop (:mod:`tests.independent`), the final
position error, the tilt maxima and their difference from the continuous loop's, and the energy
and its difference from the continuous loop's. The tests' bounds are about 1.3 times these.
"""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np

from cosim.run.runner import run_scenario
from cosim.scenario.load import load_scenario, with_overrides

from .helpers import SampleCollector
from .independent import closed_loop, trajectory


def paper_cosimulation(fmu_dir=None, *, sets=(), coupling=None, stop_time=60.0):
    """(summary, collector) of the paper scenario with overrides."""
    scenario = with_overrides(load_scenario("paper"), sets=list(sets), stop_time=stop_time)
    if coupling is not None:
        scenario = replace(scenario, coupling=coupling)
    collector = SampleCollector(["plant"])
    result = run_scenario(scenario, record=False, fmu_dir=fmu_dir, extra_observers=[collector])
    return result.summary, collector


def against_reference(summary, collector, reference) -> dict:
    """What the bounds are about, for one co-simulation against the continuous loop."""
    t, _ = collector.series("plant", "x")
    xyz = np.array([collector.series("plant", n)[1] for n in ("x", "y", "z")])
    ref = reference(t)
    dev = np.sqrt(((xyz - ref[:3]) ** 2).sum(axis=0))
    m = summary["metrics"]
    out = {
        "max_deviation_m": float(dev.max()),
        "final_position_error_m": m["final_position_error_m"],
        "position_error_at_20s_m": m["position_error_at_20s_m"],
        "energy_J": m["energy_J"],
        "energy_minus_reference_J": m["energy_J"] - float(ref[12, -1]),
        "max_tilt_rad": m["max_tilt_rad"],
    }
    for i, name in ((6, "phi"), (7, "theta")):
        v = collector.series("plant", name)[1]
        out[f"max_abs_{name}_rad"] = float(np.abs(v).max())
        out[f"max_abs_{name}_minus_reference_rad"] = float(np.abs(v).max() - np.abs(ref[i]).max())
    return out


def reference_facts(reference) -> dict:
    t = np.linspace(0.0, 60.0, 60_001)
    ref = reference(t)
    out = {"max_abs_phi_rad": float(np.abs(ref[6]).max()), "max_abs_theta_rad": float(np.abs(ref[7]).max())}
    out["max_tilt_rad"] = float(np.arccos(np.cos(ref[6]) * np.cos(ref[7])).max())
    for sec in (20.0, 60.0):
        out[f"position_error_at_{sec:g}s_m"] = float(np.linalg.norm(reference(sec)[:3, 0] - trajectory(sec)[:, 0]))
    out["energy_J"] = float(ref[12, -1])
    return out


def main() -> int:
    reference = closed_loop(60.0)
    report = {"continuous": reference_facts(reference)}
    for name, kw in (
        ("gauss-seidel", {}),
        ("extrapolate", {"sets": ["attitude.extrapolate=true"]}),
        ("jacobi", {"coupling": "jacobi"}),
    ):
        report[name] = against_reference(*paper_cosimulation(**kw), reference)
    print(json.dumps(report, indent=2))
    return 0


if __name__ == "__main__":  # pragma: no cover
    import os
    import sys

    code = main()
    sys.stdout.flush()
    os._exit(code)  # this process ran pythonfmu FMUs (docs/pitfalls.md, pythonfmu 9)
