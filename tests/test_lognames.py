"""Which log a run writes: its name says its configuration, and its figures go with it."""

from __future__ import annotations

import json

import pytest

from cosim.cli import run_cli
from cosim.scenario.load import BUILTIN_DIR


def run(capsys, fmu_dir, *args) -> dict:
    """``cosim run paper --stop-time 0.05 --json ARGS`` in-process: its summary."""
    capsys.readouterr()
    code = run_cli(["run", *args, "--json", "--fmu-dir", str(fmu_dir)])
    out = capsys.readouterr()
    assert code == 0, out.err
    return json.loads(out.out)


@pytest.fixture
def here(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


SHORT = ["paper", "--stop-time", "0.05", "--no-plot"]
EVENT = ["--event", "0.02:plant.payload_mass=0.05"]


def test_events_and_scenario_event_files_get_a_log_of_their_own(here, fmu_dir, capsys):
    plain = run(capsys, fmu_dir, *SHORT)["log"]
    assert plain == "logs/paper.mcap"
    with_event = run(capsys, fmu_dir, *SHORT, *EVENT)["log"]
    events_file = here / "events.json"
    events_file.write_text(
        json.dumps({"events": [{"time": 0.02, "model": "plant", "variable": "payload_mass", "value": 0.05}]})
    )
    from_file = run(capsys, fmu_dir, *SHORT, "--scenario-events", str(events_file))["log"]
    other = run(capsys, fmu_dir, *SHORT, "--event", "0.03:plant.payload_mass=0.05")["log"]
    assert len({plain, with_event, from_file, other} - {plain}) == 2  # the file's event is --event's
    assert with_event == from_file and other != with_event
    # an override with and without an event: two configurations, two logs
    mu = run(capsys, fmu_dir, *SHORT, "--set", "posture.mu_x=2.5")["log"]
    mu_event = run(capsys, fmu_dir, *SHORT, "--set", "posture.mu_x=2.5", *EVENT)["log"]
    assert mu != mu_event and plain not in (mu, mu_event)


def test_spellings_of_one_value_share_one_log(here, fmu_dir, capsys):
    a = run(capsys, fmu_dir, *SHORT, "--set", "attitude.rho=0.1", "--set", "posture.mu_x=3")["log"]
    b = run(capsys, fmu_dir, *SHORT, "--set", "posture.mu_x=3.0", "--set", "attitude.rho=0.10")["log"]
    assert a == b != "logs/paper.mcap"
    # the scenario's own value given again is the scenario as written
    assert run(capsys, fmu_dir, *SHORT, "--set", "attitude.rho=0.20")["log"] == "logs/paper.mcap"


def test_a_copy_of_a_builtin_scenario_does_not_take_its_log(here, fmu_dir, capsys):
    copy = here / "mine.toml"
    copy.write_text((BUILTIN_DIR / "paper.toml").read_text().replace('"posture.mu_x" = 2.0', '"posture.mu_x" = 4.0'))
    log = run(capsys, fmu_dir, str(copy), "--stop-time", "0.05", "--no-plot")["log"]
    assert log.startswith("logs/paper-") and log.endswith(".mcap")
    assert not (here / "logs" / "paper.mcap").exists()


def test_the_figures_go_with_their_log(here, fmu_dir, capsys):
    drawn = run(capsys, fmu_dir, "paper", "--stop-time", "0.05")
    figures = here / "logs" / "paper_figures"
    assert sorted(p.name for p in figures.iterdir()) == sorted(p.rsplit("/", 1)[1] for p in drawn["figures"])
    mine = figures / "notes.txt"  # not a figure: stays
    mine.write_text("mine")
    run(capsys, fmu_dir, *SHORT)  # the log is replaced, no figures drawn: the old ones go
    assert [p.name for p in figures.iterdir()] == ["notes.txt"]
    mine.unlink()
    run(capsys, fmu_dir, "paper", "--stop-time", "0.05")
    run(capsys, fmu_dir, *SHORT)
    assert not figures.exists()  # nothing else in it: the folder goes too


def test_a_failed_run_takes_the_old_figures_with_the_log_it_replaces(here, fmu_dir, capsys):
    run(capsys, fmu_dir, "paper", "--stop-time", "0.05", "--out", "logs/f.mcap")
    assert (here / "logs" / "f_figures").is_dir()
    capsys.readouterr()
    # rotor 1 at 60 % from the start: the vehicle rolls over and the state leaves its bounds
    code = run_cli(
        [
            "run",
            "paper",
            "--stop-time",
            "15",
            "--out",
            "logs/f.mcap",
            "--force",
            "--fmu-dir",
            str(fmu_dir),
            "--set",
            "plant.rotor_health_1=0.6",
        ]
    )
    err = capsys.readouterr().err
    assert code == 1, err
    assert "finished" in err
    assert not (here / "logs" / "f_figures").exists()


def test_the_log_metadata_holds_the_parameters_as_json(here, fmu_dir, capsys):
    from mcap.reader import make_reader

    log = run(capsys, fmu_dir, *SHORT, "--set", "plant.preset=os4")["log"]
    with open(here / log, "rb") as f:
        (meta,) = [m for m in make_reader(f).iter_metadata() if "parameters" in m.metadata]
    params = json.loads(meta.metadata["parameters"])
    assert params["plant.preset"] == "os4" and params["posture.mu_x"] == 2.0


def test_sweep_run_ids_cover_event_fields(fmu_dir, tmp_path):
    from cosim.sweep.plan import prepare
    from cosim.sweep.spec import spec_from_dict

    def ids(values):
        data = {
            "scenario": "paper-motor-fault",
            "stop_time": 1.0,
            "grid": {"events.0.set.plant.rotor_health_1": values},
        }
        return [r.key for r in prepare(spec_from_dict(data), fmu_dir=fmu_dir).runs]

    first, second = ids([0.5, 0.9]), ids([0.6, 0.8])
    assert len(set(first)) == 2 and not set(first) & set(second)
    assert ids([0.5, 0.90]) == first
