"""``cosim recover FILE.mcap [--out FILE.mcap] [--force]``: an indexed, finished copy of an unfinished log."""

from __future__ import annotations

from pathlib import Path

from .common import EXIT_USAGE, err, not_a_log, readable_log


def register(subparsers) -> None:
    rc = subparsers.add_parser("recover", help="write an indexed, finished copy of an unfinished log")
    rc.add_argument("file", metavar="FILE.mcap", help="the log or the .partial file a killed run left")
    rc.add_argument("--out", metavar="FILE.mcap", help="destination (default: FILE.recovered.mcap)")
    rc.add_argument("--force", action="store_true", help="overwrite the destination")
    rc.set_defaults(func=main)


def main(args) -> int:
    from cosim.log.files import PARTIAL_SUFFIX, CannotWrite, reason
    from cosim.log.mcapio import NothingToRecover, recover
    from cosim.log.records import skipped_summary

    src = Path(args.file)
    problem = readable_log(src)
    if problem:
        err(problem)
        return EXIT_USAGE
    if args.out:
        dst = Path(args.out)
    else:
        stem = src.name[: -len(PARTIAL_SUFFIX)] if src.name.endswith(PARTIAL_SUFFIX) else src.name
        stem = stem[: -len(".mcap")] if stem.endswith(".mcap") else Path(stem).stem
        dst = src.with_name(f"{stem}.recovered.mcap")
    if not dst.parent.is_dir():
        err(f"cannot write {dst}: no such folder {dst.parent}")
        return EXIT_USAGE
    if dst.is_dir():
        err(f"cannot write {dst}: it is a folder")
        return EXIT_USAGE
    if dst.exists() and not args.force:
        err(f"{dst} exists; use --force to overwrite it, or another --out")
        return EXIT_USAGE
    try:
        info = recover(src, dst)
    except NothingToRecover as e:
        err(f"{e}; nothing written")
        return EXIT_USAGE
    except ValueError as e:
        err(not_a_log(src, e))
        return EXIT_USAGE
    except CannotWrite as e:
        err(str(e))
        return EXIT_USAGE
    except OSError as e:
        err(f"cannot read {src}: {reason(e)}")
        return EXIT_USAGE
    if info.get("moved_aside") is not None:
        err(f"note: a partial file a killed process left beside {dst} was moved to {info['moved_aside']}")
    n = sum(info["topics"].values())
    end = info["end_ns"] / 1e9 if info["end_ns"] is not None else 0.0
    for d in info["skipped"]:
        err(f"warning: skipped a damaged {d}" if d.startswith("chunk") else f"warning: {d}")
    skipped = f", {len(info['skipped'])} damaged chunk(s) skipped" if info["skipped"] else ""
    if info["skipped_bytes"] or info["duplicates"]:
        skipped += f" ({skipped_summary(info['skipped']).split('; ', 1)[-1]})"
    print(f"{dst}: {n} messages up to t = {end:.6g} s, indexed and finished{skipped}")
    return 0
