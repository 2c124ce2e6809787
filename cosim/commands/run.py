"""``cosim run SCENARIO``: co-simulate a scenario, record it to MCAP, draw its figures, print its summary.

::

    cosim run SCENARIO [--out FILE.mcap] [--set NAME=VALUE ...] [--event T:NAME=VALUE ...]
                       [--scenario-events FILE.json] [--stop-time S] [--json] [--force] [--no-log]
                       [--no-plot] [--fmu-dir DIR] [--live [--realtime] [--host H] [--port P] ...]

Exit codes as every command's (:mod:`cosim.commands.common`). Before anything is instantiated:
the system is resolved and every value checked, once (:func:`cosim.commands.check.resolve`: the
stability check and the master get that system), the design's stability is checked (a warning,
not an error), and the log is claimed (a second writer of the same log stops at once).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from .check import resolve
from .common import (
    EXIT_FAILED,
    EXIT_USAGE,
    check_figures_dir,
    err,
    json_safe,
    moved_aside_note,
    print_problems,
    problems,
    tick_loop_problem,
)
from .replay import add_live_options, live_sinks_and_observers


def register(subparsers) -> None:
    from cosim.scenario.load import builtin_names

    r = subparsers.add_parser("run", help="co-simulate a scenario and record it to MCAP")
    r.add_argument(
        "scenario",
        metavar="SCENARIO",
        help=f"a built-in name ({', '.join(builtin_names())}), a .toml scenario, or an .ssd/.ssp system",
    )
    r.add_argument(
        "--out",
        metavar="FILE.mcap",
        help="log file, never overwritten without --force (default: logs/<scenario>.mcap, replaced by the next "
        "run of the scenario; with --set, --event or --scenario-events logs/<scenario>-<hash of the "
        "configuration>.mcap)",
    )
    r.add_argument(
        "--set",
        metavar="NAME=VALUE",
        action="append",
        default=[],
        help="override a parameter, e.g. --set posture.mu_x=5 (repeatable)",
    )
    r.add_argument(
        "--event",
        metavar="TIME[+RAMP]:NAME=VALUE[,...]",
        action="append",
        default=[],
        help="a timed change during the run, e.g. --event 30:plant.rotor_health_1=0.6 or "
        "--event 40+2:plant.wind_speed=3 (ramp over 2 s); repeatable, after the scenario's [[events]]",
    )
    r.add_argument(
        "--scenario-events",
        metavar="FILE.json",
        help="also apply the events of a libcosim scenario file (override, bias, reset; JSON)",
    )
    r.add_argument("--stop-time", type=float, metavar="S", help="simulated seconds")
    r.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    r.add_argument("--force", action="store_true", help="overwrite an existing log")
    r.add_argument("--no-log", action="store_true", help="do not write an MCAP log (nor figures)")
    r.add_argument("--no-plot", action="store_true", help="do not draw the figures after the run")
    r.add_argument(
        "--log-writer",
        choices=("process", "inline"),
        help="where the log is encoded and written: a second process (default, also $COSIM_LOG_WRITER) or "
        "the simulation's own (the file is the same)",
    )
    r.add_argument("--fmu-dir", metavar="DIR", help="where the FMUs are built (default: build/fmus)")
    r.set_defaults(func=main)
    add_live_options(r)


def main(args) -> int:
    from cosim.scenario.load import ScenarioError, load_scenario, with_overrides

    try:
        base = load_scenario(args.scenario)
        scenario = with_overrides(base, sets=args.set, stop_time=args.stop_time, events=args.event)
        if args.scenario_events:
            from dataclasses import replace

            from cosim.core.events import load_libcosim

            extra, bad = load_libcosim(args.scenario_events)
            if bad:
                raise ScenarioError(args.scenario_events, bad)
            scenario = replace(scenario, events=tuple(scenario.events) + tuple(extra))
    except ScenarioError as e:
        print_problems(e)
        return EXIT_USAGE
    if args.out is not None and not args.out.strip():
        err("--out '' names no file; give a path (FILE.mcap), or leave --out out for the default log")
        return EXIT_USAGE
    problem = tick_loop_problem()
    if problem:
        err(problem)
        return EXIT_USAGE
    # the log writer process starts first: its start-up (imports) overlaps the checks, the
    # stability analysis and the loading of the FMUs; every way out of here closes it
    writer = None
    if not args.no_log and not getattr(args, "live", False):
        from cosim.log.ring import WRITER_ENV, start_writer_process

        try:
            writer = start_writer_process(getattr(args, "log_writer", None))
        except ValueError as e:  # only $COSIM_LOG_WRITER can be wrong: the option has its choices
            err(f"${WRITER_ENV}: {e}")
            return EXIT_USAGE
    # so do the figures' drawing processes (matplotlib's import), which draw after the run
    from cosim.analysis.drawer import FigureDrawers

    drawers = None if args.no_log or args.no_plot else FigureDrawers()
    try:
        return _checked_run(args, base, scenario, writer, drawers)
    finally:
        if drawers is not None:
            drawers.close()
        if writer is not None:
            writer.close()


def _checked_run(args, base, scenario, writer, drawers=None) -> int:
    """Find the run's log and figures folder, claim the log, resolve and check the run, fly.

    The log is claimed before the run is resolved (the build check, the FMUs' validation: seconds)
    whenever its name is known without the system, so that a second writer of the same log is
    refused at once: always for ``--out``, and for a default log when the run is its scenario as
    written. Only a default log whose name hashes typed values waits for the resolution."""
    from cosim.log import files as logfile
    from cosim.scenario.identity import log_tag

    log = claim = resolved = None
    try:
        if args.no_log or args.out or log_tag(base, scenario) is None:  # no tag needed
            log, claim, code = _claim_log(args, scenario, None)
            if code is not None:
                return code
        resolved = resolve(scenario, args.fmu_dir)
        if isinstance(resolved, int):
            return resolved
        if log is None and not args.no_log:  # a run of another configuration: a log of its own
            log, claim, code = _claim_log(args, scenario, log_tag(base, scenario, resolved=resolved))
            if code is not None:
                return code
        figures_dir = None if log is None else _figures_dir(log)
        figures = None if args.no_plot else figures_dir
        return _run_claimed(args, resolved, log, figures, claim, writer, figures_dir, resolved.system.names, drawers)
    except logfile.CannotWrite as e:  # the log cannot be claimed: a bad path or a busy log
        err(str(e))
        return EXIT_USAGE
    finally:
        logfile.release_all()


def _figures_dir(log: Path) -> Path:  # beside the log, named after it
    return log.parent / f"{log.stem}_figures"


def _claim_log(args, scenario, tag):
    """``(log, claim, None)`` with the log (named by ``tag``, :func:`~cosim.scenario.identity.log_tag`)
    claimed, or ``(None, None, exit code)`` after saying why not. Raises CannotWrite (busy, bad path)."""
    from cosim.log import files as logfile
    from cosim.run.runner import default_log_path

    log = None if args.no_log else Path(args.out) if args.out else default_log_path(scenario, tag=tag)
    if log is None:
        return None, None, None
    if args.out and log.exists() and not args.force:
        # a file the user named is never overwritten silently; the default logs/<name>.mcap is
        # the project's own output and is replaced by the next run of the same scenario
        err(f"{log} exists; use --force to overwrite it, or another --out")
        return None, None, EXIT_USAGE
    if args.out and not args.force and _holds_chunks(logfile.partial_path(log)):
        partial = logfile.partial_path(log)
        err(
            f"{partial} holds what a killed run left ('cosim recover {partial}' indexes it); "
            "use --force to overwrite it, or another --out"
        )
        return None, None, EXIT_USAGE
    problem = None if args.no_plot else check_figures_dir(_figures_dir(log))
    if problem:
        err(problem)
        return None, None, EXIT_USAGE
    claim = logfile.claim(log)  # a second writer of the same log fails here
    moved_aside_note(claim)
    _log_size_note(log, scenario.stop_time)
    return log, claim, None


def _run_claimed(args, resolved, log, figures, claim, writer=None, figures_dir=None, instances=(), drawers=None) -> int:
    """Check the design, start the live view, fly, then draw the figures (``drawers``: processes
    started with the run) and print the summary.

    Once the run has replaced the log, the figures of the log it replaced go (``figures_dir``):
    they are drawn again from this run, or not at all (``--no-plot``, a failed run).
    """
    from cosim.analysis.stability import InvalidDesign
    from cosim.core.fmi import FmuError
    from cosim.core.system import SystemFileError
    from cosim.log import files as logfile

    from ..live import LiveError

    scenario = resolved.scenario
    try:
        stability = _stability_warnings(scenario, args.fmu_dir, resolved)
    except InvalidDesign as e:
        for p in e.problems:
            err(f"invalid design: {p}")
        return EXIT_USAGE
    except (SystemFileError, FmuError) as e:
        problems(e)
        return EXIT_USAGE
    try:
        sinks, live_observers, close_live = live_sinks_and_observers(args)
    except LiveError as e:
        err(str(e))
        return EXIT_USAGE
    live = None
    try:
        result = _fly(args, resolved, log, claim, sinks, live_observers, figures=figures is not None, writer=writer)
    finally:
        live = close_live()
    if claim is not None and claim.committed and figures_dir is not None:
        _drop_figures(figures_dir, instances)
    if isinstance(result, int):
        return result
    summary = result.summary
    _complete_summary(summary, live, stability)
    if figures is not None:
        from cosim.analysis.drawer import draw_figures  # a process that died: FigureDrawingFailed, an OSError

        if not args.json:
            err(f"drawing the figures into {figures} (a few seconds)")
        try:
            summary["figures"] = [str(p) for p in draw_figures(result.figures, figures, drawers).written]
        except OSError as e:
            err(f"cannot write {e.filename or figures}: {logfile.reason(e)} (the log {log} is finished)")
            return EXIT_FAILED
    if args.json:
        print(json.dumps(json_safe(summary), indent=None))
    else:
        _print_summary(summary)
    return 0


def _fly(args, resolved, log, claim, sinks, observers, *, figures: bool, writer=None):
    """The run itself: its result, or the exit code after saying why it failed and what the log holds."""
    from build_fmu import BuildError
    from cosim.core.fmi import FmuError
    from cosim.core.master import ConfigurationError, NonFiniteError
    from cosim.core.system import SystemFileError
    from cosim.log import files as logfile
    from cosim.log.recorder import RecorderError
    from cosim.log.ring import LogWriterDied, LogWriterStalled
    from cosim.run import stopping
    from cosim.run.runner import run_scenario
    from cosim.scenario.load import ScenarioError

    def failed(message: str, *, writer_died: bool = False) -> int:
        err(f"run failed: {message}")
        if claim is not None and claim.committed and writer_died:
            err(f"the log {log} is finished and holds what the log writer had written before it ended")
        elif claim is not None and claim.committed:
            err(f"the log {log} is finished and holds everything up to the failure")
        elif claim is not None and claim.written and claim.partial.exists():
            err(
                f"the log could not be finished; what was written is in {claim.partial} "
                f"('cosim recover {claim.partial}' indexes it)"
            )
        return EXIT_FAILED

    try:
        with stopping.cooperative():  # FMU code runs here: a signal stops the run at its next tick
            return run_scenario(
                resolved.scenario,
                system=resolved.system,
                parameters=resolved.parameters,
                log=log,
                record=log is not None,
                fmu_dir=args.fmu_dir,
                progress=not args.json and sys.stderr.isatty(),
                sinks=sinks,
                extra_observers=observers,
                announce=err,
                figures=figures,
                log_writer=getattr(args, "log_writer", None),
                writer_process=writer,
            )
    except (ScenarioError, SystemFileError, ConfigurationError) as e:
        problems(e)
        return EXIT_USAGE
    except BuildError as e:
        err(str(e))
        return EXIT_FAILED
    except FmuError as e:
        if e.call == "load":  # not a readable FMU: bad input
            err(str(e))
            return EXIT_USAGE
        return failed(str(e))
    except LogWriterStalled as e:  # stopped, and the writer did not answer: it was killed
        err(f"stopped by {e.reason}: {e}")
        if claim is not None and claim.committed:
            err(f"the log {log} is finished and holds what the log writer had written before it stalled")
        elif claim is not None and claim.partial.exists():
            err(f"the log could not be finished; what was written is in {claim.partial}")
        return stopping.exit_code(e.reason)
    except (NonFiniteError, RecorderError, logfile.CannotWrite) as e:
        return failed(str(e), writer_died=isinstance(e, LogWriterDied))
    except OSError as e:  # the log's file system failed under the recorder (disk full, I/O error)
        where = log if log is not None else (e.filename or "an output")
        return failed(f"cannot write {where}: {logfile.reason(e)}")


def _complete_summary(summary: dict, live: dict | None, stability: dict | None) -> None:
    """Add the live view's report and the stability check; say why a run ended early."""
    if summary.get("terminated"):
        term = summary["terminated"]
        err(
            f"the run ended at t = {term['time']:g} s, before the stop time {summary['stop_time']:g} s, because "
            f"instance {term['instance']!r} asked to terminate the simulation: {term['message']}"
        )
    if live:
        summary["live"] = live
        waited = live.get("waited_s") or 0.0
        if waited > 0:  # the wait for a viewer is not simulation: keep it out of the speed
            summary["viewer_wait_s"] = waited
            summary["wall_s"] = max(summary["wall_s"] - waited, 1e-9)
            summary["real_time_factor"] = summary["stop_time"] / summary["wall_s"]
    if stability is not None:
        summary["stability"] = stability


def _stability_warnings(scenario, fmu_dir, resolved=None) -> dict | None:
    """Check the design before flying it; print a warning when a loop is unstable.

    Raises InvalidDesign for values out of range (the run would fail on them too), and
    SystemFileError or FmuError (call ``load``) for a system or FMU file that cannot be read.
    """
    from cosim.analysis.stability import InvalidDesign, NotApplicable, TooCostly, check_scenario
    from cosim.core.system import SystemFileError

    try:
        st = check_scenario(scenario, fmu_dir, resolved=resolved)
    except TooCostly as e:
        err(f"note: {e}")
        return None
    except NotApplicable:
        return None
    except (InvalidDesign, SystemFileError):
        raise
    except (ValueError, KeyError) as e:  # other invalid designs are reported by the run itself
        return {"error": str(e)}
    for w in st.warnings():
        err(f"warning: {w} (see 'cosim check')")
    d = st.as_dict()
    return {
        k: d[k]
        for k in (
            "stable",
            "sampled_stable",
            "spectral_radius",
            "slowest_inner",
            "slowest_outer",
            "inner_outer_ratio",
            "warnings",
        )
    }


def _print_summary(s: dict) -> None:
    print(
        f"scenario {s['scenario']}: {s['stop_time']:g} s simulated in {s['wall_s']:.2f} s "
        f"(real-time factor {s['real_time_factor']:.1f}, coupling {s['coupling']}"
        + (f"; {s['viewer_wait_s']:.2f} s waiting for a viewer not counted" if s.get("viewer_wait_s") else "")
        + ")"
    )
    if s.get("log"):
        print(f"log: {s['log']} ({s.get('log_messages', 0)} messages)")
    if s.get("figures"):
        print("figures: " + ", ".join(s["figures"]))
    g = s.get("gains") or {}
    if g:
        print("gains:")
        for keys in (
            ("k1_x", "k2_x", "t_ss_x", "zeta_x"),
            ("k1_y", "k2_y", "t_ss_y", "zeta_y"),
            ("k1_z", "k2_z", "t_ss_z", "zeta_z"),
            ("k1_phi", "k2_phi"),
            ("k1_theta", "k2_theta"),
            ("k1_psi", "k2_psi"),
        ):
            print("  " + "  ".join(f"{k} = {g[k]:.6g}" for k in keys if k in g))
    if s.get("events"):
        print("events:")
        for e in s["events"]:
            ramp = f" (ramp over {e['ramp']:g} s)" if e["ramp"] else ""
            print(f"  t = {e['time']:<8g} {e['variable']} = {e['value']}{ramp}")
    m = s.get("metrics") or {}
    if m:
        print("metrics:")
        for k, v in m.items():
            print(f"  {k:<32} {v:.6g}" if isinstance(v, float) else f"  {k:<32} {v}")


def _drop_figures(folder: Path, instances) -> None:
    """Remove the figures a run draws (by their names) from ``folder``, and the folder if that empties it.

    Other files stay: only the paper's figures and the per-instance ``<instance>_outputs.png``
    are removed, never a pattern.
    """
    if not folder.is_dir():
        return
    from cosim.analysis.figdata import FIGURE_NEEDS  # the figures' names, without matplotlib

    for name in [*FIGURE_NEEDS, *(f"{i}_outputs.png" for i in instances)]:
        (folder / name).unlink(missing_ok=True)
    try:
        folder.rmdir()
    except OSError:  # not empty: the user's files stay, and the folder with them
        pass


#: Bytes of MCAP per simulated second of the paper's system with full logging (README, Speed).
LOG_BYTES_PER_S = 422_000


#: Above this estimated size a run says how large its log will be.
LOG_SIZE_NOTE = 5_000_000_000


def _log_size_note(log: Path, stop_time: float | None) -> None:
    """Say how large the log will be when that is large, and whether the disk has room."""
    import shutil

    if stop_time is None:
        return
    estimate = stop_time * LOG_BYTES_PER_S
    try:
        free = shutil.disk_usage(log.parent if log.parent.exists() else Path.cwd()).free
    except OSError:
        free = None
    if estimate >= LOG_SIZE_NOTE or (free is not None and estimate > free):
        room = f"; {free / 1e9:.1f} GB are free there" if free is not None else ""
        tight = " (NOT enough: the run will stop when the disk is full)" if free is not None and estimate > free else ""
        err(
            f"note: the log {log} will take about {estimate / 1e9:.3g} GB "
            f"({LOG_BYTES_PER_S / 1e3:.0f} kB per simulated second){room}{tight}; --no-log writes none"
        )


def _holds_chunks(partial: Path) -> bool:
    """Whether a killed run's ``.partial`` file holds at least one chunk (something to recover).

    A file another process is writing is left to :func:`cosim.log.files.claim`, which names it.
    """
    if not partial.is_file() or _locked(partial):
        return False
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    try:
        with open(partial, "rb") as f:
            for record in StreamReader(f, emit_chunks=True).records:
                if isinstance(record, Chunk):
                    return True
    except Exception:  # a truncated or foreign file: a chunk is what counts
        return False
    return False


def _locked(path: Path) -> bool:
    """Whether another process holds the write lock of ``path`` (then claiming it says who)."""
    import fcntl

    try:
        with open(path, "rb") as f:
            try:
                fcntl.flock(f.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(f.fileno(), fcntl.LOCK_UN)
    except OSError:
        return False
    return False
