"""Optional features and the project's extras that bring them (``pip install -e '.[live]'``).

Every command that needs an optional package imports it through :func:`require`; a missing one
raises :class:`MissingExtra`, which the command line reports with the extra to install and exit
code :data:`EXIT_MISSING_EXTRA` (the same for every command).
"""

from __future__ import annotations

import importlib

#: Exit code of a command whose optional dependency is not installed.
EXIT_MISSING_EXTRA = 3

#: extra -> (what needs it, the package it brings)
EXTRAS = {
    "sweep": ("cosim sweep", "dask[distributed]"),
    "live": ("cosim run --live and cosim replay", "foxglove-sdk"),
    "interop": ("cosim build --container", "fmu-manipulation-toolbox"),
}


class MissingExtra(ImportError):
    """An optional package is missing; the message names the project's extra that brings it."""

    def __init__(self, extra: str, detail: str = ""):
        feature, package = EXTRAS[extra]
        self.extra = extra
        why = f" ({detail})" if detail else ""
        super().__init__(
            f"{feature} needs {package}{why}, which the project's '{extra}' extra installs: "
            f"pip install -e '.[{extra}]' in a clone, or pip install 'quadcopter-cosim[{extra}]'"
        )


def require(module: str, extra: str):
    """Import ``module`` or raise :class:`MissingExtra` naming ``extra``."""
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise MissingExtra(extra, str(e)) from None
