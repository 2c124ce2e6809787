"""The master's conversions and errors checked value by value (tests/MUTANTS.md).

Only the public API of ``cosim.core.master`` and ``cosim.core.wiring`` (``coerce``, ``seconds_to_ns``, ``system_label``, the
error classes, ``request_stop``): the tick loop is restructured separately, and its semantics are
tested in tests/test_master.py with FMUs.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from cosim.core import master
from cosim.core.fmi import Variable
from cosim.core.master import NS, ConfigurationError, NonFiniteError, RunInterrupted, coerce
from cosim.core.system import System
from cosim.core.wiring import seconds_to_ns, system_label


def _var(type_="Real", lo=None, hi=None, items=(), declared=None, name="v"):
    return Variable(name, 0, type_, "parameter", "fixed", None, None, None, lo, hi, items, declared)


def test_seconds_to_ns_rounds_whole_nanoseconds_and_refuses_the_rest():
    assert NS == 1_000_000_000
    assert seconds_to_ns(0.001, "step") == 1_000_000
    assert seconds_to_ns(60.0, "stop") == 60 * NS
    assert seconds_to_ns(0.1 + 0.2, "t") == 300_000_000  # 0.30000000000000004 s: within the tolerance
    assert seconds_to_ns(0.0, "t") == 0
    assert seconds_to_ns(-2.5, "t") == -2_500_000_000
    assert seconds_to_ns(1e-9, "t") == 1
    with pytest.raises(ValueError, match=r"^step = 1.5e-10 s is not a whole number of nanoseconds$"):
        seconds_to_ns(1.5e-10, "step")
    with pytest.raises(ValueError, match=r"^stop = 2.5e-09 s is not a whole number of nanoseconds$"):
        seconds_to_ns(2.5e-9, "stop")
    assert seconds_to_ns(1.0000000004, "t") == NS  # 0.4 ns off at 1 s: within the relative 1e-9
    with pytest.raises(ValueError, match=r"^t = inf s is not finite$"):
        seconds_to_ns(math.inf, "t")
    with pytest.raises(ValueError, match=r"^t = nan s is not finite$"):
        seconds_to_ns(math.nan, "t")
    assert seconds_to_ns(1e6 + 4e-7, "t") == 1_000_000_000_000_400


def test_coerce_strings_and_booleans():
    assert coerce(5, "String") == "5" and coerce("x", "String") == "x"
    assert coerce(True, "Boolean") is True and coerce(False, "Boolean") is False
    assert coerce(1, "Boolean") is True and coerce(0, "Boolean") is False
    assert coerce(" TRUE ", "Boolean") is True and coerce("false", "Boolean") is False
    assert coerce("1", "Boolean") is True and coerce(" 0", "Boolean") is False
    for bad in (2, "yes", 1.0, None, "", -1):
        with pytest.raises(ValueError, match=r"^expected a Boolean \(true, false, 1 or 0\)$"):
            coerce(bad, "Boolean")


def test_coerce_integers_in_the_int32_range():
    assert coerce(5, "Integer") == 5 and type(coerce(5.0, "Integer")) is int
    assert coerce(" -7 ", "Integer") == -7
    assert coerce(2**31 - 1, "Integer") == 2**31 - 1 and coerce(-(2**31), "Integer") == -(2**31)
    for bad in (True, 5.5, "5.0", "x", None, math.inf):
        with pytest.raises(ValueError, match=r"^expected an Integer \(a whole number\)$"):
            coerce(bad, "Integer")
    with pytest.raises(ValueError, match=r"^outside the fmi2Integer range -2147483648 to 2147483647$"):
        coerce(2**31, "Integer")
    with pytest.raises(ValueError, match=r"^outside the fmi2Integer range"):
        coerce(-(2**31) - 1, "Integer")
    with pytest.raises(ValueError, match=r"^outside the fmi2Integer range"):
        coerce(4294967297, "Integer")


def test_coerce_checks_declared_bounds():
    v = _var("Integer", lo=1, hi=9, name="n")
    assert coerce(1, "Integer", variable=v) == 1 and coerce(9, "Integer", variable=v) == 9
    with pytest.raises(ValueError, match=r"^outside the declared range \[1, 9\] of n$"):
        coerce(0, "Integer", variable=v)
    with pytest.raises(ValueError, match=r"^outside the declared range \[1, 9\] of n$"):
        coerce(10, "Integer", variable=v)
    r = _var("Real", lo=0.0, name="x")
    assert coerce(0.0, "Real", variable=r) == 0.0 and coerce("2.5", "Real", variable=r) == 2.5
    with pytest.raises(ValueError, match=r"^outside the declared range \[0, inf\] of x$"):
        coerce(-0.5, "Real", variable=r)
    r = _var("Real", hi=1.5, name="y")
    with pytest.raises(ValueError, match=r"^outside the declared range \[-inf, 1.5\] of y$"):
        coerce(2, "Real", variable=r)
    assert coerce(1.5, "Real", variable=r) == 1.5 and coerce(-1e300, "Real", variable=r) == -1e300


def test_coerce_reals():
    assert coerce(3, "Real") == 3.0 and type(coerce(3, "Real")) is float
    assert coerce(" 0.25 ", "Real") == 0.25
    assert math.isinf(coerce(math.inf, "Real"))  # no variable: not checked for finiteness
    for bad in (True, False):
        with pytest.raises(ValueError, match=r"^expected a Real number$"):
            coerce(bad, "Real")
    for bad in ("x", None, [1.0]):
        with pytest.raises(ValueError, match=r"^expected a Real number$"):
            coerce(bad, "Real")
    with pytest.raises(ValueError, match=r"^expected a finite Real number$"):
        coerce("nan", "Real", variable=_var())
    with pytest.raises(ValueError, match=r"^expected a finite Real number$"):
        coerce(-math.inf, "Real", variable=_var())


def test_coerce_enumerations_by_name_or_value():
    items = (("low", 1), ("mid", 2), ("high", 5))
    e = _var("Enumeration", items=items, declared="Level", name="level")
    assert coerce("mid", "Enumeration", variable=e) == 2 and coerce(" high ", "Enumeration", variable=e) == 5
    assert coerce(5, "Enumeration", variable=e) == 5 and coerce("1", "Enumeration", variable=e) == 1
    with pytest.raises(ValueError, match=r"^not an item of Level: expected one of low \(1\), mid \(2\), high \(5\)$"):
        coerce(3, "Enumeration", variable=e)
    with pytest.raises(ValueError, match=r"^expected one of low \(1\), mid \(2\), high \(5\)$"):
        coerce("medium", "Enumeration", variable=e)
    anonymous = _var("Enumeration", items=items, name="level")
    with pytest.raises(ValueError, match=r"^not an item of the enumeration: expected one of low \(1\)"):
        coerce(4, "Enumeration", variable=anonymous)
    # without items (or without the variable) an Enumeration is an Integer
    assert coerce(7, "Enumeration") == 7 and coerce("7", "Enumeration", variable=_var("Enumeration")) == 7
    with pytest.raises(ValueError, match=r"^expected an Integer \(a whole number\)$"):
        coerce("mid", "Enumeration")


def test_errors_carry_their_parts_and_say_them():
    err = ConfigurationError(["a is wrong", "b too"])
    assert err.problems == ["a is wrong", "b too"] and str(err) == "a is wrong; b too"
    assert isinstance(err, ValueError)
    err = NonFiniteError("plant", "z", math.nan, 1.25)
    assert (err.instance, err.signal, err.time) == ("plant", "z", 1.25) and math.isnan(err.value)
    assert str(err) == "non-finite value nan of plant.z (produced by instance 'plant') at t = 1.25 s"
    assert str(NonFiniteError("a", "y", math.inf, 1.0 / 3.0)).endswith("at t = 0.333333 s")
    assert isinstance(err, RuntimeError)
    stop = RunInterrupted("SIGINT", 2.0000001)
    assert (stop.reason, stop.time) == ("SIGINT", 2.0000001) and str(stop) == "stopped by SIGINT at t = 2 s"


def test_system_label_names_the_file_or_the_system():
    assert system_label(System(name="quad", components=[], connections=[], path=Path("/x/quadcopter.ssd"))) == (
        "quadcopter.ssd"
    )
    assert system_label(System(name="quad", components=[], connections=[])) == "system 'quad'"


def test_a_stop_request_interrupts_the_next_run_with_the_last_reason_until_cleared(fmus):
    system = _system(fmus, [("c", "Counter", 0.001, {})], stop_time=0.003)
    master.clear_stop_request()
    try:
        master.request_stop("SIGTERM")
        master.request_stop("SIGINT")
        with master.Execution(system) as ex:
            with pytest.raises(RunInterrupted) as err:
                ex.run()
        assert (err.value.reason, err.value.time) == ("SIGINT", 0.0) and ex.error is err.value
    finally:
        master.clear_stop_request()
    with master.Execution(system) as ex:
        ex.run()
        assert ex.time_ns == 3_000_000 and ex.error is None


def test_coupling_names():
    assert master.Coupling("jacobi") is master.Coupling.JACOBI
    assert master.Coupling.GAUSS_SEIDEL.value == "gauss-seidel"
    assert master.OTHER_TYPES == ("Integer", "Boolean", "String")


# -- configuration problems, with tiny FMUs (tests/tiny_fmus, as in tests/test_master.py) ------------

HERE = Path(__file__).resolve().parent


@pytest.fixture(scope="module")
def fmus(tmp_path_factory) -> dict[str, Path]:
    from .tiny import build_tiny

    dest = tmp_path_factory.mktemp("mut_master_fmus")
    quadfmu = [HERE.parent / "fmu_src" / "quadfmu"]
    return {
        model: build_tiny(HERE / "tiny_fmus" / script, dest, quadfmu)
        for model, script in (("Counter", "tmaster_counter.py"), ("Gain", "tmaster_gain.py"))
    }


def _system(fmus, components, connections=(), **kwargs):
    from cosim.core.system import Component, Connection

    comps = [Component(name=n, source=fmus[m], step_size=h, parameters=dict(p)) for n, m, h, p in components]
    conns = []
    for text in connections:
        a, b = (x.strip() for x in text.split("->"))
        conns.append(Connection(*a.split("."), *b.split(".")))
    return System(name="t", components=comps, connections=conns, **kwargs)


def _problems(system, **kwargs) -> list[str]:
    with pytest.raises(ConfigurationError) as info:
        with master.Execution(system, **kwargs) as ex:
            ex.run()
    return info.value.problems


def test_stop_time_and_instance_names_are_checked_first(fmus):
    system = _system(fmus, [("c", "Counter", 0.001, {})])
    assert _problems(system) == ["no stop time: give one (--stop-time) or put it in the system's DefaultExperiment"]
    for bad in (0.0, -1.0, math.inf, "1"):
        assert _problems(system, stop_time=bad) == [f"stop time = {bad!r} s must be a finite number > 0"]
    assert _problems(system, stop_time=0.01, step_sizes={"x": 0.001}, parameters={"y": {}}) == [
        "unknown instance 'x'; the system has c",
        "unknown instance 'y'; the system has c",
    ]
    late = _system(fmus, [("c", "Counter", 0.001, {})], start_time=0.5)
    assert _problems(late, stop_time=0.5) == ["stop time 0.5 s must be after the start time 0.5 s"]


def test_step_sizes_must_be_positive_and_divide_the_run(fmus):
    system = _system(fmus, [("c", "Counter", 0.001, {}), ("g", "Gain", 0.001, {})], stop_time=0.01)
    assert _problems(system, step_sizes={"c": -0.001, "g": 0.0}) == [
        "step size of 'c' = -0.001 s must be > 0",
        "step size of 'g' = 0.0 s must be > 0",
    ]
    assert _problems(system, step_sizes={"c": 0.004}) == [
        "stop time 0.01 s is not a multiple of the step size of 'c' (0.004 s)"
    ]
    based = _system(fmus, [("c", "Counter", 0.002, {}), ("g", "Gain", 0.003, {})], stop_time=0.006, base_step=0.002)
    assert _problems(based) == ["step size of 'g' (0.003 s) is not a multiple of the base step 0.002 s"]


def test_connection_problems_are_named(fmus):
    comps = [("c", "Counter", 0.001, {}), ("g", "Gain", 0.001, {}), ("h", "Gain", 0.001, {})]
    system = _system(fmus, comps, ["c.m -> g.u", "c.n -> g.nope", "g.u -> h.y", "c.n -> h.u", "c.t -> h.u"])
    assert _problems(system, stop_time=0.01) == [
        "connection c.m -> g.u: 'c' has no variable 'm'",
        "connection c.n -> g.nope: 'g' has no variable 'nope'",
        "connection g.u -> h.y: the start 'u' is a input, not an output",
        "connection g.u -> h.y: the end 'y' is a output, not an input",
        "connection c.t -> h.u: input h.u is connected twice",
    ]


def test_parameter_values_are_converted_and_checked(fmus):
    system = _system(fmus, [("g", "Gain", 0.001, {"k": "x", "y": 1.0, "q": 2.0})], stop_time=0.01)
    assert _problems(system) == [
        "system 't': g.k = 'x': expected a Real number (k is Real)",
        "system 't': g.y is a output, not a parameter or input",
        "system 't': unknown variable g.q; the parameters of 'g' are k",
    ]
    # a value given by the scenario replaces the system's binding, which is then not checked
    assert _problems(system, parameters={"g": {"k": True}}) == [
        "g.k = True: expected a Real number (k is Real)",
        "system 't': g.y is a output, not a parameter or input",
        "system 't': unknown variable g.q; the parameters of 'g' are k",
    ]


def test_an_unreadable_fmu_is_named(fmus, tmp_path):
    bad = tmp_path / "Broken.fmu"
    bad.write_bytes(b"not a zip")
    system = _system({**fmus, "Broken": bad}, [("b", "Broken", 0.001, {}), ("c", "Counter", 0.001, {})])
    (problem,) = _problems(system, stop_time=0.01)
    assert problem.startswith("component 'b': ")


def test_an_algebraic_loop_is_refused(fmus):
    system = _system(fmus, [("a", "Gain", 0.001, {}), ("b", "Gain", 0.001, {})], ["a.y -> b.u", "b.y -> a.u"])
    assert _problems(system, stop_time=0.01) == [
        "algebraic loop through the direct feedthrough of a, b: declare output dependencies in the FMUs, "
        "or use coupling = 'jacobi'"
    ]


def test_gains_and_counter_values_through_slot_value(fmus):
    system = _system(fmus, [("c", "Counter", 0.001, {}), ("g", "Gain", 0.002, {"k": 2.5})], ["c.n -> g.u"])
    with master.Execution(system, stop_time=0.004) as ex:
        ex.run()
        g = ex.slot("g")
        assert (g.step_ns, g.decimation, g.steps, ex.base_ns) == (2_000_000, 2, 2, 1_000_000)
        assert g.value("u") == 4.0 and g.value("y") == 10.0 and type(g.value("y")) is float
        assert ex.slot("c").value("n") == 4.0 and ex.slot("c").value("t") == pytest.approx(0.004)
        assert g.signals("inputs") == [("u", "Real", g.inputs, 0)]
        with pytest.raises(KeyError, match=r"^\"instance 'g' has no connected input or recorded output 'k'\"$"):
            g.value("k")
        assert ex.stop_time == 0.004


def test_slot_values_of_every_fmi_type(tmp_path_factory):
    """TypesSource -> TypesRelay (tests/tiny_fmus, described in tests/test_types.py) for two steps:
    the relay's values by name come back as float, int, bool and str, inputs and outputs alike."""
    from cosim.core.system import Component, Connection

    from .tiny import build_tiny

    dest = tmp_path_factory.mktemp("mut_master_typed")
    tiny = HERE / "tiny_fmus"
    extra = [HERE.parent / "fmu_src" / "quadfmu", tiny / "ttypes_xml.py"]
    src = build_tiny(tiny / "ttypes_source.py", dest, extra)
    relay = build_tiny(tiny / "ttypes_relay.py", dest, extra)
    params = {"i0": 10, "gain": 0.5, "flag": True, "label": "n", "level": "high"}
    comps = [Component("src", src, step_size=0.01, parameters=params), Component("relay", relay, step_size=0.01)]
    pairs = [("r", "r_in"), ("i", "i_in"), ("b", "b_in"), ("s", "s_in"), ("mode", "mode_in")]
    conns = [Connection("src", a, "relay", b) for a, b in pairs]
    seen = {}

    class Last(master.Observer):
        def sample(self, ex, slot, t_ns):
            if slot.name == "relay":
                kinds = {k: [(n, t) for n, t, _, _ in slot.signals(k)] for k in ("inputs", "outputs")}
                names = [n for k in kinds.values() for n, _ in k]
                seen[t_ns] = (kinds, {n: slot.value(n) for n in names})

    system = System(name="typed", components=comps, connections=conns, stop_time=0.02)
    with master.Execution(system, observers=[Last()]) as ex:
        ex.run()
    kinds, values = seen[20_000_000]
    assert kinds["inputs"] == [
        ("r_in", "Real"),
        ("i_in", "Integer"),
        ("mode_in", "Enumeration"),
        ("b_in", "Boolean"),
        ("s_in", "String"),
    ]
    assert ("s_out", "String") in kinds["outputs"] and ("b_out", "Boolean") in kinds["outputs"]
    assert not any(n.endswith("_in") for n, _ in kinds["outputs"])
    # after 2 steps: r = 0.5 * 2, i = 10 + 2, b = True xor (2 odd), s = "n2", mode = high (3)
    want = {"r_in": 1.0, "i_in": 12, "b_in": True, "s_in": "n2", "mode_in": 3}
    want |= {"r_out": 2.0, "i_out": 13, "b_out": False, "s_out": "n2!", "mode_out": 3}
    for name, v in want.items():
        assert values[name] == v and type(values[name]) is type(v), name


def test_run_system_loads_runs_and_closes(fmus, tmp_path):
    from cosim.core.system import write_ssd

    system = _system(fmus, [("c", "Counter", 0.001, {})], stop_time=0.005)
    path = write_ssd(system, tmp_path / "one.ssd", source_prefix=f"{fmus['Counter'].parent}/")
    ex = master.run_system(path, stop_time=0.003)
    assert ex.time_ns == 3_000_000 and ex.slot("c").steps == 3 and ex.error is None
