"""Sweeps on Dask: expansion, validation, a 6-run sweep on a 2-worker local cluster, resume, plot."""

from __future__ import annotations

import argparse
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from .helpers import require  # noqa: E402

require("distributed", "sweeps need dask[distributed]: pip install -e '.[test]'")

from cosim.commands import sweep as sweep_command  # noqa: E402
from cosim.commands import sweep_plot as sweep_plot_command  # noqa: E402
from cosim.sweep import (  # noqa: E402
    RESULTS_FILE,
    SweepError,
    load_spec,
    prepare,
    read_results,
    run_sweep,
    spec_from_dict,
)
from cosim.sweep.plot import FRONT_LABEL, pareto_front, tradeoff_figure  # noqa: E402

STOP = 2.5
# mu = 1e-6 passes the checks before the run (it is in the FMU's range) and fails in it: the
# sampled loop diverges in the first outer step (values out of range are refused up front, exit 2)
MUS = [1.0, 2.0, 5.0, 1e-6, 10.0, 20.0]


def cosim(*argv) -> int:
    """The sweep subcommands as the owner wires them into ``cosim``, run in-process."""
    p = argparse.ArgumentParser(prog="cosim")
    sub = p.add_subparsers(dest="command", required=True)
    sweep_command.register(sub)
    sweep_plot_command.register(sub)
    args = p.parse_args([str(a) for a in argv])
    return args.func(args)


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def six_runs(tmp_path_factory, fmu_dir):
    """The issue's sweep: mu_x over 6 values, one that fails (mu = 1e-6), 2 local workers, with logs."""
    d = tmp_path_factory.mktemp("sweep6")
    spec = write(d / "six.toml", f'scenario = "paper"\nstop_time = {STOP}\n[grid]\n"posture.mu_x" = {MUS}\n')
    code = cosim("sweep", spec, "--out", d / "out", "--workers", 2, "--fmu-dir", fmu_dir, "--logs")
    return code, d / "out", spec


def test_six_runs_on_two_workers_one_invalid_design(six_runs):
    code, out, _ = six_runs
    assert code == 0
    header, rows = read_results(out / RESULTS_FILE)
    assert header[:4] == ["run_id", "posture.mu_x", "status", "error"]
    assert [float(r["posture.mu_x"]) for r in rows] == MUS  # rewritten in run order at the end
    assert [r["status"] for r in rows].count("ok") == 5
    (failed,) = [r for r in rows if r["status"] == "failed"]
    assert float(failed["posture.mu_x"]) == 1e-6
    # the diverging loop fails where the first impossible value appears (a non-finite posture
    # output, or the plant's step on one: which comes first depends on the gains' last digits);
    # the column names the failure, the instance and the time
    error = failed["error"]
    assert ("non-finite value" in error or "fmi2DoStep" in error) and "instance '" in error and "t = " in error
    assert failed["rms_position_error_m"] == ""
    assert len({r["worker"] for r in rows}) == 2  # both workers ran
    for r in rows:
        assert (out / r["log"]).stat().st_size > 0  # the failed run's log too, finished
    manifest = json.loads((out / "sweep.json").read_text())
    assert manifest["parameters"] == ["posture.mu_x"]
    assert manifest["runs"][failed["run_id"]] == ["posture.mu_x=1e-06"]


def test_each_ok_row_equals_the_run_done_alone(six_runs, fmu_dir, capsys):
    from cosim.cli import run_cli

    _, out, _ = six_runs
    header, rows = read_results(out / RESULTS_FILE)
    capsys.readouterr()
    for r in (r for r in rows if r["status"] == "ok"):
        code = run_cli(
            [
                "run",
                "paper",
                "--stop-time",
                str(STOP),
                "--set",
                f"posture.mu_x={r['posture.mu_x']}",
                "--json",
                "--no-log",
                "--fmu-dir",
                str(fmu_dir),
            ]
        )
        assert code == 0
        metrics = json.loads(capsys.readouterr().out)["metrics"]
        assert set(metrics) <= set(header)
        for name, value in metrics.items():
            assert float(r[name]) == pytest.approx(value, abs=1e-9, rel=0), (r["run_id"], name)


@pytest.mark.slow
def test_resume_keeps_ok_rows_and_reruns_the_rest_on_an_existing_cluster(six_runs, fmu_dir, tmp_path):
    from distributed import LocalCluster

    _, out, spec_path = six_runs
    d = tmp_path / "out"
    shutil.copytree(out, d)
    shutil.rmtree(d / "logs")
    header, rows = read_results(d / RESULTS_FILE)
    kept = [rows[0], rows[3], rows[4]]  # ok, failed, ok: as if interrupted after three runs
    lines = (d / RESULTS_FILE).read_text().splitlines()
    (d / RESULTS_FILE).write_text("\n".join([lines[0], lines[1], lines[4], lines[5]]) + "\n")
    assert cosim("sweep", spec_path, "--out", d, "--fmu-dir", fmu_dir) == 2  # exists, no --resume

    plan = prepare(load_spec(spec_path), fmu_dir=fmu_dir)
    seen = []

    def on_result(row, result):  # each row is on disk when reported
        seen.append(row["run_id"])
        assert len(read_results(d / RESULTS_FILE)[1]) == 2 + len(seen)

    with LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        result = run_sweep(plan, d, scheduler=cluster.scheduler_address, resume=True, logs=True, on_result=on_result)
    assert (result.n_skipped, result.n_ok, result.n_failed) == (2, 3, 1)
    assert sorted(seen) == sorted(r["run_id"] for r in rows if r not in (kept[0], kept[2]))
    _, again = read_results(d / RESULTS_FILE)
    assert [r["run_id"] for r in again] == [r["run_id"] for r in rows]
    assert again[0] == rows[0] and again[4] == rows[4]  # kept untouched, not rerun
    for new, old in zip(again, rows, strict=True):
        assert new["status"] == old["status"]
        if new["status"] == "ok":
            assert new["energy_J"] == old["energy_J"]  # the same numbers from another cluster
    assert (d / again[1]["log"]).stat().st_size > 0  # logs came back through the scheduler


def test_spec_structure_problems_are_all_reported(tmp_path, capsys):
    spec = write(
        tmp_path / "bad.toml",
        """
scenario = "paper"
stop_time = -1
colour = "red"
[grid]
"posture.mu_x" = []
"mu_y" = [1.0]
"attitude.rho" = [0.1, 0.1]
"posture.mu_z,posture.mu_z" = [1.0]
[random]
n = 0
"attitude.zeta" = [2.0, 1.0]
""",
    )
    assert cosim("sweep", spec) == 2
    err = capsys.readouterr().err
    for text in (
        "unknown key 'colour'",
        "stop_time = -1",
        "'posture.mu_x' = [] must be a non-empty list",
        "'mu_y' in key 'mu_y' must be instance.variable",
        "a value is listed twice",
        "names a parameter twice",
        "random.n = 0",
        "low must be <= high",
    ):
        assert text in err, text
    assert "Traceback" not in err
    assert all(line.startswith("cosim: ") for line in err.splitlines())


def test_spec_names_and_values_are_checked_against_the_fmus(tmp_path, fmu_dir, capsys):
    spec = write(
        tmp_path / "names.toml",
        """
scenario = "paper"
[parameters]
"attitude.gain_rule" = 3.5
[grid]
"nothing.x" = [1.0]
"posture.mu_q" = [1.0]
"posture.k1_x" = [1.0]
"attitude.rho" = ["high", 0.2]
"posture.mu_x,posture.mu_y" = [1.0, true]
[random]
n = 2
"posture.feedforward" = [0, 1]
"plant.substeps" = [1.0, 2.5]
""",
    )
    assert cosim("sweep", spec, "--fmu-dir", fmu_dir) == 2
    err = capsys.readouterr().err
    for text in (
        "unknown instance 'nothing'",
        "unknown variable posture.mu_q; the parameters of 'posture' are",
        "posture.k1_x is a calculatedParameter, not a parameter",
        "attitude.rho = 'high': expected a Real",
        "posture.mu_y = True: expected a Real",
        "needs a Real or Integer variable, not String",
        "low and high must be integers",
    ):
        assert text in err, text
    assert "attitude.gain_rule" not in err  # 3.5 is a fine string
    assert "Traceback" not in err


def test_tied_keys_and_seeded_draws_expand_reproducibly(fmu_dir):
    data = {
        "scenario": "paper",
        "stop_time": 1.0,
        "grid": {"posture.mu_x,posture.mu_y,posture.mu_z": [1, 2.5], "attitude.gain_rule": ["paper", "zeta"]},
        "random": {"n": 3, "seed": 7, "attitude.rho": [0.1, 0.3], "plant.substeps": [1, 4]},
    }
    plan = prepare(spec_from_dict(data), fmu_dir=fmu_dir)
    assert len(plan.runs) == 2 * 2 * 3
    assert plan.spec.columns == [
        "posture.mu_x,posture.mu_y,posture.mu_z",
        "attitude.gain_rule",
        "attitude.rho",
        "plant.substeps",
    ]
    first = plan.runs[0]
    assert first.sets[:3] == ("posture.mu_x=1.0", "posture.mu_y=1.0", "posture.mu_z=1.0")  # Real: 1 -> 1.0
    assert first.scenario.parameters["posture"]["mu_z"] == "1.0" and first.scenario.stop_time == 1.0
    rho = [r.values["attitude.rho"] for r in plan.runs]
    assert rho[:3] == rho[3:6]  # every grid point sees the same draws
    assert all(0.1 <= v <= 0.3 for v in rho) and len(set(rho)) == 3
    assert all(isinstance(r.values["plant.substeps"], int) and 1 <= r.values["plant.substeps"] <= 4 for r in plan.runs)
    assert f"attitude.rho={rho[0]!r}" in first.sets  # repr: exactly the drawn float
    assert len({r.run_id for r in plan.runs}) == len({r.key for r in plan.runs}) == 12
    again = prepare(spec_from_dict(data), fmu_dir=fmu_dir)
    assert [r.run_id for r in again.runs] == [r.run_id for r in plan.runs]
    with pytest.raises(SweepError, match="nothing to vary"):
        spec_from_dict({"scenario": "paper"})


def test_builtin_example_sweeps_mu_and_rho():
    spec = load_spec("mu_rho")
    (mu, rho) = spec.grid
    assert mu.names == ("posture.mu_x", "posture.mu_y", "posture.mu_z")
    assert min(mu.values) == 1 and max(mu.values) == 50 and rho.values == (0.1, 0.2, 0.5)
    assert spec.n_runs == len(mu.values) * 3


def test_pareto_front_minimizes_both():
    x = [1.0, 2.0, 3.0, 2.0, 2.0, 4.0, math.nan, 1.0, 0.5]
    y = [3.0, 1.0, 0.0, 2.0, 1.0, 0.0, -9.0, 3.0, 5.0]
    # (2, 1) twice: identical points are both on the front; (4, 0) is beaten by (3, 0);
    # (1, 3) twice on it; NaN never
    assert pareto_front(x, y).tolist() == [True, True, True, False, True, False, False, True, True]
    assert pareto_front([], []).tolist() == []


def _table(tmp_path: Path) -> Path:
    d = tmp_path / "sweep"
    d.mkdir()
    rows = [  # run_id, mu, rule, status, rms error, energy
        ("0000-a", 1.0, "paper", "ok", 0.10, 900.0),
        ("0001-b", 2.0, "paper", "ok", 0.20, 800.0),
        ("0002-c", 5.0, "zeta", "ok", 0.25, 850.0),  # dominated by 0001
        ("0003-d", -1.0, "zeta", "failed", "", ""),
        ("0004-e", 50.0, "zeta", "ok", 2.00, 700.0),
    ]
    text = "run_id,posture.mu_x,attitude.gain_rule,status,error,rms_position_error_m,energy_J\n"
    text += "".join(f"{a},{b},{c},{s},{'bad' if s == 'failed' else ''},{e},{j}\n" for a, b, c, s, e, j in rows)
    (d / RESULTS_FILE).write_text(text)
    return d


def test_sweep_plot_writes_a_png_with_the_front_marked(tmp_path, capsys):
    from cosim.sweep.plot import load_sweep

    d = _table(tmp_path)
    assert cosim("sweep-plot", d) == 0
    out = capsys.readouterr().out
    png = d / "tradeoff.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "0001-b" in out and "0002-c" not in out
    _, params, rows = load_sweep(d)
    assert params == ["posture.mu_x", "attitude.gain_rule"]
    fig = tradeoff_figure(rows, params)
    assert len([ax for ax in fig.axes if ax.get_xlabel()]) == 2  # one panel per parameter
    for ax in fig.axes:
        if not ax.get_xlabel():
            continue  # colour bar
        (front,) = [ln for ln in ax.get_lines() if ln.get_label().startswith(FRONT_LABEL)]
        np.testing.assert_allclose(front.get_xydata(), [[0.10, 900.0], [0.20, 800.0], [2.00, 700.0]])
        assert ax.get_xscale() == "log"  # errors span 0.1 to 2 m
    assert cosim("sweep-plot", d, "--color", "attitude.rho") == 2
    assert cosim("sweep-plot", tmp_path / "nowhere") == 2


@pytest.mark.parametrize("scenario", ["paper", "quadcopter.ssp"])
def test_the_bundle_is_self_contained(scenario, fmu_dir, tmp_path, monkeypatch):
    from cosim.core.system import load_system
    from cosim.sweep import worker as sweep

    monkeypatch.setattr(sweep, "cache_root", lambda: tmp_path / "cache")
    monkeypatch.setattr(sweep, "_MATERIALIZED", {})
    ref = str(fmu_dir / scenario) if scenario.endswith(".ssp") else scenario
    plan = prepare(
        spec_from_dict({"scenario": ref, "stop_time": 1.0, "grid": {"attitude.rho": [0.1]}}), fmu_dir=fmu_dir
    )
    ssd = sweep.materialize(plan.bundle)
    assert ssd.parent.parent == tmp_path / "cache" and sweep.materialize(plan.bundle) == ssd
    system = load_system(ssd)
    assert [c.name for c in system.components] == ["trajectory", "posture", "attitude", "plant"]
    for c in system.components:
        assert c.source.parent == ssd.parent and c.source.read_bytes() == (fmu_dir / c.source.name).read_bytes()


@pytest.mark.slow
def test_sweep_benchmark_runs_and_measures_its_baseline_like_the_parallel_one(fmu_dir, monkeypatch):
    """Every run ok, and bare_s and bare_parallel_s both from plain processes (_bare_processes)."""
    from cosim.bench import sweep

    calls = []
    real = sweep._bare_processes
    monkeypatch.setattr(sweep, "_bare_processes", lambda sc, n, tmp: calls.append((len(sc), n)) or real(sc, n, tmp))
    r = sweep.benchmark_sweep(n_runs=2, stop_time=0.2, worker_counts=(1,), repeats=1, fmu_dir=fmu_dir)
    rnd = r["rounds"][0]
    assert rnd[1]["ok"] == 2 and rnd[1]["failed"] == 0
    assert sorted(calls) == [(2, 1), (2, 1)]  # the baseline and the "parallel" run, measured alike
    assert r["bare_s"] > 0 and r["bare_parallel_s"] > 0 and r["task_s"][1] > 0
    # each task did the work of a bare run: the same stop time, so the same number of plant steps
    assert r["n_runs"] == 2 and r["stop_time"] == 0.2


def test_sweep_benchmark_refuses_a_sweep_with_a_failed_run(tmp_path):
    from types import SimpleNamespace

    from cosim.bench import sweep

    results = tmp_path / "results.csv"
    results.write_text("run_id,status,error\n0,ok,\n1,failed,FmuError: mu_x = -1\n")
    with pytest.raises(RuntimeError, match="1 of 2 runs ok.*mu_x = -1"):
        sweep._require_all_ok(SimpleNamespace(n_ok=1, n_failed=1, results=results), 2, "round 0")
    sweep._require_all_ok(SimpleNamespace(n_ok=2, n_failed=0, results=results), 2, "round 0")


def test_a_parameter_set_twice_by_the_spec_is_named_with_both_places():
    with pytest.raises(SweepError) as info:
        spec_from_dict(
            {
                "scenario": "paper",
                "parameters": {"attitude.rho": 0.2},
                "grid": {"posture.mu_x,attitude.rho": [1.0, 2.0]},
            }
        )
    assert info.value.problems == [
        "grid.'posture.mu_x,attitude.rho': attitude.rho is already set by parameters.'attitude.rho'"
    ]


def test_random_draws_are_numpys_seeded_uniform_draws_the_same_for_every_grid_point(fmu_dir):
    import numpy as np

    spec = spec_from_dict(
        {
            "scenario": "paper",
            "stop_time": 1.0,
            "grid": {"attitude.rho": [0.1, 0.2]},
            "random": {"n": 3, "seed": 7, "plant.wind_speed": [0.0, 5.0]},
        }
    )
    plan = prepare(spec, fmu_dir=fmu_dir)
    rng = np.random.default_rng(7)
    expected = [float(rng.uniform(0.0, 5.0)) for _ in range(3)]
    assert [r.values["plant.wind_speed"] for r in plan.runs] == expected + expected
    assert [r.values["attitude.rho"] for r in plan.runs] == [0.1] * 3 + [0.2] * 3
    assert plan.runs[4].sets[-1] == f"plant.wind_speed={expected[1]!r}"
