"""Test helpers (not fixtures)."""

from __future__ import annotations

import importlib
import os
from pathlib import Path

import numpy as np
import pytest

from cosim.core.master import Observer


class SampleCollector(Observer):
    """Keeps every sample: ``data[instance] = (t_ns array, inputs 2-D, outputs 2-D)``."""

    def __init__(self, instances=None):
        self.instances = instances
        self._raw = {}
        self.names = {}

    def start(self, ex):
        for s in ex.slots:
            if self.instances is None or s.name in self.instances:
                self._raw[s.index] = (s.name, [], [], [])
                self.names[s.name] = (list(s.input_names), list(s.output_names))

    def sample(self, ex, slot, t_ns):
        rec = self._raw.get(slot.index)
        if rec is not None:
            rec[1].append(t_ns)
            rec[2].append(slot.inputs.copy())
            rec[3].append(slot.outputs.copy())

    def series(self, instance, name):
        """(t [s], values) of one input or output of an instance."""
        for rec in self._raw.values():
            if rec[0] == instance:
                ins, outs = self.names[instance]
                t = np.array(rec[1]) / 1e9
                if name in outs:
                    return t, np.array(rec[3])[:, outs.index(name)]
                return t, np.array(rec[2])[:, ins.index(name)]
        raise KeyError(instance)

    def count(self, instance):
        for rec in self._raw.values():
            if rec[0] == instance:
                return len(rec[1])
        raise KeyError(instance)


def in_ci() -> bool:
    """True when the tests run in CI (``CI=true``, as .ci/run is run)."""
    return os.environ.get("CI", "").strip().lower() in ("1", "true", "yes")


def unavailable(reason: str) -> None:
    """Skip the test for a missing dependency, tool or platform feature; under CI, fail instead.

    CI installs everything the tests need (.ci/run): there a missing dependency is a broken
    install, and a skip would let the feature go unverified.
    """
    if in_ci():
        pytest.fail(f"CI=true: {reason}", pytrace=False)
    pytest.skip(reason)


def require(module: str, reason: str | None = None):
    """Import ``module``; if it is missing, :func:`unavailable` (skip, or fail under CI)."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        unavailable(reason or f"{module} is not installed ({e}): pip install -e '.[test]'")


def require_compiler() -> str:
    """The C compiler (cc or gcc) that the FMI library and the C hosts are built with."""
    import shutil

    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        unavailable("no C compiler (cc or gcc)")
    return cc


#: The project's C host (it treats FMUs the way fmusim does: load, instantiate, step, free, unload).
C_HOST_SOURCE = Path(__file__).resolve().parent / "c_host" / "fmi2_cycle.c"


def compile_c_host(dest: Path) -> Path:
    """``tests/c_host/fmi2_cycle.c`` compiled into ``dest`` (not linked against libpython)."""
    import subprocess

    exe = Path(dest) / "fmi2_cycle"
    flags = ["-std=c11", "-D_GNU_SOURCE", "-O2", "-Wall", "-Wextra", "-Werror"]
    cmd = [require_compiler(), *flags, "-o", str(exe), str(C_HOST_SOURCE), "-ldl", "-lpthread"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return exe
