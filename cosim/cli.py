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
names the project's extra to install, :mod:`cosim.extras`).
Library code never prints; this module does.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path

EXIT_FAILED = 1
EXIT_USAGE = 2


def _err(msg: str) -> None:
    print(f"cosim: {msg}", file=sys.stderr)


def _scenario_problems(e) -> None:
    """Print a ScenarioError's problems as ``file:line: message`` (compiler style)."""
    import re

    for p in e.problems:
        m = re.match(r"line (\d+): (.*)", p, re.S)
        _err(f"{e.source}:{m.group(1)}: {m.group(2)}" if m else f"{e.source}: {p}")


def _json_safe(obj):
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


def cmd_build(args) -> int:
    from build_fmu import BuildError, build

    try:
        result = build(args.out, force=args.force, container=args.container, bridge_kind=args.bridge, announce=_err)
    except BuildError as e:
        _err(str(e))
        return EXIT_FAILED
    state = "built" if result.rebuilt else "up to date (sources unchanged)"
    library = {"native": "the project's FMI library", "pythonfmu": "pythonfmu's FMI library (fallback)"}
    print(f"FMUs {state} in {result.out_dir}, Linux binaries: {library[result.bridge]}:")
    for path in result.fmus.values():
        print(f"  {path.name:<26} {path.stat().st_size / 1e3:8.0f} kB  validated by fmpy: no problems")
    print(f"  {result.system.name:<26} system description (SSP, OSP step-size hints)")
    print(f"  {result.system.with_suffix('.ssp').name:<26} the same system as an SSP archive with the FMUs")
    if args.container:
        from build_fmu.container import CONTAINER_FILE

        path = result.out_dir / CONTAINER_FILE
        print(
            f"  {path.name:<26} {path.stat().st_size / 1e3:8.0f} kB  the closed loop as one FMU "
            "(every FMU at 1 ms), validated by fmpy: no problems"
        )
    return 0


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


#: Bytes of MCAP per simulated second of the paper's system with full logging (README, Speed).
LOG_BYTES_PER_S = 462_000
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
        _err(
            f"note: the log {log} will take about {estimate / 1e9:.3g} GB "
            f"({LOG_BYTES_PER_S / 1e3:.0f} kB per simulated second){room}{tight}; --no-log writes none"
        )


def _holds_chunks(partial: Path) -> bool:
    """Whether a killed run's ``.partial`` file holds at least one chunk (something to recover).

    A file another process is writing is left to :func:`cosim.logfile.claim`, which names it.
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


def _check_figures_dir(out_dir: Path) -> str | None:
    """Why the figures cannot go to ``out_dir``, or None."""
    if out_dir.exists() and not out_dir.is_dir():
        return f"cannot write {out_dir}: it exists and is not a folder (the figures go there; use --no-plot)"
    return None


def cmd_run(args) -> int:
    from . import logfile
    from .run import default_log_path, override_tag
    from .scenario import ScenarioError, load_scenario, with_overrides

    try:
        scenario = with_overrides(
            load_scenario(args.scenario), sets=args.set, stop_time=args.stop_time, events=args.event
        )
        if args.scenario_events:
            from dataclasses import replace

            from .events import load_libcosim

            extra, problems = load_libcosim(args.scenario_events)
            if problems:
                raise ScenarioError(args.scenario_events, problems)
            scenario = replace(scenario, events=tuple(scenario.events) + tuple(extra))
    except ScenarioError as e:
        _scenario_problems(e)
        return EXIT_USAGE
    code = _validate(scenario, args.fmu_dir)
    if code:
        return code
    # a run with overrides gets a log of its own: it never replaces the scenario's own log
    tag = override_tag(args.set, args.stop_time)
    log = None if args.no_log else Path(args.out) if args.out else default_log_path(scenario, tag=tag)
    if args.out and log.exists() and not args.force:
        # a file the user named is never overwritten silently; the default logs/<name>.mcap is
        # the project's own output and is replaced by the next run of the same scenario
        _err(f"{log} exists; use --force to overwrite it, or another --out")
        return EXIT_USAGE
    if args.out and not args.force and _holds_chunks(logfile.partial_path(log)):
        partial = logfile.partial_path(log)
        _err(
            f"{partial} holds what a killed run left ('cosim recover {partial}' indexes it); "
            "use --force to overwrite it, or another --out"
        )
        return EXIT_USAGE
    figures = None if log is None or args.no_plot else log.parent / f"{log.stem}_figures"
    problem = _check_figures_dir(figures) if figures is not None else None
    if problem:
        _err(problem)
        return EXIT_USAGE
    claim = None
    try:
        if log is not None:
            # claimed before anything loads: a second writer of the same log fails at once
            claim = logfile.claim(log)
            _log_size_note(log, scenario.stop_time)
        return _run_claimed(args, scenario, log, figures, claim)
    except logfile.CannotWrite as e:  # the log cannot be claimed: a bad path or a busy log
        _err(str(e))
        return EXIT_USAGE
    finally:
        logfile.release_all()


def _run_claimed(args, scenario, log, figures, claim) -> int:
    from build_fmu import BuildError

    from . import logfile, stopping
    from .analysis import InvalidDesign
    from .fmi import FmuError
    from .master import ConfigurationError, NonFiniteError
    from .recorder import RecorderError
    from .run import run_scenario
    from .scenario import ScenarioError
    from .system import SystemFileError

    try:
        stability = _stability_warnings(scenario, args.fmu_dir)
    except InvalidDesign as e:
        for p in e.problems:
            _err(f"invalid design: {p}")
        return EXIT_USAGE
    except (SystemFileError, FmuError) as e:
        for p in getattr(e, "problems", [str(e)]):
            _err(p)
        return EXIT_USAGE
    from .live import LiveError, live_sinks_and_observers

    try:
        sinks, live_observers, close_live = live_sinks_and_observers(args)
    except LiveError as e:
        _err(str(e))
        return EXIT_USAGE
    live = None

    def failed_log_note() -> None:
        if claim is None:
            return
        if claim.committed:
            _err(f"the log {log} is finished and holds everything up to the failure")
        elif claim.written and claim.partial.exists():
            _err(
                f"the log could not be finished; what was written is in {claim.partial} "
                f"('cosim recover {claim.partial}' indexes it)"
            )

    try:
        with stopping.cooperative():  # FMU code runs here: a signal stops the run at its next tick
            result = run_scenario(
                scenario,
                log=log,
                record=log is not None,
                fmu_dir=args.fmu_dir,
                progress=not args.json and sys.stderr.isatty(),
                sinks=sinks,
                extra_observers=live_observers,
            )
    except (ScenarioError, SystemFileError, ConfigurationError) as e:
        problems = getattr(e, "problems", [str(e)])
        for p in problems:
            _err(p)
        return EXIT_USAGE
    except BuildError as e:
        _err(str(e))
        return EXIT_FAILED
    except FmuError as e:
        if e.call == "load":  # not a readable FMU: bad input
            _err(str(e))
            return EXIT_USAGE
        _err(f"run failed: {e}")
        failed_log_note()
        return EXIT_FAILED
    except (NonFiniteError, RecorderError) as e:
        _err(f"run failed: {e}")
        failed_log_note()
        return EXIT_FAILED
    except logfile.CannotWrite as e:
        _err(f"run failed: {e}")
        failed_log_note()
        return EXIT_FAILED
    except OSError as e:  # the log's file system failed under the recorder (disk full, I/O error)
        where = log if log is not None else (e.filename or "an output")
        _err(f"run failed: cannot write {where}: {logfile.reason(e)}")
        failed_log_note()
        return EXIT_FAILED
    finally:
        live = close_live()
    summary = result.summary
    if summary.get("terminated"):
        term = summary["terminated"]
        _err(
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
    if figures is not None:
        from .plot import plot_log

        if not args.json:
            _err(f"drawing the figures into {figures} (a few seconds)")
        try:
            summary["figures"] = [str(p) for p in plot_log(log, figures)]
        except OSError as e:
            _err(f"cannot write {e.filename or figures}: {logfile.reason(e)} (the log {log} is finished)")
            return EXIT_FAILED
    if args.json:
        print(json.dumps(_json_safe(summary), indent=None))
    else:
        _print_summary(summary)
    return 0


def _validate(scenario, fmu_dir) -> int:
    """Resolve the system (building the FMUs if needed, said on stderr) and check every value.

    Returns 0 when the run can go ahead, else the exit code after printing every problem.
    """
    from build_fmu import BuildError

    from .run import resolve_system
    from .system import SystemFileError
    from .validate import ValidationError, validate_scenario

    try:
        system = resolve_system(scenario, fmu_dir, announce=_err)
        validate_scenario(scenario, system)
    except (ValidationError, SystemFileError) as e:
        for p in getattr(e, "problems", [str(e)]):
            _err(p)
        return EXIT_USAGE
    except BuildError as e:
        _err(str(e))
        return EXIT_FAILED
    return 0


def _stability_warnings(scenario, fmu_dir) -> dict | None:
    """Check the design before flying it; print a warning when a loop is unstable.

    Raises InvalidDesign for values out of range (the run would fail on them too), and
    SystemFileError or FmuError (call ``load``) for a system or FMU file that cannot be read.
    """
    from .analysis import InvalidDesign, NotApplicable, TooCostly, check_scenario
    from .system import SystemFileError

    try:
        st = check_scenario(scenario, fmu_dir)
    except TooCostly as e:
        _err(f"note: {e}")
        return None
    except NotApplicable:
        return None
    except (InvalidDesign, SystemFileError):
        raise
    except (ValueError, KeyError) as e:  # other invalid designs are reported by the run itself
        return {"error": str(e)}
    for w in st.warnings():
        _err(f"warning: {w} (see 'cosim check')")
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


def cmd_check(args) -> int:
    from .analysis import InvalidDesign, NotApplicable, check_scenario, format_report
    from .fmi import FmuError
    from .scenario import ScenarioError, load_scenario, with_overrides
    from .system import SystemFileError

    try:
        scenario = with_overrides(load_scenario(args.scenario), sets=args.set)
        code = _validate(scenario, args.fmu_dir)
        if code:
            return code
        st = check_scenario(scenario, args.fmu_dir)
    except ScenarioError as e:
        _scenario_problems(e)
        return EXIT_USAGE
    except InvalidDesign as e:
        for p in e.problems:
            _err(f"invalid design: {p}")
        return EXIT_USAGE
    except (NotApplicable, SystemFileError, FmuError) as e:
        _err(str(e))
        return EXIT_USAGE
    except (ValueError, KeyError) as e:
        _err(f"invalid design: {e}")
        return EXIT_USAGE
    if args.json:
        print(json.dumps(_json_safe(st.as_dict())))
    else:
        print(format_report(st))
    return 0


def _readable_log(path: Path) -> str | None:
    """Why ``path`` cannot be read as a log, or None (a missing log hints at its .partial file)."""
    from .logfile import partial_path

    if path.is_file():
        return None
    if path.exists() and path.is_dir():
        return f"{path} is a folder, not an MCAP log"
    if path.exists():  # a FIFO, a device: read like a file
        return None
    partial = partial_path(path)
    if partial.exists():
        return f"no such file {path}; a run that was killed left {partial}: 'cosim recover {partial}' indexes it"
    return f"no such file {path}"


def _print_warnings(caught) -> None:
    for w in caught:
        _err(f"warning: {w.message}")


def cmd_plot(args) -> int:
    """Draw a log's figures; exit 2, saying why, when nothing can be drawn."""
    import warnings

    from .logfile import reason
    from .plot import plot_report

    path = Path(args.file)
    problem = _readable_log(path)
    if problem:
        _err(problem)
        return EXIT_USAGE
    out = Path(args.out) if args.out else path.parent / f"{path.stem}_figures"
    problem = _check_figures_dir(out)
    if problem:
        _err(problem)
        return EXIT_USAGE
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            report = plot_report(path, out)
    except ValueError as e:
        _err(str(e))
        return EXIT_USAGE
    except OSError as e:
        what = "read" if e.filename is not None and Path(e.filename) == path else "write"
        _err(f"cannot {what} {e.filename or out}: {reason(e)}")
        return EXIT_USAGE
    _print_warnings([w for w in caught if issubclass(w.category, UserWarning)])
    for note in report.notes:
        _err(note)
    if not report.written:
        _err(f"nothing drawn from {path}")
        return EXIT_USAGE
    if not report.paper:
        _err(
            f"not the paper's system: drew every numeric output channel over time, one figure per instance "
            f"({len(report.written)}), into {out}"
        )
    for p in report.written:  # stdout: the files written, one per line
        print(p)
    return 0


def _not_a_log(path: Path, e: Exception) -> str:
    """The message for a file that is not MCAP; an empty one is a run stopped before its header."""
    from .logread import MCAP_MAGIC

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


def cmd_info(args) -> int:
    from .logfile import reason
    from .logread import summary_info

    path = Path(args.file)
    problem = _readable_log(path)
    if problem:
        _err(problem)
        return EXIT_USAGE
    try:
        info = summary_info(path)
    except ValueError as e:
        _err(_not_a_log(path, e))
        return EXIT_USAGE
    except OSError as e:
        _err(f"cannot read {path}: {reason(e)}")
        return EXIT_USAGE
    if args.json:
        print(json.dumps(info))
        return 0
    state = (
        "complete (summary and index present)"
        if info["complete"]
        else ("NOT finished (no summary: the run was killed or crashed); 'cosim recover' writes an indexed copy")
    )
    if info["damaged"]:
        state = (
            f"DAMAGED: {info['damaged']} of {info['chunks']} chunks fail their CRC check or do not decompress; "
            f"'cosim recover' writes a copy with every intact chunk (the file is "
            + ("otherwise complete)" if info["complete"] else "also NOT finished)")
        )
    print(f"{path}: {state}")
    if info["start_ns"] is not None:
        print(f"time range: {info['start_ns'] / 1e9:.6g} s to {info['end_ns'] / 1e9:.6g} s (simulation time)")
    print(f"{sum(info['topics'].values())} messages on {len(info['topics'])} topics:")
    for topic, n in info["topics"].items():
        print(f"  {topic:<24} {n:>8}  {info['schemas'].get(topic, '')}")
    return 0


def cmd_recover(args) -> int:
    from .logfile import PARTIAL_SUFFIX, CannotWrite, reason
    from .logread import recover

    src = Path(args.file)
    problem = _readable_log(src)
    if problem:
        _err(problem)
        return EXIT_USAGE
    if args.out:
        dst = Path(args.out)
    else:
        stem = src.name[: -len(PARTIAL_SUFFIX)] if src.name.endswith(PARTIAL_SUFFIX) else src.name
        stem = stem[: -len(".mcap")] if stem.endswith(".mcap") else Path(stem).stem
        dst = src.with_name(f"{stem}.recovered.mcap")
    if not dst.parent.is_dir():
        _err(f"cannot write {dst}: no such folder {dst.parent}")
        return EXIT_USAGE
    if dst.is_dir():
        _err(f"cannot write {dst}: it is a folder")
        return EXIT_USAGE
    if dst.exists() and not args.force:
        _err(f"{dst} exists; use --force to overwrite it, or another --out")
        return EXIT_USAGE
    try:
        info = recover(src, dst)
    except ValueError as e:
        _err(_not_a_log(src, e))
        return EXIT_USAGE
    except CannotWrite as e:
        _err(str(e))
        return EXIT_USAGE
    except OSError as e:
        _err(f"cannot read {src}: {reason(e)}")
        return EXIT_USAGE
    n = sum(info["topics"].values())
    end = info["end_ns"] / 1e9 if info["end_ns"] is not None else 0.0
    for d in info["skipped"]:
        _err(f"warning: skipped a damaged {d}")
    skipped = f", {len(info['skipped'])} damaged chunk(s) skipped" if info["skipped"] else ""
    print(f"{dst}: {n} messages up to t = {end:.6g} s, indexed and finished{skipped}")
    return 0


def cmd_bench(args) -> int:
    from .bench import format_bench, run_bench

    if not (args.stop_time > 0 and math.isfinite(args.stop_time)):
        _err(f"--stop-time {args.stop_time!r} must be a number of seconds > 0")
        return EXIT_USAGE
    result = run_bench(args.stop_time, repeat=args.repeat, fmu_dir=args.fmu_dir)
    print(json.dumps(result) if args.json else format_bench(result))
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cosim", description="Quadcopter FMI co-simulation: build, run, record, plot.")
    sub = p.add_subparsers(dest="command", required=True)

    b = sub.add_parser("build", help="build and validate all FMUs and the system file")
    b.add_argument("--out", metavar="DIR", help="destination folder (default: build/fmus in the source tree)")
    b.add_argument("--force", action="store_true", help="rebuild even if the sources did not change")
    b.add_argument(
        "--container",
        action="store_true",
        help="also build QuadcopterSystem.fmu, the closed loop as one FMU (needs fmu-manipulation-toolbox)",
    )
    b.add_argument(
        "--bridge",
        choices=("auto", "native", "pythonfmu"),
        default="auto",
        help="FMI library in the Linux binaries: the project's own, compiled with the C compiler (native), "
        "pythonfmu's (pythonfmu), or native when a compiler is found, else pythonfmu with a warning (auto, default)",
    )
    b.set_defaults(func=cmd_build)

    r = sub.add_parser("run", help="co-simulate a scenario and record it to MCAP")
    from .scenario import builtin_names

    builtins = ", ".join(builtin_names())
    r.add_argument(
        "scenario", metavar="SCENARIO", help=f"a built-in name ({builtins}), a .toml scenario, or an .ssd/.ssp system"
    )
    r.add_argument(
        "--out",
        metavar="FILE.mcap",
        help="log file, never overwritten without --force (default: logs/<scenario>.mcap, replaced by the next "
        "run of the scenario; with --set logs/<scenario>-<hash of the overrides>.mcap)",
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
    r.add_argument("--fmu-dir", metavar="DIR", help="where the FMUs are built (default: build/fmus)")
    r.set_defaults(func=cmd_run)
    from .live import add_cli, add_run_options

    add_run_options(r)

    c = sub.add_parser("check", help="stability of a design: the closed loop linearized about hover")
    c.add_argument(
        "scenario",
        metavar="SCENARIO",
        nargs="?",
        default="paper",
        help=f"a built-in name ({builtins}), a .toml scenario or an .ssd/.ssp system (default: paper)",
    )
    c.add_argument("--set", metavar="NAME=VALUE", action="append", default=[], help="override a parameter")
    c.add_argument("--json", action="store_true", help="print the result as one JSON object")
    c.add_argument("--fmu-dir", metavar="DIR", help="where the FMUs are built (default: build/fmus)")
    c.set_defaults(func=cmd_check)

    be = sub.add_parser("bench", help="speed: co-simulation with and without logging, direct calls, floor")
    be.add_argument("--stop-time", type=float, default=10.0, metavar="S", help="simulated seconds per run (10)")
    be.add_argument("--repeat", type=int, default=2, help="repetitions, the best counts (2)")
    be.add_argument("--json", action="store_true", help="print the result as one JSON object")
    be.add_argument("--fmu-dir", metavar="DIR", help="where the FMUs are built (default: build/fmus)")
    be.set_defaults(func=cmd_bench)

    i = sub.add_parser("info", help="topics, message counts, time range and completeness of a log")
    i.add_argument("file", metavar="FILE.mcap")
    i.add_argument("--json", action="store_true", help="print the result as one JSON object")
    i.set_defaults(func=cmd_info)

    rc = sub.add_parser("recover", help="write an indexed, finished copy of an unfinished log")
    rc.add_argument("file", metavar="FILE.mcap")
    rc.add_argument("--out", metavar="FILE.mcap", help="destination (default: FILE.recovered.mcap)")
    rc.add_argument("--force", action="store_true", help="overwrite the destination")
    rc.set_defaults(func=cmd_recover)

    pl = sub.add_parser("plot", help="draw the paper's figures 3-6 from a log")
    pl.add_argument("file", metavar="FILE.mcap")
    pl.add_argument("--out", metavar="DIR", help="output folder (default: <log>_figures next to the log)")
    pl.set_defaults(func=cmd_plot)
    add_cli(sub)
    from .sweep import add_cli as add_sweep_cli

    add_sweep_cli(sub)
    return p


def run_cli(argv: list[str] | None = None) -> int:
    """Run one command; return its exit code (for calling the CLI in-process).

    One SIGINT or SIGTERM stops every command within about a second, with exit code 130 or
    143 (:mod:`cosim.stopping`): a run stops at its next tick (not inside an FMU, where
    pythonfmu would turn the interruption into fmi2Fatal) and its recorder finishes the log;
    other commands are interrupted where they are. A step that does not return is abandoned
    after a second, the log finished first. A second signal stops at once.
    """
    from . import stopping
    from .extras import EXIT_MISSING_EXTRA, MissingExtra
    from .master import RunInterrupted

    previous = stopping.install()
    try:
        args = build_parser().parse_args(argv)
        if args.command == "replay":  # the replay loop polls for the stop request itself
            with stopping.cooperative():
                return args.func(args)
        return args.func(args)
    except MissingExtra as e:
        _err(str(e))
        return EXIT_MISSING_EXTRA
    except RunInterrupted as e:
        _err(f"{e}; the log, if any, is finished and readable")
        return stopping.exit_code(e.reason)
    except KeyboardInterrupt as e:
        reason = getattr(e, "reason", "SIGINT")
        _err(f"stopped by {reason}; the log, if any, is finished and readable")
        return stopping.exit_code(reason)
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
    from . import stopping

    previous = stopping.install()  # first: a signal during the imports below is no traceback
    try:
        try:
            code = run_cli(argv)
        except BrokenPipeError:  # output piped into head and the like
            code = 0
            sys.stdout = None
        except KeyboardInterrupt as e:  # a signal before run_cli's own handling
            reason = getattr(e, "reason", "SIGINT")
            _err(f"stopped by {reason}")
            code = stopping.exit_code(reason)
        from . import scratch

        scratch.cleanup()
    except KeyboardInterrupt as e:  # a signal while cleaning up: clean up and leave with its code
        from . import scratch

        scratch.cleanup()
        code = stopping.exit_code(getattr(e, "reason", "SIGINT"))
    finally:
        stopping.restore(previous)
    from .fmi import FmuLibrary

    if FmuLibrary.needs_hard_exit():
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
