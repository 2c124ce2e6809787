"""Running a planned sweep on Dask: runs submitted, rows written as they finish, resumable."""

from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path

from .cluster import _check_workers, _connect, _kill_local_workers, _start_local, _warm_up_workers
from .plan import SweepPlan, cell
from .results import (
    LOGS_DIR,
    MANIFEST_FILE,
    RESULTS_FILE,
    STATUS_FAILED,
    STATUS_OK,
    ResultsTable,
    _write_json,
    read_results,
)
from .spec import SweepError
from .worker import _project_version, describe_error, execute_run


@dataclass(frozen=True)
class SweepStart:
    """What :func:`run_sweep` reports once the workers are ready (``on_start``)."""

    n_runs: int
    n_skipped: int
    n_todo: int
    workers: int
    where: str
    dashboard: str | None
    warnings: tuple[str, ...] = ()


@dataclass
class SweepResult:
    """What :func:`run_sweep` did; times in seconds (setup: cluster start and worker preparation)."""

    out_dir: Path
    results: Path
    n_runs: int
    n_skipped: int = 0
    n_ok: int = 0
    n_failed: int = 0
    workers: int = 0
    dashboard: str | None = None
    setup_s: float = 0.0
    run_s: float = 0.0
    wall_s: float = 0.0


def _resume_rows(results: Path, manifest: Path, plan: SweepPlan) -> list[dict[str, str]]:
    header, rows = read_results(results)
    params = None
    if manifest.exists():
        try:
            params = json.loads(manifest.read_text()).get("parameters")
        except (OSError, ValueError):
            params = None
    if params is None:
        params = [c for c in header if "." in c]
    if list(params) != plan.spec.columns:
        raise SweepError(
            str(results),
            [
                f"written by a sweep over {', '.join(params) or 'nothing'}, not {', '.join(plan.spec.columns)}; "
                "resume with the same spec, or choose another --out"
            ],
        )
    keys = {r.key for r in plan.runs}
    # keep every ok row; a failed row of a run in this plan is replaced by its new attempt
    return [r for r in rows if r.get("status") == STATUS_OK or r.get("run_id", "").partition("-")[2] not in keys]


def run_sweep(
    plan: SweepPlan,
    out_dir: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    client=None,
    logs: bool = False,
    resume: bool = False,
    force: bool = False,
    on_start=None,
    on_result=None,
) -> SweepResult:
    """Run every run of ``plan`` on Dask and write ``out_dir/results.csv`` as they finish.

    Parameters
    ----------
    plan : SweepPlan
        From :func:`prepare`.
    out_dir : path
        Output folder (created).
    workers : int, optional
        Worker processes of the local cluster (default: the number of cores, at most the number
        of runs); not with ``scheduler`` or ``client``.
    scheduler : str, optional
        Address of an existing Dask scheduler (``tcp://host:8786``).
    client : distributed.Client, optional
        An existing client to use (it is not closed).
    logs : bool
        Write an MCAP log per run to ``out_dir/logs/<run_id>.mcap``.
    resume : bool
        Keep the ``ok`` rows of an existing results.csv and skip their runs.
    force : bool
        Replace an existing results.csv.
    on_start : callable, optional
        ``on_start(SweepStart)`` once the workers are ready.
    on_result : callable, optional
        ``on_result(row, result)`` after each row is written (``row`` as in results.csv).

    Returns
    -------
    SweepResult

    Raises
    ------
    SweepError
        If results.csv exists without ``resume`` or ``force``, or was written by another sweep.
    SweepRunError
        If the scheduler cannot be reached or the workers cannot run this project.
    """
    wall0 = time.perf_counter()
    out_dir = Path(out_dir)
    results = out_dir / RESULTS_FILE
    manifest = out_dir / MANIFEST_FILE
    if sum(x is not None for x in (workers, scheduler, client)) > 1:
        raise SweepError("run_sweep", ["give at most one of workers, scheduler and client"])
    if workers is not None and workers < 1:
        raise SweepError("--workers", [f"{workers} must be >= 1"])
    kept: list[dict[str, str]] = []
    if results.exists():
        if resume:
            kept = _resume_rows(results, manifest, plan)
        elif not force:
            raise SweepError(
                str(results), ["exists; use --resume to continue that sweep, --force to replace it, or another --out"]
            )
    done = {r["run_id"].partition("-")[2] for r in kept if r.get("status") == STATUS_OK}
    todo = [r for r in plan.runs if r.key not in done]
    spec = plan.spec
    summary = SweepResult(out_dir, results, len(plan.runs), n_skipped=len(plan.runs) - len(todo))
    cluster = own_client = None
    table = None
    futures = []

    def open_table() -> ResultsTable:
        # only once the workers are ready: a sweep that cannot start leaves no files behind
        out_dir.mkdir(parents=True, exist_ok=True)
        if logs:
            (out_dir / LOGS_DIR).mkdir(exist_ok=True)
        _write_json(
            manifest,
            {
                "name": spec.name,
                "description": spec.description,
                "spec": spec.source,
                "scenario": spec.scenario,
                "stop_time": plan.scenario.stop_time,
                "parameters": spec.columns,
                "fixed": spec.parameters,
                "random": {"n": spec.n_random, "seed": spec.seed} if spec.random else None,
                "runs": {r.run_id: list(r.sets) for r in plan.runs},
                "fmu_digest": plan.bundle.digest,
                "cosim_version": _project_version(),
            },
        )
        return ResultsTable(results, spec.columns, kept)

    try:
        if not todo:
            table = open_table()
            table.sort()
            return summary
        if client is None:
            if scheduler is not None:
                client = own_client = _connect(scheduler)
                where = f"scheduler {scheduler}"
            else:
                n = max(1, min(workers or os.cpu_count() or 1, len(todo)))
                cluster, client = _start_local(n)
                own_client = client
                where = f"local cluster on 127.0.0.1 ({n} worker processes)"
        else:
            where = "the given client"
        infos = _check_workers(client)
        n_workers = len(infos)
        token = hashlib.sha256(f"{time.time_ns()}-{os.getpid()}".encode()).hexdigest()[:8]
        bundle_ref = client.scatter(plan.bundle, broadcast=True)
        warnings = _warm_up_workers(client, list(infos), bundle_ref, plan.scenario, token)
        dashboard = None
        try:
            if "dashboard" in client.scheduler_info().get("services", {}):
                dashboard = client.dashboard_link
        except Exception:  # a scheduler without the dashboard, or an old one
            dashboard = None
        summary.workers, summary.dashboard = n_workers, dashboard
        table = open_table()
        summary.setup_s = time.perf_counter() - wall0
        if on_start is not None:
            on_start(
                SweepStart(len(plan.runs), summary.n_skipped, len(todo), n_workers, where, dashboard, tuple(warnings))
            )
        from distributed import as_completed

        direct_logs = logs and cluster is not None  # same filesystem: workers write the logs
        t_run = time.perf_counter()
        by_key = {}
        for run in todo:
            log_path = str((out_dir / LOGS_DIR / f"{run.run_id}.mcap").resolve()) if direct_logs else None
            fut = client.submit(
                execute_run,
                bundle_ref,
                run.scenario,
                logs=logs,
                log_path=log_path,
                key=f"cosim-run-{run.run_id}-{token}",
                pure=False,
                retries=0,
            )
            futures.append(fut)
            by_key[fut.key] = run
        for fut in as_completed(futures, loop=client.loop):
            run = by_key[fut.key]
            try:
                out = fut.result()
            except Exception as e:  # the worker died (KilledWorker), or the task could not start
                out = {
                    "status": STATUS_FAILED,
                    "error": f"the task failed on the cluster: {describe_error(e)}",
                    "metrics": {},
                }
            fut.release()
            row = {
                "run_id": run.run_id,
                **{k: cell(v) for k, v in run.values.items()},
                "status": out["status"],
                "error": out.get("error", ""),
            }
            row.update({k: cell(v) for k, v in out.get("metrics", {}).items()})
            row["wall_s"] = cell(out.get("wall_s"))
            row["worker"] = out.get("worker", "")
            if logs:
                log = out_dir / LOGS_DIR / f"{run.run_id}.mcap"
                if "log_bytes" in out:  # written beside and moved into place: never half a log
                    partial = log.with_name(log.name + ".partial")
                    partial.write_bytes(out["log_bytes"])
                    os.replace(partial, log)
                row["log"] = f"{LOGS_DIR}/{log.name}" if log.exists() else ""
            table.append(row)
            if out["status"] == STATUS_OK:
                summary.n_ok += 1
            else:
                summary.n_failed += 1
            if on_result is not None:
                on_result(row, summary)
        summary.run_s = time.perf_counter() - t_run
        table.sort()
    except KeyboardInterrupt:  # stopped by a signal: the rows written are kept, the runs dropped
        if cluster is not None:
            _kill_local_workers(cluster)  # a graceful close waits for the runs in progress
        raise
    finally:
        if table is not None:
            table.close()
        if futures and client is not None and cluster is None:
            try:
                client.cancel([f for f in futures if not f.done()])
            except Exception:
                pass
        if own_client is not None:
            own_client.close(timeout=5 if cluster is None else 2)
        if cluster is not None:
            cluster.close(timeout=5)
        summary.wall_s = time.perf_counter() - wall0
    return summary
