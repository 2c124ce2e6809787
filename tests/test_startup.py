"""Start-up: what a command imports and does before its own work.

A command imports what it needs when it needs it: ``cosim --help`` and ``cosim info`` load no
numerical library, the check of a run's values does not import python-control, and a run
resolves its system (build check, system file, values) once. The build's Python is named one
way, so that starting ``cosim`` as ``python -m cosim.cli`` or through the ``cosim`` script does
not rebuild the FMUs each time the other one ran.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

#: Libraries a command that neither simulates nor draws has no use for.
HEAVY = ("numpy", "scipy", "fmpy", "matplotlib", "control", "dask", "lxml")


def _imported_after(code: str, *, cwd: Path | None = None, env: dict | None = None) -> set[str]:
    """The heavy top-level modules in ``sys.modules`` after ``code`` ran in a fresh interpreter."""
    probe = (
        "import sys\n"
        + code
        + "\nimport json\n"
        + f"print(json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)))\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", probe],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={**os.environ, **(env or {})},
        timeout=300,
    )
    assert r.returncode == 0, r.stderr
    return set(json.loads(r.stdout.strip().splitlines()[-1]))


def test_help_imports_no_numerical_library():
    code = (
        "from cosim.cli import run_cli\n"
        "import contextlib, io\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    try:\n"
        "        run_cli(['--help'])\n"
        "    except SystemExit:\n"
        "        pass\n"
    )
    assert _imported_after(code) == set()


def test_a_commands_help_imports_no_numerical_library():
    code = (
        "from cosim.cli import run_cli\n"
        "import contextlib, io\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        "    for command in ('run', 'sweep', 'replay', 'bench', 'plot'):\n"
        "        try:\n"
        "            run_cli([command, '--help'])\n"
        "        except SystemExit:\n"
        "            pass\n"
    )
    assert _imported_after(code) == set()


def _small_log(path: Path) -> Path:
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema("s", "jsonschema", b'{"type": "object"}')
        channel = w.register_channel("/plant/outputs", "json", schema)
        for i in range(3):
            w.add_message(channel, log_time=i * 1000, data=b'{"x": 1.0}', publish_time=i * 1000)
        w.finish()
    return path


def test_info_imports_no_numerical_library(tmp_path):
    log = _small_log(tmp_path / "small.mcap")
    code = (
        "from cosim.cli import run_cli\n"
        "import contextlib, io\n"
        "out = io.StringIO()\n"
        "with contextlib.redirect_stdout(out):\n"
        f"    code = run_cli(['info', {str(log)!r}, '--json'])\n"
        "assert code == 0, code\n"
        "assert json.loads(out.getvalue())['topics'] == {'/plant/outputs': 3}, out.getvalue()\n"
    )
    code = "import json\n" + code
    assert _imported_after(code) == set()


def test_checking_the_posture_values_does_not_import_python_control():
    code = (
        "from cosim.scenario.validate import model_problems\n"
        "assert model_problems('PostureController', 'posture', {'mu_x': 2.0, 'feedforward': 'state'}) == []\n"
        "bad = model_problems('PostureController', 'posture', {'mu_x': -1.0, 'feedforward': 'bogus'})\n"
        "assert {p.name for p in bad} == {'mu_x', 'feedforward'}, bad\n"
    )
    assert "control" not in _imported_after(code)


def test_the_posture_fmu_still_computes_its_gains_in_prepare():
    """The value check is prepare without the gains; prepare itself still sets them."""
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "fmu_src"))
    try:
        from posture_fmu import PostureController
    finally:
        sys.path.pop(0)
    slave = PostureController(instance_name="posture")
    assert slave.check_parameters() == []
    assert slave.k1_x == 0.0  # the check computes nothing
    assert slave.prepare() == []
    assert slave.k1_x == pytest.approx(0.70710678, abs=1e-8)
    slave.mu_y = 0.0
    assert slave.prepare() == slave.check_parameters() != []


@pytest.fixture
def here(tmp_path, monkeypatch, fmu_dir):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("COSIM_FMU_DIR", str(fmu_dir))
    return tmp_path


def test_a_run_resolves_its_system_once(here, monkeypatch, capsys):
    """The checks, the stability analysis and the master share one resolved system."""
    import build_fmu
    from cosim.cli import run_cli
    from cosim.core import system as system_module

    calls = {"build": 0, "load_system": 0}
    real_build, real_load = build_fmu.build, system_module.load_system

    def counting_build(*a, **k):
        calls["build"] += 1
        return real_build(*a, **k)

    def counting_load(*a, **k):
        calls["load_system"] += 1
        return real_load(*a, **k)

    monkeypatch.setattr(build_fmu, "build", counting_build)
    monkeypatch.setattr(system_module, "load_system", counting_load)
    monkeypatch.setattr("cosim.scenario.resolve.load_system", counting_load)
    assert run_cli(["run", "paper", "--stop-time", "0.01", "--no-plot", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["stability"]["stable"] is True  # the design analysis ran on it
    assert calls == {"build": 1, "load_system": 1}


def test_check_resolves_its_system_once(here, monkeypatch, capsys):
    import build_fmu
    from cosim.cli import run_cli

    calls = []
    real_build = build_fmu.build
    monkeypatch.setattr(build_fmu, "build", lambda *a, **k: calls.append(1) or real_build(*a, **k))
    assert run_cli(["check", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["stable"] is True
    assert len(calls) == 1


def _watch_writer_and_resolve(monkeypatch) -> tuple[list, list]:
    """Record the order in which the writer process starts and the system is resolved."""
    import cosim.scenario.resolve as resolve
    from cosim.log import ring as writer_module

    order: list[str] = []
    started: list = []
    real_init, real_resolve = writer_module.WriterProcess.__init__, resolve.resolve_system

    def init(self, *a, **k):
        order.append("writer")
        started.append(self)
        real_init(self, *a, **k)

    def resolve_system(*a, **k):
        order.append("resolve")
        return real_resolve(*a, **k)

    monkeypatch.setattr(writer_module.WriterProcess, "__init__", init)
    monkeypatch.setattr(resolve, "resolve_system", resolve_system)
    return order, started


def test_the_writer_process_starts_before_the_system_is_resolved(here, monkeypatch, capsys):
    """Its start-up (imports) overlaps the checks and the loading of the FMUs; one process."""
    from cosim.cli import run_cli
    from cosim.log.reader import summary_info

    order, started = _watch_writer_and_resolve(monkeypatch)
    assert run_cli(["run", "paper", "--stop-time", "0.05", "--no-plot", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert order == ["writer", "resolve"]
    assert summary["log_writer"]["mode"] == "process"
    assert started[0].proc.poll() == 0  # it wrote the log and left
    info = summary_info(summary["log"])
    assert info["complete"] and info["topics"]["/plant/outputs"] == 51


def test_bad_input_ends_the_early_writer_process(here, monkeypatch, capsys):
    from cosim.cli import run_cli

    order, started = _watch_writer_and_resolve(monkeypatch)
    assert run_cli(["run", "paper", "--set", "attitude.rho=2", "--no-plot"]) == 2
    assert "attitude.rho" in capsys.readouterr().err
    assert len(started) == 1 and started[0].proc.poll() is not None  # no process left behind
    assert not (here / "logs" / "paper.mcap").exists()


@pytest.mark.parametrize("option", [["--log-writer", "inline"], ["--no-log"]])
def test_no_writer_process_where_none_is_used(here, monkeypatch, capsys, option):
    from cosim.cli import run_cli

    order, started = _watch_writer_and_resolve(monkeypatch)
    assert run_cli(["run", "paper", "--stop-time", "0.01", "--no-plot", "--json", *option]) == 0
    assert started == [] and order == ["resolve"]


def test_the_build_stamp_records_fmpys_validation_and_a_run_does_not_repeat_it(fmu_dir, tmp_path, monkeypatch):
    """fmpy validates an FMU when it is built; the stamp says by which fmpy; a run checks the stamp only."""
    import shutil

    import fmpy

    import build_fmu
    from build_fmu import builder

    out = tmp_path / "fmus"
    shutil.copytree(fmu_dir, out, ignore=shutil.ignore_patterns(".build.lock", "cosim-build-*"))
    stamp = json.loads((out / builder.STAMP_FILE).read_text())
    assert stamp["validated"] == {"by": f"fmpy {fmpy.__version__}", "problems": 0}
    validated = []
    monkeypatch.setattr(builder, "check_fmu", lambda path: validated.append(path) or [])
    assert build_fmu.build(out).rebuilt is False and validated == []
    # a stamp from another fmpy (or none) is not trusted: the FMUs are built and validated again
    stamp["validated"]["by"] = "fmpy 0.0.1"
    (out / builder.STAMP_FILE).write_text(json.dumps(stamp))
    assert build_fmu.build(out).rebuilt is True and len(validated) == 4
    assert json.loads((out / builder.STAMP_FILE).read_text())["validated"]["by"] == f"fmpy {fmpy.__version__}"


def test_the_fmus_carry_their_python_compiled(fmu_dir):
    """Each FMU's Python comes with bytecode for the build's Python, valid whatever the unpacked
    files' times (unchecked hash-based .pyc): a run unpacks the FMUs afresh and compiles nothing."""
    import importlib.util
    import zipfile

    for fmu in sorted(Path(fmu_dir).glob("*.fmu")):
        with zipfile.ZipFile(fmu) as z:
            names = set(z.namelist())
            sources = [n for n in names if n.startswith("resources/") and n.endswith(".py")]
            assert sources, fmu.name
            for src in sources:
                pyc = importlib.util.cache_from_source(src)
                assert pyc in names, (fmu.name, src)
                head = z.read(pyc)[:16]
                assert head[:4] == importlib.util.MAGIC_NUMBER
                assert int.from_bytes(head[4:8], "little") == 0b01, (fmu.name, pyc)  # hash-based, unchecked


def test_a_bad_log_writer_setting_is_bad_input(here, monkeypatch, capsys):
    from cosim.cli import run_cli

    monkeypatch.setenv("COSIM_LOG_WRITER", "thread")
    assert run_cli(["run", "paper", "--stop-time", "0.01", "--no-plot"]) == 2
    err = capsys.readouterr().err
    assert "COSIM_LOG_WRITER" in err and "process, inline" in err and "Traceback" not in err


def test_info_neither_looks_up_the_installed_version_nor_imports_the_sweeps(tmp_path):
    """The parser asks for the installed version (importlib.metadata) only for ``--version``, and
    the sweep command imports its package (Dask's client code) only when it runs: tens of
    milliseconds each, which every command paid."""
    log = _small_log(tmp_path / "small.mcap")
    probe = (
        "import contextlib, io, json, sys\n"
        "from cosim.cli import run_cli\n"
        "with contextlib.redirect_stdout(io.StringIO()):\n"
        f"    code = run_cli(['info', {str(log)!r}])\n"
        "print(json.dumps([code, 'importlib.metadata' in sys.modules, 'cosim.sweep' in sys.modules]))\n"
    )
    r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=300)
    assert json.loads(r.stdout.strip().splitlines()[-1]) == [0, False, False], r.stderr
