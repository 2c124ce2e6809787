"""What runs on a Dask worker: the FMU bundle unpacked once per host, a warm-up, one run per task."""

from __future__ import annotations

import atexit
import os
import socket
import sys
import tempfile
import threading
import time
from dataclasses import replace
from pathlib import Path

from cosim.scenario.load import Scenario

from .plan import FmuBundle
from .results import STATUS_FAILED, STATUS_OK

_RUN_LOCK = threading.Lock()

#: The worker's FMU instances, reset between its runs instead of loaded and instantiated again
#: (made at the first run: importing this module loads no FMI library).
_POOL = []


def _pool():
    if not _POOL:
        from cosim.core.fmi import InstancePool

        _POOL.append(InstancePool())
    return _POOL[0]


_MATERIALIZED: dict[str, Path] = {}


_QUIET_EXIT = []


def _quiet_exit() -> None:
    from cosim.core.fmi import FmuLibrary

    if not FmuLibrary.needs_hard_exit():
        return
    try:
        from cosim.util import scratch

        scratch.cleanup()  # the FMUs this worker extracted
        sys.stdout.flush()
        sys.stderr.flush()
    finally:
        os._exit(0)


def _install_quiet_exit() -> None:
    """In a Dask worker process: leave with os._exit at interpreter exit (module docstring).

    Also keeps the worker from logging a warning for each run cancelled by an interrupted sweep.
    """
    if _QUIET_EXIT:
        return
    try:
        from distributed import get_worker

        get_worker()
    except (ImportError, ValueError):
        return  # not inside a worker (a task run in-process, say)
    import logging

    _QUIET_EXIT.append(True)
    atexit.register(_quiet_exit)  # registered last, runs first
    logging.getLogger("distributed.worker.state_machine").setLevel(logging.ERROR)


def cache_root() -> Path:
    """The per-host folder where workers keep shipped FMU bundles."""
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"cosim-sweep-fmus-{uid}"


def materialize(bundle: FmuBundle) -> Path:
    """Write ``bundle`` to the cache (once per host) and return its system file."""
    cached = _MATERIALIZED.get(bundle.digest)
    if cached is not None and cached.exists():
        return cached
    root = cache_root()
    target = root / bundle.digest[:24]
    ssd = target / "system.ssd"
    if not ssd.exists():
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".partial-", dir=root))
        for name, data in bundle.files:
            (tmp / Path(name).name).write_bytes(data)
        (tmp / "system.ssd").write_bytes(bundle.ssd)
        try:
            os.rename(tmp, target)
        except OSError:  # another worker of this host was first
            import shutil

            shutil.rmtree(tmp, ignore_errors=True)
        if not ssd.exists():
            raise OSError(f"could not write the FMU cache {target}")
    _MATERIALIZED[bundle.digest] = ssd
    return ssd


def _project_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("quadcopter-cosim")
    except PackageNotFoundError:
        return "unknown"


def worker_info() -> dict:
    """What the driver checks on every worker before the sweep (versions), and shows (host, pid)."""
    return {
        "cosim": _project_version(),
        "python": "{}.{}".format(*sys.version_info[:2]),
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }


def warm_up(bundle: FmuBundle, scenario: Scenario) -> str:
    """Run on each worker before the sweep: cache the FMUs, instantiate and initialize them once.

    Loading the libraries and initializing the instances imports what the slaves import (the
    pythonfmu FMUs run in the worker's own interpreter), so that the first run of the sweep is as
    fast as the others. The instances are terminated and freed; no step is taken.

    Returns
    -------
    str
        Empty, or why the warm-up failed (not fatal: the runs report their own errors).
    """
    from cosim.core.master import Execution
    from cosim.core.system import load_system

    with _RUN_LOCK:
        _install_quiet_exit()
        try:
            ex = Execution(
                load_system(materialize(bundle)),
                stop_time=scenario.stop_time,
                coupling=scenario.coupling,
                step_sizes=scenario.step_sizes,
                parameters=scenario.parameters,
            )
            try:
                ex.initialize()
            finally:
                ex.close()
        except Exception as e:
            return describe_error(e)
    return ""


def describe_error(e: BaseException) -> str:
    """One line saying why a run failed; an FMU's own error lines (naming the parameter) first."""
    from cosim.core.fmi import FmuError

    if isinstance(e, FmuError):
        errors = [line.partition("] ")[2] for line in e.log if line.startswith("[Error]")]
        head = str(e).splitlines()[0]
        if errors:
            return "; ".join(errors) + f" ({head})"
    problems = getattr(e, "problems", None)
    if problems:
        return "; ".join(str(p) for p in problems)
    text = " | ".join(line.strip() for line in str(e).splitlines() if line.strip())
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def execute_run(bundle: FmuBundle, scenario: Scenario, *, logs: bool = False, log_path: str | None = None) -> dict:
    """Run one scenario on a worker; never raises for a failed run.

    Parameters
    ----------
    bundle : FmuBundle
        The system to run (cached on first use).
    scenario : Scenario
        The run's scenario (its ``system`` is replaced by the bundle's).
    logs : bool
        Record an MCAP log.
    log_path : str, optional
        Where to write it; None: a temporary file whose bytes are returned as ``log_bytes``.

    Returns
    -------
    dict
        ``status``, ``error``, ``metrics``, ``wall_s``, ``worker`` and, for a log sent back,
        ``log_bytes``.
    """
    from cosim.run.runner import run_scenario

    with _RUN_LOCK:
        _install_quiet_exit()
        t0 = time.perf_counter()
        out: dict = {"worker": f"{socket.gethostname()}:{os.getpid()}"}
        log = None
        try:
            ssd = materialize(bundle)
            if logs:
                if log_path is not None:
                    log = Path(log_path)
                else:
                    fd, name = tempfile.mkstemp(prefix="cosim-sweep-", suffix=".mcap")
                    os.close(fd)
                    log = Path(name)
            # the workers fill the cores already: a writer process per run would compete with them
            result = run_scenario(
                replace(scenario, system=ssd), log=log, record=logs, log_writer="inline", instance_pool=_pool()
            )
            out.update(status=STATUS_OK, error="", metrics=result.summary["metrics"])
        except Exception as e:
            out.update(status=STATUS_FAILED, error=describe_error(e), metrics={})
        out["wall_s"] = time.perf_counter() - t0
        if log is not None and log_path is None:
            try:
                if log.exists() and log.stat().st_size:
                    out["log_bytes"] = log.read_bytes()
            finally:
                log.unlink(missing_ok=True)
        return out
