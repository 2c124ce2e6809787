"""Output files that are never half-replaced: written beside the target, locked, moved into place.

A log ``logs/paper.mcap`` is written as ``logs/paper.mcap.partial`` (same folder, so the final
``os.replace`` is atomic) while its writer holds an exclusive ``flock`` on it. When the writer
finishes, the partial file is fsynced and renamed onto the target, so a finished log is replaced
only by another finished one. A second writer of the same target finds the partial file locked
and fails at once with :class:`LogBusyError`, which names the file and the process holding it.
A killed writer leaves its ``.partial`` file (all complete chunks, readable by ``cosim
recover``); the next writer of the same target takes it over.

Life cycle::

    claim(target)        partial opened, locked, truncated (LogBusyError, CannotWrite)
    .file                the binary stream to write
    .commit()            flushed, fsynced, renamed onto the target, unlocked
    .release()           unlocked; the partial file is kept if anything was written, else removed

:func:`claim` returns the claim this process already holds for the same target, so that the
command line can claim a log before the FMUs load (a busy log fails at once) and the recorder
takes the same claim later.
"""

from __future__ import annotations

import errno
import fcntl
import os
import threading
from pathlib import Path

PARTIAL_SUFFIX = ".partial"

_claims: dict[str, LogClaim] = {}
_lock = threading.Lock()


class CannotWrite(OSError):
    """An output path cannot be written; ``str()`` is one line: ``cannot write PATH: reason``."""

    def __init__(self, path: str | os.PathLike, reason: str, errno_: int | None = None):
        self.path = os.fspath(path)
        self.reason = reason
        super().__init__(errno_ or 0, reason)

    def __str__(self) -> str:
        return f"cannot write {self.path}: {self.reason}"


class LogBusyError(CannotWrite):
    """Another process is writing the same log."""

    def __init__(self, path: str | os.PathLike, holder: str):
        self.holder = holder
        super().__init__(path, f"{holder} is writing it (its partial file is locked); wait for it or use another --out")


def partial_path(target: str | os.PathLike) -> Path:
    """Where the log ``target`` is written until it is finished."""
    target = Path(target)
    return target.with_name(target.name + PARTIAL_SUFFIX)


def reason(e: OSError) -> str:
    """The human part of an OSError (``No space left on device``), without the path."""
    return e.strerror or str(e) or type(e).__name__


def lock_holder(fd: int) -> str:
    """``process 1234 (cosim run paper)`` for the process holding a flock on ``fd``'s file (Linux)."""
    st = os.fstat(fd)
    dev = f"{os.major(st.st_dev):02x}:{os.minor(st.st_dev):02x}:{st.st_ino}"
    try:
        with open("/proc/locks") as f:
            for line in f:
                parts = line.split()
                # "1: FLOCK  ADVISORY  WRITE 2375 00:2f:1234 0 EOF"
                if len(parts) >= 6 and parts[1] == "FLOCK" and parts[5] == dev:
                    pid = parts[4]
                    try:
                        with open(f"/proc/{pid}/cmdline", "rb") as c:
                            cmd = c.read().replace(b"\0", b" ").decode(errors="replace").strip()
                    except OSError:
                        cmd = ""
                    return f"process {pid}" + (f" ({_short(cmd)})" if cmd else "")
    except OSError:
        pass
    return "another process"


def _short(cmd: str, n: int = 80) -> str:
    return cmd if len(cmd) <= n else cmd[: n - 3] + "..."


class LogClaim:
    """An exclusive claim on one log target (module docstring); use :func:`claim`."""

    def __init__(self, target: Path):
        self.target = target
        self.partial = partial_path(target)
        self.file = None
        self.committed = False
        self.written = False  # set by the writer once it wrote its first bytes

    def _open(self) -> None:
        target, partial = self.target, self.partial
        if target.is_dir():
            raise CannotWrite(target, "it is a folder", errno.EISDIR)
        try:
            partial.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            blocker = next((p for p in partial.parent.parents if p.exists() and not p.is_dir()), None)
            if partial.parent.exists() and not partial.parent.is_dir():
                blocker = partial.parent
            why = f"{blocker} is a file, not a folder" if blocker is not None else reason(e)
            raise CannotWrite(target, why, e.errno) from None
        for _ in range(10):
            try:
                fd = os.open(partial, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            except OSError as e:
                raise CannotWrite(target, reason(e), e.errno) from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = lock_holder(fd)
                os.close(fd)
                raise LogBusyError(target, holder) from None
            except OSError as e:
                os.close(fd)
                raise CannotWrite(target, reason(e), e.errno) from None
            # the file may have been renamed onto the target (or removed) between open and lock
            try:
                same = os.stat(partial).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        else:  # pragma: no cover - ten lost races in a row
            raise CannotWrite(target, "its partial file keeps changing under this process")
        try:
            os.ftruncate(fd, 0)
        except OSError as e:
            os.close(fd)
            raise CannotWrite(target, reason(e), e.errno) from None
        self.file = os.fdopen(fd, "wb")

    def commit(self) -> None:
        """Flush, fsync and rename the partial file onto the target; then unlock."""
        f = self.file
        if f is None or self.committed:
            return
        try:
            f.flush()
            os.fsync(f.fileno())
            os.replace(self.partial, self.target)
        except OSError as e:
            raise CannotWrite(self.target, reason(e), e.errno) from None
        self.committed = True
        self._close()

    def commit_copy(self, path: str | os.PathLike) -> None:
        """Move ``path`` (a finished copy of the partial file, fsynced) onto the target instead of
        the partial file, which is removed; then unlock."""
        if self.file is None or self.committed:
            return
        try:
            os.replace(path, self.target)
        except OSError as e:
            raise CannotWrite(self.target, reason(e), e.errno) from None
        try:
            os.unlink(self.partial)
        except OSError:
            pass
        self.committed = True
        self._close()

    def release(self) -> None:
        """Give the claim up without committing: keep the partial file if anything was written."""
        if self.file is None:
            return
        try:
            if not self.written and not self.committed:
                try:
                    os.unlink(self.partial)
                except OSError:
                    pass
        finally:
            self._close()

    def _close(self) -> None:
        f, self.file = self.file, None
        with _lock:
            if _claims.get(_key(self.target)) is self:
                del _claims[_key(self.target)]
        if f is not None:
            try:
                f.close()
            except OSError:
                pass  # what could not be written is reported by the writer

    @property
    def active(self) -> bool:
        return self.file is not None


def _key(target: Path) -> str:
    return os.path.abspath(target)


def claim(target: str | os.PathLike) -> LogClaim:
    """Claim ``target`` for writing (or return this process's open claim on it).

    Raises
    ------
    LogBusyError
        If another writer holds it.
    CannotWrite
        If the folder cannot be created or the file cannot be opened.
    """
    target = Path(target)
    with _lock:
        existing = _claims.get(_key(target))
        if existing is not None and existing.active and not existing.written:
            return existing
        c = LogClaim(target)
        c._open()
        _claims[_key(target)] = c
        return c


def release_all() -> None:
    """Release every claim this process still holds (the command line calls it on every exit)."""
    with _lock:
        claims = list(_claims.values())
    for c in claims:
        c.release()
