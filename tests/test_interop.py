"""The FMUs and the system in other tools: fmpy alone, fmpy.ssp, libcosim, a C host, a container FMU.

Every run that loads an FMU in another tool happens in a subprocess of its own, as a user runs
that tool: libcosim loads the FMUs into its process, fmpy frees and unloads each library. The
helpers print their result and exit the way any Python program does (no ``os._exit``): with the
project's FMI library in the FMUs nothing may crash at unload or exit, and the exit status says
so. The project master runs in this process, as in the other tests.

Measured on the reference machine (2 cores), 60 s of the paper's scenario:

- libcosim from quadcopter.ssd vs the master in ``jacobi`` coupling at the system's rates:
  max |plant position difference| 1.9e-14 m (last-bit differences of the communication times:
  both count integer nanoseconds but convert them to seconds differently); vs the master's
  default ``gauss-seidel`` coupling 7.6 mm (one step of delay per connection in libcosim);
- the container FMU (all FMUs at the 1 ms base step, parallel mode) in fmpy vs the master in
  ``jacobi`` coupling with every step size 1 ms: 2.1e-15 m; vs the master at the system's rates
  9.3 mm (``jacobi``) and 1.7 mm (``gauss-seidel``).
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

from build_fmu import native, quadcopter
from build_fmu.builder import SLAVES
from build_fmu.validation import check_fmu

from .helpers import compile_c_host, unavailable

REPO = Path(__file__).resolve().parent.parent
TOLERANCE_M = 1e-3  # the bound: 1 mm over 60 s


def _run_helper(code: str, *args: str, timeout: float = 300) -> dict:
    """Run ``code`` in a fresh Python; return the JSON object it printed on its last line."""
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=REPO,
    )
    assert proc.returncode == 0, f"helper failed (exit {proc.returncode}):\n{proc.stderr[-4000:]}"
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    assert lines, f"helper printed no result:\nstdout: {proc.stdout[-2000:]}\nstderr: {proc.stderr[-2000:]}"
    return json.loads(lines[-1])


def _require(module: str, package: str) -> None:
    """Fail with the install command when a dependency of these tests is missing."""
    if importlib.util.find_spec(module) is None:
        pytest.fail(f"{package} is not installed: pip install -e '.[test]' (or pip install {package})")


def _master_plant(fmu_dir, **changes) -> tuple[np.ndarray, np.ndarray]:
    """The paper scenario through the project master: (t [s], positions (N, 3) [m]) at every plant point."""
    from cosim.run.runner import run_scenario
    from cosim.scenario.load import load_scenario

    from .helpers import SampleCollector

    collector = SampleCollector(["plant"])
    scenario = dataclasses.replace(load_scenario("paper"), **changes)
    run_scenario(scenario, record=False, fmu_dir=fmu_dir, extra_observers=[collector])
    t, x = collector.series("plant", "x")
    xyz = np.column_stack([x] + [collector.series("plant", n)[1] for n in ("y", "z")])
    return t, xyz


# -- fmpy: validation, each FMU alone, the SSP archive ----------------------------------------


def test_every_fmu_validates(fmu_dir):
    for model in SLAVES:
        assert check_fmu(fmu_dir / f"{model}.fmu") == [], model


def test_ssp_opens_in_fmpy_ssp(fmu_dir):
    from fmpy.ssp.ssd import read_ssd

    ssd = read_ssd(str(fmu_dir / "quadcopter.ssp"))  # validates against the SSP 1.0 schema
    elements = {e.name: e for e in ssd.system.elements}
    assert list(elements) == list(quadcopter.INSTANCES)
    for name, (model, _) in quadcopter.INSTANCES.items():
        assert elements[name].source == f"resources/{model}.fmu"
        assert elements[name].parameterBindings, name
    assert len(ssd.system.connections) == len(quadcopter.connections())
    with zipfile.ZipFile(fmu_dir / "quadcopter.ssp") as z:
        assert {f"resources/{m}.fmu" for m in SLAVES} <= set(z.namelist())


_SIMULATE_ALONE = """
import json, math, os, sys
import fmpy
path = sys.argv[1]
md = fmpy.read_model_description(path)
de = md.defaultExperiment  # fmpy keeps its attributes as text
start, stop, step = float(de.startTime), float(de.stopTime), float(de.stepSize)
result = fmpy.simulate_fmu(path, output_interval=step)  # start and stop: the default experiment
names = [n for n in result.dtype.names if n != "time"]
print(json.dumps({
    "start": start, "stop": stop, "step": step, "rows": len(result),
    "t0": float(result["time"][0]), "t1": float(result["time"][-1]),
    "finite": all(bool(__import__("numpy").isfinite(result[n]).all()) for n in names),
    "last": {n: float(result[n][-1]) for n in names},
    "max_abs": {n: float(abs(result[n]).max()) for n in names},
}))
"""


@pytest.mark.parametrize("model", list(SLAVES))
def test_each_fmu_runs_alone_in_fmpy_simulate_fmu(fmu_dir, model):
    r = _run_helper(_SIMULATE_ALONE, str(fmu_dir / f"{model}.fmu"))
    assert (r["start"], r["stop"]) == (0.0, 60.0)
    assert r["t0"] == 0.0 and math.isclose(r["t1"], 60.0)
    assert r["rows"] == round(60.0 / r["step"]) + 1
    assert r["finite"]
    if model == "QuadcopterPlant":  # default inputs: the f450 hover speed
        assert r["max_abs"]["z"] < 1e-9 and r["max_abs"]["x"] < 1e-9
    elif model == "Trajectory":  # the paper's circle and climb, as the model package computes them
        from quadmodel.trajectory import REFERENCE_NAMES, PaperTrajectory

        expected = dict(zip(REFERENCE_NAMES, PaperTrajectory().evaluate(60.0), strict=True))
        for name, value in expected.items():
            assert math.isclose(r["last"][name], value, rel_tol=1e-9, abs_tol=1e-12), name
    elif model == "PostureController":  # at rest on the reference: the thrust is the weight
        assert math.isclose(r["last"]["F"], 0.468 * 9.81, rel_tol=1e-9)


# -- libcosim ---------------------------------------------------------------------------------

_LIBCOSIM = """
import json, os, sys
import numpy as np
from libcosimpy.CosimEnums import CosimVariableType
from libcosimpy.CosimExecution import CosimExecution
from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
from libcosimpy.CosimObserver import CosimObserver

ssd, stop, base, out = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
log_output_level(CosimLogLevel.WARNING)
execution = CosimExecution.from_ssp_file(ssd)  # base step and StepSizeHints from the file
plant = execution.slave_index_from_instance_name("plant")
refs = {v.name.decode(): v.reference for v in execution.slave_variables(plant)}
n = round(stop / base)
observer = CosimObserver.create_time_series(buffer_size=n + 10)
execution.add_observer(observer)
for name in "xyz":
    observer.start_time_series(plant, refs[name], CosimVariableType.REAL)
ok = execution.simulate_until(round(stop * 1e9))
series = []
for name in "xyz":
    # libcosimpy trims a sample list by counting step numbers equal to 0, so step 0 is read on its own
    t0, _, v0 = observer.time_series_real_samples(plant, refs[name], 0, 2)
    t, _, v = observer.time_series_real_samples(plant, refs[name], 1, n + 1)
    series.append(list(v0) + list(v))
np.save(out, np.array([list(t0) + list(t)] + series, dtype=float))
print(json.dumps({"ok": bool(ok), "samples": len(series[0])}))
"""


def _libcosim_available() -> None:
    if importlib.util.find_spec("libcosimpy") is None:
        if sys.platform.startswith("linux") and platform.machine() == "x86_64" or sys.platform == "win32":
            _require("libcosimpy", "libcosimpy")
        pytest.skip(f"libcosimpy has no wheel for {sys.platform} {platform.machine()}")


@pytest.mark.slow
def test_libcosim_runs_the_ssd_like_the_master_in_jacobi_coupling(fmu_dir, tmp_path):
    """libcosim's fixed-step algorithm and the master's ``jacobi`` rule agree to rounding.

    Both step every instance whose decimation divides the step counter from the same time with
    the inputs it holds, read its outputs after the step and move a value over a connection when
    the counter is a multiple of the lcm of the two decimations; both propagate initial values
    by iterating in initialization mode (libcosim N = 4 times, the master twice in dependency
    order, which reaches the same fixed point for this loop: the plant's outputs depend on no
    input). The Gauss-Seidel default differs by design (no delay inside a tick).
    """
    _libcosim_available()
    out = tmp_path / "libcosim.npy"
    r = _run_helper(_LIBCOSIM, str(fmu_dir / "quadcopter.ssd"), "60", str(quadcopter.BASE_STEP), str(out))
    assert r["ok"] and r["samples"] == 60001
    cosim = np.load(out)
    t, xyz = _master_plant(fmu_dir, coupling="jacobi")
    assert len(t) == cosim.shape[1]
    np.testing.assert_allclose(cosim[0] / 1e9, t, rtol=0, atol=1e-12)  # the same 1 ms communication points
    deviation = float(np.max(np.linalg.norm(cosim[1:].T - xyz, axis=1)))
    assert deviation < TOLERANCE_M, f"libcosim vs master (jacobi): {deviation:.3g} m"
    assert deviation < 1e-9, f"libcosim vs master (jacobi) {deviation:.3g} m: more than rounding"
    assert abs(xyz[-1, 2] - 1.0) < 0.01  # and the run flew the paper's climb
    # README: the default Gauss-Seidel coupling differs from libcosim by 7.6 mm
    _, xyz_gs = _master_plant(fmu_dir)
    gs = float(np.max(np.linalg.norm(cosim[1:].T - xyz_gs, axis=1)))
    assert gs == pytest.approx(7.6e-3, abs=0.05e-3), f"libcosim vs master (gauss-seidel): {gs:.4g} m"


# -- a host that is not a Python process --------------------------------------------------------


@pytest.fixture(scope="module")
def c_host(tmp_path_factory):
    """The C host of tests/c_host (it behaves like fmusim), compiled (not linked against libpython)."""
    if not sys.platform.startswith("linux"):
        pytest.skip(f"the C host uses dlopen and the Linux binaries; this is {sys.platform}")
    reason = native.unsupported_reason()
    if reason is not None:
        unavailable(f"the FMU binaries were not patched: {reason}")
    return compile_c_host(tmp_path_factory.mktemp("c_host"))


def _unpack(fmu: Path, dest: Path) -> tuple[Path, str, str, dict[str, int]]:
    """(binary, resources URI, guid, value references by name) of an FMU unpacked into ``dest``."""
    from fmpy import read_model_description

    with zipfile.ZipFile(fmu) as z:
        z.extractall(dest)
    md = read_model_description(str(fmu))
    binary = dest / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.so"
    return binary, (dest / "resources").as_uri(), md.guid, {v.name: v.valueReference for v in md.modelVariables}


def _host_env(*, site_packages: list[str] = ()) -> dict[str, str]:
    """What a user's C host needs (README "Use the FMUs elsewhere"): no LD_PRELOAD, no LD_LIBRARY_PATH."""
    env = {"PATH": "/usr/bin:/bin", "PYTHONHOME": sys.base_prefix}
    if site_packages:
        env["PYTHONPATH"] = os.pathsep.join(site_packages)
    return env


def _host(exe, binary, uri, guid, stop, step, vr, sets=(), env=None):
    spec = f"{binary}|{uri}|{guid}|{vr}"
    if sets:
        spec += "|" + ",".join(f"{k}={v!r}" for k, v in sets)
    args = [str(exe), repr(stop), repr(step), spec]
    return subprocess.run(args, capture_output=True, text=True, env=env or _host_env(), timeout=120)


def _series(stdout: str) -> np.ndarray:
    """(t, value) rows of the one FMU the host ran (its lines are "fmu0 t value", then "fmu0 done")."""
    lines = stdout.splitlines()
    assert lines and lines[-1] == "fmu0 done", stdout[-500:]
    return np.array([[float(a), float(b)] for _, a, b in (line.split() for line in lines[:-1])])


def test_the_binaries_name_the_builds_libpython(fmu_dir):
    """The project's FMI library links libpython itself; slavemodule.txt names the keyed slave module."""
    reason = native.unsupported_reason()
    if reason is not None:
        unavailable(reason)
    soname = native.find_libpython().soname
    for model, script in SLAVES.items():
        needed = native.fmu_libpython(fmu_dir / f"{model}.fmu")
        assert needed and all(v == [soname] for v in needed.values()), (model, needed)
        with zipfile.ZipFile(fmu_dir / f"{model}.fmu") as z:
            assert z.read(native.SLAVE_MODULE_FILE).decode().strip().startswith(Path(script).stem + "_")
            assert f"resources/{native.LIBPYTHON_MODULE}.py" not in z.namelist()


@pytest.fixture(scope="module")
def pythonfmu_plant(tmp_path_factory):
    """The plant with pythonfmu's own binary, patched (``--bridge pythonfmu``); never loaded here."""
    from build_fmu.builder import _build_one, _place_library

    dest = tmp_path_factory.mktemp("pythonfmu_plant")
    path = _build_one("QuadcopterPlant", SLAVES["QuadcopterPlant"], dest)
    _place_library("QuadcopterPlant", path, "pythonfmu", None)
    return path


def test_pythonfmus_binary_is_patched_to_name_the_builds_libpython(pythonfmu_plant):
    reason = native.unsupported_reason()
    if reason is not None:
        pytest.skip(reason)
    soname = native.find_libpython().soname
    needed = native.fmu_libpython(pythonfmu_plant)
    assert needed == {"binaries/linux64/QuadcopterPlant.so": [soname]}
    with zipfile.ZipFile(pythonfmu_plant) as z:
        entry = z.read(native.SLAVE_MODULE_FILE).decode()
        assert entry.endswith(native.ENTRY_SUFFIX) and f"resources/{entry}.py" in z.namelist()
        assert f"resources/{native.LIBPYTHON_MODULE}.py" in z.namelist()


def test_a_static_python_leaves_the_fmus_unpatched_and_says_why(pythonfmu_plant, tmp_path, monkeypatch):
    import sysconfig

    if not sys.platform.startswith("linux"):
        pytest.skip(f"only Linux binaries are patched; this is {sys.platform}")
    fmu = tmp_path / "QuadcopterPlant.fmu"
    shutil.copy(pythonfmu_plant, fmu)
    real = sysconfig.get_config_var
    monkeypatch.setattr(sysconfig, "get_config_var", lambda name: 0 if name == "Py_ENABLE_SHARED" else real(name))
    result = native.patch_fmu(fmu)
    assert result.patched == [] and "without a shared libpython" in result.skipped_reason
    assert fmu.read_bytes() == pythonfmu_plant.read_bytes()


def test_patching_twice_changes_nothing(pythonfmu_plant, tmp_path):
    if native.unsupported_reason() is not None:
        unavailable(native.unsupported_reason())
    fmu = tmp_path / "QuadcopterPlant.fmu"
    shutil.copy(pythonfmu_plant, fmu)
    result = native.patch_fmu(fmu)
    assert result.patched == [] and result.already == ["binaries/linux64/QuadcopterPlant.so"]
    assert fmu.read_bytes() == pythonfmu_plant.read_bytes()


def test_c_host_steps_the_plant_at_hover(fmu_dir, c_host, tmp_path):
    """dlopen, instantiate, 1 s at 1 ms with the rotors at the hover speed: z stays 0."""
    from quadmodel.params import get_preset

    binary, uri, guid, vrs = _unpack(fmu_dir / "QuadcopterPlant.fmu", tmp_path / "plant")
    hover = [(vrs[f"w{i}"], get_preset("f450").hover_speed) for i in range(1, 5)]  # 620.6 rad/s
    proc = _host(c_host, binary, uri, guid, 1.0, 0.001, vrs["z"], hover)
    assert proc.returncode == 0, proc.stderr[-3000:]
    z = _series(proc.stdout)
    assert z.shape == (1001, 2) and math.isclose(z[-1, 0], 1.0)
    assert np.max(np.abs(z[:, 1])) < 1e-9

    # control: the same binary without its DT_NEEDED entry is what an unpatched FMU gives
    bare = tmp_path / "unpatched.so"
    shutil.copy(binary, bare)
    subprocess.run([native.patchelf(), "--remove-needed", native.find_libpython().soname, str(bare)], check=True)
    proc = _host(c_host, bare, uri, guid, 0.01, 0.001, vrs["z"])
    assert proc.returncode == 3 and "undefined symbol" in proc.stderr, proc.stderr[-2000:]


def test_c_host_runs_the_controller_that_computes_lqr_gains(fmu_dir, c_host, tmp_path):
    """The posture controller computes its LQR gains in closed form: the standard library is all
    the host's interpreter needs (no numpy, scipy or control on its path)."""
    binary, uri, guid, vrs = _unpack(fmu_dir / "PostureController.fmu", tmp_path / "posture")
    proc = _host(c_host, binary, uri, guid, 0.1, 0.01, vrs["F"], env=_host_env())
    assert proc.returncode == 0, proc.stderr[-3000:]
    thrust = _series(proc.stdout)
    assert thrust.shape == (11, 2)
    np.testing.assert_allclose(thrust[:, 1], 0.468 * 9.81, rtol=1e-12)  # at rest on the reference: the weight


# -- the container FMU ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def container_fmu(fmu_dir):
    """``cosim build --container``: QuadcopterSystem.fmu beside the FMUs."""
    _require("fmu_manipulation_toolbox", "fmu-manipulation-toolbox")
    from build_fmu import build
    from build_fmu.container import CONTAINER_FILE

    build(fmu_dir, container=True)
    path = fmu_dir / CONTAINER_FILE
    assert path.exists()
    return path


def test_container_validates_and_declares_the_loop(container_fmu):
    from fmpy import read_model_description

    assert check_fmu(container_fmu) == []
    md = read_model_description(str(container_fmu))
    names = {v.name: v for v in md.modelVariables}
    assert {"plant.x", "plant.y", "plant.z", "attitude.w1", "trajectory.x_d"} <= set(names)
    assert names["plant.x"].causality == "output"
    assert names["posture.mu_x"].causality == "parameter" and float(names["posture.mu_x"].start) == 2.0
    assert names["plant.preset"].start == "f450"
    assert not [v for v in md.modelVariables if v.causality == "input"]
    de = md.defaultExperiment
    assert (float(de.startTime), float(de.stopTime), float(de.stepSize)) == (0.0, 60.0, quadcopter.BASE_STEP)


_SIMULATE_CONTAINER = """
import json, os, sys
import numpy as np, fmpy
path, stop, interval, out = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
start = json.loads(sys.argv[5])
r = fmpy.simulate_fmu(path, stop_time=stop, output_interval=interval, start_values=start,
                      output=["plant.x", "plant.y", "plant.z"])
np.save(out, np.array([r["time"], r["plant.x"], r["plant.y"], r["plant.z"]]))
print(json.dumps({"rows": len(r)}))
"""


def test_container_parameters_reach_the_embedded_fmus(container_fmu, tmp_path):
    out = tmp_path / "short.npy"
    r = _run_helper(_SIMULATE_CONTAINER, str(container_fmu), "0.05", "0.01", str(out), json.dumps({"plant.z0": 1.0}))
    assert r["rows"] == 6
    z = np.load(out)[3]
    assert abs(z[0] - 1.0) < 1e-12 and np.all(np.abs(z - 1.0) < 1e-2)


@pytest.mark.slow
def test_container_in_fmpy_matches_the_master_at_its_step(container_fmu, fmu_dir, tmp_path):
    """The container runs every FMU at 1 ms in parallel mode: the master in ``jacobi`` at 1 ms everywhere."""
    out = tmp_path / "container.npy"
    r = _run_helper(_SIMULATE_CONTAINER, str(container_fmu), "60", "0.01", str(out), "{}")
    assert r["rows"] == 6001
    sim = np.load(out)
    steps = {name: quadcopter.BASE_STEP for name in quadcopter.INSTANCES}
    t, xyz = _master_plant(fmu_dir, coupling="jacobi", step_sizes=steps)
    index = np.searchsorted(t, sim[0] - 1e-9)
    np.testing.assert_allclose(t[index], sim[0], rtol=0, atol=1e-9)
    deviation = float(np.max(np.linalg.norm(sim[1:].T - xyz[index], axis=1)))
    assert deviation < TOLERANCE_M, f"container vs master (jacobi, 1 ms): {deviation:.3g} m"
    assert deviation < 1e-9, f"container vs master (jacobi, 1 ms) {deviation:.3g} m: more than rounding"
    # README: 1.7 mm from the default run at the system's rates
    t_gs, xyz_gs = _master_plant(fmu_dir)
    index = np.searchsorted(t_gs, sim[0] - 1e-9)
    default = float(np.max(np.linalg.norm(sim[1:].T - xyz_gs[index], axis=1)))
    assert default == pytest.approx(1.7e-3, abs=0.05e-3), f"container vs default run: {default:.4g} m"
