"""The sweep benchmark (``python -m cosim.bench.sweep``): runs on Dask against bare processes, same work."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

from cosim.scenario.load import Scenario
from cosim.sweep.driver import run_sweep
from cosim.sweep.plan import prepare
from cosim.sweep.results import read_results
from cosim.sweep.spec import spec_from_dict
from cosim.sweep.worker import materialize

_BARE_CHILD = """
import os, pickle, sys, time
from cosim.run.runner import run_scenario
with open(sys.argv[1], "rb") as f:
    scenarios = pickle.load(f)
run_scenario(scenarios[0], record=False)
print("ready", flush=True)
sys.stdin.readline()
t0 = time.perf_counter()
for s in scenarios:
    run_scenario(s, record=False)
print(time.perf_counter() - t0, flush=True)
from cosim.core.fmi import FmuLibrary
if FmuLibrary.needs_hard_exit():
    os._exit(0)
"""


def _bare_processes(scenarios: list[Scenario], n: int, tmp: Path) -> float:
    """Wall time of ``scenarios`` split over ``n`` plain processes started together (no Dask)."""
    import pickle
    import subprocess

    procs = []
    for k in range(n):
        part = tmp / f"bare-{k}.pkl"
        part.write_bytes(pickle.dumps(scenarios[k::n]))
        procs.append(
            subprocess.Popen(
                [sys.executable, "-c", _BARE_CHILD, str(part)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
            )
        )
    try:
        for p in procs:
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError("a bare benchmark process failed to start")
        for p in procs:
            p.stdin.write("go\n")
            p.stdin.flush()
        times = []
        for p in procs:
            line = p.stdout.readline().strip()
            try:
                times.append(float(line))
            except ValueError:
                raise RuntimeError(f"a bare benchmark process failed: {line!r}") from None
        return max(times)
    finally:
        for p in procs:
            p.wait(timeout=60)


_FIXED_CHILD = """
import json, os, pickle, sys, time
from cosim.core.fmi import FmuLibrary, InstancePool
from cosim.run.runner import run_scenario
with open(sys.argv[1], "rb") as f:
    scenarios = pickle.load(f)
pool = InstancePool()  # as a sweep worker: instances reset between runs
out = []
for s in [scenarios[0]] + scenarios:  # the first warms up (imports, unpacking, first load): not counted
    t0 = time.perf_counter()
    summary = run_scenario(s, record=False, instance_pool=pool).summary
    out.append([time.perf_counter() - t0, summary["loop_s"]])
print(json.dumps({"runs": out[1:], "created": pool.created, "reused": pool.reused}), flush=True)
if FmuLibrary.needs_hard_exit():
    os._exit(0)
"""


def fixed_costs(scenarios: list[Scenario], tmp: Path) -> dict:
    """Each run's cost beyond its tick loop, in one plain process that runs them as a sweep worker does.

    Per run: its whole ``run_scenario`` (building the master, instances taken from the worker's
    pool and reset, initialization, the loop, the summary) minus its tick loop (``loop_s``).
    Returns medians: ``fixed_per_run_s``, ``loop_per_run_s``, and ``fixed_fraction_of_60s_loop``
    (the fixed cost over the loop of a 60 s run at the same speed), with ``instances_created`` and
    ``instances_reused``.
    """
    import json
    import pickle
    import statistics
    import subprocess

    part = tmp / "fixed.pkl"
    part.write_bytes(pickle.dumps(scenarios))
    proc = subprocess.run([sys.executable, "-c", _FIXED_CHILD, str(part)], capture_output=True, text=True, timeout=3600)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"the fixed-cost process failed (exit {proc.returncode}): {proc.stderr.strip()[-2000:]}")
    r = json.loads(lines[-1])
    fixed = statistics.median(total - loop for total, loop in r["runs"])
    loop = statistics.median(loop for _, loop in r["runs"])
    stop = scenarios[0].stop_time
    return {
        "fixed_per_run_s": fixed,
        "loop_per_run_s": loop,
        "fixed_fraction_of_60s_loop": fixed / (loop / stop * 60.0),
        "instances_created": r["created"],
        "instances_reused": r["reused"],
    }


def _require_all_ok(result, n_runs: int, where: str) -> None:
    """A benchmark of a sweep with a failed run would time different work: refuse it."""
    if result.n_ok != n_runs or result.n_failed:
        errors = sorted({row.get("error", "") for row in read_results(result.results)[1] if row.get("status") != "ok"})
        raise RuntimeError(f"benchmark {where}: {result.n_ok} of {n_runs} runs ok, {result.n_failed} failed: {errors}")


def benchmark_sweep(
    *,
    n_runs: int = 16,
    stop_time: float = 10.0,
    worker_counts: tuple[int, ...] = (2, 1),
    repeats: int = 1,
    scenario: str = "paper",
    fmu_dir: str | Path | None = None,
    progress=None,
) -> dict:
    """Time a sweep of ``n_runs`` runs on local clusters of each size, and the same runs bare.

    ``progress(message)``, if given, is called before each measurement (``python -m cosim.bench.sweep``
    prints it on stderr: the benchmark takes minutes).

    The runs vary ``posture.mu_x`` (``n_runs`` values from 1.5). For each worker count the
    cluster is started and its workers warmed up (``setup_s``), then the runs are timed from
    submission to the last row written (``run_s``); every run must succeed (RuntimeError
    otherwise: a failed run is less work). The bare runs are the same scenarios run with
    :func:`~cosim.run.runner.run_scenario` in plain processes without Dask, each process warmed up by
    one run first and all started together: in one process (``bare_s``) and split over as many
    processes as the largest worker count (``bare_parallel_s``: what the machine gives without
    Dask). Both are measured the same way, so their ratio is the machine's own ceiling. Each round runs every
    configuration back to back; with ``repeats`` rounds the summary numbers are medians over the
    rounds (other processes on the machine disturb single measurements).

    Returns
    -------
    dict
        ``rounds`` (per round: per worker count setup_s, run_s, wall_s, ok, failed, task_s,
        scheduling_per_run_s; bare_s, bare_parallel_s), and medians over the rounds: ``run_s``,
        ``wall_s``, ``setup_s``, ``task_s`` (a run's mean wall time inside its worker) and
        ``scheduling_per_run_s`` (worker time per run not spent in the run: run_s * workers /
        n_runs - task_s, measured within one sweep, so robust to load that changes between
        configurations) per worker count; ``bare_s``, ``bare_per_run_s``; ``speedup`` (run_s of
        the fewest over the most workers, per round), ``speedup_wall`` (the same including
        setup), ``speedup_bare_processes`` (bare_s over bare_parallel_s: the machine's own
        ceiling), ``overhead_per_run_s`` (run_s on one worker minus bare_s, per run) and
        ``overhead_fraction`` (that over bare_per_run_s); ``runs_per_hour`` per worker count (from
        run_s) and each run's fixed cost beyond its loop (:func:`fixed_costs`: ``fixed_per_run_s``,
        ``loop_per_run_s``, ``fixed_fraction_of_60s_loop``).
    """
    import statistics

    say = progress or (lambda message: None)
    mus = [1.5 + 0.5 * i for i in range(n_runs)]
    spec = spec_from_dict(
        {"name": "benchmark", "scenario": scenario, "stop_time": stop_time, "grid": {"posture.mu_x": mus}},
        source="benchmark",
    )
    plan = prepare(spec, fmu_dir=fmu_dir)  # builds the FMUs before anything is loaded here
    lo, hi = min(worker_counts), max(worker_counts)
    rounds = []
    system = materialize(plan.bundle)
    scenarios = [replace(run.scenario, system=system) for run in plan.runs]
    with tempfile.TemporaryDirectory(prefix="cosim-bench-") as tmp:
        for k in range(repeats):
            rnd: dict = {}
            for n in worker_counts:
                say(f"round {k + 1}/{repeats}: {n_runs} runs of {stop_time:g} s on {n} worker(s)")
                r = run_sweep(plan, Path(tmp) / f"r{k}-w{n}", workers=n)
                _require_all_ok(r, n_runs, f"round {k}, {n} workers")
                task = sum(float(row["wall_s"]) for row in read_results(r.results)[1]) / n_runs
                rnd[n] = {
                    "setup_s": r.setup_s,
                    "run_s": r.run_s,
                    "wall_s": r.wall_s,
                    "ok": r.n_ok,
                    "failed": r.n_failed,
                    "task_s": task,
                    "scheduling_per_run_s": r.run_s * n / n_runs - task,
                }
            say(f"round {k + 1}/{repeats}: the same runs in {hi} plain processes, then in this one")
            rnd["bare_parallel_s"] = _bare_processes(scenarios, hi, Path(tmp))
            rnd["bare_s"] = _bare_processes(scenarios, 1, Path(tmp))
            rounds.append(rnd)
        say(f"each run's fixed cost: the {n_runs} runs in one plain process reusing its instances")
        fixed = fixed_costs(scenarios, Path(tmp))
    med = statistics.median
    out: dict = {"n_runs": n_runs, "stop_time": stop_time, "repeats": repeats, "rounds": rounds}
    for key in ("run_s", "wall_s", "setup_s", "task_s", "scheduling_per_run_s"):
        out[key] = {n: med(r[n][key] for r in rounds) for n in worker_counts}
    out["bare_s"] = med(r["bare_s"] for r in rounds)
    out["bare_parallel_s"] = med(r["bare_parallel_s"] for r in rounds)
    out["bare_per_run_s"] = out["bare_s"] / n_runs
    out["runs_per_hour"] = {n: 3600.0 * n_runs / out["run_s"][n] for n in worker_counts}
    out.update(fixed)
    out["speedup"] = med(r[lo]["run_s"] / r[hi]["run_s"] for r in rounds)
    out["speedup_wall"] = med(r[lo]["wall_s"] / r[hi]["wall_s"] for r in rounds)
    out["speedup_bare_processes"] = med(r["bare_s"] / r["bare_parallel_s"] for r in rounds)
    if 1 in worker_counts:
        out["overhead_per_run_s"] = med((r[1]["run_s"] - r["bare_s"]) / n_runs for r in rounds)
        out["overhead_fraction"] = out["overhead_per_run_s"] / out["bare_per_run_s"]
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m cosim.bench.sweep", description="Time a sweep on 1 and 2 workers.", allow_abbrev=False
    )
    p.add_argument("--runs", type=int, default=16)
    p.add_argument("--stop-time", type=float, default=10.0)
    p.add_argument("--workers", type=int, nargs="+", default=[2, 1])
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--fmu-dir")
    args = p.parse_args(argv)
    result = benchmark_sweep(
        n_runs=args.runs,
        stop_time=args.stop_time,
        worker_counts=tuple(args.workers),
        repeats=args.repeats,
        fmu_dir=args.fmu_dir,
        progress=lambda message: print(f"cosim.sweep benchmark: {message}", file=sys.stderr, flush=True),
    )
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    import os

    from cosim.core.fmi import FmuLibrary

    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    if FmuLibrary.needs_hard_exit():
        os._exit(code)  # this process ran pythonfmu's binary, whose exit can crash
    sys.exit(code)
