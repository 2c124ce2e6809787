"""The slaves run in process (tests/MUTANTS.md): the FMU tests run the built FMUs, which bundle their
own copy of ``quadfmu`` and ``quadmodel``, so a mutant of the slaves is seen only from here.

``Probe`` below is a slave of this file with one variable of each kind; its expected values follow
from the life cycle of ``quadfmu.slave``'s docstring. The project's four slaves are checked against
the model functions they call (those are checked on their own in test_model*.py and
test_independent.py): what is tested here is the plumbing, names, units, messages and counts.
"""

from __future__ import annotations

import json
import math
import sys
from array import array
from pathlib import Path

import numpy as np
import pytest
from pythonfmu import Boolean, Integer, Real, String
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from quadfmu import ParameterError, QuadSlave
from quadfmu import buffers as buffers_module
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


def test_the_python_copies_follow_their_plans_and_types():
    """The copies a slave makes without the FMI library, from the plans the library would take:
    each named value at its value reference, an input typed by its kind (float, int, bool), only
    the planned entries written, and an int beyond a C int refused (as the library refuses it)."""
    from array import array

    plan = buffers_module.io_plan([(2, "a", 1), (7, "k", 2), (9, "on", 3), (3, "b", 1)])
    assert plan[0] == ("a", "k", "on", "b") and array("i", plan[1]).tolist() == [2, 1, 7, 2, 9, 3, 3, 1]
    reals, ints = array("d", [float(i) for i in range(12)]), array("i", range(12))
    d = {}
    buffers_module.python_pull(plan, reals, ints, d)
    assert d == {"a": 2.0, "k": 7, "on": True, "b": 3.0}
    assert [type(d[n]) for n in ("a", "k", "on", "b")] == [float, int, bool, float]
    ints[9] = 0
    buffers_module.python_pull(plan, reals, ints, d)
    assert d["on"] is False
    out = buffers_module.io_plan([(1, "x", 1), (4, "y", 1), (5, "n", 2), (6, "flag", 2)])
    reals, ints = array("d", [-1.0] * 8), array("i", [-1] * 8)
    buffers_module.python_push(out, reals, ints, {"x": 0.5, "y": 3, "n": -6, "flag": True, "z": 9.0})
    assert reals.tolist() == [-1, 0.5, -1, -1, 3.0, -1, -1, -1] and ints.tolist() == [-1, -1, -1, -1, -1, -6, 1, -1]
    with pytest.raises(OverflowError):
        buffers_module.python_push(out, reals, ints, {"x": 0.5, "y": 3, "n": 2**31, "flag": True})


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


class Integrator(QuadSlave):
    """State-like: its output depends on no input (like the plant), so a step publishes it."""

    time_dependent = False

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare("u", 0.0, "input", unit="m", description="rate")  # 0
        self.declare("x", 0.0, "output", unit="m.s", description="integral", depends_on=[])  # 1
        self.declare("t_out", 0.0, "output", unit="s", description="time, evaluated", depends_on=[])  # 2

    def evaluate(self):
        self.t_out = self.time

    def step(self, t, h):
        self.x += h * self.u
        return True


def test_a_slave_without_feedthrough_publishes_its_outputs_in_its_step():
    """One Python call per step: after do_step the buffers hold the outputs at t + h (flag 1 clear,
    so the library reads them without fmi2_sync); a feedthrough slave (Probe) leaves flag 1 set."""
    p = Integrator(instance_name="integrator")
    p.setup_experiment(0.0)
    reals, ints, flags, _ = p.fmi2_buffers()
    p.exit_initialization_mode()
    p.fmi2_sync()
    reals[0], flags[0] = 2.0, 1
    assert p.do_step(0.0, 0.25) is True
    assert list(flags) == [0, 0] and reals[1] == 0.5 and reals[2] == 0.0
    p.time_dependent = True  # outputs that change with time alone: evaluated at t + h in the step
    reals[0], flags[0] = 4.0, 1
    p.do_step(0.25, 0.25)
    assert list(flags) == [0, 0] and reals[1] == 1.5 and reals[2] == 0.5 and p._dirty is False
    probe = _initialized()
    _, _, pflags, _ = probe.fmi2_buffers()
    probe.do_step(0.0, 0.5)
    assert pflags[1] == 1


def test_new_inputs_re_evaluate_only_a_slave_whose_outputs_depend_on_them(monkeypatch):
    """The plant's case: outputs that depend on no input are not evaluated again because inputs
    arrived (one evaluation less per step); a feedthrough slave's are."""
    calls = {"integrator": 0, "probe": 0}
    for cls, name in ((Integrator, "integrator"), (Probe, "probe")):
        original = cls.evaluate

        def counted(self, _original=original, _name=name):
            calls[_name] += 1
            return _original(self)

        monkeypatch.setattr(cls, "evaluate", counted)
    p = Integrator(instance_name="integrator")
    p.setup_experiment(0.0)
    reals, _, flags, _ = p.fmi2_buffers()
    p.exit_initialization_mode()
    before = calls["integrator"]
    reals[0], flags[0] = 2.0, 1
    assert p.do_step(0.0, 0.25) is True and p.u == 2.0 and reals[1] == 0.5
    assert calls["integrator"] == before
    probe = _initialized()
    preals, _, pflags, _ = probe.fmi2_buffers()
    before = calls["probe"]
    preals[5], pflags[0] = 3.0, 1
    probe.fmi2_sync()
    assert calls["probe"] == before + 1 and probe.u == 3.0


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
    monkeypatch.delitem(sys.modules, slave_module.BRIDGE_MARKER, raising=False)  # the library may be loaded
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


# -- the project's slaves ----------------------------------------------------------------------------


def _start(cls, t0=0.0, **values):
    s = cls(instance_name=cls.__name__.lower())
    for name, v in values.items():
        setattr(s, name, v)
    s.setup_experiment(t0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    return s


def _messages(s):
    return [(m.status, m.msg) for m in s.log_queue]


def _vr(s, name):
    (vr,) = [vr for vr, v in s.vars.items() if v.name == name]
    return vr


def _read(s, *names):
    """Values through the slave's get_real (which evaluates a dirty slave first)."""
    return tuple(s.get_real([_vr(s, n) for n in names]))


def _reference(s):
    return _read(s, *trajectory.REFERENCE_NAMES)


def test_trajectory_slave_outputs_the_papers_reference_at_each_communication_point():
    s = _start(trajectory_fmu.Trajectory)
    assert _reference(s) == trajectory.PaperTrajectory().evaluate(0.0)
    assert s.x_d == 0.0 and s.y_d == 0.0
    s.do_step(0.0, 0.5)
    s.do_step(0.5, 0.5)
    assert s.time == 1.0
    assert _reference(s) == trajectory.PaperTrajectory().evaluate(1.0)
    vrs = [vr for vr, v in s.vars.items() if v.name in ("x_d", "y_d1")]
    assert s.get_real(vrs) == [trajectory.PaperTrajectory().evaluate(1.0)[i] for i in (0, 6)]


@pytest.mark.parametrize(
    "kind, expected",
    [
        ("paper", trajectory.PaperTrajectory(1.5, 12.0, -1.0, 0.5, 2.0, 10.0)),
        ("hover", trajectory.Hover(0.5, 0.5, 2.0, 10.0)),
        ("helix", trajectory.Helix(1.5, 12.0, -1.0, 0.5, 0.2)),
        ("figure8", trajectory.FigureEight(1.5, 12.0, 0.5, 0.5, 2.0, 10.0)),
        ("waypoints", trajectory.Waypoints(((0.0, 0.0, 0.0), (1.0, 2.0, 3.0)), 4.0)),
    ],
)
def test_trajectory_slave_builds_each_family_from_its_parameters(kind, expected):
    values = dict(radius=1.5, period=12.0, center_x=-1.0, center_y=0.5, climb_height=2.0, climb_time=10.0)
    values.update(climb_rate=0.2, segment_time=4.0, waypoints="0,0,0; 1,2,3", yaw=0.3)
    s = _start(trajectory_fmu.Trajectory, t0=2.0, kind=kind, **values)
    assert s._trajectory == expected
    assert _reference(s) == expected.evaluate(2.0)[:15] + (0.3, 0.0, 0.0)
    s.do_step(2.0, 1.5)
    assert _reference(s) == expected.evaluate(3.5)[:15] + (0.3, 0.0, 0.0)


def test_trajectory_slave_heads_along_the_path_continuously():
    s = _start(trajectory_fmu.Trajectory, heading="path", period=8.0)
    tr = trajectory.PaperTrajectory(period=8.0)
    ref0 = trajectory.heading_along_path(tr.evaluate(0.0), None)
    assert _reference(s) == ref0
    assert s.psi_d == pytest.approx(math.pi / 2) and s.psi_d1 == pytest.approx(2 * math.pi / 8.0)
    psi = ref0[15]
    for k in range(8):  # one lap: the heading goes on past pi instead of wrapping
        s.do_step(k * 1.0, 1.0)
        ref = trajectory.heading_along_path(tr.evaluate(k + 1.0), psi)
        psi = ref[15]
        assert _reference(s) == ref
    assert s.psi_d == pytest.approx(math.pi / 2 + 2 * math.pi, rel=1e-12)
    s.set_real([vr for vr, v in s.vars.items() if v.name == "period"], [8.0])  # prepared again: unwrap restarts
    assert s.get_real([vr for vr, v in s.vars.items() if v.name == "psi_d"]) == [pytest.approx(math.pi / 2)]


def _problems(cls, **values):
    s = cls(instance_name="bad")
    for name, v in values.items():
        setattr(s, name, v)
    s.setup_experiment(0.0)
    with pytest.raises(ParameterError) as err:
        s.exit_initialization_mode()
    assert [m.status for m in s.log_queue] == [Fmi2Status.error] * len(s.log_queue)
    return str(err.value)


def test_trajectory_slave_names_every_bad_parameter():
    text = _problems(trajectory_fmu.Trajectory, kind="spiral", heading="north", radius=math.nan, yaw=math.inf)
    assert text == (
        "bad: kind = 'spiral' must be one of paper, hover, helix, figure8, waypoints; "
        "heading = 'north' must be one of fixed, path; radius = nan must be finite; yaw = inf must be finite"
    )
    text = _problems(trajectory_fmu.Trajectory, kind="waypoints", waypoints="1,2")
    assert text == "bad: waypoints = '1,2': waypoint 1 '1,2' must be 'x,y,z'"
    assert _problems(trajectory_fmu.Trajectory, period=0.0) == "bad: period = 0.0 s must be finite and > 0"
    assert (
        _problems(trajectory_fmu.Trajectory, kind="hover", climb_time=0.0)
        == "bad: climb_time = 0.0 s must be finite and > 0"
    )


def test_trajectory_slave_declares_its_outputs_with_units_and_words():
    s = trajectory_fmu.Trajectory(instance_name="t")
    d = {x.name: x for x in s.decls}
    assert d["x_d"].description == "desired position, earth x (z up)" and d["x_d"].unit == "m"
    assert d["z_d3"].description == "desired position, earth z (z up) (3rd derivative)" and d["z_d3"].unit == "m/s3"
    assert d["psi_d2"].description == "desired yaw angle (2nd derivative)" and d["psi_d2"].unit == "rad/s2"
    assert d["y_d1"].description.endswith("(1st derivative)") and d["x_d4"].description.endswith("(4th derivative)")
    assert d["kind"].allowed == trajectory_fmu.KINDS and d["heading"].allowed == ("fixed", "path")
    assert trajectory_fmu._DEFAULT_WAYPOINTS == "0,0,0; 0,0,1; 2,0,1; 2,2,1.5; 0,2,1; 0,0,1"
    assert d["waypoints"].causality == "parameter" and s.waypoints == trajectory_fmu._DEFAULT_WAYPOINTS
    assert d["radius"].unit == "m" and s.radius == 2.0 and s.period == 20.0 and s.center_x == -2.0
    assert all(d[n].causality == "output" and d[n].depends_on is None for n in trajectory.REFERENCE_NAMES)
    assert trajectory_fmu.Trajectory.time_dependent is True


POSTURE_STATE = dict(x=0.35, y=-0.45, z=0.75, vx=-0.1, vy=0.3, vz=0.15, phi=0.05, theta=-0.04, phi_dot=0.2)
POSTURE_STATE["theta_dot"] = -0.3
POSTURE_REF = (0.3, -0.2, 0.4, 0.1, -0.05, -0.4, 0.25, -0.3, 0.2, 0.07, 0.8, 0.1, 0.05, -0.02, 0.01, 0.2, 0.1, -0.03)


def _posture(**values):
    s = posture_fmu.PostureController(instance_name="posture")
    for name, v in values.items():
        setattr(s, name, v)
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    for name, v in {**POSTURE_STATE, **dict(zip(posture_fmu.REFERENCE_INPUTS, POSTURE_REF))}.items():
        s.set_real([_vr(s, name)], [v])
    s.exit_initialization_mode()
    return s


@pytest.mark.parametrize("feedforward, angles", [("state", "desired"), ("reduced", "measured"), ("none", "desired")])
def test_posture_slave_outputs_the_posture_law_with_its_lqr_gains(feedforward, angles):
    s = _posture(mu_x=1.0, mu_y=3.0, mu_z=5.0, feedforward=feedforward, thrust_angles=angles)
    g = gains.posture_gains(1.0, 3.0, 5.0)
    assert _read(s, "k1_x", "k2_x", "k1_y", "k2_y", "k1_z", "k2_z") == (g.k1_x, g.k2_x, g.k1_y, g.k2_y, g.k1_z, g.k2_z)
    assert _read(s, "t_ss_x", "t_ss_y", "t_ss_z", "zeta_x", "zeta_y", "zeta_z") == tuple(
        g.as_dict()[n] for n in ("t_ss_x", "t_ss_y", "t_ss_z", "zeta_x", "zeta_y", "zeta_z")
    )
    assert _read(s, "t_ss_x", "zeta_z") == (10.0 / g.k2_x, g.k2_z / (2.0 * math.sqrt(g.k1_z)))
    assert _read(s, "t_ss_min") == (min(10.0 / g.k2_x, 10.0 / g.k2_y, 10.0 / g.k2_z),)
    expected = posture.posture_law(
        *POSTURE_STATE.values(),
        POSTURE_REF,
        (g.k1_x, g.k2_x, g.k1_y, g.k2_y, g.k1_z, g.k2_z),
        0.468,
        9.81,
        feedforward,
        angles,
    )
    names = [n for n, _, _ in posture_fmu.COMMANDS]
    assert _read(s, *names) == expected
    assert expected[-1] == 0.0 and s.guard_count == 0.0 and s.log_queue == []
    s.do_step(0.0, 0.01)
    s.set_real([_vr(s, "airframe_m"), _vr(s, "airframe_g")], [0.6, 9.7])
    assert _read(s, *names) == posture.posture_law(
        *POSTURE_STATE.values(),
        POSTURE_REF,
        (g.k1_x, g.k2_x, g.k1_y, g.k2_y, g.k1_z, g.k2_z),
        0.6,
        9.7,
        feedforward,
        angles,
    )
    assert _read(s, "t_sample") == (0.01,)


def test_posture_slave_counts_and_logs_its_guards_twenty_times():
    s = _posture()
    s.set_real([_vr(s, "z_d2")], [-12.0])  # r_z + g < W_MIN
    assert _read(s, "guard") == (1.0,) and s.guard_count == 1.0
    for k in range(24):
        s.do_step(k * 0.01, 0.01)
        s.set_real([_vr(s, "z_d2")], [-12.0 - k])
        _read(s, "F")
    assert s.guard_count == 25.0
    msgs = _messages(s)
    assert len(msgs) == 20 and all(st == Fmi2Status.warning for st, _ in msgs)
    rz = posture.posture_law(
        *POSTURE_STATE.values(), POSTURE_REF[:12] + (-12.0,) + POSTURE_REF[13:], s._gains, 0.468, 9.81
    )[12]
    assert msgs[0][1] == (
        f"singularity guard at t = 0.0000 s: r_z + g = {rz + 9.81:.4g} m/s2 (>= 0.981), "
        "thrust bounded to a tilt of at most 84 degrees"
    )
    assert msgs[1][1].startswith("singularity guard at t = 0.0100 s:")
    assert msgs[18][1].endswith("84 degrees")
    assert msgs[19][1].endswith("84 degrees (further guards not logged)")


def test_posture_slave_refuses_bad_modes_weights_and_airframe_inputs():
    text = _problems(posture_fmu.PostureController, mu_x=0.0, feedforward="full", thrust_angles="both")
    assert text.endswith(
        "; feedforward = 'full' must be one of state, reduced, none; "
        "thrust_angles = 'both' must be one of desired, measured"
    )
    assert text.startswith("bad: mu_x = 0.0")
    for m, g in ((0.0, 9.81), (0.5, 0.0), (math.nan, 9.81)):
        s = posture_fmu.PostureController(instance_name="p")
        s.airframe_m, s.airframe_g = m, g
        s.setup_experiment(0.0)
        with pytest.raises(ParameterError, match=r"^p: input airframe_m = .* kg and airframe_g = .* m/s2 must be > 0$"):
            s.exit_initialization_mode()
    s = _start(posture_fmu.PostureController)
    assert s.log_queue == [] and s.F == pytest.approx(0.468 * 9.81)
    s = _start(posture_fmu.PostureController, airframe_g=0.5)  # a small gravity is valid (and guarded)
    assert s.F == pytest.approx(0.468 * posture.W_MIN) and s.guard == 1.0


def test_posture_slave_declares_reference_inputs_under_psi_ref():
    s = posture_fmu.PostureController(instance_name="p")
    d = {x.name: x for x in s.decls}
    assert posture_fmu.REFERENCE_INPUTS[15:] == ("psi_ref", "psi_ref1", "psi_ref2")
    assert posture_fmu.REFERENCE_INPUTS[:15] == trajectory.REFERENCE_NAMES[:15]
    assert d["psi_ref1"].description == "reference psi_d1 from the trajectory" and d["psi_ref1"].unit == "rad/s"
    assert d["F"].depends_on == tuple(s._inputs) and len(s._inputs) == 10 + 18 + 2
    assert d["t_ss_min"].initial_depends_on == ("mu_x", "mu_y", "mu_z") and d["t_ss_min"].depends_on == ()
    assert d["k1_y"].initial_depends_on == ("mu_y",) and d["k1_y"].causality == "calculatedParameter"
    assert d["mu_z"].min == gains.MU_MIN and d["mu_z"].max == gains.MU_MAX and s.mu_z == 2.0
    assert s.airframe_m == 0.468 and s.airframe_g == 9.81


ATT_MEASURED = dict(phi=0.05, theta=-0.04, psi=0.3, phi_dot=0.2, theta_dot=-0.3, psi_dot=0.1)
ATT_SETPOINT = dict(phi_d=0.1, theta_d=-0.08, psi_d=0.25, phi_d1=0.4, theta_d1=-0.2, psi_d1=0.05)
ATT_SETPOINT.update(phi_d2=1.5, theta_d2=-0.7, psi_d2=0.3, F=4.6)
AF = params.get_preset("f450")


def _attitude(t0=0.0, **values):
    s = attitude_fmu.AttitudeController(instance_name="attitude")
    for name, v in values.items():
        setattr(s, name, v)
    s.setup_experiment(t0)
    s.enter_initialization_mode()
    for name, v in {**ATT_MEASURED, **ATT_SETPOINT}.items():
        s.set_real([_vr(s, name)], [v])
    s.exit_initialization_mode()
    return s


def _law(k1, k2, sp=None, af=AF):
    sp = list(ATT_SETPOINT.values()) if sp is None else sp
    return attitude.attitude_law(*ATT_MEASURED.values(), *sp, k1, k2, af.Jxx, af.Jyy, af.Jzz, af.l, af.k, af.b)


COMMAND_NAMES = tuple(n for n, _, _ in attitude_fmu.COMMANDS)
GAIN_NAMES = ("k1_phi", "k2_phi", "k1_theta", "k2_theta", "k1_psi", "k2_psi")


def test_attitude_slave_outputs_the_law_with_the_gains_of_rule_30():
    s = _attitude(rho=0.3)
    g = gains.attitude_gains(attitude_fmu.T_SS_PAPER, 0.3, "paper", 1.0)
    assert _read(s, *GAIN_NAMES) == (g.k1, g.k2) * 3
    assert _read(s, *COMMAND_NAMES) == _law(g.k1, g.k2)
    # a new outer settling time: new gains at once (an input, not a parameter)
    s.set_real([_vr(s, "t_ss_outer")], [5.0])
    g5 = gains.attitude_gains(5.0, 0.3, "paper", 1.0)
    assert g5.k1 != g.k1
    assert _read(s, *GAIN_NAMES) == (g5.k1, g5.k2) * 3
    assert _read(s, *COMMAND_NAMES) == _law(g5.k1, g5.k2)
    s.set_real([_vr(s, "airframe_Jxx"), _vr(s, "airframe_l"), _vr(s, "airframe_b")], [6e-3, 0.3, 2e-7])
    af = AF.with_overrides(Jxx=6e-3, l=0.3, b=2e-7)
    assert _read(s, *COMMAND_NAMES) == _law(g5.k1, g5.k2, af=af)
    s.set_real([_vr(s, "airframe_Jyy"), _vr(s, "airframe_Jzz"), _vr(s, "airframe_k")], [5e-3, 9e-3, 3e-6])
    af = af.with_overrides(Jyy=5e-3, Jzz=9e-3, k=3e-6)
    assert _read(s, *COMMAND_NAMES) == _law(g5.k1, g5.k2, af=af)


def test_attitude_slave_zeta_rule_and_bad_parameters():
    s = _attitude(gain_rule="zeta", zeta=0.7)
    g = gains.attitude_gains(attitude_fmu.T_SS_PAPER, 0.2, "zeta", 0.7)
    assert _read(s, *GAIN_NAMES) == (g.k1, g.k2) * 3
    assert g.k2 == pytest.approx(2 * 0.7 * math.sqrt(g.k1))
    text = _problems(attitude_fmu.AttitudeController, rho=1.0)
    assert text == "bad: " + "; ".join(gains.attitude_gain_problems(attitude_fmu.T_SS_PAPER, 1.0, "paper", 1.0))
    s = _attitude()
    s.set_real([_vr(s, "t_ss_outer")], [-1.0])
    with pytest.raises(ParameterError, match=r"^attitude: t_ss"):
        _read(s, "w1")


def test_attitude_slave_extrapolates_the_setpoint_from_its_sample_time():
    s = _attitude(t0=1.0, extrapolate=True)
    assert s.time_dependent is True
    g = gains.attitude_gains(attitude_fmu.T_SS_PAPER, 0.2, "paper", 1.0)
    sp = list(ATT_SETPOINT.values())
    s.set_real([_vr(s, "t_sample")], [0.96])
    dt = 1.0 - 0.96
    moved = list(sp)
    for i in range(3):
        moved[i] = sp[i] + sp[i + 3] * dt + 0.5 * sp[i + 6] * dt * dt
        moved[i + 3] = sp[i + 3] + sp[i + 6] * dt
    got = _read(s, *COMMAND_NAMES)
    np.testing.assert_allclose(got, _law(g.k1, g.k2, moved), rtol=1e-12)
    s.set_real([_vr(s, "t_sample")], [1.0])  # dt = 0: the setpoint as it came
    assert _read(s, *COMMAND_NAMES) == _law(g.k1, g.k2)
    s.set_real([_vr(s, "t_sample")], [1.5])  # a sample from the future (dt < 0): as it came
    assert _read(s, *COMMAND_NAMES) == _law(g.k1, g.k2)
    off = _attitude(t0=1.0)
    off.set_real([_vr(off, "t_sample")], [0.96])
    assert off.time_dependent is False
    assert _read(off, *COMMAND_NAMES) == _law(g.k1, g.k2)


def test_attitude_slave_counts_and_logs_rotor_saturation_twenty_times():
    s = _attitude()
    s.set_real([_vr(s, "F")], [0.01])  # a tiny thrust with large torque demands: rotors at w^2 < 0
    out = _read(s, *COMMAND_NAMES)
    n = out[-1]
    assert n >= 1.0 and s.saturation_count == n
    for k in range(22):
        s.do_step(k * 0.002, 0.002)
        s.set_real([_vr(s, "F")], [0.01 + 1e-6 * k])
        _read(s, "w1")
    assert s.saturation_count == 23 * n
    msgs = _messages(s)
    assert len(msgs) == 20 and {st for st, _ in msgs} == {Fmi2Status.warning}
    assert msgs[0][1] == f"rotor command saturated at t = 0.0000 s: {int(n)} rotor(s) with w^2 < 0 from (32) set to 0"
    assert msgs[1][1].startswith("rotor command saturated at t = 0.0020 s:")
    assert msgs[18][1].endswith("set to 0")
    assert msgs[19][1].endswith("set to 0 (further saturation not logged)")
    assert _read(s, "saturation_count") == (23 * n,)


def test_attitude_slave_declarations():
    s = attitude_fmu.AttitudeController(instance_name="a")
    d = {x.name: x for x in s.decls}
    inputs = tuple(ATT_MEASURED) + tuple(ATT_SETPOINT) + tuple(n for n, _, _, _ in attitude_fmu.AIRFRAME)
    assert d["w1"].depends_on == inputs + ("t_ss_outer", "t_sample")
    assert d["k1_psi"].depends_on == ("t_ss_outer",) and d["k1_psi"].unit == "1/s2" and d["k2_psi"].unit == "1/s"
    assert d["k2_phi"].initial_depends_on == ("t_ss_outer", "rho", "gain_rule", "zeta")
    assert d["t_ss_outer"].variability == "discrete" and s.t_ss_outer == attitude_fmu.T_SS_PAPER
    assert d["rho"].min == 0.0 and d["rho"].max == 1.0 and s.rho == 0.2 and s.zeta == 1.0
    assert s.airframe_Jzz == AF.Jzz and s.airframe_k == AF.k and s.airframe_b == AF.b and s.airframe_l == AF.l
    assert d["saturation_count"].depends_on == () and d["saturation_count"].initial_depends_on == ()
    assert s.extrapolate is False and s.gain_rule == "paper"


STATE_NAMES = dynamics.STATE_NAMES
MEASURED_NAMES = tuple(f"{n}_m" for n in STATE_NAMES)
W = (610.0, 640.0, 600.0, 655.0)


def _plant(**values):
    return _start(plant_fmu.QuadcopterPlant, **values)


def _set_w(s, w):
    s.set_real([_vr(s, f"w{i}") for i in (1, 2, 3, 4)], list(w))


def _rotor_outputs(w, af=AF, health=(1.0, 1.0, 1.0, 1.0)):
    s = [h * v * v for h, v in zip(health, w)]
    f = [af.k * x for x in s]
    P = [af.b * x * abs(v) for x, v in zip(s, w)]
    c = 1.0 / math.sqrt(2.0 * environment.RHO_AIR * math.pi * af.rotor_radius**2)
    return f, P, sum(P), c * sum(x**1.5 for x in f)


def test_plant_starts_at_its_initial_state_with_the_airframe_outputs():
    s = _plant(x0=0.5, vz0=-0.2, theta0=0.1, psi_dot0=0.05)
    state = _read(s, *STATE_NAMES)
    assert state == (0.5, 0.0, 0.0, 0.0, 0.0, -0.2, 0.0, 0.1, math.pi / 4, 0.0, 0.0, 0.05)
    assert _read(s, *MEASURED_NAMES) == state
    hover = AF.hover_speed
    assert plant_fmu.HOVER_F450 == hover and (s.w1, s.w4) == (hover, hover)
    f, P, power, induced = _rotor_outputs([hover] * 4)
    assert _read(s, "f1", "f2", "f3", "f4", "P1", "P2", "P3", "P4") == tuple(f + P)
    assert _read(s, "power") == (power,) and _read(s, "induced_power") == (pytest.approx(induced, rel=1e-12),)
    assert _read(s, "F", "tau_phi", "tau_theta", "tau_psi") == dynamics.mix(
        hover, hover, hover, hover, AF.l, AF.k, AF.b
    )
    assert _read(s, "w1_act", "w4_act") == (hover, hover)
    assert _read(s, "energy", "energy_induced", "saturation_count") == (0.0, 0.0, 0.0)
    names = [f"airframe_{n}" for n in plant_fmu.AIRFRAME_OUTPUTS]
    assert _read(s, *names) == tuple(getattr(AF, n) for n in plant_fmu.AIRFRAME_OUTPUTS)
    assert s.airframe_usable_energy == 2.2 * 11.1 * 3600 * 0.8
    assert _read(s, "wind_x", "wind_y", "wind_z") == (0.0, 0.0, 0.0)
    assert s._ideal is True and s._wind is None and s._health is None


def test_plant_ideal_steps_are_rk4_substeps_with_the_wrench_held():
    s = _plant(substeps=3, preset="os4", m=0.7)
    af = params.get_preset("os4").with_overrides(m=0.7)
    _set_w(s, W)
    s.do_step(0.0, 0.003)
    wrench = dynamics.mix(*W, af.l, af.k, af.b)
    state = [0.0] * 8 + [math.pi / 4] + [0.0] * 3
    for _ in range(3):
        state = dynamics.rk4_step(state, *wrench, af, 0.001)
    assert _read(s, *STATE_NAMES) == tuple(state)
    assert _read(s, *MEASURED_NAMES) == tuple(state)
    f, P, power, induced = _rotor_outputs(W, af)
    assert _read(s, "F", "tau_phi", "tau_theta", "tau_psi") == wrench
    assert _read(s, "f1", "f2", "f3", "f4", "P1", "P2", "P3", "P4") == tuple(f + P)
    assert s.energy == power * 0.003
    assert s.energy_induced == pytest.approx(induced * 0.003, rel=1e-12)
    assert _read(s, "w1_act", "w2_act", "w3_act", "w4_act") == W
    assert s.airframe_m == 0.7 and s.airframe_k == af.k
    s.do_step(0.003, 0.003)
    assert s.energy == power * 0.003 + power * 0.003


def test_plant_rigid_body_with_drag_wind_and_motor_lag_is_the_extended_model():
    s = _plant(body="rigid", drag=0.3, wind_speed=2.0, wind_direction=0.5, motor_tau=0.02, substeps=2)
    assert s._ideal is False and s._state[12:] == [AF.hover_speed] * 4
    _set_w(s, W)
    s.do_step(0.0, 0.004)
    wind = (2.0 * math.cos(0.5), 2.0 * math.sin(0.5), 0.0)
    assert _read(s, "wind_x", "wind_y", "wind_z") == wind
    state = [0.0] * 8 + [math.pi / 4] + [0.0] * 3 + [AF.hover_speed] * 4
    options = dict(rigid=True, drag=0.3, wind=wind, motor_tau=0.02, health=None)
    for _ in range(2):
        state = dynamics.rk4_step_extended(state, list(W), AF, 0.002, **options)
    assert _read(s, *STATE_NAMES) == tuple(state[:12])
    assert _read(s, "w1_act", "w2_act", "w3_act", "w4_act") == tuple(state[12:])
    p0 = _rotor_outputs([AF.hover_speed] * 4)[2]
    p1 = _rotor_outputs(state[12:])[2]
    assert s.energy == pytest.approx(0.5 * (p0 + p1) * 0.004, rel=1e-14)  # trapezoid while the speeds move


def test_plant_extended_without_lag_applies_the_commands_at_once():
    s = _plant(drag=0.4)
    assert s._ideal is False
    _set_w(s, W)
    s.do_step(0.0, 0.002)
    state = dynamics.rk4_step_extended(
        [0.0] * 8 + [math.pi / 4] + [0.0] * 3,
        list(W),
        AF,
        0.002,
        rigid=False,
        drag=0.4,
        wind=(0.0, 0.0, 0.0),
        motor_tau=0.0,
        health=None,
    )
    assert _read(s, *STATE_NAMES) == tuple(state)
    assert _read(s, "w1_act", "w3_act") == (W[0], W[2])
    assert s.energy == _rotor_outputs(W)[2] * 0.002


def test_plant_rotor_faults_scale_thrust_and_torque_and_payload_adds_mass():
    s = _plant(rotor_health_2=0.5, payload_mass=0.1)
    health = (1.0, 0.5, 1.0, 1.0)
    assert s._health == health and s._body.m == AF.m + 0.1 and s._ideal is False
    _set_w(s, W)
    s.do_step(0.0, 0.002)
    f, P, power, _ = _rotor_outputs(W, health=health)
    assert _read(s, "f1", "f2", "P2") == (f[0], f[1], P[1])
    assert _read(s, "F", "tau_phi", "tau_theta", "tau_psi") == dynamics.mix_health(*W, AF.l, AF.k, AF.b, health)
    body = AF.with_overrides(m=AF.m + 0.1)
    state = dynamics.rk4_step_extended(
        [0.0] * 8 + [math.pi / 4] + [0.0] * 3,
        list(W),
        body,
        0.002,
        rigid=False,
        drag=0.0,
        wind=(0.0, 0.0, 0.0),
        motor_tau=0.0,
        health=health,
    )
    assert _read(s, *STATE_NAMES) == tuple(state)
    assert s.airframe_m == AF.m  # the controllers' model stays the airframe's
    # a fault set during the run (tunable): taken up at the next step, no new prepare
    s.set_real([_vr(s, "rotor_health_2"), _vr(s, "payload_mass")], [1.0, 0.0])
    assert s._prepared is True
    s.do_step(0.002, 0.002)
    assert s._health is None and s._body is s._airframe and s._ideal is True


@pytest.mark.parametrize("i", [1, 2, 3, 4])
def test_plant_each_rotor_health_is_its_own(i):
    s = _plant(**{f"rotor_health_{i}": 0.25})
    expected = [1.0] * 4
    expected[i - 1] = 0.25
    assert s._health == tuple(expected)


def test_plant_rotor_limits_clamp_count_and_log_twenty_times():
    s = _plant(rotor_limits=True, w_min=100.0)
    w_max = AF.w_max
    _set_w(s, (50.0, 900.0, 500.0, 100.0))
    s.do_step(0.0, 0.001)
    assert _read(s, "w1_act", "w2_act", "w3_act", "w4_act") == (100.0, w_max, 500.0, 100.0)
    assert s.saturation_count == 2.0
    msgs = _messages(s)
    assert msgs == [
        (
            Fmi2Status.warning,
            f"rotor limits: commands [50.0, 900.0, 500.0, 100.0] rad/s clamped to [100, {w_max:.1f}] at t = 0.0000 s",
        )
    ]
    for k in range(1, 22):
        s.do_step(k * 0.001, 0.001)
    assert s.saturation_count == 44.0 and len(_messages(s)) == 20
    assert _messages(s)[18][1].endswith(" s")
    assert _messages(s)[19][1].endswith("at t = 0.0190 s (further saturation not logged)")
    _set_w(s, (300.0, 300.0, 300.0, 300.0))
    s.do_step(0.022, 0.001)
    assert s.saturation_count == 44.0


def test_plant_without_limits_passes_any_command():
    s = _plant(w_min=100.0)
    _set_w(s, (50.0, 900.0, 500.0, 100.0))
    s.do_step(0.0, 0.001)
    assert _read(s, "w1_act", "w2_act") == (50.0, 900.0) and s.saturation_count == 0.0


def test_plant_gusts_and_noise_are_seeded_and_frozen_sensors_hold():
    s = _plant(gust_intensity=0.5, gust_length=4.0, noise_position=0.01, noise_rate=0.02, seed=7)
    a = _plant(gust_intensity=0.5, gust_length=4.0, noise_position=0.01, noise_rate=0.02, seed=7)
    b = _plant(gust_intensity=0.5, gust_length=4.0, noise_position=0.01, noise_rate=0.02, seed=8)
    for p in (s, a, b):
        p.do_step(0.0, 0.01)
    assert _read(s, "wind_x", *MEASURED_NAMES) == _read(a, "wind_x", *MEASURED_NAMES)
    assert _read(s, "wind_x") != _read(b, "wind_x")
    # the same streams by hand: one seed sequence spawns the wind's and the noise's generators
    wind_rng, noise_rng = (np.random.default_rng(q) for q in np.random.SeedSequence(7).spawn(2))
    wind = environment.Wind(0.0, 0.0, 0.5, 4.0, wind_rng)
    noise = environment.SensorNoise(0.01, 0.0, 0.0, 0.02, noise_rng)
    noise.measure([0.0] * 12)  # the initial publish draws once
    w = wind.step(0.01)
    assert _read(s, "wind_x", "wind_y", "wind_z") == w
    true = _read(s, *STATE_NAMES)
    assert _read(s, *MEASURED_NAMES) == tuple(noise.measure(list(true)))
    assert _read(s, "vx_m") == (true[3],) and _read(s, "x_m") != (true[0],)
    s.set_boolean([_vr(s, "sensor_freeze")], [True])
    held = _read(s, *MEASURED_NAMES)
    _set_w(s, W)
    s.do_step(0.01, 0.01)
    assert _read(s, *MEASURED_NAMES) == held and _read(s, *STATE_NAMES) != true


def test_plant_wind_changes_during_the_run_keep_the_gusts():
    s = _plant(wind_speed=1.0, gust_intensity=0.3, seed=3)
    wind = s._wind
    gust = list(wind.gust)
    s.set_real([_vr(s, "wind_speed"), _vr(s, "wind_direction")], [3.0, math.pi / 2])
    s.do_step(0.0, 0.01)
    assert s._wind is wind and wind.mean == (3.0 * math.cos(math.pi / 2), 3.0, 0.0)
    assert wind.gust != gust and s.wind_y == 3.0 + wind.gust[1]
    calm = _plant(wind_speed=1.0)
    calm.set_real([_vr(calm, "wind_speed")], [0.0])
    calm.do_step(0.0, 0.01)
    assert calm._wind is None and calm._ideal is True
    calm.set_real([_vr(calm, "wind_speed")], [2.0])
    calm.do_step(0.01, 0.01)
    assert calm._wind.mean == (2.0, 0.0, 0.0) and calm._ideal is False


def test_plant_names_every_bad_parameter():
    text = _problems(
        plant_fmu.QuadcopterPlant,
        m=-1.0,
        g=0.0,
        x0=math.nan,
        substeps=0,
        body="soft",
        drag=-0.1,
        gust_length=0.0,
        wind_direction=math.inf,
        seed=-1,
        rotor_health_3=1.5,
        payload_mass=-0.2,
    )
    assert text == "bad: " + "; ".join(
        [
            "m = -1.0 kg must be finite and > 0 (or 0 for the preset's value)",
            "g = 0.0 m/s2 must be finite and > 0",
            "x0 = nan must be finite",
            "substeps = 0 must be an integer >= 1",
            "body = 'soft' must be one of paper, rigid",
            "drag = -0.1 N.s/m must be finite and >= 0",
            "wind_direction = inf rad must be finite",
            "gust_length = 0.0 m must be finite and > 0",
            "seed = -1 must be >= 0",
            "rotor_health_3 = 1.5 must be in [0, 1]",
            "payload_mass = -0.2 kg must be finite and >= 0",
        ]
    )
    assert (
        _problems(plant_fmu.QuadcopterPlant, preset="x500")
        == "bad: preset = 'x500' must be one of crazyflie, f450, os4"
    )
    assert _problems(plant_fmu.QuadcopterPlant, efficiency=2.0) == "bad: efficiency = 2.0 must be in (0, 1]"
    assert _problems(plant_fmu.QuadcopterPlant, rotor_limits=True, w_min=900.0) == (
        f"bad: w_min = 900.0 rad/s must be below w_max = {AF.w_max!r} rad/s"
    )
    assert _problems(plant_fmu.QuadcopterPlant, g=-9.81) == "bad: g = -9.81 m/s2 must be finite and > 0"
    _plant(rotor_limits=False, w_min=900.0)  # w_min matters only with the limits
    _plant(wind_direction=-1.0, gust_length=1e-9, rotor_health_1=0.0, rotor_health_4=1.0)


def test_plant_refuses_a_bad_fault_or_wind_set_during_the_run():
    s = _plant()
    s.set_real([_vr(s, "wind_speed"), _vr(s, "rotor_health_1")], [-1.0, 2.0])
    with pytest.raises(ParameterError) as err:
        s.do_step(0.0, 0.01)
    assert str(err.value) == (
        "quadcopterplant: rotor_health_1 = 2.0 must be in [0, 1]; wind_speed = -1.0 m/s must be finite and >= 0"
    )
    s = _plant()
    s.set_real([_vr(s, "wind_direction")], [math.nan])
    with pytest.raises(ParameterError, match=r"^quadcopterplant: wind_direction = nan rad must be finite$"):
        s.do_step(0.0, 0.01)


def test_plant_declarations():
    s = plant_fmu.QuadcopterPlant(instance_name="p")
    d = {x.name: x for x in s.decls}
    assert d["m"].min == 0.0 and d["m"].unit == "kg" and s.m == 0.0
    assert d["m"].description == "vehicle mass; 0 takes the preset's value, otherwise > 0"
    assert d["substeps"].min == 1 and s.substeps == 1 and s.g == 9.81 and d["g"].min == 0.0
    assert d["wind_speed"].variability == "tunable" and d["drag"].variability == "fixed"
    assert d["wind_direction"].min is None and d["rotor_limits"].min is None and d["seed"].min == 0
    assert d["rotor_health_2"].min == 0.0 and d["rotor_health_2"].max == 1.0
    assert d["payload_mass"].min == 0.0 and d["payload_mass"].max is None
    assert d["sensor_freeze"].variability == "tunable" and d["sensor_freeze"].min is None
    assert d["psi0"].unit == "rad" and s.psi0 == math.pi / 4 and d["vx0"].unit == "m/s"
    assert d["psi0"].description == "initial yaw angle (2)"
    assert d["x"].depends_on == () and d["airframe_usable_energy"].unit == "J"
    assert d["airframe_m"].description == "vehicle mass in use" and d["airframe_m"].variability == "discrete"
    assert d["w3"].description == "rotor 3 speed, held over the step (start: hover of the f450 preset)"
    assert d["x_m"].description == "measured position, earth x (with sensor noise; what controllers see)"
    assert d["gust_length"].unit == "m" and s.gust_length == 8.0
    assert d["preset"].allowed == tuple(params.PRESETS)


# -- the slaves' interface, as reviewed --------------------------------------------------------------

INTERFACE = Path(__file__).with_name("slave_interface.json")
SLAVES = (trajectory_fmu.Trajectory, posture_fmu.PostureController, attitude_fmu.AttitudeController)
SLAVES += (plant_fmu.QuadcopterPlant,)


def _interface(cls) -> list[list]:
    s = cls(instance_name="i")
    out = []
    for d, var in zip(s.decls, s.vars.values()):
        start = getattr(s, d.name)
        out.append(
            [d.name, d.type.__name__, d.causality, d.variability, d.unit, d.description, start]
            + [list(x) if x is not None else None for x in (d.depends_on, d.initial_depends_on, d.allowed)]
            + [d.min, d.max, var.name]
        )
    return out


def write_interface() -> None:
    """After a deliberate change of a slave's variables: rewrite the file, then review its diff."""
    blocks = []
    for cls in SLAVES:
        rows = ",\n".join("  " + json.dumps(row) for row in _interface(cls))
        blocks.append(f"{json.dumps(cls.__name__)}: [\n{rows}\n ]")
    INTERFACE.write_text("{\n " + ",\n ".join(blocks) + "\n}\n")


@pytest.mark.parametrize("cls", SLAVES, ids=lambda c: c.__name__)
def test_slave_interface_is_the_reviewed_one(cls):
    """Names, types, causalities, units, descriptions, start values, dependencies and bounds of every
    variable: what scenarios, system files, logs and the README refer to (tests/slave_interface.json)."""
    expected = json.loads(INTERFACE.read_text())[cls.__name__]
    got = json.loads(json.dumps(_interface(cls)))
    assert [row[0] for row in got] == [row[0] for row in expected]
    for row, want in zip(got, expected):
        assert row == want, row[0]
    assert cls.author == "quadcopter-cosim"
    descriptions = {
        "Trajectory": "Reference trajectory (the paper's Section 4 and more) with analytic derivatives to order 4",
        "PostureController": "Posture (outer-loop) controller of the paper, Section 3.1, with LQR gains",
        "AttitudeController": "Attitude (inner-loop) controller of the paper, Section 3.2, with rotor speed output (32)",
        "QuadcopterPlant": "Quadcopter plant of the paper, equations (2), (4)-(6), (10)-(11), fixed-step RK4",
    }
    assert cls.description == descriptions[cls.__name__]
    assert cls.default_experiment.stop_time == 60.0 and cls.default_experiment.start_time == 0.0
    steps = {"Trajectory": 0.01, "PostureController": 0.01, "AttitudeController": 0.002, "QuadcopterPlant": 0.001}
    assert cls.default_experiment.step_size == steps[cls.__name__]


def test_integer_and_boolean_values_are_cast_on_the_way_out():
    p = _initialized()
    p.k, p.on = 3.0, 1  # a slave may compute them as float and int
    out = p.get_integer([VR["k"]]), p.get_boolean([VR["on"]])
    assert out == ([3], [True]) and type(out[0][0]) is int and type(out[1][0]) is bool


def test_model_description_keeps_descriptions_and_sorts_dependencies_numerically():
    class Wide(QuadSlave):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            for i in range(11):
                self.declare(f"p{i}", 1.0, "parameter", description=f"parameter {i}")
            self.declare("y", 0.0, "output", description="the output", depends_on=[])

    root = Wide(instance_name="w").to_xml()
    nodes = root.find("ModelVariables").findall("ScalarVariable")
    assert [n.get("description") for n in nodes] == [f"parameter {i}" for i in range(11)] + ["the output"]
    (unknown,) = root.find("ModelStructure").find("InitialUnknowns")
    assert unknown.get("dependencies") == "1 2 3 4 5 6 7 8 9 10 11"


def test_plant_edges_of_its_options():
    # w_min must be strictly below w_max
    assert _problems(plant_fmu.QuadcopterPlant, rotor_limits=True, w_min=AF.w_max).startswith("bad: w_min = ")
    # sensor noise alone (no gusts) still gets its seeded generator
    s = _plant(noise_angle=0.01, seed=5)
    _, noise_rng = (np.random.default_rng(q) for q in np.random.SeedSequence(5).spawn(2))
    noise = environment.SensorNoise(0.0, 0.0, 0.01, 0.0, noise_rng)
    first = noise.measure([0.0] * 8 + [math.pi / 4] + [0.0] * 3)
    assert _read(s, *MEASURED_NAMES) == tuple(first) and s.phi_m != 0.0
    # a light wind (below 1 m/s) is a wind
    s = _plant(wind_speed=0.5)
    assert s.do_step(0.0, 0.01) is True
    assert _read(s, "wind_x", "wind_y") == (0.5, 0.0) and s._ideal is False


def test_plant_wind_direction_changes_during_the_run_with_gusts():
    s = _plant(wind_speed=1.0, gust_intensity=0.3, seed=3)
    s.set_real([_vr(s, "wind_speed"), _vr(s, "wind_direction")], [2.0, 0.5])
    s.do_step(0.0, 0.01)
    assert s._wind.mean == (2.0 * math.cos(0.5), 2.0 * math.sin(0.5), 0.0)


@pytest.mark.parametrize("i", [1, 2, 3, 4])
def test_plant_each_damaged_rotor_gives_its_fraction(i):
    health = [1.0] * 4
    health[i - 1] = 0.25
    s = _plant(**{f"rotor_health_{i}": 0.25})
    _set_w(s, W)
    assert s.do_step(0.0, 0.001) is True
    f, P, power, _ = _rotor_outputs(W, health=health)
    assert _read(s, "f1", "f2", "f3", "f4", "P1", "P2", "P3", "P4") == tuple(f + P)
    assert s.energy == power * 0.001


def test_plant_energies_add_up_over_steps_on_both_paths():
    for values in ({}, {"drag": 0.2}):
        s = _plant(**values)
        _set_w(s, W)
        for k in range(3):
            assert s.do_step(k * 0.002, 0.002) is True
        _, _, power, induced = _rotor_outputs(W)
        assert s.energy == pytest.approx(3 * power * 0.002, rel=1e-12)
        assert s.energy_induced == pytest.approx(3 * induced * 0.002, rel=1e-12)
