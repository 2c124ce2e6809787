"""Scenario events (cosim.core.events) and the plant's fault variables, through the real FMUs.

The timing facts checked: an event acts at the first tick at or after its time, before that
tick's steps, in both couplings; a ramp moves the value linearly at every tick; the applied time
is logged on /events and /log and listed in the summary. The faults' effects are checked against
the model's equations at each step and against a closed-form steady state of the faulted loop.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
import textwrap

import pytest
from mcap.reader import make_reader

from cosim.core.master import ConfigurationError
from cosim.run.runner import run_scenario
from cosim.scenario.load import ScenarioError, load_scenario, with_overrides

from .helpers import SampleCollector, require

GS, JACOBI = "gauss-seidel", "jacobi"


def _by_centisecond(collector, instance, name):
    t, values = collector.series(instance, name)
    return {round(a * 100): v for a, v in zip(t, values)}


def _messages(log, topic):
    with open(log, "rb") as f:
        return [(m.log_time, json.loads(m.data)) for _, _, m in make_reader(f).iter_messages(topics=[topic])]


@pytest.mark.parametrize("coupling", [GS, JACOBI])
def test_an_event_acts_at_the_first_tick_at_or_after_its_time(fmu_dir, tmp_path, coupling):
    """rotor_health_1 = 0.6 asked for at 10.5 ms acts from the 11 ms tick: the plant's rotor 1 thrust
    over the step from 11 ms (its output at 12 ms) is 0.6 k w1^2, over the step before k w1^2."""
    scenario = with_overrides(load_scenario("paper"), stop_time=0.02, events=["0.0105:plant.rotor_health_1=0.6"])
    scenario = dataclasses.replace(scenario, coupling=coupling)
    log = tmp_path / "event.mcap"
    collector = SampleCollector(["plant"])
    summary = run_scenario(scenario, log=log, fmu_dir=fmu_dir, extra_observers=[collector]).summary
    assert summary["events"] == [
        {"time": 0.011, "scheduled": 0.0105, "variable": "plant.rotor_health_1", "value": 0.6, "ramp": 0.0}
    ]
    t, f1 = collector.series("plant", "f1")
    _, w1 = collector.series("plant", "w1_act")
    k = 2.98e-6  # the f450's thrust coefficient (quadmodel.params)
    ratio = {round(a * 1000): f / (k * w * w) for a, f, w in zip(t, f1, w1) if w > 0}
    assert all(ratio[ms] == pytest.approx(1.0, rel=1e-12) for ms in range(1, 12)), ratio
    assert all(ratio[ms] == pytest.approx(0.6, rel=1e-12) for ms in range(12, 21)), ratio
    events = _messages(log, "/events")
    assert [(ns, e["variable"], e["value"], e["scheduled"]) for ns, e in events] == [
        (11_000_000, "plant.rotor_health_1", 0.6, 0.0105)
    ]
    logged = [m["message"] for _, m in _messages(log, "/log") if m["message"].startswith("event:")]
    assert logged == ["event: plant.rotor_health_1 = 0.6 at t = 0.011 s (scheduled 0.0105 s)"]
    with open(log, "rb") as f:  # the channel's schema name is part of the log format
        summary = make_reader(f).get_summary()
    (channel,) = [c for c in summary.channels.values() if c.topic == "/events"]
    assert summary.schemas[channel.schema_id].name == "cosim.events"


def test_a_ramp_moves_the_value_at_every_tick(fmu_dir):
    """wind_speed 0 -> 3 m/s over 10 ms from 5 ms; the plant's wind_x output at t + 1 ms is the
    speed set at the tick t (the wind blows along x)."""
    scenario = with_overrides(load_scenario("paper"), stop_time=0.03, events=["0.005+0.01:plant.wind_speed=3"])
    collector = SampleCollector(["plant"])
    summary = run_scenario(scenario, record=False, fmu_dir=fmu_dir, extra_observers=[collector]).summary
    t, wind = collector.series("plant", "wind_x")
    by_ms = {round(a * 1000): v for a, v in zip(t, wind)}
    for ms in range(6, 31):
        tick = ms - 1
        expected = 3.0 * min(max(tick - 5, 0), 10) / 10
        assert by_ms[ms] == pytest.approx(expected, abs=1e-12), (ms, by_ms[ms], expected)
    assert [(e["time"], e["value"]) for e in summary["events"]] == [(0.005, 0.0), (0.015, 3.0)]


def test_sensor_freeze_holds_the_measured_outputs(fmu_dir):
    scenario = with_overrides(
        load_scenario("paper"), stop_time=0.5, events=["0.2:plant.sensor_freeze=true", "0.4:plant.sensor_freeze=0"]
    )
    collector = SampleCollector(["plant"])
    run_scenario(scenario, record=False, fmu_dir=fmu_dir, extra_observers=[collector])
    t, x = collector.series("plant", "x")
    _, xm = collector.series("plant", "x_m")
    held = [m for a, m in zip(t, xm) if 0.2 < a <= 0.4]
    assert len(set(held)) == 1 and held[0] == xm[list(t).index(0.2)]
    assert x[list(t).index(0.4)] != held[0]  # the vehicle moved meanwhile
    after = [(a, v, m) for a, v, m in zip(t, x, xm) if a > 0.4]
    assert after and all(v == m for _, v, m in after)  # measured = true state again (no noise)


def test_bad_events_are_listed_together_before_the_run(fmu_dir, tmp_path):
    scenario = with_overrides(
        load_scenario("paper"),
        stop_time=1.0,
        events=[
            "0.5:plant.m=1",  # a fixed parameter
            "0.5:plant.w1=600",  # driven by the attitude controller
            "0.5:plant.nope=1",
            "0.5:drone.x=1",
            "0.5:plant.sensor_freeze=maybe",
            "0.5+0.1:plant.sensor_freeze=true",  # a ramp on a Boolean
            "2.0:plant.rotor_health_2=0.5",  # after the stop time
        ],
    )
    with pytest.raises(ConfigurationError) as info:
        run_scenario(scenario, log=tmp_path / "bad.mcap", fmu_dir=fmu_dir)
    text = "\n".join(info.value.problems)
    assert len(info.value.problems) == 6, text
    for words in (
        "plant.m is a fixed parameter",
        "plant.w1 is driven by a connection",
        "instance 'plant' has no variable 'nope'",
        "no instance 'drone'",
        "plant.sensor_freeze = 'maybe': expected a Boolean",
        "ramp applies to Real variables only; plant.sensor_freeze is Boolean",
    ):
        assert words in text, (words, text)
    from cosim.core.events import late_events

    assert late_events(list(scenario.events), 1.0) == [
        "--event '2.0:plant.rotor_health_2=0.5': time = 2 s is not before the stop time 1 s: it will not act"
    ]


def test_an_event_after_the_stop_time_is_a_warning_of_the_command_line_not_a_print(fmu_dir, tmp_path, capsys):
    from cosim.cli import run_cli

    late = "5:plant.rotor_health_2=0.5"
    scenario = with_overrides(load_scenario("paper"), stop_time=0.1, events=[late])
    with pytest.warns(UserWarning, match="time = 5 s is not before the stop time 0.1 s"):
        run_scenario(scenario, record=False, fmu_dir=fmu_dir)
    assert capsys.readouterr().err == ""  # the library prints nothing
    code = run_cli(["run", "paper", "--stop-time", "0.1", "--no-log", "--event", late, "--fmu-dir", str(fmu_dir)])
    err = capsys.readouterr().err
    assert code == 0, err
    assert f"cosim: warning: --event '{late}': time = 5 s is not before the stop time 0.1 s: it will not act" in err


def test_scenario_file_events_name_their_lines(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(
        textwrap.dedent(
            """\
            name = "s"
            stop_time = 5.0

            [[events]]
            time = 1.0
            set = { "plant.rotor_health_1" = 0.5 }

            [[events]]
            time = -1.0
            ramp = "slow"
            set = { "plant.payload_mass" = 0.1 }
            colour = "red"
            """
        )
    )
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    assert info.value.problems == [
        "line 8: events[1]: unknown key(s) colour; an event has time, set and ramp",
        "line 8: events[1]: time = -1.0 must be a number of seconds >= 0",
        "line 8: events[1]: ramp = 'slow' must be a number of seconds >= 0",
    ]
    path.write_text(
        path.read_text()
        .replace("time = -1.0", "time = 2.0")
        .replace('ramp = "slow"\n', "")
        .replace('colour = "red"\n', "")
    )
    s = load_scenario(path)
    assert [(e.time, e.values, e.ramp) for e in s.events] == [
        (1.0, {"plant.rotor_health_1": 0.5}, 0.0),
        (2.0, {"plant.payload_mass": 0.1}, 0.0),
    ]
    moved = with_overrides(s, sets=["events.1.time=3.5", "events.0.set.plant.rotor_health_1=0.7"])
    assert [(e.time, e.values) for e in moved.events] == [
        (1.0, {"plant.rotor_health_1": "0.7"}),
        (3.5, {"plant.payload_mass": 0.1}),
    ]
    with pytest.raises(ScenarioError, match="the scenario has 2 event"):
        with_overrides(s, sets=["events.2.time=1"])


def test_the_cli_takes_events_and_rejects_bad_ones_with_exit_2(fmu_dir, tmp_path):
    def cosim(*args):
        return subprocess.run(
            [sys.executable, "-c", "import sys; from cosim.cli import main; sys.exit(main())", *map(str, args)],
            capture_output=True,
            text=True,
            timeout=600,
            env={**__import__("os").environ, "COSIM_FMU_DIR": str(fmu_dir)},
        )

    r = cosim("run", "paper", "--stop-time", "0.05", "--event", "0.02:plant.payload_mass=0.05", "--no-log", "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["events"][0]["variable"] == "plant.payload_mass" and summary["events"][0]["time"] == 0.02
    r = cosim("run", "paper", "--stop-time", "0.05", "--event", "soon:plant.m=1", "--no-log")
    assert r.returncode == 2 and "--event 'soon:plant.m=1' must be TIME[+RAMP]:NAME=VALUE" in r.stderr
    r = cosim("run", "paper", "--stop-time", "0.05", "--event", "0.01:plant.m=1", "--no-log")
    assert r.returncode == 2 and "plant.m is a fixed parameter" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.slow
def test_a_payload_the_controllers_do_not_know_sags_the_vehicle_by_the_closed_form_offset(fmu_dir):
    """With the controllers' mass m and the body's m + p, exact linearization (13) leaves
    z'' = r (g + v) - g, r = m / (m + p), v = z_d'' - k1_z e - k2_z e': at rest on the reference
    the offset is e = -g (1 - r) / (r k1_z). The built-in paper-payload-drop carries 0.1 kg to 30 s,
    when the reference has been at z = 1 m for a while: e = -2.963 m; after the drop it recovers."""
    collector = SampleCollector(["plant", "trajectory"])
    result = run_scenario(
        load_scenario("paper-payload-drop"), record=False, fmu_dir=fmu_dir, extra_observers=[collector]
    )
    z, zd = _by_centisecond(collector, "plant", "z"), _by_centisecond(collector, "trajectory", "z_d")
    m, p, g, k1 = 0.468, 0.1, 9.81, 0.70710678118654757  # f450; k1_z for mu_z = 2 (gains 1e-6 of the paper)
    r = m / (m + p)
    offset = -g * (1 - r) / (r * k1)
    assert z[3000] - zd[3000] == pytest.approx(offset, abs=0.01)  # measured 2.9632 m against 2.9633
    assert abs(z[6000] - zd[6000]) < 1e-3  # recovered (measured 3e-4 m)
    assert result.summary["metrics"]["position_error_at_60s_m"] < 1e-3


def test_the_motor_fault_scenario_rolls_the_vehicle_over(fmu_dir):
    """Rotor 1 at 60 %: a roll torque deficit l k 0.4 w1^2 (about 0.1 N m at hover) that the attitude
    loop's PD law answers with a steady error of about tau / (J k2_phi) = 3 rad: it rolls over."""
    collector = SampleCollector(["plant"])
    result = run_scenario(
        load_scenario("paper-motor-fault"), record=False, fmu_dir=fmu_dir, extra_observers=[collector]
    )
    t, phi = collector.series("plant", "phi")
    before = [abs(v) for a, v in zip(t, phi) if a <= 30.0]
    after = [abs(v) for a, v in zip(t, phi) if 30.0 < a <= 31.0]
    assert max(before) < 0.03 and max(after) > math.pi / 2
    assert result.summary["events"][0]["time"] == 30.0


@pytest.mark.slow
def test_a_sweep_varies_the_failure_time(fmu_dir, tmp_path):
    require("distributed")
    spec = tmp_path / "fault_time.toml"
    spec.write_text(
        textwrap.dedent(
            """\
            name = "fault-time"
            scenario = "paper-payload-drop"
            stop_time = 4.0

            [grid]
            "events.0.time" = [1.0, 3.0]
            """
        )
    )
    from cosim.sweep import load_spec, prepare

    plan = prepare(load_spec(spec), fmu_dir=fmu_dir)
    assert [r.scenario.events[0].time for r in plan.runs] == [1.0, 3.0]
    summaries = [run_scenario(r.scenario, record=False, fmu_dir=fmu_dir).summary for r in plan.runs]
    assert [s["events"][0]["time"] for s in summaries] == [1.0, 3.0]
    # carrying the payload longer costs more energy
    assert summaries[1]["metrics"]["energy_J"] > summaries[0]["metrics"]["energy_J"]


def test_the_figures_mark_the_events(fmu_dir, tmp_path):
    from matplotlib.figure import Figure

    from cosim.analysis.figdata import _events
    from cosim.analysis.figures import _mark_events

    log = tmp_path / "marked.mcap"
    scenario = with_overrides(load_scenario("paper"), stop_time=0.05, events=["0.02:plant.payload_mass=0.05"])
    run_scenario(scenario, log=log, fmu_dir=fmu_dir)
    assert _events(log) == [(0.02, "payload_mass = 0.05")]
    fig = Figure()
    axes = fig.subplots(2, 1)
    _mark_events(fig, _events(log))
    for ax in axes:
        assert [tuple(line.get_xdata()) for line in ax.get_lines()] == [(0.02, 0.02)]


def test_a_libcosim_scenario_file_is_read_with_override_bias_and_reset(fmu_dir, tmp_path):
    from cosim.core.events import load_libcosim

    path = tmp_path / "scenario.json"
    path.write_text(
        json.dumps(
            {
                "description": "libcosim's format",
                "defaults": {"model": "plant", "action": "override"},
                "events": [
                    {"time": 0.01, "variable": "payload_mass", "value": 0.05},
                    {"time": 0.02, "variable": "payload_mass", "action": "bias", "value": 0.02},
                    {"time": 0.03, "variable": "payload_mass", "action": "reset"},
                    {"time": 0.015, "variable": "sensor_freeze", "value": True},
                ],
                "end": 1.0,
            }
        )
    )
    events, problems = load_libcosim(path)
    assert problems == []
    scenario = dataclasses.replace(with_overrides(load_scenario("paper"), stop_time=0.05), events=tuple(events))
    summary = run_scenario(scenario, record=False, fmu_dir=fmu_dir).summary
    assert [(e["time"], e["variable"], e["value"]) for e in summary["events"]] == [
        (0.01, "plant.payload_mass", 0.05),
        (0.015, "plant.sensor_freeze", True),
        (0.02, "plant.payload_mass", pytest.approx(0.07)),
        (0.03, "plant.payload_mass", 0.0),
    ]
    path.write_text(
        json.dumps(
            {
                "events": [
                    {"time": -1, "model": "plant"},
                    {"time": 1, "model": "plant", "variable": "m", "action": "scale", "value": 2},
                ]
            }
        )
    )
    _, problems = load_libcosim(path)
    assert [p.split(": ", 1)[1] for p in problems] == [
        "events[0]: time = -1 must be a number of seconds >= 0",
        "events[0]: model and variable must name an instance and one of its variables",
        "events[0]: an override needs a value",
        "events[1]: action 'scale' must be one of override, bias, reset",
    ]


@pytest.mark.slow
def test_the_fault_scenarios_follow_an_independent_continuous_solution_of_the_faulted_loop(fmu_dir):
    """tests/independent.py (no code shared with quadmodel) with the same faults in its plant.

    Payload drop, 60 s: max deviation 5.71 mm (at 2.6 s, in the 3 m sag), final 0.33 mm; the
    paper run's is 3.15 mm, the larger transient costs the sampled loop more. Motor fault: the
    roll-over of the continuous loop within 2 % up to 1 s after the fault.
    (Measured with this test's own runs; bounds about 1.3 times.)
    """
    import numpy as np

    from .independent import closed_loop

    intact = (1.0, 1.0, 1.0, 1.0)
    ref = closed_loop(60.0, faults=[(0.0, 0.1, intact), (30.0, 0.0, intact)])
    c = SampleCollector(["plant"])
    run_scenario(load_scenario("paper-payload-drop"), record=False, fmu_dir=fmu_dir, extra_observers=[c])
    t, x = c.series("plant", "x")
    _, y = c.series("plant", "y")
    _, z = c.series("plant", "z")
    r = ref(t)
    dev = np.sqrt((x - r[0]) ** 2 + (y - r[1]) ** 2 + (z - r[2]) ** 2)
    assert dev.max() < 7.4e-3 and dev[-1] < 4.3e-4, (dev.max(), dev[-1])

    ref = closed_loop(31.0, faults=[(30.0, 0.0, (0.6, 1.0, 1.0, 1.0))])
    c = SampleCollector(["plant"])
    scenario = with_overrides(load_scenario("paper-motor-fault"), stop_time=31.0)
    run_scenario(scenario, record=False, fmu_dir=fmu_dir, extra_observers=[c])
    t, phi = c.series("plant", "phi")
    r = ref(t)
    late = t > 30.2
    assert np.max(np.abs(phi[late] - r[6][late]) / np.abs(r[6][late])) < 0.02
    assert np.abs(r[6][-1]) > 3.0  # the continuous loop rolls over too
