"""``cosim info FILE.mcap [--json]``: topics, message counts, time range and completeness of a log.

Exit code 0 for a finished, intact log; 5 (:data:`~cosim.commands.common.EXIT_UNFINISHED`) for one
without its summary (a killed run); 6 (:data:`~cosim.commands.common.EXIT_DAMAGED`) when the file is
not as its writer left it (damaged chunks, bytes skipped, a duplicated chunk, an index that does
not match), finished or not; the report is printed either way.
"""

from __future__ import annotations

import json
from pathlib import Path

from .common import EXIT_DAMAGED, EXIT_UNFINISHED, EXIT_USAGE, err, not_a_log, readable_log, shown


def register(subparsers) -> None:
    i = subparsers.add_parser("info", help="topics, message counts, time range and completeness of a log")
    i.add_argument("file", metavar="FILE.mcap", help="a log written by cosim run (finished or not)")
    i.add_argument("--json", action="store_true", help="print the result as one JSON object")
    i.set_defaults(func=main)


def main(args) -> int:
    from cosim.log.files import reason
    from cosim.log.summary import summary_info

    path = Path(args.file)
    problem = readable_log(path)
    if problem:
        err(problem)
        return EXIT_USAGE
    try:
        info = summary_info(path)
    except ValueError as e:
        err(not_a_log(path, e))
        return EXIT_USAGE
    except OSError as e:
        err(f"cannot read {path}: {reason(e)}")
        return EXIT_USAGE
    code = EXIT_DAMAGED if _not_as_written(info) else EXIT_UNFINISHED if not info["complete"] else 0
    if args.json:
        print(json.dumps(info))
        return code
    if not info["complete"]:
        state = "NOT finished (no summary: the run was killed or crashed); 'cosim recover' writes an indexed copy"
    elif not info["indexed"]:
        state = (
            "finished, but its chunk index does not match its chunks (bytes added or removed): the "
            "chunks were found by scanning; 'cosim recover' writes a copy with a matching index"
        )
    else:
        state = "complete (summary and index present)"
    if info["damaged"]:
        state = (
            f"DAMAGED: {info['damaged']} of {info['chunks']} chunks fail their CRC check or do not decompress; "
            f"'cosim recover' writes a copy with every intact chunk (the file is "
            + ("otherwise complete)" if info["complete"] else "also NOT finished)")
        )
    print(f"{shown(str(path))}: {state}")
    if info["skipped_bytes"]:
        print(f"skipped: {info['skipped_bytes']} bytes of damaged records, up to the next intact chunk")
    if info["tail_bytes"]:
        print(f"unreadable: the last {info['tail_bytes']} bytes hold no intact record (a chunk cut short, or damage)")
    if info["duplicates"]:
        print(f"duplicates: {info['duplicates']} chunk(s) identical to an earlier one, dropped")
    if info["start_ns"] is not None:
        print(f"time range: {info['start_ns'] / 1e9:.6g} s to {info['end_ns'] / 1e9:.6g} s (simulation time)")
    print(f"{sum(info['topics'].values())} messages on {len(info['topics'])} topics:")
    for topic, n in info["topics"].items():  # names from the file: escape sequences shown, not sent
        print(f"  {shown(topic):<24} {n:>8}  {shown(info['schemas'].get(topic, ''))}")
    return code


def _not_as_written(info: dict) -> bool:
    """Whether the file differs from what its writer left: damaged chunks, bytes skipped to the
    next intact chunk, a duplicated chunk, or a summary whose index does not match the chunks."""
    return bool(
        info["damaged"] or info["skipped_bytes"] or info["duplicates"] or (info["complete"] and not info["indexed"])
    )
