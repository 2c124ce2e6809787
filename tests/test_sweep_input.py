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


@pytest.mark.parametrize("kind", ["http", pytest.param("silent", marks=pytest.mark.slow)])  # one probe bound quick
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


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), pytest.param(signal.SIGINT, 130, marks=pytest.mark.slow)])
def test_a_signal_while_connecting_ends_the_sweep(sig, code, tmp_path, fmu_dir, silent):
    env = _env(fmu_dir, DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT="600s")  # only the signal can end it
    address = f"tcp://127.0.0.1:{silent.port}"
    p = _start(["sweep", _spec(tmp_path), "--scheduler", address, "--out", tmp_path / "o"], env)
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


@pytest.mark.parametrize(
    "address",
    [
        "notaurl",
        *(
            pytest.param(a, marks=pytest.mark.slow)
            for a in ("tcp://127.0.0.1", "tcp://127.0.0.1:http", "ftp://127.0.0.1:8786")
        ),
    ],
)
def test_a_scheduler_option_that_is_no_address_is_refused_at_once(address, tmp_path, fmu_dir):
    p = _start(["sweep", _spec(tmp_path), "--scheduler", address, "--out", tmp_path / "o"], _env(fmu_dir))
    _, err = _finish(p)
    assert p.returncode == 2, err
    (line,) = _errors(err)
    assert repr(address) in line and "tcp://HOST:PORT" in line, line


# --- the output folder and its files ------------------------------------------------------------

HEADER = "run_id,posture.mu_x,status,error\n"


def _in_process(*argv) -> int:
    """``cosim`` in this process (the sweep commands' parsers as the command line wires them)."""
    from cosim.cli import run_cli

    return run_cli([str(a) for a in argv])


def _one_error(capsys) -> str:
    err = capsys.readouterr().err
    lines = _errors(err)
    assert len(lines) == 1, err
    return lines[0]


@pytest.fixture
def no_cluster(monkeypatch):
    """Fail the test if a sweep starts a cluster or connects to one (the refusal comes first)."""
    import cosim.sweep.driver as driver

    def refuse(*a, **k):
        raise AssertionError("a cluster was started for a sweep that should have been refused")

    monkeypatch.setattr(driver, "_start_local", refuse)
    monkeypatch.setattr(driver, "_connect", refuse)


def _refused_resume(tmp_path, fmu_dir, capsys, out) -> str:
    """``cosim sweep --resume`` into ``out``, in process: exit 2 with one line (returned), and the
    folder's lock released (taken again here, and given back)."""
    from cosim.sweep.folder import hold

    code = _in_process("sweep", _spec(tmp_path), "--out", out, "--resume", "--fmu-dir", fmu_dir)
    line = _one_error(capsys)
    assert code == 2, line
    hold(out).release()  # a lock the refused sweep kept would refuse this
    return line


@pytest.mark.parametrize(
    "case, expected",
    [
        ("not-utf8", "UTF-8"),
        ("folder", "folder"),
        ("huge-field", "field"),
    ],
)
def test_resume_refuses_a_results_file_it_cannot_read(case, expected, tmp_path, fmu_dir, capsys, no_cluster):
    out = tmp_path / "out"
    out.mkdir()
    results = out / "results.csv"
    if case == "not-utf8":
        results.write_bytes(HEADER.encode() + b"run-1,1.0,ok,\xff\xfe caf\xe9\n")
    elif case == "folder":
        results.mkdir()
    else:
        results.write_text(HEADER + "run-1,1.0,failed," + "x" * 200_000 + "\n")
    before = results.read_bytes() if results.is_file() else None
    line = _refused_resume(tmp_path, fmu_dir, capsys, out)
    assert str(results) in line and expected in line, line
    assert (results.read_bytes() if results.is_file() else None) == before  # nothing lost


@pytest.mark.parametrize(
    "manifest, expected",
    [
        ("[1, 2]", "a JSON list"),
        ('{"parameters": 5}', '"parameters"'),
        ('{"parameters": "posture.mu_x"}', '"parameters"'),
        ('{"parameters": ', "not JSON"),
    ],
)
def test_resume_refuses_a_manifest_that_no_sweep_wrote(manifest, expected, tmp_path, fmu_dir, capsys, no_cluster):
    out = tmp_path / "out"
    out.mkdir()
    (out / "results.csv").write_text(HEADER + "run-1,1.0,ok,\n")
    (out / "sweep.json").write_text(manifest)
    line = _refused_resume(tmp_path, fmu_dir, capsys, out)
    assert str(out / "sweep.json") in line and expected in line, line
    assert "p, o, s, t" not in line  # a string is not listed letter by letter
    assert (out / "results.csv").read_text() == HEADER + "run-1,1.0,ok,\n"


def test_out_naming_a_regular_file_is_refused_before_any_cluster(tmp_path, fmu_dir, capsys, no_cluster):
    out = tmp_path / "notes.txt"
    out.write_text("precious")
    code = _in_process("sweep", _spec(tmp_path), "--out", out, "--fmu-dir", fmu_dir)
    line = _one_error(capsys)
    assert code == 2, line
    assert str(out) in line and "not a folder" in line, line
    assert out.read_text() == "precious"


def _full_fs_available(mnt: Path) -> bool:
    """A private mount namespace of an unprivileged user namespace (``unshare -r -m``) can mount a
    tmpfs here; the mount is seen by that process alone and goes with it."""
    import shutil

    if shutil.which("unshare") is None:
        return False
    probe = subprocess.run(
        ["unshare", "-r", "-m", "sh", "-c", f"mount -t tmpfs -o size=16k tmpfs '{mnt}'"],
        capture_output=True,
        timeout=GUARD_S,
    )
    return probe.returncode == 0


def test_a_full_output_file_system_is_refused_before_any_cluster(tmp_path, fmu_dir, silent):
    """A tmpfs of 16 kB, filled, mounted on a folder in tmp_path in a mount namespace of the
    command's own (no root needed, nothing outside tmp_path touched). The sweep is pointed at a
    silent scheduler: refused first, it never connects."""
    mnt = tmp_path / "full"
    mnt.mkdir()
    if not _full_fs_available(mnt):
        pytest.skip("unshare -r -m cannot mount a tmpfs here (no user namespaces)")
    out = mnt / "out"
    scheduler = f"tcp://127.0.0.1:{silent.port}"
    command = " ".join(f"'{a}'" for a in [*COSIM, "sweep", _spec(tmp_path), "--out", out, "--scheduler", scheduler])
    script = (
        f"mount -t tmpfs -o size=16k tmpfs '{mnt}' && "
        f"(head -c 1048576 /dev/zero > '{mnt}/filler' 2>/dev/null; true) && exec {command}"
    )
    p = subprocess.Popen(
        ["unshare", "-r", "-m", "sh", "-c", script],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(fmu_dir, DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT=CONNECT_TIMEOUT),
    )
    _, err = _finish(p)
    assert p.returncode == 2, err
    (line,) = _errors(err)
    assert str(out) in line and "No space left on device" in line, line
    assert not silent.accepted  # refused before any connection to a cluster
    assert not out.exists()  # the mount went with the process; nothing was left in tmp_path


def test_sweep_plot_refuses_a_results_file_it_cannot_read(tmp_path, capsys):
    cases = {"folder": None, "damaged": HEADER.encode() + b"run-1,1.0,ok,\xff\n", "manifest": None}
    for name, data in cases.items():
        d = tmp_path / name
        d.mkdir()
        if name == "folder":
            (d / "results.csv").mkdir()
        elif name == "damaged":
            (d / "results.csv").write_bytes(data)
        else:
            (d / "results.csv").write_text(HEADER + "run-1,1.0,ok,\n")
            (d / "sweep.json").write_text("[1]")
        before = sorted(p.name for p in d.iterdir())
        code = _in_process("sweep-plot", d)
        line = _one_error(capsys)
        assert code == 2, (name, line)
        assert str(d) in line, line
        assert sorted(p.name for p in d.iterdir()) == before  # no figure, nothing removed


# --- one sweep per output folder -----------------------------------------------------------------


def test_a_second_sweep_into_a_busy_folder_is_refused_until_the_first_is_gone(tmp_path, fmu_dir, silent):
    out = tmp_path / "out"
    first = _start(
        ["sweep", _spec(tmp_path), "--scheduler", f"tcp://127.0.0.1:{silent.port}", "--out", out],
        _env(fmu_dir, DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT="600s"),  # waits, holding the folder
    )
    try:
        t0 = time.monotonic()
        while not silent.accepted and time.monotonic() - t0 < GUARD_S and first.poll() is None:
            time.sleep(0.05)
        assert silent.accepted, first.communicate()
        second = _start(["sweep", _spec(tmp_path), "--out", out, "--workers", "1"], _env(fmu_dir))
        _, err = _finish(second)
        assert second.returncode == 2, err
        (line,) = _errors(err)
        assert str(out) in line and f"process {first.pid}" in line and "sweep" in line, line
        assert "local cluster" not in err
    finally:
        first.kill()  # SIGKILL: the kernel releases the lock
        first.communicate()
    third = _start(
        ["sweep", _spec(tmp_path), "--scheduler", f"tcp://127.0.0.1:{silent.port}", "--out", out],
        _env(fmu_dir, DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT=CONNECT_TIMEOUT),
    )
    _, err = _finish(third)
    assert third.returncode == 2 and "is not a Dask scheduler" in err, err  # past the lock this time


def test_a_random_key_with_bad_bounds_is_the_only_problem_named():
    from cosim.sweep import SweepError, spec_from_dict

    with pytest.raises(SweepError) as bad:
        spec_from_dict({"scenario": "paper", "random": {"n": 2, "posture.mu_x": [5.0, 1.0]}})
    assert any("low must be <= high" in p for p in bad.value.problems), bad.value.problems
    assert not any("no parameter to draw" in p for p in bad.value.problems), bad.value.problems
    with pytest.raises(SweepError) as empty:  # a [random] table without any key still says so
        spec_from_dict({"scenario": "paper", "random": {"n": 2}})
    assert any("no parameter to draw" in p for p in empty.value.problems), empty.value.problems


def test_a_disk_that_fills_during_the_sweep_ends_it_with_the_rows_written_so_far(tmp_path, fmu_dir):
    """The tmpfs is filled once the first row is in results.csv; the rows after it are appended
    until the file's last page is full, then the disk is full for results.csv too."""
    mnt = tmp_path / "full"
    mnt.mkdir()
    if not _full_fs_available(mnt):
        pytest.skip("unshare -r -m cannot mount a tmpfs here (no user namespaces)")
    spec = tmp_path / "many.toml"
    values = [1.0 + i / 10 for i in range(40)]
    spec.write_text(f'scenario = "paper"\nstop_time = 0.2\n[grid]\n"posture.mu_x" = {values}\n')
    out = mnt / "out"
    command = " ".join(f"'{a}'" for a in [*COSIM, "sweep", spec, "--out", out, "--workers", "1"])
    results = out / "results.csv"
    script = (
        f"mount -t tmpfs -o size=256k tmpfs '{mnt}' || exit 99; "
        f"(while ! grep -q ',ok,' '{results}' 2>/dev/null; do sleep 0.05; done; "
        f"head -c 1048576 /dev/zero > '{mnt}/filler' 2>/dev/null) & "
        f"{command}; echo \"exit=$?\"; cat '{results}'"
    )
    p = subprocess.Popen(
        ["unshare", "-r", "-m", "sh", "-c", script],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(fmu_dir),
    )
    stdout, err = _finish(p)
    assert "exit=2" in stdout, (stdout, err)
    (line,) = [e for e in _errors(err) if "cannot write" in e]
    assert str(results) in line and "No space left on device" in line, line
    table = stdout.split("exit=2", 1)[1].strip().splitlines()
    assert table[0].startswith("run_id,posture.mu_x,status,error") and len(table) >= 3, table
    widths = {row.count(",") for row in table[:-1]}  # every row but a last one cut off is whole
    assert len(widths) == 1, table


def test_a_worker_address_is_refused_as_no_scheduler():
    from distributed import LocalCluster

    from cosim.sweep import SweepError
    from cosim.sweep.cluster import _connect

    with LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, host="127.0.0.1", protocol="tcp://", dashboard_address=None
    ) as c:
        (worker,) = c.scheduler_info["workers"]
        with pytest.raises(SweepError) as e:
            _connect(worker)
        (line,) = e.value.problems
        assert worker in line and "'Worker' answers there, not the scheduler" in line, line
        client = _connect(c.scheduler_address)  # the scheduler itself passes
        client.close()


def test_a_connect_timeout_that_is_no_duration_is_named():
    import dask

    from cosim.sweep import SweepError
    from cosim.sweep.cluster import _connect

    with dask.config.set({"distributed.comm.timeouts.connect": "soon"}), pytest.raises(SweepError) as e:
        _connect("tcp://127.0.0.1:8786")
    (problem,) = e.value.problems
    line = f"{e.value.source}: {problem}"  # as the command prints it
    assert "distributed.comm.timeouts.connect" in line and "'soon'" in line and "10s" in line, line
