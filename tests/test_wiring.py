"""The checks and the layout of cosim/core/wiring.py, message by message: written against the mutants
that the master's tests left alive (tests/MUTANTS.md).

Most go through ``Execution`` with the tiny FMUs (tests/tiny_fmus: ``Counter``, ``Gain``,
``Mix``, ``TypesSource``); the enumeration and transformation rules of one connection, which
need variables no pythonfmu slave declares (two enumeration types, a Clock), are checked on
:class:`~cosim.core.fmi.Variable` values as a foreign FMU's model description gives them.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from cosim.core.fmi import Variable
from cosim.core.master import ConfigurationError, Execution
from cosim.core.system import Connection, Connector, Transformation
from cosim.core.wiring import _connection_problems

from .test_master import Recorder
from .tiny import build_models
from .tiny import tiny_system as system


@pytest.fixture(scope="module")
def fmus(tmp_path_factory) -> dict[str, Path]:
    return build_models(tmp_path_factory.mktemp("wiring_fmus"), ["Counter", "Gain", "Mix", "TypesSource"])


def problems(sys_, **kwargs) -> list[str]:
    with pytest.raises(ConfigurationError) as info:
        with Execution(sys_, **kwargs) as ex:
            ex.run()
    return info.value.problems


# -- the request and the times -------------------------------------------------------------------


def test_an_unknown_instance_names_every_instance_of_the_system(fmus):
    sys_ = system(fmus, [("c", "Counter", 0.001), ("g", "Gain", 0.001)])
    assert problems(sys_, step_sizes={"x": 0.001}) == ["unknown instance 'x'; the system has c, g"]


def test_times_that_are_not_whole_nanoseconds_are_named(fmus):
    sys_ = system(fmus, [("c", "Counter", 0.001)], start=1e-10, stop=0.01)  # stops at 0.0100000001 s
    assert problems(sys_, stop_time=0.02) == ["start time = 1e-10 s is not a whole number of nanoseconds"]
    assert problems(sys_) == [  # both at once
        "start time = 1e-10 s is not a whole number of nanoseconds",
        "stop time = 0.0100000001 s is not a whole number of nanoseconds",
    ]
    assert problems(system(fmus, [("c", "Counter", 2.5e-10)])) == [
        "step size of 'c' = 2.5e-10 s is not a whole number of nanoseconds"
    ]
    assert problems(system(fmus, [("c", "Counter", 0.001)], base_step=1.5e-10)) == [
        "base step = 1.5e-10 s is not a whole number of nanoseconds"
    ]


def test_a_stop_time_not_a_multiple_of_a_step_counts_from_the_start(fmus):
    sys_ = system(fmus, [("c", "Counter", 0.003)], start=1.0, stop=0.01)
    assert problems(sys_) == ["stop time 0.01 s is not a multiple of the step size of 'c' (0.003 s)"]


# -- step sizes ----------------------------------------------------------------------------------


def test_without_a_step_size_an_instance_steps_at_the_base_step(fmus):
    rec = Recorder()
    with Execution(system(fmus, [("c", "Counter", None)], stop=0.006, base_step=0.002), observers=[rec]) as ex:
        ex.run()
    assert ex.slot("c").step_ns == 2_000_000 and rec.output("c", "n") == [0.0, 1.0, 2.0, 3.0]


def test_every_instance_without_a_step_size_is_named(fmus):
    sys_ = system(fmus, [("a", "Counter", None), ("b", "Counter", None)])
    msg = "no step size (StepSizeHint, FMU default experiment or base step)"
    assert problems(sys_) == [f"instance 'a': {msg}", f"instance 'b': {msg}"]


def test_step_size_overrides_set_the_base_step_from_the_steps(fmus):
    # the system's base step (2 ms) holds for the system's own steps; an override of 1 ms makes
    # the base step the greatest common divisor of the steps instead
    sys_ = system(fmus, [("c", "Counter", 0.002)], stop=0.004, base_step=0.002)
    with Execution(sys_, step_sizes={"c": 0.001}) as ex:
        assert ex.base_ns == 1_000_000 and ex.slot("c").decimation == 1


# -- connections and their transformations --------------------------------------------------------


def test_linear_transformations_with_a_unit_factor_or_no_offset_still_apply(fmus):
    links = ["c.n -> m.a", "c.n -> m.b", "c.n -> m.c"]
    tr = {
        "c.n -> m.a": Transformation("Linear", factor=2.0, offset=0.0),
        "c.n -> m.b": Transformation("Linear", factor=1.0, offset=1.0),
        "c.n -> m.c": Transformation("Linear", factor=1.0, offset=0.0),  # the identity
    }
    rec = Recorder()
    with Execution(
        system(fmus, [("c", "Counter", 0.001), ("m", "Mix", 0.001)], links, stop=0.003, transformations=tr),
        observers=[rec],
    ) as ex:
        ex.run()
    n = [0.0, 1.0, 2.0, 3.0]
    assert rec.input("m", "a") == [2 * v for v in n] and rec.input("m", "b") == [v + 1 for v in n]
    assert rec.input("m", "c") == n and ex.slot("m").transform[0].tolist() == [0, 1]  # identity: not applied


def _var(name, type_, causality, declared_type=None, items=()):
    return Variable(name, 1, type_, causality, "discrete", None, None, None, items=items, declared_type=declared_type)


LEVEL = (("low", 1), ("mid", 2), ("high", 3))
GEAR = (("low", 1), ("mid", 2), ("high", 4))


def test_enumerations_connect_by_type_or_by_the_same_items():
    k = Connection("a", "e", "b", "e")
    level_out = _var("e", "Enumeration", "output", "Level", LEVEL)
    assert _connection_problems(k, level_out, _var("e", "Enumeration", "input", "Level", LEVEL)) == []
    # another type with the same items (a copy in another FMU) connects too
    assert _connection_problems(k, level_out, _var("e", "Enumeration", "input", "Grade", LEVEL[::-1])) == []
    assert _connection_problems(k, level_out, _var("e", "Enumeration", "input", "Gear", GEAR)) == [
        "connection a.e -> b.e: enumerations differ (Level -> Gear) and their items are not the same"
    ]
    # an Enumeration into an Integer is allowed (both are fmi2Integer), whatever its items
    assert _connection_problems(k, level_out, _var("e", "Integer", "input")) == []


def test_a_type_that_cannot_travel_and_transformations_on_other_types_are_refused():
    k = Connection("a", "x", "b", "x")
    assert _connection_problems(k, _var("x", "Binary", "output"), _var("x", "Binary", "input")) == [
        "connection a.x -> b.x: variables of type Binary cannot be connected"
    ]
    k = Connection("a", "x", "b", "x", Transformation("Linear", 2.0, 0.0))
    assert _connection_problems(k, _var("x", "Real", "output"), _var("x", "Integer", "input")) == [
        "connection a.x -> b.x: types differ (Real -> Integer); connect variables of the same FMI type "
        "(Enumeration and Integer both travel as fmi2Integer)",
        "connection a.x -> b.x: ssc:LinearTransformation applies to Real connections only, not Real -> Integer",
    ]
    k = Connection("a", "x", "b", "x", Transformation("BooleanMapping"))
    assert _connection_problems(k, _var("x", "Boolean", "output"), _var("x", "Boolean", "input")) == [
        "connection a.x -> b.x: ssc:BooleanMappingTransformation is not supported "
        "(only ssc:LinearTransformation, on Real connections)"
    ]


# -- what the system file declares ----------------------------------------------------------------


def test_connector_kinds_are_checked_against_the_fmus_causality(fmus):
    g = [
        Connector("nope", "input", None),  # every problem is listed, also after a missing variable
        Connector("y", "input", None),
        Connector("u", "output", None),
        Connector("y", "parameter", None),
        Connector("k", "calculatedParameter", None),
        Connector("u", "inout", None),  # inout: any causality
        Connector("u", "input", "Real"),
        Connector("k", "parameter", "Real"),
        Connector("y", "output", "Real"),
    ]
    sys_ = system(fmus, [("g", "Gain", 0.001, {}, g)])
    prefix = "component 'g': connector"
    assert problems(sys_) == [
        f"{prefix} 'nope' is not a variable of its FMU",
        f"{prefix} 'y' has kind 'input', its FMU variable is a output",
        f"{prefix} 'u' has kind 'output', its FMU variable is a input",
        f"{prefix} 'y' has kind 'parameter', its FMU variable is a output",
        f"{prefix} 'k' has kind 'calculatedParameter', its FMU variable is a parameter",
    ]


def test_an_unknown_parameter_lists_the_instances_parameters(fmus):
    sys_ = system(fmus, [("src", "TypesSource", 0.001, {"gian": 1.0})])
    (problem,) = problems(sys_)
    assert problem.endswith(
        "unknown variable src.gian; the parameters of 'src' are flag, gain, i0, label, level, stop_after"
    )
