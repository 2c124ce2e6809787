"""``cosim sweep SPEC.toml``: many co-simulations of one scenario on Dask, one row of results per run.

::

    cosim sweep SPEC.toml [--out DIR] [--workers N] [--scheduler ADDRESS] [--logs]
                          [--resume] [--force] [--strict] [--fmu-dir DIR] [--dry-run]

What a sweep is, its files and exit codes: :mod:`cosim.sweep`.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

from cosim.scenario.load import builtin_sweeps

from .common import EXIT_FAILED, EXIT_USAGE, err, print_problems, tick_loop_problem

if TYPE_CHECKING:
    from ..sweep import SweepResult, SweepStart


def _sweep_package():
    """:mod:`cosim.sweep`, imported when the command runs, not when the parser is built: the
    package brings Dask's client code, tens of milliseconds that every other command would pay.
    A signal during the import is acted on after it, as during the parser's imports."""
    from cosim.run import stopping

    with stopping.deferred():
        import cosim.sweep as sweep
    return sweep


def register(subparsers) -> None:
    s = subparsers.add_parser(
        "sweep",
        help="run many co-simulations of a scenario on Dask, results to a CSV table",
        description="Expand SPEC (grid and seeded random draws over FMU parameters) into runs, co-simulate them on "
        "a local Dask cluster (or an existing one) and write DIR/results.csv as they finish.",
    )
    s.add_argument(
        "spec", metavar="SPEC.toml", help=f"a sweep file, or a built-in sweep ({', '.join(builtin_sweeps())})"
    )
    s.add_argument("--out", metavar="DIR", help="output folder (default: logs/<name>-sweep)")
    s.add_argument("--workers", type=int, metavar="N", help="worker processes of the local cluster (default: cores)")
    s.add_argument("--scheduler", metavar="ADDRESS", help="use an existing Dask cluster, e.g. tcp://10.0.0.5:8786")
    s.add_argument("--logs", action="store_true", help="write an MCAP log per run to DIR/logs/<run_id>.mcap")
    s.add_argument("--resume", action="store_true", help="keep the ok rows of DIR/results.csv, run the rest")
    s.add_argument("--force", action="store_true", help="replace an existing DIR/results.csv")
    s.add_argument("--strict", action="store_true", help="exit 1 when any run failed (default: only when all did)")
    s.add_argument("--fmu-dir", metavar="DIR", help="where the FMUs are built (default: build/fmus)")
    s.add_argument(
        "--dry-run", action="store_true", help="check the spec and print the plan (runs, columns) without running"
    )
    s.set_defaults(func=main)


def main(args) -> int:
    """``cosim sweep``: run a sweep; exit 0 done, 1 the sweep failed, 2 bad input."""
    sweep = _sweep_package()
    from build_fmu import BuildError
    from cosim.log.files import CannotWrite
    from cosim.util.extras import require

    if args.scheduler and args.workers is not None:
        err("--workers sets the size of the local cluster; with --scheduler the cluster has its own workers")
        return EXIT_USAGE
    if args.workers is not None and args.workers < 1:
        err(f"--workers {args.workers} must be >= 1")
        return EXIT_USAGE
    if args.resume and args.force:
        err("--resume continues a sweep, --force replaces it: give one")
        return EXIT_USAGE
    problem = tick_loop_problem()
    if problem:
        err(problem)
        return EXIT_USAGE
    try:
        spec = sweep.load_spec(args.spec)
        plan = sweep.prepare(spec, fmu_dir=args.fmu_dir)
    except sweep.SweepError as e:
        print_problems(e)
        return EXIT_USAGE
    except BuildError as e:
        err(str(e))
        return EXIT_FAILED
    out = Path(args.out) if args.out else Path("logs") / f"{spec.name}-sweep"
    if args.dry_run:
        print(sweep.format_plan(plan, out))
        return 0
    require("distributed", "sweep")  # MissingExtra: the command line names the extra, exit 3
    progress = _Progress(spec.name)
    try:
        result = sweep.run_sweep(
            plan,
            out,
            workers=args.workers,
            scheduler=args.scheduler,
            logs=args.logs,
            resume=args.resume,
            force=args.force,
            on_start=progress.start,
            on_result=progress.result,
        )
    except sweep.SweepError as e:
        print_problems(e)
        return EXIT_USAGE
    except sweep.SweepRunError as e:
        err(f"sweep failed: {e}")
        return EXIT_FAILED
    except CannotWrite as e:  # results.csv, sweep.json or a run's log: a link, a device, a folder
        err(str(e))
        return EXIT_USAGE
    except KeyboardInterrupt as e:
        progress.close()
        reason = getattr(e, "reason", "SIGINT")
        if (out / sweep.RESULTS_FILE).is_file():
            err(f"stopped by {reason}; the finished runs are in {out / sweep.RESULTS_FILE}; --resume continues")
        else:
            err(f"stopped by {reason} before any run finished; nothing was written to {out}")
        return 143 if reason == "SIGTERM" else 130
    finally:
        progress.close()
    return _report(spec.name, result, strict=args.strict)


class _Progress:
    """What the sweep says when its workers are ready, and a progress bar of runs done and failed."""

    def __init__(self, name: str):
        self.name = name
        self.bar = None

    def start(self, s: SweepStart) -> None:
        skipped = f", {s.n_skipped} already done" if s.n_skipped else ""
        err(f"sweep {self.name}: {s.n_todo} runs{skipped} on {s.where}; FMUs shipped to the workers through Dask")
        for w in s.warnings:
            err(w)
        if s.dashboard:
            err(f"Dask dashboard: {s.dashboard}")
        from tqdm import tqdm

        self.bar = tqdm(
            total=s.n_todo,
            desc="sweep",
            unit="run",
            file=sys.stderr,
            dynamic_ncols=True,
            disable=None,
            postfix="0 failed",
            bar_format="{desc}: {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} runs{postfix} "
            "[{elapsed} elapsed, {remaining} left]",
        )

    def result(self, row: dict, r: SweepResult) -> None:
        if self.bar is not None:
            self.bar.set_postfix_str(f"{r.n_failed} failed", refresh=False)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _report(name: str, result: SweepResult, *, strict: bool) -> int:
    """Print what the sweep did; exit 1 when every run failed (or any, with ``--strict``)."""
    ran = result.n_ok + result.n_failed
    skipped = f", {result.n_skipped} skipped (already ok)" if result.n_skipped else ""
    print(
        f"sweep {name}: {ran} runs, {result.n_ok} ok, {result.n_failed} failed{skipped} "
        f"in {result.wall_s:.1f} s; results: {result.results}"
    )
    if result.n_failed:
        runs = "run" if result.n_failed == 1 else "runs"
        err(f"{result.n_failed} {runs} failed; the error column of {result.results} says why")
    if ran and result.n_ok == 0 and result.n_skipped == 0:
        err("every run failed: check the error column (a wrong parameter range, or workers that cannot run the FMUs)")
        return EXIT_FAILED
    if strict and result.n_failed:
        return EXIT_FAILED
    return 0
