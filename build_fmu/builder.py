"""Build the four FMUs from ``fmu_src/`` with pythonfmu, validate them, write the system file.

``build(out_dir)`` is what ``cosim build`` runs:

1. hash every source (slave scripts, the bundled packages, this builder, pythonfmu's version);
   if the FMUs and system file in ``out_dir`` were built from the same hash, stop there;
2. build each slave with ``--no-external-tool`` (docs/pitfalls.md, pythonfmu 3), bundling ``quadmodel`` and
   ``quadfmu``; the slaves write units and a complete ModelStructure themselves
   (:meth:`quadfmu.QuadSlave.to_xml`, docs/pitfalls.md, pythonfmu 1); then give every module the FMU carries (the
   slave, ``quadmodel``, ``quadfmu``, pythonfmu's copy of itself) a name keyed by its content
   (:mod:`build_fmu.isolate`), so that FMUs in one process, and the installed project, never
   stand in for each other's code;
3. put the project's own FMI library (:mod:`build_fmu.bridge`, compiled once per Python and
   cached) in place of pythonfmu's Linux binary (``bridge="native"``); without a C compiler
   (``bridge="auto"`` warns and falls back) or with ``bridge="pythonfmu"``, keep pythonfmu's
   binary and make it load in hosts that are not Python processes (a DT_NEEDED entry on the
   build's libpython and two resource modules, :mod:`build_fmu.native`); pythonfmu's binaries
   for other platforms (win64) stay as they are either way;
4. validate each FMU with fmpy's validator and fail on any problem (the stamp records which
   fmpy validated them; a run does not validate again);
5. write ``quadcopter.ssd`` beside the FMUs, and ``quadcopter.ssp`` (the same system as an SSP
   archive with the FMUs under ``resources/``);
6. with ``container=True``, also ``QuadcopterSystem.fmu``: the four FMUs and their connections
   in one FMU (:mod:`build_fmu.container`), validated like the others.

Builds go to a temporary folder and are moved into place, under a file lock, so that parallel
callers (sweep workers) never see a half-written FMU.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

from pythonfmu.builder import FmuBuilder  # import early: loaded FMUs put their own copy first on sys.path

from . import bridge, isolate, native, quadcopter, standalone
from .validation import BuildError, check_fmu

FMU_SRC = Path(__file__).resolve().parent.parent / "fmu_src"
SLAVES = {
    "Trajectory": "trajectory_fmu.py",
    "PostureController": "posture_fmu.py",
    "AttitudeController": "attitude_fmu.py",
    "QuadcopterPlant": "plant_fmu.py",
}
BUNDLED_PACKAGES = ("quadmodel", "quadfmu")
SYSTEM_FILE = "quadcopter.ssd"
ARCHIVE_FILE = "quadcopter.ssp"
STAMP_FILE = "build-stamp.json"

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BuildResult:
    """What :func:`build` produced."""

    out_dir: Path
    fmus: dict[str, Path]
    system: Path
    rebuilt: bool
    source_hash: str
    bridge: str = "native"  # the FMI library in the Linux binaries: native or pythonfmu
    standalone: bool = False  # the FMUs carry their CPython runtime


def default_out_dir() -> Path:
    """Where ``cosim run`` looks for FMUs: $COSIM_FMU_DIR, else ``build/fmus`` in the source tree."""
    env = os.environ.get("COSIM_FMU_DIR")
    return Path(env) if env else FMU_SRC.parent / "build" / "fmus"


def _sources() -> list[Path]:
    if not FMU_SRC.is_dir():
        raise BuildError(
            f"FMU sources not found at {FMU_SRC}: install the project from its repository (pip install -e .)"
        )
    files = [FMU_SRC / s for s in SLAVES.values()]
    for pkg in BUNDLED_PACKAGES:
        files += sorted(p for p in (FMU_SRC / pkg).rglob("*.py"))
    here = Path(__file__).resolve().parent
    files += [
        Path(__file__),
        Path(quadcopter.__file__),
        here / "native.py",
        here / "isolate.py",
        here / "standalone.py",
        bridge.SOURCE,
        Path(bridge.__file__),
        here / "container.py",
        here.parent / "cosim" / "core" / "system.py",
    ]
    return files


def build_inputs(bridge_kind: str = "native", standalone_fmus: bool = False) -> dict:
    """What the FMUs are built from: pythonfmu's version, the FMI library they carry (with the
    native one, its hash), whether they carry their runtime (then also the libpython they carry),
    the Python (version and real prefix, never the spelling of its executable's path) and the
    SHA-256 of every source file."""
    import pythonfmu

    runtime = ""
    if standalone_fmus:
        lib = standalone.libpython()
        runtime = f"{sys.version} {lib} {lib.stat().st_mtime_ns}"
    return {
        "pythonfmu": pythonfmu.__version__,
        "bridge": bridge_kind,
        "library": bridge.library_hash(standalone_fmus) if bridge_kind == "native" else "",
        "standalone": runtime,
        "python": bridge.python_identity(),
        "files": {
            f.relative_to(FMU_SRC.parent).as_posix(): hashlib.sha256(f.read_bytes()).hexdigest() for f in _sources()
        },
    }


def source_hash(bridge_kind: str = "native", standalone_fmus: bool = False) -> str:
    """SHA-256 over :func:`build_inputs`: every file that goes into the FMUs and the system file,
    pythonfmu's version, the FMI library the FMUs carry, their runtime and the Python they are
    built for."""
    return hashlib.sha256(json.dumps(build_inputs(bridge_kind, standalone_fmus), sort_keys=True).encode()).hexdigest()


def _why_stale(out_dir: Path, inputs: dict) -> str:
    """Why the FMUs in ``out_dir`` are rebuilt, in a few words (its stamp against ``inputs``)."""
    files = [f"{m}.fmu" for m in SLAVES] + [SYSTEM_FILE, ARCHIVE_FILE]
    missing = [f for f in files if not (out_dir / f).exists()]
    try:
        recorded = json.loads((out_dir / STAMP_FILE).read_text())
    except (OSError, ValueError):
        recorded = None
    if recorded is None or len(missing) == len(files):
        return "not built yet" if len(missing) == len(files) else f"{STAMP_FILE} is missing or unreadable"
    old = recorded.get("inputs")
    reasons = [f"{', '.join(missing)} {'is' if len(missing) == 1 else 'are'} missing"] if missing else []
    if not isinstance(old, dict):
        return "; ".join(reasons + ["built by an earlier version of the builder"])
    if old.get("bridge") != inputs["bridge"]:
        reasons.append(f"the FMI library changed ({old.get('bridge')} -> {inputs['bridge']})")
    elif old.get("library") != inputs["library"]:
        reasons.append("the project's FMI library changed")
    if old.get("standalone", "") != inputs["standalone"]:
        reasons.append("the runtime the FMUs carry changed" if inputs["standalone"] else "no runtime carried now")
    if old.get("pythonfmu") != inputs["pythonfmu"]:
        reasons.append(f"pythonfmu changed ({old.get('pythonfmu')} -> {inputs['pythonfmu']})")
    if old.get("python") != inputs["python"]:
        reasons.append(f"the Python changed ({old.get('python')} -> {inputs['python']})")
    before, now = old.get("files") or {}, inputs["files"]
    changed = [f"{f} changed" for f in now if f in before and before[f] != now[f]]
    changed += [f"{f} is new" for f in now if f not in before] + [f"{f} is gone" for f in before if f not in now]
    if len(changed) > 3:
        changed = changed[:3] + [f"{len(changed) - 3} more source files changed"]
    reasons += changed
    return "; ".join(reasons) or "the build's inputs changed"


#: The prefix of a build's temporary folder in the destination (removed when the build ends).
BUILD_TMP_PREFIX = "cosim-build-"


def _remove_killed_builds(out_dir: Path) -> None:
    """Remove the temporary folders that killed builds left in ``out_dir``; called with the
    destination's build lock held, so that no build of this process or another is using them."""
    import shutil

    for d in out_dir.iterdir():
        if d.name.startswith(BUILD_TMP_PREFIX) and d.is_dir() and not d.is_symlink():
            shutil.rmtree(d, ignore_errors=True)


def _build_one(model: str, script: str, dest: Path) -> Path:
    project = [FMU_SRC / p for p in BUNDLED_PACKAGES]
    added = str(FMU_SRC) not in sys.path
    if added:
        sys.path.insert(0, str(FMU_SRC))
    try:
        path = FmuBuilder.build_FMU(FMU_SRC / script, dest=dest, project_files=project, needsExecutionTool=False)
    except Exception as e:  # pythonfmu raises bare exceptions of many kinds
        raise BuildError(f"pythonfmu could not build {model} from {script}: {e}") from e
    finally:
        if added:
            sys.path.remove(str(FMU_SRC))
    path = Path(path)
    if path.name != f"{model}.fmu":
        raise BuildError(f"{script} produced {path.name}, expected {model}.fmu")
    import zipfile

    with zipfile.ZipFile(path) as z:
        if not any(n.startswith("binaries/") and n.endswith((".so", ".dll", ".dylib")) for n in z.namelist()):
            # happens when the process already ran a pythonfmu FMU: the FMU's resources/ (with
            # its own pythonfmu copy, without binaries) came first on sys.path
            raise BuildError(
                f"{model}.fmu has no binaries: pythonfmu was imported from {_pythonfmu_origin()}; "
                "build in a process that has not loaded FMUs yet"
            )
    isolate.key_modules(path)
    return path


def _add_bytecode(fmu: Path) -> None:
    """Put bytecode of every Python file under ``resources/`` into ``fmu``, for the build's Python.

    A host unpacks an FMU into a fresh folder for each process, so without it every run
    compiles the Python it imports from there: in ``cosim run`` the four slave scripts (their
    packages are the host's copies, already imported), in other hosts (fmpy, fmusim) every
    module under ``resources/``, about twenty per FMU. The ``.pyc`` files
    are unchecked hash-based (PEP 552): valid whatever times the unpacked files get, which is
    right for an archive whose sources never change; another Python ignores them (its own cache
    tag) and compiles as before.
    """
    import importlib.util
    import py_compile
    import zipfile

    partial = fmu.with_name(fmu.name + ".partial")
    with tempfile.TemporaryDirectory(prefix="cosim-pyc-") as tmp, zipfile.ZipFile(fmu) as src:
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as dst:
            for info in src.infolist():
                data = src.read(info.filename)
                dst.writestr(info, data, compress_type=info.compress_type)
                if not (info.filename.startswith("resources/") and info.filename.endswith(".py")):
                    continue
                source = Path(tmp) / info.filename
                source.parent.mkdir(parents=True, exist_ok=True)
                source.write_bytes(data)
                compiled = Path(tmp) / "out.pyc"
                py_compile.compile(
                    str(source),
                    cfile=str(compiled),
                    dfile=info.filename,
                    doraise=True,
                    invalidation_mode=py_compile.PycInvalidationMode.UNCHECKED_HASH,
                )
                dst.write(compiled, importlib.util.cache_from_source(info.filename))
    os.replace(partial, fmu)


def _pythonfmu_origin() -> str:
    import pythonfmu

    return str(Path(pythonfmu.__file__).parent)


def _recorded(out_dir: Path) -> dict:
    """The build stamp of ``out_dir`` ({} when there is none or it cannot be read)."""
    try:
        recorded = json.loads((out_dir / STAMP_FILE).read_text())
    except (OSError, ValueError):
        return {}
    return recorded if isinstance(recorded, dict) else {}


def _is_current(out_dir: Path, digest: str) -> bool:
    recorded = _recorded(out_dir)
    if not recorded:
        return False
    files = [out_dir / f"{m}.fmu" for m in SLAVES] + [out_dir / SYSTEM_FILE, out_dir / ARCHIVE_FILE]
    return (
        recorded.get("source_hash") == digest
        and recorded.get("validated") == _validation_record(0)
        and all(f.exists() for f in files)
    )


def _validation_record(problems: int) -> dict:
    """What the stamp says of fmpy's validation at the build: which fmpy, how many problems.

    fmpy's validator (schema, every variable name with its grammar, ModelStructure, units) runs
    when the FMUs are built, never at a run: a run trusts a stamp of the same sources validated
    by the same fmpy (another fmpy version builds and validates again).
    """
    import fmpy

    return {"by": f"fmpy {fmpy.__version__}", "problems": problems}


def choose_bridge(kind: str = "auto") -> str:
    """``native`` or ``pythonfmu``: which FMI library the FMUs get (``auto``: native when it can be built).

    Raises
    ------
    BuildError
        For ``native`` where the library cannot be compiled, or an unknown choice.
    """
    if kind not in bridge.CHOICES:
        raise BuildError(f"bridge {kind!r} is not one of {', '.join(bridge.CHOICES)}")
    if kind == "pythonfmu":
        return kind
    reason = bridge.unsupported_reason()
    if reason is None:
        return "native"
    if kind == "native":
        raise BuildError(f"--bridge native: the project's FMI library cannot be built here: {reason}")
    log.warning("keeping pythonfmu's FMI library in the FMUs (use --bridge pythonfmu to say so): %s", reason)
    return "pythonfmu"


def _place_library(model: str, path: Path, kind: str, library: Path | None, standalone_fmu: bool = False) -> None:
    if kind == "native":
        try:
            bridge.install(path, library)
        except bridge.BridgeError as e:
            raise BuildError(f"{model}.fmu: {e}") from e
        if standalone_fmu:
            standalone.add_runtime(path, bridge.cache_dir())
        return
    try:
        patched = native.patch_fmu(path)
    except native.NativePatchError as e:
        raise BuildError(f"{model}.fmu: {e}") from e
    if patched.skipped_reason:
        log.warning("%s.fmu loads only in Python hosts: %s", model, patched.skipped_reason)


def build_slave(
    script: str | Path, dest: str | Path, project_files=(), *, bridge_kind: str = "auto", standalone_fmu: bool = False
) -> Path:
    """Build any pythonfmu slave script into an FMU in ``dest`` with the FMI library ``bridge_kind``
    chooses (:func:`choose_bridge`), carrying its runtime with ``standalone_fmu``
    (:mod:`build_fmu.standalone`); for test and benchmark FMUs, and users' own slaves."""
    kind = _choose(bridge_kind, standalone_fmu)
    try:
        path = Path(
            FmuBuilder.build_FMU(
                Path(script), dest=Path(dest), project_files=[Path(p) for p in project_files], needsExecutionTool=False
            )
        )
    except Exception as e:  # pythonfmu raises bare exceptions of many kinds
        raise BuildError(f"pythonfmu could not build {Path(script).name}: {e}") from e
    isolate.key_modules(path)
    library = bridge.compile_library(standalone=standalone_fmu) if kind == "native" else None
    _place_library(path.stem, path, kind, library, standalone_fmu)
    return path


def _choose(bridge_kind: str, standalone_fmus: bool) -> str:
    if not standalone_fmus:
        return choose_bridge(bridge_kind)
    if bridge_kind == "pythonfmu":
        raise BuildError("--standalone needs the project's FMI library: it cannot be combined with --bridge pythonfmu")
    reason = bridge.unsupported_reason() or standalone.unsupported_reason()
    if reason is not None:
        raise BuildError(f"--standalone: {reason}")
    return "native"


def build(
    out_dir: str | Path | None = None,
    *,
    force: bool = False,
    container: bool = False,
    bridge_kind: str = "auto",
    standalone_fmus: bool | None = None,
    announce=None,
) -> BuildResult:
    """Build, validate and place the four FMUs and ``quadcopter.ssd`` in ``out_dir``.

    Parameters
    ----------
    out_dir : path, optional
        Destination folder (default :func:`default_out_dir`).
    force : bool
        Rebuild even when the sources did not change.
    container : bool
        Also build ``QuadcopterSystem.fmu``, the closed loop as one FMU (:mod:`build_fmu.container`),
        if it is missing or older than the FMUs.
    bridge_kind : {"auto", "native", "pythonfmu"}
        The FMI library in the FMUs' Linux binaries (:func:`choose_bridge`).
    standalone_fmus : bool, optional
        FMUs that carry their CPython runtime (:mod:`build_fmu.standalone`), with the project's
        FMI library; they run in hosts where no Python is installed. None (the default): as
        ``out_dir`` was last built (lean FMUs for a new folder), so that ``cosim run`` keeps
        a folder built with ``cosim build --standalone`` standalone.
    announce : callable, optional
        ``announce(message)`` just before the FMUs are (re)built, so that a command line can say
        why it is busy; not called when they are up to date.

    Raises
    ------
    BuildError
        If a build fails or an FMU does not validate (every problem is listed).
    """
    out_dir = Path(out_dir) if out_dir is not None else default_out_dir()
    out_dir.mkdir(parents=True, exist_ok=True)
    recorded = _recorded(out_dir)
    if standalone_fmus is None:
        standalone_fmus = recorded.get("standalone", False) is True
    if bridge_kind == "auto" and recorded.get("requested") == "pythonfmu" and not standalone_fmus:
        bridge_kind = "pythonfmu"  # built with --bridge pythonfmu: a later build keeps that library
    kind = _choose(bridge_kind, standalone_fmus)
    inputs = build_inputs(kind, standalone_fmus)
    digest = hashlib.sha256(json.dumps(inputs, sort_keys=True).encode()).hexdigest()
    fmus = {m: out_dir / f"{m}.fmu" for m in SLAVES}
    system_path = out_dir / SYSTEM_FILE
    with open(out_dir / ".build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        _remove_killed_builds(out_dir)
        if not force and _is_current(out_dir, digest):
            if container:
                from .container import ensure_container  # raises ContainerError, a BuildError

                ensure_container(out_dir, announce=announce)
            return BuildResult(out_dir, fmus, system_path, False, digest, kind, standalone_fmus)
        if announce is not None:
            why = "--force" if force else _why_stale(out_dir, inputs)
            announce(f"building the FMUs into {out_dir} ({why}; a few seconds)")
        with tempfile.TemporaryDirectory(prefix=BUILD_TMP_PREFIX, dir=out_dir) as tmp:
            tmp = Path(tmp)
            problems = []
            try:
                library = bridge.compile_library(standalone=standalone_fmus) if kind == "native" else None
            except bridge.BridgeError as e:
                raise BuildError(str(e)) from e
            for model, script in SLAVES.items():
                path = _build_one(model, script, tmp)
                _place_library(model, path, kind, library, standalone_fmus)
                _add_bytecode(path)
                problems += [f"{model}.fmu: {p}" for p in check_fmu(path)]
            if problems:
                raise BuildError("FMU validation failed:\n  " + "\n  ".join(problems))
            for model in SLAVES:
                os.replace(tmp / f"{model}.fmu", fmus[model])
        from cosim.core.system import write_ssd

        write_ssd(quadcopter.system(out_dir), system_path)
        _write_ssp(out_dir / ARCHIVE_FILE, fmus)
        (out_dir / STAMP_FILE).write_text(
            json.dumps(
                {
                    "source_hash": digest,
                    "fmus": sorted(SLAVES),
                    "bridge": kind,
                    "requested": bridge_kind,
                    "standalone": standalone_fmus,
                    "inputs": inputs,
                    "validated": _validation_record(0),
                },
                indent=2,
            )
        )
        if container:
            from .container import ensure_container

            ensure_container(out_dir, force=True, announce=announce)
    return BuildResult(out_dir, fmus, system_path, True, digest, kind, standalone_fmus)


def _write_ssp(path: Path, fmus: dict[str, Path]) -> None:
    """The system as an SSP archive: SystemStructure.ssd at the root, the FMUs under resources/."""
    import zipfile

    from cosim.core.system import write_ssd

    with tempfile.TemporaryDirectory() as tmp:
        ssd = write_ssd(quadcopter.system(path.parent), Path(tmp) / "SystemStructure.ssd", source_prefix="resources/")
        partial = path.with_suffix(".ssp.partial")
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as z:
            z.write(ssd, "SystemStructure.ssd")
            for fmu in fmus.values():
                z.write(fmu, f"resources/{fmu.name}")
        os.replace(partial, path)
