"""The project's child processes (the log writer, the figures' drawers, the bench's runs): the
environment they start with, and how the end of one is named."""

from __future__ import annotations

import os
import signal
from pathlib import Path

#: The folder that holds this ``cosim`` package: a child started with :func:`child_env` imports it.
SOURCE_ROOT = str(Path(__file__).resolve().parents[2])


def child_env() -> dict[str, str]:
    """This process's environment with :data:`SOURCE_ROOT` first on ``PYTHONPATH``, so that a
    ``python -m cosim...`` child imports this same ``cosim`` (an uninstalled tree included)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = SOURCE_ROOT + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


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
