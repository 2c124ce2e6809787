"""``cosim sweep-plot DIR [--out FILE.png] [--color PARAM]``: the trade-off of a sweep, Pareto front marked."""

from __future__ import annotations

import os
from pathlib import Path

from .common import EXIT_USAGE, err, print_problems


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sweep-plot", help="plot energy against RMS tracking error of a sweep, Pareto front marked"
    )
    p.add_argument("dir", metavar="DIR", help="the output folder of cosim sweep")
    p.add_argument("--out", metavar="FILE.png", help="image to write (default: DIR/tradeoff.png)")
    p.add_argument("--color", metavar="PARAM", help="colour by this varied parameter only (default: one panel each)")
    p.set_defaults(func=main)


def main(args) -> int:
    """``cosim sweep-plot``: energy against RMS tracking error, Pareto front marked, as PNG."""
    from ..sweep.plot import pareto_rows, plot_sweep
    from ..sweep.results import RESULTS_FILE  # here: the sweep package costs every command tens of ms
    from ..sweep.spec import SweepError

    folder = Path(args.dir)
    if not os.path.lexists(folder / RESULTS_FILE):
        err(f"no {RESULTS_FILE} in {folder}; give the --out folder of a cosim sweep")
        return EXIT_USAGE
    try:
        path = plot_sweep(folder, args.out, color=args.color)
        front = pareto_rows(folder)
    except SweepError as e:  # results.csv or sweep.json that no sweep wrote
        print_problems(e)
        return EXIT_USAGE
    except ValueError as e:
        err(str(e))
        return EXIT_USAGE
    print(path)
    if front:
        print("Pareto front (lowest energy for its RMS error):")
        for row in front:
            print("  " + row)
    return 0
