"""Build the four FMUs from ``fmu_src/`` with pythonfmu, validate them, write the system file.

``build(out_dir)`` is what ``cosim build`` runs:

1. hash every source (slave scripts, the bundled packages, this builder, pythonfmu's version);
   if the FMUs and system file in ``out_dir`` were built from the same hash, stop there;
2. build each slave with ``--no-external-tool`` (PITFALLS 3), bundling ``quadmodel`` and
   ``quadfmu`` (identical copies in every FMU, PITFALLS 4); the slaves write units and a complete
   ModelStructure themselves (:meth:`quadfmu.QuadSlave.to_xml`, PITFALLS 1);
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

from . import bridge, native, quadcopter
from .validation import BuildError, validate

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
        bridge.SOURCE,
        Path(bridge.__file__),
        here / "container.py",
        here.parent / "cosim" / "core" / "system.py",
    ]
    return files


def source_hash(bridge_kind: str = "native") -> str:
    """SHA-256 over every file that goes into the FMUs and the system file, pythonfmu's version,
    and which FMI library the FMUs carry (with the native one, also the Python it was built for)."""
    import pythonfmu

    h = hashlib.sha256()
    h.update(f"pythonfmu {pythonfmu.__version__}\n".encode())
    h.update(f"bridge {bridge_kind} {bridge.library_hash() if bridge_kind == 'native' else ''}\n".encode())
    for f in _sources():
        h.update(f.relative_to(FMU_SRC.parent).as_posix().encode() + b"\0")
        h.update(f.read_bytes())
    return h.hexdigest()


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


def _is_current(out_dir: Path, digest: str) -> bool:
    stamp = out_dir / STAMP_FILE
    if not stamp.exists():
        return False
    try:
        recorded = json.loads(stamp.read_text())
    except (OSError, ValueError):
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


def _place_library(model: str, path: Path, kind: str, library: Path | None) -> None:
    if kind == "native":
        try:
            bridge.install(path, library)
        except bridge.BridgeError as e:
            raise BuildError(f"{model}.fmu: {e}") from e
        return
    try:
        patched = native.patch_fmu(path)
    except native.NativePatchError as e:
        raise BuildError(f"{model}.fmu: {e}") from e
    if patched.skipped_reason:
        log.warning("%s.fmu loads only in Python hosts: %s", model, patched.skipped_reason)


def build_slave(script: str | Path, dest: str | Path, project_files=(), *, bridge_kind: str = "auto") -> Path:
    """Build any pythonfmu slave script into an FMU in ``dest`` with the FMI library ``bridge_kind``
    chooses (:func:`choose_bridge`); for test and benchmark FMUs, and users' own slaves."""
    kind = choose_bridge(bridge_kind)
    try:
        path = Path(
            FmuBuilder.build_FMU(
                Path(script), dest=Path(dest), project_files=[Path(p) for p in project_files], needsExecutionTool=False
            )
        )
    except Exception as e:  # pythonfmu raises bare exceptions of many kinds
        raise BuildError(f"pythonfmu could not build {Path(script).name}: {e}") from e
    library = bridge.compile_library() if kind == "native" else None
    _place_library(path.stem, path, kind, library)
    return path


def build(
    out_dir: str | Path | None = None,
    *,
    force: bool = False,
    container: bool = False,
    bridge_kind: str = "auto",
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
    kind = choose_bridge(bridge_kind)
    digest = source_hash(kind)
    fmus = {m: out_dir / f"{m}.fmu" for m in SLAVES}
    system_path = out_dir / SYSTEM_FILE
    with open(out_dir / ".build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not force and _is_current(out_dir, digest):
            if container:
                from .container import ensure_container  # raises ContainerError, a BuildError

                ensure_container(out_dir, announce=announce)
            return BuildResult(out_dir, fmus, system_path, False, digest, kind)
        if announce is not None:
            announce(f"building the FMUs into {out_dir} (missing or their sources changed; a few seconds)")
        with tempfile.TemporaryDirectory(prefix="cosim-build-", dir=out_dir) as tmp:
            tmp = Path(tmp)
            problems = []
            try:
                library = bridge.compile_library() if kind == "native" else None
            except bridge.BridgeError as e:
                raise BuildError(str(e)) from e
            for model, script in SLAVES.items():
                path = _build_one(model, script, tmp)
                _place_library(model, path, kind, library)
                _add_bytecode(path)
                problems += [f"{model}.fmu: {p}" for p in validate(path)]
            if problems:
                raise BuildError("FMU validation failed:\n  " + "\n  ".join(problems))
            for model in SLAVES:
                os.replace(tmp / f"{model}.fmu", fmus[model])
        from cosim.core.system import write_ssd

        write_ssd(quadcopter.system(out_dir), system_path)
        _write_ssp(out_dir / ARCHIVE_FILE, fmus)
        (out_dir / STAMP_FILE).write_text(
            json.dumps(
                {"source_hash": digest, "fmus": sorted(SLAVES), "bridge": kind, "validated": _validation_record(0)},
                indent=2,
            )
        )
        if container:
            from .container import ensure_container

            ensure_container(out_dir, force=True, announce=announce)
    return BuildResult(out_dir, fmus, system_path, True, digest, kind)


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
