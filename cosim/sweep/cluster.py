"""The Dask cluster: a local one (TLS on 127.0.0.1) or an existing one, its workers checked and warmed up."""

from __future__ import annotations

import os

from cosim.scenario.load import Scenario

from .spec import SweepError
from .worker import _project_version, describe_error, warm_up, worker_info


class SweepRunError(RuntimeError):
    """The sweep could not be run: no scheduler, workers without this project, lost cluster."""


def _dashboard_available() -> bool:
    import importlib.util

    return importlib.util.find_spec("bokeh") is not None


def local_security():
    """Per-sweep TLS credentials for a local cluster (``Security.temporary()``).

    The scheduler, the workers and the driver share a self-signed certificate made for this
    sweep and held only in their memory, and every connection needs it (``require_encryption``):
    another local user or process cannot join the cluster and have it run code.
    """
    from distributed.security import Security

    try:
        return Security.temporary()
    except ImportError as e:  # Security.temporary needs the cryptography package
        raise SweepRunError(
            f"the local Dask cluster runs with TLS, which needs the cryptography package ({e}): "
            "pip install cryptography"
        ) from None


def _start_local(workers: int):
    import logging

    import dask
    from distributed import Client, LocalCluster

    security = local_security()

    # one retry for a run whose worker died; no statistical profiler sampling the runs' stacks
    # every 10 ms (it slows a run by a few per cent and only feeds the dashboard's profile page)
    with dask.config.set({"distributed.scheduler.allowed-failures": 1, "distributed.worker.profile.enabled": False}):
        try:
            cluster = LocalCluster(
                n_workers=workers,
                threads_per_worker=1,
                processes=True,
                host="127.0.0.1",
                protocol="tls://",
                security=security,
                dashboard_address="127.0.0.1:0" if _dashboard_available() else None,
                silence_logs=logging.WARNING,
            )
        except Exception as e:  # distributed wraps every start-up failure in RuntimeError
            raise SweepRunError(f"could not start a local Dask cluster of {workers} workers: {e}") from None
        try:
            client = Client(cluster, security=security, set_as_default=False)
        except BaseException:
            cluster.close()
            raise
    return cluster, client


def _connect(address: str):
    """A client of the scheduler at ``address`` with the cluster's own security settings.

    ``distributed.security.Security()`` reads them from Dask's configuration
    (``distributed.comm.tls.*``, ``distributed.comm.require-encryption``; the environment
    variables ``DASK_DISTRIBUTED__COMM__TLS__CA_FILE`` and so on, or a YAML file in
    ``~/.config/dask``), the same settings the cluster's scheduler and workers are started with.
    """
    from distributed import Client
    from distributed.security import Security

    try:
        return Client(address, timeout="15s", security=Security(), set_as_default=False)
    except TypeError as e:  # a tls:// address without TLS settings: distributed wants an SSLContext
        raise SweepRunError(
            f"cannot connect to the Dask scheduler at {address}: it speaks TLS and no TLS credentials are "
            "configured (set distributed.comm.tls.ca-file, .client.cert and .client.key, e.g. as "
            f"DASK_DISTRIBUTED__COMM__TLS__CA_FILE=...): {e}"
        ) from None
    except (OSError, TimeoutError) as e:
        raise SweepRunError(f"cannot connect to the Dask scheduler at {address}: {e}") from None
    except ValueError as e:
        raise SweepError("--scheduler", [f"{address!r} is not a scheduler address (tcp://host:8786): {e}"]) from None


def _check_workers(client) -> dict[str, dict]:
    try:
        infos = client.run(worker_info)
    except ModuleNotFoundError as e:
        raise SweepRunError(
            f"the Dask workers cannot import this project ({e}); install it on every worker "
            f"(pip install quadcopter-cosim=={_project_version()})"
        ) from None
    except Exception as e:
        raise SweepRunError(f"asking the workers for their versions failed: {describe_error(e)}") from None
    if not infos:
        raise SweepRunError("the Dask cluster has no workers")
    mine = worker_info()
    bad = [
        f"{addr}: cosim {i['cosim']}, Python {i['python']}"
        for addr, i in infos.items()
        if i["cosim"] != mine["cosim"] or i["python"] != mine["python"]
    ]
    if bad:
        raise SweepRunError(
            f"workers differ from this driver (cosim {mine['cosim']}, Python {mine['python']}): " + "; ".join(bad)
        )
    return infos


def _warm_up_workers(client, addresses, bundle_ref, scenario: Scenario, token: str) -> list[str]:
    futures = [
        client.submit(
            warm_up,
            bundle_ref,
            scenario,
            workers=[a],
            allow_other_workers=False,
            pure=False,
            key=f"cosim-warm-up-{i}-{token}",
        )
        for i, a in enumerate(addresses)
    ]
    warnings = []
    for a, fut in zip(addresses, futures, strict=True):
        try:
            msg = fut.result()
        except Exception as e:
            msg = describe_error(e)
        if msg:
            warnings.append(f"warm-up on worker {a} failed: {msg}")
        fut.release()
    return warnings


def _kill_local_workers(cluster) -> None:
    """SIGKILL the worker processes of a local cluster (their runs' results are not wanted)."""
    import signal

    for nanny in list(getattr(cluster, "workers", {}).values()):
        pid = getattr(getattr(getattr(nanny, "process", None), "process", None), "pid", None)
        if pid:
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
