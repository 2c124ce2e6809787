"""Shared fixtures: the project's FMUs built once per test session into a temporary folder."""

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


if os.environ.get("MUTANT_UNDER_TEST") is not None or Path.cwd().name == "mutants":
    _map_mutated_model_package()


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """A folder with the four FMUs and quadcopter.ssd, freshly built from fmu_src/ for this session.

    With pytest-xdist the workers share one folder: the first builds it, under the builder's
    file lock, and the others find it up to date (their ``rebuilt`` is False).
    """
    from build_fmu import build

    if os.environ.get("PYTEST_XDIST_WORKER"):
        out = tmp_path_factory.getbasetemp().parent / "fmus"
        result = build(out)
        assert result.rebuilt or (out / ".build.lock").exists()
    else:
        out = tmp_path_factory.mktemp("fmus")
        result = build(out, force=True)
        assert result.rebuilt
    return out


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
