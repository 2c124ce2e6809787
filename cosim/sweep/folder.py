"""The output folder of a sweep: checked and created before any cluster starts, held by one sweep.

A sweep holds an exclusive ``flock`` on ``DIR/sweep.lock`` while it runs, so that a second sweep
into the same folder is refused at once (two sweeps would run every run twice and the last
writer of results.csv would win). The kernel releases the lock when the process ends, however it
ends (SIGKILL too); a lock file left by a killed sweep is taken over by the next one. The file
says which process holds it, for the refusal's message.
"""

from __future__ import annotations

import fcntl
import json
import os
import sys
import time
from pathlib import Path

from cosim.log.files import lock_holder, reason

from .spec import SweepError

LOCK_FILE = "sweep.lock"


class FolderLock:
    """This process's hold on a sweep's output folder; :meth:`release` when the sweep ends."""

    def __init__(self, folder: Path, fd: int, created: list[Path]):
        self.folder = folder
        self.path = folder / LOCK_FILE
        self._fd: int | None = fd
        self._created = created

    def release(self) -> None:
        """Remove the lock file and close it; remove the folders this sweep created if still empty."""
        if self._fd is None:
            return
        try:
            os.unlink(self.path)  # while still held: a sweep that opened it meanwhile sees another inode
        except OSError:
            pass
        os.close(self._fd)
        self._fd = None
        self._remove_created()

    def _remove_created(self) -> None:
        for d in reversed(self._created):  # deepest first; rmdir leaves a folder with anything in it
            try:
                d.rmdir()
            except OSError:
                break


def _create(folder: Path) -> list[Path]:
    """Create ``folder`` and its missing parents; the ones created, outermost first."""
    missing = []
    d = folder
    while not os.path.lexists(d):
        missing.append(d)
        d = d.parent
    if not d.is_dir():
        what = "a regular file" if d.is_file() else "not a folder"
        raise SweepError("--out", [f"{d} is {what}, not a folder; --out names the folder the sweep writes into"])
    created = []
    for m in reversed(missing):
        try:
            m.mkdir()
        except FileExistsError:
            continue
        except OSError as e:
            raise SweepError("--out", [f"cannot create the folder {m}: {reason(e)}"]) from None
        created.append(m)
    return created


def _cannot_write(folder: Path, path: Path, e: OSError) -> SweepError:
    return SweepError(str(folder), [f"cannot write {path}: {reason(e)}; the sweep writes its results here"])


def _holder(fd: int) -> str:
    """Who holds the lock: what the holder wrote into the file, else what /proc/locks says."""
    try:
        info = json.loads(os.pread(fd, 4096, 0).decode())
        return f"process {int(info['pid'])} ({str(info['command'])[:100]}, started {str(info['started'])[:40]})"
    except (OSError, ValueError, TypeError, KeyError):
        return lock_holder(fd)


def hold(folder: str | Path) -> FolderLock:
    """Create ``folder`` if missing and hold it for this sweep.

    Raises :class:`SweepError` (exit 2) if ``folder`` is not a folder, cannot be created or
    written, or another sweep holds it (the message names that sweep).
    """
    folder = Path(folder)
    created = _create(folder)
    path = folder / LOCK_FILE
    try:
        fd = _lock(folder, path)
        record = {"pid": os.getpid(), "command": " ".join(["cosim", *sys.argv[1:]]), "started": time.strftime("%c")}
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, (json.dumps(record) + "\n").encode(), 0)
        except OSError as e:
            FolderLock(folder, fd, []).release()
            raise _cannot_write(folder, path, e) from None
    except SweepError:
        FolderLock(folder, -1, created)._remove_created()
        raise
    return FolderLock(folder, fd, created)


def _lock(folder: Path, path: Path) -> int:
    """An exclusive, non-blocking flock on ``path`` (opened without following a link)."""
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
        except OSError as e:
            raise _cannot_write(folder, path, e) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(fd)
            os.close(fd)
            raise SweepError(
                str(folder),
                [f"another sweep writes into this folder: {holder}; wait for it to end, or choose another --out"],
            ) from None
        try:
            same = os.stat(path, follow_symlinks=False).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)  # its holder removed it as we opened it: take the new one
