"""``cosim plot FILE.mcap [--out DIR]``: the paper's figures 3-6 from a log (or one figure per instance)."""

from __future__ import annotations

from pathlib import Path

from .common import EXIT_USAGE, check_figures_dir, err, print_warnings, readable_log


def register(subparsers) -> None:
    pl = subparsers.add_parser("plot", help="draw the paper's figures 3-6 from a log")
    pl.add_argument("file", metavar="FILE.mcap", help="a log written by cosim run (finished or not)")
    pl.add_argument("--out", metavar="DIR", help="output folder (default: <log>_figures next to the log)")
    pl.set_defaults(func=main)


def main(args) -> int:
    """Draw a log's figures; exit 2, saying why, when nothing can be drawn."""
    import warnings

    from cosim.analysis.plot import plot_report
    from cosim.log.files import reason

    path = Path(args.file)
    problem = readable_log(path)
    if problem:
        err(problem)
        return EXIT_USAGE
    out = Path(args.out) if args.out else path.parent / f"{path.stem}_figures"
    problem = check_figures_dir(out, "give another folder with --out DIR")
    if problem:
        err(problem)
        return EXIT_USAGE
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            report = plot_report(path, out)
    except ValueError as e:
        err(str(e))
        return EXIT_USAGE
    except OSError as e:
        what = "read" if e.filename is not None and Path(e.filename) == path else "write"
        err(f"cannot {what} {e.filename or out}: {reason(e)}")
        return EXIT_USAGE
    print_warnings([w for w in caught if issubclass(w.category, UserWarning)])
    for note in report.notes:
        err(note)
    if not report.written:
        err(f"nothing drawn from {path}")
        return EXIT_USAGE
    if not report.paper:
        err(
            f"not the paper's system: drew every numeric output channel over time, one figure per instance "
            f"({len(report.written)}), into {out}"
        )
    for p in report.written:  # stdout: the files written, one per line
        print(p)
    return 0
