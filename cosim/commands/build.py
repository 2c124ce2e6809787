"""``cosim build [--out DIR] [--force] [--container] [--bridge auto|native|pythonfmu] [--standalone]``."""

from __future__ import annotations

from .common import EXIT_FAILED, err


def register(subparsers) -> None:
    b = subparsers.add_parser("build", help="build and validate all FMUs and the system file")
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
    b.add_argument(
        "--standalone",
        action="store_true",
        help="FMUs that carry their own Python runtime and run where no Python is installed (docs/fmus.md)",
    )
    b.set_defaults(func=main)


def main(args) -> int:
    from build_fmu import BuildError, build

    try:
        result = build(
            args.out,
            force=args.force,
            container=args.container,
            bridge_kind=args.bridge,
            standalone_fmus=args.standalone,
            announce=err,
        )
    except BuildError as e:
        err(str(e))
        return EXIT_FAILED
    import json

    from build_fmu.builder import STAMP_FILE

    state = "built" if result.rebuilt else "up to date (sources unchanged)"
    try:  # fmpy validated them when they were built (the stamp says which fmpy)
        by = json.loads((result.out_dir / STAMP_FILE).read_text()).get("validated", {}).get("by", "fmpy")
    except (OSError, ValueError):
        by = "fmpy"
    library = {"native": "the project's FMI library", "pythonfmu": "pythonfmu's FMI library (fallback)"}
    runtime = ", each with its own Python runtime" if result.standalone else ""
    print(f"FMUs {state} in {result.out_dir}, Linux binaries: {library[result.bridge]}{runtime}:")
    for path in result.fmus.values():
        print(f"  {path.name:<26} {path.stat().st_size / 1e3:8.0f} kB  validated by {by} when built: no problems")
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
