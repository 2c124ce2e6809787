"""The commands of ``cosim``, one module each (:mod:`cosim.cli` assembles them).

Every module has ``register(subparsers)``, which adds its parser and sets ``func`` to the
function that runs it (``main(args) -> exit code``). Messages and exit codes are in
:mod:`~cosim.commands.common`, which every command imports; no command imports the CLI.
"""

from __future__ import annotations

from . import bench, build, check, info, plot, recover, replay, run, sweep, sweep_plot

#: In the order of ``cosim --help``.
COMMANDS = (build, run, check, bench, info, recover, plot, replay, sweep, sweep_plot)
