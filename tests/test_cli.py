"""The ``cosim`` command line as a user runs it (subprocesses)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

COSIM = [sys.executable, "-c", "import sys; from cosim.cli import main; sys.exit(main())"]


def cosim(*args, cwd=None, fmu_dir=None):
    env = dict(os.environ)
    if fmu_dir is not None:
        env["COSIM_FMU_DIR"] = str(fmu_dir)
    return subprocess.run([*COSIM, *map(str, args)], capture_output=True, text=True, cwd=cwd, env=env, timeout=600)


def test_build_writes_four_validated_fmus_and_the_system(tmp_path):
    out = tmp_path / "fmus"
    r = cosim("build", "--out", out)
    assert r.returncode == 0, r.stderr
    names = sorted(p.name for p in out.glob("*.fmu"))
    assert names == ["AttitudeController.fmu", "PostureController.fmu", "QuadcopterPlant.fmu", "Trajectory.fmu"]
    assert (out / "quadcopter.ssd").exists()
    assert r.stdout.count("no problems") == 4
    again = cosim("build", "--out", out)
    assert again.returncode == 0 and "up to date" in again.stdout


def test_run_json_summary_has_the_contract_keys(tmp_path, fmu_dir):
    log = tmp_path / "short.mcap"
    r = cosim("run", "paper", "--stop-time", "2", "--json", "--out", log, fmu_dir=fmu_dir)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    for key in ("scenario", "stop_time", "log", "gains", "metrics", "wall_s", "real_time_factor"):
        assert key in s
    assert s["scenario"] == "paper" and s["stop_time"] == 2.0 and s["log"] == str(log)
    for key in (
        "k1_x",
        "k2_x",
        "k1_y",
        "k2_y",
        "k1_z",
        "k2_z",
        "t_ss_x",
        "zeta_x",
        "k1_phi",
        "k2_phi",
        "k1_theta",
        "k2_theta",
        "k1_psi",
        "k2_psi",
    ):
        assert key in s["gains"]
    for key in ("final_position_error_m", "rms_position_error_m", "max_tilt_rad", "energy_J"):
        assert key in s["metrics"]
    assert log.exists()
    figures = sorted(Path(p).name for p in s["figures"])
    assert figures == ["fig3_path.png", "fig4_states.png", "fig5_errors.png", "fig6_inputs.png"]


def test_set_overrides_reach_the_fmus(tmp_path, fmu_dir):
    r = cosim(
        "run",
        "paper",
        "--stop-time",
        "0.5",
        "--json",
        "--no-log",
        "--set",
        "posture.mu_x=8",
        "--set",
        "attitude.rho=0.5",
        fmu_dir=fmu_dir,
    )
    assert r.returncode == 0, r.stderr
    g = json.loads(r.stdout)["gains"]
    assert g["k1_x"] == pytest.approx(1 / 8**0.5, abs=1e-9)
    assert g["k1_y"] == pytest.approx(2**-0.5, abs=1e-9)  # mu_x alone means mu_x alone
    t_ss = min(10 / g[f"k2_{a}"] for a in "xyz")
    assert g["k2_phi"] == pytest.approx(10 / (0.5 * t_ss), rel=1e-12)


def test_the_default_log_goes_to_logs(tmp_path, fmu_dir):
    r = cosim("run", "paper", "--stop-time", "0.2", "--no-plot", cwd=tmp_path, fmu_dir=fmu_dir)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "logs" / "paper.mcap").exists()
    assert "final_position_error_m" in r.stdout


@pytest.mark.parametrize(
    "args, words",
    [
        (["run", "nosuch"], ["nosuch", "paper"]),
        (["run", "paper", "--set", "posture.mu_q=3"], ["posture.mu_q", "mu_x"]),
        (["run", "paper", "--set", "rotor.mu_x=3"], ["rotor", "posture"]),
        (["run", "paper", "--set", "posture.mu_x=abc"], ["posture.mu_x", "Real"]),
        (["run", "paper", "--set", "mu_x"], ["NAME=VALUE"]),
        (["run", "paper", "--stop-time", "-1"], ["stop-time", "> 0"]),
    ],
)
def test_bad_input_gets_a_message_and_exit_code_2(tmp_path, fmu_dir, args, words):
    r = cosim(*args, "--no-log", cwd=tmp_path, fmu_dir=fmu_dir)
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr
    for w in words:
        assert w in r.stderr, (w, r.stderr)


def test_an_invalid_design_is_refused_before_the_run_with_the_models_message(tmp_path, fmu_dir):
    log = tmp_path / "bad.mcap"
    r = cosim("run", "paper", "--set", "posture.mu_z=-1", "--out", log, fmu_dir=fmu_dir)
    assert r.returncode == 2  # bad input, found before any FMU is instantiated
    assert "mu_z = -1.0 must be finite and > 0" in r.stderr
    assert "posture" in r.stderr and "Traceback" not in r.stderr
    assert not log.exists()


@pytest.mark.slow
def test_plot_from_a_log(tmp_path, fmu_dir):
    log = tmp_path / "p.mcap"
    assert cosim("run", "paper", "--stop-time", "1", "--out", log, "--no-plot", fmu_dir=fmu_dir).returncode == 0
    r = cosim("plot", log, "--out", tmp_path / "figs")
    assert r.returncode == 0, r.stderr
    assert len(list((tmp_path / "figs").glob("*.png"))) == 4


def test_an_existing_log_named_by_the_user_is_not_overwritten(tmp_path, fmu_dir):
    log = tmp_path / "mine.mcap"
    log.write_bytes(b"precious")
    r = cosim("run", "paper", "--stop-time", "0.1", "--out", log, "--no-plot", fmu_dir=fmu_dir)
    assert r.returncode == 2 and "--force" in r.stderr
    assert log.read_bytes() == b"precious"
    r = cosim("run", "paper", "--stop-time", "0.1", "--out", log, "--no-plot", "--force", fmu_dir=fmu_dir)
    assert r.returncode == 0 and log.read_bytes()[:8] == b"\x89MCAP0\r\n"


def test_a_system_file_runs_as_a_scenario(tmp_path, fmu_dir):
    """Any .ssd runs on the master: stop time from its DefaultExperiment, every output logged."""
    import xml.etree.ElementTree as ET

    ssd = fmu_dir / "quadcopter.ssd"
    tree = ET.parse(ssd)
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription"}
    exp = tree.getroot().find("ssd:DefaultExperiment", ns)
    exp.set("stopTime", "0.5")
    for comp in tree.getroot().iter(f"{{{ns['ssd']}}}Component"):
        comp.set("source", str(fmu_dir / comp.get("source")))
    short = tmp_path / "short.ssd"
    tree.write(short, xml_declaration=True, encoding="UTF-8")
    log = tmp_path / "short.mcap"
    r = cosim("run", short, "--json", "--out", log, "--no-plot")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["scenario"] == "short" and s["stop_time"] == 0.5
    from cosim.log.reader import summary_info

    counts = summary_info(log)["topics"]
    assert counts["/plant/outputs"] == 501 and counts["/posture/outputs"] == 51


def test_the_ssp_archive_runs_and_matches_the_ssd(tmp_path, fmu_dir):
    ssp = fmu_dir / "quadcopter.ssp"
    assert ssp.exists()
    runs = {}
    for src in (ssp, fmu_dir / "quadcopter.ssd"):
        r = cosim("run", src, "--stop-time", "1", "--json", "--no-log")
        assert r.returncode == 0, r.stderr
        runs[src.suffix] = json.loads(r.stdout)["metrics"]
    assert runs[".ssp"] == runs[".ssd"]
