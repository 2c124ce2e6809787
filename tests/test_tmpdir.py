"""The test suite's own FMU hosts leave nothing unpacked in $TMPDIR."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("host", ["tests.test_fmus:Fmu", "tests.test_bridge:Raw"])
def test_a_test_host_unpacks_into_a_folder_removed_at_exit(host, fmu_dir, tmp_path):
    module, cls = host.split(":")
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    code = f"from {module} import {cls}; {cls}({str(fmu_dir / 'Trajectory.fmu')!r})"
    env = dict(os.environ, TMPDIR=str(tmp))
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in tmp.iterdir()) == []
