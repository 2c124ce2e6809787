"""Make the pythonfmu binaries load in hosts that are not Python processes (docs/pitfalls.md, pythonfmu 8).

A pythonfmu binary embeds no Python: it calls the Python C API and, on Linux, leaves every
``Py*`` symbol undefined without naming a library that defines them. In a Python host the
running interpreter defines them; a C or C++ host (fmusim, libcosim's ``cosim`` program, the FMI
importer of a modelling tool) fails at ``dlopen`` with ``undefined symbol: _Py_NoneStruct``
unless libpython was preloaded.

:func:`patch_fmu` changes three things in an FMU (nothing else; ``fmpy validate`` sees the same
FMU):

1. every ``binaries/linux64/*.so`` gets a ``DT_NEEDED`` entry on the build's libpython, by its
   soname (``libpython3.11.so.1.0``), so that the dynamic loader brings libpython in with the
   binary (a Python host of that version already has it and reuses it), and a ``DT_RUNPATH``
   on the build's libpython folder (``sysconfig`` ``LIBDIR``), so that the build machine finds
   it without ``LD_LIBRARY_PATH``; ``LD_LIBRARY_PATH`` is still searched first and the default
   folders (``/usr/lib/...``) after it, so another machine finds its own libpython of that
   version;
2. ``resources/_cosim_libpython.py`` (:data:`LIBPYTHON_MODULE`): hosts load FMUs with
   ``RTLD_LOCAL``, so the libpython that came in as the binary's dependency is not in the
   process's global scope, and the interpreter's extension modules (``math``, numpy), which do
   not link libpython either, would fail with ``undefined symbol: PyFloat_Type``; the module
   dlopens the mapped libpython once more with ``RTLD_GLOBAL`` (through ``_imp``: ctypes is an
   extension module itself), which puts it in the global scope; in a Python host it is a no-op;
3. an entry module ``resources/<slave>_native.py`` named in ``resources/slavemodule.txt``
   (which pythonfmu imports first): it runs (2), then serves the slave class of ``<slave>.py``
   unchanged (a subclass with the same name, since pythonfmu finds the class by the text
   ``class X(Fmi2Slave):``).

The binary then starts an interpreter itself (pythonfmu calls ``Py_Initialize`` when none is
running). That interpreter finds its standard library from ``PYTHONHOME``, else from a
``python3`` on ``PATH``, else from libpython's built-in prefix: a host sets ``PYTHONHOME`` to
the build Python's ``sys.base_prefix`` unless that is the first ``python3`` on its ``PATH``.
It imports the FMU's ``resources/`` and whatever ``sys.path`` holds: for the controllers, which
import numpy, scipy and control, ``PYTHONPATH`` names a site-packages folder that has them.

Only Linux binaries are patched, with ``patchelf`` (the ``patchelf`` package on PyPI installs it
beside the Python executable). A Python built without a shared libpython (``--enable-shared``
off, as some distributions' and container images' Pythons are) has no library to name: then
nothing is patched and :func:`unsupported_reason` says why.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import sysconfig
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

#: Where the Linux binaries of an FMI 2.0 FMU are (FMI 2.0, section 2.3).
LINUX_BINARIES = "binaries/linux64/"
SLAVE_MODULE_FILE = "resources/slavemodule.txt"
#: Name of the module (2) of the module docstring; identical in every FMU (docs/pitfalls.md, pythonfmu 4).
LIBPYTHON_MODULE = "_cosim_libpython"
ENTRY_SUFFIX = "_native"

LIBPYTHON_MODULE_TEXT = '''"""Put the process's libpython in the global symbol scope (written by build_fmu/native.py).

A host that is not a Python process loads this FMU's binary with RTLD_LOCAL; the libpython the
binary brought in as a dependency is then invisible to the extension modules the interpreter
loads later (math, numpy), which do not link libpython themselves. dlopen of a library already
loaded, with RTLD_GLOBAL, adds it to the global scope. ctypes is an extension module, so the
dlopen goes through the import machinery (_imp), which fails afterwards only for want of a
PyInit_ function. In a Python host the library is already global and this changes nothing.
"""

import os
import sys


def loaded_libpython():
    """Path of the libpython mapped into this process, or None (a statically linked Python)."""
    try:
        with open("/proc/self/maps") as maps:
            for line in maps:
                fields = line.split()
                if len(fields) >= 6 and os.path.basename(fields[5]).startswith("libpython3"):
                    return fields[5]
    except OSError:
        pass
    return None


def make_global():
    """dlopen the mapped libpython with RTLD_GLOBAL (once per process; no-op without one)."""
    path = loaded_libpython()
    if path is None or not sys.platform.startswith("linux"):
        return
    import _imp
    from importlib.machinery import ModuleSpec

    flags = sys.getdlopenflags()
    sys.setdlopenflags(os.RTLD_NOW | os.RTLD_GLOBAL)
    try:
        _imp.create_dynamic(ModuleSpec("_cosim_libpython_global", None, origin=path))
    except ImportError:
        pass  # "does not define module export function": the dlopen, which is what counts, was done
    finally:
        sys.setdlopenflags(flags)


make_global()
'''

ENTRY_MODULE_TEXT = '''"""Entry module of this FMU (written by build_fmu/native.py): {module}.{cls}, unchanged.

pythonfmu imports the module named in slavemodule.txt; this one first makes the Python C API
visible to extension modules in hosts that are not Python processes ({libpython_module}).
"""

import {libpython_module}  # noqa: F401

from {module} import {cls} as Fmi2Slave  # noqa: E402  pythonfmu looks for "class X(Fmi2Slave):"


class {cls}(Fmi2Slave):
    """{module}.{cls}."""
'''

_CLASS_RE = re.compile(r"^class (\w+)\(\s*Fmi2Slave\s*\)\s*:", re.MULTILINE)  # pythonfmu's own rule


class NativePatchError(RuntimeError):
    """patchelf failed on a binary (the message has its output)."""


@dataclass(frozen=True)
class LibPython:
    """The shared libpython of the Python that runs the build."""

    soname: str  # e.g. libpython3.11.so.1.0, what DT_NEEDED names
    libdir: Path  # the folder that holds it (DT_RUNPATH)
    version: str  # e.g. 3.11

    @property
    def path(self) -> Path:
        return self.libdir / self.soname


@dataclass(frozen=True)
class PatchResult:
    """What :func:`patch_fmu` did to one FMU."""

    fmu: Path
    patched: list[str]  # archive members that were changed
    already: list[str]  # archive members that already named libpython
    skipped_reason: str | None = None  # set when nothing could be done on this platform


def unsupported_reason() -> str | None:
    """Why the binaries cannot be patched here (None when they can)."""
    if not sys.platform.startswith("linux"):
        return f"only Linux binaries are patched (this is {sys.platform})"
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return (
            f"this Python ({sys.executable}, {sys.version.split()[0]}) was built without a shared libpython "
            "(Py_ENABLE_SHARED = 0): there is no library to name; a C host must link or preload a libpython "
            "of the same version itself"
        )
    lib = find_libpython()
    if lib is None:
        soname = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY")
        return f"the shared libpython {soname!r} was not found in LIBDIR {sysconfig.get_config_var('LIBDIR')!r}"
    if patchelf() is None:
        return "patchelf is not installed (pip install patchelf)"
    return None


def find_libpython() -> LibPython | None:
    """The build's shared libpython from ``sysconfig`` (INSTSONAME in LIBDIR), or None."""
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return None
    libdir = sysconfig.get_config_var("LIBDIR")
    if not libdir:
        return None
    for name in (sysconfig.get_config_var("INSTSONAME"), sysconfig.get_config_var("LDLIBRARY")):
        if name and (name.endswith(".so") or ".so." in name):
            if (Path(libdir) / name).exists():
                return LibPython(soname=name, libdir=Path(libdir), version=sysconfig.get_python_version())
    return None


def patchelf() -> str | None:
    """Path of the patchelf program: beside this Python (pip's scripts folder), else on PATH."""
    for folder in (sysconfig.get_path("scripts"), os.path.dirname(sys.executable)):
        candidate = Path(folder) / "patchelf"
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return str(candidate)
    return shutil.which("patchelf")


def _run(args: list[str]) -> str:
    proc = subprocess.run(args, capture_output=True, text=True)
    if proc.returncode != 0:
        raise NativePatchError(
            f"{' '.join(args)} failed ({proc.returncode}): {proc.stderr.strip() or proc.stdout.strip()}"
        )
    return proc.stdout


def needed(binary: str | Path) -> list[str]:
    """The DT_NEEDED entries of an ELF shared library."""
    tool = patchelf()
    if tool is None:
        raise NativePatchError("patchelf is not installed (pip install patchelf)")
    return _run([tool, "--print-needed", str(binary)]).split()


def runpath(binary: str | Path) -> str:
    """The DT_RUNPATH (or DT_RPATH) of an ELF shared library ('' when none)."""
    tool = patchelf()
    if tool is None:
        raise NativePatchError("patchelf is not installed (pip install patchelf)")
    return _run([tool, "--print-rpath", str(binary)]).strip()


def patch_binary(binary: str | Path, lib: LibPython) -> bool:
    """Add DT_NEEDED on ``lib.soname`` and ``lib.libdir`` to the run path; False if already there."""
    tool = patchelf()
    if tool is None:
        raise NativePatchError("patchelf is not installed (pip install patchelf)")
    binary = str(binary)
    if lib.soname in needed(binary):
        return False
    _run([tool, "--add-needed", lib.soname, binary])
    current = [p for p in runpath(binary).split(":") if p]
    if str(lib.libdir) not in current:
        _run([tool, "--set-rpath", ":".join(current + [str(lib.libdir)]), binary])
    return True


def linux_binaries(fmu: str | Path) -> list[str]:
    """Archive members of the FMU's Linux shared libraries."""
    with zipfile.ZipFile(fmu) as z:
        return [n for n in z.namelist() if n.startswith(LINUX_BINARIES) and n.endswith(".so")]


def _entry_files(z: zipfile.ZipFile) -> dict[str, bytes] | None:
    """The resource files (2) and (3) of the module docstring for this FMU, or None if present."""
    module = z.read(SLAVE_MODULE_FILE).decode().strip()
    if module.endswith(ENTRY_SUFFIX):
        return None
    match = _CLASS_RE.search(z.read(f"resources/{module}.py").decode())
    if match is None:
        raise NativePatchError(f"resources/{module}.py has no line 'class X(Fmi2Slave):'")
    entry = module + ENTRY_SUFFIX
    text = ENTRY_MODULE_TEXT.format(module=module, cls=match.group(1), libpython_module=LIBPYTHON_MODULE)
    return {
        SLAVE_MODULE_FILE: entry.encode(),
        f"resources/{entry}.py": text.encode(),
        f"resources/{LIBPYTHON_MODULE}.py": LIBPYTHON_MODULE_TEXT.encode(),
    }


def patch_fmu(fmu: str | Path) -> PatchResult:
    """Make ``fmu`` load in hosts that are not Python processes (the three steps of the module docstring).

    The archive is rewritten in place (through a temporary file, then an atomic rename); every
    other member is copied unchanged; a second call changes nothing. On a platform where this
    cannot be done the FMU is left as it is and the result's ``skipped_reason`` says why.

    Raises
    ------
    NativePatchError
        If patchelf fails on a binary or the FMU is not a pythonfmu FMU.
    """
    fmu = Path(fmu)
    reason = unsupported_reason()
    if reason is not None:
        return PatchResult(fmu, [], [], skipped_reason=reason)
    lib = find_libpython()
    assert lib is not None
    members = linux_binaries(fmu)
    if not members:
        return PatchResult(fmu, [], [], skipped_reason=f"{fmu.name} has no {LINUX_BINARIES}*.so")
    patched, already = [], []
    with tempfile.TemporaryDirectory(prefix="cosim-native-") as tmp, zipfile.ZipFile(fmu) as z:
        if SLAVE_MODULE_FILE not in z.namelist():
            raise NativePatchError(f"{fmu.name} is not a pythonfmu FMU (no {SLAVE_MODULE_FILE})")
        data = _entry_files(z) or {}
        patched += sorted(data)
        for name in members:
            target = Path(tmp) / Path(name).name
            target.write_bytes(z.read(name))
            if patch_binary(target, lib):
                patched.append(name)
                data[name] = target.read_bytes()
            else:
                already.append(name)
        if data:
            partial = fmu.with_suffix(".fmu.partial")
            with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as dst:
                for info in z.infolist():
                    content = data.pop(info.filename, None)
                    dst.writestr(
                        info,
                        content if content is not None else z.read(info.filename),
                        compress_type=info.compress_type,
                    )
                for name, content in data.items():  # new resource files
                    dst.writestr(name, content)
    if patched:
        os.replace(partial, fmu)
    return PatchResult(fmu, patched, already)


def fmu_libpython(fmu: str | Path) -> dict[str, list[str]]:
    """For each Linux binary of ``fmu``: its DT_NEEDED entries that are a libpython."""
    out = {}
    with tempfile.TemporaryDirectory(prefix="cosim-native-") as tmp, zipfile.ZipFile(fmu) as z:
        for name in linux_binaries(fmu):
            target = Path(tmp) / Path(name).name
            target.write_bytes(z.read(name))
            out[name] = [n for n in needed(target) if n.startswith("libpython")]
    return out
