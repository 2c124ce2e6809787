"""The project's FMI 2.0 library (build_fmu/bridge): statuses, state machine, every type, logging,
unload and exit, threads, and hosts nobody here wrote the calls for (fmpy alone, a C host that
behaves like fmusim).

Two FMUs serve: ``BridgePlain`` (tests/tiny_fmus/tbridge_plain.py), a plain pythonfmu slave on
the library's generic path, and the project's QuadcopterPlant and PostureController on its
buffer path. Raw FMI calls go through fmpy's ctypes functions, so every status is seen as the
host sees it.
"""

from __future__ import annotations

import ctypes
import gc
import json
import math
import os
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

from build_fmu import BuildError, bridge, build_slave
from build_fmu.builder import SLAVES, choose_bridge
from cosim.util import scratch

from .helpers import require, require_compiler

HERE = Path(__file__).resolve().parent
TINY = HERE / "tiny_fmus"
C_CYCLE = HERE / "c_host" / "fmi2_cycle.c"

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
LAST_SUCCESSFUL_TIME, TERMINATED = 2, 3


@pytest.fixture(scope="module")
def plain_fmu(tmp_path_factory):
    require_compiler()
    return build_slave(TINY / "tbridge_plain.py", tmp_path_factory.mktemp("bridge"), bridge_kind="native")


class Raw:
    """One FMU instance driven through fmpy's raw ctypes functions: every call returns its status."""

    def __init__(self, fmu: Path, name="raw", logging_on=False):
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

        self.md = read_model_description(str(fmu))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages: list[tuple[int, str, str]] = []
        self.slave = FMU2Slave(
            guid=self.md.guid,
            unzipDirectory=extract(str(fmu), unzipdir=str(scratch.subdir("raw-"))),  # removed at exit
            modelIdentifier=self.md.coSimulation.modelIdentifier,
            instanceName=name,
        )
        self.f = self.slave._functions

        def on_log(env, instance, status, category, message):
            self.messages.append((status, (category or b"").decode(), (message or b"").decode()))

        self._logger = fmi2CallbackLoggerTYPE(on_log)
        self._cb = fmi2CallbackFunctions()
        self._cb.logger = self._logger
        self.c = self.f["fmi2Instantiate"](
            name.encode(),
            1,
            self.md.guid.encode(),
            (Path(self.slave.unzipDirectory) / "resources").as_uri().encode(),
            ctypes.byref(self._cb),
            0,
            1 if logging_on else 0,
        )
        assert self.c, self.messages

    def __call__(self, name, *args):
        return self.f[f"fmi2{name}"](self.c, *args)

    def init(self, start=0.0, **values):
        assert self("SetupExperiment", 0, 0.0, start, 0, 0.0) == OK
        self.set(**values)
        assert self("EnterInitializationMode") == OK
        return self("ExitInitializationMode")

    def _vrs(self, names):
        return (ctypes.c_uint * len(names))(*[self.vr[n] for n in names])

    def set(self, **values) -> int:
        status = OK
        for name, v in values.items():
            vrs = self._vrs([name])
            if isinstance(v, bool):
                status = max(status, self("SetBoolean", vrs, 1, (ctypes.c_int * 1)(v)))
            elif isinstance(v, int):
                status = max(status, self("SetInteger", vrs, 1, (ctypes.c_int * 1)(v)))
            elif isinstance(v, float):
                status = max(status, self("SetReal", vrs, 1, (ctypes.c_double * 1)(v)))
            else:
                status = max(status, self("SetString", vrs, 1, (ctypes.c_char_p * 1)(v.encode())))
        return status

    def get(self, kind, *names):
        """(status, values) of one get call of type kind (Real, Integer, Boolean, String)."""
        ctype = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "Boolean": ctypes.c_int, "String": ctypes.c_char_p}
        out = (ctype[kind] * len(names))()
        status = self(f"Get{kind}", self._vrs(names), len(names), out)
        values = [v.decode() if isinstance(v, bytes) else v for v in out]
        return status, values

    def step(self, t, h):
        return self("DoStep", ctypes.c_double(t), ctypes.c_double(h), 1)

    def status(self, kind, which):
        if kind == "Real":
            v = ctypes.c_double()
        else:
            v = ctypes.c_int()
        s = self(f"Get{kind}Status", which, ctypes.byref(v))
        return s, v.value

    def free(self):
        self.f["fmi2FreeInstance"](self.c)
        self.c = None

    def texts(self, min_status=0):
        return [m for s, _, m in self.messages if s >= min_status]


# -- every type and the state machine ------------------------------------------------------------


def test_every_type_goes_both_ways_on_the_generic_path(plain_fmu):
    fmu = Raw(plain_fmu)
    assert fmu.init(gain=3.0, offset=5, suffix="?", x=1.5, n=7, b=True, s="abc") == OK
    assert fmu.get("Real", "y") == (OK, [4.5])
    assert fmu.get("Integer", "n_out") == (OK, [12])
    assert fmu.get("Boolean", "b_out") == (OK, [0])
    assert fmu.get("String", "s_out", "suffix") == (OK, ["abc?", "?"])
    assert fmu.set(x=-2.0, n=-3, b=False, s="") == OK
    assert fmu.step(0.0, 0.25) == OK
    assert fmu.get("Real", "y", "t_out") == (OK, [-6.0, 0.25])
    assert fmu.get("Integer", "n_out", "count") == (OK, [2, 1])
    assert fmu.get("Boolean", "b_out") == (OK, [1])
    assert fmu.get("String", "s_out") == (OK, ["?"])
    assert fmu("Terminate") == OK
    fmu.free()


def test_every_type_on_the_buffer_path(fmu_dir):
    """The plant (Real, Integer, Boolean and String parameters; Real inputs read without Python)."""
    fmu = Raw(fmu_dir / "QuadcopterPlant.fmu")
    assert fmu.init(substeps=2, rotor_limits=True, preset="os4", z0=1.25) == OK
    assert fmu.get("Integer", "substeps") == (OK, [2])
    assert fmu.get("Boolean", "rotor_limits") == (OK, [1])
    assert fmu.get("String", "preset") == (OK, ["os4"])
    status, (z, m) = fmu.get("Real", "z", "airframe_m")
    assert status == OK and z == 1.25 and m == pytest.approx(0.650)  # OS4's mass (quadmodel.params)
    status, (w1,) = fmu.get("Real", "w1")
    assert fmu.set(w1=w1 + 1.0) == OK and fmu.get("Real", "w1") == (OK, [w1 + 1.0])
    fmu("Terminate")
    fmu.free()


@pytest.fixture(scope="module")
def relay_fmu(tmp_path_factory):
    from .tiny import build_tiny

    require_compiler()
    extra = [HERE.parent / "fmu_src" / "quadfmu", TINY / "ttypes_xml.py"]
    return build_tiny(TINY / "ttypes_relay.py", tmp_path_factory.mktemp("relay"), extra, bridge_kind="native")


def test_the_librarys_copies_give_the_slave_typed_inputs_and_take_typed_outputs(relay_fmu):
    """The buffer path's pull and push are the library's own, in C (fmi2_io_plans): an Integer
    input arrives as an int, a Boolean as a bool (``not b_in``, ``i_in + 1``), and the outputs
    come back through the ints buffer; a state (i_sum) is published by the step."""
    fmu = Raw(relay_fmu)
    assert fmu.init(r_in=2.5, i_in=4, b_in=True) == OK
    assert fmu.get("Real", "r_out") == (OK, [3.5])
    assert fmu.get("Integer", "i_out", "mode_out") == (OK, [5, 1])
    assert fmu.get("Boolean", "b_out") == (OK, [0])
    assert fmu.step(0.0, 0.1) == OK and fmu.get("Integer", "i_sum") == (OK, [4])
    assert fmu.set(i_in=-7, b_in=False, mode_in=3) == OK
    assert fmu.get("Integer", "i_out", "mode_out") == (OK, [-6, 3]) and fmu.get("Boolean", "b_out") == (OK, [1])
    assert fmu.step(0.1, 0.1) == OK and fmu.get("Integer", "i_sum") == (OK, [-3])
    fmu("Terminate")
    fmu.free()


def test_an_integer_output_beyond_a_c_int_is_an_error_naming_it_not_a_wrapped_value(relay_fmu):
    fmu = Raw(relay_fmu)
    assert fmu.init(i_in=2**31 - 2) == OK
    assert fmu.get("Integer", "i_out") == (OK, [2**31 - 1])
    assert fmu.set(i_in=2**31 - 1) == OK
    status, _ = fmu.get("Integer", "i_out")
    assert status == ERROR
    assert any("i_out" in m and "C int" in m for m in fmu.texts(ERROR)), fmu.messages
    fmu.free()


def test_a_value_reference_of_another_type_is_an_error_with_a_message(fmu_dir):
    fmu = Raw(fmu_dir / "QuadcopterPlant.fmu")
    assert fmu.init() == OK
    status, _ = fmu.get("Real", "preset")
    assert status == ERROR
    assert any("is not a Real variable (it is: String)" in t for t in fmu.texts(ERROR)), fmu.messages
    assert fmu("Terminate") == OK  # the error state allows terminate and free
    fmu.free()


def test_calls_in_the_wrong_state_are_errors_and_reach_no_slave(plain_fmu):
    fmu = Raw(plain_fmu)
    assert fmu.step(0.0, 0.1) == ERROR
    assert fmu.get("Real", "y")[0] == ERROR
    assert fmu("ExitInitializationMode") == ERROR
    assert fmu("Terminate") == ERROR
    texts = fmu.texts(ERROR)
    assert texts[0] == "fmi2DoStep is not allowed in state 'instantiated'"
    assert "fmi2GetReal is not allowed in state 'instantiated'" in texts
    assert fmu.init() == OK  # nothing changed: the instance still initializes
    assert fmu("SetupExperiment", 0, 0.0, 0.0, 0, 0.0) == ERROR
    assert fmu.step(0.0, -1.0) == ERROR and "must be > 0" in fmu.texts(ERROR)[-1]
    assert fmu.step(0.0, 0.1) == OK
    assert fmu("Terminate") == OK and fmu.step(0.1, 0.1) == ERROR
    fmu.free()


def test_a_bad_parameter_is_an_error_naming_it_and_the_instance_can_be_freed(plain_fmu, fmu_dir):
    fmu = Raw(plain_fmu)
    assert fmu.init(gain=1000.0) == ERROR
    errors = fmu.texts(ERROR)
    assert errors == ["gain = 1000.0 must be in [-100, 100]"], fmu.messages  # the slave's own line, once
    assert fmu.get("Real", "gain") == (OK, [1000.0])  # getters work in the error state
    assert fmu.step(0.0, 0.1) == ERROR
    assert fmu("Terminate") == OK
    fmu.free()

    plant = Raw(fmu_dir / "QuadcopterPlant.fmu")
    assert plant.init(m=-1.0, g=0.0) == ERROR
    errors = " | ".join(plant.texts(ERROR))
    assert "m = -1.0 kg must be finite and > 0" in errors and "g = 0.0 m/s2 must be finite and > 0" in errors
    plant.free()


def test_reset_starts_over(plain_fmu):
    fmu = Raw(plain_fmu)
    assert fmu.init(gain=5.0, x=1.0) == OK
    for n in range(3):
        assert fmu.step(n * 0.1, 0.1) == OK
    assert fmu.get("Integer", "count") == (OK, [3])
    assert fmu("Reset") == OK
    assert fmu.get("Real", "y")[0] == ERROR  # instantiated again: no get before initialization
    assert fmu.init() == OK
    assert fmu.get("Integer", "count") == (OK, [0])
    assert fmu.get("Real", "gain", "y") == (OK, [2.0, 2.0])  # the start values, not the old ones
    # and from the error state
    assert fmu.set(fail_at=1) == OK and fmu.step(0.0, 0.1) == ERROR
    assert fmu("Reset") == OK and fmu.init() == OK and fmu.step(0.0, 0.1) == OK
    fmu.free()


def test_a_failed_step_is_an_error_and_a_rejected_one_a_discard(plain_fmu):
    fmu = Raw(plain_fmu)
    assert fmu.init(fail_at=2) == OK
    assert fmu.step(0.0, 0.5) == OK
    assert fmu.step(0.5, 0.5) == ERROR
    # the slave's own message of that call arrives, and so does its exception's text
    assert fmu.messages[-2:] == [
        (WARNING, "logStatusWarning", "step 2: failing now"),
        (ERROR, "logStatusError", "fmi2DoStep: RuntimeError: step 2 failed on request (fail_at)"),
    ]
    assert fmu.status("Real", LAST_SUCCESSFUL_TIME) == (OK, 0.5)
    assert fmu("Terminate") == OK
    fmu.free()

    for terminates in (False, True):
        fmu = Raw(plain_fmu)
        assert fmu.init(reject_at=3, reject_terminates=terminates) == OK
        assert [fmu.step(n * 0.25, 0.25) for n in range(3)] == [OK, OK, DISCARD]
        assert fmu.status("Real", LAST_SUCCESSFUL_TIME) == (OK, 0.5)
        assert fmu.status("Boolean", TERMINATED) == (OK, int(terminates))
        assert fmu.step(0.75, 0.25) == ERROR  # step failed: only terminate, reset, free, gets
        assert fmu("Terminate") == OK
        fmu.free()


def test_unsupported_functions_answer_cleanly(plain_fmu):
    fmu = Raw(plain_fmu)
    assert fmu.init() == OK
    state = ctypes.c_void_p()
    assert fmu("GetFMUstate", ctypes.byref(state)) == ERROR
    assert "fmi2GetFMUstate is not supported" in fmu.texts(ERROR)[-1]
    assert fmu("CancelStep") == ERROR
    assert fmu.status("", 0)[0] == DISCARD  # fmi2GetStatus: no asynchronous steps
    assert fmu.status("Integer", 0)[0] == DISCARD
    assert fmu.step(0.0, 0.1) == OK  # none of it changed the state
    fmu.free()


# -- logging ------------------------------------------------------------------------------------


def test_warnings_and_errors_always_reach_the_logger_debug_only_when_asked(plain_fmu):
    quiet = Raw(plain_fmu, logging_on=False)
    assert quiet.init(x=-1.0) == OK and quiet.step(0.0, 0.1) == OK
    assert quiet.messages == [(WARNING, "logStatusWarning", "x = -1.0 is negative")]
    quiet.free()

    loud = Raw(plain_fmu, logging_on=True)
    assert loud.init(x=-1.0) == OK and loud.step(0.0, 0.1) == OK
    assert (OK, "logAll", "step 1 to t = 0.1 s") in loud.messages
    assert (WARNING, "logStatusWarning", "x = -1.0 is negative") in loud.messages
    # fmi2SetDebugLogging with categories filters the OK messages, never the warnings
    cats = (ctypes.c_char_p * 1)(b"logStatusWarning")
    assert loud("SetDebugLogging", 1, 1, cats) == OK
    loud.messages.clear()
    assert loud.step(0.1, 0.1) == OK
    assert loud.messages == [(WARNING, "logStatusWarning", "x = -1.0 is negative")]
    assert loud("SetDebugLogging", 1, 0, None) == OK
    loud.messages.clear()
    loud.set(x=1.0)
    assert loud.step(0.2, 0.1) == OK and loud.messages == [(OK, "logAll", "step 3 to t = 0.3 s")]
    loud.free()


def test_percent_signs_reach_the_host_unchanged(plain_fmu):
    fmu = Raw(plain_fmu)
    assert fmu.init(suffix="%s%d%n") == OK
    assert fmu.set(gain=1e9) == OK  # tunable: checked at the next init, after a reset
    assert fmu("Reset") == OK
    assert fmu.init(gain=500.0, suffix="100%") == ERROR
    assert fmu.texts(ERROR) == ["gain = 500.0 must be in [-100, 100]"]
    fmu.free()


# -- many instances, unload, leaks --------------------------------------------------------------


@pytest.mark.slow
def test_a_plain_pythonfmu_slave_survives_many_instantiations_and_unloads(plain_fmu):
    """pythonfmu's binary took a reference it did not own at each instantiation (docs/pitfalls.md, pythonfmu 12):
    a plain slave without spare references died after a few. Here: 60 cycles, the library
    unloaded and loaded again every 20, and the interpreter's object count stays flat."""
    from fmpy import freeLibrary

    counts = []
    for n in range(60):
        fmu = Raw(plain_fmu, name=f"i{n}")
        assert fmu.init(gain=float(n % 7), x=2.0) == OK
        assert fmu.step(0.0, 0.1) == OK
        assert fmu.get("Real", "y") == (OK, [2.0 * (n % 7)])
        assert fmu("Terminate") == OK
        fmu.free()
        if n % 20 == 19:
            freeLibrary(fmu.slave.dll._handle)
        gc.collect()
        counts.append(len(gc.get_objects()))
    growth = (counts[-1] - counts[19]) / 40
    assert growth < 5, f"{growth:.1f} Python objects kept per instantiation"


def test_instances_are_freed_in_any_order_and_in_any_state(fmu_dir):
    """pythonfmu's binary crashed when an instance was freed before setup or after Fatal; here an
    instance freed right after fmi2Instantiate, one freed in the error state, and one freed
    while another of the same library keeps stepping."""
    fresh = Raw(fmu_dir / "QuadcopterPlant.fmu", name="fresh")
    fresh.free()
    broken = Raw(fmu_dir / "QuadcopterPlant.fmu", name="broken")
    assert broken.init(m=-1.0) == ERROR
    first = Raw(fmu_dir / "QuadcopterPlant.fmu", name="first")
    second = Raw(fmu_dir / "QuadcopterPlant.fmu", name="second")
    assert first.init(z0=1.0) == OK and second.init(z0=2.0) == OK
    broken.free()
    assert first.step(0.0, 0.001) == OK
    first.free()
    for n in range(10):
        assert second.step(n * 0.001, 0.001) == OK
    status, (z,) = second.get("Real", "z")
    assert status == OK and z == pytest.approx(2.0, abs=1e-9)  # the start inputs hover it at 2 m
    assert second("Terminate") == OK
    second.free()
    gc.collect()


# -- hosts that are not Python: the C host of tests/c_host ---------------------------------------


@pytest.fixture(scope="module")
def c_cycle(tmp_path_factory):
    cc = require_compiler()
    exe = tmp_path_factory.mktemp("c_cycle") / "fmi2_cycle"
    cmd = [cc, "-std=c11", "-D_GNU_SOURCE", "-O2", "-Wall", "-Wextra", "-Werror", "-o", str(exe), str(C_CYCLE)]
    proc = subprocess.run(cmd + ["-ldl", "-lpthread"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return exe


def _spec(fmu: Path, dest: Path, output: str, sets: dict | None = None) -> str:
    from fmpy import read_model_description

    with zipfile.ZipFile(fmu) as z:
        z.extractall(dest)
    md = read_model_description(str(fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    binary = dest / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    spec = f"{binary}|{(dest / 'resources').as_uri()}|{md.guid}|{vr[output]}"
    if sets:
        spec += "|" + ",".join(f"{vr[k]}={v!r}" for k, v in sets.items())
    return spec


PROJECT_OUTPUTS = {"Trajectory": "x_d", "PostureController": "F", "AttitudeController": "w1", "QuadcopterPlant": "z"}


@pytest.fixture(scope="module")
def project_specs(fmu_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("unpacked")
    return {m: _spec(fmu_dir / f"{m}.fmu", root / m, PROJECT_OUTPUTS[m]) for m in SLAVES}


def _cycle(exe, *specs, threads=False, stop=0.2, step=0.01):
    """Run the C host with nothing from this process's environment (env -i): no PYTHONHOME, no
    PYTHONPATH, no LD_PRELOAD; the FMUs' library finds the build's Python by itself."""
    args = [str(exe)] + (["--threads"] if threads else []) + [repr(stop), repr(step), *specs]
    return subprocess.run(args, capture_output=True, text=True, env={}, timeout=300)


def test_c_host_cycles_every_project_fmu_ten_times_and_exits_normally(c_cycle, project_specs):
    """fmusim's pattern (instantiate ... free, dlclose, next FMU, return from main), 10 processes of
    the four FMUs, and in one process each FMU loaded, run and unloaded 10 times: 0 failures."""
    specs = list(project_specs.values())
    for _ in range(9):
        proc = _cycle(c_cycle, *specs)
        assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:])
        assert proc.stdout.count(" done\n") == 4
    proc = _cycle(c_cycle, *(specs * 10), stop=0.05)
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:])
    assert proc.stdout.count(" done\n") == 40 and proc.stderr == ""
    lines = [line.split() for line in proc.stdout.splitlines() if not line.endswith("done")]
    thrust = [float(v) for name, _, v in lines if name == "fmu1"]
    assert thrust and all(math.isclose(f, 0.468 * 9.81, rel_tol=1e-12) for f in thrust)  # at rest: the weight


def test_c_host_steps_instances_in_threads_of_their_own(c_cycle, project_specs):
    specs = list(project_specs.values()) * 2
    for _ in range(3):
        proc = _cycle(c_cycle, *specs, threads=True)
        assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:])
        assert proc.stdout.count(" done\n") == 8
        for i in range(8):
            assert sum(1 for line in proc.stdout.splitlines() if line.startswith(f"fmu{i} ")) == 22  # 21 values + done


def test_c_host_gets_an_error_for_a_bad_parameter_and_still_frees(c_cycle, fmu_dir, tmp_path):
    spec = _spec(fmu_dir / "QuadcopterPlant.fmu", tmp_path / "plant", "z", {"m": -1.0})
    good = _spec(fmu_dir / "Trajectory.fmu", tmp_path / "trajectory", "x_d")
    proc = _cycle(c_cycle, spec, good)
    assert proc.returncode == 1  # some call failed; the process itself ended normally
    assert "fmu0 status fmi2ExitInitializationMode 3\nfmu0 done\n" in proc.stdout
    assert "fmu1 done" in proc.stdout  # and the next FMU ran
    assert "m = -1.0 kg must be finite and > 0" in proc.stderr
    assert "Fatal" not in proc.stderr and "py exception" not in proc.stderr


def test_c_host_cycles_the_container_ten_times(c_cycle, fmu_dir, tmp_path):
    require("fmu_manipulation_toolbox", "fmu-manipulation-toolbox is not installed: pip install -e '.[interop]'")
    from build_fmu import build
    from build_fmu.container import CONTAINER_FILE

    build(fmu_dir, container=True)
    container = fmu_dir / CONTAINER_FILE
    spec = _spec(container, tmp_path / "container", "plant.z")
    proc = _cycle(c_cycle, *([spec] * 10), stop=0.05, step=0.001)
    assert proc.returncode == 0, (proc.returncode, proc.stderr[-2000:])
    assert proc.stdout.count(" done\n") == 10


# -- choosing the library ----------------------------------------------------------------------


def test_the_fmus_carry_the_projects_library(fmu_dir):
    for model in SLAVES:
        assert bridge.fmu_uses_native(fmu_dir / f"{model}.fmu"), model
        with zipfile.ZipFile(fmu_dir / f"{model}.fmu") as z:
            assert "binaries/win64/" + model + ".dll" in z.namelist()  # pythonfmu's, for Windows


def test_without_a_compiler_native_fails_and_auto_falls_back(monkeypatch, caplog):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    assert bridge.unsupported_reason() == "no C compiler (set CC, or install cc/gcc)"
    with pytest.raises(BuildError, match="--bridge native: .* no C compiler"):
        choose_bridge("native")
    with caplog.at_level("WARNING"):
        assert choose_bridge("auto") == "pythonfmu"
    assert "keeping pythonfmu's FMI library" in caplog.text
    assert choose_bridge("pythonfmu") == "pythonfmu"
    with pytest.raises(BuildError, match="not one of auto, native, pythonfmu"):
        choose_bridge("mine")


def test_the_library_is_compiled_once_per_source_and_python(tmp_path, monkeypatch):
    monkeypatch.setenv("COSIM_CACHE_DIR", str(tmp_path))
    first = bridge.compile_library()
    mtime = first.stat().st_mtime_ns
    assert bridge.compile_library() == first and first.stat().st_mtime_ns == mtime
    assert first.name == f"cosim_fmi2-{bridge.library_hash()}.so"
    assert bridge.VERSION_SYMBOL.encode() in first.read_bytes()


def test_a_python_host_exits_normally_after_running_the_fmus(fmu_dir, tmp_path):
    """No os._exit, no abort: the interpreter's own exit, with finalizers, after fmpy and the master."""
    script = textwrap.dedent(
        f"""
        import json, sys
        from fmpy import simulate_fmu
        from cosim.core.fmi import FmuLibrary
        from cosim.run.runner import run_scenario
        from cosim.scenario.load import load_scenario, with_overrides
        r = simulate_fmu({str(fmu_dir / "PostureController.fmu")!r}, stop_time=0.05)
        s = run_scenario(with_overrides(load_scenario("paper"), stop_time=0.2), record=False,
                         fmu_dir={str(fmu_dir)!r}).summary
        print(json.dumps({{"hard": FmuLibrary.needs_hard_exit(), "err": s["metrics"]["final_position_error_m"]}}))
        """
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    assert out["hard"] is False and out["err"] >= 0.0
    assert "Fatal" not in proc.stderr


def test_cosim_build_says_which_library(tmp_path):
    exe = shutil.which("cosim", path=os.path.dirname(sys.executable))
    proc = subprocess.run([exe, "build", "--out", str(tmp_path)], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "Linux binaries: the project's FMI library" in proc.stdout
    assert json.loads((tmp_path / "build-stamp.json").read_text())["bridge"] == "native"
