"""Standalone FMUs: each carries the CPython runtime its slave runs on.

A standalone FMU runs where no Python is installed (fmusim, libcosim's tools, a modelling tool's
FMI importer, a container's runtime) and needs nothing of the machine but the C library. Beside
the project's FMI library (compiled with ``COSIM_STANDALONE``, :func:`build_fmu.bridge.compile_library`)
``binaries/linux64/`` then holds:

- ``libpythonX.Y.so.1.0``: the building Python's shared libpython, stripped of its symbol
  tables for debugging (the dynamic symbols stay); the library finds it through its run path
  ``$ORIGIN``;
- ``pythonX.Y/lib/pythonXY.zip``: the standard-library modules the slave imports (as sources,
  stored uncompressed so that reading it needs no zlib; the FMU archive compresses it), plus the
  whole ``encodings`` package, which codec look-ups import by name at run time;
- ``pythonX.Y/lib/pythonX.Y/lib-dynload/``: the extension modules the slave imports (they
  cannot be imported from a zip).

Which modules a slave imports is measured, not guessed: :func:`measure` runs the slave from the
FMU's own ``resources/`` in a child process of the building Python started with ``-I -S`` (no
site-packages, no environment), through the calls the FMI library makes (instantiate, setup,
initialization, the value buffers, three steps, terminate) and the formatting of an exception
(which the library does with :mod:`traceback`), and lists the modules then loaded from the
standard library. Modules imported only on paths that measurement does not take are not
carried: the plant imports numpy only when sensor noise or gusts are asked for, and a
standalone plant then fails at initialization with ``No module named 'numpy'`` in a host
without numpy (a Python host with numpy, such as fmpy's, has it).

In a host without an interpreter, the library starts this runtime isolated from the machine
(``PyConfig``: ``home`` set, ``module_search_paths`` the zip and the extension folder,
``site_import = 0``, no environment variables, no user site, no signal handlers, UTF-8 mode),
once per process; later FMUs of the project in the same process share it (libpython is one
library by its soname) and put their own runtime folder first on ``sys.path``. In a Python host
of the same version the host's interpreter is used, as for the lean FMUs.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from pathlib import Path

from cosim.util.cache import made_once

from .validation import BuildError

PLATFORM_DIR = "binaries/linux64/"
VERSION = "{}.{}".format(*sys.version_info[:2])
RUNTIME_DIR = f"{PLATFORM_DIR}python{VERSION}/"
ZIP_MEMBER = f"{RUNTIME_DIR}lib/python{VERSION.replace('.', '')}.zip"
DYNLOAD_DIR = f"{RUNTIME_DIR}lib/python{VERSION}/lib-dynload/"
#: Carried whole: codecs are looked up by name at run time.
WHOLE_PACKAGES = ("encodings",)

MEASURE = r"""
import importlib, json, sys, traceback
resources, module, cls_name = sys.argv[1:4]
sys.path.insert(0, resources)
cls = getattr(importlib.import_module(module), cls_name)
slave = cls(instance_name="measure", resources=resources, visible=False)
slave.setup_experiment(0.0, None, None)
slave.enter_initialization_mode()
slave.exit_initialization_mode()
if hasattr(slave, "fmi2_buffers"):
    slave.fmi2_buffers()
    slave.fmi2_sync()
for n in range(3):
    slave.do_step(n * 1e-3, 1e-3)
slave.terminate()
try:
    raise ValueError("measure")
except ValueError as e:
    "".join(traceback.format_exception(type(e), e, e.__traceback__))
print(json.dumps({name: getattr(m, "__file__", None) for name, m in list(sys.modules.items())}))
"""


def unsupported_reason() -> str | None:
    """Why standalone FMUs cannot be built with this Python (None when they can)."""
    if not sys.platform.startswith("linux"):
        return f"standalone FMUs are built on Linux only (this is {sys.platform})"
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return "this Python has no shared libpython (built without --enable-shared): nothing to carry"
    if shutil.which("strip") is None:
        return "no 'strip' (binutils) to strip libpython"
    return None


def stdlib_dir() -> Path:
    return Path(sysconfig.get_paths()["stdlib"])  # the base installation's, also in a virtual environment


def dynload_dir() -> Path:
    shared = sysconfig.get_config_var("DESTSHARED")
    return Path(shared) if shared else stdlib_dir() / "lib-dynload"


def libpython() -> Path:
    libdir = Path(sysconfig.get_config_var("LIBDIR") or "")
    name = sysconfig.get_config_var("INSTSONAME") or ""
    path = libdir / name
    if not name or not path.exists():
        raise BuildError(f"the shared libpython of this Python was not found ({path})")
    return path


def stripped_libpython(cache: Path) -> Path:
    """The build's libpython stripped (``strip --strip-unneeded``), cached by the original's hash."""
    src = libpython()
    digest = hashlib.sha256(src.read_bytes()).hexdigest()[:16]
    return made_once(
        cache / f"{src.name}-{digest}-stripped",
        lambda tmp: ["strip", "--strip-unneeded", "-o", str(tmp), str(src)],
        lambda proc: BuildError(f"strip failed on {src}: {proc.stderr.strip()}"),
    )


def measure(resources: Path, module: str, cls_name: str) -> tuple[list[Path], list[Path]]:
    """(standard-library sources, extension modules) the slave ``module.cls_name`` in
    ``resources`` loads, run as the FMI library runs it, in an isolated child of this Python."""
    proc = subprocess.run(
        [sys.executable, "-I", "-S", "-c", MEASURE, str(resources), module, cls_name],
        capture_output=True,
        text=True,
        cwd=str(resources),
        env={"PATH": os.environ.get("PATH", "/usr/bin:/bin")},
        timeout=300,
    )
    if proc.returncode != 0:
        raise BuildError(f"measuring the modules of {module} failed:\n{proc.stderr[-3000:]}")
    files = json.loads(proc.stdout.strip().splitlines()[-1])
    lib, dyn = stdlib_dir().resolve(), dynload_dir().resolve()
    sources, extensions = set(), set()
    for f in files.values():
        if not f:
            continue
        p = Path(f).resolve()
        if p.is_relative_to(dyn):
            extensions.add(p)
        elif p.is_relative_to(lib) and p.suffix == ".py" and "site-packages" not in p.parts:
            sources.add(p)
    return sorted(sources), sorted(extensions)


def _stdlib_zip(sources: list[Path]) -> bytes:
    lib = stdlib_dir().resolve()
    files = set(sources)
    for pkg in WHOLE_PACKAGES:
        files |= set((lib / pkg).rglob("*.py"))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as z:
        for f in sorted(files):
            info = zipfile.ZipInfo(f.relative_to(lib).as_posix(), date_time=(1980, 1, 1, 0, 0, 0))
            z.writestr(info, f.read_bytes())
    return buf.getvalue()


def runtime_members(resources: Path, module: str, cls_name: str, cache: Path) -> dict[str, bytes]:
    """Archive name -> content of everything the runtime adds to one FMU."""
    sources, extensions = measure(resources, module, cls_name)
    members = {ZIP_MEMBER: _stdlib_zip(sources)}
    for ext in extensions:
        members[DYNLOAD_DIR + ext.name] = ext.read_bytes()
    lib = stripped_libpython(cache)
    members[PLATFORM_DIR + libpython().name] = lib.read_bytes()
    return members


def add_runtime(fmu: str | Path, cache: Path) -> dict[str, int]:
    """Add the runtime to the pythonfmu FMU ``fmu`` (its library already the standalone one);
    returns the added members' sizes. The archive is rewritten through a temporary file."""
    from .native import _CLASS_RE

    reason = unsupported_reason()
    if reason is not None:
        raise BuildError(f"--standalone: {reason}")
    fmu = Path(fmu)
    with tempfile.TemporaryDirectory(prefix="cosim-standalone-") as tmp:
        with zipfile.ZipFile(fmu) as z:
            z.extractall(tmp)
            names = set(z.namelist())
        if any(n.startswith(RUNTIME_DIR) for n in names):
            raise BuildError(f"{fmu.name} carries a runtime already")
        resources = Path(tmp) / "resources"
        module = (resources / "slavemodule.txt").read_text().strip()
        match = _CLASS_RE.search((resources / f"{module}.py").read_text())
        if match is None:
            raise BuildError(f"{fmu.name}: resources/{module}.py has no line 'class X(Fmi2Slave):'")
        members = runtime_members(resources, module, match.group(1), cache)
    with zipfile.ZipFile(fmu, "a", zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
            info.external_attr = (0o755 if name.endswith(".so") or ".so." in name else 0o644) << 16
            z.writestr(info, data, compress_type=zipfile.ZIP_DEFLATED)  # level 9: 1 % smaller, 4x slower
    return {name: len(data) for name, data in members.items()}


def carries_runtime(fmu: str | Path) -> bool:
    """Whether ``fmu`` is a standalone FMU (it holds a runtime under ``binaries/linux64/``)."""
    with zipfile.ZipFile(fmu) as z:
        return ZIP_MEMBER in z.namelist()
