"""The commands of ``cosim``, one module each (:mod:`cosim.cli` assembles them).

Every module has ``register(subparsers)``, which adds its parser and sets ``func`` to the
function that runs it (``main(args) -> exit code``). Messages and exit codes are in
:mod:`~cosim.commands.common`, which every command imports; no command imports the CLI.
Importing this package imports no command (they bring numpy and the master): :func:`modules`
does, once the command line has installed its signal handling.
"""

from __future__ import annotations


def modules() -> tuple:
    """The command modules, in the order of ``cosim --help``."""
    from . import bench, build, check, info, plot, recover, replay, run, sweep, sweep_plot

    return (build, run, check, bench, info, recover, plot, replay, sweep, sweep_plot)
