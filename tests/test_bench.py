"""``cosim bench`` reports every key; its direct-call run computes what the co-simulation computes."""

from __future__ import annotations

import json

import pytest

from .test_cli import cosim

KEYS = (
    "real_time_factor",
    "real_time_factor_no_log",
    "fmi_overhead_ratio",
    "logging_overhead_ratio",
    "floor_ratio",
    "peak_rss_mb",
    "mcap_bytes_per_sim_s",
)


@pytest.mark.slow
def test_bench_json_has_every_key_and_equal_work(fmu_dir, tmp_path):
    """Every run steps every instance as often as the others; the log holds what ``cosim run`` writes."""
    from cosim.run.runner import run_scenario
    from cosim.scenario.load import load_scenario, with_overrides

    r = cosim("bench", "--stop-time", "1", "--repeat", "1", "--json", fmu_dir=fmu_dir)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    for key in KEYS:
        assert isinstance(d[key], float) and d[key] > 0, key
    # runs 1-3 fly the same loop: the same final error (no durations are asserted)
    errs = d["final_position_error_m"]
    assert errs["logged"] == errs["no_log"]
    assert d["logging_overhead_ratio_inline"] > 0 and d["real_time_factor_inline_log"] > 0
    assert errs["direct"] == pytest.approx(errs["no_log"], rel=1e-9)
    work = d["work"]
    assert set(work) == {"logged", "logged_inline", "no_log", "direct", "floor"}
    for name, counts in work.items():
        assert counts == {"trajectory": 100, "posture": 100, "attitude": 500, "plant": 1000}, name
    assert d["warm_up_rounds"] == 1
    # single FMI calls through the project's library (differences of timings: reported, not bounded)
    assert d["fmi_library"] == "native" and d["fmi_call_ctypes_us"] > 0
    for key in ("fmi_get_real_60_us", "fmi_set_real_4_us", "fmi_do_step_overhead_us"):
        assert isinstance(d[key], float) and abs(d[key]) < 1e3, key
    # run 1 logs through the writer process; libcosim ran the same system over the same time
    assert d["log_writer"] == "process" and d["log_waits"] >= 0 and d["log_writer_cpu_s"] > 0
    # the compiled tick loop (run 1b's recorder samples in Python, inside it)
    assert d["tick_loops"] == {"logged": "c", "logged_inline": "c", "no_log": "c", "floor": "c"}
    assert set(d["cpu_s"]) == set(work)
    # the pipeline's cost over the model's own (direct calls): the pipeline_ratio
    assert d["pipeline_ratio"] == pytest.approx(d["wall_s"]["logged"] / d["wall_s"]["direct"])
    # a whole 0.01 s cosim run in a fresh process, and the paper's four figures of a run
    assert isinstance(d["startup_s"], float) and d["startup_s"] > 0
    assert isinstance(d["figures_s"], float) and d["figures_s"] > 0 and d["figures_drawn"] == 4
    assert d["startup_cpu_s"] > 0 and d["figures_cpu_s"] > 0
    if bench_has_libcosim():
        assert d["libcosim_ratio"] > 0 and d["libcosim_ratio_no_log"] > 0
        assert d["libcosim_ratio"] == pytest.approx(d["libcosim_wall_s"] / d["wall_s"]["logged"])
        # every plant output observed after each of the plant's 1000 steps
        assert d["libcosim_work"]["plant"] == work["logged"]["plant"]
        assert d["libcosim_work"]["plant_outputs_observed"] >= 12
    # the bench's recorder writes the messages of a recorded run of the same length
    s = run_scenario(with_overrides(load_scenario("paper"), stop_time=1.0), log=tmp_path / "p.mcap", fmu_dir=fmu_dir)
    assert d["log_messages_per_sim_s"] == s.summary["log_messages"]


def bench_has_libcosim() -> bool:
    from cosim.bench.pipeline import libcosim_available

    return libcosim_available()


def test_bench_rejects_a_bad_stop_time():
    r = cosim("bench", "--stop-time", "-1")
    assert r.returncode == 2 and "--stop-time" in r.stderr


def test_bench_discards_a_warm_up_round_and_keeps_the_best_of_the_rest(fmu_dir, monkeypatch, tmp_path):
    from cosim.bench import pipeline as bench

    walls = iter([0.1, 9.0, 5.0, 3.0])  # warm-up fastest: it must not count
    calls = []

    def fake_round(stop_time, *, log, fmu_dir, null_system, libcosim=False):
        calls.append(stop_time)
        log.write_bytes(b"x" * 10)
        w = next(walls)
        return {
            k: {
                "wall_s": w,
                "cpu_s": w,
                "final_position_error_m": 0.0,
                "log_messages": 10,
                "work": {},
                "log_writer": "process",
                "log_wait_s": 0.0,
                "log_waits": 0,
                "log_writer_cpu_s": 0.0,
            }
            for k in ("logged", "logged_inline", "no_log", "direct", "floor")
        }

    monkeypatch.setattr(bench, "_round", fake_round)
    monkeypatch.setattr(bench, "build_null_fmus", lambda out: tmp_path / "null.ssd")
    startups = iter([0.7, 0.5, 0.9])
    monkeypatch.setattr(bench, "startup_run", lambda fmu_dir, out: {"wall_s": next(startups)})
    figures = iter([1.2, 1.4, 1.1])
    monkeypatch.setattr(bench, "figures_run", lambda t, fmu_dir, out: {"wall_s": next(figures), "figures": 4})
    r = bench.run_bench(1.0, repeat=3, fmu_dir=fmu_dir)
    assert len(calls) == 4
    assert r["wall_s"]["logged"] == 3.0
    assert r["startup_s"] == 0.5 and r["figures_s"] == 1.1  # the best of repeat, like the runs


def test_the_startup_run_is_a_whole_cosim_run_in_a_fresh_process(fmu_dir, tmp_path):
    from cosim.bench import pipeline as bench
    from cosim.log.reader import summary_info

    r = bench.startup_run(fmu_dir, tmp_path)
    assert r["wall_s"] > 0 and r["cpu_s"] > 0
    log = tmp_path / "startup.mcap"
    assert summary_info(log)["topics"]["/plant/outputs"] == 11  # 0.01 s at 1 kHz, start and stop included
    assert not (tmp_path / "startup_figures").exists()  # --no-plot
    # a run that fails is an error, not a time
    with pytest.raises(RuntimeError, match="exit 2"):
        bench.startup_run(fmu_dir, tmp_path, args=("--set", "attitude.rho=2"))


def test_direct_loop_counts_its_work_and_matches_the_cosimulation(fmu_dir):
    from cosim.bench import pipeline as bench

    d = bench.direct_loop(0.3)
    assert d["work"] == {"trajectory": 30, "posture": 30, "attitude": 150, "plant": 300}
    c = bench._cosim(0.3, log=None, fmu_dir=fmu_dir)
    assert c["work"] == d["work"]
    assert c["final_position_error_m"] == pytest.approx(d["final_position_error_m"], rel=1e-9)


def test_the_figures_are_timed_as_cosim_run_draws_them(fmu_dir, tmp_path):
    """``figures_s`` times the drawing processes started with the run, as ``cosim run`` has them:
    the bench's process never imports matplotlib, and the four files are written."""
    import subprocess
    import sys

    from cosim.bench import pipeline

    probe = "import atexit, sys; atexit.register(lambda: print('MPL', 'matplotlib' in sys.modules))\n"
    out = tmp_path / "figures"
    r = subprocess.run(
        [sys.executable, "-c", probe + pipeline._FIGURES, "0.5", str(fmu_dir), str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    result, probed = r.stdout.strip().splitlines()[-2:]
    assert probed == "MPL False" and json.loads(result)["figures"] == 4
    assert sorted(p.name for p in out.iterdir()) == [
        "fig3_path.png",
        "fig4_states.png",
        "fig5_errors.png",
        "fig6_inputs.png",
    ]
