"""The Dask cluster: a local one (TLS on 127.0.0.1) or an existing one, its workers checked and warmed up."""

from __future__ import annotations

import math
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


#: The schemes whose host and port are tried with a plain socket first (refused: nothing listens).
_SOCKET_SCHEMES = ("tcp", "tls")
_EXPECTED = "expected tcp://HOST:PORT or tls://HOST:PORT, e.g. tcp://10.0.0.5:8786"


def connect_timeout() -> float:
    """Seconds to reach a scheduler and hear its answer: Dask's ``distributed.comm.timeouts.connect``
    (30 s unless configured, e.g. ``DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT=10s``)."""
    import dask
    from dask.utils import parse_timedelta

    raw = dask.config.get("distributed.comm.timeouts.connect")
    try:
        seconds = float(parse_timedelta(raw, default="seconds"))
    except (ValueError, TypeError, KeyError):
        seconds = math.nan
    if not (math.isfinite(seconds) and seconds > 0):
        raise SweepError(
            "distributed.comm.timeouts.connect",
            [
                f"{raw!r} is not a duration > 0 (Dask's connect timeout), e.g. DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT=10s"
            ],
        )
    return seconds


def check_address(address: str) -> tuple[str, str, int]:
    """``(scheme, host, port)`` of a scheduler address; :class:`SweepError` (exit 2) for anything else."""
    from distributed.comm import registry
    from distributed.comm.addressing import parse_address, parse_host_port

    try:
        scheme, loc = parse_address(address)
        host, port = parse_host_port(loc)
        registry.get_backend(scheme)
    except (ValueError, TypeError) as e:
        raise SweepError("--scheduler", [f"{address!r} is not a scheduler address ({e}); {_EXPECTED}"]) from None
    if not host or not 0 < port < 65536 or scheme == "inproc":
        raise SweepError("--scheduler", [f"{address!r} is not a scheduler address; {_EXPECTED}"])
    return scheme, host, port


def _connect(address: str):
    """A client of the scheduler at ``address`` with the cluster's own security settings.

    ``distributed.security.Security()`` reads them from Dask's configuration
    (``distributed.comm.tls.*``, ``distributed.comm.require-encryption``; the environment
    variables ``DASK_DISTRIBUTED__COMM__TLS__CA_FILE`` and so on, or a YAML file in
    ``~/.config/dask``), the same settings the cluster's scheduler and workers are started with.
    The endpoint is first asked who it is (:func:`_probe`), within :func:`connect_timeout`: Dask's
    own client waits for a hand-shake without a bound, and reads whatever a foreign server sends
    as the length of a message.
    """
    from distributed import Client
    from distributed.security import Security

    scheme, host, port = check_address(address)
    timeout = connect_timeout()
    security = Security()
    try:
        _probe(address, scheme, host, port, security, timeout)
        return Client(address, timeout=timeout, security=security, set_as_default=False)
    except TypeError as e:  # a tls:// address without TLS settings: distributed wants an SSLContext
        raise SweepRunError(
            f"cannot connect to the Dask scheduler at {address}: it speaks TLS and no TLS credentials are "
            "configured (set distributed.comm.tls.ca-file, .client.cert and .client.key, e.g. as "
            f"DASK_DISTRIBUTED__COMM__TLS__CA_FILE=...): {e}"
        ) from None
    except (OSError, TimeoutError) as e:
        raise SweepRunError(f"cannot connect to the Dask scheduler at {address}: {e}") from None


def _probe(address: str, scheme: str, host: str, port: int, security, timeout: float) -> None:
    """Make sure a Dask scheduler answers at ``address`` within ``timeout`` seconds.

    Raises OSError when nothing accepts connections there (the sweep failed, exit 1) and
    :class:`SweepError` when something does that is no Dask scheduler (bad input, exit 2). The
    exchange runs on a daemon thread of its own, so that a signal ends the wait at once and a
    silent endpoint cannot keep the process.
    """
    import asyncio
    import socket
    import threading

    if scheme in _SOCKET_SCHEMES:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    outcome: list = []
    done = threading.Event()

    def exchange():
        try:
            outcome.append(("reply", _identity(address, security.get_connection_args("client"), timeout)))
        except BaseException as e:  # reported on the main thread
            outcome.append(("error", e))
        done.set()

    threading.Thread(target=exchange, name="cosim-scheduler-probe", daemon=True).start()
    done.wait(timeout + 5)  # the exchange has its own bound; this one only guards against a stuck thread
    kind, value = outcome[0] if outcome else ("error", TimeoutError())
    if kind == "reply" and isinstance(value, dict) and value.get("type") == "Scheduler":
        return
    if kind == "error":
        if isinstance(value, TypeError):
            raise value  # no TLS credentials for a tls:// address (the caller says so)
        if isinstance(value, OSError) and str(value).startswith("Timed out trying to connect"):
            raise value  # it stopped accepting connections after the first try
        if not isinstance(value, Exception):
            raise value
    if kind == "error" and isinstance(value, (TimeoutError, asyncio.TimeoutError)):
        what = (
            f"something accepts connections there but sent no Dask answer within {timeout:g} s "
            "(distributed.comm.timeouts.connect)"
        )
    elif kind == "reply" and isinstance(value, dict) and isinstance(value.get("type"), str):
        what = f"a Dask {value['type'][:40]!r} answers there, not the scheduler"
    elif kind == "error" and type(value).__name__ == "CommClosedError":
        what = "something accepts connections there but closed them without a Dask answer"
    else:
        what = f"something answers there, but not in Dask's protocol ({type(value).__name__})"
    raise SweepError(
        "--scheduler",
        [f"{address} is not a Dask scheduler: {what}; expected the address a running 'dask scheduler' prints"],
    )


def _identity(address: str, connection_args: dict, timeout: float):
    """The endpoint's answer to Dask's ``identity`` request, within ``timeout`` seconds in all."""
    import asyncio

    from distributed.comm import connect

    async def ask():
        comm = await connect(address, timeout=timeout, **connection_args)
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            comm.abort()

    async def bounded():
        return await asyncio.wait_for(ask(), timeout)

    return asyncio.run(bounded())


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
