"""Bounds on what the project reads: a configuration file is a regular file of bounded size.

Scenario files (TOML), libcosim event files (JSON), system files (.ssd, .ssv) and sweep files
(TOML) are read with :func:`read_config`: a path that is not a regular file (a FIFO, a device
such as ``/dev/zero``, a folder; a link is followed to what it names) is refused at once, and a
file larger than :func:`max_config_bytes` (default 16 MB; ``COSIM_MAX_CONFIG=64M``, ``1G``, a
number of bytes, ``0`` for no cap) is refused after reading at most one byte more than the cap.
Both raise :class:`ConfigFileError` (a ValueError) with one line that says what is wrong and
what would be right (without the path: each reader turns it into its own error, which names the
file; exit 2).
"""

from __future__ import annotations

import os
import re
import stat

DEFAULT_MAX_CONFIG = 16_000_000


class ConfigFileError(ValueError):
    """A configuration file that is not a regular file, or is larger than the cap."""


def parse_size(name: str, raw: str) -> int | None:
    """``16M``, ``1G``, ``500k``, bytes -> bytes (decimal units); ``0`` -> None (no cap)."""
    m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*([kKmMgGtT]?)[bB]?", raw.strip())
    if not m:
        raise ConfigFileError(f"{name}={raw!r} is not a size (e.g. 64M, 1G or a number of bytes)")
    unit = m.group(2).lower()
    return int(float(m.group(1)) * (1000 ** ("kmgt".index(unit) + 1) if unit else 1)) or None


def max_config_bytes() -> int | None:
    """The cap on a configuration file's size [bytes] (``COSIM_MAX_CONFIG``), None if lifted."""
    raw = os.environ.get("COSIM_MAX_CONFIG", "").strip()
    return DEFAULT_MAX_CONFIG if not raw else parse_size("COSIM_MAX_CONFIG", raw)


def file_kind(mode: int) -> str:
    """What a file that is not a regular one is, for messages (``os.lstat(...).st_mode``)."""
    if stat.S_ISLNK(mode):
        return "a symbolic link"
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISFIFO(mode):
        return "a FIFO"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def read_config(path: str | os.PathLike, what: str = "a configuration") -> bytes:
    """The bytes of a configuration file, at most :func:`max_config_bytes` (module docstring).

    Raises ConfigFileError (not a regular file, too large) or OSError (cannot be read).
    """
    cap = max_config_bytes()
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)  # a FIFO does not block here
    try:
        st = os.fstat(fd)  # the file opened, not the name looked at before
        if not stat.S_ISREG(st.st_mode):
            raise ConfigFileError(f"{file_kind(st.st_mode)}, not a regular file; give {what} file")
        if cap is not None and st.st_size > cap:
            raise ConfigFileError(_too_large(path, st.st_size, cap))
        chunks, n = [], 0
        while True:
            part = os.read(fd, 1 << 20 if cap is None else min(1 << 20, cap + 1 - n))
            if not part:
                break
            chunks.append(part)
            n += len(part)
            if cap is not None and n > cap:
                raise ConfigFileError(_too_large(path, n, cap, at_least=True))
        return b"".join(chunks)
    finally:
        os.close(fd)


def _too_large(path, size: int, cap: int, at_least: bool = False) -> str:
    return (
        f"{'more than ' if at_least else ''}{size if not at_least else cap} bytes, above the cap of "
        f"{cap} bytes for a configuration file (set COSIM_MAX_CONFIG, e.g. COSIM_MAX_CONFIG=64M, to allow more)"
    )
