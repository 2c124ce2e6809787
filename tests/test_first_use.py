"""What a new user sees on a first run: messages in silent stretches, honest speed,
figures and a layout that match the README."""

from __future__ import annotations

import json

import pytest

from cosim.cli import run_cli


@pytest.fixture
def here(tmp_path, monkeypatch, fmu_dir):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COSIM_FMU_DIR", str(fmu_dir))
    return tmp_path


@pytest.fixture(scope="module")
def short_log(tmp_path_factory, fmu_dir):
    from cosim.run.runner import run_scenario
    from cosim.scenario.load import load_scenario, with_overrides

    log = tmp_path_factory.mktemp("first") / "short.mcap"
    run_scenario(with_overrides(load_scenario("paper"), stop_time=1.0), log=log, fmu_dir=fmu_dir)
    return log


@pytest.mark.slow
def test_the_first_build_and_the_plotting_say_what_takes_the_time(here, capsys):
    fresh = here / "fmus"
    assert run_cli(["run", "paper", "--stop-time", "0.1", "--fmu-dir", str(fresh)]) == 0
    err = capsys.readouterr().err
    assert f"building the FMUs into {fresh}" in err
    assert "drawing the figures into logs/paper_figures" in err
    assert run_cli(["run", "paper", "--stop-time", "0.1", "--no-plot", "--fmu-dir", str(fresh)]) == 0
    err = capsys.readouterr().err
    assert "building the FMUs" not in err and "drawing the figures" not in err  # up to date, no figures


def test_the_sweep_benchmark_reports_progress(monkeypatch):
    import cosim.sweep as sweep
    from cosim.bench import sweep as bench

    said = []

    def fake_run_sweep(plan, out_dir, workers=None, **kwargs):
        out_dir.mkdir(parents=True)
        (out_dir / sweep.RESULTS_FILE).write_text("run_id,wall_s\n" + "".join(f"{r.run_id},0.1\n" for r in plan.runs))
        return sweep.SweepResult(
            out_dir, out_dir / sweep.RESULTS_FILE, len(plan.runs), n_ok=len(plan.runs), run_s=1.0, wall_s=1.0
        )

    monkeypatch.setattr(bench, "run_sweep", fake_run_sweep)
    monkeypatch.setattr(bench, "_bare_processes", lambda scenarios, n, tmp: 1.0)
    monkeypatch.setattr(
        bench, "fixed_costs", lambda scenarios, tmp: {"fixed_per_run_s": 0.1, "fixed_fraction_of_60s_loop": 0.01}
    )
    monkeypatch.setattr("cosim.run.runner.run_scenario", lambda *a, **k: None)
    bench.benchmark_sweep(n_runs=2, stop_time=0.1, worker_counts=(2, 1), progress=said.append)
    assert said[0] == "round 1/1: 2 runs of 0.1 s on 2 worker(s)"
    assert len(said) == 4 and "plain processes" in said[-2] and "fixed cost" in said[-1]


def test_the_live_speed_does_not_count_the_wait_for_a_viewer(here, capsys):
    code = run_cli(
        ["run", "paper", "--stop-time", "0.2", "--no-log", "--json", "--live", "--port", "0", "--live-wait", "1.5"]
    )
    assert code == 0
    s = json.loads(capsys.readouterr().out)
    assert s["viewer_wait_s"] >= 1.4  # nobody connected: the whole timeout was waited
    assert s["real_time_factor"] == pytest.approx(s["stop_time"] / s["wall_s"])
    assert s["live"]["waited_s"] == s["viewer_wait_s"]


def test_figure_6_tells_the_four_rotors_apart(short_log):
    from cosim.analysis.plot import FIGURES, collect_series
    from cosim.log.reader import read_topics

    ((_, draw, needs),) = [f for f in FIGURES if f[0] == "fig6_inputs.png"]
    fig = draw(collect_series(read_topics(short_log, list(needs))))
    rotor_axes = [ax for ax in fig.axes if any(line.get_label() == "w1" for line in ax.get_lines())]
    (ax,) = rotor_axes
    lines = [line for line in ax.get_lines() if line.get_label() in ("w1", "w2", "w3", "w4")]
    assert len({line.get_color() for line in lines}) == 4
    assert len({line.get_linestyle() for line in lines}) == 4
    # and a panel of the differences, where the rotors separate
    assert any(line.get_label() == "w1 - mean" for a in fig.axes for line in a.get_lines())


def _rows(values):
    return [
        {
            "run_id": f"{i:04d}-x",
            "attitude.rho": v,
            "status": "ok",
            "rms_position_error_m": str(0.2 + 0.01 * i),
            "energy_J": str(6541.8 + 0.1 * i),
        }
        for i, v in enumerate(values)
    ]


def test_sweep_plot_one_value_has_no_colour_bar_and_energy_has_no_offset():
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from cosim.sweep.plot import tradeoff_figure

    fig = tradeoff_figure(_rows(["0.2", "0.2", "0.2"]), ["attitude.rho"])
    FigureCanvasAgg(fig).draw()
    assert len(fig.axes) == 1  # no colour bar for a parameter that takes one value
    ax = fig.axes[0]
    assert ax.yaxis.get_major_formatter().get_offset() == ""  # 6541.8 ... not "+6.54e3"
    assert any("attitude.rho = 0.2" in t.get_text() for t in ax.get_legend().get_texts())
    fig = tradeoff_figure(_rows(["0.1", "0.2", "0.5"]), ["attitude.rho"])
    assert len(fig.axes) == 2  # several values: the colour bar stays


def test_layout_legends_hide_no_data():
    from importlib.resources import files

    layout = json.loads(files("cosim.layouts").joinpath("quadcopter.json").read_text())
    plots = {k: v for k, v in layout["configById"].items() if k.startswith("Plot!")}
    assert len(plots) == 5
    assert {v["legendDisplay"] for v in plots.values()} == {"top"}  # above the plot, not over the curves


def test_the_front_rotor_is_red_as_the_readme_says():
    from cosim.log.foxglove import airframe_scene

    scene = airframe_scene(0, 0.225, thrusts=[1.1, 1.2, 1.3, 1.4])
    (airframe,) = [e for e in scene["entities"] if e["id"] == "airframe"]
    arrows = airframe["arrows"]
    front = max(range(4), key=lambda i: arrows[i]["pose"]["position"]["x"])  # the rotor at +x
    reds = [i for i, a in enumerate(arrows) if a["color"]["r"] > 0.8 and a["color"]["g"] < 0.3]
    assert reds == [front]
    disc = airframe["cylinders"][front]["color"]
    assert disc["r"] > 0.8 and disc["g"] < 0.3


def test_the_container_build_is_announced(fmu_dir, monkeypatch):
    import build_fmu.container as container

    built = []
    monkeypatch.setattr(container, "build_container", lambda system, out: built.append(out))
    said = []
    container.ensure_container(fmu_dir, force=True, announce=said.append)
    assert built == [fmu_dir] and len(said) == 1 and "QuadcopterSystem.fmu" in said[0]
