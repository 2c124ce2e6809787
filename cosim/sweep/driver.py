"""Running a planned sweep on Dask: runs submitted, rows written as they finish, resumable."""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass
from pathlib import Path

from cosim.log.files import check_destination, write_atomically

from .cluster import _check_workers, _connect, _kill_local_workers, _start_local, _warm_up_workers, check_address
from .folder import hold
from .plan import SweepPlan, cell
from .results import (
    LOGS_DIR,
    MANIFEST_FILE,
    RESULTS_FILE,
    STATUS_FAILED,
    STATUS_OK,
    ResultsTable,
    _write_json,
    read_manifest,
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
    params = (read_manifest(manifest) or {}).get("parameters")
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
    if sum(x is not None for x in (workers, scheduler, client)) > 1:
        raise SweepError("run_sweep", ["give at most one of workers, scheduler and client"])
    if workers is not None and workers < 1:
        raise SweepError("--workers", [f"{workers} must be >= 1"])
    if client is None and scheduler is not None:
        check_address(scheduler)  # a typing mistake is told before anything is created
    lock = hold(out_dir)  # one sweep per folder; created and checked before any cluster starts
    try:
        kept = _kept_rows(out_dir, plan, resume=resume, force=force)
    except BaseException:
        lock.release()
        raise
    done = {r["run_id"].partition("-")[2] for r in kept if r.get("status") == STATUS_OK}
    todo = [r for r in plan.runs if r.key not in done]
    summary = SweepResult(out_dir, out_dir / RESULTS_FILE, len(plan.runs), n_skipped=len(plan.runs) - len(todo))
    cluster = own_client = table = None
    futures: list = []
    try:
        if not todo:
            table = _open_table(out_dir, plan, kept, logs)
            table.sort()
            return summary
        client, own_client, cluster, where = _cluster_for(client, scheduler, workers, len(todo))
        infos = _check_workers(client)
        token = hashlib.sha256(f"{time.time_ns()}-{os.getpid()}".encode()).hexdigest()[:8]
        bundle_ref = client.scatter(plan.bundle, broadcast=True)
        warnings = _warm_up_workers(client, list(infos), bundle_ref, plan.scenario, token)
        summary.workers, summary.dashboard = len(infos), _dashboard(client)
        # the files only once the workers are ready: a sweep that cannot start leaves none behind
        table = _open_table(out_dir, plan, kept, logs)
        summary.setup_s = time.perf_counter() - wall0
        if on_start is not None:
            n = (len(plan.runs), summary.n_skipped, len(todo), summary.workers)
            on_start(SweepStart(*n, where, summary.dashboard, tuple(warnings)))
        t_run = time.perf_counter()
        # on the local cluster the workers share this filesystem and write the logs themselves
        direct = logs and cluster is not None
        futures, by_key = _submit(client, bundle_ref, todo, out_dir if direct else None, logs=logs, token=token)
        from distributed import as_completed

        for fut in as_completed(futures, loop=client.loop):
            run = by_key[fut.key]
            row = _row(run, _outcome(fut), out_dir, logs)
            table.append(row)
            if row["status"] == STATUS_OK:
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
        try:
            _shut_down(table, futures, client, own_client, cluster)
        finally:
            lock.release()
        summary.wall_s = time.perf_counter() - wall0
    return summary


def _kept_rows(out_dir: Path, plan: SweepPlan, *, resume: bool, force: bool) -> list[dict[str, str]]:
    """The rows of an existing results.csv that ``--resume`` keeps (none for a new sweep or ``--force``)."""
    results = out_dir / RESULTS_FILE
    if not os.path.lexists(results):
        return []
    check_destination(results)  # a link, a folder, a device: refused before anything is read or written
    if resume:
        return _resume_rows(results, out_dir / MANIFEST_FILE, plan)
    if not force:
        raise SweepError(
            str(results), ["exists; use --resume to continue that sweep, --force to replace it, or another --out"]
        )
    return []


def _open_table(out_dir: Path, plan: SweepPlan, kept: list[dict[str, str]], logs: bool) -> ResultsTable:
    """Create the output folder, write sweep.json and open results.csv with the kept rows."""
    spec = plan.spec
    out_dir.mkdir(parents=True, exist_ok=True)
    if logs:
        (out_dir / LOGS_DIR).mkdir(exist_ok=True)
    _write_json(
        out_dir / MANIFEST_FILE,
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
    return ResultsTable(out_dir / RESULTS_FILE, spec.columns, kept)


def _cluster_for(client, scheduler: str | None, workers: int | None, n_todo: int):
    """``(client, own client or None, local cluster or None, where)``: the given client, or one of ours."""
    if client is not None:
        return client, None, None, "the given client"
    if scheduler is not None:
        client = _connect(scheduler)
        return client, client, None, f"scheduler {scheduler}"
    n = max(1, min(workers or os.cpu_count() or 1, n_todo))
    cluster, client = _start_local(n)
    return client, client, cluster, f"local cluster on 127.0.0.1 ({n} worker processes)"


def _dashboard(client) -> str | None:
    """The Dask dashboard's address, if the scheduler has one."""
    try:
        if "dashboard" in client.scheduler_info().get("services", {}):
            return client.dashboard_link
    except Exception:  # a scheduler without the dashboard, or an old one
        pass
    return None


def _submit(client, bundle_ref, todo: list, log_dir: Path | None, *, logs: bool, token: str):
    """One task per run (``log_dir``: where the workers write the logs themselves); futures and run by key."""
    futures, by_key = [], {}
    for run in todo:
        log_path = str((log_dir / LOGS_DIR / f"{run.run_id}.mcap").resolve()) if log_dir is not None else None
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
    return futures, by_key


def _outcome(fut) -> dict:
    """A finished task's result (:func:`execute_run`), or a failed run when the task itself failed."""
    try:
        out = fut.result()
    except Exception as e:  # the worker died (KilledWorker), or the task could not start
        out = {"status": STATUS_FAILED, "error": f"the task failed on the cluster: {describe_error(e)}", "metrics": {}}
    fut.release()
    return out


def _row(run, out: dict, out_dir: Path, logs: bool) -> dict[str, str]:
    """The results.csv row of one run; a log that came back as bytes is written into place first."""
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
            write_atomically(log, out["log_bytes"])
        row["log"] = f"{LOGS_DIR}/{log.name}" if log.exists() else ""
    return row


def _shut_down(table, futures: list, client, own_client, cluster) -> None:
    """Close the table, cancel what an existing cluster still runs, close our client and cluster."""
    try:
        if table is not None:
            table.close()
    finally:
        _shut_down_cluster(futures, client, own_client, cluster)


def _shut_down_cluster(futures: list, client, own_client, cluster) -> None:
    if futures and client is not None and cluster is None:
        try:
            client.cancel([f for f in futures if not f.done()])
        except Exception:
            pass
    if own_client is not None:
        own_client.close(timeout=5 if cluster is None else 2)
    if cluster is not None:
        cluster.close(timeout=5)
