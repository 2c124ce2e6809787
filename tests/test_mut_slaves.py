"""The slaves run in process (tests/MUTANTS.md): the FMU tests run the built FMUs, which bundle their
own copy of ``quadfmu`` and ``quadmodel``, so a mutant of the slaves is seen only from here.

``Probe`` below is a slave of this file with one variable of each kind; its expected values follow
from the life cycle of ``quadfmu.slave``'s docstring. The project's four slaves are checked against
the model functions they call (those are checked on their own in test_model*.py and
test_independent.py): what is tested here is the plumbing, names, units, messages and counts.
"""

from __future__ import annotations

import math
import sys
from array import array

import pytest
from pythonfmu import Boolean, Integer, Real, String
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from quadfmu import ParameterError, QuadSlave
from quadfmu import slave as slave_module
from quadmodel import attitude, dynamics, environment, gains, params, posture, trajectory

from fmu_src import attitude_fmu, plant_fmu, posture_fmu, trajectory_fmu


class Probe(QuadSlave):
    """One variable of each kind; counts its calls."""

    time_dependent = False

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare("gain", 2.0, "parameter", description="gain", unit="1", min=0.0, max=10.0)  # 0
        self.declare("offset", 0.5, "parameter", variability="tunable", unit="m", description="offset")  # 1
        self.declare("n", 3, "parameter", description="count", min=1, max=9)  # 2
        self.declare("mode", "a", "parameter", description="mode", allowed=("a", "b"))  # 3
        self.declare("flag", False, "parameter", description="flag")  # 4
        self.declare("u", 0.0, "input", unit="m", description="input u")  # 5
        self.declare("k", 0, "input", description="integer input")  # 6
        self.declare("on", False, "input", description="boolean input")  # 7
        self.declare("y", 0.0, "output", unit="m", description="y", depends_on=["u", "k"])  # 8
        self.declare("z", 0.0, "output", unit="m.s", description="z", depends_on=[])  # 9
        self.declare("count", 0, "output", description="evaluations", depends_on=[], initial_depends_on=[])  # 10
        self.declare("c", 0.0, "calculatedParameter", unit="1", description="twice the gain")  # 11
        self.declare("label", "", "input", description="a string input")  # 12
        self.prepares = 0
        self.steps = []

    def prepare(self):
        self.prepares += 1
        self.c = 2.0 * self.gain
        return [f"gain = {self.gain!r} must be <= 5", "second"] if self.gain > 5.0 else []

    def evaluate(self):
        self.y = self.gain * self.u + self.offset + self.k + (100.0 if self.on else 0.0)
        self.count += 1

    def step(self, t, h):
        self.steps.append((t, h))
        self.z += h * self.y
        return self.flag is False


VR = {
    "gain": 0,
    "offset": 1,
    "n": 2,
    "mode": 3,
    "flag": 4,
    "u": 5,
    "k": 6,
    "on": 7,
    "y": 8,
    "z": 9,
    "count": 10,
    "c": 11,
    "label": 12,
}


def test_declare_records_types_causalities_variabilities_and_initials():
    p = Probe(instance_name="p")
    assert [v.name for v in p.vars.values()] == list(VR)
    assert list(p.vars) == list(range(13))
    types = [type(v) for v in p.vars.values()]
    assert types == [Real, Real, Integer, String, Boolean, Real, Integer, Boolean, Real, Real, Integer, Real, String]
    var = p.vars
    assert var[0].causality is Fmi2Causality.parameter and var[0].variability is Fmi2Variability.fixed
    assert var[0].initial is Fmi2Initial.exact
    assert var[1].variability is Fmi2Variability.tunable
    assert var[11].causality is Fmi2Causality.calculatedParameter and var[11].initial is Fmi2Initial.calculated
    assert var[11].variability is Fmi2Variability.fixed
    assert var[5].causality is Fmi2Causality.input and var[5].variability is Fmi2Variability.continuous
    assert var[6].variability is Fmi2Variability.discrete and var[7].variability is Fmi2Variability.discrete
    assert var[8].variability is Fmi2Variability.continuous and var[10].variability is Fmi2Variability.discrete
    assert var[5].initial is None and var[8].initial is None
    assert p._parameter_vrs == {0, 1, 2, 3, 4} and p._tunable_vrs == {1}
    assert p._names[Real] == {0: "gain", 1: "offset", 5: "u", 8: "y", 9: "z", 11: "c"}
    assert p._names[Integer] == {2: "n", 6: "k", 10: "count"}
    assert p._names[Boolean] == {4: "flag", 7: "on"} and p._names[String] == {3: "mode", 12: "label"}
    d = {x.name: x for x in p.decls}
    assert d["gain"] == slave_module.Declaration(
        "gain", Real, "parameter", "fixed", "1", "gain", None, None, min=0.0, max=10.0, allowed=None
    )
    assert d["y"].depends_on == ("u", "k") and d["y"].initial_depends_on is None
    assert d["count"].depends_on == () and d["count"].initial_depends_on == ()
    assert d["mode"].allowed == ("a", "b") and d["mode"].description == "mode; one of: a, b"
    assert (p.gain, p.n, p.mode, p.flag) == (2.0, 3, "a", False)
    assert p.time == 0.0 and p._dirty is True and p._prepared is False and p._fast is False


def test_declare_keeps_a_description_that_names_the_allowed_values():
    p = Probe(instance_name="p")
    p.declare("m1", "x", "parameter", description="either x, y", allowed=["x", "y"])
    p.declare("m2", "x", "parameter", description="one of 'x' or 'y'", allowed=("x", "y"))
    p.declare("m3", "x", "parameter", description="x or z", allowed=("x", "y"))
    d = {x.name: x for x in p.decls}
    assert d["m1"].description == "either x, y" and d["m1"].allowed == ("x", "y")
    assert d["m2"].description == "one of 'x' or 'y'"
    assert d["m3"].description == "x or z; one of: x, y"


def test_declare_refuses_bounds_and_allowed_values_on_the_wrong_types():
    p = Probe(instance_name="p")
    with pytest.raises(TypeError, match=r"^s: min/max apply to Real and Integer variables only$"):
        p.declare("s", "x", "parameter", description="s", min=0.0)
    with pytest.raises(TypeError, match=r"^b: min/max apply to Real and Integer variables only$"):
        p.declare("b", True, "parameter", description="b", max=1.0)
    with pytest.raises(TypeError, match=r"^r: allowed values apply to String variables only$"):
        p.declare("r", 1.0, "parameter", description="r", allowed=("1",))
    p.declare("i", 1, "parameter", description="i", max=3)  # Integer bounds are fine
    assert len(p.vars) == 14


def _initialized(**values):
    p = Probe(instance_name="probe")
    for name, v in values.items():
        setattr(p, name, v)
    p.setup_experiment(1.5)
    p.enter_initialization_mode()
    p.exit_initialization_mode()
    return p


def test_life_cycle_prepares_once_and_evaluates_on_demand():
    p = Probe(instance_name="probe")
    p.setup_experiment(2)
    assert p.time == 2.0 and type(p.time) is float and p._dirty
    p.enter_initialization_mode()
    assert p.get_real([VR["c"]]) == [4.0]  # a get during initialization prepares and evaluates
    assert (p.prepares, p.count) == (1, 1)
    assert p._dirty is False and p._prepared is True
    p.exit_initialization_mode()  # prepares again
    assert (p.prepares, p.count) == (2, 2)
    assert p.get_real([VR["y"]]) == [0.5]
    assert p.count == 2  # clean: no evaluation
    p.set_real([VR["u"]], [3])
    assert p._dirty and p.prepares == 2
    assert p.get_real([VR["y"], VR["u"]]) == [6.5, 3.0]
    assert p.count == 3 and p.prepares == 2
    assert p.do_step(2.0, 0.25) is True
    assert p.steps == [(2.0, 0.25)] and p.time == 2.25 and p.z == 0.25 * 6.5
    assert p.count == 3 and p._dirty is False  # not time dependent: no new evaluation
    p.set_real([VR["offset"]], [1.0])  # tunable: no new prepare
    assert p.get_real([VR["y"]]) == [7.0] and p.prepares == 2
    p.set_real([VR["gain"]], [1.0])  # fixed parameter: prepared again at the next get
    assert p.get_real([VR["y"], VR["c"]]) == [4.0, 2.0] and p.prepares == 3
    p.set_integer([VR["k"]], [2.0])
    p.set_boolean([VR["on"]], [1])
    assert p.k == 2 and type(p.k) is int and p.on is True
    assert p.get_real([VR["y"]]) == [106.0]
    assert p.get_integer([VR["count"], VR["k"]]) == [p.count, 2]
    assert p.get_boolean([VR["on"], VR["flag"]]) == [True, False]
    p.set_string([VR["label"]], [5])
    assert p.get_string([VR["label"], VR["mode"]]) == ["5", "a"]
    assert p.get_real([]) == []
    p.set_boolean([VR["flag"]], [True])
    assert p.do_step(2.25, 0.25) is False  # the step's answer is passed on


def test_a_dirty_slave_evaluates_before_its_step_and_a_time_dependent_one_after_every_step():
    p = _initialized()
    p.set_real([VR["u"]], [1.0])
    p.do_step(1.5, 0.5)
    assert p.z == 0.5 * 2.5 and p.count == 2
    p.time_dependent = True
    p.do_step(2.0, 0.5)
    assert p._dirty is True and p.count == 2
    assert p.get_real([VR["y"]]) == [2.5] and p.count == 3


def test_a_parameter_problem_is_logged_per_problem_and_raised():
    p = Probe(instance_name="probe")
    p.gain = 6.0
    p.setup_experiment(0.0)
    with pytest.raises(ParameterError) as err:
        p.exit_initialization_mode()
    assert str(err.value) == "probe: gain = 6.0 must be <= 5; second"
    assert isinstance(err.value, ValueError)
    assert [(m.status, m.category, m.msg) for m in p.log_queue] == [
        (Fmi2Status.error, "logStatusError", "probe: gain = 6.0 must be <= 5"),
        (Fmi2Status.error, "logStatusError", "probe: second"),
    ]
    assert p._prepared is False


def test_repeated_gets_of_one_batch_build_one_getter():
    p = _initialized()
    assert p.get_real([8, 5]) == [0.5, 0.0]
    assert p.get_real([8, 5]) == [0.5, 0.0]
    assert list(p._getters) == [(Real, (8, 5))]
    assert p.get_integer([10]) == [p.count] and type(p.get_integer([10])[0]) is int
    assert (Integer, (10,)) in p._getters


def test_pull_plan_and_push_runs():
    getter, names, cast = slave_module._pull_plan([(3, "a"), (7, "b")], int)
    assert getter([10, 11, 12, 13, 14, 15, 16, 17]) == (13, 17) and names == ["a", "b"] and cast is int
    assert slave_module._pull_plan([], float) == (None, [], float)
    runs = slave_module._push_runs([(2, "a"), (3, "b"), (4, "c"), (7, "d"), (9, "e"), (10, "f")])
    assert [(lo, hi) for lo, hi, _ in runs] == [(2, 5), (7, 8), (9, 11)]
    d = {"a": 1, "b": 2, "c": 3, "d": 4, "e": 5, "f": 6}
    assert [tuple(g(d)) for _, _, g in runs] == [(1, 2, 3), (4,), (5, 6)]
    assert slave_module._push_runs([]) == []


def test_buffers_mirror_the_attributes_and_take_the_library_inputs():
    p = Probe(instance_name="probe")
    p.setup_experiment(0.0)
    reals, ints, flags, kinds = p.fmi2_buffers()
    assert p._fast is True
    assert kinds == bytes([1, 1, 2, 4, 3, 0x11, 0x12, 0x13, 1, 1, 2, 1, 4])
    assert isinstance(reals, array) and reals.typecode == "d" and len(reals) == 13
    assert ints.typecode == "i" and len(ints) == 13
    assert list(flags) == [0, 0]  # pushed once: nothing to pull, nothing new to publish
    assert reals[0] == 2.0 and reals[1] == 0.5 and ints[2] == 3 and reals[5] == 0.0
    p.exit_initialization_mode()
    assert list(flags) == [0, 1]  # evaluated: outputs changed, the library asks for a sync
    p.fmi2_sync()
    assert reals[8] == 0.5 and reals[11] == 4.0 and ints[10] == p.count and list(flags) == [0, 0]
    # the library writes inputs and raises flag 0
    reals[5], ints[6], ints[7] = 2.0, 3, 1
    flags[0] = 1
    p.fmi2_sync()
    assert (p.u, p.k, p.on) == (2.0, 3, True) and type(p.k) is int and type(p.on) is bool
    assert reals[8] == 2.0 * 2.0 + 0.5 + 3 + 100.0 and list(flags) == [0, 0]
    count = p.count
    reals[5] = 1.0
    flags[0] = 1
    assert p.do_step(0.0, 0.5) is True
    assert p.u == 1.0 and p.count == count + 1 and p.time == 0.5
    assert p.z == 0.5 * (2.0 + 0.5 + 3 + 100.0)
    assert list(flags) == [0, 1] and p._dirty is False
    p.fmi2_sync()
    assert reals[9] == p.z and list(flags) == [0, 0]
    p.time_dependent = True
    p.do_step(0.5, 0.5)
    assert p._dirty is True and flags[1] == 1


def test_only_outputs_are_published_after_a_step_and_everything_after_a_set():
    p = _initialized()
    reals, ints, flags, _ = p.fmi2_buffers()
    reals[0] = 99.0  # a stale parameter slot: not rewritten by an outputs-only push
    p.set_real([VR["u"]], [1.0])
    assert p._dirty and flags[1] == 1 and reals[5] == 1.0 and p._push_all is True
    p.fmi2_sync()
    assert reals[0] == 2.0  # the sync after a set publishes everything
    reals[0] = 99.0
    p.do_step(1.5, 0.5)
    p.fmi2_sync()
    assert reals[9] == 0.5 * 2.5 and reals[0] == 99.0
    p.set_integer([VR["k"]], [4])
    assert ints[6] == 4
    p.set_string([VR["label"]], ["x"])  # no buffer for strings
    assert p.label == "x"
    p.set_real([VR["gain"]], [3.0])
    assert p._prepared is False
    p.fmi2_sync()
    assert reals[11] == 6.0 and reals[0] == 3.0


def test_subclasses_keep_their_module_globals_unless_the_library_loads_them(monkeypatch):
    before = len(slave_module._MODULE_GLOBALS_REFS)

    class A(QuadSlave):
        pass

    assert len(slave_module._MODULE_GLOBALS_REFS) == before + 1
    assert slave_module._MODULE_GLOBALS_REFS[-1] is sys.modules[__name__].__dict__
    monkeypatch.setitem(sys.modules, slave_module.BRIDGE_MARKER, object())

    class B(QuadSlave):
        pass

    assert len(slave_module._MODULE_GLOBALS_REFS) == before + 1
    assert slave_module.BRIDGE_MARKER == "_cosim_fmi2_bridge"


def test_model_description_has_units_bounds_and_the_full_model_structure():
    p = Probe(instance_name="probe")
    root = p.to_xml()
    assert p._dirty is False and p.count == 0  # no evaluation at build time
    nodes = root.find("ModelVariables").findall("ScalarVariable")
    real = {n.get("name"): n.find("Real") for n in nodes if n.find("Real") is not None}
    assert real["gain"].get("unit") == "1" and real["gain"].get("min") == "0.0" and real["gain"].get("max") == "10.0"
    assert real["z"].get("unit") == "m.s" and real["u"].get("min") is None
    integer = nodes[2].find("Integer")
    assert integer.get("min") == "1" and integer.get("max") == "9"
    assert nodes[3].find("String").get("unit") is None
    names = [u.get("name") for u in root.find("UnitDefinitions").findall("Unit")]
    assert names == ["1", "m", "m.s"]
    tags = [c.tag for c in root]
    assert tags.index("UnitDefinitions") == tags.index("CoSimulation") + 1
    structure = root.find("ModelStructure")
    outputs = [(u.get("index"), u.get("dependencies")) for u in structure.find("Outputs")]
    assert outputs == [("9", "6 7"), ("10", ""), ("11", "")]
    initial = [(u.get("index"), u.get("dependencies")) for u in structure.find("InitialUnknowns")]
    # default: depends_on plus every parameter, sorted by index
    assert initial == [("9", "1 2 3 4 5 6 7"), ("10", "1 2 3 4 5"), ("11", ""), ("12", "1 2 3 4 5")]
    assert len(root.findall("ModelStructure")) == 1


def test_model_description_without_units_or_outputs():
    class Bare(QuadSlave):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.declare("a", 1.0, "parameter", description="a")

    root = Bare(instance_name="bare").to_xml()
    assert root.find("UnitDefinitions") is None
    structure = root.find("ModelStructure")
    assert structure is not None and len(structure) == 0
