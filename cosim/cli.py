"""The ``cosim`` command line (**contract**, ARCHITECTURE "Command line").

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


def build_parser() -> argparse.ArgumentParser:
    """The ``cosim`` parser: every command module (:func:`cosim.commands.modules`) registers its own.

    The commands (numpy, the master) are imported here, not when this module is: :func:`main`
    installs the signal handling first, so a signal during those imports is no traceback.
    """
    from .commands import modules

    p = argparse.ArgumentParser(prog="cosim", description="Quadcopter FMI co-simulation: build, run, record, plot.")
    sub = p.add_subparsers(dest="command", required=True)
    for command in modules():
        command.register(sub)
    return p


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
        with stopping.deferred():  # the imports and the parser: a signal is acted on after them
            # imported here, under the deferral; the except clauses below find them in sys.modules
            import cosim.core.master  # noqa: F401
            import cosim.util.extras  # noqa: F401

            args = build_parser().parse_args(argv)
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
    except Exception as e:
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
    turn a success or a clean failure into a crash (PITFALLS, pythonfmu 9). Everything the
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
    fmi = sys.modules.get("cosim.core.fmi")  # no import here: only a loaded FMI library matters
    library = getattr(fmi, "FmuLibrary", None) if fmi is not None else None
    if library is not None and library.needs_hard_exit():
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
