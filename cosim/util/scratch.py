"""The per-process temporary folder, and archives extracted into it with a size cap.

Everything a run unpacks (the FMUs, an .ssp archive) goes below one folder,
``<tmp>/cosim-<pid>-XXXX``, created on first use and removed at exit: by ``cosim``'s exit path
(also after errors, signals and an abandoned step) and by ``atexit`` for other callers. Folders
of processes that no longer exist (killed with SIGKILL) are removed when the next one is created.

An archive is extracted only if the uncompressed sizes its directory declares, added to what the
process's folder already holds (the run's other archives), come to at most
:func:`max_extract_bytes` (default 1 GB; ``COSIM_MAX_EXTRACT=2G``, ``500M`` or a number of
bytes changes it, ``0`` lifts the cap). Python's zipfile never writes more than a member's
declared size, so the declared sum bounds what lands on disk.
"""

from __future__ import annotations

import atexit
import os
import re
import shutil
import tempfile
import threading
import zipfile
from pathlib import Path

DEFAULT_MAX_EXTRACT = 1_000_000_000
PREFIX = "cosim-"

_dir: Path | None = None
_lock = threading.Lock()
_owner = 0


class ArchiveTooLarge(ValueError):
    """An archive declares more uncompressed bytes than the cap."""


def max_extract_bytes() -> int | None:
    """The cap on what one archive may expand to [bytes], None if lifted (``COSIM_MAX_EXTRACT=0``)."""
    raw = os.environ.get("COSIM_MAX_EXTRACT", "").strip()
    if not raw:
        return DEFAULT_MAX_EXTRACT
    m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*([kKmMgGtT]?)[bB]?", raw)
    if not m:
        raise ValueError(f"COSIM_MAX_EXTRACT={raw!r} is not a size (e.g. 2G, 500M or a number of bytes)")
    unit = m.group(2).lower()
    value = float(m.group(1)) * (1000 ** ("kmgt".index(unit) + 1) if unit else 1)
    return int(value) or None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _reap_stale(root: Path) -> None:
    """Remove the folders of cosim processes that no longer exist."""
    try:
        entries = list(root.iterdir())
    except OSError:
        return
    for p in entries:
        m = re.fullmatch(rf"{PREFIX}(\d+)-[A-Za-z0-9_]+", p.name)
        if m and p.is_dir() and not _pid_alive(int(m.group(1))):
            shutil.rmtree(p, ignore_errors=True)


def run_dir() -> Path:
    """This process's temporary folder (created on first use, removed at exit)."""
    global _dir, _owner
    with _lock:
        if _dir is None or _owner != os.getpid():  # a forked child gets its own
            root = Path(tempfile.gettempdir())
            _reap_stale(root)
            _dir = Path(tempfile.mkdtemp(prefix=f"{PREFIX}{os.getpid()}-", dir=root))
            _owner = os.getpid()
        return _dir


def subdir(prefix: str) -> Path:
    """A new empty folder below :func:`run_dir`."""
    return Path(tempfile.mkdtemp(prefix=prefix, dir=run_dir()))


def cleanup() -> None:
    """Remove this process's temporary folder (idempotent)."""
    global _dir
    with _lock:
        d, _dir = _dir, None
        if d is not None and _owner == os.getpid():
            shutil.rmtree(d, ignore_errors=True)


atexit.register(cleanup)


def _held_bytes() -> int:
    """Bytes of the files below this process's temporary folder (what it has unpacked and holds)."""
    with _lock:
        d = _dir if _owner == os.getpid() else None
    total = 0
    if d is None:
        return 0
    for root, _, files in os.walk(d):
        for name in files:
            try:
                total += os.lstat(os.path.join(root, name)).st_size
            except OSError:
                pass
    return total


def check_archive(z: zipfile.ZipFile, what: str) -> int:
    """The declared uncompressed size of ``z`` [bytes]; ArchiveTooLarge when it, together with
    what the process already holds unpacked (the other FMUs of the run), is above the cap."""
    total = sum(i.file_size for i in z.infolist())
    cap = max_extract_bytes()
    if cap is None:
        return total
    held = _held_bytes() if total <= cap else 0
    if total + held > cap:
        besides = f" besides the {held / 1e6:.0f} MB this run has unpacked already" if held else ""
        raise ArchiveTooLarge(
            f"{what} would expand to {total / 1e6:.0f} MB{besides}, more than the cap of {cap / 1e6:.0f} MB "
            "for a run (set COSIM_MAX_EXTRACT, e.g. COSIM_MAX_EXTRACT=4G, to allow more)"
        )
    return total


def extract(archive: str | os.PathLike, prefix: str, *, target: str | os.PathLike | None = None) -> Path:
    """Extract ``archive`` into a new folder below :func:`run_dir` (or ``target``), size-capped.

    Raises
    ------
    ArchiveTooLarge
        Above the cap (nothing is extracted).
    zipfile.BadZipFile, OSError
        If the archive cannot be read or the files cannot be written.
    """
    with zipfile.ZipFile(archive) as z:
        check_archive(z, os.fspath(archive))
        dest = Path(target) if target is not None else subdir(prefix)
        z.extractall(dest)
    return dest
