"""Nothing the project writes follows a link or replaces what is not a regular file, and nothing a
killed run left is deleted by the next one; the log writer keeps what reached its ring whenever the
simulation's process goes away."""

from __future__ import annotations

import json
import math
import os
import signal
import stat
import subprocess
import time

import pytest

from cosim.log import files as logfile
from cosim.log.files import CannotWrite, partial_path
from cosim.log.reader import summary_info

from .test_bridge import plain_fmu  # noqa: F401 (a fixture)
from .test_cli import COSIM, cosim
from .test_reliability import _log_messages, faulty_fmus, faulty_system  # noqa: F401 (a fixture)

PRECIOUS = b"precious: not a log\n"


def _precious(tmp_path):
    p = tmp_path / "precious.txt"
    p.write_bytes(PRECIOUS)
    return p


def _small_log(path, n=50):
    from mcap.writer import CompressionType, Writer

    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, chunk_size=512)
        w.start(profile="", library="test")
        sid = w.register_schema("s", "jsonschema", b'{"type": "object"}')
        ch = w.register_channel("/a", "json", sid)
        for i in range(n):
            w.add_message(ch, i * 1000, json.dumps({"i": i}).encode(), i * 1000)
        w.finish()
    return path


# -- the helper ---------------------------------------------------------------------------------


def test_claim_does_not_follow_a_link_planted_at_the_partial(tmp_path):
    precious = _precious(tmp_path)
    target = tmp_path / "y.mcap"
    os.symlink(precious, partial_path(target))
    with pytest.raises(CannotWrite, match="symbolic link"):
        logfile.claim(target)
    assert precious.read_bytes() == PRECIOUS
    assert os.path.islink(partial_path(target))  # left as it was


@pytest.mark.parametrize("kind", ["link", "fifo", "folder"])
def test_claim_refuses_a_target_that_is_not_a_regular_file(tmp_path, kind):
    target = tmp_path / "y.mcap"
    precious = _precious(tmp_path)
    if kind == "link":
        os.symlink(precious, target)
    elif kind == "fifo":
        os.mkfifo(target)
    else:
        target.mkdir()
    with pytest.raises(CannotWrite):
        logfile.claim(target)
    assert precious.read_bytes() == PRECIOUS
    mode = os.lstat(target).st_mode
    assert {"link": stat.S_ISLNK, "fifo": stat.S_ISFIFO, "folder": stat.S_ISDIR}[kind](mode)
    assert not partial_path(target).exists()


def test_write_atomically_refuses_links_at_the_file_and_at_its_partial(tmp_path):
    precious = _precious(tmp_path)
    a = tmp_path / "a.json"
    os.symlink(precious, partial_path(a))
    with pytest.raises(CannotWrite, match="symbolic link"):
        logfile.write_atomically(a, "{}")
    b = tmp_path / "b.json"
    os.symlink(precious, b)
    with pytest.raises(CannotWrite, match="symbolic link"):
        logfile.write_atomically(b, "{}")
    assert precious.read_bytes() == PRECIOUS
    c = tmp_path / "c.json"
    partial_path(c).write_text("a killed writer's copy")  # a regular leftover is replaced
    logfile.write_atomically(c, "{}")
    assert c.read_text() == "{}" and not partial_path(c).exists()


def test_a_killed_runs_partial_is_moved_aside_never_deleted(tmp_path):
    target = tmp_path / "y.mcap"
    left = b"what a killed run left"
    partial_path(target).write_bytes(left)
    c = logfile.claim(target)
    try:
        aside = tmp_path / "y.killed-1.mcap.partial"
        assert c.moved_aside == aside and aside.read_bytes() == left
        c.file.write(b"new")
        c.written = True
        c.commit()
    finally:
        logfile.release_all()
    assert target.read_bytes() == b"new"
    partial_path(target).write_bytes(b"second")  # the next one takes the next free name
    c = logfile.claim(target)
    c.release()
    assert (tmp_path / "y.killed-2.mcap.partial").read_bytes() == b"second"
    assert (tmp_path / "y.killed-1.mcap.partial").read_bytes() == left


# -- the writers of the project -----------------------------------------------------------------


def test_sweep_results_and_manifest_do_not_follow_links(tmp_path):
    from cosim.sweep.results import ResultsTable, _write_json

    precious = _precious(tmp_path)
    os.symlink(precious, tmp_path / "results.csv.partial")
    with pytest.raises(CannotWrite, match="symbolic link"):
        ResultsTable(tmp_path / "results.csv", ["a"])
    os.symlink(precious, tmp_path / "sweep.json.partial")
    with pytest.raises(CannotWrite, match="symbolic link"):
        _write_json(tmp_path / "sweep.json", {"name": "x"})
    assert precious.read_bytes() == PRECIOUS


def test_recover_does_not_follow_links_at_its_destination(tmp_path):
    src = _small_log(tmp_path / "src.mcap")
    precious = _precious(tmp_path)
    dst = tmp_path / "dst.mcap"
    os.symlink(precious, partial_path(dst))
    r = cosim("recover", src, "--out", dst)
    assert r.returncode == 2 and "symbolic link" in r.stderr and "Traceback" not in r.stderr, r.stderr
    os.unlink(partial_path(dst))
    os.symlink(precious, dst)  # the destination itself a link, with --force
    r = cosim("recover", src, "--out", dst, "--force")
    assert r.returncode == 2 and "symbolic link" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert precious.read_bytes() == PRECIOUS and os.path.islink(dst)


def test_run_does_not_follow_a_link_at_the_partial_nor_replace_a_fifo(tmp_path, faulty_fmus):  # noqa: F811
    ssd = faulty_system(tmp_path, faulty_fmus, mode="none", stop=0.1)
    precious = _precious(tmp_path)
    log = tmp_path / "y.mcap"
    os.symlink(precious, partial_path(log))
    r = cosim("run", ssd, "--out", log, "--no-plot", fmu_dir=tmp_path)
    assert r.returncode == 2 and "symbolic link" in r.stderr and "Traceback" not in r.stderr, r.stderr
    # the default log too (logs/<scenario>.mcap beside the working folder)
    (tmp_path / "logs").mkdir()
    os.symlink(precious, tmp_path / "logs" / "none.mcap.partial")
    r = cosim("run", ssd, "--no-plot", cwd=tmp_path, fmu_dir=tmp_path)
    assert r.returncode == 2 and "symbolic link" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert precious.read_bytes() == PRECIOUS
    fifo = tmp_path / "fifo.mcap"  # a node that is not a regular file is not replaced, also with --force
    os.mkfifo(fifo)
    r = cosim("run", ssd, "--out", fifo, "--force", "--no-plot", fmu_dir=tmp_path)
    assert r.returncode == 2 and "FIFO" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)


def test_the_next_run_moves_a_killed_runs_partial_aside_and_says_where(tmp_path, faulty_fmus):  # noqa: F811
    ssd = faulty_system(tmp_path, faulty_fmus, mode="none", stop=0.1)
    logs = tmp_path / "logs"
    logs.mkdir()
    left = _small_log(logs / "none.mcap.partial")  # what a killed run of the scenario left
    before = left.read_bytes()
    r = cosim("run", ssd, "--no-plot", cwd=tmp_path, fmu_dir=tmp_path)
    assert r.returncode == 0, r.stderr
    aside = logs / "none.killed-1.mcap.partial"
    assert aside.read_bytes() == before
    assert "moved it to logs/none.killed-1.mcap.partial" in r.stderr and "killed run" in r.stderr
    assert summary_info(logs / "none.mcap")["complete"]


# -- the writer process keeps what reached its ring ---------------------------------------------


def _start(args, fmu_dir):
    env = dict(os.environ, COSIM_FMU_DIR=str(fmu_dir))
    return subprocess.Popen(
        [*COSIM, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )


def _counter_times(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [m.log_time for _, _, m in make_reader(f).iter_messages(topics=["/counter/outputs"])]


def _assert_every_tick_up_to(path, t_last_ns):
    info = summary_info(path)
    assert info["complete"], "the writer finishes the partial file"
    times = _counter_times(path)
    step = 1_000_000  # the counter's 1 ms step
    assert times == list(range(0, t_last_ns + 1, step)), (len(times), times[-3:])
    assert any("ended" in m for m in _log_messages(path))  # the writer says what happened


def test_sigkill_of_the_simulation_keeps_every_tick_that_reached_the_ring(tmp_path, faulty_fmus):  # noqa: F811
    """The run blocks in a sleeping FMU at t = 2.1 s and is killed: the writer process drains its
    ring and finishes the partial file, with every tick from 0 to 2.1 s (the communication point
    at which the step blocks is committed before that step; the last hand-over was at 2 s, every
    quarter of a simulated second, so the last 0.1 s reached only the ring)."""
    ssd = faulty_system(tmp_path, faulty_fmus, mode="sleep", fault_time=2.1, stop=10.0)
    log = tmp_path / "killed.mcap"
    p = _start(["run", ssd, "--out", log, "--no-plot"], tmp_path)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (partial_path(log).exists() and partial_path(log).stat().st_size):
            time.sleep(0.1)
        time.sleep(4.0)  # well past t = 2 s of a system that runs far faster than real time
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=30)
    finally:
        p.kill()
    deadline = time.monotonic() + 60  # the writer finishes after its peer died
    while time.monotonic() < deadline and not _finished(partial_path(log)):
        time.sleep(0.1)
    _assert_every_tick_up_to(partial_path(log), 2_100_000_000)


def test_an_fmu_that_exits_the_process_loses_nothing_that_reached_the_ring(tmp_path, faulty_fmus):  # noqa: F811
    """``os._exit`` inside ``fmi2DoStep`` at t = 2.1 s: no Python clean-up runs in the simulation."""
    ssd = faulty_system(tmp_path, faulty_fmus, mode="exit", fault_time=2.1, stop=10.0)
    log = tmp_path / "exited.mcap"
    r = cosim("run", ssd, "--out", log, "--no-plot", fmu_dir=tmp_path)
    assert r.returncode == 7, r.stderr  # the FMU's exit status
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not _finished(partial_path(log)):
        time.sleep(0.1)
    _assert_every_tick_up_to(partial_path(log), 2_100_000_000)


def _finished(path) -> bool:
    try:
        return summary_info(path)["complete"]
    except Exception:
        return False


# -- stops that stop ----------------------------------------------------------------------------


def _children(pid: int) -> list[int]:
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{task}/children") as f:
                out += [int(c) for c in f.read().split()]
        except OSError:
            pass
    return out


def _writer_pid(pid: int) -> int:
    for child in _children(pid):
        try:
            with open(f"/proc/{child}/cmdline", "rb") as f:
                if b"cosim.log.writer" in f.read():
                    return child
        except OSError:
            pass
    raise AssertionError("no log writer process")


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), pytest.param(signal.SIGTERM, 143, marks=pytest.mark.slow)])
def test_a_stalled_writer_does_not_keep_the_run_alive_and_the_message_is_true(tmp_path, faulty_fmus, sig, code):  # noqa: F811
    """The writer is stopped (SIGSTOP: a hung disk); one signal ends the run with its exit code,
    and what stderr says about the log is what is on disk."""
    ssd = faulty_system(tmp_path, faulty_fmus, mode="none", stop=1e6)
    log = tmp_path / "stalled.mcap"
    p = _start(["run", ssd, "--out", log, "--no-plot"], tmp_path)
    writer = None
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not (
            partial_path(log).exists() and partial_path(log).stat().st_size > 50_000
        ):
            time.sleep(0.1)
        writer = _writer_pid(p.pid)
        os.kill(writer, signal.SIGSTOP)
        time.sleep(1.0)
        p.send_signal(sig)
        p.wait(timeout=60)  # before: never returned
        with open(f"/proc/{writer}/stat") as f:  # the run ended its stopped writer (a zombie or gone)
            assert f.read().split(") ")[1][0] in "ZX"
    except FileNotFoundError:
        pass
    finally:
        p.kill()
        if writer is not None:
            try:
                os.kill(writer, signal.SIGKILL)  # the test's own clean-up: it holds the pipes
            except ProcessLookupError:
                pass
    err = p.stderr.read()
    assert p.returncode == code, err
    assert "Traceback" not in err
    if "finished and readable" in err or "is finished" in err:
        assert summary_info(log)["complete"], err
    else:
        assert partial_path(log).exists() and str(partial_path(log)) in err, err
    assert not list(tmp_path.glob("*.salvage"))


#: The modules cosim.cli imports before its handler is in place (cosim.run.stopping installs it).
BEFORE_HANDLER = ("cli.py", "__init__.py", "run/__init__.py", "run/stopping.py", "util/__init__.py", "util/units.py")


def _before_cosim(err: str) -> bool:
    """A traceback only through the module-level import lines of what runs before the handler."""
    import re

    frames = re.findall(r'File "[^"]*/cosim/([^"]+)", line \d+, in (\S+)', err)
    return all(f in BEFORE_HANDLER and fn == "<module>" for f, fn in frames)


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), pytest.param(signal.SIGTERM, 143, marks=pytest.mark.slow)])
def test_a_signal_in_the_first_moments_stops_with_its_code_and_no_traceback(tmp_path, faulty_fmus, sig, code):  # noqa: F811
    """Signals from the first instant of the process on (the imports, the parser, the loading):
    never a traceback, never lost (the run would go on to its stop time otherwise)."""
    ssd = faulty_system(tmp_path, faulty_fmus, mode="none", stop=1e6)
    results = []
    for delay in (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.7, 1.0, 1.5):
        p = _start(["run", ssd, "--no-log", "--no-plot"], tmp_path)
        time.sleep(delay)
        p.send_signal(sig)
        try:
            _, err = p.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            p.kill()
            err = "HUNG: " + p.communicate()[1]
        finally:
            p.kill()
        results.append((delay, p.returncode, "Traceback" in err, err))
    # before cosim's handler is in place, the interpreter's own start-up (its site module, about
    # the first 60-100 ms here) and the first import lines of cosim.cli answer with Python's
    # default: killed by the signal, or a traceback through module-level import lines only;
    # nothing was started, nothing is lost
    early = [r for r in results if r[1] != code and not r[3].startswith("HUNG") and _before_cosim(r[3])]
    bad = [r[:3] + (r[3][-400:],) for r in results if r not in early and (r[1] != code or r[2])]
    assert not bad, bad
    assert sum(r[1] == code for r in results) >= 5, [r[:2] for r in results]  # most land in cosim


# -- bounds on what is read ---------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["scenario", "events", "ssd", "component", "sweep"])
def test_a_configuration_file_that_is_a_device_is_refused_at_once(tmp_path, faulty_fmus, kind):  # noqa: F811
    """A link to /dev/zero (only ever read here) where a configuration file is expected: exit 2
    with a line naming it; before, the reader read until memory ran out."""
    names = {"scenario": "s.toml", "events": "e.json", "ssd": "z.ssd", "component": "Z.fmu", "sweep": "w.toml"}
    zero = tmp_path / names[kind]
    os.symlink("/dev/zero", zero)
    if kind == "scenario":
        r = cosim("run", zero, "--no-log", fmu_dir=tmp_path)
    elif kind == "events":
        r = cosim("run", "paper", "--scenario-events", zero, "--no-log", fmu_dir=tmp_path)
    elif kind == "ssd":
        r = cosim("run", zero, "--no-log", fmu_dir=tmp_path)
    elif kind == "sweep":
        r = cosim("sweep", zero, "--dry-run", fmu_dir=tmp_path)
    else:
        ssd = faulty_system(tmp_path, dict(faulty_fmus, Faulty=zero), mode="none")
        r = cosim("run", ssd, "--no-log", fmu_dir=tmp_path)
    assert r.returncode == 2, r.stderr[-2000:]
    assert "not a regular file" in r.stderr and "Traceback" not in r.stderr, r.stderr[-2000:]


def test_a_configuration_file_above_the_cap_is_refused(tmp_path):
    big = tmp_path / "big.toml"
    big.write_text("# " + "x" * 5000 + "\nstop_time = 1.0\n")
    env = dict(os.environ, COSIM_MAX_CONFIG="4k")
    r = subprocess.run([*COSIM, "run", str(big), "--no-log"], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 2 and "COSIM_MAX_CONFIG" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert f"{big}: 5019 bytes, above the cap of 4000 bytes" in r.stderr, r.stderr


def test_the_archive_cap_is_per_run_not_per_archive(tmp_path, fmu_dir):
    """An .ssp whose FMUs each stay under the cap but together do not: refused, exit 2."""
    import zipfile

    bomb = tmp_path / "bombs.ssp"
    with zipfile.ZipFile(fmu_dir / "quadcopter.ssp") as src, zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as out:
        for info in src.infolist():
            data = src.read(info)
            if info.filename.endswith(".fmu"):
                inner = tmp_path / "inner.fmu"
                inner.write_bytes(data)
                with zipfile.ZipFile(inner, "a", zipfile.ZIP_DEFLATED) as z:
                    z.writestr("resources/zeros.bin", b"\0" * 12_000_000)  # 12 MB in about 12 kB
                data = inner.read_bytes()
            out.writestr(info, data)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env = dict(os.environ, COSIM_FMU_DIR=str(fmu_dir), TMPDIR=str(tmp), COSIM_MAX_EXTRACT="20M")
    args = [*COSIM, "run", str(bomb), "--no-log", "--stop-time", "0.1"]
    r = subprocess.run(args, capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 2, r.stderr[-2000:]
    assert "cap of 20 MB" in r.stderr and "already" in r.stderr and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert list(tmp.iterdir()) == []


@pytest.mark.parametrize(
    "table",
    [
        '[random]\nn = 100000000\n"attitude.rho" = [0.1, 0.5]\n',
        '[grid]\n"posture.mu_x" = [%s]\n"posture.mu_y" = [%s]\n',
    ],
)
def test_a_sweep_too_large_is_refused_before_it_is_built(tmp_path, table):
    if "%s" in table:
        values = ", ".join(str(1.0 + i) for i in range(400))
        table = table % (values, values)  # 160,000 runs
    spec = tmp_path / "big.toml"
    spec.write_text('name = "big"\nscenario = "paper"\n' + table)
    env = dict(os.environ, COSIM_MAX_RUNS="100000")
    r = subprocess.run([*COSIM, "sweep", str(spec), "--dry-run"], capture_output=True, text=True, env=env, timeout=600)
    assert r.returncode == 2 and "COSIM_MAX_RUNS" in r.stderr and "Traceback" not in r.stderr, r.stderr[-2000:]


# -- bad input ----------------------------------------------------------------------------------


def test_event_values_are_checked_against_bounds_and_finiteness_before_the_run(fmu_dir):
    r = cosim(
        "run", "paper", "--no-log", "--stop-time", "2",
        "--event", "1:plant.rotor_health_1=-5",
        "--event", "1:plant.rotor_health_2=nan",
        "--event", "1:plant.wind_speed=inf",
        "--event", "1+1:plant.payload_mass=1e400",
        fmu_dir=fmu_dir,
    )  # fmt: skip
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.startswith("cosim: --event")]
    assert len(lines) == 4, r.stderr  # one line per problem
    assert "rotor_health_1" in lines[0] and "-5" in lines[0] and "finite" in lines[1]
    assert "Traceback" not in r.stderr and "run failed" not in r.stderr


def test_info_shows_escape_sequences_in_names_escaped(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "hostile.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        sid = w.register_schema("\x1b]0;owned\x07schema", "jsonschema", b'{"type": "object"}')
        ch = w.register_channel("/a\x1b[2J\x1b[31m", "json", sid)
        w.add_message(ch, 0, b"{}", 0)
        w.finish()
    r = cosim("info", path)
    assert r.returncode == 0, r.stderr
    assert "\x1b" not in r.stdout and "\x07" not in r.stdout
    assert "/a\\x1b[2J\\x1b[31m" in r.stdout and "\\x1b]0;owned\\x07schema" in r.stdout


def test_a_bad_stop_grace_is_one_line_and_exit_2():
    env = dict(os.environ, COSIM_STOP_GRACE="abc")
    r = subprocess.run([*COSIM, "info", "/nonexistent.mcap"], capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 2 and "COSIM_STOP_GRACE" in r.stderr and "Traceback" not in r.stderr, r.stderr


# -- the project's FMI library ------------------------------------------------------------------


def test_the_fmi_library_checks_the_guid_and_refuses_non_finite_times(plain_fmu):  # noqa: F811
    import ctypes
    from pathlib import Path

    from .test_bridge import ERROR, OK, Raw

    fmu = Raw(plain_fmu)
    assert fmu.init() == OK
    other = fmu.f["fmi2Instantiate"](
        b"wrong", 1, b"{00000000-0000-0000-0000-000000000000}",
        (Path(fmu.slave.unzipDirectory) / "resources").as_uri().encode(), ctypes.byref(fmu._cb), 0, 0,
    )  # fmt: skip
    assert not other  # before: an instance of another FMU's GUID
    assert any("fmuGUID" in m and fmu.md.guid in m for m in fmu.texts(ERROR)), fmu.messages
    assert fmu.step(0.0, 0.1) == OK
    for t, h in ((math.nan, 0.1), (math.inf, 0.1), (0.1, math.inf), (0.1, math.nan)):
        assert fmu.step(t, h) == ERROR, (t, h)  # before: OK, and the state turned NaN
    assert fmu.step(0.1, 0.1) == OK  # refused calls reach no slave: it goes on from where it was
    assert fmu("Terminate") == OK
    fmu.free()


def test_event_times_beyond_any_run_and_an_empty_out_are_bad_input(tmp_path):
    events = ["--event", "1e300:plant.rotor_health_1=0.5", "--event", "1+1e300:plant.wind_speed=1"]
    r = cosim("run", "paper", "--no-log", *events)
    assert r.returncode == 2 and r.stderr.count("--event '") == 2 and "Traceback" not in r.stderr, r.stderr
    r = cosim("run", "paper", "--out", "", cwd=tmp_path)
    assert r.returncode == 2 and "--out" in r.stderr and not (tmp_path / "logs").exists(), r.stderr


def test_a_bad_log_writer_mode_or_fmu_folder_is_one_line_and_exit_2(tmp_path):
    env = dict(os.environ, COSIM_LOG_WRITER="bogus")
    args = [*COSIM, "run", "paper", "--stop-time", "0.1", "--no-plot", "--out", str(tmp_path / "b.mcap")]
    r = subprocess.run(args, capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 2 and "COSIM_LOG_WRITER" in r.stderr and "Traceback" not in r.stderr, r.stderr
    afile = tmp_path / "afile"
    afile.write_text("")
    for cmd in (["run", "paper", "--stop-time", "0.1", "--no-log", "--fmu-dir", afile], ["check", "--fmu-dir", afile]):
        r = cosim(*cmd)
        assert r.returncode == 2 and "not a folder" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_deep_nesting_is_bad_input_not_a_recursion_error(tmp_path):
    deep = "[" * 100_000 + "]" * 100_000
    toml = tmp_path / "deep.toml"
    toml.write_text(f"stop_time = 1.0\nx = {deep}\n")
    events = tmp_path / "deep.json"
    events.write_text('{"events": ' + deep + "}")
    sweep = tmp_path / "sweep.toml"
    sweep.write_text(f'name = "s"\nx = {deep}\n')
    for args in (
        ["run", toml, "--no-log"],
        ["run", "paper", "--no-log", "--scenario-events", events],
        ["sweep", sweep, "--dry-run"],
    ):
        r = cosim(*args)
        assert r.returncode == 2 and "nested too deeply" in r.stderr and "Traceback" not in r.stderr, r.stderr[-1500:]
    log = tmp_path / "deep.mcap"  # a log whose JSON schema is nested too deeply
    from mcap.writer import Writer

    with open(log, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        sid = w.register_schema("deep", "jsonschema", ('{"properties": ' + deep + "}").encode())
        w.add_message(w.register_channel("/a/outputs", "json", sid), 0, b"{}", 0)
        w.finish()
    for args in (
        ["info", log],
        ["info", log, "--json"],
        ["recover", log, "--out", tmp_path / "r.mcap"],
        ["plot", log, "--out", tmp_path / "p"],
    ):
        r = cosim(*args)
        assert "Traceback" not in r.stderr and r.returncode in (0, 2), (args, r.stderr[-1500:])


def test_libcosim_defaults_that_are_not_an_object_are_bad_input(tmp_path):
    events = tmp_path / "e.json"
    events.write_text(
        '{"defaults": 5, "events": [{"time": 1, "model": "plant", "variable": "wind_speed", "value": 1}]}'
    )
    r = cosim("run", "paper", "--no-log", "--scenario-events", events)
    assert r.returncode == 2 and '"defaults"' in r.stderr and "Traceback" not in r.stderr, r.stderr[-1500:]
