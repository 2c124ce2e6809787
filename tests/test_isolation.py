"""Each FMU runs the code it carries, in any Python host and in any order.

The FMUs' modules have names keyed by their content (build_fmu/isolate.py). Shown here with real
FMUs run through FMI by fmpy, each run in a subprocess of its own:

- in a fresh virtual environment of the project's Python that holds nothing but fmpy (and the
  numpy fmpy brings): the four FMUs one after another in one process, in both orders (fmpy
  deletes each FMU's extracted folder after its run), and the container;
- two builds of the trajectory from different model code, run in one process: each computes its
  own result;
- in the project's environment, where ``quadmodel`` is installed: the FMUs never import it.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

from build_fmu import isolate
from build_fmu.builder import FMU_SRC, SLAVES
from build_fmu.validation import BuildError

from .helpers import unavailable

ORDER = list(SLAVES)  # trajectory, posture, attitude, plant

RUN_FMUS = """
    import json, sys
    import fmpy

    out, paths = {}, sys.argv[2:]
    for path in paths:
        result = fmpy.simulate_fmu(path, stop_time=float(sys.argv[1]), output_interval=0.01)
        out[path] = [[float(v) for v in row] for row in result]
    bundled = ("quadmodel", "quadfmu", "pythonfmu", "control", "scipy")
    modules = {m: getattr(sys.modules[m], "__file__", None) for m in list(sys.modules) if m.split(".")[0].startswith(bundled)}
    print(json.dumps({"results": out, "modules": modules}))
"""


def _run(python: Path | str, stop: float, *fmus: Path, timeout: float = 600) -> dict:
    proc = subprocess.run(
        [str(python), "-c", textwrap.dedent(RUN_FMUS), str(stop), *map(str, fmus)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd="/",
    )
    assert proc.returncode == 0, f"exit {proc.returncode}:\n{proc.stderr[-4000:]}"
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    assert lines, proc.stdout[-2000:] + proc.stderr[-2000:]
    return json.loads(lines[-1])


@pytest.fixture(scope="module")
def fmpy_only(venv_with) -> Path:
    """The Python of a virtual environment of this Python with ``pip install fmpy`` only (cached)."""
    python = venv_with(sys.executable, ["fmpy"])
    if python is None:
        unavailable(f"pip install fmpy failed in a fresh venv (no package index?): {venv_with.error}")
    present = subprocess.run(
        [
            str(python),
            "-c",
            "import importlib.util as u; print([m for m in ('quadmodel', 'pythonfmu', 'control', 'scipy') if u.find_spec(m)])",
        ],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    assert present == "[]", f"the fresh venv is not bare: {present}"
    return python


@pytest.fixture(scope="module")
def project_results(fmu_dir) -> dict[str, list]:
    """Each FMU alone in a process of the project's environment."""
    return {m: _run(sys.executable, 1.0, fmu_dir / f"{m}.fmu")["results"][str(fmu_dir / f"{m}.fmu")] for m in ORDER}


@pytest.mark.parametrize("order", [ORDER, ORDER[::-1]], ids=["forward", "backward"])
def test_the_four_fmus_run_one_after_another_in_a_venv_with_only_fmpy(fmpy_only, fmu_dir, project_results, order):
    paths = [fmu_dir / f"{m}.fmu" for m in order]
    got = _run(fmpy_only, 1.0, *paths)
    for m, p in zip(order, paths):
        assert got["results"][str(p)] == project_results[m], m
    roots = {name.split(".")[0] for name in got["modules"]}
    assert not roots & {"control", "scipy", "quadmodel", "quadfmu", "pythonfmu"}, sorted(roots)
    assert {r.rsplit("_", 1)[0] for r in roots} == {"quadmodel", "quadfmu", "pythonfmu"}


def test_the_container_runs_in_a_venv_with_only_fmpy(fmpy_only, fmu_dir):
    from build_fmu.builder import build
    from build_fmu.container import CONTAINER_FILE

    try:
        build(fmu_dir, container=True)
    except BuildError as e:
        unavailable(f"the container cannot be built here: {e}")
    container = fmu_dir / CONTAINER_FILE
    got = _run(fmpy_only, 0.2, container, fmu_dir / "PostureController.fmu")
    rows = got["results"][str(container)]
    assert len(rows) >= 20 and all(all(v == v for v in row) for row in rows)


def test_the_fmus_never_import_the_installed_project(fmu_dir):
    """In the project's environment ``quadmodel`` is importable; the FMUs import their own copy."""
    got = _run(sys.executable, 0.1, *(fmu_dir / f"{m}.fmu" for m in ORDER))
    assert got["modules"], "no bundled module was imported"
    for name, file in got["modules"].items():
        assert name.split(".")[0] not in ("quadmodel", "quadfmu", "pythonfmu"), name
        assert file is None or not Path(file).is_relative_to(FMU_SRC.parent), (name, file)


def test_identical_code_gets_the_same_names_in_every_fmu(fmu_dir):
    names = {}
    for m in ORDER:
        with zipfile.ZipFile(fmu_dir / f"{m}.fmu") as z:
            names[m] = {
                n.split("/")[1]
                for n in z.namelist()
                if n.startswith("resources/") and n.count("/") > 1 and n.split("/")[1] != "__pycache__"
            }
            slave = z.read(isolate.SLAVE_MODULE_FILE).decode()
            assert slave.startswith(Path(SLAVES[m]).stem + "_") and f"resources/{slave}.py" in z.namelist()
    assert len({frozenset(v) for v in names.values()}) == 1, names
    assert {n.rsplit("_", 1)[0] for n in names["Trajectory"]} == {"quadmodel", "quadfmu", "pythonfmu"}


@pytest.fixture(scope="module")
def faster_trajectory(tmp_path_factory) -> Path:
    """Trajectory.fmu built from a copy of the sources whose circle is run twice as fast."""
    root = tmp_path_factory.mktemp("patched")
    src = root / "fmu_src"
    shutil.copytree(FMU_SRC, src, ignore=shutil.ignore_patterns("__pycache__"))
    traj = src / "quadmodel" / "trajectory.py"
    text = traj.read_text()
    assert text.count("w = 2.0 * pi / self.period") == 1
    traj.write_text(text.replace("w = 2.0 * pi / self.period", "w = 4.0 * pi / self.period"))
    dest = root / "out"
    build = f"""
        import sys
        sys.path.insert(0, {str(src)!r})
        from build_fmu.builder import build_slave
        build_slave({str(src / SLAVES["Trajectory"])!r}, {str(dest)!r}, [{str(src / "quadmodel")!r}, {str(src / "quadfmu")!r}])
    """
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(build)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return dest / "Trajectory.fmu"


@pytest.mark.parametrize("where", ["project", "fmpy_only"])
def test_fmus_built_from_different_model_code_each_compute_their_own(
    request, fmu_dir, faster_trajectory, project_results, where
):
    python = sys.executable if where == "project" else request.getfixturevalue("fmpy_only")
    original = fmu_dir / "Trajectory.fmu"
    alone = _run(python, 1.0, faster_trajectory)["results"][str(faster_trajectory)]
    assert alone != project_results["Trajectory"]
    for pair in ((original, faster_trajectory), (faster_trajectory, original)):
        got = _run(python, 1.0, *pair)
        assert got["results"][str(original)] == project_results["Trajectory"]
        assert got["results"][str(faster_trajectory)] == alone
        quadmodels = {n.split(".")[0] for n in got["modules"] if n.startswith("quadmodel_")}
        assert len(quadmodels) == 2, quadmodels


def test_key_modules_refuses_an_import_it_cannot_rename(tmp_path):
    fmu = tmp_path / "x.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("resources/slavemodule.txt", "s")
        z.writestr("resources/s.py", "import pkg.sub\n")
        z.writestr("resources/pkg/__init__.py", "")
        z.writestr("resources/pkg/sub.py", "X = 1\n")
    with pytest.raises(BuildError, match="import pkg.sub"):
        isolate.key_modules(fmu)


def test_a_key_covers_the_modules_a_module_imports():
    base = {
        "resources/slavemodule.txt": b"s",
        "resources/s.py": b"from pkg import X\n",
        "resources/pkg/__init__.py": b"from dep import Y as X\n",
        "resources/dep/__init__.py": b"Y = 1\n",
    }
    changed = dict(base, **{"resources/dep/__init__.py": b"Y = 2\n"})
    a, b = isolate.module_keys(base), isolate.module_keys(changed)
    assert a["dep"] != b["dep"] and a["pkg"] != b["pkg"] and a["s"] != b["s"]
    assert isolate.module_keys(dict(base)) == a
