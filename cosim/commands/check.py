"""``cosim check [SCENARIO] [--set NAME=VALUE ...] [--json] [--fmu-dir DIR]``: stability of a design.

Exit code 0 for a stable design, 4 (:data:`~cosim.commands.common.EXIT_UNSTABLE`) for one that is
unstable in continuous time or sampled at the chosen rates, so that a script can branch on it.

Also :func:`resolve`, the system resolved and every value checked before a run, once per
command, which ``cosim run`` shares.
"""

from __future__ import annotations

import json

from .common import EXIT_FAILED, EXIT_UNSTABLE, EXIT_USAGE, err, json_safe, print_problems, problems


def register(subparsers) -> None:
    from cosim.scenario.load import builtin_names

    c = subparsers.add_parser("check", help="stability of a design: the closed loop linearized about hover")
    c.add_argument(
        "scenario",
        metavar="SCENARIO",
        nargs="?",
        default="paper",
        help=f"a built-in name ({', '.join(builtin_names())}), a .toml scenario or an .ssd/.ssp system "
        "(default: paper)",
    )
    c.add_argument("--set", metavar="NAME=VALUE", action="append", default=[], help="override a parameter")
    c.add_argument("--json", action="store_true", help="print the result as one JSON object")
    c.add_argument("--fmu-dir", metavar="DIR", help="where the FMUs are built (default: build/fmus)")
    c.set_defaults(func=main)


def main(args) -> int:
    from cosim.analysis.stability import InvalidDesign, NotApplicable, check_scenario, format_report
    from cosim.core.fmi import FmuError
    from cosim.core.system import SystemFileError
    from cosim.scenario.load import ScenarioError, load_scenario, with_overrides

    try:
        scenario = with_overrides(load_scenario(args.scenario), sets=args.set)
        resolved = resolve(scenario, args.fmu_dir)
        if isinstance(resolved, int):
            return resolved
        st = check_scenario(scenario, args.fmu_dir, resolved=resolved)
    except ScenarioError as e:
        print_problems(e)
        return EXIT_USAGE
    except InvalidDesign as e:
        for p in e.problems:
            err(f"invalid design: {p}")
        return EXIT_USAGE
    except (NotApplicable, SystemFileError, FmuError) as e:
        err(str(e))
        return EXIT_USAGE
    except (ValueError, KeyError) as e:
        err(f"invalid design: {e}")
        return EXIT_USAGE
    if args.json:
        print(json.dumps(json_safe(st.as_dict())))
    else:
        print(format_report(st))
    return 0 if st.stable and st.sampled_stable else EXIT_UNSTABLE


def resolve(scenario, fmu_dir):
    """Resolve the system (building the FMUs if needed, said on stderr) and check every value.

    Returns the :class:`~cosim.scenario.resolve.ResolvedRun` when the run can go ahead (the
    command hands it on: nothing resolves the system again), else the exit code after printing
    every problem.
    """
    import os

    from build_fmu import BuildError
    from cosim.core.system import SystemFileError
    from cosim.scenario.resolve import resolve_run
    from cosim.scenario.validate import ValidationError

    where = fmu_dir or os.environ.get("COSIM_FMU_DIR", "").strip()
    if where and os.path.exists(where) and not os.path.isdir(where):
        name = "--fmu-dir" if fmu_dir else "COSIM_FMU_DIR"
        err(f"{name} {where}: a file, not a folder; give the folder the FMUs are built into (default build/fmus)")
        return EXIT_USAGE
    try:
        return resolve_run(scenario, fmu_dir, announce=err)
    except (ValidationError, SystemFileError) as e:
        problems(e)
        return EXIT_USAGE
    except BuildError as e:
        err(str(e))
        return EXIT_FAILED
