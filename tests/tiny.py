"""Building the tiny test FMUs (``tests/tiny_fmus/``), and reusing them between mutmut's mutants.

A normal test session builds every tiny FMU afresh with pythonfmu. Under mutmut
(``MUTANT_UNDER_TEST`` set) each mutant is its own pytest session, so the same FMUs would be
built again for each of the master's ~1,900 mutants (about 2 s each on this machine): there
they are built once into ``.tiny_fmu_cache/`` of the working folder (``mutants/``) and copied
into the test's folder from there; the cache holds each build in a folder
named by the SHA-256 of everything the build reads (the script, the bundled files, the
builder and its C library's sources), and reused while those are unchanged. The master and
wiring (the modules a master mutant changes) are not part of an FMU, so the cached FMUs are
exactly what a fresh build would give.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
TINY = HERE / "tiny_fmus"
QUADFMU = HERE.parent / "fmu_src" / "quadfmu"


def _files(path: Path):
    if path.is_dir():
        yield from sorted(p for p in path.rglob("*") if p.is_file() and "__pycache__" not in p.parts)
    else:
        yield path


def build_key(script: Path, project_files, bridge_kind: str) -> str:
    """The SHA-256 of the build's inputs: file names and contents, and the bridge kind."""
    import build_fmu  # not copied into mutants/: the installed one, wherever it is

    digest = hashlib.sha256(bridge_kind.encode())
    for root in (Path(script), *map(Path, project_files), Path(build_fmu.__file__).parent):
        for f in _files(root):
            digest.update(str(f.relative_to(root.parent)).encode() + b"\0")
            digest.update(f.read_bytes())
    return digest.hexdigest()


def under_mutmut() -> bool:
    return os.environ.get("MUTANT_UNDER_TEST") is not None


def build_tiny(script: str | Path, dest: str | Path, project_files=(), *, bridge_kind: str = "auto") -> Path:
    """``build_fmu.build_slave`` of ``script`` into ``dest``; under mutmut from the cache."""
    from build_fmu import build_slave

    script = Path(script)
    if not under_mutmut():
        return build_slave(script, dest, project_files, bridge_kind=bridge_kind)
    cache = Path.cwd() / ".tiny_fmu_cache"
    cache.mkdir(exist_ok=True)
    entry = cache / build_key(script, project_files, bridge_kind)
    if not entry.is_dir():
        # Built aside and renamed into place: mutants that run side by side never see half a build.
        scratch = Path(tempfile.mkdtemp(dir=cache, prefix=".build-"))
        build_slave(script, scratch, project_files, bridge_kind=bridge_kind)
        try:
            scratch.rename(entry)
        except OSError:  # another mutant finished the same build first
            shutil.rmtree(scratch, ignore_errors=True)
    (fmu,) = entry.glob("*.fmu")
    return Path(shutil.copy2(fmu, Path(dest) / fmu.name))
