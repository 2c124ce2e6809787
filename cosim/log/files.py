"""Output files that are never half-replaced: written beside the target, locked, moved into place.

A log ``logs/paper.mcap`` is written as ``logs/paper.mcap.partial`` (same folder, so the final
``os.replace`` is atomic) while its writer holds an exclusive ``flock`` on it. When the writer
finishes, the partial file is fsynced and renamed onto the target, so a finished log is replaced
only by another finished one. A second writer of the same target finds the partial file locked
and fails at once with :class:`LogBusyError`, which names the file and the process holding it.
A killed writer leaves its ``.partial`` file (all complete chunks, readable by ``cosim
recover``); the next writer of the same target moves it aside to ``<stem>.killed-N<suffix>.partial``
(:attr:`LogClaim.moved_aside`, for the command to say where) and never deletes it, unless it is
empty.

Every file the project writes is created by :func:`create_new` (``O_CREAT | O_EXCL |
O_NOFOLLOW``: a new regular file, never a link followed, never an existing file opened) beside its
destination, and moved onto a destination that :func:`check_destination` found absent or a
regular file: a planted link, a device node or a FIFO is refused (:class:`CannotWrite`), also with
``--force``. :func:`write_atomically` does both for a file written in one piece.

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
import stat
import threading
from pathlib import Path

from cosim.util.limits import file_kind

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


def check_destination(path: str | os.PathLike) -> None:
    """Refuse a destination that exists and is not a regular file (a link is not followed).

    Raises :class:`CannotWrite` naming what it is: a symbolic link, a folder, a device node, a
    FIFO, a socket.
    """
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return
    except OSError as e:
        raise CannotWrite(path, reason(e), e.errno) from None
    if not stat.S_ISREG(st.st_mode):
        what = file_kind(st.st_mode)
        raise CannotWrite(path, f"it is {what}, not a regular file; remove it or choose another path", errno.EEXIST)


def create_new(path: str | os.PathLike, flags: int = os.O_WRONLY) -> int:
    """A new regular file at ``path``, opened with ``flags``: ``O_CREAT | O_EXCL | O_NOFOLLOW``.

    Never follows a link and never opens an existing file: raises FileExistsError if anything is
    there (a link, a device, an old file), :class:`CannotWrite` for any other reason.
    """
    try:
        return os.open(path, flags | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC, 0o644)
    except FileExistsError:
        raise
    except OSError as e:
        raise CannotWrite(path, reason(e), e.errno) from None


def create_replacing_stale(path: str | os.PathLike, flags: int = os.O_WRONLY) -> int:
    """:func:`create_new`, after removing a regular file left at ``path`` (a temporary copy a
    killed process left; unlinking never follows a link). Anything else there is refused."""
    try:
        return create_new(path, flags)
    except FileExistsError:
        pass
    check_destination(path)
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass
    except OSError as e:
        raise CannotWrite(path, reason(e), e.errno) from None
    try:
        return create_new(path, flags)
    except FileExistsError:
        raise CannotWrite(path, "another process keeps creating it", errno.EEXIST) from None


def write_atomically(path: str | os.PathLike, data: bytes | str) -> None:
    """Write ``data`` to ``path`` in one piece: beside it as ``<path>.partial`` (created by
    :func:`create_new`), fsynced, renamed onto ``path``; ``path`` must be absent or a regular
    file (:func:`check_destination`). Raises :class:`CannotWrite`."""
    path = Path(path)
    check_destination(path)
    partial = partial_path(path)
    fd = create_replacing_stale(partial)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(partial, path)
    except OSError as e:
        try:
            os.unlink(partial)
        except OSError:
            pass
        raise CannotWrite(path, reason(e), e.errno) from None


def _aside_name(target: Path, n: int) -> Path:
    return target.with_name(f"{target.stem}.killed-{n}{target.suffix}{PARTIAL_SUFFIX}")


def _move_aside(partial: Path, target: Path) -> Path:
    """Rename ``partial`` to the first free ``<stem>.killed-N<suffix>.partial``; never replaces a file."""
    for n in range(1, 10_000):
        aside = _aside_name(target, n)
        try:
            os.link(partial, aside, follow_symlinks=False)  # fails if ``aside`` exists: no clobbering
        except FileExistsError:
            continue
        except OSError as e:
            if e.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.EXDEV, errno.EMLINK):
                raise CannotWrite(target, f"cannot move {partial} aside: {reason(e)}", e.errno) from None
            if os.path.lexists(aside):  # no hard links here: a rename onto a free name
                continue
            try:
                os.rename(partial, aside)
            except OSError as e2:
                raise CannotWrite(target, f"cannot move {partial} aside: {reason(e2)}", e2.errno) from None
            return aside
        try:
            os.unlink(partial)
        except OSError as e:
            raise CannotWrite(target, f"cannot move {partial} aside: {reason(e)}", e.errno) from None
        return aside
    raise CannotWrite(target, f"cannot move {partial} aside: every name up to {_aside_name(target, n)} is taken")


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
        self.moved_aside: Path | None = None  # where a killed run's partial file went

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
        check_destination(target)
        for _ in range(10):
            try:
                fd = create_new(partial, os.O_RDWR)
            except FileExistsError:
                pass
            else:
                # nobody else can have it yet; a writer that opens it next finds the lock
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError as e:
                    os.close(fd)
                    raise CannotWrite(target, reason(e), e.errno) from None
                if _same_file(partial, fd):
                    break
                os.close(fd)
                continue
            self._take_over(target, partial)
        else:  # pragma: no cover - ten lost races in a row
            raise CannotWrite(target, "its partial file keeps changing under this process")
        self.file = os.fdopen(fd, "wb")

    def _take_over(self, target: Path, partial: Path) -> None:
        """A partial file is there: busy (another writer holds its lock), a killed writer's (moved
        aside if it holds anything, removed if empty) or not a regular file (refused)."""
        try:
            fd = os.open(partial, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC)
        except FileNotFoundError:
            return  # gone meanwhile: try again
        except OSError as e:
            if e.errno == errno.ELOOP:
                check_destination(partial)
            raise CannotWrite(target, f"{partial}: {reason(e)}", e.errno) from None
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                check_destination(partial)
                raise CannotWrite(partial, "it is not a regular file; remove it or choose another path")
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise LogBusyError(target, lock_holder(fd)) from None
            except OSError as e:
                raise CannotWrite(target, reason(e), e.errno) from None
            if not _same_file(partial, fd):
                return  # renamed or replaced meanwhile: try again
            if os.fstat(fd).st_size == 0:
                try:
                    os.unlink(partial)  # a killed writer's empty file: nothing to keep
                except FileNotFoundError:
                    pass
                except OSError as e:
                    raise CannotWrite(target, reason(e), e.errno) from None
            else:
                aside = _move_aside(partial, target)
                if self.moved_aside is None:
                    self.moved_aside = aside
        finally:
            os.close(fd)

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


def _same_file(path: Path, fd: int) -> bool:
    """Whether ``path`` still names the file open as ``fd`` (not renamed or replaced meanwhile)."""
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return False
    fst = os.fstat(fd)
    return (st.st_ino, st.st_dev) == (fst.st_ino, fst.st_dev)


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
