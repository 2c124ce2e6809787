"""The project's FMI 2.0 library for pythonfmu slaves: compile it, and put it into FMUs.

``cosim_fmi2.c`` beside this file is a complete FMI 2.0 co-simulation library in C that runs any
pythonfmu 0.7 slave (what it guarantees is in its header comment). :func:`compile_library`
compiles it with the platform's C compiler against the Python that runs the build, and caches
the result by the hash of the source, the compiler command and the Python it was built for;
:func:`install` replaces pythonfmu's binary for this platform in an FMU with it, leaving the
binaries for other platforms (pythonfmu's win64 library) as pythonfmu wrote them.

Choices, written down:

- Linux x86_64 only (``binaries/linux64``), the platform this project builds and tests on.
- The library links the build's shared libpython (DT_NEEDED and a run path on its folder), so a C
  host loads it without LD_PRELOAD; it records the build's Python executable, from which an
  interpreter it starts finds its prefix and a virtual environment's site-packages. A Python
  built without a shared libpython still gets a library that works in Python hosts.
- The cache is ``$COSIM_CACHE_DIR`` or ``~/.cache/quadcopter-cosim``; a compile goes to a
  temporary file and is renamed into place, so parallel builds (sweep workers) never see half a
  library.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shlex
import shutil
import sys
import sysconfig
import zipfile
from pathlib import Path

from cosim.util.cache import cache_dir, made_once

SOURCE = Path(__file__).resolve().with_name("cosim_fmi2.c")
PLATFORM_DIR = "binaries/linux64/"
#: The exported symbol that tells this library apart from pythonfmu's (cosim.core.fmi reads it).
VERSION_SYMBOL = "cosim_fmi2_bridge_version"
CHOICES = ("auto", "native", "pythonfmu")


class BridgeError(RuntimeError):
    """The library cannot be compiled or installed (the message says why)."""


def compiler() -> str | None:
    """The C compiler: $CC, else cc, else gcc (None when there is none)."""
    cc = os.environ.get("CC")
    if cc:
        first = shlex.split(cc)[0]
        return cc if shutil.which(first) else None
    return shutil.which("cc") or shutil.which("gcc")


def _libpython() -> Path | None:
    if not sysconfig.get_config_var("Py_ENABLE_SHARED"):
        return None
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    for name in (sysconfig.get_config_var("INSTSONAME"), sysconfig.get_config_var("LDLIBRARY")):
        if name and ".so" in name and (Path(libdir) / name).exists():
            return Path(libdir) / name
    return None


def unsupported_reason() -> str | None:
    """Why the library cannot be compiled here (None when it can)."""
    if not (sys.platform.startswith("linux") and platform.machine() in ("x86_64", "AMD64")):
        return f"the project's FMI library is built for Linux x86_64 only (this is {sys.platform} {platform.machine()})"
    if compiler() is None:
        return "no C compiler (set CC, or install cc/gcc)"
    include = sysconfig.get_paths()["include"]
    if not (Path(include) / "Python.h").exists():
        return f"the Python headers are missing ({include}/Python.h; install the python3-dev package)"
    return None


def build_executable() -> str:
    """The build's Python as the library records it: named by its environment, not by the spelling
    this process was started with.

    ``.venv/bin/python`` and ``.venv/bin/python3`` are one interpreter; what the library needs from
    the name is its folder (an interpreter started from it finds the environment's ``pyvenv.cfg``
    and site-packages there). So the name is ``python3.X`` in the bin folder of the real path of
    ``sys.prefix`` (the environment's folder), and the resolved executable only where that is missing.
    """
    prefix = Path(os.path.realpath(sys.prefix))
    major, minor = sys.version_info[:2]
    for name in (f"python{major}.{minor}", f"python{major}"):
        candidate = prefix / "bin" / name
        if candidate.exists():
            return str(candidate)
    return os.path.realpath(sys.executable)


def python_identity() -> str:
    """The Python a build depends on: its version and the real paths of its prefix and base prefix."""
    base = os.path.realpath(sys.base_prefix)
    prefix = os.path.realpath(sys.prefix)
    return f"{platform.python_version()} at {prefix}" + (f" (on {base})" if base != prefix else "")


def _command(out: Path, standalone: bool = False) -> list[str]:
    include = sysconfig.get_paths()["include"]
    cmd = shlex.split(compiler() or "cc") + [
        "-O2",
        "-std=gnu11",
        "-fPIC",
        "-shared",
        "-fvisibility=hidden",
        "-Wall",
        f"-I{include}",
        f'-DCOSIM_BUILD_EXECUTABLE="{"" if standalone else build_executable()}"',
    ]
    lib = _libpython()
    if standalone:
        if lib is None:
            raise BridgeError("a standalone FMU needs a Python built with a shared libpython (--enable-shared)")
        cmd.append("-DCOSIM_STANDALONE=1")
    elif lib is not None:
        cmd.append(f'-DCOSIM_LIBPYTHON="{lib}"')
    cmd += [str(SOURCE), "-o", str(out)]
    if lib is not None:
        # standalone: the carried libpython beside the library; else the build's, where it is
        rpath = "$ORIGIN" if standalone else str(lib.parent)
        cmd += [f"-L{lib.parent}", f"-l:{lib.name}", f"-Wl,-rpath,{rpath}"]
    return cmd + ["-ldl", "-lpthread"]


def library_hash(standalone: bool = False) -> str:
    """Hash of what the library is made of: source, compile command (with the recorded executable),
    the Python's full version and its prefix (:func:`python_identity`)."""
    h = hashlib.sha256(SOURCE.read_bytes())
    h.update(" ".join(_command(Path("OUT"), standalone)).encode())
    h.update(sys.version.encode())
    h.update(python_identity().encode())
    return h.hexdigest()[:16]


def compile_library(out_dir: Path | None = None, *, standalone: bool = False) -> Path:
    """The compiled library for this Python, from the cache or compiled now.

    ``standalone``: the variant for FMUs that carry their runtime (:mod:`build_fmu.standalone`):
    it finds libpython beside itself and, in a host without an interpreter, starts the runtime
    the FMU carries, isolated from the machine's Python settings.

    Raises
    ------
    BridgeError
        If it cannot be compiled here (:func:`unsupported_reason`) or the compiler fails.
    """
    reason = unsupported_reason()
    if reason is not None:
        raise BridgeError(reason)
    folder = Path(out_dir) if out_dir is not None else cache_dir()
    return made_once(
        folder / f"cosim_fmi2-{'standalone-' if standalone else ''}{library_hash(standalone)}.so",
        lambda tmp: _command(tmp, standalone),
        lambda proc: BridgeError(f"compiling {SOURCE.name} failed:\n{proc.stderr.strip() or proc.stdout.strip()}"),
    )


def install(fmu: str | Path, library: Path) -> str:
    """Put ``library`` into ``fmu`` as its Linux binary; returns the archive member it wrote.

    The archive is rewritten through a temporary file and an atomic rename; every other member
    is copied unchanged.
    """
    fmu = Path(fmu)
    from fmpy import read_model_description

    md = read_model_description(str(fmu), validate=False)
    if md.coSimulation is None:
        raise BridgeError(f"{fmu.name} has no co-simulation interface")
    member = f"{PLATFORM_DIR}{md.coSimulation.modelIdentifier}.so"
    partial = fmu.with_name(fmu.name + ".partial")
    with zipfile.ZipFile(fmu) as src, zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as dst:
        if "resources/slavemodule.txt" not in src.namelist():
            raise BridgeError(f"{fmu.name} is not a pythonfmu FMU (no resources/slavemodule.txt)")
        for info in src.infolist():
            if info.filename == member:
                continue
            dst.writestr(info, src.read(info.filename), compress_type=info.compress_type)
        dst.write(library, member)
    os.replace(partial, fmu)
    return member


def fmu_uses_native(fmu: str | Path) -> bool:
    """Whether ``fmu``'s Linux binary is this project's library (reads the file, loads nothing)."""
    with zipfile.ZipFile(fmu) as z:
        for name in z.namelist():
            if name.startswith(PLATFORM_DIR) and name.endswith(".so"):
                return VERSION_SYMBOL.encode() in z.read(name)
    return False
