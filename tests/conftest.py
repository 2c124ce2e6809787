"""Shared fixtures: the project's FMUs and the tests' virtual environments, built once and cached on disk."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest


def _map_mutated_model_package() -> None:
    """Under mutmut (cwd ``mutants/``) import ``quadmodel`` and ``quadfmu`` from the mutated copies in ``fmu_src/``.

    mutmut names mutants by file path (``fmu_src.quadmodel.dynamics``, ``fmu_src.quadfmu.slave``)
    and puts ``mutants/`` on ``sys.path``; the project imports the packages as ``quadmodel`` and
    ``quadfmu`` (setuptools' package-dir). The slave scripts are imported as ``fmu_src.<name>_fmu``
    (tests/test_slaves.py), so they need no mapping; ``cosim`` is found in ``mutants/`` itself.
    """
    here = Path.cwd()
    if here.name != "mutants" or not (here / "fmu_src" / "quadmodel").is_dir():
        return
    import importlib

    modules = {
        "quadmodel": ("", ".params", ".dynamics", ".gains", ".posture", ".attitude", ".trajectory", ".environment"),
        "quadfmu": ("", ".slave"),
    }
    for package, names in modules.items():
        if package in sys.modules:
            continue
        for name in names:
            sys.modules[package + name] = importlib.import_module("fmu_src." + package + name)


def _under_mutmut() -> bool:
    return os.environ.get("MUTANT_UNDER_TEST") is not None or Path.cwd().name == "mutants"


if _under_mutmut():
    _map_mutated_model_package()


def tests_cache_root() -> Path:
    """Where the tests keep what outlives a session: FMU builds and virtual environments.

    ``$COSIM_CACHE_DIR/tests`` (the FMI library's cache, by default ``~/.cache/quadcopter-cosim``).
    Every entry is named by a hash of what it is made from and is not rebuilt once complete,
    so sessions of different checkouts and pytest-xdist workers share it safely; entries not
    used for a week are removed when a new one is made.
    """
    from cosim.util.cache import cache_dir

    return cache_dir() / "tests"


def _prune(root: Path, prefix: str, keep: Path, days: float = 7.0) -> None:
    import shutil
    import time

    for old in root.glob(prefix + "*"):
        if old != keep and old.is_dir() and time.time() - old.stat().st_mtime > days * 86400:
            shutil.rmtree(old, ignore_errors=True)


def _cached_build(prefix: str, standalone: bool = False) -> Path:
    """FMUs built once per state of their sources, in the test cache (the builder's lock and stamp)."""
    import time

    from build_fmu import build
    from build_fmu.builder import source_hash

    try:
        key = source_hash("native", standalone)
    except Exception:  # no C compiler: pythonfmu's library (what build's "auto" falls back to)
        key = source_hash("pythonfmu", standalone)
    root = tests_cache_root()
    out = root / f"{prefix}-{key[:16]}"
    fresh = not out.exists()
    result = build(out, standalone_fmus=standalone)
    assert result.standalone == standalone
    os.utime(out, (time.time(), time.time()))  # used now: kept by the pruning
    if fresh:
        _prune(root, prefix + "-", out)
    return out


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """A folder with the four FMUs and quadcopter.ssd, built from fmu_src/ as it is now.

    The build is cached on disk by the hash of everything it is made from (``source_hash``): the
    first session after a change builds it, under the builder's file lock, and every later session
    and every pytest-xdist worker finds it up to date. Under mutmut (mutated sources, one run per
    mutant) each session builds its own in a temporary folder instead.
    """
    if _under_mutmut():
        from build_fmu import build

        out = tmp_path_factory.mktemp("fmus")
        assert build(out, force=True).rebuilt
        return out
    return _cached_build("fmus-lean")


@pytest.fixture(scope="session")
def standalone_fmu_dir():
    """The four FMUs built with their own Python runtime (``cosim build --standalone``), cached as
    :func:`fmu_dir` is."""
    return _cached_build("fmus-standalone", standalone=True)


@pytest.fixture(scope="session")
def venv_with():
    """``venv_with(python, packages)``: the Python of a virtual environment of ``python`` with only
    ``packages`` installed by pip, cached on disk by the interpreter (real path and version) and the
    packages; None when pip cannot install them (no package index).

    A folder marked complete is never changed again; one left half-made by a killed session is
    made again. Workers and sessions wait for each other on a file lock.
    """
    import fcntl
    import hashlib
    import shutil
    import subprocess

    def make(python: str, packages: list[str]) -> Path | None:
        real = os.path.realpath(python)
        version = subprocess.run(
            [real, "-c", "import sys; print(sys.version)"], capture_output=True, text=True, check=True
        ).stdout.strip()
        key = hashlib.sha256(f"{real}\n{version}\n{' '.join(sorted(packages))}".encode()).hexdigest()[:16]
        root = tests_cache_root()
        root.mkdir(parents=True, exist_ok=True)
        venv = root / f"venv-{version.split()[0]}-{key}"
        with open(root / f".venv-{key}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if not (venv / ".complete").exists():
                shutil.rmtree(venv, ignore_errors=True)
                subprocess.run([real, "-m", "venv", str(venv)], check=True, capture_output=True)
                proc = subprocess.run(
                    [str(venv / "bin" / "python"), "-m", "pip", "install", "--quiet", *packages],
                    capture_output=True,
                    text=True,
                    timeout=900,
                )
                if proc.returncode != 0:
                    shutil.rmtree(venv, ignore_errors=True)
                    make.error = proc.stderr[-500:]
                    return None
                (venv / ".complete").write_text(" ".join(packages) + "\n")
        return venv / "bin" / "python"

    make.error = ""
    return make


@pytest.fixture(scope="session")
def paper_run(fmu_dir, tmp_path_factory):
    """The paper scenario, 60 s at default rates, recorded: (summary, log path, samples)."""
    from cosim.run.runner import run_scenario
    from cosim.scenario.load import load_scenario

    from .helpers import SampleCollector

    log = tmp_path_factory.mktemp("logs") / "paper.mcap"
    collector = SampleCollector()
    result = run_scenario(load_scenario("paper"), log=log, fmu_dir=fmu_dir, extra_observers=[collector])
    return result.summary, log, collector


@pytest.fixture(scope="session")
def independent_loop():
    """The independent continuous-time loop (tests/independent.py), 60 s: t -> (13, n) array."""
    from .independent import closed_loop

    return closed_loop(60.0)


# A process that loaded pythonfmu's own binary (fallback builds, the container's or a foreign
# FMU) can abort at interpreter exit (docs/pitfalls.md, pythonfmu 9):
# the binary's finalizer runs after Python's own. The test session's verdict must not depend on
# that, so once the summary is printed the session leaves with its real exit status.
_exit_status = {}


def pytest_sessionfinish(session, exitstatus):
    _exit_status["code"] = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    from cosim.core.fmi import FmuLibrary

    if FmuLibrary.needs_hard_exit() and "code" in _exit_status and not hasattr(config, "workerinput"):
        import os
        import sys

        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_exit_status["code"])
