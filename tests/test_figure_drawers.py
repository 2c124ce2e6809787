"""The figures of ``cosim run`` drawn by processes started with the run (cosim.analysis.drawer).

The files are the ones drawn in the run's own process (pixel for pixel), the run's process never
imports matplotlib, a drawing process that dies is a figure failure (exit 1, not a hang), and a
signal during the run or the drawing leaves no drawing process behind and the log finished.
Real FMUs, real processes and signals; no wall-clock limit is asserted.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from .test_cli import COSIM


@pytest.fixture(scope="module")
def run_figures(fmu_dir):
    """The figure data of a 5 s paper run with an event (so that the figures mark it)."""
    from cosim.run.runner import run_scenario
    from cosim.scenario.load import load_scenario, with_overrides

    scenario = with_overrides(load_scenario("paper"), stop_time=5.0, events=["2:plant.rotor_health_1=0.99"])
    return run_scenario(scenario, record=False, figures=True, fmu_dir=fmu_dir).figures


def _pixels(path: Path) -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGBA"))


def _drawer_pids(parent: int) -> list[int]:
    """The drawing processes whose parent is ``parent`` (from /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == parent and b"cosim.analysis.drawer" in cmdline:
            found.append(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait_for(predicate, timeout=120.0, what="condition"):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        value = predicate()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def _end(proc) -> None:
    """A command a test started, killed and reaped if it still runs (the test failed midway)."""
    if proc.poll() is None:
        proc.kill()
        proc.wait()


def _both_ways(data, tmp_path, **kwargs):
    """(the figures drawn in this process, the same drawn by the drawing processes)."""
    from cosim.analysis.drawer import FigureDrawers
    from cosim.analysis.plot import plot_data

    here = plot_data(data, tmp_path / "here", **kwargs)
    drawers = FigureDrawers()
    try:
        there = drawers.draw(data, tmp_path / "there", **kwargs)
    finally:
        drawers.close()
    return here, there


def _names(report) -> list[str]:
    return [p.name for p in report.written]


def test_the_drawn_figures_are_pixel_equal_to_those_drawn_in_process(run_figures, tmp_path):

    here, there = _both_ways(run_figures, tmp_path, prefix="p_")
    assert (
        _names(there)
        == _names(here)
        == ["p_fig3_path.png", "p_fig4_states.png", "p_fig5_errors.png", "p_fig6_inputs.png"]
    )
    assert there.notes == here.notes and there.paper == here.paper
    for a, b in zip(here.written, there.written, strict=True):
        np.testing.assert_array_equal(_pixels(a), _pixels(b), err_msg=a.name)
    assert sorted(p.name for p in (tmp_path / "there").iterdir()) == [p.name for p in there.written]
    assert not _drawer_pids(os.getpid())


def test_the_missing_figures_are_noted_as_in_process(run_figures, tmp_path):
    """A figure the data cannot give is a note, in both ways, and the others are drawn."""
    from dataclasses import replace

    data = replace(run_figures, present={k: v for k, v in run_figures.present.items() if k != "/attitude/inputs"})
    here, there = _both_ways(data, tmp_path)
    assert _names(there) == _names(here) == ["fig3_path.png", "fig4_states.png", "fig6_inputs.png"]
    assert there.notes == here.notes and len(here.notes) == 1


def test_a_drawing_process_that_dies_is_a_figure_failure(run_figures, tmp_path):
    from cosim.analysis.drawer import FigureDrawers, FigureDrawingFailed

    drawers = FigureDrawers()
    try:
        pids = _wait_for(lambda: _drawer_pids(os.getpid()), what="the drawing processes")
        os.kill(pids[0], signal.SIGKILL)
        with pytest.raises(FigureDrawingFailed, match="killed by SIGKILL"):
            drawers.draw(run_figures, tmp_path / "figs")
    finally:
        drawers.close()
    assert not any(_alive(p) for p in pids)


def test_an_unwritable_figure_is_the_same_error_as_in_process(run_figures, tmp_path):
    """The figures' folder is a file: the drawing process's OSError reaches the caller as the
    same CannotWrite (its path and reason), which ``cosim run`` reports as before."""
    from cosim.analysis.drawer import FigureDrawers
    from cosim.analysis.plot import plot_data
    from cosim.log.files import CannotWrite

    (tmp_path / "figs").mkdir()
    (tmp_path / "figs" / "fig4_states.png").mkdir()  # in the way of one figure
    with pytest.raises(CannotWrite) as here:
        plot_data(run_figures, tmp_path / "figs")
    drawers = FigureDrawers()
    try:
        with pytest.raises(CannotWrite) as there:
            drawers.draw(run_figures, tmp_path / "figs")
    finally:
        drawers.close()
    assert str(there.value) == str(here.value) and "fig4_states.png" in str(there.value)
    assert there.value.filename == here.value.filename


def test_the_runs_process_never_imports_matplotlib(fmu_dir, tmp_path):
    """The figures are drawn beside the run: its own process neither imports nor draws."""
    argv = ["run", "paper", "--stop-time", "1", "--json", "--force", "--out", str(tmp_path / "r.mcap")]
    script = (  # twice: the second run replaces the first one's figures
        f"import sys; from cosim.cli import run_cli; code = [run_cli({argv!r}) for _ in range(2)]; "
        "print('MPL', 'matplotlib' in sys.modules, code)"
    )
    env = dict(os.environ, COSIM_FMU_DIR=str(fmu_dir))
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=600)
    assert r.stdout.strip().splitlines()[-1] == "MPL False [0, 0]", r.stderr
    assert sorted(p.name for p in (tmp_path / "r_figures").iterdir()) == [
        "fig3_path.png",
        "fig4_states.png",
        "fig5_errors.png",
        "fig6_inputs.png",
    ]


def _start(args, fmu_dir):
    env = dict(os.environ, COSIM_FMU_DIR=str(fmu_dir))
    return subprocess.Popen(
        [*COSIM, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), pytest.param(signal.SIGINT, 130, marks=pytest.mark.slow)])
def test_a_signal_while_the_figures_are_drawn_leaves_no_drawing_process(fmu_dir, tmp_path, sig, code):
    from cosim.log.reader import summary_info

    log = tmp_path / "s.mcap"
    proc = _start(["run", "paper", "--stop-time", "3", "--out", log], fmu_dir)
    try:
        for line in proc.stderr:  # not --json: the command says when it starts drawing
            if "drawing the figures" in line:
                break
        pids = [p for p in _drawer_pids(proc.pid) if _alive(p)]
        assert pids, "the drawing processes were not drawing"
        proc.send_signal(sig)
        _, rest = proc.communicate(timeout=120)
    finally:
        _end(proc)
    assert proc.returncode == code, rest
    assert "Traceback" not in rest and f"stopped by {sig.name}" in rest
    assert not any(_alive(p) for p in pids)  # ended and reaped before the command left
    assert summary_info(log)["topics"]["/plant/outputs"] > 0  # the log is finished


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), pytest.param(signal.SIGTERM, 143, marks=pytest.mark.slow)])
def test_a_signal_during_the_run_leaves_no_drawing_process(fmu_dir, tmp_path, sig, code):
    from cosim.log.reader import summary_info

    log = tmp_path / "s.mcap"
    proc = _start(["run", "paper", "--stop-time", "600", "--out", log], fmu_dir)
    try:
        pids = _wait_for(lambda: _drawer_pids(proc.pid), what="the drawing processes")
        partial = Path(str(log) + ".partial")
        # into the loop: the log holds chunks
        _wait_for(lambda: partial.exists() and partial.stat().st_size > 1_000_000, what="the log's first chunks")
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=120)
    finally:
        _end(proc)
    assert proc.returncode == code, err
    assert "Traceback" not in err
    assert not any(_alive(p) for p in pids)  # ended and reaped before the command left
    assert summary_info(log)["topics"]["/plant/outputs"] > 0
    assert not (tmp_path / "s_figures").exists()


def test_cosim_run_reports_a_drawing_process_that_died_as_a_figure_failure(fmu_dir, tmp_path):
    from cosim.log.reader import summary_info

    log = tmp_path / "d.mcap"
    proc = _start(["run", "paper", "--stop-time", "3", "--json", "--out", log], fmu_dir)
    try:
        pids = _wait_for(lambda: _drawer_pids(proc.pid), what="the drawing processes")
        os.kill(pids[0], signal.SIGKILL)
        out, err = proc.communicate(timeout=300)
    finally:
        _end(proc)
    assert proc.returncode == 1, err
    assert "Traceback" not in err and out == ""
    assert f"cannot write {tmp_path / 'd_figures'}: the drawing process {pids[0]}" in err
    assert "killed by SIGKILL" in err and f"(the log {log} is finished)" in err
    assert summary_info(log)["topics"]["/plant/outputs"] > 0


def _nice(pid: int) -> int:
    return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[16])


def test_the_drawing_processes_wait_at_a_lower_priority():
    from cosim.analysis.drawer import NICE, FigureDrawers

    drawers = FigureDrawers()
    try:
        pids = _wait_for(lambda: _drawer_pids(os.getpid()), what="the drawing processes")
        assert len(pids) == 2
        mine = os.getpriority(os.PRIO_PROCESS, 0)
        want = min(19, mine + NICE)
        _wait_for(lambda: all(_nice(p) == want for p in pids), what=f"nice {want} in {pids}")
    finally:
        drawers.close()


def test_the_drawing_processes_get_the_runs_priority_back_where_they_may(run_figures, tmp_path):
    """When the run ends, the processes draw at the run's priority (allowed for root or within
    RLIMIT_NICE; else they stay lower, which this test then cannot see): seen at the moment draw
    hands them their data."""
    import resource

    from cosim.analysis.drawer import NICE, FigureDrawers

    mine = os.getpriority(os.PRIO_PROCESS, 0)
    if os.geteuid() != 0 and resource.getrlimit(resource.RLIMIT_NICE)[0] < 20 - mine:
        pytest.skip("this user may not raise a priority again")
    drawers = FigureDrawers()
    try:
        pids = _wait_for(lambda: _drawer_pids(os.getpid()), what="the drawing processes")
        _wait_for(lambda: all(_nice(p) == min(19, mine + NICE) for p in pids), what="the lower priority")
        seen = []
        exchange = drawers._exchange

        def spied(procs, inputs):
            seen.extend(_nice(p.pid) for p in procs)
            return exchange(procs, inputs)

        drawers._exchange = spied
        report = drawers.draw(run_figures, tmp_path)
        assert len(report.written) == 4 and seen == [mine] * len(pids)
    finally:
        drawers.close()


@pytest.mark.slow  # the twin of the signal tests, by another way out
def test_a_run_killed_outright_leaves_no_drawing_process(fmu_dir, tmp_path):
    """SIGKILL gives the run no chance to end them: the kernel's parent-death signal (or their
    input closing) does."""
    proc = _start(["run", "paper", "--stop-time", "600", "--out", tmp_path / "k.mcap"], fmu_dir)
    try:
        pids = _wait_for(lambda: _drawer_pids(proc.pid), what="the drawing processes")
        proc.kill()
        proc.communicate(timeout=60)
    finally:
        _end(proc)
    _wait_for(lambda: not any(_alive(p) for p in pids), timeout=30, what="the drawing processes to end")
