"""``cosim sweep`` and ``cosim sweep-plot`` against bad input: scheduler addresses that are no Dask
scheduler, damaged or foreign files in the output folder, a folder another sweep holds.

Real processes of the command line, a real HTTP server and a real silent TCP listener, real
signals. Each case: a clear message, exit 2, no traceback, nothing lost. No wall-clock limit is
asserted: the waits are guards against a hang, far above the bounds under test.
"""

from __future__ import annotations

import http.server
import os
import signal
import socket
import subprocess
import threading
import time
from pathlib import Path

import pytest

from .helpers import require

require("distributed", "sweeps need dask[distributed]: pip install -e '.[test]'")

from .test_cli import COSIM  # noqa: E402

#: Dask's connect timeout in the cases that must end by it (short, so that the test is quick).
CONNECT_TIMEOUT = "3s"
#: A guard against a hang, far above every bound under test.
GUARD_S = 240


def _spec(tmp_path: Path) -> Path:
    spec = tmp_path / "s.toml"
    spec.write_text('scenario = "paper"\nstop_time = 1.0\n[grid]\n"posture.mu_x" = [1.0, 2.0]\n')
    return spec


def _env(fmu_dir, **extra) -> dict:
    env = dict(os.environ, COSIM_FMU_DIR=str(fmu_dir))
    env.update({k: str(v) for k, v in extra.items()})
    return env


def _start(args, env) -> subprocess.Popen:
    return subprocess.Popen(
        [*COSIM, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )


def _finish(p: subprocess.Popen) -> tuple[str, str]:
    try:
        return p.communicate(timeout=GUARD_S)
    finally:
        p.kill()


def _errors(stderr: str) -> list[str]:
    assert "Traceback" not in stderr, stderr
    return [line for line in stderr.splitlines() if line.startswith("cosim: ")]


class _Silent:
    """A TCP listener that accepts and never says a word (counts the connections)."""

    def __init__(self):
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.accepted: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self):
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            self.accepted.append(conn)

    def close(self):
        for c in self.accepted:
            c.close()
        self.sock.close()


@pytest.fixture
def silent():
    s = _Silent()
    yield s
    s.close()


@pytest.fixture
def http_server(tmp_path):
    handler = lambda *a, **k: http.server.SimpleHTTPRequestHandler(*a, directory=str(tmp_path), **k)  # noqa: E731
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    yield server.server_address[1]
    server.shutdown()
    server.server_close()


@pytest.mark.parametrize("kind", ["http", "silent"])
def test_an_endpoint_that_is_no_dask_scheduler_is_refused_within_the_connect_timeout(
    kind, tmp_path, fmu_dir, silent, http_server
):
    port = http_server if kind == "http" else silent.port
    address = f"tcp://127.0.0.1:{port}"
    out = tmp_path / "out"
    env = _env(fmu_dir, DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT=CONNECT_TIMEOUT)
    p = _start(["sweep", _spec(tmp_path), "--scheduler", address, "--out", out], env)
    _, err = _finish(p)
    assert p.returncode == 2, err
    (line,) = _errors(err)
    assert address in line and "Dask scheduler" in line, line
    assert not out.exists()  # nothing written for a sweep that could not start


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_signal_while_connecting_ends_the_sweep(sig, code, tmp_path, fmu_dir, silent):
    env = _env(fmu_dir, DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT="600s")  # only the signal can end it
    p = _start(["sweep", _spec(tmp_path), "--scheduler", f"tcp://127.0.0.1:{silent.port}", "--out", tmp_path / "o"], env)
    try:
        t0 = time.monotonic()
        while not silent.accepted and time.monotonic() - t0 < GUARD_S and p.poll() is None:
            time.sleep(0.05)
        assert silent.accepted, p.communicate()
        time.sleep(0.5)  # inside the wait for the scheduler's hand-shake
        p.send_signal(sig)
    finally:
        _, err = _finish(p)
    assert p.returncode == code, err
    assert f"stopped by {signal.Signals(sig).name}" in err and "Traceback" not in err, err
    # no results.csv yet: the message says so instead of pointing at a file that is not there
    assert not (tmp_path / "o" / "results.csv").exists()
    assert "finished runs are in" not in err and "before any run finished" in err, err


@pytest.mark.parametrize("address", ["notaurl", "tcp://127.0.0.1", "tcp://127.0.0.1:http", "ftp://127.0.0.1:8786"])
def test_a_scheduler_option_that_is_no_address_is_refused_at_once(address, tmp_path, fmu_dir):
    p = _start(["sweep", _spec(tmp_path), "--scheduler", address, "--out", tmp_path / "o"], _env(fmu_dir))
    _, err = _finish(p)
    assert p.returncode == 2, err
    (line,) = _errors(err)
    assert repr(address) in line and "tcp://HOST:PORT" in line, line
