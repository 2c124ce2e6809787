"""The ``cosim`` command line (**contract**, docs/design.md).

::

    cosim build [--out DIR] [--force] [--container] [--bridge auto|native|pythonfmu]
    cosim run SCENARIO [--out FILE.mcap] [--set NAME=VALUE ...] [--event T:NAME=VALUE ...] [--stop-time S]
                       [--json] [--no-log]
                       [--no-plot] [--fmu-dir DIR] [--live [--realtime] [--host H] [--port P]]
    cosim check [SCENARIO] [--set NAME=VALUE ...] [--json]
    cosim plot FILE.mcap [--out DIR]
    cosim replay FILE.mcap [--speed X] [--loop] [--host H] [--port P]
    cosim info FILE.mcap [--json]
    cosim sweep SPEC.toml [--out DIR] [--workers N] [--scheduler ADDRESS] [--logs] [--resume] [--dry-run]
    cosim sweep-plot DIR
    cosim bench [--json] [--stop-time S] [--repeat N]
    cosim recover FILE.mcap [--out FILE.mcap]

Exit codes: 0 success; 1 the run failed (an FMU error, a non-finite value); 2 bad input (a
scenario, parameter, system file or command-line mistake: every problem listed before any FMU is
instantiated), with a message and no traceback; 3 an optional dependency is missing (the message
names the project's extra to install, :mod:`cosim.util.extras`).
Library code never prints; the command modules do (:mod:`cosim.commands`: one module per
command, each registering its parser; this module only assembles them).
"""

from __future__ import annotations

import os
import sys

from .run import stopping as _stopping

# The ``cosim`` script (or ``python -c`` calling it): the signal handler before anything else is
# imported, in deferred mode, so that a signal in the process's first moments is acted on once the
# imports are done (no traceback, no half-imported module, no lost signal). Imported by another
# program (the tests), nothing is installed here: run_cli installs its own.
if os.path.basename(sys.argv[0] if sys.argv else "") in ("cosim", "-c"):
    _stopping.install_early()

import argparse  # noqa: E402

from .commands.common import EXIT_MISSING_EXTRA, err  # noqa: E402


class Parser(argparse.ArgumentParser):
    """The parser of ``cosim`` and of each command.

    Options are never abbreviated (``--stop-tim`` is an error, not ``--stop-time``), and a
    command's unknown options are reported by that command's parser, with its usage (argparse
    passes them up to the top-level parser, which would show the list of commands instead).
    """

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)

    def parse_known_args(self, args=None, namespace=None):
        namespace, extras = super().parse_known_args(args, namespace)
        if extras:
            self.error(f"unrecognized arguments: {' '.join(extras)}")
        return namespace, extras


#: Options whose values may start with ``-`` (``--event -1:...``: argparse would read an option).
DASH_VALUES = ("--event",)


def _dash_values(argv: list[str]) -> list[str]:
    """``--event -1:x=1`` as ``--event=-1:x=1``, so the value reaches its own check."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] in DASH_VALUES and i + 1 < len(argv) and argv[i + 1][:1] == "-" and argv[i + 1][1:2].isdigit():
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def version() -> str:
    """The installed project's version (its package metadata)."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as installed

    try:
        return installed("quadcopter-cosim")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed: pip install -e .)"


class _Version(argparse.Action):
    """``--version``: the installed version, looked up only when asked for (the package
    metadata takes tens of milliseconds to import, which every other command would pay)."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS, help=None):
        super().__init__(option_strings, dest=dest, default=default, nargs=0, help=help or "show the version and exit")

    def __call__(self, parser, namespace, values, option_string=None):
        parser._print_message(f"cosim {version()}\n", sys.stdout)
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    """The ``cosim`` parser: every command module (:func:`cosim.commands.modules`) registers its own.

    The commands (numpy, the master) are imported here, not when this module is: :func:`main`
    installs the signal handling first, so a signal during those imports is no traceback.
    """
    from .commands import modules

    p = Parser(prog="cosim", description="Quadcopter FMI co-simulation: build, run, record, plot.")
    p.add_argument("--version", action=_Version)
    sub = p.add_subparsers(dest="command", required=True, parser_class=Parser)
    for command in modules():
        command.register(sub)
    return p


def reference(width: int = 100) -> str:
    """The command-line reference of the README, from the parsers: each command's usage and help.

    ``python -c "from cosim.cli import reference; print(reference())"`` prints it;
    tests/test_command_line.py checks that the README holds exactly this text.
    """
    parser = build_parser()
    (subs,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    helps = {a.dest: a.help for a in subs._choices_actions}
    out = [f"cosim --version{' ' * 24}the installed version", ""]
    for name, sub in subs.choices.items():
        formatter = argparse.HelpFormatter(sub.prog, width=width)
        formatter.add_usage(sub.usage, sub._actions, sub._mutually_exclusive_groups, prefix="")
        out.append(formatter.format_help().strip("\n").replace("[-h] ", ""))
        out.append(f"    {helps[name]}")
        out.append("")
    return "\n".join(out).rstrip("\n") + "\n"


#: What the co-simulating commands import anyway, imported while signals are deferred: a signal
#: that lands inside an import is acted on after it, never half-way through (importlib's own
#: clean-up would swallow it, and the command go on). Help and the commands that only read logs
#: (info, recover, plot) import none of it.
_HEAVY_COMMANDS = frozenset({"run", "check", "bench", "sweep", "replay", "build"})
_HEAVY_MODULES = (
    "cosim.core.master",
    "cosim.run.runner",
    "cosim.log.recorder",
    "cosim.scenario.validate",
    "cosim.analysis.stability",
)


def run_cli(argv: list[str] | None = None) -> int:
    """Run one command; return its exit code (for calling the CLI in-process).

    One SIGINT or SIGTERM stops every command within about a second, with exit code 130 or
    143 (:mod:`cosim.run.stopping`): a run stops at its next tick (not inside an FMU, where
    pythonfmu would turn the interruption into fmi2Fatal) and its recorder finishes the log;
    other commands are interrupted where they are. A step that does not return is abandoned
    after a second, the log finished first. A second signal stops at once.
    """
    from cosim.run import stopping

    previous = stopping.install()
    try:
        with stopping.deferred():  # the parser and its imports: a signal is acted on after them
            args = build_parser().parse_args(_dash_values(list(sys.argv[1:] if argv is None else argv)))
            if args.command in _HEAVY_COMMANDS:
                import importlib

                for module in _HEAVY_MODULES:
                    importlib.import_module(module)
        for problem in stopping.env_problems():  # every command reads them: each one line, exit 2
            err(problem)
        if stopping.env_problems():
            return 2
        if args.command == "replay":  # the replay loop polls for the stop request itself
            with stopping.cooperative():
                return args.func(args)
        return args.func(args)
    except KeyboardInterrupt as e:
        reason = getattr(e, "reason", "SIGINT")
        err(f"stopped by {reason}; the log, if any, is finished and readable")
        return stopping.exit_code(reason)
    except Exception as e:  # looked up, not imported: importing would load numpy for every command
        master = sys.modules.get("cosim.core.master")
        extras = sys.modules.get("cosim.util.extras")
        if extras is not None and isinstance(e, extras.MissingExtra):
            err(str(e))
            return EXIT_MISSING_EXTRA
        if master is not None and isinstance(e, master.RunInterrupted):
            err(f"{e}; the log, if any, is finished and readable")
            return stopping.exit_code(e.reason)
        raise
    finally:
        stopping.restore(previous)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``cosim`` script: run, then exit with the command's exit code.

    The process's temporary folder (extracted FMUs and archives) is removed on every exit path.
    A process that loaded pythonfmu's own binary (the fallback when the project's FMI library
    cannot be compiled, or a foreign pythonfmu FMU) can abort at interpreter exit ("corrupted
    double-linked list", exit 134 / -6: the binary's finalizer runs after Python's), which would
    turn a success or a clean failure into a crash (docs/pitfalls.md, pythonfmu 9). Everything the
    command writes is closed before it returns, so then the process leaves with ``os._exit``
    after flushing its streams, skipping the finalizers; with only the project's library loaded
    it exits normally.
    """
    from cosim.run import stopping

    previous = stopping.install()  # first: a signal during the imports below is no traceback
    try:
        try:
            code = run_cli(argv)
        except BrokenPipeError:  # output piped into head and the like
            code = 0
            sys.stdout = None
        except KeyboardInterrupt as e:  # a signal before run_cli's own handling
            reason = getattr(e, "reason", "SIGINT")
            err(f"stopped by {reason}")
            code = stopping.exit_code(reason)
        from cosim.util import scratch

        scratch.cleanup()
    except KeyboardInterrupt as e:  # a signal while cleaning up: clean up and leave with its code
        from cosim.util import scratch

        scratch.cleanup()
        code = stopping.exit_code(getattr(e, "reason", "SIGINT"))
    finally:
        stopping.restore(previous)
    fmi = sys.modules.get("cosim.core.fmi")  # not imported: a command that loaded no FMU has none to fear
    if fmi is not None and fmi.FmuLibrary.needs_hard_exit():
        for stream in (sys.stdout, sys.stderr):
            try:
                if stream is not None:
                    stream.flush()
            except (BrokenPipeError, ValueError):
                pass
        os._exit(code)
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
