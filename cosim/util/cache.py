"""The project's cache of compiled things (the FMI library, the compiled tick loop, the log's
row filler, stripped runtimes): where it is, how an entry is made so that a reader never sees
half of one, and how a C source of the project becomes a cached shared library.
"""

from __future__ import annotations

import hashlib
import os
import shlex
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path


def cache_dir() -> Path:
    """``$COSIM_CACHE_DIR``, else ``~/.cache/quadcopter-cosim``."""
    env = os.environ.get("COSIM_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "quadcopter-cosim"


def made_once(
    target: Path, command: Callable[[Path], list[str]], failed: Callable[[subprocess.CompletedProcess], Exception]
) -> Path:
    """``target`` as it is, else made now by running ``command(tmp)``, which writes a temporary
    file beside it that is renamed onto ``target`` once complete: processes that make the same
    entry at once each rename a whole file, and a killed one leaves no entry. Raises
    ``failed(process)`` when the command fails (the temporary file is removed)."""
    if target.exists():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name.split('-')[0]}-", suffix=target.suffix, dir=target.parent)
    os.close(fd)
    try:
        proc = subprocess.run(command(Path(tmp)), capture_output=True, text=True)
        if proc.returncode != 0:
            raise failed(proc)
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target


def compiler() -> list[str] | None:
    """The platform's C compiler: ``$CC`` (None when it names no program), else ``cc``, else ``gcc``."""
    cc = os.environ.get("CC")
    if cc:
        parts = shlex.split(cc)
        return parts if parts and shutil.which(parts[0]) else None
    found = shutil.which("cc") or shutil.which("gcc")
    return [found] if found else None


#: the flags of the project's small C libraries (no fused multiply-add: the same last bit as Python)
C_FLAGS = ("-O2", "-std=gnu11", "-fPIC", "-shared", "-fvisibility=hidden", "-ffp-contract=off", "-Wall")


def compiled(source: Path, name: str) -> Path:
    """``source`` compiled into the cache as ``<name>-<hash>.so`` (the hash of the source and the
    command), or the entry already there; OSError with the reason when it cannot be."""
    cc = compiler()
    if cc is None:
        env = os.environ.get("CC")
        raise OSError(f"no C compiler ({'CC=' + env + ' is not a program' if env else 'set CC, or install cc or gcc'})")

    def command(out: Path) -> list[str]:
        return [*cc, *C_FLAGS, str(source), "-o", str(out)]

    h = hashlib.sha256(source.read_bytes())
    h.update(" ".join(command(Path("OUT"))).encode())
    return made_once(
        cache_dir() / f"{name}-{h.hexdigest()[:16]}.so",
        command,
        lambda proc: OSError(f"compiling {source.name} failed: {(proc.stderr or proc.stdout).strip()[:500]}"),
    )
