"""Shared fixtures: the project's FMUs built once per test session into a temporary folder."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """A folder with the four FMUs and quadcopter.ssd, freshly built from fmu_src/."""
    from build_fmu import build

    out = tmp_path_factory.mktemp("fmus")
    result = build(out, force=True)
    assert result.rebuilt
    return out


@pytest.fixture(scope="session")
def paper_run(fmu_dir, tmp_path_factory):
    """The paper scenario, 60 s at default rates, recorded: (summary, log path, samples)."""
    from cosim.run import run_scenario
    from cosim.scenario import load_scenario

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


# A process that loaded a pythonfmu binary can abort at interpreter exit (PITFALLS, pythonfmu 9):
# the binary's finalizer runs after Python's own. The test session's verdict must not depend on
# that, so once the summary is printed the session leaves with its real exit status.
_exit_status = {}


def pytest_sessionfinish(session, exitstatus):
    _exit_status["code"] = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    from cosim.fmi import FmuLibrary

    if FmuLibrary.loaded() and "code" in _exit_status and not hasattr(config, "workerinput"):
        import os
        import sys

        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_exit_status["code"])
