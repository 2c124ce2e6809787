"""What a log holds, for ``cosim info``: completeness, topics, message counts, time range, and
the chunks that are damaged (:func:`summary_info`). A finished log is described from its summary
section (and every chunk is checked), an unfinished one by streaming through it.
"""

from __future__ import annotations

import io
import os
from typing import IO, Any

from mcap.records import Channel, Message, Schema

from cosim.log.decode import schema_field_types
from cosim.log.index import _check_chunk, _has_footer, _stream, _summary_section
from cosim.log.records import Damage, _check_magic


def summary_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Describe an MCAP log: completeness, topics, message counts and time range.

    Parameters
    ----------
    path : str or os.PathLike
        The MCAP file, finished or not.

    Returns
    -------
    dict
        ``complete`` (bool): the file ends with a footer and the closing magic (the run finished
        it), whether or not its summary can be read. ``indexed`` (bool): that summary's chunk index points at the file's
        chunks; when it does not (bytes inserted or removed, a chunk duplicated) the counts are
        those of a scan of the chunks, as for an unfinished file.
        ``topics`` (dict of str to int): message count per topic, every channel included.
        ``start_ns``, ``end_ns`` (int or None): first and last ``log_time`` in nanoseconds, None
        without messages. ``schemas`` (dict of str to str): schema name per topic, ``""`` for a
        channel without schema. ``fields`` (dict of str to dict): per topic with a JSON Schema,
        each property's JSON type (``number``, ``integer``, ``boolean``, ``string``) by name.
        ``chunks`` (int) and ``damaged`` (int): the chunks found and those that fail their CRC
        check or do not decompress (every chunk is checked), each range of bytes skipped to find
        the next intact chunk counted as one. ``skipped_bytes`` (int): the bytes of those ranges;
        ``duplicates`` (int): chunks dropped as copies of an earlier one. ``tail_bytes`` (int):
        bytes after the last intact record of an unfinished file that hold none (a chunk a crash
        cut short, or damage with nothing intact after it). ``size`` (int): the file's size in
        bytes. For an unfinished file the counts are those of the complete, intact chunks, found
        by streaming through the file.

    Raises
    ------
    ValueError
        If the file is not MCAP.
    """
    damage = Damage()
    with open(path, "rb") as f:
        _check_magic(f, path)
        size = f.seek(0, io.SEEK_END)
        f.seek(0)
        summary, indexed = _summary_section(f)
        finished = summary is not None or _has_footer(f)
        if summary is not None and indexed and summary.statistics is not None:
            stats = summary.statistics
            channels = {c.topic: (c, summary.schemas.get(c.schema_id)) for c in summary.channels.values()}
            topics = dict.fromkeys(channels, 0)
            for channel_id, count in stats.channel_message_counts.items():
                topics[summary.channels[channel_id].topic] += count
            start_ns = end_ns = None
            if stats.message_count > 0:
                start_ns, end_ns = stats.message_start_time, stats.message_end_time
            n_chunks = len(summary.chunk_indexes)
            for ci in summary.chunk_indexes:
                problem = _check_chunk(f, ci)
                if problem:
                    damage.append(problem)
        else:
            chunks: list[int] = []
            channels, topics, start_ns, end_ns = _count_streaming(f, damage, chunks)
            n_chunks = len(chunks) + len(damage)
    return {
        "complete": finished,
        "indexed": indexed,
        "topics": topics,
        "start_ns": start_ns,
        "end_ns": end_ns,
        "schemas": {t: (s.name if s is not None else "") for t, (_, s) in channels.items()},
        "fields": {t: f for t, (_, s) in channels.items() if (f := schema_field_types(s)) is not None},
        "chunks": n_chunks,
        "damaged": len(damage),
        "skipped_bytes": damage.skipped_bytes,
        "duplicates": damage.duplicates,
        "tail_bytes": damage.tail_bytes,
        "size": size,
    }


def _count_streaming(
    f: IO[bytes], damage: list[str] | None = None, chunks: list[int] | None = None
) -> tuple[dict[str, tuple[Channel, Schema | None]], dict[str, int], int | None, int | None]:
    """Channels, message count per topic and log_time range of `f`, by streaming through it."""
    schemas: dict[int, Schema] = {}
    by_id: dict[int, Channel] = {}
    channels: dict[str, tuple[Channel, Schema | None]] = {}
    counts: dict[int, int] = {}
    start_ns: int | None = None
    end_ns: int | None = None
    for record in _stream(f, damage, chunks):
        if isinstance(record, Message):
            counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
            t = record.log_time
            if start_ns is None or t < start_ns:
                start_ns = t
            if end_ns is None or t > end_ns:
                end_ns = t
        elif isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            by_id[record.id] = record
            channels.setdefault(record.topic, (record, schemas.get(record.schema_id)))
    topics = dict.fromkeys(channels, 0)
    for channel_id, count in counts.items():
        if channel_id in by_id:
            topics[by_id[channel_id].topic] += count
    return channels, topics, start_ns, end_ns
