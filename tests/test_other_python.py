"""The FMUs in a host of another Python version: a clean refusal, never a crash or a mix.

The FMI library is compiled for one Python minor version. A host that is a Python program of
another version (fmpy in a virtual environment of Python 3.10, 3.12, 3.13) has its own
libpython in the process; the library checks the running interpreter's version through the C
API before using anything else of it, and then fmi2Instantiate returns NULL with a message that
names both versions and what to do. The host process goes on and exits normally.

The other Pythons are looked for where pyenv and the system put them; where there is none, the
tests say so and skip (the machine this was written on has 3.10, 3.12 and 3.13 beside 3.11).
"""

from __future__ import annotations

import glob
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from build_fmu.builder import SLAVES

from .helpers import unavailable

INSTANTIATE = """
import json, sys
from ctypes import byref
from fmpy import calloc, extract, free, read_model_description
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)
from fmpy.logging import addLoggerProxy

messages = []
def logger(env, name, status, category, message):
    messages.append([status, message.decode()])
callbacks = fmi2CallbackFunctions()
callbacks.logger = fmi2CallbackLoggerTYPE(logger)
callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
addLoggerProxy(byref(callbacks))
out = {}
for path in sys.argv[1:]:
    md = read_model_description(path)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=extract(path),
                    modelIdentifier=md.coSimulation.modelIdentifier, instanceName=md.modelName)
    del messages[:]
    try:
        fmu.instantiate(callbacks=callbacks, loggingOn=True)
        fmu.freeInstance()
        ok = True
    except Exception:
        fmu.freeLibrary()
        ok = False
    out[md.modelName] = {"instantiated": ok, "messages": list(messages)}
print(json.dumps({"version": "%d.%d.%d" % sys.version_info[:3], "fmus": out}))
"""


def other_pythons() -> dict[str, str]:
    """``{"3.12": executable}`` for every Python 3.8+ here whose minor version is not this one's."""
    candidates = glob.glob(os.path.expanduser("~/.pyenv/versions/3.*/bin/python3"))
    candidates += glob.glob("/root/.pyenv/versions/3.*/bin/python3")
    candidates += [p for m in range(8, 16) if (p := shutil.which(f"python3.{m}"))]
    found: dict[str, str] = {}
    for exe in sorted(set(candidates)):
        try:
            v = subprocess.run(
                [exe, "-c", "import sys; print('%d.%d' % sys.version_info[:2])"],
                capture_output=True,
                text=True,
                timeout=30,
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            continue
        if v and v != "{}.{}".format(*sys.version_info[:2]) and tuple(map(int, v.split("."))) >= (3, 8):
            found.setdefault(v, exe)
    return found


OTHERS = other_pythons()


def _nearest_first(versions) -> list:
    """The other versions, the one nearest to this Python's in the quick set, the rest ``slow``."""
    ours = sys.version_info[1]
    ordered = sorted(versions, key=lambda v: (abs(int(v.split(".")[1]) - ours), v))
    return [pytest.param(v, marks=() if i == 0 else pytest.mark.slow) for i, v in enumerate(ordered)]


@pytest.fixture(scope="module", params=_nearest_first(OTHERS) or ["none"])
def host_python(request, venv_with) -> Path:
    """A virtual environment of another Python version with fmpy installed (cached on disk)."""
    if request.param == "none":
        pytest.skip(
            f"no Python other than {sys.version_info[0]}.{sys.version_info[1]} on this machine (looked in ~/.pyenv and PATH)"
        )
    python = venv_with(OTHERS[request.param], ["fmpy"])
    if python is None:
        unavailable(f"pip install fmpy failed for Python {request.param}: {venv_with.error}")
    return python


def _instantiate(python, fmus) -> dict:
    proc = subprocess.run(
        [str(python), "-c", INSTANTIATE, *map(str, fmus)], capture_output=True, text=True, timeout=300, cwd="/"
    )
    assert proc.returncode == 0, f"the host did not exit normally (exit {proc.returncode}):\n{proc.stderr[-3000:]}"
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_a_host_of_another_python_version_is_refused_with_both_versions(host_python, fmu_dir):
    got = _instantiate(host_python, [fmu_dir / f"{m}.fmu" for m in SLAVES])
    ours = "{}.{}".format(*sys.version_info[:2])
    theirs = got["version"]
    assert theirs.rsplit(".", 1)[0] != ours
    assert set(got["fmus"]) == set(SLAVES)
    for model, r in got["fmus"].items():
        assert not r["instantiated"], model
        text = " ".join(m for _, m in r["messages"])
        assert f"runs on Python {ours}" in text and f"runs Python {theirs}" in text, (model, r["messages"])
        assert "rebuild" in text and "host" in text


def test_a_host_of_the_same_python_version_instantiates(fmu_dir):
    got = _instantiate(sys.executable, [fmu_dir / f"{m}.fmu" for m in SLAVES])
    assert all(r["instantiated"] for r in got["fmus"].values()), got
