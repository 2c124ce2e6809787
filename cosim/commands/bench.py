"""``cosim bench [--json] [--stop-time S] [--repeat N] [--fmu-dir DIR]``: the speed benchmark."""

from __future__ import annotations

import json
import math

from .common import EXIT_USAGE, err


def register(subparsers) -> None:
    be = subparsers.add_parser("bench", help="speed: co-simulation with and without logging, direct calls, floor")
    be.add_argument("--stop-time", type=float, default=10.0, metavar="S", help="simulated seconds per run (10)")
    be.add_argument(
        "--repeat", type=_repeat, default=2, metavar="N", help="repetitions, the best counts (2; at least 1)"
    )
    be.add_argument("--json", action="store_true", help="print the result as one JSON object")
    be.add_argument("--fmu-dir", metavar="DIR", help="where the FMUs are built (default: build/fmus)")
    be.add_argument(
        "--tick-loop",
        choices=("auto", "c", "python"),
        help="the master's tick loop: the compiled one where the run allows it (auto, the default, also "
        "$COSIM_TICK_LOOP), always that one (c), or the Python reference (python)",
    )
    be.set_defaults(func=main)


def _repeat(text: str) -> int:
    """``--repeat N``: a whole number of rounds, at least one (the best of zero rounds is nothing)."""
    import argparse

    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be a whole number of rounds >= 1")
    return n


def main(args) -> int:
    from cosim.bench.pipeline import format_bench, run_bench

    if not (args.stop_time > 0 and math.isfinite(args.stop_time)):
        err(f"--stop-time {args.stop_time!r} must be a number of seconds > 0")
        return EXIT_USAGE
    from cosim.core.cloop import ENV, tick_loop_mode

    try:
        loop = tick_loop_mode(args.tick_loop)
    except ValueError as e:  # only the environment's value can be wrong: the option has its choices
        err(f"${ENV}: {e}")
        return EXIT_USAGE
    result = run_bench(args.stop_time, repeat=args.repeat, fmu_dir=args.fmu_dir, tick_loop=loop)
    print(json.dumps(result) if args.json else format_bench(result))
    return 0
