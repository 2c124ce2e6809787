"""Every problem before the run: declared bounds, the model's rules, located messages.

Each test here failed on an earlier version of the code: bad values came back from the first FMU that
refused them (exit 1, the first problem only), ``cosim check`` dropped an invalid override, a run
with ``--set`` replaced the scenario's own log, missing extras had different exit codes.
"""

from __future__ import annotations

import json
import math
import sys
import zipfile
from xml.etree import ElementTree

import pytest

from cosim.cli import run_cli
from cosim.util.extras import EXIT_MISSING_EXTRA


@pytest.fixture
def here(tmp_path, monkeypatch, fmu_dir):
    """Run the command line in-process in an empty folder, with the session's FMUs."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COSIM_FMU_DIR", str(fmu_dir))
    return tmp_path


def _lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if line.startswith("cosim: ")]


def test_every_bad_value_is_listed_at_once_with_exit_2(here, capsys):
    code = run_cli(
        [
            "run",
            "paper",
            "--set",
            "attitude.rho=2",
            "--set",
            "plant.preset=foo",
            "--set",
            "posture.feedforward=bogus",
            "--set",
            "plant.substeps=0",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2
    lines = _lines(err)
    assert "cosim: --set attitude.rho=2: attitude.rho = 2.0 must be in the open interval (0, 1)" in lines
    assert "cosim: --set plant.preset=foo: plant.preset = 'foo' must be one of f450, os4, crazyflie" in lines
    assert any(
        line.startswith("cosim: --set posture.feedforward=bogus:") and "state, reduced, none" in line for line in lines
    )
    assert any("plant.substeps = 0" in line and ">= 1" in line for line in lines)
    assert "Traceback" not in err and "fmi2" not in err  # nothing came from an FMU
    assert not (here / "logs").exists()  # refused before anything was written


def test_scenario_file_values_are_named_by_file_and_line(here, capsys):
    scenario = here / "bad.toml"
    scenario.write_text('name = "bad"\nstop_time = 1.0\n\n[parameters]\n"attitude.rho" = 1.5\n"plant.body" = "soft"\n')
    code = run_cli(["run", str(scenario), "--set", "posture.mu_x=-3"])
    lines = _lines(capsys.readouterr().err)
    assert code == 2
    assert f"cosim: {scenario}:5: attitude.rho = 1.5 must be in the open interval (0, 1)" in lines
    assert f"cosim: {scenario}:6: plant.body = 'soft' must be one of paper, rigid" in lines
    assert any(line.startswith("cosim: --set posture.mu_x=-3: posture.mu_x = -3.0") for line in lines)


def test_check_refuses_the_override_it_used_to_drop(here, capsys):
    assert run_cli(["check", "--set", "plant.m=-1"]) == 2
    err = capsys.readouterr().err
    assert "plant.m = -1.0 kg must be finite and > 0" in err
    assert run_cli(["check", "--set", "plant.m=0.6", "--json"]) == 0  # a valid override is taken


def test_the_fmus_declare_their_bounds(fmu_dir):
    def variables(model):
        with zipfile.ZipFile(fmu_dir / f"{model}.fmu") as z:
            root = ElementTree.fromstring(z.read("modelDescription.xml"))
        return {v.get("name"): v for v in root.iter("ScalarVariable")}

    att = variables("AttitudeController")
    assert (att["rho"].find("Real").get("min"), att["rho"].find("Real").get("max")) == ("0.0", "1.0")
    assert "paper, zeta" in att["gain_rule"].get("description")
    post = variables("PostureController")
    assert (post["mu_x"].find("Real").get("min"), post["mu_x"].find("Real").get("max")) == ("1e-06", "1000000.0")
    plant = variables("QuadcopterPlant")
    assert plant["substeps"].find("Integer").get("min") == "1"
    assert plant["m"].find("Real").get("min") == "0.0"
    assert plant["seed"].find("Integer").get("min") == "0"
    assert plant["wind_direction"].find("Real").get("min") is None  # any direction
    assert all(p in plant["preset"].get("description") for p in ("f450", "os4", "crazyflie"))


def test_model_problems_without_an_fmu():
    from cosim.scenario.validate import model_problems

    found = model_problems(
        "QuadcopterPlant", "plant", {"preset": "nope", "m": -1.0, "body": "x", "gust_length": 0.0, "seed": -2}
    )
    text = [p.message for p in found]
    assert len(found) == 5, text
    assert {p.name for p in found} == {"preset", "m", "body", "gust_length", "seed"}
    assert model_problems("AttitudeController", "attitude", {"rho": 0.5, "gain_rule": "zeta", "zeta": 0.7}) == []
    # a cross rule of the model package: w_min must be below the preset's w_max
    (p,) = model_problems("QuadcopterPlant", "plant", {"rotor_limits": True, "w_min": 1e4})
    assert p.name == "w_min" and "w_max" in p.message


def test_sweep_values_are_checked_before_anything_is_submitted(here, capsys, fmu_dir):
    spec = here / "bad.toml"
    spec.write_text(
        'scenario = "paper"\nstop_time = 1.0\n[grid]\n"attitude.rho" = [0.2, 2.0]\n"plant.preset" = ["f450", "x"]\n'
    )
    code = run_cli(["sweep", str(spec), "--dry-run"])
    lines = _lines(capsys.readouterr().err)
    assert code == 2
    assert f"cosim: {spec}: grid.'attitude.rho': attitude.rho = 2.0 must be in the open interval (0, 1)" in lines
    assert f"cosim: {spec}: grid.'plant.preset': plant.preset = 'x' must be one of f450, os4, crazyflie" in lines
    assert len(lines) == 2  # each problem once, not once per run


def test_sweep_dry_run_prints_the_plan_and_runs_nothing(here, capsys):
    spec = here / "ok.toml"
    spec.write_text(
        'scenario = "paper"\nstop_time = 1.0\n[grid]\n"posture.mu_y,posture.mu_z" = [1.0, 2.0]\n"attitude.rho" = [0.1, 0.2, 0.5]\n'
    )
    assert run_cli(["sweep", str(spec), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "6 runs of scenario 'paper', 1 s each" in out
    assert "columns: run_id, posture.mu_y,posture.mu_z, attitude.rho, status, error" in out
    assert out.count("attitude.rho=") == 6
    assert not (here / "logs").exists()


def test_a_run_with_overrides_keeps_the_scenarios_own_log(here, capsys):
    assert run_cli(["run", "paper", "--stop-time", "0.2", "--no-plot", "--json"]) == 0
    plain = json.loads(capsys.readouterr().out)["log"]
    assert plain == "logs/paper.mcap"
    before = (here / plain).read_bytes()
    sets = ["--set", "posture.mu_x=5", "--set", "attitude.rho=0.1"]
    assert run_cli(["run", "paper", "--stop-time", "0.2", "--no-plot", "--json", *sets]) == 0
    tagged = json.loads(capsys.readouterr().out)["log"]
    assert (
        tagged.startswith("logs/paper-") and tagged.endswith(".mcap") and len(tagged) == len("logs/paper-12345678.mcap")
    )
    assert (here / tagged).exists() and (here / plain).read_bytes() == before
    reordered = ["--set", "attitude.rho=0.1", "--set", "posture.mu_x=5"]
    assert run_cli(["run", "paper", "--stop-time", "0.2", "--no-plot", "--json", *reordered]) == 0
    assert json.loads(capsys.readouterr().out)["log"] == tagged  # same overrides, same log
    out = here / "mine.mcap"
    assert run_cli(["run", "paper", "--stop-time", "0.2", "--no-plot", "--out", str(out), *sets]) == 0
    assert out.exists()  # --out still names the file


@pytest.mark.parametrize(
    "module, argv, extra",
    [
        ("distributed", ["sweep", "mu_rho", "--out", "sw"], "sweep"),
        ("foxglove", ["run", "paper", "--stop-time", "0.1", "--no-log", "--live", "--port", "0"], "live"),
    ],
)
def test_a_missing_extra_is_named_with_one_exit_code(here, capsys, monkeypatch, module, argv, extra):
    if module == "distributed":
        for m in [m for m in sys.modules if m == "distributed" or m.startswith("distributed.")]:
            monkeypatch.delitem(sys.modules, m)
    monkeypatch.setitem(sys.modules, module, None)  # import raises ImportError
    code = run_cli(argv)
    err = capsys.readouterr().err
    assert code == EXIT_MISSING_EXTRA, err
    assert f"pip install -e '.[{extra}]'" in err


def test_container_without_the_toolbox_names_the_interop_extra(monkeypatch, tmp_path):
    from build_fmu.container import build_container
    from cosim.util.extras import MissingExtra

    monkeypatch.setitem(sys.modules, "fmu_manipulation_toolbox", None)
    monkeypatch.setitem(sys.modules, "fmu_manipulation_toolbox.assembly", None)
    with pytest.raises(MissingExtra, match=r"\.\[interop\]"):
        build_container(tmp_path, tmp_path / "x.fmu")


def test_resume_whose_remaining_run_fails_is_not_every_run_failed(here, capsys, monkeypatch):
    import cosim.sweep as sweep

    def fake_run_sweep(plan, out_dir, **kwargs):
        r = sweep.SweepResult(out_dir, out_dir / sweep.RESULTS_FILE, len(plan.runs), n_skipped=len(plan.runs) - 1)
        r.n_failed = 1
        return r

    spec = here / "two.toml"
    spec.write_text('scenario = "paper"\nstop_time = 1.0\n[grid]\n"attitude.rho" = [0.1, 0.2]\n')
    monkeypatch.setattr(sweep, "run_sweep", fake_run_sweep)  # the command takes it from the package
    code = run_cli(["sweep", str(spec), "--resume"])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "every run failed" not in err and "1 run failed" in err


# -- the model's problems are data: validation reads their fields, never their wording -------------

#: Values that break a parameter of some kind: non-finite, negative, zero, huge, a wrong string.
_BAD_VALUES = (math.nan, math.inf, -math.inf, -1.0, 0.0, 2.0, 1e9, -1, 0, "nope", "1,2", ";", True)


def _every_model_problem():
    """(model, the values set, each problem check_parameters returns) for every bad value of every
    parameter of the project's four slaves, one at a time and with the cross rules."""
    from build_fmu.builder import SLAVES
    from cosim.scenario.validate import _slave_class

    for model in SLAVES:
        cls = _slave_class(model)
        probe = cls(instance_name="probe")
        decls = [d for d in probe.decls if d.causality == "parameter"]
        start = {d.name: getattr(probe, d.name) for d in decls}
        cases = [{d.name: v} for d in decls for v in _BAD_VALUES if type(v) is type(start[d.name])]
        cases += [{"rotor_limits": True, "w_min": 1e4}, {"kind": "waypoints", "waypoints": "0,0,0"}]
        cases += [{"kind": k, "climb_time": 0.0} for k in ("paper", "hover", "figure8")]
        cases += [{"kind": "waypoints", "segment_time": -1.0}, {"gain_rule": "zeta", "zeta": 0.0}]
        for values in cases:
            slave = cls(instance_name="probe")
            if not all(hasattr(slave, n) for n in values):
                continue
            for name, value in values.items():
                setattr(slave, name, value)
            try:
                found = slave.check_parameters()
            except Exception:  # a value of the wrong Python type: the host refuses it by its type first
                continue
            yield model, {d.name for d in decls}, values, found


def test_every_problem_the_model_can_produce_carries_its_parameter():
    from quadmodel.problems import Problem

    seen = 0
    for model, parameters, values, found in _every_model_problem():
        for p in found:
            seen += 1
            assert isinstance(p, Problem), (model, values, p)
            assert p.name in parameters and p.name in values, (model, values, p)
            assert p.value == values[p.name] or p.value != p.value, (model, values, p)  # nan != nan
            assert p.expected and str(p).startswith(f"{p.name} = "), (model, values, p)
    assert seen > 100  # the probe reaches the checks


def test_validation_reads_the_fields_not_the_wording(monkeypatch):
    """A model whose sentences change (planted here) keeps every problem named, worded by the host."""
    from quadmodel import problems

    from cosim.scenario.validate import _MEMO, model_problems

    def reworded(cls, name, value, expected, unit="", wrong=None):
        self = str.__new__(cls, f"the value {value!r} of that parameter is not acceptable")
        self.name, self.value, self.unit, self.expected, self.wrong = name, value, unit, expected, wrong
        return self

    monkeypatch.setattr(problems.Problem, "__new__", reworded)
    _MEMO.clear()
    found = model_problems("AttitudeController", "attitude", {"rho": 2.0, "gain_rule": "zeta", "zeta": -1.0})
    assert [(p.name, p.text) for p in found] == [
        ("rho", "attitude.rho = 2.0 must be in the open interval (0, 1)"),
        ("zeta", "attitude.zeta = -1.0 must be finite and > 0"),
    ]
    (p,) = model_problems("Trajectory", "trajectory", {"kind": "waypoints", "waypoints": "1,2"})
    assert p.name == "waypoints"
    assert p.text == "trajectory.waypoints = '1,2': waypoint 1 '1,2' must be 'x,y,z'"


def test_a_problem_travels_whole_to_another_process():
    import pickle

    from quadmodel.problems import problem

    p = pickle.loads(pickle.dumps(problem("m", -1.0, "finite and > 0", unit="kg")))
    assert (str(p), p.name, p.value, p.unit, p.expected) == (
        "m = -1.0 kg must be finite and > 0",
        "m",
        -1.0,
        "kg",
        "finite and > 0",
    )


# -- a parameter's path: converted once, where the run is resolved (docs/design.md) ----------------


@pytest.mark.parametrize("command", ["run", "check"])
def test_a_set_value_is_converted_once_and_handed_on_typed(here, command, monkeypatch):
    """``--set plant.m=1.2``: one conversion of the text (the run's resolution); the log's name,
    the design analysis and the master take the typed value and never parse it again."""
    from cosim.core.master import Execution

    from .parameter_path import follow

    received = []
    init = Execution.__init__

    def spy(self, system, **kwargs):
        received.append(kwargs.get("parameters", {}).get("plant", {}).get("m"))
        init(self, system, **kwargs)

    monkeypatch.setattr(Execution, "__init__", spy)
    argv = ["run", "paper", "--set", "plant.m=1.2", "--stop-time", "0.02", "--no-plot"] if command == "run" else []
    code, conversions, resolutions = follow(argv or ["check", "--set", "plant.m=1.2"])
    assert code == 0
    assert dict(conversions) == {("cosim.scenario.validate.check_names_and_types", "text"): 1}
    assert resolutions["resolve_run"] == resolutions["resolve_system"] == resolutions["typed_values"] == 1
    assert resolutions["design_from_system"] == 1
    assert received == ([1.2] if command == "run" else []) and all(type(v) is float for v in received)
    if command == "run":  # the log is the run's own (named by the typed configuration)
        from cosim.scenario.identity import configuration, digest
        from cosim.scenario.load import load_scenario, with_overrides

        typed = with_overrides(load_scenario("paper"), sets=["plant.m=1.2"], stop_time=0.02)
        assert (here / "logs" / f"paper-{digest(configuration(typed, None, typed={'plant.m': 1.2}))}.mcap").exists()
