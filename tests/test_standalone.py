"""Standalone FMUs (``cosim build --standalone``) where no Python exists.

The FMUs carry their CPython runtime (build_fmu/standalone.py). They are run by the project's C
host (tests/c_host/fmi2_cycle.c, which behaves like fmusim: load, instantiate, step, free,
dlclose, return from main) inside a bubblewrap sandbox that sees only the system's libraries:
no Python installation (every ``python*`` folder and program of /usr hidden, pyenv's not
mounted), every libpython hidden but the FMU's own, an empty environment. The plant's result
there equals, bit for bit, the same FMU's result in fmpy in the project's environment, driven
with the same calls (``fmi2DoStep(n h, h)``).

bubblewrap is Debian's ``bubblewrap`` package (.ci/run installs it); without it these tests
skip, and fail under ``CI=true``.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from build_fmu import standalone
from build_fmu.builder import SLAVES

from .helpers import compile_c_host, unavailable

REPO = Path(__file__).resolve().parent.parent
#: The output each FMU's run prints; the plant with rotor speeds that make it climb and turn.
OUTPUT = {"Trajectory": "x_d", "PostureController": "F", "AttitudeController": "tau_phi", "QuadcopterPlant": "x"}
PLANT_INPUTS = {"w1": 700.0, "w2": 640.0, "w3": 690.0, "w4": 630.0}
STOP, STEP = 0.2, 0.001
SIZE_LIMIT = 8e6  # bytes per FMU


@pytest.fixture(scope="module")
def standalone_dir(request):
    """The standalone FMUs, built once per state of their sources (conftest's cache)."""
    reason = standalone.unsupported_reason()
    if reason is not None:
        unavailable(reason)
    out = request.getfixturevalue("standalone_fmu_dir")
    print("\nstandalone FMUs: " + ", ".join(f"{m} {(out / f'{m}.fmu').stat().st_size / 1e6:.2f} MB" for m in SLAVES))
    return out


@pytest.fixture(scope="module")
def c_host(tmp_path_factory) -> Path:
    return compile_c_host(tmp_path_factory.mktemp("c_host"))


def _hidden() -> list[str]:
    """bwrap arguments that hide every Python installation and libpython under /usr."""
    args = []
    for root in (Path("/usr"),):
        for dirpath, dirnames, filenames in os.walk(root):
            for d in list(dirnames):
                if d.startswith(("python", "libpython")) or d == "pyenv":
                    args += ["--tmpfs", str(Path(dirpath) / d)]
                    dirnames.remove(d)
            for f in filenames:
                p = Path(dirpath) / f
                # real files only: the symlinks then point at hidden files or into hidden folders
                if f.startswith(("python", "libpython", "pydoc", "pip")) and p.is_file() and not p.is_symlink():
                    args += ["--ro-bind", "/dev/null", str(p)]
    return args


@pytest.fixture(scope="module")
def sandbox():
    """A function running a command in the sandbox, with ``binds`` {host path: sandbox path}."""
    bwrap = shutil.which("bwrap")
    if bwrap is None:
        unavailable("bubblewrap is not installed (apt-get install bubblewrap)")
    base = [bwrap, "--ro-bind", "/usr", "/usr", "--symlink", "usr/lib", "/lib", "--symlink", "usr/lib64", "/lib64"]
    base += ["--symlink", "usr/bin", "/bin", "--symlink", "usr/sbin", "/sbin", "--proc", "/proc", "--dev", "/dev"]
    base += ["--tmpfs", "/tmp", "--unshare-all", "--die-with-parent", "--clearenv"] + _hidden()

    def run(
        cmd: list[str], binds: dict[Path, str] = None, timeout: float = 300, env: dict[str, str] = None
    ) -> subprocess.CompletedProcess:
        if env is None:
            env = {}
        if binds is None:
            binds = {}
        args = list(base)
        for host, inside in binds.items():
            args += ["--ro-bind", str(host), inside]
        for name, value in env.items():
            args += ["--setenv", name, value]
        return subprocess.run(args + cmd, capture_output=True, text=True, timeout=timeout, env={})

    probe = run(["/bin/true"])
    if probe.returncode != 0:
        unavailable(f"bubblewrap cannot create a sandbox here: {probe.stderr.strip()}")
    return run


def _unpack(fmu: Path, dest: Path) -> dict:
    from fmpy import read_model_description

    with zipfile.ZipFile(fmu) as z:
        z.extractall(dest)
    md = read_model_description(str(fmu))
    return {
        "id": md.coSimulation.modelIdentifier,
        "guid": md.guid,
        "vr": {v.name: v.valueReference for v in md.modelVariables},
    }


def _spec(inside: str, info: dict, output: str, sets: dict[str, float]) -> str:
    spec = f"{inside}/binaries/linux64/{info['id']}.so|file://{inside}/resources|{info['guid']}|{info['vr'][output]}"
    if sets:
        spec += "|" + ",".join(f"{info['vr'][k]}={v!r}" for k, v in sets.items())
    return spec


def _series(stdout: str, name: str) -> list[tuple[float, float]]:
    rows = [line.split() for line in stdout.splitlines() if line.startswith(name + " ") and not line.endswith("done")]
    return [(float(t), float(v)) for _, t, v in rows if _ != "status"]


def _fmpy_series(fmu: Path, output: str, sets: dict[str, float], stop: float = STOP) -> list[tuple[float, float]]:
    """The same calls as the C host's, through fmpy in this (the project's) environment, in a child."""
    code = f"""
import json
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
md = read_model_description({str(fmu)!r})
vr = {{v.name: v.valueReference for v in md.modelVariables}}
fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract({str(fmu)!r}), modelIdentifier=md.coSimulation.modelIdentifier, instanceName="ref")
fmu.instantiate()
for k, v in {sets!r}.items():
    fmu.setReal([vr[k]], [v])
fmu.setupExperiment(startTime=0.0, stopTime={stop!r})
fmu.enterInitializationMode()
fmu.exitInitializationMode()
out = [(0.0, fmu.getReal([vr[{output!r}]])[0])]
n_steps = int({stop!r} / {STEP!r} + 0.5)
for n in range(n_steps):
    fmu.doStep(n * {STEP!r}, {STEP!r})
    out.append(((n + 1) * {STEP!r}, fmu.getReal([vr[{output!r}]])[0]))
fmu.terminate()
fmu.freeInstance()
print(json.dumps(out))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    import json

    return [tuple(r) for r in json.loads(proc.stdout.strip().splitlines()[-1])]


def test_the_sandbox_has_no_python(sandbox):
    script = (
        "env; command -v python3 python python3.11; find -L / -xdev -name 'libpython*' -type f -size +0c; "
        "for f in /usr/lib/python3.11/os.py /usr/local/lib/python3.11/os.py; do test -e $f && echo $f; done; true"
    )
    proc = sandbox(["/bin/sh", "-c", script])
    assert proc.stdout.strip() in ("", "PWD=/"), proc.stdout
    assert not any(line for line in proc.stdout.splitlines() if "python" in line.lower()), proc.stdout


def test_the_standalone_fmus_are_small_and_carry_their_runtime(standalone_dir):
    for model in SLAVES:
        fmu = standalone_dir / f"{model}.fmu"
        assert standalone.carries_runtime(fmu), model
        assert fmu.stat().st_size < SIZE_LIMIT, (model, fmu.stat().st_size)
        with zipfile.ZipFile(fmu) as z:
            names = z.namelist()
        assert f"{standalone.PLATFORM_DIR}{standalone.libpython().name}" in names


@pytest.mark.parametrize(
    "model", [m if m == "QuadcopterPlant" else pytest.param(m, marks=pytest.mark.slow) for m in SLAVES]
)  # all four run in one process in the quick set
def test_each_standalone_fmu_runs_in_a_c_host_where_no_python_exists(standalone_dir, c_host, sandbox, tmp_path, model):
    info = _unpack(standalone_dir / f"{model}.fmu", tmp_path / "fmu")
    sets = PLANT_INPUTS if model == "QuadcopterPlant" else {}
    spec = _spec("/fmu", info, OUTPUT[model], sets)
    proc = sandbox(
        ["/host/fmi2_cycle", repr(STOP), repr(STEP), spec], {tmp_path / "fmu": "/fmu", c_host: "/host/fmi2_cycle"}
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    series = _series(proc.stdout, "fmu0")
    assert len(series) == int(STOP / STEP + 0.5) + 1 and proc.stdout.rstrip().endswith("fmu0 done"), proc.stdout[-500:]
    if model == "QuadcopterPlant":
        assert series == _fmpy_series(standalone_dir / f"{model}.fmu", OUTPUT[model], sets)
        assert series[-1][1] != 0.0  # it moved


def test_the_four_standalone_fmus_share_one_runtime_in_one_process(standalone_dir, c_host, sandbox, tmp_path):
    """One host process runs all four one after another, then the plant again: the runtime the first
    started serves the others; the plant's two runs agree with fmpy's."""
    binds, specs = {c_host: "/host/fmi2_cycle"}, []
    for i, model in enumerate([*SLAVES, "QuadcopterPlant"]):
        info = _unpack(standalone_dir / f"{model}.fmu", tmp_path / f"fmu{i}")
        binds[tmp_path / f"fmu{i}"] = f"/fmu{i}"
        out = "z" if i == 4 else OUTPUT[model]
        specs.append(_spec(f"/fmu{i}", info, out, PLANT_INPUTS if model == "QuadcopterPlant" else {}))
    proc = sandbox(["/host/fmi2_cycle", repr(STOP), repr(STEP), *specs], binds)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    for i in range(5):
        assert f"fmu{i} done" in proc.stdout
    plant = standalone_dir / "QuadcopterPlant.fmu"
    assert _series(proc.stdout, "fmu3") == _fmpy_series(plant, "x", PLANT_INPUTS)
    assert _series(proc.stdout, "fmu4") == _fmpy_series(plant, "z", PLANT_INPUTS)


def test_the_runtime_ignores_the_python_environment_variables(standalone_dir, c_host, sandbox, tmp_path):
    """PYTHONHOME and PYTHONPATH pointing at nothing (which stops an interpreter that reads them:
    no codecs) and PYTHONVERBOSE change nothing: the runtime is started isolated."""
    info = _unpack(standalone_dir / "QuadcopterPlant.fmu", tmp_path / "fmu")
    spec = _spec("/fmu", info, "x", PLANT_INPUTS)
    env = {"PYTHONHOME": "/nowhere", "PYTHONPATH": "/nowhere/lib", "PYTHONVERBOSE": "1", "PYTHONNOUSERSITE": "0"}
    proc = sandbox(
        ["/host/fmi2_cycle", repr(STOP), repr(STEP), spec],
        {tmp_path / "fmu": "/fmu", c_host: "/host/fmi2_cycle"},
        env=env,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    assert "import " not in proc.stderr  # PYTHONVERBOSE was not read
    assert _series(proc.stdout, "fmu0") == _fmpy_series(standalone_dir / "QuadcopterPlant.fmu", "x", PLANT_INPUTS)


def test_the_lean_fmus_do_not_run_in_the_sandbox(fmu_dir, c_host, sandbox, tmp_path):
    """The control: without its runtime the same plant cannot start there (so the sandbox hides Python)."""
    info = _unpack(fmu_dir / "QuadcopterPlant.fmu", tmp_path / "fmu")
    spec = _spec("/fmu", info, "x", PLANT_INPUTS)
    proc = sandbox(
        ["/host/fmi2_cycle", repr(STOP), repr(STEP), spec], {tmp_path / "fmu": "/fmu", c_host: "/host/fmi2_cycle"}
    )
    assert proc.returncode != 0


@pytest.fixture(scope="module")
def standalone_container(standalone_dir):
    from build_fmu.container import CONTAINER_FILE, ensure_container
    from build_fmu.validation import BuildError

    try:
        ensure_container(standalone_dir)
    except BuildError as e:
        unavailable(f"the container cannot be built here: {e}")
    return standalone_dir / CONTAINER_FILE


def test_the_standalone_container_runs_where_no_python_exists(standalone_container, c_host, sandbox, tmp_path):
    """``cosim build --container --standalone``: the closed loop as one FMU whose four FMUs carry
    their runtime; it runs in the sandbox as it runs in fmpy here."""
    info = _unpack(standalone_container, tmp_path / "fmu")
    stop = 0.05  # at the container's step, STEP
    spec = _spec("/fmu", info, "plant.x", {})
    proc = sandbox(
        ["/host/fmi2_cycle", repr(stop), repr(STEP), spec], {tmp_path / "fmu": "/fmu", c_host: "/host/fmi2_cycle"}
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    series = _series(proc.stdout, "fmu0")
    assert len(series) == 51 and proc.stdout.rstrip().endswith("fmu0 done")
    assert series == _fmpy_series(standalone_container, "plant.x", {}, stop)
    assert any(v != 0.0 for _, v in series)


def test_the_ssp_carries_the_standalone_fmus(standalone_dir, tmp_path):
    with zipfile.ZipFile(standalone_dir / "quadcopter.ssp") as z:
        for model in SLAVES:
            (tmp_path / f"{model}.fmu").write_bytes(z.read(f"resources/{model}.fmu"))
            assert standalone.carries_runtime(tmp_path / f"{model}.fmu"), model


@pytest.mark.slow
def test_cosim_build_standalone_then_lean_rebuilds_each_time(tmp_path):
    cmd = [
        sys.executable,
        "-c",
        "import sys; from cosim.cli import main; sys.exit(main())",
        "build",
        "--out",
        str(tmp_path),
    ]
    first = subprocess.run([*cmd, "--standalone"], capture_output=True, text=True, timeout=600)
    assert first.returncode == 0, first.stderr
    assert "own Python runtime" in first.stdout and first.stdout.count("no problems") == 4
    assert all(standalone.carries_runtime(tmp_path / f"{m}.fmu") for m in SLAVES)
    again = subprocess.run([*cmd, "--standalone"], capture_output=True, text=True, timeout=600)
    assert again.returncode == 0 and "up to date" in again.stdout
    lean = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert lean.returncode == 0 and "up to date" not in lean.stdout
    assert not any(standalone.carries_runtime(tmp_path / f"{m}.fmu") for m in SLAVES)
    refused = subprocess.run(
        [*cmd, "--standalone", "--bridge", "pythonfmu"], capture_output=True, text=True, timeout=600
    )
    assert refused.returncode != 0 and "--standalone" in refused.stderr


@pytest.mark.slow
def test_cosim_run_paper_on_standalone_fmus_gives_the_same_positions(standalone_dir, fmu_dir, tmp_path):
    """``cosim run paper`` (60 s) on the standalone FMUs and on the lean ones: the same plant
    positions to 1e-12 m (the master runs both in its own interpreter: the same code, keyed alike)."""
    import numpy as np

    from cosim.log.reader import read_topics

    positions = {}
    for name, folder in (("lean", fmu_dir), ("standalone", standalone_dir)):
        log = tmp_path / f"{name}.mcap"
        env = dict(os.environ, COSIM_FMU_DIR=str(folder))
        cmd = [sys.executable, "-c", "import sys; from cosim.cli import main; sys.exit(main())", "run", "paper"]
        proc = subprocess.run([*cmd, "--out", str(log)], capture_output=True, text=True, env=env, timeout=900)
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert "building the FMUs" not in proc.stderr, proc.stderr  # run as built, not rebuilt lean
        plant = read_topics(log, ["/plant/outputs"])["/plant/outputs"]
        assert plant.t[-1] == pytest.approx(60.0)
        positions[name] = np.column_stack([plant["x"], plant["y"], plant["z"]])
    assert positions["lean"].shape == positions["standalone"].shape
    assert np.max(np.abs(positions["lean"] - positions["standalone"])) <= 1e-12
    assert np.max(np.abs(positions["lean"])) > 1.0  # it flew
    assert all(standalone.carries_runtime(standalone_dir / f"{m}.fmu") for m in SLAVES)


def test_noise_in_a_standalone_plant_without_numpy_is_a_clean_error(standalone_dir, c_host, sandbox, tmp_path):
    """The runtime carries no numpy (the plant imports it only for sensor noise and gusts): where the
    host has none, asking for noise fails at initialization with a message, and the host goes on."""
    info = _unpack(standalone_dir / "QuadcopterPlant.fmu", tmp_path / "fmu")
    spec = _spec("/fmu", info, "x", {**PLANT_INPUTS, "noise_position": 0.01})
    proc = sandbox(
        ["/host/fmi2_cycle", repr(STOP), repr(STEP), spec], {tmp_path / "fmu": "/fmu", c_host: "/host/fmi2_cycle"}
    )
    assert proc.returncode == 1, proc.stdout[-2000:] + proc.stderr[-3000:]
    assert "fmu0 status" in proc.stdout and "fmu0 done" in proc.stdout
    assert "numpy" in proc.stderr, proc.stderr[-3000:]
