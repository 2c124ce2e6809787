"""The four FMUs through FMI, with fmpy: validation, gains, hover, instances, bad parameters.

fmpy is used directly here (FMU2Slave), not through the project's adapter, so that these tests
see what any fmpy user sees. Libraries are not unloaded (see cosim.core.fmi: unloading a pythonfmu
binary breaks later pythonfmu FMUs in the same process).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
import zipfile

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from build_fmu.builder import SLAVES
from cosim.util import scratch

EXACT = {
    "k1": 0.70710678,
    "k2": 1.38355107,
    "t_ss": 7.22777801,
    "zeta": 0.82266439,
    "k2_att": 6.91775535,
    "k1_att": 1.85980582,
}
PRINTED = {"k1": 0.7071, "k2": 1.3836, "t_ss": 7.2278, "zeta": 0.8227, "k2_att": 6.9177, "k1_att": 1.8597}

_extracted = {}
_keep = []


class Fmu:
    """A minimal fmpy host for one instance (instantiate ... terminate, freeInstance)."""

    def __init__(self, path, name="i", log=None):
        key = str(path)
        if key not in _extracted:
            # into the process's scratch folder (removed at exit), not a folder of its own in $TMPDIR
            _extracted[key] = (read_model_description(key), extract(key, unzipdir=str(scratch.subdir("fmu-"))))
        self.md, unzip = _extracted[key]
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.log = log if log is not None else []
        from fmpy import calloc, free
        from fmpy.fmi2 import (
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        def logger(env, inst, status, cat, msg):
            self.log.append((status, msg.decode()))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._cb = cb
        self.s = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=unzip,
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.s.instantiate(callbacks=cb, loggingOn=False)  # warnings and errors arrive all the same
        _keep.append(self)

    def set(self, **values):
        for n, v in values.items():
            var = self.vars[n]
            if var.type == "String":
                self.s.setString([var.valueReference], [v])
            elif var.type == "Integer":
                self.s.setInteger([var.valueReference], [v])
            elif var.type == "Boolean":
                self.s.setBoolean([var.valueReference], [v])
            else:
                self.s.setReal([var.valueReference], [v])

    def get(self, *names):
        return [self.s.getReal([self.vars[n].valueReference])[0] for n in names]

    def init(self, **values):
        self.s.setupExperiment(startTime=0.0)
        self.set(**values)
        self.s.enterInitializationMode()
        self.s.exitInitializationMode()

    def close(self):
        self.s.terminate()
        self.s.fmi2FreeInstance(self.s.component)


def fmu(fmu_dir, model):
    return fmu_dir / f"{model}.fmu"


@pytest.mark.parametrize("model", sorted(SLAVES))
def test_fmpy_validate_reports_no_problems(fmu_dir, model):
    assert validate_fmu(str(fmu(fmu_dir, model))) == []


@pytest.mark.parametrize("model", sorted(SLAVES))
def test_model_description_is_complete(fmu_dir, model):
    with zipfile.ZipFile(fmu(fmu_dir, model)) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    assert root.find("CoSimulation").get("needsExecutionTool") == "false"
    exp = root.find("DefaultExperiment")
    assert exp is not None and float(exp.get("stopTime")) > 0 and float(exp.get("stepSize")) > 0
    variables = root.find("ModelVariables")
    for sv in variables:
        assert sv.get("description"), sv.get("name")
    md = read_model_description(str(fmu(fmu_dir, model)))
    for u in md.outputs:
        assert u.dependencies is not None, u.variable.name  # declared, possibly empty
    assert len(md.initialUnknowns) > 0


def test_plant_outputs_and_units(fmu_dir):
    md = read_model_description(str(fmu(fmu_dir, "QuadcopterPlant")))
    v = {x.name: x for x in md.modelVariables}
    for n, unit in (("x", "m"), ("y", "m"), ("z", "m"), ("phi", "rad"), ("theta", "rad"), ("psi", "rad")):
        assert v[n].causality == "output" and v[n].unit == unit
    for i in range(1, 5):
        assert v[f"w{i}"].causality == "input" and v[f"w{i}"].unit == "rad/s"
    # state outputs have no direct feedthrough: the plant breaks the loop
    for u in md.outputs:
        assert u.dependencies == []


def test_controller_outputs_declare_their_feedthrough(fmu_dir):
    md = read_model_description(str(fmu(fmu_dir, "AttitudeController")))
    deps = {u.variable.name: {d.name for d in u.dependencies} for u in md.outputs}
    assert {"phi", "phi_dot", "phi_d", "F"} <= deps["w1"]
    assert deps["k1_phi"] == {"t_ss_outer"}


def test_gain_table_through_the_fmus(fmu_dir):
    post = Fmu(fmu(fmu_dir, "PostureController"), "posture")
    post.init()  # the defaults are the paper's design
    att = Fmu(fmu(fmu_dir, "AttitudeController"), "attitude")
    att.s.setupExperiment(startTime=0.0)
    att.s.enterInitializationMode()
    (t_ss_min,) = post.get("t_ss_min")
    att.set(t_ss_outer=t_ss_min)
    att.s.exitInitializationMode()
    for a in "xyz":
        k1, k2, t_ss, zeta = post.get(f"k1_{a}", f"k2_{a}", f"t_ss_{a}", f"zeta_{a}")
        for key, value in (("k1", k1), ("k2", k2), ("t_ss", t_ss), ("zeta", zeta)):
            assert abs(value - EXACT[key]) < 1e-6 and abs(value - PRINTED[key]) < 2e-4, (a, key)
    assert t_ss_min == pytest.approx(EXACT["t_ss"], abs=1e-6)
    for a in ("phi", "theta", "psi"):
        k1, k2 = att.get(f"k1_{a}", f"k2_{a}")
        assert abs(k2 - EXACT["k2_att"]) < 1e-6 and abs(k2 - PRINTED["k2_att"]) < 2e-4
        assert abs(k1 - EXACT["k1_att"]) < 1e-6 and abs(k1 - PRINTED["k1_att"]) < 2e-4
    post.close()
    att.close()


def test_changing_mu_alone_moves_the_attitude_gains(fmu_dir):
    """Rule (30) follows posture.mu_* through the t_ss_min -> t_ss_outer connection."""
    post = Fmu(fmu(fmu_dir, "PostureController"), "posture")
    post.init(mu_x=5.0, mu_y=5.0, mu_z=10.0)
    (t_ss_min,) = post.get("t_ss_min")
    k2 = math.sqrt((1 + 2 * math.sqrt(5.0)) / 5.0)
    assert t_ss_min == pytest.approx(10 / k2, rel=1e-9)
    att = Fmu(fmu(fmu_dir, "AttitudeController"), "attitude")
    att.init(t_ss_outer=t_ss_min)
    (k2_phi,) = att.get("k2_phi")
    assert k2_phi == pytest.approx(10 / (0.2 * t_ss_min), rel=1e-12)
    post.close()
    att.close()


def test_plant_at_hover_stays_at_rest(fmu_dir):
    plant = Fmu(fmu(fmu_dir, "QuadcopterPlant"), "plant")
    plant.init(psi0=0.3)
    m, g, k = plant.get("airframe_m", "airframe_g", "airframe_k")
    w = math.sqrt(m * g / (4 * k))
    plant.set(w1=w, w2=w, w3=w, w4=w)
    h = 0.001
    worst = 0.0
    for n in range(10_000):
        plant.s.doStep(n * h, h)
        x, y, z = plant.get("x", "y", "z")
        worst = max(worst, abs(x), abs(y), abs(z))
    phi, theta, psi = plant.get("phi", "theta", "psi")
    assert worst < 1e-9
    assert (phi, theta) == (0.0, 0.0) and psi == 0.3
    energy, power = plant.get("energy", "power")
    b = plant.get("airframe_b")[0]
    assert power == pytest.approx(4 * b * w**3, rel=1e-12)
    assert energy == pytest.approx(4 * b * w**3 * 10.0, rel=1e-9)
    plant.close()


@pytest.mark.parametrize("model", sorted(SLAVES))
def test_each_fmu_instantiates_twice_in_one_process(fmu_dir, model):
    a, b = Fmu(fmu(fmu_dir, model), "a"), Fmu(fmu(fmu_dir, model), "b")
    a.init()
    b.init()
    out = [v.name for v in a.md.modelVariables if v.causality == "output" and v.type == "Real"][0]
    for n in range(3):
        a.s.doStep(n * 0.01, 0.01)
    assert a.get(out) is not None and b.get(out) is not None
    a.close()
    b.close()


def test_all_four_side_by_side(fmu_dir):
    fmus = {m: Fmu(fmu(fmu_dir, m), m) for m in SLAVES}
    for f in fmus.values():
        f.init()
    traj = fmus["Trajectory"]
    traj.s.doStep(0.0, 0.01)
    (x_d,) = traj.get("x_d")
    assert x_d == pytest.approx(-2 + 2 * math.cos(2 * math.pi * 0.01 / 20), abs=1e-14)
    (F,) = fmus["PostureController"].get("F")
    assert F == pytest.approx(0.468 * 9.81, rel=1e-12)  # at rest on the reference: weight
    for f in fmus.values():
        f.close()


@pytest.mark.parametrize(
    "model, values, words",
    [
        ("PostureController", {"mu_x": -1.0}, ["mu_x", "-1.0", "> 0"]),
        ("PostureController", {"mu_z": 0.0, "feedforward": "full"}, ["mu_z", "feedforward", "'full'", "state"]),
        ("AttitudeController", {"rho": 1.5}, ["rho", "1.5", "(0, 1)"]),
        ("AttitudeController", {"gain_rule": "zeta", "zeta": -2.0}, ["zeta", "-2.0", "> 0"]),
        ("QuadcopterPlant", {"preset": "f451"}, ["preset", "f451", "f450"]),
        ("QuadcopterPlant", {"m": -0.5}, ["m = -0.5", "kg", "> 0"]),
        ("QuadcopterPlant", {"k": math.nan}, ["k = nan"]),
        ("Trajectory", {"period": 0.0}, ["period", "0.0", "> 0"]),
    ],
)
def test_bad_parameter_is_rejected_at_initialization(fmu_dir, model, values, words):
    log = []
    f = Fmu(fmu(fmu_dir, model), "bad", log=log)
    f.s.setupExperiment(startTime=0.0)
    f.set(**values)
    f.s.enterInitializationMode()
    with pytest.raises(FMICallException) as info:
        f.s.exitInitializationMode()
    # the project's FMI library: fmi2Error, the slave's own message with status Error
    assert info.value.status == 3
    errors = " | ".join(msg for status, msg in log if status == 3)
    for w in words:
        assert w in errors, (w, log)
    f.s.terminate()  # the error state allows terminate and free
    f.s.freeInstance()
