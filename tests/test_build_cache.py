"""When the FMUs are rebuilt: for what the build depends on, never for how the interpreter was named."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from build_fmu import bridge, build
from build_fmu.builder import STAMP_FILE, source_hash


def other_spellings() -> list[str]:
    """Other names of this interpreter: its own links and the venv's python / python3 / python3.X."""
    here = Path(sys.executable)
    names = {str(here.parent / n) for n in ("python", "python3", f"python3.{sys.version_info.minor}")}
    names.add(str(here.resolve()) if Path(sys.prefix).resolve() == Path(sys.base_prefix).resolve() else str(here))
    return sorted(n for n in names if Path(n).exists() and os.path.samefile(n, sys.executable))


def test_the_cache_key_does_not_depend_on_the_spelling_of_the_interpreter(monkeypatch):
    spellings = other_spellings()
    assert len(spellings) >= 2, spellings  # a venv has python, python3 and python3.X
    keys = set()
    for name in spellings:
        monkeypatch.setattr(sys, "executable", name)
        keys.add((bridge.library_hash(), source_hash("native"), source_hash("pythonfmu")))
    assert len(keys) == 1


def test_the_key_follows_the_python_the_build_depends_on(monkeypatch, tmp_path):
    before = bridge.library_hash()
    monkeypatch.setattr(sys, "prefix", str(tmp_path))
    assert bridge.library_hash() != before  # another environment: another library
    monkeypatch.undo()
    monkeypatch.setattr(sys, "version", sys.version + " (another build)")
    assert bridge.library_hash() != before


def test_python_and_python3_share_one_build(tmp_path):
    """``cosim`` (python3) and ``python -m`` (python) alternately: built once."""
    out = tmp_path / "fmus"
    code = "import sys; from build_fmu import build; r = build(sys.argv[1]); print(r.rebuilt)"
    runs = []
    for name in other_spellings()[:2] * 2:
        r = subprocess.run([name, "-c", code, str(out)], capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        runs.append(r.stdout.strip())
    assert runs == ["True", "False", "False", "False"]


def test_a_rebuild_says_why(fmu_dir, tmp_path):
    import shutil

    out = tmp_path / "fmus"
    shutil.copytree(fmu_dir, out, ignore=shutil.ignore_patterns(".build.lock"))
    said = []
    assert not build(out, announce=said.append).rebuilt and said == []
    stamp = json.loads((out / STAMP_FILE).read_text())
    stamp["source_hash"] = "0" * 64
    stamp["inputs"]["python"] = "3.0.0 at /nowhere"
    stamp["inputs"]["files"]["fmu_src/posture_fmu.py"] = "0" * 64
    (out / STAMP_FILE).write_text(json.dumps(stamp))
    assert build(out, announce=said.append).rebuilt
    (message,) = said
    assert "the Python changed (3.0.0 at /nowhere" in message
    assert "fmu_src/posture_fmu.py changed" in message
    said.clear()
    (out / "Trajectory.fmu").unlink()
    assert build(out, announce=said.append).rebuilt
    assert "Trajectory.fmu is missing" in said[0]


@pytest.mark.skipif(bridge.unsupported_reason() is not None, reason="the project's FMI library cannot be built here")
def test_fmus_built_with_pythonfmus_library_keep_it(tmp_path):
    out = tmp_path / "fmus"
    first = build(out, bridge_kind="pythonfmu")
    assert first.rebuilt and first.bridge == "pythonfmu"
    again = build(out)  # what cosim run --fmu-dir DIR does
    assert not again.rebuilt and again.bridge == "pythonfmu"
    assert json.loads((out / STAMP_FILE).read_text())["bridge"] == "pythonfmu"
    native = build(out, bridge_kind="native")  # asked for: rebuilt with the project's library
    assert native.rebuilt and native.bridge == "native"
    assert build(out).bridge == "native"


def test_a_killed_build_leaves_no_temporary_folder_after_the_next_build(tmp_path):
    """SIGKILL in the middle of a build (its temporary folder in the destination is there), then
    a build again: no ``cosim-build-*`` folder is left, in the destination or in $TMPDIR."""
    import signal
    import time

    out, tmpdir = tmp_path / "fmus", tmp_path / "tmp"
    tmpdir.mkdir()
    env = dict(os.environ, TMPDIR=str(tmpdir))
    command = [sys.executable, "-c", "import sys; from cosim.cli import main; sys.exit(main())", "build"]
    p = subprocess.Popen(
        [*command, "--out", str(out), "--force"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    try:
        t0 = time.monotonic()
        while p.poll() is None and time.monotonic() - t0 < 600:
            if out.is_dir() and any(out.glob("cosim-build-*/*.fmu")):  # at least one FMU built
                break
            time.sleep(0.02)
        assert p.poll() is None, p.communicate()
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=60)
    finally:
        p.kill()
    assert list(out.glob("cosim-build-*")), "the kill came after the build"
    r = subprocess.run([*command, "--out", str(out)], env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert not list(out.glob("cosim-build-*")) and not list(tmpdir.glob("cosim-build-*"))
    assert sorted(p.name for p in out.glob("*.fmu")) == [
        "AttitudeController.fmu",
        "PostureController.fmu",
        "QuadcopterPlant.fmu",
        "Trajectory.fmu",
    ]
