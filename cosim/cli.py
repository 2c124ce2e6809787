"""The ``cosim`` command line (**contract**, ARCHITECTURE "Command line").

::

    cosim build [--out DIR] [--force] [--container] [--bridge auto|native|pythonfmu]
    cosim run SCENARIO [--out FILE.mcap] [--set NAME=VALUE ...] [--stop-time S] [--json] [--no-log]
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
        result = build(
            args.out, force=args.force, container=args.container, bridge_kind=args.bridge, announce=_err
        )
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
    m = s.get("metrics") or {}
    if m:
        print("metrics:")
        for k, v in m.items():
            print(f"  {k:<32} {v:.6g}" if isinstance(v, float) else f"  {k:<32} {v}")


def cmd_run(args) -> int:
    from build_fmu import BuildError

    from .fmi import FmuError
    from .master import ConfigurationError, NonFiniteError
    from .recorder import RecorderError
    from .run import default_log_path, override_tag, run_scenario
    from .scenario import ScenarioError, load_scenario, with_overrides
    from .system import SystemFileError

    try:
        scenario = with_overrides(load_scenario(args.scenario), sets=args.set, stop_time=args.stop_time)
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
    stability = _stability_warnings(scenario, args.fmu_dir)
    from .live import LiveError, live_sinks_and_observers

    try:
        sinks, live_observers, close_live = live_sinks_and_observers(args)
    except LiveError as e:
        _err(str(e))
        return EXIT_USAGE
    live = None
    try:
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
    except (FmuError, NonFiniteError, RecorderError) as e:
        _err(f"run failed: {e}")
        if log is not None and log.exists():
            _err(f"the log {log} is finished and holds everything up to the failure")
        return EXIT_FAILED
    finally:
        live = close_live()
    summary = result.summary
    if live:
        summary["live"] = live
        waited = live.get("waited_s") or 0.0
        if waited > 0:  # the wait for a viewer is not simulation: keep it out of the speed
            summary["viewer_wait_s"] = waited
            summary["wall_s"] = max(summary["wall_s"] - waited, 1e-9)
            summary["real_time_factor"] = summary["stop_time"] / summary["wall_s"]
    if stability is not None:
        summary["stability"] = stability
    if log is not None and not args.no_plot:
        from .plot import plot_log

        out_dir = log.parent / f"{log.stem}_figures"
        if not args.json:
            _err(f"drawing the figures into {out_dir} (a few seconds)")
        summary["figures"] = [str(p) for p in plot_log(log, out_dir)]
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
    """Check the design before flying it; print a warning when a loop is unstable."""
    from .analysis import NotApplicable, check_scenario

    try:
        st = check_scenario(scenario, fmu_dir)
    except NotApplicable:
        return None
    except (ValueError, KeyError) as e:  # invalid designs are reported by the run itself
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
    from .analysis import NotApplicable, check_scenario, format_report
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
    except (NotApplicable, SystemFileError) as e:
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


def cmd_plot(args) -> int:
    from .plot import plot_log

    path = Path(args.file)
    if not path.exists():
        _err(f"no such file {path}")
        return EXIT_USAGE
    out = Path(args.out) if args.out else path.parent / f"{path.stem}_figures"
    try:
        written = plot_log(path, out)
    except ValueError as e:
        _err(str(e))
        return EXIT_USAGE
    for p in written:
        print(p)
    return 0


def cmd_info(args) -> int:
    from .logread import summary_info

    path = Path(args.file)
    if not path.exists():
        _err(f"no such file {path}")
        return EXIT_USAGE
    try:
        info = summary_info(path)
    except ValueError as e:
        _err(str(e))
        return EXIT_USAGE
    if args.json:
        print(json.dumps(info))
        return 0
    state = (
        "complete (summary and index present)"
        if info["complete"]
        else ("NOT finished (no summary: the run was killed or crashed); 'cosim recover' writes an indexed copy")
    )
    print(f"{path}: {state}")
    if info["start_ns"] is not None:
        print(f"time range: {info['start_ns'] / 1e9:.6g} s to {info['end_ns'] / 1e9:.6g} s (simulation time)")
    print(f"{sum(info['topics'].values())} messages on {len(info['topics'])} topics:")
    for topic, n in info["topics"].items():
        print(f"  {topic:<24} {n:>8}  {info['schemas'].get(topic, '')}")
    return 0


def cmd_recover(args) -> int:
    from .logread import recover

    src = Path(args.file)
    if not src.exists():
        _err(f"no such file {src}")
        return EXIT_USAGE
    dst = Path(args.out) if args.out else src.with_name(f"{src.stem}.recovered.mcap")
    if dst.exists() and not args.force:
        _err(f"{dst} exists; use --force to overwrite it, or another --out")
        return EXIT_USAGE
    try:
        info = recover(src, dst)
    except ValueError as e:
        _err(str(e))
        return EXIT_USAGE
    n = sum(info["topics"].values())
    end = info["end_ns"] / 1e9 if info["end_ns"] is not None else 0.0
    print(f"{dst}: {n} messages up to t = {end:.6g} s, indexed and finished")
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


_SIGNAL_EXIT = {"SIGINT": 130, "SIGTERM": 143}


def _on_signal(signum, frame):
    import signal

    from .master import _stop_request, request_stop

    name = signal.Signals(signum).name
    if _stop_request:  # a second signal: stop now, wherever we are
        raise KeyboardInterrupt(name)
    request_stop(name)


def run_cli(argv: list[str] | None = None) -> int:
    """Run one command; return its exit code (for calling the CLI in-process).

    SIGINT and SIGTERM ask the run to stop at its next tick (not inside an FMU, where pythonfmu
    would turn the interruption into fmi2Fatal); the master unwinds, its observers finish the
    MCAP file (summary and index written), and the exit code is 130 (SIGINT) or 143 (SIGTERM).
    A second signal stops at once.
    """
    import signal

    from .master import RunInterrupted, clear_stop_request

    args = build_parser().parse_args(argv)
    clear_stop_request()
    previous = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    from .extras import EXIT_MISSING_EXTRA, MissingExtra

    try:
        return args.func(args)
    except MissingExtra as e:
        _err(str(e))
        return EXIT_MISSING_EXTRA
    except RunInterrupted as e:
        _err(f"{e}; the log, if any, is finished and readable")
        return _SIGNAL_EXIT.get(e.reason, 130)
    except KeyboardInterrupt:
        _err("interrupted; the log, if any, is finished and readable")
        return 130
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``cosim`` script: run, then exit with the command's exit code.

    A process that loaded pythonfmu's own binary (the fallback when the project's FMI library
    cannot be compiled, or a foreign pythonfmu FMU) can abort at interpreter exit ("corrupted
    double-linked list", exit 134 / -6: the binary's finalizer runs after Python's), which would
    turn a success or a clean failure into a crash (PITFALLS, pythonfmu 9). Everything the
    command writes is closed before it returns, so then the process leaves with ``os._exit``
    after flushing its streams, skipping the finalizers; with only the project's library loaded
    it exits normally.
    """
    try:
        code = run_cli(argv)
    except BrokenPipeError:  # output piped into head and the like
        code = 0
        sys.stdout = None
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
