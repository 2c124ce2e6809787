"""The project's cache of compiled things (the FMI library, the compiled tick loop, stripped
runtimes): where it is, and how an entry is made so that a reader never sees half of one.
"""

from __future__ import annotations

import os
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
