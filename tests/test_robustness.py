"""Logs are never corrupted or destroyed, every command stops cleanly, bad paths get clear errors.

One test (or a few) per numbered item of the issue; each reproduces the case first (it fails on
the code before the fix). Real FMUs, real MCAP files read back by mcap's readers, a real Dask
scheduler. No wall-clock durations are asserted; waits are bounded with generous timeouts.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
from mcap.reader import make_reader

from cosim.log.files import partial_path
from cosim.log.reader import DamagedLogWarning, read_topics, summary_info

from .test_cli import COSIM, cosim
from .test_reliability import _log_messages, faulty_fmus, faulty_system  # noqa: F401 (fixture)

pytestmark = pytest.mark.slow


def _env(fmu_dir=None, **extra):
    env = dict(os.environ)
    if fmu_dir is not None:
        env["COSIM_FMU_DIR"] = str(fmu_dir)
    env.update({k: str(v) for k, v in extra.items()})
    return env


def _start(args, *, fmu_dir=None, cwd=None, env=None, **popen):
    return subprocess.Popen(
        [*COSIM, *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
        env=env or _env(fmu_dir),
        **popen,
    )


def _run(args, *, fmu_dir=None, cwd=None, env=None, timeout=600, **kw):
    return subprocess.run(
        [*COSIM, *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env or _env(fmu_dir),
        timeout=timeout,
        **kw,
    )


def _wait_for(predicate, timeout=120.0, what="condition"):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def _grown(path, size=50_000):
    return lambda: path.exists() and path.stat().st_size > size


def _one_line_error(stderr: str) -> None:
    assert "Traceback" not in stderr, stderr
    errors = [line for line in stderr.splitlines() if line.startswith("cosim: ") and "warning" not in line]
    assert errors, stderr


def _indexed_messages(path) -> int:
    """Every message of a finished log through the indexed reader, each decoded as JSON."""
    n = 0
    with open(path, "rb") as f:
        for _, _, m in make_reader(f).iter_messages():
            json.loads(m.data)
            n += 1
    return n


@pytest.fixture(scope="module")
def small_log(tmp_path_factory, fmu_dir):
    """A finished 10 s paper log (one chunk per simulated second)."""
    log = tmp_path_factory.mktemp("small") / "v.mcap"
    r = cosim("run", "paper", "--stop-time", "10", "--out", log, "--no-plot", fmu_dir=fmu_dir)
    assert r.returncode == 0, r.stderr
    return log


# -- 1. two writers of one log ---------------------------------------------------------------


def test_second_writer_of_the_same_log_fails_at_once_naming_the_other_process(tmp_path, fmu_dir):
    log = tmp_path / "logs" / "paper.mcap"  # the default log of the scenario, run from tmp_path
    first = _start(["run", "paper", "--no-plot"], fmu_dir=fmu_dir, cwd=tmp_path)
    try:
        _wait_for(_grown(partial_path(log)), what="the first run's log")
        second = _run(["run", "paper", "--no-plot", "--stop-time", "1"], fmu_dir=fmu_dir, cwd=tmp_path, timeout=120)
        assert second.returncode == 2, second.stderr
        _one_line_error(second.stderr)
        assert "logs/paper.mcap" in second.stderr and f"process {first.pid}" in second.stderr
        first.send_signal(signal.SIGINT)
        _, err = first.communicate(timeout=60)
    finally:
        first.kill()
    assert first.returncode == 130, err
    info = summary_info(log)
    assert info["complete"] and info["damaged"] == 0
    # the finished log is one run's, whole: every message decodes through the index
    assert _indexed_messages(log) == sum(info["topics"].values())
    assert not partial_path(log).exists()


@pytest.mark.parametrize("out", [False, True])
def test_second_writer_is_refused_before_its_run_is_resolved(tmp_path, fmu_dir, out):
    """The claim comes before the build check and the FMUs' validation (seconds): the second run,
    given an empty FMU folder, is refused without building anything into it."""
    log = tmp_path / ("mine.mcap" if out else "logs/paper.mcap")
    where = ["--out", log] if out else []
    first = _start(["run", "paper", "--no-plot", *where], fmu_dir=fmu_dir, cwd=tmp_path)
    empty = tmp_path / "no-fmus-yet"
    empty.mkdir()
    try:
        _wait_for(_grown(partial_path(log)), what="the first run's log")
        again = ["--out", log, "--force"] if out else []
        second = _run(
            ["run", "paper", "--no-plot", *again, "--fmu-dir", empty], fmu_dir=fmu_dir, cwd=tmp_path, timeout=120
        )
    finally:
        first.kill()
        first.communicate(timeout=60)
    assert second.returncode == 2 and f"process {first.pid}" in second.stderr, second.stderr
    assert list(empty.iterdir()) == [] and "build" not in second.stderr, second.stderr


def test_a_finished_log_is_never_replaced_half_written(tmp_path, fmu_dir, small_log):
    log = tmp_path / "keep.mcap"
    shutil.copy(small_log, log)
    before = log.read_bytes()
    t0 = time.time_ns()
    p = _start(["run", "paper", "--out", log, "--force", "--no-plot"], fmu_dir=fmu_dir)
    partial = partial_path(log)
    try:
        # written by the new run (not merely the old file still there), and past its first chunk
        _wait_for(
            lambda: partial.exists() and partial.stat().st_mtime_ns > t0 and partial.stat().st_size > 50_000,
            what="the second run's log",
        )
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=30)
    finally:
        p.kill()
    assert log.read_bytes() == before  # the finished log is untouched
    assert summary_info(partial_path(log))["topics"]["/plant/outputs"] > 0  # the killed run's, recoverable


def test_the_log_has_its_header_on_disk_at_once(tmp_path, faulty_fmus):  # noqa: F811
    """A kill right after the recorder starts leaves an MCAP file, not 0 bytes (item 9)."""
    ssd = faulty_system(tmp_path, faulty_fmus, mode="sleep", fault_time=0.0, stop=1.0)
    log = tmp_path / "early.mcap"
    p = _start(["run", ssd, "--out", log, "--no-plot"], fmu_dir=tmp_path)
    try:
        _wait_for(lambda: partial_path(log).exists() and partial_path(log).stat().st_size > 0, what="the header")
        time.sleep(0.5)
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=30)
    finally:
        p.kill()
    r = cosim("info", partial_path(log))  # MCAP: unfinished, or finished by the log writer meanwhile
    unfinished = "NOT finished" in r.stdout
    assert r.returncode == (5 if unfinished else 0) and (unfinished or "complete" in r.stdout), r.stderr


# -- 2. recover onto its own source ----------------------------------------------------------


@pytest.mark.parametrize("link", ["symlink", "hardlink"])
def test_recover_refuses_a_destination_that_is_the_source(tmp_path, small_log, link):
    src = tmp_path / "v.mcap"
    shutil.copy(small_log, src)
    before = src.read_bytes()
    dst = tmp_path / "link.mcap"
    (os.symlink if link == "symlink" else os.link)(src, dst)
    r = cosim("recover", src, "--out", dst, "--force")
    assert r.returncode == 2, r.stderr
    _one_line_error(r.stderr)
    assert "must not overwrite the original" in r.stderr
    assert src.read_bytes() == before


def test_recover_of_a_non_mcap_file_leaves_an_existing_destination_alone(tmp_path, small_log):
    good = tmp_path / "good.mcap"
    shutil.copy(small_log, good)
    before = good.read_bytes()
    bad = tmp_path / "notes.txt"
    bad.write_text("not a log\n")
    r = cosim("recover", bad, "--out", good, "--force")
    assert r.returncode == 2 and "not an MCAP file" in r.stderr
    assert good.read_bytes() == before


def test_recover_of_a_non_mcap_file_leaves_nothing_and_says_the_same_again(tmp_path):
    """`cosim recover README.md` left a 0-byte file; the retry said 'exists'."""
    readme = tmp_path / "README.md"
    readme.write_text("# a readme\n")
    for _ in range(2):
        r = cosim("recover", readme)
        assert r.returncode == 2 and "not an MCAP file" in r.stderr, r.stderr
        assert sorted(p.name for p in tmp_path.iterdir()) == ["README.md"]


def test_recover_into_a_missing_folder_is_one_line(tmp_path, small_log):
    r = cosim("recover", small_log, "--out", tmp_path / "missing" / "x.mcap")
    assert r.returncode == 2
    _one_line_error(r.stderr)
    assert f"cannot write {tmp_path / 'missing' / 'x.mcap'}" in r.stderr


# -- 3. a damaged chunk ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def damaged(tmp_path_factory, small_log):
    """(damaged copy of the 10 s log, messages in the damaged chunk, all messages, chunks)."""
    from mcap.stream_reader import StreamReader, breakup_chunk

    path = tmp_path_factory.mktemp("damaged") / "flipped.mcap"
    shutil.copy(small_log, path)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        third = chunks[2]
        f.seek(third.chunk_start_offset)
        chunk = next(StreamReader(f, skip_magic=True, emit_chunks=True).records)
        lost = sum(1 for r in breakup_chunk(chunk) if type(r).__name__ == "Message")
    total = summary.statistics.message_count
    data = bytearray(path.read_bytes())
    data[third.chunk_start_offset + third.chunk_length // 2] ^= 0x10  # one bit, inside the compressed data
    path.write_bytes(bytes(data))
    return path, lost, total, len(chunks)


def test_info_says_damaged_with_the_count(damaged):
    path, _, _, n_chunks = damaged
    assert n_chunks >= 10
    r = cosim("info", path)
    assert r.returncode == 6
    assert f"DAMAGED: 1 of {n_chunks} chunks" in r.stdout
    info = json.loads(cosim("info", path, "--json").stdout)
    assert info["damaged"] == 1 and info["chunks"] == n_chunks and info["complete"]


def test_recover_skips_the_damaged_chunk_and_keeps_every_intact_one(tmp_path, damaged):
    path, lost, total, _ = damaged
    out = tmp_path / "fixed.mcap"
    r = cosim("recover", path, "--out", out)
    assert r.returncode == 0, r.stderr
    assert "damaged" in r.stderr and "1 damaged chunk(s) skipped" in r.stdout
    assert _indexed_messages(out) == total - lost
    assert summary_info(out)["damaged"] == 0


def test_plot_and_readers_keep_every_intact_chunk_and_warn(tmp_path, damaged, small_log):
    path, lost, total, _ = damaged
    with pytest.warns(DamagedLogWarning, match="1 damaged chunk skipped"):
        series = read_topics(path, ["/plant/outputs"])
    intact = len(read_topics(small_log, ["/plant/outputs"])["/plant/outputs"])
    n = len(series["/plant/outputs"])
    assert intact * 0.85 < n < intact  # one chunk of about eleven is lost, no more
    r = cosim("plot", path, "--out", tmp_path / "fig")
    assert r.returncode == 0 and "warning" in r.stderr and "damaged" in r.stderr, r.stderr


def test_replay_reads_every_intact_chunk(damaged):
    from cosim.live.replay import _messages, _open_log

    path, lost, total, _ = damaged
    f, summary, *_ = _open_log(path)
    with f:
        n = sum(1 for _ in _messages(f, summary))
    assert n == total - lost


# -- 4. one signal stops every command ---------------------------------------------------------


def _fifo(tmp_path, name="pipe.mcap"):
    path = tmp_path / name
    os.mkfifo(path)
    return path


# The log readers (info, plot, recover) no longer open a FIFO, where they used to block: they
# refuse it at once by what it is (tests/test_log_commands.py).
@pytest.mark.parametrize(
    "command",
    [
        ("check", "--set", "plant.substeps=1500"),  # slow but bounded: about 1 min of linearizing
    ],
    ids=["check"],
)
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_one_signal_stops_commands_that_read_or_compute(tmp_path, fmu_dir, command, sig, code):
    fifo = _fifo(tmp_path)
    args = [a.format(fifo=fifo, tmp=tmp_path) for a in command]
    p = _start(args, fmu_dir=fmu_dir)
    try:
        time.sleep(4.0)  # in the check's linearization
        assert p.poll() is None, p.communicate()
        p.send_signal(sig)
        _, err = p.communicate(timeout=30)
    finally:
        p.kill()
    assert p.returncode == code, err
    assert "Traceback" not in err and signal.Signals(sig).name in err


def test_one_signal_stops_a_sweep_and_keeps_its_rows(tmp_path, fmu_dir):
    spec = tmp_path / "s.toml"
    spec.write_text('scenario = "paper"\nstop_time = 4.0\n[grid]\n"posture.mu_x" = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]\n')
    out = tmp_path / "out"
    p = _start(["sweep", spec, "--out", out, "--workers", "1", "--fmu-dir", fmu_dir], fmu_dir=fmu_dir)
    results = out / "results.csv"
    try:
        _wait_for(lambda: results.exists() and len(results.read_text().splitlines()) >= 2, 300, "a first row")
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 130, err
    assert "Traceback" not in err and "--resume continues" in err
    rows = results.read_text().splitlines()
    assert 2 <= len(rows) < 7 and all(r.count(",") == rows[0].count(",") for r in rows)


def test_a_step_that_does_not_return_is_abandoned_and_the_log_finished(tmp_path, faulty_fmus):  # noqa: F811
    ssd = faulty_system(tmp_path, faulty_fmus, mode="sleep", fault_time=1.5, stop=10.0, sleep=600.0)
    log = tmp_path / "hung.mcap"
    p = _start(["run", ssd, "--out", log, "--no-plot"], fmu_dir=tmp_path)
    try:
        _wait_for(_grown(partial_path(log), 1000), what="the log")
        time.sleep(2.0)  # the FMU now sleeps inside its step at t = 1.5 s (the first second is on disk)
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=30)
    finally:
        p.kill()
    assert p.returncode == 143, err
    assert "'faulty' did not return from its step" in err and "abandoned" in err and "Traceback" not in err
    info = summary_info(log)
    assert info["complete"] and 1.4e9 < info["end_ns"] < 2e9
    assert any("abandoned" in m for m in _log_messages(log))


def _maps(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/maps") as f:
            return f.read()
    except OSError:
        return ""


def test_a_signal_right_at_the_start_is_no_traceback(tmp_path, fmu_dir):
    """A signal while the command's modules load (numpy being imported) is no traceback.

    The interpreter's own start-up before cosim's main runs (site, about 50 ms; 0.2 s on a
    loaded machine) is Python's and out of reach.
    """
    p = _start(["run", "paper", "--no-log"], fmu_dir=fmu_dir)
    try:
        t0 = time.monotonic()
        while "_multiarray_umath" not in _maps(p.pid) and p.poll() is None and time.monotonic() - t0 < 60:
            time.sleep(0.002)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 130, err
    assert "Traceback" not in err


# -- 5. the pre-run check ------------------------------------------------------------------------


def test_check_and_run_reject_substeps_zero(fmu_dir):
    for command in (["check"], ["run", "paper", "--no-log"]):
        r = cosim(*command, "--set", "plant.substeps=0", fmu_dir=fmu_dir)
        assert r.returncode == 2, r.stderr
        _one_line_error(r.stderr)
        assert "substeps" in r.stderr and ">= 1" in r.stderr


def test_the_check_bounds_its_work(tmp_path, fmu_dir):
    r = _run(["check", "--set", "plant.substeps=100000000"], fmu_dir=fmu_dir, timeout=120)
    assert r.returncode == 2 and "skipped" in r.stderr and "Traceback" not in r.stderr
    tiny = tmp_path / "tiny.toml"
    tiny.write_text('name = "tiny"\nstop_time = 1.0\n[step_sizes]\nplant = 1e-9\n')
    r = _run(["check", tiny], fmu_dir=fmu_dir, timeout=120)
    assert r.returncode == 2 and "skipped" in r.stderr and "Traceback" not in r.stderr


def _system_with(tmp_path, fmu_dir, plant: Path) -> Path:
    text = (fmu_dir / "quadcopter.ssd").read_text()
    for name in ("Trajectory", "PostureController", "AttitudeController"):
        text = text.replace(f'source="{name}.fmu"', f'source="{fmu_dir / name}.fmu"')
    text = text.replace('source="QuadcopterPlant.fmu"', f'source="{plant}"')
    ssd = tmp_path / f"with-{plant.stem}.ssd"
    ssd.write_text(text)
    return ssd


def _rezip(src: Path, dst: Path, *, drop: str = "", replace: dict | None = None) -> Path:
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            if drop and item.filename.startswith(drop):
                continue
            data = (replace or {}).get(item.filename, zin.read(item.filename))
            zout.writestr(item, data)
    return dst


@pytest.mark.parametrize("kind", ["not-a-zip", "bad-xml", "no-linux-binary"])
def test_a_corrupt_fmu_is_one_line_exit_2(tmp_path, fmu_dir, kind):
    plant = tmp_path / "QuadcopterPlant.fmu"
    if kind == "not-a-zip":
        plant.write_bytes(b"PK\x03\x04 this is not a zip archive")
    elif kind == "bad-xml":
        _rezip(fmu_dir / "QuadcopterPlant.fmu", plant, replace={"modelDescription.xml": b"<fmiModelDescription <<"})
    else:
        _rezip(fmu_dir / "QuadcopterPlant.fmu", plant, drop="binaries/linux64/")
    ssd = _system_with(tmp_path, fmu_dir, plant)
    for command in (["check", ssd], ["run", ssd, "--no-log"]):
        r = cosim(*command)
        assert r.returncode == 2, (command, r.returncode, r.stderr)
        _one_line_error(r.stderr)
        assert "QuadcopterPlant.fmu" in r.stderr
    if kind == "no-linux-binary":
        assert "no binary for this platform" in r.stderr


# -- 6. unwritable and full outputs -----------------------------------------------------------


@pytest.mark.parametrize("where", ["proc", "under-a-file", "a-folder"])
def test_an_unwritable_log_is_one_line_exit_2(tmp_path, fmu_dir, where):
    if where == "proc":
        out = Path("/proc/cosim-test/x.mcap")
    elif where == "under-a-file":
        (tmp_path / "file").write_text("x")
        out = tmp_path / "file" / "x.mcap"
    else:
        out = tmp_path / "dir.mcap"
        out.mkdir()
    r = cosim("run", "paper", "--stop-time", "0.1", "--out", out, "--force", "--no-plot", fmu_dir=fmu_dir)
    assert r.returncode == 2, r.stderr
    _one_line_error(r.stderr)
    assert "cannot write" in r.stderr


def test_figures_folder_that_is_a_file_is_caught_before_the_run(tmp_path, fmu_dir):
    (tmp_path / "f_figures").write_text("in the way")
    r = cosim("run", "paper", "--stop-time", "0.1", "--out", tmp_path / "f.mcap", fmu_dir=fmu_dir)
    assert r.returncode == 2
    _one_line_error(r.stderr)
    assert "f_figures" in r.stderr and not (tmp_path / "f.mcap").exists()


def test_a_full_disk_is_one_line_exit_1_and_keeps_what_was_written(tmp_path, fmu_dir):
    """RLIMIT_FSIZE makes the file system refuse writes past 1.5 MB, as a full disk would."""
    log = tmp_path / "full.mcap"

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # write() then fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (1_500_000, 1_500_000))

    r = _run(["run", "paper", "--stop-time", "20", "--out", log, "--no-plot"], fmu_dir=fmu_dir, preexec_fn=limit)
    assert r.returncode == 1, r.stderr
    _one_line_error(r.stderr)
    assert f"cannot write {log}: File too large" in r.stderr
    partial = partial_path(log)
    assert str(partial) in r.stderr and not log.exists()
    assert summary_info(partial)["topics"]["/plant/outputs"] > 1000  # what reached the disk is readable


# -- 7. temporary files and archive size ------------------------------------------------------


@pytest.mark.parametrize("system", ["quadcopter.ssd", "quadcopter.ssp"])
def test_a_run_leaves_no_temporary_files(tmp_path, fmu_dir, system):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = _env(fmu_dir, TMPDIR=tmp)
    r = _run(["run", fmu_dir / system, "--stop-time", "0.1", "--no-log"], env=env)
    assert r.returncode == 0, r.stderr
    r = _run(["run", fmu_dir / system, "--stop-time", "0.1", "--no-log", "--set", "posture.mu_x=1e-6"], env=env)
    assert r.returncode == 1, r.stderr  # after a failed run too
    assert list(tmp.iterdir()) == []


def test_a_signal_leaves_no_temporary_files(tmp_path, fmu_dir):
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    # a long run, so that the signal lands in it however fast the machine flies (60 s take about 3 s)
    p = _start(["run", fmu_dir / "quadcopter.ssp", "--no-log", "--stop-time", "600"], env=_env(fmu_dir, TMPDIR=tmp))
    try:
        _wait_for(lambda: any(tmp.iterdir()), what="the extracted FMUs")
        time.sleep(3.0)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 130, err
    assert list(tmp.iterdir()) == []


def test_an_archive_that_expands_beyond_the_cap_is_refused(tmp_path, fmu_dir):
    bomb = tmp_path / "bomb.ssp"
    shutil.copy(fmu_dir / "quadcopter.ssp", bomb)
    with zipfile.ZipFile(bomb, "a", zipfile.ZIP_DEFLATED) as z:
        z.writestr("resources/zeros.bin", b"\0" * 30_000_000)  # 30 MB in about 30 kB
    assert bomb.stat().st_size < (fmu_dir / "quadcopter.ssp").stat().st_size + 100_000
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    r = _run(["run", bomb, "--no-log"], env=_env(fmu_dir, TMPDIR=tmp, COSIM_MAX_EXTRACT="20M"))
    assert r.returncode == 2, r.stderr
    _one_line_error(r.stderr)
    assert "cap of 20 MB" in r.stderr and "COSIM_MAX_EXTRACT" in r.stderr
    assert list(tmp.iterdir()) == []


# -- 8. the local Dask cluster -------------------------------------------------------------------


_INTRUDER = """
import sys
from distributed import Client
from distributed.security import Security

address, kind = sys.argv[1], sys.argv[2]
kwargs = {"none": {}, "other-tls": {"security": Security.temporary()}}.get(kind, {})
if kind == "plain-tcp":
    address = address.replace("tls://", "tcp://")
try:
    Client(address, timeout="3s", set_as_default=False, **kwargs).close()
except (OSError, TimeoutError, TypeError, AssertionError) as e:
    print("refused", type(e).__name__)
else:
    print("admitted")
"""


def test_the_local_cluster_admits_only_its_own_clients(tmp_path):
    """Each intruder tries from a process of its own, with a time limit: a refused
    distributed.Client can deadlock its process when it is garbage-collected (its loop runner
    stops from inside a thread's start), and that must not hang the test session."""
    from cosim.sweep.cluster import _start_local

    cluster, client = _start_local(1)
    try:
        address = cluster.scheduler_address
        assert address.startswith("tls://127.0.0.1:")
        assert client.run(os.getpid)  # the sweep's own client works
        for kind in ("none", "other-tls", "plain-tcp"):  # no credentials, not this sweep's certificate, no TLS
            try:
                r = subprocess.run(
                    [sys.executable, "-c", _INTRUDER, address, kind], capture_output=True, text=True, timeout=120
                )
                out, err = r.stdout, r.stderr[-2000:]
            except subprocess.TimeoutExpired:
                out, err = "refused (the intruder's client hung: it was not admitted)", ""
            assert out.startswith("refused"), (kind, out, err)
    finally:
        client.close()
        cluster.close()


# -- 9. smaller ones -------------------------------------------------------------------------


@pytest.mark.parametrize("stop", ["1e-10", "1e12", "nan", "inf"])
def test_stop_times_that_are_no_whole_nanoseconds_or_too_long(fmu_dir, stop):
    r = cosim("run", "paper", "--stop-time", stop, "--no-log", fmu_dir=fmu_dir)
    assert r.returncode == 2, r.stderr
    _one_line_error(r.stderr)
    assert "--stop-time" in r.stderr


def test_a_nan_start_time_in_a_system_file(tmp_path, fmu_dir):
    text = (fmu_dir / "quadcopter.ssd").read_text().replace('startTime="0.0"', 'startTime="nan"')
    assert 'startTime="nan"' in text
    ssd = tmp_path / "quadcopter.ssd"
    ssd.write_text(text)
    for name in ("Trajectory", "PostureController", "AttitudeController", "QuadcopterPlant"):
        shutil.copy(fmu_dir / f"{name}.fmu", tmp_path)
    r = cosim("run", ssd, "--no-log")
    assert r.returncode == 2 and "startTime" in r.stderr
    _one_line_error(r.stderr)


def test_a_nul_in_the_scenario_name(tmp_path, fmu_dir):
    bad = tmp_path / "nul.toml"
    bad.write_text('name = "a\\u0000b"\nstop_time = 0.1\n')
    r = cosim("run", bad, fmu_dir=fmu_dir)
    assert r.returncode == 2 and "name" in r.stderr
    _one_line_error(r.stderr)


@pytest.mark.parametrize("content", [b"", b"\x89MCAP0\r\n", b"\x89MCAP0\r\n" * 2, b"xx\x89MCAP0\r\n"])
def test_tiny_files_get_a_clear_answer(tmp_path, content):
    path = tmp_path / "tiny.mcap"
    path.write_bytes(content)
    for command in ("info", "recover"):
        r = cosim(command, path)
        assert "Traceback" not in r.stderr, r.stderr
        assert r.returncode in ((0, 2, 5) if command == "info" else (0, 2))  # info: 5, an unfinished log


def test_a_cut_off_last_row_of_results_is_run_again(tmp_path, fmu_dir):
    from cosim.sweep import RESULTS_FILE, load_spec, prepare, run_sweep

    spec = tmp_path / "s.toml"
    spec.write_text('scenario = "paper"\nstop_time = 0.5\n[grid]\n"posture.mu_x" = [1.0, 2.0]\n')
    plan = prepare(load_spec(spec), fmu_dir=fmu_dir)
    out = tmp_path / "out"
    first = run_sweep(plan, out, workers=1)
    assert first.n_ok == 2
    results = out / RESULTS_FILE
    text = results.read_text()
    results.write_text(text[: text.rindex(",") - 3])  # killed in the middle of the last row
    again = run_sweep(plan, out, workers=1, resume=True)
    assert again.n_skipped == 1 and again.n_ok == 1


def test_a_very_long_run_says_how_large_its_log_will_be(tmp_path, capsys):
    from cosim.commands.run import _log_size_note

    _log_size_note(tmp_path / "x.mcap", 1e6)
    err = capsys.readouterr().err
    assert "x.mcap will take about 422 GB" in err and "free" in err


def test_scheduler_option_takes_the_clusters_own_security_settings():
    import dask
    from distributed import LocalCluster
    from distributed.security import Security

    from cosim.sweep.cluster import SweepRunError, _connect

    sec = Security.temporary()
    with LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, protocol="tls://", host="127.0.0.1", security=sec
    ) as cluster:
        address = cluster.scheduler_address
        with pytest.raises((SweepRunError, TypeError, OSError)):  # no credentials configured
            _connect(address).close()
        settings = {
            "distributed.comm.require-encryption": True,
            "distributed.comm.tls.ca-file": sec.tls_ca_file,
            "distributed.comm.tls.client.cert": sec.tls_client_cert,
            "distributed.comm.tls.client.key": sec.tls_client_key,
        }
        with dask.config.set(settings):
            client = _connect(address)
            try:
                assert client.submit(sum, [1, 2]).result(timeout=30) == 3
            finally:
                client.close()


def test_replay_says_how_many_damaged_chunks_it_skipped(damaged, capsys):
    pytest.importorskip("foxglove")
    from cosim.cli import run_cli

    path, lost, total, _ = damaged
    capsys.readouterr()
    code = run_cli(["replay", str(path), "--port", "0", "--wait", "0", "--linger", "0", "--speed", "1e6"])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert f"warning: {path}: 1 damaged chunk or range skipped; every intact chunk was replayed" in out.err
    assert f"replayed {total - lost} messages" in out.out
