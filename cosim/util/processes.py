"""How the project names the end of a child process (the log writer, the figures' drawers)."""

from __future__ import annotations

import signal


def describe_exit(code: int | None) -> str:
    """``killed by SIGKILL``, ``exit status 3`` or ``still running``, from a ``Popen.returncode``."""
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"
