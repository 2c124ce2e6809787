"""A sweep worker's FMU instances are reset (fmi2Reset) between runs, not loaded and instantiated again.

Real FMUs through the project's FMI library: a run on reused instances must be the run on fresh
ones, whatever the run before it set.
"""

from __future__ import annotations

import pytest

from cosim.core.fmi import FmuInstance, InstancePool
from cosim.core.master import Execution
from cosim.scenario.load import load_scenario, with_overrides
from cosim.scenario.resolve import resolve_system


def _final_state(system, scenario, pool=None) -> dict[str, float]:
    ex = Execution(
        system,
        stop_time=scenario.stop_time,
        coupling=scenario.coupling,
        step_sizes=scenario.step_sizes,
        parameters=scenario.parameters,
        pool=pool,
    )
    try:
        ex.run()
        plant = ex.slot("plant")
        return dict(zip(plant.output_names, plant.outputs.tolist()))
    finally:
        ex.close()


def test_reused_instances_give_the_runs_of_fresh_ones(fmu_dir, monkeypatch):
    paper = with_overrides(load_scenario("paper"), stop_time=0.5)
    other = with_overrides(load_scenario("paper"), stop_time=0.3, sets=["posture.mu_x=5", "attitude.rho=0.1"])
    system = resolve_system(paper, fmu_dir)
    fresh = {"paper": _final_state(system, paper), "other": _final_state(system, other)}

    made = []
    real_init = FmuInstance.__init__

    def counting_init(self, *a, **k):
        made.append(a[1] if len(a) > 1 else k.get("name"))
        real_init(self, *a, **k)

    monkeypatch.setattr(FmuInstance, "__init__", counting_init)
    pool = InstancePool()
    try:
        runs = [
            (name, _final_state(system, s, pool)) for name, s in (("other", other), ("paper", paper), ("other", other))
        ]
    finally:
        pool.close()
    for name, state in runs:
        assert state == fresh[name], name  # bit for bit: nothing of the previous run is left
    assert sorted(made) == ["attitude", "plant", "posture", "trajectory"]  # instantiated once
    assert pool.reused == 8 and pool.created == 4


def test_an_instance_that_failed_is_not_reused(fmu_dir):
    """A run that ends in an FMU error frees its instances; the next run gets new ones."""
    from cosim.core.fmi import FmuError

    paper = with_overrides(load_scenario("paper"), stop_time=0.05)
    system = resolve_system(paper, fmu_dir)
    pool = InstancePool()
    try:
        with pytest.raises(FmuError):
            _final_state(system, with_overrides(paper, sets=["plant.preset=foo"]), pool)
        assert pool.idle() == 3  # the three others were reset and kept, the failed one freed
        _final_state(system, paper, pool)
        assert pool.created == 5 and pool.reused == 3
    finally:
        pool.close()
    assert pool.idle() == 0


def test_a_sweep_worker_reuses_its_instances_between_runs(fmu_dir):
    from cosim.sweep import worker
    from cosim.sweep.plan import prepare
    from cosim.sweep.spec import spec_from_dict

    spec = spec_from_dict(
        {"name": "reuse", "scenario": "paper", "stop_time": 0.2, "grid": {"posture.mu_x": [1.5, 3.0]}},
        source="test",
    )
    plan = prepare(spec, fmu_dir=fmu_dir)
    pool = worker._pool()
    created, reused = pool.created, pool.reused
    first, second = plan.runs
    rows = [worker.execute_run(plan.bundle, run.scenario) for run in (first, second, first)]
    assert [r["status"] for r in rows] == ["ok"] * 3
    assert pool.created - created <= 4 and pool.reused - reused >= 8  # the 2nd and 3rd runs reused all four
    assert rows[0]["metrics"] == rows[2]["metrics"]  # the same values, the same run, after another one
    assert rows[0]["metrics"] != rows[1]["metrics"]


def test_the_summary_gives_the_tick_loop_apart(fmu_dir):
    from cosim.run.runner import run_scenario

    s = run_scenario(with_overrides(load_scenario("paper"), stop_time=0.2), record=False, fmu_dir=fmu_dir).summary
    assert 0 < s["loop_s"] < s["wall_s"]  # wall_s also holds instantiation and initialization


def test_the_sweep_benchmark_measures_each_runs_fixed_cost_on_reused_instances(fmu_dir, tmp_path):
    from dataclasses import replace

    from cosim.bench.sweep import fixed_costs

    paper = with_overrides(load_scenario("paper"), stop_time=0.2)
    system = resolve_system(paper, fmu_dir)
    scenarios = [replace(with_overrides(paper, sets=[f"posture.mu_x={mu}"]), system=system.path) for mu in (1.5, 2.5)]
    r = fixed_costs(scenarios, tmp_path)
    assert r["instances_created"] == 4 and r["instances_reused"] == 8  # the warm-up run made them
    assert r["fixed_per_run_s"] > 0 and r["loop_per_run_s"] > 0
    assert r["fixed_fraction_of_60s_loop"] == pytest.approx(r["fixed_per_run_s"] / (r["loop_per_run_s"] / 0.2 * 60))
