"""Read the numeric time series of a co-simulation run back out of its MCAP log.

The recorder writes one JSON message per communication point of every FMU instance on the
channels ``/<instance>/outputs`` and ``/<instance>/inputs``; each message is a flat JSON object
of numbers named like the FMU variables, and its ``log_time`` is the simulation time in integer
nanoseconds from the start of the run. This module turns such channels into arrays:

>>> logs = read_topics("logs/paper.mcap", ["/plant/outputs"])  # doctest: +SKIP
>>> plant = logs["/plant/outputs"]  # doctest: +SKIP
>>> plant.t[:3], plant["z"][:3]  # doctest: +SKIP

Finished logs are read through their index (summary section). An unfinished log, left by a run
that crashed or was killed, has no summary and has lost its last, open chunk; it is read by
streaming through the file, which returns every complete chunk. Damaged chunks are skipped,
every intact one is kept, and the readers say what they skipped (:class:`DamagedLogWarning`):
:mod:`cosim.log.records` reads the records, :mod:`cosim.log.decode` turns messages into arrays,
:mod:`cosim.log.summary` describes a log (``cosim info``); their public names are importable
from here as well.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable, Iterator
from typing import IO, TYPE_CHECKING

from mcap.records import Channel, Chunk, Message, Schema

from cosim.log.decode import Series, _decode_or_note, _to_series, schema_field_types
from cosim.log.index import _indexed_summary, _read_chunk_at, _records
from cosim.log.records import (
    _CHANNEL,
    _MESSAGE,
    _READ_ERRORS,
    _SCHEMA,
    _U16,
    _U64,
    DEFAULT_MAX_CHUNK,
    MCAP_MAGIC,
    Damage,
    _channel_or_schema,
    _check_magic,
    _chunk_data,
    _damage_text,
    _describe,
    _record_spans,
    _scan,
    max_chunk_bytes,
    skipped_summary,
)
from cosim.log.summary import summary_info

if TYPE_CHECKING:  # numpy is imported where the series are built: cosim info reads none
    import numpy as np

__all__ = [
    "DEFAULT_MAX_CHUNK",
    "MCAP_MAGIC",
    "Damage",
    "DamagedLogWarning",
    "Series",
    "iter_batches",
    "max_chunk_bytes",
    "read_topics",
    "schema_field_types",
    "skipped_summary",
    "summary_info",
]


#: Topics read when ``topics=None``: the per-instance numeric channels.
IO_TOPIC = re.compile(r"^/[^/]+/(outputs|inputs)$")


#: Messages per topic that :func:`iter_batches` holds before it decodes and yields them.
STREAM_BATCH = 4096


class DamagedLogWarning(UserWarning):
    """Some chunks of a log failed their CRC check or did not decompress and were skipped."""


def read_topics(path: str | os.PathLike[str], topics: Iterable[str] | str | None = None) -> dict[str, Series]:
    """Read numeric JSON channels of an MCAP log into arrays.

    Parameters
    ----------
    path : str or os.PathLike
        The MCAP file, finished or not.
    topics : iterable of str, str or None, optional
        Topics to read. None (the default) reads every channel named ``/<instance>/outputs`` or
        ``/<instance>/inputs`` and silently skips those that are not JSON objects of numbers.
        Requested topics that are not in the file are left out of the result.

    Returns
    -------
    dict of str to Series
        One entry per topic read, in the order of `topics` (or of the file's channels). A topic
        whose channel exists but has no message gives an empty series whose fields are the
        numeric properties of its JSON schema.

    Raises
    ------
    ValueError
        If the file is not MCAP, or if an explicitly requested topic is not JSON
        (``message_encoding`` other than ``"json"``) or its messages are not flat objects of
        numbers; the message names the topic.
    FileNotFoundError
        If `path` does not exist.

    Notes
    -----
    For each topic the raw message bytes are collected and decoded in one
    ``json.loads(b"[" + b",".join(chunks) + b"]")`` call (in batches of 20 000 messages), which is
    several times faster than decoding message by message. JSON ``true``/``false`` become 1.0 and
    0.0. Messages are put in ``log_time`` order per topic (a stable sort, only if needed).
    """
    explicit: list[str] | None
    if topics is None:
        explicit = None
    elif isinstance(topics, str):
        explicit = [topics]
    else:
        explicit = list(dict.fromkeys(topics))

    damage = Damage()
    with open(path, "rb") as f:
        _check_magic(f, path)
        channels, raw = _collect(f, explicit, damage)
    if damage:
        import warnings

        warnings.warn(_damage_text(path, damage), DamagedLogWarning, stacklevel=2)

    order = explicit if explicit is not None else [t for t in channels if IO_TOPIC.match(t)]
    result: dict[str, Series] = {}
    for topic in order:
        if topic not in channels:
            continue
        channel, schema = channels[topic]
        times, chunks = raw.pop(topic, ([], []))  # free each topic's bytes once decoded
        try:
            if channel.message_encoding != "json":
                raise ValueError(f"topic {topic!r} has message encoding {channel.message_encoding!r}, not 'json'")
            result[topic] = _to_series(topic, times, chunks, schema)
        except ValueError:
            if explicit is not None:
                raise
        del times, chunks
    return result


def iter_batches(
    path: str | os.PathLike[str],
    topics: dict[str, Iterable[str] | None],
    *,
    batch: int | None = None,
    errors: dict[str, str] | None = None,
) -> Iterator[tuple[str, np.ndarray, dict[str, np.ndarray]]]:
    """Stream numeric JSON channels of an MCAP log in batches, in memory independent of its length.

    Parameters
    ----------
    path : str or os.PathLike
        The MCAP file, finished or not (read as :func:`read_topics` reads it: every intact chunk).
    topics : dict of str to iterable of str or None
        The fields wanted per topic; None: every field of its messages except those its JSON
        Schema types ``string``. A wanted field missing from a message is NaN there.
    batch : int, optional
        Messages of one topic decoded and yielded at a time (the memory held is about ``batch``
        messages per topic); default :data:`STREAM_BATCH`.
    errors : dict, optional
        Given, a topic that cannot be decoded is not raised but put here (topic: the message of
        the ValueError) and skipped from then on; the other topics go on.

    Yields
    ------
    (topic, t_ns, fields)
        ``t_ns`` the messages' ``log_time`` (int64 ns) in file order, ``fields`` one float64 array
        per field (Booleans 1.0 / 0.0), each as long as ``t_ns``. A topic whose channel is not JSON
        or whose messages are not flat objects of numbers raises ValueError naming it, when its
        first batch is decoded.

    Notes
    -----
    Chunks are taken apart here, not by mcap's ``breakup_chunk``: only the messages of the wanted
    channels are cut out of the decompressed chunk (after mcap's own decompression and CRC check),
    with no record object per message, which made mcap's parser two thirds of the pass.
    Batches are decoded with orjson (``b"[" + b",".join(messages) + b"]"``), about three times
    faster than ``json.loads``; text that orjson refuses (``NaN`` written by other tools) falls
    back to ``json.loads``. A :class:`DamagedLogWarning` is issued at the end if chunks were
    skipped.
    """
    import numpy as np

    wanted = {t: (None if f is None else list(f)) for t, f in topics.items()}
    batch = batch or STREAM_BATCH
    damage = Damage()
    schemas: dict[int, Schema] = {}
    targets: dict[int, str] = {}
    strings: dict[str, tuple[str, ...]] = {}
    buffers: dict[str, tuple[list[int], list[bytes]]] = {t: ([], []) for t in wanted}
    with open(path, "rb") as f:
        _check_magic(f, path)
        for record in _wanted_records(f, set(wanted), damage):
            if type(record) is tuple:  # (channel id, log_time, data) of a wanted channel's message
                topic = targets.get(record[0])
                if topic is None:
                    continue
                times, datas = buffers[topic]
                times.append(record[1])
                datas.append(record[2])
                if len(datas) >= batch:
                    columns = _decode_or_note(topic, datas, wanted[topic], strings[topic], errors)
                    if columns is None:
                        targets = {k: v for k, v in targets.items() if v != topic}
                    else:
                        yield topic, np.asarray(times, dtype=np.int64), columns
                    times.clear()
                    datas.clear()
            elif isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel) and record.topic in wanted and record.id not in targets:
                if record.message_encoding != "json":
                    problem = f"topic {record.topic!r} has message encoding {record.message_encoding!r}, not 'json'"
                    if errors is None:
                        raise ValueError(problem)
                    errors[record.topic] = problem
                    continue
                targets[record.id] = record.topic
                types = schema_field_types(schemas.get(record.schema_id)) or {}
                strings[record.topic] = tuple(k for k, v in types.items() if v == "string")
    for topic, (times, datas) in buffers.items():
        if datas:
            columns = _decode_or_note(topic, datas, wanted[topic], strings[topic], errors)
            if columns is not None:
                yield topic, np.asarray(times, dtype=np.int64), columns
    if damage:
        import warnings

        warnings.warn(_damage_text(path, damage), DamagedLogWarning, stacklevel=2)


def _chunk_items(chunk: Chunk, topics: set[str], ids: set[int]) -> list:
    """The wanted messages of a chunk as (channel id, log_time, data), and its schemas and channels.

    Decompressed and CRC-checked by :func:`_chunk_data`; the records are cut out by
    their opcode and length (MCAP spec: a Message is channel_id u16, sequence u32, log_time u64,
    publish_time u64, data). A channel of ``topics`` adds its id to ``ids`` as it is met, so a
    chunk that opens a channel delivers that channel's messages. Raises McapError when a record
    runs past the chunk's end.
    """
    data = _chunk_data(chunk)
    items: list = []
    u64, u16 = _U64.unpack_from, _U16.unpack_from
    for op, start, end in _record_spans(data):
        if op == _MESSAGE:
            cid = u16(data, start)[0]
            if cid in ids:
                items.append((cid, u64(data, start + 6)[0], data[start + 22 : end]))
        elif op in (_CHANNEL, _SCHEMA):
            record = _channel_or_schema(op, data[start:end])
            if op == _CHANNEL and record.topic in topics:
                ids.add(record.id)
            items.append(record)
    return items


def _wanted_records(f: IO[bytes], topics: set[str], damage: list[str] | None = None) -> Iterator:
    """Schemas, channels, and (channel id, log_time, data) of the messages on ``topics``.

    The same chunks as :func:`_records` (through the chunk index of a finished file, else by
    streaming; damaged chunks skipped and described in ``damage``), in file order.
    """
    ids: set[int] = set()
    summary = _indexed_summary(f)
    if summary is not None and summary.chunk_indexes:
        yield from summary.schemas.values()
        for channel in summary.channels.values():
            if channel.topic in topics:
                ids.add(channel.id)
            yield channel
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            try:
                items = _chunk_items(_read_chunk_at(f, ci.chunk_start_offset), topics, ids)
            except (*_READ_ERRORS, StopIteration, MemoryError) as e:
                if damage is not None:
                    damage.append(f"chunk at byte {ci.chunk_start_offset}: {_describe(e)}")
                continue
            yield from (item for item in items if type(item) is tuple)
        return
    for record in _scan(f, damage):
        if isinstance(record, Channel):
            if record.topic in topics:
                ids.add(record.id)
            yield record
        elif isinstance(record, Schema):
            yield record
        elif isinstance(record, Message) and record.channel_id in ids:
            yield (record.channel_id, record.log_time, record.data)


_Raw = dict[str, tuple[list[int], list[bytes]]]


def _collect(
    f: IO[bytes], explicit: list[str] | None, damage: list[str] | None = None
) -> tuple[dict[str, tuple[Channel, Schema | None]], _Raw]:
    """Gather channels and the raw message bytes of the wanted topics from every intact chunk."""
    schemas: dict[int, Schema] = {}
    channels: dict[str, tuple[Channel, Schema | None]] = {}
    targets: dict[int, tuple[list[int], list[bytes]]] = {}
    raw: _Raw = {}
    for record in _records(f, damage):
        if isinstance(record, Message):
            entry = targets.get(record.channel_id)
            if entry is not None:
                entry[0].append(record.log_time)
                entry[1].append(record.data)
        elif isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels.setdefault(record.topic, (record, schemas.get(record.schema_id)))
            if _is_wanted(record, explicit):
                targets[record.id] = raw.setdefault(record.topic, ([], []))
    return channels, raw


def _is_wanted(channel: Channel, explicit: list[str] | None) -> bool:
    if explicit is not None:
        return channel.topic in explicit
    return bool(IO_TOPIC.match(channel.topic)) and channel.message_encoding == "json"
