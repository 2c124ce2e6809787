"""``cosim replay FILE.mcap``, and the live view's options of ``cosim run``.

::

    cosim run SCENARIO ... [--live] [--realtime] [--host H] [--port P] [--live-wait S] [--live-linger S]
    cosim replay FILE.mcap [--speed X] [--host H] [--port P] [--loop] [--wait S] [--linger S]

What the live view does: :mod:`cosim.live`.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from ..live.server import DEFAULT_HOST, DEFAULT_PORT
from .common import EXIT_USAGE, err, readable_log

if TYPE_CHECKING:  # the master brings numpy and fmpy: imported by the run that uses it, not by --help
    from cosim.core.master import Observer


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number (0-65535; 0: any free port)") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"port {port} is out of range (0-65535; 0: any free port)")
    return port


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not (math.isfinite(value) and value >= 0):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number of seconds >= 0")
    return value


def _speed(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"speed {text!r} must be a finite number > 0 (1: real time)")
    return value


def _add_server_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--host",
        default=DEFAULT_HOST,
        metavar="HOST",
        help=f"address the WebSocket server listens on (default {DEFAULT_HOST}, this machine only)",
    )
    p.add_argument(
        "--port",
        type=_port,
        default=DEFAULT_PORT,
        metavar="PORT",
        help=f"its TCP port (default {DEFAULT_PORT}; 0: any free port, printed on stderr)",
    )


def add_live_options(run_parser: argparse.ArgumentParser) -> None:
    """Add ``--live``, ``--realtime``, ``--host``, ``--port``, ``--live-wait``, ``--live-linger`` to ``cosim run``.

    Parameters
    ----------
    run_parser : argparse.ArgumentParser
        The ``run`` sub-parser; :func:`live_sinks_and_observers` reads what these options set.
    """
    g = run_parser.add_argument_group("live view (Foxglove WebSocket, foxglove-sdk)")
    g.add_argument(
        "--live",
        action="store_true",
        help="also stream every channel to Foxglove / Lichtblick over WebSocket (simulation time)",
    )
    g.add_argument("--realtime", action="store_true", help="pace the run to wall time; reports when it cannot keep up")
    _add_server_options(g)
    g.add_argument(
        "--live-wait",
        type=_seconds,
        default=0.0,
        metavar="S",
        help="with --live: wait up to S seconds for a viewer to subscribe before the run's "
        "first message (default 0: do not wait)",
    )
    g.add_argument(
        "--live-linger",
        type=_seconds,
        default=1.0,
        metavar="S",
        help="with --live: keep serving up to S seconds after the run while a viewer is "
        "subscribed, so that it receives everything (default 1)",
    )


def live_sinks_and_observers(args: argparse.Namespace) -> tuple[list, list[Observer], Callable[[], dict | None]]:
    """What ``cosim run`` passes to ``run_scenario`` for ``--live`` and ``--realtime``.

    Starts the live server (and says so on stderr) when ``args.live`` is set.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed ``cosim run`` options (:func:`add_live_options`); missing options count as unset.

    Returns
    -------
    sinks : list
        For ``run_scenario(..., sinks=...)``: a :class:`LiveSink` with ``--live``, else empty.
    observers : list
        For ``run_scenario(..., extra_observers=...)``: a :class:`RealtimePacer` with
        ``--realtime``, else empty.
    close : callable
        Call it once after the run, also when it failed: it stops the server and returns the
        report for the summary (``{"url", "messages", "clients"}`` for the live view and
        ``"realtime"``: :meth:`RealtimePacer.report`), or None without either option. It
        warns on stderr when the run could not keep up with real time.

    Raises
    ------
    LiveError
        If the server cannot start (foxglove-sdk missing, address in use).
    """
    from ..live import LiveSink, RealtimePacer

    sinks: list = []
    observers: list[Observer] = []
    sink = None
    pacer = None
    if getattr(args, "live", False):
        sink = LiveSink(
            getattr(args, "host", DEFAULT_HOST),
            getattr(args, "port", DEFAULT_PORT),
            wait=getattr(args, "live_wait", 0.0),
        )
        waiting = f", waiting up to {args.live_wait:g} s for a viewer" if getattr(args, "live_wait", 0) else ""
        err(f"live view on {sink.url}{waiting} (Foxglove / Lichtblick: Open connection > Foxglove WebSocket)")
        sinks.append(sink)
    if getattr(args, "realtime", False):
        pacer = RealtimePacer()
        observers.append(pacer)
    done: list[dict | None] = []

    def close() -> dict | None:
        if done:
            return done[0]
        report: dict = {}
        if sink is not None:
            sink.close(linger=getattr(args, "live_linger", 1.0))
            report.update(url=sink.url, messages=sink.messages, clients=sink.clients, waited_s=sink.waited_s)
        if pacer is not None:
            report["realtime"] = pacer.report()
            w = pacer.warning()
            if w:
                err(f"warning: {w}")
        done.append(report or None)
        return done[0]

    return sinks, observers, close


def _schedule_problem(path: Path, speed: float) -> str | None:
    """Why replay cannot pace this log at ``speed``, or None: its last message would be due
    later than the longest wait the platform can schedule (``threading.TIMEOUT_MAX``, about 292
    years), as a message at t = 2^63 ns is at speed 1. Raises ValueError if it is not MCAP."""
    import threading

    from cosim.log.index import _indexed_summary
    from cosim.log.records import _check_magic
    from cosim.log.summary import _count_streaming

    with open(path, "rb") as f:
        _check_magic(f, path)
        summary = _indexed_summary(f)
        stats = summary.statistics if summary is not None else None
        if stats is not None:
            start, end = (stats.message_start_time, stats.message_end_time) if stats.message_count else (None, None)
        else:
            _, _, start, end = _count_streaming(f)
    if start is None:
        return None
    wait = (end - start) / 1e9 / speed
    if wait <= threading.TIMEOUT_MAX:
        return None
    return (
        f"{path}: its messages span log times {start} ns to {end} ns, so at speed {speed:g} replay would "
        f"have to wait {wait:.3g} s for the last one; it cannot wait longer than {threading.TIMEOUT_MAX:.3g} s "
        "(the platform's longest timeout). A cosim log's times are nanoseconds from its run's start: "
        "give a log of a run, or a --speed that brings the wait within reach"
    )


def main(args: argparse.Namespace) -> int:
    """``cosim replay FILE.mcap``: serve a log to Foxglove / Lichtblick; exit 0, or 2 on bad input."""
    from ..live import LiveError, LiveSink
    from ..live.replay import replay  # the function: once imported, cosim.live.replay is also the module's name
    from ..live.server import stop_requested

    path = Path(args.file)
    problem = readable_log(path)
    if problem:
        err(problem if path.exists() else f"{problem} (give the .mcap log of a run, e.g. logs/paper.mcap)")
        return EXIT_USAGE
    try:
        problem = _schedule_problem(path, args.speed)
    except ValueError as e:
        err(f"{e}; give the .mcap log of a run")
        return EXIT_USAGE
    except OSError as e:
        err(f"cannot read {path}: {e}")
        return EXIT_USAGE
    if problem:
        err(problem)
        return EXIT_USAGE
    try:
        sink = LiveSink(args.host, args.port)
    except LiveError as e:
        err(str(e))
        return EXIT_USAGE
    try:
        wait = args.wait
        until = "until a viewer subscribes" if wait is None else f"up to {wait:g} s for a viewer" if wait else ""
        err(
            f"replaying {path} on {sink.url} at speed {args.speed:g}"
            + (f", waiting {until}" if until else "")
            + " (Foxglove / Lichtblick: Open connection > Foxglove WebSocket)"
        )
        result = replay(path, sink, speed=args.speed, loop=args.loop, wait=wait)
    except ValueError as e:
        err(str(e))
        return EXIT_USAGE
    finally:
        sink.close(linger=args.linger)
    reason = stop_requested()
    if reason:
        err(f"replay stopped by {reason} after {result.messages} messages")
        return 143 if reason == "SIGTERM" else 130
    state = "" if result.complete else " (unfinished log: its complete chunks)"
    if result.skipped:
        err(f"warning: {path}: {result.skipped}; every intact chunk was replayed")
    print(
        f"replayed {result.messages} messages{state}, {result.log_s:.3f} s of log in {result.wall_s:.2f} s "
        f"({result.passes} pass{'es' if result.passes != 1 else ''}, {sink.clients} client(s))"
    )
    return 0


def register(subparsers) -> None:
    """Register ``cosim replay FILE.mcap [--speed X] [--host H] [--port P] [--loop] [--wait S] [--linger S]``.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        What ``ArgumentParser.add_subparsers`` returned (:func:`cosim.cli.build_parser`).
    """
    p = subparsers.add_parser("replay", help="serve a recorded log to Foxglove / Lichtblick over WebSocket")
    p.add_argument("file", metavar="FILE.mcap", help="a log written by cosim run (finished or not)")
    p.add_argument("--speed", type=_speed, default=1.0, metavar="X", help="log seconds per wall second (default 1)")
    _add_server_options(p)
    p.add_argument("--loop", action="store_true", help="start over at the end (until Ctrl-C)")
    p.add_argument(
        "--wait",
        type=_seconds,
        default=None,
        metavar="S",
        help="wait up to S seconds for a viewer to subscribe before publishing "
        "(default: until one does; 0: start at once)",
    )
    p.add_argument(
        "--linger",
        type=_seconds,
        default=1.0,
        metavar="S",
        help="keep serving up to S seconds after the end while a viewer is subscribed (default 1)",
    )
    p.set_defaults(func=main)
