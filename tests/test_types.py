"""Every FMI 2 type through the master: connections, parameters, logs, plots, termination.

The FMUs (scripts in ``tests/tiny_fmus/``, module names of their own, docs/pitfalls.md, pythonfmu 4):

- ``TypesSource``: after n steps r = gain n (Real), i = i0 + n (Integer), b = flag xor (n odd)
  (Boolean), s = label + n (String), mode = level (Enumeration Level: low 1, mid 2, high 3);
  parameters with declared bounds (gain 0..10, i0 -5..100); ``stop_after`` asks to terminate;
- ``TypesRelay``: r_out = r_in + 1, i_out = i_in + 1, b_out = not b_in, s_out = s_in + "!",
  mode_out = mode_in, all with direct feedthrough; i_sum = the sum of i_in over its steps;
- ``IntOnly``: only Integer variables, k = start + 3 n.

Expected values are computed by hand from the rules of cosim/core/master.py's docstring: under
Gauss-Seidel the relay acts on the source's values of the same instant; under Jacobi its
outputs at t_n come from the inputs it held at its previous communication point.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from cosim.analysis.plot import plot_report
from cosim.core.fmi import FmuInstance, FmuLibrary, StepDiscarded
from cosim.core.master import ConfigurationError, Execution, Observer
from cosim.core.system import (
    Component,
    Connection,
    Connector,
    System,
    SystemFileError,
    Transformation,
    read_ssd,
    write_ssd,
)
from cosim.log.reader import read_topics, summary_info
from cosim.log.recorder import McapRecorder

from .test_cli import cosim

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
TINY = HERE / "tiny_fmus"
QUADFMU = ROOT / "fmu_src" / "quadfmu"
MS = 1_000_000
GS, JACOBI = "gauss-seidel", "jacobi"
LEVELS = {"low": 1, "mid": 2, "high": 3}

#: model -> (slave script, extra project files)
SCRIPTS = {
    "TypesSource": ("ttypes_source.py", [TINY / "ttypes_xml.py"]),
    "TypesRelay": ("ttypes_relay.py", [TINY / "ttypes_xml.py"]),
    "IntOnly": ("ttypes_intonly.py", []),
}
ALL = [("r", "r_in"), ("i", "i_in"), ("b", "b_in"), ("s", "s_in"), ("mode", "mode_in")]


@pytest.fixture(scope="session")
def typed_fmus(tmp_path_factory) -> dict[str, Path]:
    from .tiny import build_tiny

    dest = tmp_path_factory.mktemp("typed_fmus")
    out = {}
    for model, (script, extra) in SCRIPTS.items():
        path = build_tiny(TINY / script, dest, [QUADFMU, *extra])
        assert path.name == f"{model}.fmu"
        out[model] = path
    return out


def system(fmus, components, connections=ALL, *, stop=0.05, transformations=None, connectors=None) -> System:
    """``components``: (instance, model, step, parameters); connections src -> relay by default."""
    comps = [Component(n, fmus[m], step_size=h, parameters=dict(p)) for n, m, h, p in components]
    for c in comps:
        c.connectors = list((connectors or {}).get(c.name, []))
    conns = []
    for a, b in connections:
        sa, sb = (a, b) if "." in a else (f"src.{a}", f"relay.{b}")
        tr = (transformations or {}).get((sa, sb))
        conns.append(Connection(*sa.split("."), *sb.split("."), tr))
    return System(name="typed", components=comps, connections=conns, stop_time=stop)


class Samples(Observer):
    """Every sample of every signal: ``rows[instance] = [(t_ns, {name: value}), ...]``."""

    def __init__(self):
        self.rows = {}

    def sample(self, ex, slot, t_ns):
        values = {n: slot.value(n) for n, *_ in slot.signals("inputs") + slot.signals("outputs")}
        self.rows.setdefault(slot.name, []).append((t_ns, values))

    def series(self, instance, name):
        return [v[name] for _, v in self.rows[instance]]

    def times(self, instance):
        return [t for t, _ in self.rows[instance]]


def run(sys_, coupling=GS, **kwargs) -> tuple[Samples, Execution]:
    rec = Samples()
    with Execution(sys_, coupling=coupling, observers=[rec, *kwargs.pop("observers", [])], **kwargs) as ex:
        ex.run()
    return rec, ex


SOURCE = {"i0": 10, "gain": 0.5, "flag": True, "label": "n", "level": "high"}


def expected_source(n: int, p=SOURCE) -> dict:
    return {
        "r": p["gain"] * n,
        "i": p["i0"] + n,
        "b": bool(p["flag"]) != (n % 2 == 1),
        "s": f"{p['label']}{n}",
        "mode": LEVELS[p["level"]],
    }


# -- 1. values through both couplings ---------------------------------------------------------


def test_gauss_seidel_moves_every_type_without_delay(typed_fmus):
    rec, ex = run(system(typed_fmus, [("src", "TypesSource", 0.01, SOURCE), ("relay", "TypesRelay", 0.01, {})]))
    assert rec.times("relay") == [n * 10 * MS for n in range(6)]
    for n, (_, v) in enumerate(rec.rows["src"]):
        assert v == expected_source(n)
        assert type(v["i"]) is int and type(v["b"]) is bool and type(v["s"]) is str
    for n, (_, v) in enumerate(rec.rows["relay"]):
        src = expected_source(n)
        # inputs of this instant, outputs computed from them at once (direct feedthrough)
        assert (v["r_in"], v["i_in"], v["b_in"], v["s_in"], v["mode_in"]) == tuple(src.values())
        assert v["r_out"] == src["r"] + 1.0
        assert v["i_out"] == src["i"] + 1
        assert v["b_out"] is (not src["b"])
        assert v["s_out"] == src["s"] + "!"
        assert v["mode_out"] == 3
        assert v["i_sum"] == sum(10 + k for k in range(n))  # the inputs held over each step
    assert ex.terminated is None


def test_jacobi_delays_integer_boolean_and_string_by_one_step(typed_fmus):
    rec, _ = run(system(typed_fmus, [("src", "TypesSource", 0.01, SOURCE), ("relay", "TypesRelay", 0.01, {})]), JACOBI)
    relay = rec.rows["relay"]
    assert [t for t, _ in relay] == [n * 10 * MS for n in range(6)]
    for n, (_, v) in enumerate(relay):
        src = expected_source(n)
        prev = expected_source(max(n - 1, 0))
        assert v["i_in"] == src["i"] and v["b_in"] is src["b"] and v["s_in"] == src["s"]
        # outputs at t_n were read after the relay's step from t_(n-1): they answer prev
        assert v["i_out"] == prev["i"] + 1, n
        assert v["b_out"] is (not prev["b"]), n
        assert v["s_out"] == prev["s"] + "!", n
        assert v["r_out"] == prev["r"] + 1.0, n  # the Real path says the same
        assert v["i_sum"] == sum(10 + k for k in range(n))


@pytest.mark.parametrize("coupling", [GS, JACOBI])
@pytest.mark.parametrize("ds, dr", [(1, 3), (2, 1), (2, 3)])
def test_multi_rate_integer_and_boolean_hold_between_steps(typed_fmus, coupling, ds, dr):
    """Source every ``ds``, relay every ``dr`` ticks of 10 ms.

    The source's outputs hold between its steps. Gauss-Seidel: the relay reads them at its own
    communication points. Jacobi (libcosim's rule): a connection transfers only at ticks that
    are multiples of L = lcm(ds, dr), so a fast relay never sees a slow source's value early,
    and the relay's outputs answer the inputs of its previous communication point.
    """
    L = ds * dr // math.gcd(ds, dr)
    rec, _ = run(
        system(
            typed_fmus, [("src", "TypesSource", 0.01 * ds, SOURCE), ("relay", "TypesRelay", 0.01 * dr, {})], stop=0.12
        ),
        coupling,
    )
    ticks = list(range(0, 13, dr))

    def seen(n):  # the source's step count whose values the relay holds at tick n
        return n // ds if coupling == GS else (n // L) * L // ds

    relay = rec.rows["relay"]
    assert [t for t, _ in relay] == [n * 10 * MS for n in ticks]
    for k, (n, (_, v)) in enumerate(zip(ticks, relay)):
        now = expected_source(seen(n))
        assert v["i_in"] == now["i"] and v["b_in"] is now["b"] and v["s_in"] == now["s"], (n, v)
        answered = seen(n) if coupling == GS else seen(max(n - dr, 0))
        assert v["i_out"] == 10 + answered + 1, (n, v)
        assert v["b_out"] is (not expected_source(answered)["b"]), (n, v)
        assert v["i_sum"] == sum(10 + seen(m) for m in ticks[:k]), (n, v)


def test_enumeration_connects_to_integer_and_linear_transformation_scales_reals(typed_fmus):
    tr = {("src.r", "relay.r_in"): Transformation("Linear", factor=2.0, offset=-1.0)}
    conns = [("r", "r_in"), ("mode", "i_in")]
    for coupling in (GS, JACOBI):
        rec, _ = run(
            system(
                typed_fmus,
                [("src", "TypesSource", 0.01, {"level": 1}), ("relay", "TypesRelay", 0.01, {})],
                conns,
                transformations=tr,
            ),
            coupling,
        )
        assert rec.series("relay", "r_in") == [2.0 * 0.5 * n - 1.0 for n in range(6)]
        assert rec.series("relay", "i_in") == [1] * 6
        assert rec.series("relay", "i_out") == [2] * 6


def test_integer_only_fmu_runs_and_is_sampled(typed_fmus):
    rec, _ = run(system(typed_fmus, [("ticks", "IntOnly", 0.01, {"start": -4})], [], stop=0.05))
    assert rec.series("ticks", "k") == [-4 + 3 * n for n in range(6)]


# -- 2. parameters: conversion and range checks --------------------------------------------------


def test_parameters_of_every_type_by_name_value_and_text(typed_fmus):
    p = {"i0": "-5", "gain": "10", "flag": "1", "label": 42, "level": "2"}
    rec, _ = run(system(typed_fmus, [("src", "TypesSource", 0.01, {})], [], stop=0.02), parameters={"src": p})
    assert rec.rows["src"][1][1] == {"r": 10.0, "i": -4, "b": False, "s": "421", "mode": 2}
    rec, _ = run(system(typed_fmus, [("src", "TypesSource", 0.01, {"flag": "false", "level": "low"})], [], stop=0.01))
    assert rec.rows["src"][0][1]["mode"] == 1 and rec.rows["src"][0][1]["b"] is False


def test_every_out_of_range_parameter_is_listed_at_once(typed_fmus):
    bad = {"i0": 4294967297, "gain": 10.5, "flag": "maybe", "level": "extreme", "stop_after": 2.5}
    with pytest.raises(ConfigurationError) as e:
        Execution(
            system(typed_fmus, [("src", "TypesSource", 0.01, {}), ("relay", "TypesRelay", 0.01, {})]),
            parameters={"src": bad, "relay": {"i_in": -(2**31) - 1, "mode_in": 7}},
        )
    problems = e.value.problems
    assert len(problems) == 7, problems
    text = "\n".join(problems)
    assert "src.i0 = 4294967297: outside the fmi2Integer range -2147483648 to 2147483647" in text
    assert "src.gain = 10.5: outside the declared range [0, 10] of gain" in text
    assert "src.flag = 'maybe': expected a Boolean (true, false, 1 or 0)" in text
    assert "src.level = 'extreme': expected one of low (1), mid (2), high (3)" in text
    assert "src.stop_after = 2.5: expected an Integer" in text
    assert "relay.i_in = -2147483649: outside the fmi2Integer range" in text
    assert "relay.mode_in = 7: not an item of Level" in text


def test_ssd_bindings_are_checked_too_and_enumerations_bind_by_name(typed_fmus, tmp_path):
    sys_ = system(typed_fmus, [("src", "TypesSource", 0.01, {"i0": 4294967297, "level": "high"})], [])
    path = write_ssd(sys_, tmp_path / "bound.ssd")
    text = path.read_text().replace('<ssv:String value="high"', '<ssv:Enumeration value="high"')
    path.write_text(text)
    loaded = read_ssd(path)
    assert loaded.components[0].parameters == {"i0": 4294967297, "level": "high"}
    with pytest.raises(ConfigurationError) as e:
        Execution(loaded)
    assert e.value.problems == [
        "bound.ssd: src.i0 = 4294967297: outside the fmi2Integer range -2147483648 to 2147483647 (i0 is Integer)"
    ]
    rec, _ = run(loaded, parameters={"src": {"i0": 100}})
    assert rec.rows["src"][0][1]["mode"] == 3 and rec.rows["src"][0][1]["i"] == 100


def test_ssd_binds_parameters_from_an_ssv_file(typed_fmus, tmp_path):
    path = write_ssd(system(typed_fmus, [("src", "TypesSource", 0.01, {})], [], stop=0.02), tmp_path / "ext.ssd")
    binding = '<ssd:ParameterBindings><ssd:ParameterBinding source="values/src.ssv"/></ssd:ParameterBindings>'
    path.write_text(re.sub(r"(<ssd:Component [^>]*>)", r"\1" + binding, path.read_text(), count=1))
    (tmp_path / "values").mkdir()
    (tmp_path / "values" / "src.ssv").write_text(
        '<ssv:ParameterSet xmlns:ssv="http://ssp-standard.org/SSP1/SystemStructureParameterValues" '
        'version="1.0" name="src"><ssv:Parameters>'
        '<ssv:Parameter name="i0"><ssv:Integer value="42"/></ssv:Parameter>'
        '<ssv:Parameter name="gain"><ssv:Real value="2"/></ssv:Parameter>'
        '<ssv:Parameter name="flag"><ssv:Boolean value="1"/></ssv:Parameter>'
        '<ssv:Parameter name="label"><ssv:String value="x"/></ssv:Parameter>'
        '<ssv:Parameter name="level"><ssv:Enumeration value="low"/></ssv:Parameter>'
        "</ssv:Parameters></ssv:ParameterSet>"
    )
    loaded = read_ssd(path)
    assert loaded.components[0].parameters == {"i0": 42, "gain": 2.0, "flag": True, "label": "x", "level": "low"}
    rec, _ = run(loaded)
    assert rec.rows["src"][1][1] == {"r": 2.0, "i": 43, "b": False, "s": "x1", "mode": 1}
    (tmp_path / "values" / "src.ssv").unlink()
    with pytest.raises(SystemFileError, match="source='values/src.ssv': cannot read the parameter values file"):
        read_ssd(path)


def test_the_adapter_refuses_integers_beyond_int32(typed_fmus):
    """Events and manipulators set values through set_values: no silent wrap to 1 there either."""
    lib = FmuLibrary.load(typed_fmus["TypesSource"])
    inst = FmuInstance(lib, "alone")
    try:
        inst.setup_experiment(0.0, 1.0)
        with pytest.raises(ValueError, match="outside the fmi2Integer range"):
            inst.set_values({"i0": 2**32 + 1})
        inst.set_values({"i0": 2**31 - 1})
        inst.enter_initialization_mode()  # FMI 2.0: no get before initialization mode
        assert inst.get_values(["i0"]) == {"i0": 2**31 - 1}
    finally:
        inst.free()


# -- 3. types checked at load ---------------------------------------------------------------------


def test_connection_type_errors_are_listed_at_once(typed_fmus):
    conns = [
        ("r", "i_in"),  # Real -> Integer
        ("i", "b_in"),  # Integer -> Boolean
        ("s", "r_in"),  # String -> Real
        ("mode", "mode_in"),  # fine
        ("b", "s_in"),  # Boolean -> String
    ]
    tr = {
        ("src.mode", "relay.mode_in"): Transformation("Linear", 2.0, 0.0),
    }
    connectors = {"relay": [Connector("i_in", "input", "Boolean"), Connector("nope", "input", "Real")]}
    with pytest.raises(ConfigurationError) as e:
        Execution(
            system(
                typed_fmus,
                [("src", "TypesSource", 0.01, {}), ("relay", "TypesRelay", 0.01, {})],
                conns,
                transformations=tr,
                connectors=connectors,
            )
        )
    problems = e.value.problems
    assert problems == [
        "component 'relay': connector 'i_in' is declared ssc:Boolean, its FMU variable is Integer",
        "component 'relay': connector 'nope' is not a variable of its FMU",
        "connection src.r -> relay.i_in: types differ (Real -> Integer); connect variables of the same FMI type "
        "(Enumeration and Integer both travel as fmi2Integer)",
        "connection src.i -> relay.b_in: types differ (Integer -> Boolean); connect variables of the same FMI type "
        "(Enumeration and Integer both travel as fmi2Integer)",
        "connection src.s -> relay.r_in: types differ (String -> Real); connect variables of the same FMI type "
        "(Enumeration and Integer both travel as fmi2Integer)",
        "connection src.mode -> relay.mode_in: ssc:LinearTransformation applies to Real connections only, "
        "not Enumeration -> Enumeration",
        "connection src.b -> relay.s_in: types differ (Boolean -> String); connect variables of the same FMI type "
        "(Enumeration and Integer both travel as fmi2Integer)",
    ]


def test_ssd_connector_types_and_transformations_round_trip(typed_fmus, tmp_path):
    tr = {("src.r", "relay.r_in"): Transformation("Linear", 3.0, 0.25)}
    connectors = {"relay": [Connector("i_in", "input", "Integer"), Connector("s_in", "input", None)]}
    sys_ = system(
        typed_fmus,
        [("src", "TypesSource", 0.01, {}), ("relay", "TypesRelay", 0.01, {})],
        transformations=tr,
        connectors=connectors,
    )
    path = write_ssd(sys_, tmp_path / "typed.ssd")
    back = read_ssd(path)
    assert back.connections[0].transformation == Transformation("Linear", 3.0, 0.25)
    assert back.components[1].connectors == connectors["relay"]
    rec, _ = run(back)
    assert rec.series("relay", "r_in") == [3.0 * 0.5 * n + 0.25 for n in range(6)]
    # a mapping transformation is refused, not ignored
    text = path.read_text().replace(
        '<ssc:LinearTransformation factor="3.0" offset="0.25" />', "<ssc:IntegerMappingTransformation />"
    )
    assert "IntegerMappingTransformation" in text
    path.write_text(text)
    with pytest.raises(ConfigurationError, match="ssc:IntegerMappingTransformation is not supported"):
        Execution(read_ssd(path))


# -- 4. logs ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def typed_log(typed_fmus, tmp_path_factory):
    path = tmp_path_factory.mktemp("typed_log") / "typed.mcap"
    sys_ = system(
        typed_fmus,
        [("src", "TypesSource", 0.01, SOURCE), ("relay", "TypesRelay", 0.02, {}), ("ticks", "IntOnly", 0.05, {})],
        stop=0.1,
    )
    run(sys_, observers=[McapRecorder(path)])
    return path


def _messages(path, topic):
    with open(path, "rb") as f:
        return [(m.log_time, json.loads(m.data)) for _, _, m in make_reader(f).iter_messages(topics=[topic])]


def test_logged_schemas_say_integer_boolean_string(typed_log):
    with open(typed_log, "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {c.topic: json.loads(summary.schemas[c.schema_id].data) for c in summary.channels.values()}
    props = {t: {k: v["type"] for k, v in s["properties"].items()} for t, s in schemas.items() if "/log" != t}
    assert props["/src/outputs"] == {"r": "number", "i": "integer", "mode": "integer", "b": "boolean", "s": "string"}
    assert props["/relay/inputs"] == {
        "r_in": "number",
        "i_in": "integer",
        "mode_in": "integer",
        "b_in": "boolean",
        "s_in": "string",
    }
    assert props["/relay/outputs"] == {
        "r_out": "number",
        "i_out": "integer",
        "mode_out": "integer",
        "i_sum": "integer",
        "b_out": "boolean",
        "s_out": "string",
    }
    assert props["/ticks/outputs"] == {"k": "integer"}  # an Integer-only FMU gets its channel
    assert "/ticks/inputs" not in props
    for s in schemas.values():
        assert s["type"] == "object" and "$ref" not in json.dumps(s)


def test_logged_messages_hold_typed_values(typed_log):
    src = _messages(typed_log, "/src/outputs")
    assert [t for t, _ in src] == [n * 10 * MS for n in range(11)]
    for n, (_, m) in enumerate(src):
        assert m == expected_source(n)
        assert type(m["i"]) is int and type(m["b"]) is bool and type(m["s"]) is str and type(m["mode"]) is int
    relay = _messages(typed_log, "/relay/outputs")
    assert [t for t, _ in relay] == [m * 20 * MS for m in range(6)]
    assert [m["i_out"] for _, m in relay] == [10 + 2 * k + 1 for k in range(6)]
    assert [m["b_out"] for _, m in relay] == [not expected_source(2 * k)["b"] for k in range(6)]
    assert [m["s_out"] for _, m in relay] == [f"n{2 * k}!" for k in range(6)]
    assert [m["k"] for _, m in _messages(typed_log, "/ticks/outputs")] == [7, 10, 13]


def test_info_json_lists_fields_and_types(typed_log):
    r = cosim("info", typed_log, "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["fields"]["/ticks/outputs"] == {"k": "integer"}
    assert info["fields"]["/src/outputs"]["b"] == "boolean"
    assert info["fields"]["/src/outputs"]["s"] == "string"
    assert info["topics"]["/src/outputs"] == 11


def test_read_topics_gives_numbers_and_leaves_strings_out(typed_log):
    logs = read_topics(typed_log)
    src = logs["/src/outputs"]
    assert src.strings == ("s",)
    assert "s" not in src and list(src["i"]) == [10.0 + n for n in range(11)]
    assert list(src["b"]) == [float(expected_source(n)["b"]) for n in range(11)]


# -- 5. plots -----------------------------------------------------------------------------------------


def test_plot_draws_one_figure_per_instance_of_a_foreign_system(typed_log, tmp_path):
    report = plot_report(typed_log, tmp_path / "figs")
    assert not report.paper
    assert [p.name for p in report.written] == ["src_outputs.png", "relay_outputs.png", "ticks_outputs.png"]
    for p in report.written:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert report.notes == [
        "/src/outputs field 's': not drawn, it is a String",
        "/relay/outputs field 's_out': not drawn, it is a String",
    ]
    r = cosim("plot", typed_log, "--out", tmp_path / "cli")
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == [str(tmp_path / "cli" / p.name) for p in report.written]
    assert "one figure per instance (3)" in r.stderr and str(tmp_path / "cli") in r.stderr
    assert "'s_out': not drawn, it is a String" in r.stderr


def test_plot_exits_non_zero_when_it_draws_nothing(tmp_path):
    from mcap.writer import Writer

    empty = tmp_path / "only_log.mcap"
    with open(empty, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("x", "jsonschema", b'{"type":"object","properties":{"s":{"type":"string"}}}')
        ch = w.register_channel("/a/outputs", "json", sid)
        w.add_message(ch, 0, b'{"s":"text"}', 0)
        w.finish()
    r = cosim("plot", empty, "--out", tmp_path / "none")
    assert r.returncode == 2
    assert "/a/outputs field 's': not drawn, it is a String" in r.stderr
    assert "/a/outputs: not drawn, it has no numeric field" in r.stderr
    assert f"nothing drawn from {empty}" in r.stderr
    assert not (tmp_path / "none").exists()


# -- 6. discard and termination ----------------------------------------------------------------------


def test_an_fmu_asking_to_terminate_ends_the_run_cleanly_at_that_time(typed_fmus, tmp_path):
    path = tmp_path / "term.mcap"
    sys_ = system(
        typed_fmus,
        [("src", "TypesSource", 0.01, {**SOURCE, "stop_after": 3}), ("relay", "TypesRelay", 0.01, {})],
        stop=0.1,
    )
    rec, ex = run(sys_, observers=[McapRecorder(path)])
    assert isinstance(ex.terminated, StepDiscarded) and ex.terminated.terminated
    assert ex.terminated.instance == "src" and ex.terminated.last_successful_time == pytest.approx(0.03)
    assert ex.time_ns == 30 * MS
    # every instance was sampled at the last communication point, none after
    assert rec.times("src") == rec.times("relay") == [n * 10 * MS for n in range(4)]
    info = summary_info(path)
    assert info["complete"] and info["topics"]["/src/outputs"] == 4 and info["end_ns"] == 30 * MS
    logs = [m["message"] for _, m in _messages(path, "/log")]
    assert any("TypesSource: done after 3 steps" in m for m in logs)
    assert any(
        "run finished at t = 0.03 s, before the stop time 0.1 s: instance 'src' asked to terminate" in m for m in logs
    )


def test_a_discard_without_termination_stops_the_run_with_a_message(typed_fmus, tmp_path, monkeypatch):
    """An FMU that discards and does not ask to terminate (here: its answer forced to false)."""
    sys_ = system(typed_fmus, [("src", "TypesSource", 0.01, {"stop_after": 2})], [], stop=0.1)
    path = tmp_path / "discard.mcap"
    ex = Execution(sys_, observers=[McapRecorder(path)])
    f = ex.slot("src").instance._slave._functions
    real = f["fmi2GetBooleanStatus"]

    def not_terminated(c, kind, value):
        status = real(c, kind, value)
        value._obj.value = 0  # value is ctypes.byref(c_int)
        return status

    f["fmi2GetBooleanStatus"] = not_terminated
    with ex, pytest.raises(StepDiscarded) as e:
        ex.run()
    assert not e.value.terminated
    assert "fmi2DoStep returned Discard at t = 0.02 s" in str(e.value)
    assert "did not ask to terminate" in str(e.value) and "no FMU state rollback" in str(e.value)
    assert summary_info(path)["complete"]


def test_cli_run_reports_a_requested_termination_and_exits_0(typed_fmus, tmp_path):
    sys_ = system(typed_fmus, [("src", "TypesSource", 0.01, {"stop_after": 5})], [], stop=1.0)
    ssd = write_ssd(sys_, tmp_path / "term.ssd")
    r = cosim("run", ssd, "--out", tmp_path / "t.mcap", "--json", "--no-plot")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["terminated"]["instance"] == "src" and summary["terminated"]["time"] == 0.05
    assert "the run ended at t = 0.05 s, before the stop time 1 s, because instance 'src' asked to terminate" in (
        r.stderr
    )


def test_cli_lists_every_range_problem_and_exits_2(typed_fmus, tmp_path):
    sys_ = system(typed_fmus, [("src", "TypesSource", 0.01, {})], [], stop=0.05)
    ssd = write_ssd(sys_, tmp_path / "r.ssd")
    r = cosim("run", ssd, "--no-log", "--set", "src.i0=4294967297", "--set", "src.level=max", "--set", "src.gain=-1")
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert lines == [
        "cosim: --set src.i0=4294967297: src.i0 = '4294967297': outside the fmi2Integer range -2147483648 to "
        "2147483647 (i0 is Integer)",
        "cosim: --set src.level=max: src.level = 'max': expected one of low (1), mid (2), high (3) (level is Enumeration)",
        "cosim: --set src.gain=-1: src.gain = '-1': outside the declared range [0, 10] of gain (gain is Real)",
    ]


# -- 7. the README's foreign-system example ------------------------------------------------------------


def _readme_blocks() -> dict[str, str]:
    """Code blocks of README.md that follow a ``<!-- example: NAME -->`` comment."""
    text = (ROOT / "README.md").read_text()
    return {m.group(1): m.group(2) for m in re.finditer(r"<!-- example: (\S+) -->\s*```\w*\n(.*?)```", text, re.S)}


@pytest.mark.slow
def test_readme_mixed_types_example_runs(tmp_path):
    blocks = _readme_blocks()
    assert {"mixed-build", "mixed-ssd", "mixed-run"} <= set(blocks)
    for rel in ("tests/tiny_fmus", "fmu_src/quadfmu"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        os.symlink(ROOT / rel, tmp_path / rel)
    (tmp_path / "build" / "mixed").mkdir(parents=True)
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}")
    sh = lambda script: subprocess.run(  # noqa: E731
        ["bash", "-euo", "pipefail", "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600
    )
    r = sh(blocks["mixed-build"])
    assert r.returncode == 0, r.stderr
    (tmp_path / "build" / "mixed" / "mixed.ssd").write_text(blocks["mixed-ssd"])
    r = sh(blocks["mixed-run"])
    assert r.returncode == 0, r.stdout + r.stderr
    log = tmp_path / "logs" / "mixed.mcap"
    info = summary_info(log)
    assert info["complete"]
    assert info["fields"]["/relay/outputs"]["b_out"] == "boolean"
    assert info["fields"]["/ticks/outputs"] == {"k": "integer"}
    relay = _messages(log, "/relay/inputs")
    # the README's bindings and transformation: i0 = 3, level high, label "tick", r_in = 2 r + 1
    assert relay[0][1] == {"r_in": 1.0, "i_in": 3, "mode_in": 3, "b_in": True, "s_in": "tick0"}
    assert relay[5][1] == {"r_in": 2 * 0.5 * 10 + 1.0, "i_in": 13, "mode_in": 3, "b_in": True, "s_in": "tick10"}
    figures = sorted(p.name for p in (tmp_path / "logs" / "mixed_figures").glob("*.png"))
    assert figures == ["relay_outputs.png", "src_outputs.png", "ticks_outputs.png"]
    assert "'s_out': not drawn, it is a String" in r.stderr
    r = sh("cosim run build/mixed/mixed.ssd --no-log --set src.i0=4294967297 --set src.level=max")
    assert r.returncode == 2
    assert [line for line in r.stderr.splitlines() if "src." in line] == blocks["mixed-errors"].splitlines()
