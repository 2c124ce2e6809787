"""Bad input, FMU faults and interruptions: each gets a clear answer and no data is lost."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest

from cosim.core.system import Component, Connection, System, write_ssd
from cosim.log.files import partial_path
from cosim.log.reader import summary_info

from .test_cli import COSIM, cosim

TINY = Path(__file__).parent / "tiny_fmus"
FMU_SRC = Path(__file__).resolve().parent.parent / "fmu_src"


@pytest.fixture(scope="session")
def faulty_fmus(tmp_path_factory):
    from .tiny import build_tiny

    dest = tmp_path_factory.mktemp("faulty")
    out = {}
    for script in ("trel_faulty.py", "tmaster_counter.py"):
        path = build_tiny(TINY / script, dest, [FMU_SRC / "quadfmu"])
        out[path.stem] = path
    return out


def faulty_system(tmp_path, fmus, *, mode, fault_time=0.05, stop=0.2, sleep=60.0) -> Path:
    system = System(
        name="faulty",
        components=[
            Component("counter", fmus["Counter"], step_size=0.001),
            Component(
                "faulty",
                fmus["Faulty"],
                step_size=0.001,
                parameters={"mode": mode, "fault_time": fault_time, "sleep": sleep},
            ),
        ],
        connections=[Connection("counter", "n", "faulty", "u")],
        stop_time=stop,
    )
    return write_ssd(system, tmp_path / f"{mode}.ssd")


def _log_messages(path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [json.loads(m.data)["message"] for _, _, m in make_reader(f).iter_messages(topics=["/log"])]


@pytest.mark.parametrize(
    "mode, code, words",
    [
        ("raise", 1, ["'faulty'", "fmi2DoStep returned Error", "t = 0.05 s", "deliberate fault"]),
        # the project's FMI library answers fmi2Terminated = false unless the slave asks to end
        # (terminate_simulation): a Discard then stops the run as a failure; pythonfmu's binary
        # answered true after every Discard, which ended the run early without a failure
        ("discard", 1, ["'faulty'", "fmi2DoStep", "Discard", "t = 0.05 s", "deliberate discard"]),
        ("nan", 1, ["non-finite value nan of faulty.y", "produced by instance 'faulty'", "t = 0.051"]),
    ],
)
def test_fmu_fault_stops_the_run_and_finishes_the_log(tmp_path, faulty_fmus, mode, code, words):
    ssd = faulty_system(tmp_path, faulty_fmus, mode=mode)
    log = tmp_path / f"{mode}.mcap"
    r = cosim("run", ssd, "--out", log, "--no-plot")
    assert r.returncode == code, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr
    for w in words:
        assert w in r.stderr, (w, r.stderr)
    info = summary_info(log)
    assert info["complete"]  # summary and index present: readable by the indexed reader
    assert info["topics"]["/faulty/outputs"] >= 50  # everything up to the fault is kept
    ending = "run stopped"
    assert any(ending in m for m in _log_messages(log))


def test_non_finite_values_never_reach_the_json(tmp_path, faulty_fmus):
    ssd = faulty_system(tmp_path, faulty_fmus, mode="nan")
    log = tmp_path / "nan.mcap"
    cosim("run", ssd, "--out", log, "--no-plot")
    from mcap.reader import make_reader

    with open(log, "rb") as f:
        for _, _, m in make_reader(f).iter_messages():
            assert (
                b"NaN" not in m.data
                and b"Infinity" not in m.data
                and b"nan" not in m.data.lower().replace(b"nan of", b"")
            )


def test_system_file_problems_are_all_reported(tmp_path, fmu_dir):
    import xml.etree.ElementTree as ET

    tree = ET.parse(fmu_dir / "quadcopter.ssd")
    root = tree.getroot()
    ns = "{http://ssp-standard.org/SSP1/SystemStructureDescription}"
    for comp in root.iter(f"{ns}Component"):
        comp.set("source", str(fmu_dir / comp.get("source")))
    conns = root.find(f"{ns}System/{ns}Connections")
    conns[0].set("startConnector", "x_dd")  # unknown variable
    conns[1].set("endConnector", "mu_x")  # a parameter, not an input
    bad = tmp_path / "bad.ssd"
    tree.write(bad, xml_declaration=True, encoding="UTF-8")
    r = cosim("run", bad, "--no-log")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "'trajectory' has no variable 'x_dd'" in r.stderr
    assert "mu_x" in r.stderr and "not an input" in r.stderr


def test_missing_fmu_file_is_named(tmp_path, fmu_dir):
    text = (fmu_dir / "quadcopter.ssd").read_text().replace('source="QuadcopterPlant.fmu"', 'source="Nowhere.fmu"')
    for name in ("Trajectory", "PostureController", "AttitudeController"):
        text = text.replace(f'source="{name}.fmu"', f'source="{fmu_dir / name}.fmu"')
    bad = tmp_path / "missing.ssd"
    bad.write_text(text)
    r = cosim("run", bad, "--no-log")
    assert r.returncode == 2
    assert "plant" in r.stderr and "Nowhere.fmu does not exist" in r.stderr


def test_print_problems_are_all_reported_with_lines(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(
        'name = "bad"\nstop_time = -3\ncoupling = "parallel"\ncolour = "red"\n\n[step_sizes]\n'
        'plant = "fast"\n\n[parameters]\n"posture.mu_x" = [1, 2]\n'
    )
    r = cosim("run", bad, "--no-log")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    for expected in (
        f"{bad}:2: stop_time",
        f"{bad}:3: coupling",
        f"{bad}:4: unknown key 'colour'",
        f"{bad}:7: step_sizes.plant",
        f"{bad}:10: parameters.posture.mu_x",
    ):
        assert expected in r.stderr, (expected, r.stderr)


def test_step_size_not_a_multiple_of_the_stop_time(tmp_path, fmu_dir):
    bad = tmp_path / "steps.toml"
    bad.write_text('name = "steps"\nstop_time = 1.0\n[step_sizes]\nplant = 0.0007\n')
    r = cosim("run", bad, "--no-log", fmu_dir=fmu_dir)
    assert r.returncode == 2
    assert "stop time" in r.stderr and "'plant'" in r.stderr


def _start(args, fmu_dir):
    env = dict(os.environ, COSIM_FMU_DIR=str(fmu_dir))
    return subprocess.Popen(
        [*COSIM, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )


def _wait_for_file(path, size=50_000, timeout=60.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if path.exists() and path.stat().st_size > size:
            return
        time.sleep(0.1)
    raise AssertionError(f"{path} did not grow")


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), pytest.param(signal.SIGTERM, 143, marks=pytest.mark.slow)])
def test_sigint_and_sigterm_finish_the_log(tmp_path, fmu_dir, sig, code):
    log = tmp_path / "stopped.mcap"
    p = _start(["run", "paper", "--out", log, "--no-plot"], fmu_dir)
    try:
        _wait_for_file(partial_path(log))  # written beside the target until finished
        p.send_signal(sig)
        out, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == code, (p.returncode, err)
    assert "finished and readable" in err and "Traceback" not in err
    info = summary_info(log)
    assert info["complete"]
    assert 0 < info["end_ns"] < 60e9
    assert any(signal.Signals(sig).name in m for m in _log_messages(log))


@pytest.mark.slow  # test_nothing_lost kills the simulation and finds every tick in the quick set
def test_sigkill_loses_at_most_the_last_second_and_recover_indexes_the_rest(tmp_path, faulty_fmus):
    """The run blocks at t = 2 s (a sleeping FMU), is killed, and keeps all but the last second."""
    ssd = faulty_system(tmp_path, faulty_fmus, mode="sleep", fault_time=2.0, stop=10.0)
    log = tmp_path / "killed.mcap"
    p = _start(["run", ssd, "--out", log, "--no-plot"], tmp_path)
    partial = partial_path(log)
    try:
        _wait_for_file(partial, size=1000)
        time.sleep(3.0)  # well past t = 2 s of a system that runs far faster than real time
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=30)
    finally:
        p.kill()
    r = cosim("info", log)  # the target was never written: the message points at the partial file
    assert r.returncode == 2 and str(partial) in r.stderr
    # the log writer outlives the run: it drains its ring and finishes the partial file
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not _complete(partial):
        time.sleep(0.1)
    r = cosim("info", partial)
    assert r.returncode == 0 and "complete" in r.stdout and "NOT finished" not in r.stdout
    r = cosim("recover", partial)
    assert r.returncode == 0, r.stderr
    recovered = summary_info(tmp_path / "killed.recovered.mcap")
    assert recovered["complete"]
    assert recovered["end_ns"] >= 1.0e9  # the flush interval is 1 s of simulated time
    assert recovered["topics"]["/counter/outputs"] >= 1000
    assert cosim("recover", partial).returncode == 2  # does not overwrite without --force
    before = partial.read_bytes()  # nor does the next run of the same --out overwrite what was left
    r = cosim("run", ssd, "--out", log, "--no-plot")
    assert r.returncode == 2 and "killed run left" in r.stderr and partial.read_bytes() == before


def _complete(path) -> bool:
    try:
        return summary_info(path)["complete"]
    except (OSError, ValueError):
        return False


def test_info_of_a_finished_log(tmp_path, fmu_dir):
    log = tmp_path / "ok.mcap"
    assert cosim("run", "paper", "--stop-time", "0.5", "--out", log, "--no-plot", fmu_dir=fmu_dir).returncode == 0
    r = cosim("info", log, "--json")
    info = json.loads(r.stdout)
    assert info["complete"] and info["topics"]["/plant/outputs"] == 501
    assert info["end_ns"] == 500_000_000
    assert cosim("info", tmp_path / "none.mcap").returncode == 2
    (tmp_path / "x.mcap").write_bytes(b"not mcap")
    r = cosim("info", tmp_path / "x.mcap")
    assert r.returncode == 2 and "not an MCAP file" in r.stderr


def test_singularity_guards_are_counted_and_logged(tmp_path, fmu_dir):
    """Far above the reference with a weak altitude loop: r_z + g < 0 is guarded, never NaN."""
    log = tmp_path / "guard.mcap"
    r = cosim(
        "run",
        "paper",
        "--stop-time",
        "2",
        "--out",
        log,
        "--no-plot",
        "--json",
        "--set",
        "plant.z0=20",
        "--set",
        "posture.mu_z=0.01",
        fmu_dir=fmu_dir,
    )
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)["metrics"]
    assert m["singularity_guards"] > 0
    assert any("singularity guard" in t for t in _log_messages(log))


@pytest.mark.slow
def test_exit_code_is_the_truth_across_many_runs(tmp_path, fmu_dir):
    """pythonfmu's exit-time crash (docs/pitfalls.md, pythonfmu 9) must never turn into the exit code."""
    codes = [cosim("run", "paper", "--stop-time", "0.05", "--no-log", fmu_dir=fmu_dir).returncode for _ in range(4)]
    # mu_x = 1e-6 is a valid value whose sampled loop diverges in the first step: the run fails
    # (exit 1); mu_x = -1 is refused before the run (exit 2)
    codes += [
        cosim(
            "run", "paper", "--stop-time", "0.05", "--no-log", "--set", "posture.mu_x=1e-6", fmu_dir=fmu_dir
        ).returncode
        for _ in range(4)
    ]
    codes.append(
        cosim("run", "paper", "--stop-time", "0.05", "--no-log", "--set", "posture.mu_x=-1", fmu_dir=fmu_dir).returncode
    )
    assert codes == [0] * 4 + [1] * 4 + [2]


def test_a_missing_dependency_fails_under_ci_and_skips_elsewhere(monkeypatch):
    """CI installs everything (.ci/run): there a missing module must not turn into a skip."""
    from .helpers import require, unavailable

    monkeypatch.setenv("CI", "true")
    with pytest.raises(pytest.fail.Exception, match="CI=true"):
        require("no_such_module_for_the_tests")
    with pytest.raises(pytest.fail.Exception):
        unavailable("no C compiler")
    monkeypatch.delenv("CI")
    with pytest.raises(pytest.skip.Exception):
        require("no_such_module_for_the_tests")
    assert require("json").dumps([1]) == "[1]"
