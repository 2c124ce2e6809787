"""The co-simulated paper scenario against an independent continuous-time solution (PAPER_NOTES 5)."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.run import run_scenario
from cosim.scenario import load_scenario, with_overrides

from .helpers import SampleCollector
from .reference import closed_loop_solution

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def reference():
    return closed_loop_solution(60.0)


def _deviation(collector, reference):
    t, x = collector.series("plant", "x")
    _, y = collector.series("plant", "y")
    _, z = collector.series("plant", "z")
    ref = reference(t)
    return t, np.sqrt((x - ref[0]) ** 2 + (y - ref[1]) ** 2 + (z - ref[2]) ** 2)


def test_continuous_reference_reproduces_paper_notes(reference):
    """PAPER_NOTES 4: with state feedforward, about 1e-2 m at 20 s and 2e-7 m at 60 s."""
    from quadmodel.trajectory import PaperTrajectory

    tr = PaperTrajectory()
    errs = {}
    for t in (20.0, 60.0):
        s = reference(np.array([t]))[:, 0]
        r = tr.evaluate(t)
        errs[t] = float(np.linalg.norm(s[:3] - np.array([r[0], r[5], r[10]])))
    assert 5e-3 < errs[20.0] < 2e-2
    assert errs[60.0] < 1e-6


def test_cosimulation_stays_within_a_centimetre_of_the_continuous_loop(paper_run, reference):
    summary, _, collector = paper_run
    t, dev = _deviation(collector, reference)
    assert t[-1] == pytest.approx(60.0)
    assert dev.max() < 1e-2
    assert summary["metrics"]["final_position_error_m"] < 1e-3
    # the tilt is bounded as in the continuous loop (PAPER_NOTES 4: about 0.025 rad)
    ref = reference(t)
    for i, name in ((6, "phi"), (7, "theta")):
        _, v = collector.series("plant", name)
        assert np.abs(v).max() == pytest.approx(np.abs(ref[i]).max(), abs=5e-4), name
    assert np.abs(ref[6]).max() < 0.0255 and np.abs(ref[7]).max() < 0.0255


def test_deviation_shrinks_as_the_rates_rise(fmu_dir, reference):
    devs = []
    for factor in (1, 2):
        sets = [
            "plant.substeps=1",
        ]
        scenario = with_overrides(load_scenario("paper"), sets=sets, stop_time=20.0)
        steps = {k: v / factor for k, v in scenario.step_sizes.items()}
        from dataclasses import replace

        scenario = replace(scenario, step_sizes=steps)
        collector = SampleCollector(["plant"])
        run_scenario(scenario, record=False, fmu_dir=fmu_dir, extra_observers=[collector])
        devs.append(_deviation(collector, reference)[1].max())
    assert devs[1] < 0.7 * devs[0], devs
