"""What every command shares: exit codes, the message format, small checks of paths.

Every command module imports this one; nothing imports the command line (:mod:`cosim.cli`).

Exit codes (**contract**, docs/design.md): 0 success; 1 the run failed (an FMU
error, a non-finite value); 2 bad input (a scenario, parameter, system file or command-line
mistake: every problem listed before any FMU is instantiated), with a message and no traceback;
3 an optional dependency is missing (:mod:`cosim.util.extras`); 4 ``cosim check``: the design is
unstable; 5 ``cosim info``: the log is not finished; 6 ``cosim info``: the log has damaged chunks;
130 and 143 stopped by SIGINT and SIGTERM (:mod:`cosim.run.stopping`).
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

from cosim.util.extras import EXIT_MISSING_EXTRA
from cosim.util.problems import located

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2
#: ``cosim check``: the closed loop is unstable (continuous or sampled at the chosen rates).
EXIT_UNSTABLE = 4
#: ``cosim info``: the log is not finished (no summary: a killed run; ``cosim recover`` indexes it).
EXIT_UNFINISHED = 5
#: ``cosim info``: chunks of the log fail their CRC check or do not decompress (finished or not).
EXIT_DAMAGED = 6

__all__ = [
    "EXIT_DAMAGED",
    "EXIT_FAILED",
    "EXIT_MISSING_EXTRA",
    "EXIT_OK",
    "EXIT_UNFINISHED",
    "EXIT_UNSTABLE",
    "EXIT_USAGE",
    "check_figures_dir",
    "err",
    "json_safe",
    "moved_aside_note",
    "shown",
    "not_a_log",
    "print_warnings",
    "problems",
    "readable_log",
    "print_problems",
]


def err(msg: str) -> None:
    """Print one message of the command line on stderr, as ``cosim: message``."""
    print(f"cosim: {msg}", file=sys.stderr)


def problems(e: BaseException) -> None:
    """Print every problem an error lists (its ``problems``), else its message."""
    for p in getattr(e, "problems", None) or [str(e)]:
        err(p)


def print_problems(e) -> None:
    """Print an error's problems (a ScenarioError's, a SweepError's) as ``file:line: message``
    (compiler style), or ``file: message`` for a problem without a line."""
    for p in e.problems:
        err(located(e.source, p))


def print_warnings(caught) -> None:
    """Print caught :class:`warnings.WarningMessage` objects as ``cosim: warning: ...``."""
    for w in caught:
        err(f"warning: {w.message}")


def json_safe(obj):
    """``obj`` with every non-finite float replaced by None (JSON has no NaN)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def tick_loop_problem() -> str | None:
    """What is wrong with ``$COSIM_TICK_LOOP`` (the master's tick loop), or None: checked before
    a command runs anything, so that a bad value is one line and exit 2, not a failure per run."""
    from cosim.core.cloop import ENV, tick_loop_mode

    try:
        tick_loop_mode()
    except ValueError as e:
        return f"${ENV}: {e}"
    return None


def check_figures_dir(out_dir: Path, remedy: str = "use --no-plot") -> str | None:
    """Why the figures cannot go to ``out_dir``, or None; ``remedy``: what the command offers instead."""
    if out_dir.exists() and not out_dir.is_dir():
        return f"cannot write {out_dir}: it exists and is not a folder (the figures go there; {remedy})"
    return None


def readable_log(path: Path) -> str | None:
    """Why ``path`` cannot be read as a log, or None (a missing log hints at its .partial file).

    A log is read from a regular file (a link is followed): reading MCAP seeks in the file (its
    summary is at the end), so a FIFO, a device or a socket is refused by what it is, without
    opening it (a FIFO would block). A bad ``COSIM_MAX_CHUNK`` is refused here too, before any
    chunk is read (it would make every chunk look damaged).
    """
    import os
    import stat

    from cosim.log.files import partial_path
    from cosim.log.records import SettingError, max_chunk_bytes
    from cosim.util.limits import file_kind

    try:
        max_chunk_bytes()
    except SettingError as e:
        return str(e)
    try:
        mode = os.stat(path).st_mode
    except OSError:
        mode = None
    if mode is not None and stat.S_ISREG(mode):
        return None
    if mode is not None:
        return (
            f"{path} is {file_kind(mode)}, not a regular file: a log is read from a regular file "
            "(reading MCAP seeks in it; copy a stream to a file first)"
        )
    partial = partial_path(path)
    if partial.exists():
        return f"no such file {path}; a run that was killed left {partial}: 'cosim recover {partial}' indexes it"
    return f"no such file {path}"


def not_a_log(path: Path, e: Exception) -> str:
    """The message for a file that is not MCAP; an empty one is a run stopped before its header."""
    from cosim.log.reader import MCAP_MAGIC

    try:
        head = path.read_bytes()[: len(MCAP_MAGIC)] if path.is_file() and path.stat().st_size < 64 else None
    except OSError:
        head = None
    if head is not None and len(head) < len(MCAP_MAGIC) and MCAP_MAGIC.startswith(head):
        size = len(head)
        return (
            f"{path}: empty or nearly empty ({size} bytes): the run that wrote it was stopped before it "
            "wrote its first records; there is nothing to recover"
        )
    return str(e)


def moved_aside_note(claim) -> None:
    """Say where a killed run's partial file went when ``claim`` moved it aside (never deleted)."""
    if claim is not None and claim.moved_aside is not None:
        err(
            f"note: {claim.partial} held what a killed run left; moved it to {claim.moved_aside} "
            f"('cosim recover {claim.moved_aside}' indexes it)"
        )


def shown(text: str) -> str:
    """``text`` safe for a terminal: control characters (escape sequences) as ``\\x1b`` and the like."""
    if text.isprintable():
        return text
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in text)
