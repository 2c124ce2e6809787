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
streaming through the file, which returns every complete chunk.

Damaged chunks. Every chunk is decompressed (to at most its declared size, and at most
:func:`max_chunk_bytes`: a chunk that claims or expands to more is damage, not a memory bomb) and
checked against its CRC. A chunk that fails is skipped, every intact one is kept, and the readers
say what they skipped (:class:`DamagedLogWarning`, the ``damaged``, ``skipped_bytes`` and
``duplicates`` of :func:`summary_info`). In a finished file the chunks are found through the
summary's chunk index (``ChunkIndex.chunk_start_offset``), so damage inside one chunk cannot hide
the ones after it. An unfinished file is scanned (:func:`_scan`): after a record whose frame is
broken (a flipped length, an overwritten opcode, garbage) the scan resumes at the next offset
where a chunk's frame, size and CRC all check out, so one damaged record costs its own bytes and
no chunk after it; a chunk identical to an earlier one (a duplicated range) is dropped and counted.
"""

from __future__ import annotations

import io
import json
import os
import re
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import IO, TYPE_CHECKING, Any

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Chunk, McapRecord, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.summary import Summary

if TYPE_CHECKING:  # numpy is imported where the series are built: cosim info reads none
    import numpy as np

try:  # zstandard is what the recorder compresses with; a truncated chunk fails inside it
    from zstandard import ZstdError as _ZstdError
except ImportError:  # pragma: no cover - mcap itself then refuses zstd chunks
    _ZstdError = McapError

__all__ = ["DamagedLogWarning", "Series", "iter_batches", "read_topics", "summary_info"]

#: The 8 bytes every MCAP file starts and (when finished) ends with.
MCAP_MAGIC = b"\x89MCAP0\r\n"

#: Topics read when ``topics=None``: the per-instance numeric channels.
IO_TOPIC = re.compile(r"^/[^/]+/(outputs|inputs)$")

#: Messages decoded per ``json.loads`` call; bounds the memory taken by decoded dicts.
_DECODE_BATCH = 20_000

#: Messages per topic that :func:`iter_batches` holds before it decodes and yields them.
STREAM_BATCH = 4096


class DamagedLogWarning(UserWarning):
    """Some chunks of a log failed their CRC check or did not decompress and were skipped."""


# What a damaged or truncated MCAP raises from inside the mcap package (CRCValidationError is a
# ValueError).
_READ_ERRORS = (
    McapError,
    struct.error,
    EOFError,
    ValueError,
    KeyError,
    IndexError,
    UnicodeDecodeError,
    _ZstdError,
)


@dataclass(frozen=True, eq=False)
class Series:
    """The messages of one channel as arrays, one element per message.

    Parameters
    ----------
    t : numpy.ndarray
        Simulation time of each message in seconds (float64), from its ``log_time`` in
        nanoseconds divided by 1e9, in ascending order.
    fields : dict of str to numpy.ndarray
        One float64 array per JSON field, each of the same length as `t`. A field missing from
        some messages is NaN there. Booleans are 1.0 and 0.0; fields the channel's schema types
        ``string`` are not numbers and are left out (their names are in ``strings``).

    Examples
    --------
    >>> s = Series(np.array([0.0, 0.01]), {"x": np.array([1.0, 2.0])})
    >>> s["x"]
    array([1., 2.])
    >>> len(s), "x" in s
    (2, True)
    """

    t: np.ndarray
    fields: dict[str, np.ndarray]
    strings: tuple[str, ...] = ()

    def __getitem__(self, name: str) -> np.ndarray:
        """Return the array of field `name`; raise KeyError naming the known fields if absent."""
        try:
            return self.fields[name]
        except KeyError:
            known = ", ".join(self.fields) or "none"
            raise KeyError(f"no field {name!r} in this series (fields: {known})") from None

    def __contains__(self, name: object) -> bool:
        return name in self.fields

    def __len__(self) -> int:
        return len(self.t)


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


def _decode_or_note(topic, datas, wanted, strings, errors: dict[str, str] | None) -> dict[str, np.ndarray] | None:
    try:
        return _decode(topic, datas, wanted, strings)
    except ValueError as e:
        if errors is None:
            raise
        errors[topic] = str(e)
        return None


def _decode(
    topic: str, datas: list[bytes], wanted: list[str] | None, strings: tuple[str, ...]
) -> dict[str, np.ndarray]:
    """One batch of JSON messages as float64 columns (the wanted fields, or every numeric one)."""
    import numpy as np
    import orjson

    joined = b"[" + b",".join(datas) + b"]"
    try:
        decoded = orjson.loads(joined)
    except orjson.JSONDecodeError:
        try:
            decoded = json.loads(joined)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"topic {topic!r}: a message is not valid JSON ({exc})") from None
    del joined
    for m in decoded:
        if type(m) is not dict:
            raise ValueError(f"topic {topic!r}: a message is not a JSON object")
    if wanted is None:
        names = decoded[0].keys()
        if not all(m.keys() == names for m in decoded):
            names = dict.fromkeys(k for m in decoded for k in m)
        wanted = [n for n in names if n not in strings]
    if len(wanted) > 1:  # every field in every message, all numbers: one array for the batch
        import operator

        pick = operator.itemgetter(*wanted)
        try:
            table = np.array([pick(m) for m in decoded])
        except (KeyError, ValueError, TypeError):
            table = None
        if table is not None and table.ndim == 2 and table.dtype.kind in "biuf":
            table = table.astype(np.float64, copy=False)
            return {name: table[:, j] for j, name in enumerate(wanted)}
    nan = float("nan")
    out = {}
    for name in wanted:  # a field missing somewhere (NaN there), or not a number: field by field
        arr = np.asarray([m.get(name, nan) for m in decoded])
        if arr.ndim != 1 or arr.dtype.kind not in "biuf":
            raise ValueError(
                f"topic {topic!r}: field {name!r} is not a number in every message "
                "(expected a flat JSON object of numbers)"
            )
        out[name] = arr.astype(np.float64, copy=False)
    return out


def summary_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Describe an MCAP log: completeness, topics, message counts and time range.

    Parameters
    ----------
    path : str or os.PathLike
        The MCAP file, finished or not.

    Returns
    -------
    dict
        ``complete`` (bool): the file ends with a summary that the indexed reader reads.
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
        summary = _indexed_summary(f)
        if summary is not None and summary.statistics is not None:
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
        "complete": summary is not None,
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


def schema_field_types(schema: Schema | None) -> dict[str, str] | None:
    """``{field: JSON type}`` of a JSON Schema's properties; None when not a JSON Schema object."""
    if schema is None or schema.encoding != "jsonschema":
        return None
    try:
        props = json.loads(schema.data).get("properties")
    except (ValueError, AttributeError, RecursionError):  # RecursionError: a hostile schema's nesting
        return None
    if not isinstance(props, dict):
        return None
    return {k: (v.get("type") if isinstance(v, dict) else None) for k, v in props.items()}


def _damage_text(path, damage: list[str]) -> str:
    n = len(damage)
    text = (
        f"{os.fspath(path)}: {n} damaged chunk{'s' if n != 1 else ''} skipped "
        f"(its messages are lost, every intact chunk is kept): {damage[0]}" + (" ..." if n > 1 else "")
    )
    return text + _skipped_text(damage)


def _skipped_text(damage) -> str:
    """``; 1234 bytes skipped, 1 duplicated chunk dropped`` (empty when neither)."""
    parts = []
    if getattr(damage, "skipped_bytes", 0):
        parts.append(f"{damage.skipped_bytes} bytes skipped to the next intact chunk")
    if getattr(damage, "duplicates", 0):
        parts.append(f"{damage.duplicates} duplicated chunk{'s' if damage.duplicates != 1 else ''} dropped")
    return "; " + ", ".join(parts) if parts else ""


def skipped_summary(damage) -> str:
    """One line of what a reader passed over: chunks, bytes, duplicates (empty if nothing)."""
    if not damage and not getattr(damage, "duplicates", 0):
        return ""
    n = len(damage)
    return f"{n} damaged chunk{'s' if n != 1 else ''} or range{'s' if n != 1 else ''} skipped" + _skipped_text(damage)


def _read_chunk_at(f: IO[bytes], offset: int) -> Chunk:
    """The chunk record at ``offset`` (from the chunk index)."""
    f.seek(offset)
    record = next(StreamReader(f, skip_magic=True, emit_chunks=True).records)
    if not isinstance(record, Chunk):
        raise ValueError(f"no chunk at its indexed offset {offset}")
    return record


def _check_chunk(f: IO[bytes], ci) -> str:
    """'' if the chunk indexed by ``ci`` decompresses and matches its CRC, else what is wrong."""
    try:
        _chunk_data(_read_chunk_at(f, ci.chunk_start_offset))
    except (*_READ_ERRORS, StopIteration, MemoryError) as e:
        return f"chunk at byte {ci.chunk_start_offset}: {_describe(e)}"
    return ""


def _describe(e: BaseException) -> str:
    text = str(e).splitlines()[0] if str(e) else ""
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def _check_magic(f: IO[bytes], path: str | os.PathLike[str]) -> None:
    """Raise ValueError unless `f` starts with the MCAP magic; leave it at offset 0."""
    head = f.read(len(MCAP_MAGIC))
    f.seek(0)
    if head != MCAP_MAGIC:
        raise ValueError(f"{os.fspath(path)}: not an MCAP file (it does not start with the MCAP magic bytes)")


def _indexed_summary(f: IO[bytes]) -> Summary | None:
    """Return the file's summary, or None if it has none or it cannot be read.

    An unfinished file has no footer; the seeking reader would then parse whatever bytes sit
    where the footer should be, so the closing magic is checked first.
    """
    size = f.seek(0, io.SEEK_END)
    summary = None
    if size >= 2 * len(MCAP_MAGIC):
        f.seek(size - len(MCAP_MAGIC))
        if f.read(len(MCAP_MAGIC)) == MCAP_MAGIC:
            f.seek(0)
            try:
                summary = make_reader(f).get_summary()
            except (*_READ_ERRORS, OSError):  # OSError: a tiny file ending in the magic (EINVAL)
                summary = None
    if summary is not None and not _index_fits(f, summary, size):
        summary = None  # bytes inserted or removed before the summary: the file is scanned
    f.seek(0)
    return summary


def _index_fits(f: IO[bytes], summary: Summary, size: int) -> bool:
    """Whether every chunk index points at a chunk record of the indexed length (a frame check)."""
    for ci in summary.chunk_indexes:
        if ci.chunk_start_offset + ci.chunk_length > size or ci.chunk_length < 9:
            return False
        f.seek(ci.chunk_start_offset)
        head = f.read(9)
        if len(head) < 9 or head[0] != 0x06 or _U64.unpack_from(head, 1)[0] != ci.chunk_length - 9:
            return False
    return True


def _stream(f: IO[bytes], damage: list[str] | None = None, chunks: list[int] | None = None) -> Iterator[McapRecord]:
    """Yield the records of `f` in file order (:func:`_scan`: every intact chunk, resynchronizing
    after a damaged record, stopping quietly at a truncated tail)."""
    yield from _scan(f, damage, chunks)


def _records(f: IO[bytes], damage: list[str] | None = None) -> Iterator[McapRecord]:
    """Schemas, channels and messages of every intact chunk of `f`, in file order.

    A finished file is read chunk by chunk through its chunk index (schemas and channels from
    its summary), so a damaged chunk costs only its own messages; an unfinished one is streamed.
    """
    summary = _indexed_summary(f)
    if summary is None or not summary.chunk_indexes:
        yield from _stream(f, damage)
        return
    yield from summary.schemas.values()
    yield from summary.channels.values()
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        try:
            inner = _chunk_records(_read_chunk_at(f, ci.chunk_start_offset))
        except (*_READ_ERRORS, StopIteration, MemoryError) as e:
            if damage is not None:
                damage.append(f"chunk at byte {ci.chunk_start_offset}: {_describe(e)}")
            continue
        for r in inner:
            if isinstance(r, Message):
                yield r


_MESSAGE, _CHANNEL, _SCHEMA = 0x05, 0x04, 0x03
_U64 = struct.Struct("<Q")
_U16 = struct.Struct("<H")


def _chunk_items(chunk: Chunk, topics: set[str], ids: set[int]) -> list:
    """The wanted messages of a chunk as (channel id, log_time, data), and its schemas and channels.

    Decompressed and CRC-checked by :func:`_chunk_data`; the records are cut out by
    their opcode and length (MCAP spec: a Message is channel_id u16, sequence u32, log_time u64,
    publish_time u64, data). A channel of ``topics`` adds its id to ``ids`` as it is met, so a
    chunk that opens a channel delivers that channel's messages. Raises McapError when a record
    runs past the chunk's end.
    """
    data = _chunk_data(chunk)
    n = len(data)
    items: list = []
    u64, u16 = _U64.unpack_from, _U16.unpack_from
    i = 0
    while i < n:
        op = data[i]
        start = i + 9
        end = start + u64(data, i + 1)[0]
        if end > n:
            raise McapError(f"a record of length {end - start} runs past the end of its chunk")
        if op == _MESSAGE:
            cid = u16(data, start)[0]
            if cid in ids:
                items.append((cid, u64(data, start + 6)[0], data[start + 22 : end]))
        elif op in (_CHANNEL, _SCHEMA):
            sub = ReadDataStream(io.BytesIO(data[start:end]))
            record = Channel.read(sub) if op == _CHANNEL else Schema.read(sub)
            if op == _CHANNEL and record.topic in topics:
                ids.add(record.id)
            items.append(record)
        i = end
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


def _to_series(topic: str, times: list[int], chunks: list[bytes], schema: Schema | None) -> Series:
    """Decode one topic's raw JSON messages into a Series; ValueError naming `topic` if not flat."""
    import numpy as np

    n = len(chunks)
    if n == 0:
        return _frozen(np.empty(0), {k: np.empty(0) for k in _schema_fields(schema)})

    types = schema_field_types(schema) or {}
    strings = tuple(k for k, v in types.items() if v == "string")
    parts: dict[str, list[np.ndarray]] = {}
    done = 0  # messages decoded so far
    for start in range(0, n, _DECODE_BATCH):
        try:
            decoded = json.loads(b"[" + b",".join(chunks[start : start + _DECODE_BATCH]) + b"]")
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"topic {topic!r}: a message is not valid JSON ({exc})") from None
        if strings:
            for m in decoded:
                if type(m) is dict:
                    for k in strings:
                        m.pop(k, None)
        batch = dict(_batch_columns(topic, decoded))
        for name in batch:
            if name not in parts:  # first seen in this batch: NaN in the earlier ones
                parts[name] = [np.full(done, np.nan)]
        for name, column in parts.items():
            column.append(batch[name] if name in batch else np.full(len(decoded), np.nan))
        done += len(decoded)
        del decoded, batch

    fields = {name: np.concatenate(p) for name, p in parts.items()}
    t_ns = np.asarray(times, dtype=np.int64)
    if n > 1 and np.any(t_ns[1:] < t_ns[:-1]):
        order = np.argsort(t_ns, kind="stable")
        t_ns = t_ns[order]
        fields = {k: v[order] for k, v in fields.items()}
    return _frozen(t_ns / 1e9, fields, strings)


def _batch_columns(topic: str, decoded: list[Any]) -> Iterator[tuple[str, np.ndarray]]:
    """Yield (field, float64 array) for one decoded batch; ValueError if not flat numbers."""
    import numpy as np

    for m in decoded:
        if type(m) is not dict:
            raise ValueError(f"topic {topic!r}: a message is not a JSON object")
    keys = decoded[0].keys()
    if all(m.keys() == keys for m in decoded):
        columns = ((name, [m[name] for m in decoded]) for name in list(keys))
    else:
        nan = float("nan")
        names = dict.fromkeys(k for m in decoded for k in m)
        columns = ((name, [m.get(name, nan) for m in decoded]) for name in names)
    for name, values in columns:
        arr = np.asarray(values)
        # numpy infers the type: numbers give b/i/u/f; strings, null, lists, objects do not.
        if arr.ndim != 1 or arr.dtype.kind not in "biuf":
            raise ValueError(
                f"topic {topic!r}: field {name!r} is not a number in every message "
                "(expected a flat JSON object of numbers)"
            )
        yield name, arr.astype(np.float64, copy=False)


def _schema_fields(schema: Schema | None) -> list[str]:
    """Numeric property names of a JSON schema, [] when unknown."""
    if schema is None or schema.encoding != "jsonschema":
        return []
    try:
        props = json.loads(schema.data).get("properties", {})
    except (ValueError, AttributeError, RecursionError):
        return []
    return [k for k, v in props.items() if isinstance(v, dict) and v.get("type") in ("number", "integer", "boolean")]


def _frozen(t: np.ndarray, fields: dict[str, np.ndarray], strings: tuple[str, ...] = ()) -> Series:
    import numpy as np

    t = np.ascontiguousarray(t, dtype=np.float64)
    t.flags.writeable = False
    for arr in fields.values():
        arr.flags.writeable = False
    return Series(t=t, fields=fields, strings=strings)


# -- reading chunks and unfinished files, with bounds and resynchronization ----------------------

#: Largest decompressed chunk a reader accepts (bytes); ``COSIM_MAX_CHUNK`` changes it (``0``: none).
DEFAULT_MAX_CHUNK = 512 * 1024 * 1024


def max_chunk_bytes() -> int | None:
    """The cap on one chunk's decompressed size [bytes] (``COSIM_MAX_CHUNK``: ``1G``, ``64M``, bytes,
    ``0`` for none). Raises ValueError on a value that is not a size."""
    raw = os.environ.get("COSIM_MAX_CHUNK", "").strip()
    if not raw:
        return DEFAULT_MAX_CHUNK
    m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*([kKmMgGtT]?)[bB]?", raw)
    if not m:
        raise ValueError(f"COSIM_MAX_CHUNK={raw!r} is not a size (e.g. 1G, 64M or a number of bytes)")
    unit = m.group(2).lower()
    return int(float(m.group(1)) * (1000 ** ("kmgt".index(unit) + 1) if unit else 1)) or None


class Damage(list):
    """What a reader skipped: one line per damaged chunk or skipped range (a list of str), and
    ``skipped_bytes`` (bytes passed over to find the next intact record) and ``duplicates``
    (chunks dropped because an identical one came before)."""

    def __init__(self):
        super().__init__()
        self.skipped_bytes = 0
        self.duplicates = 0
        self.tail_bytes = 0  # after the last intact record, holding none (a crash's cut, or damage)


def _chunk_data(chunk: Chunk) -> bytes:
    """The chunk's records, decompressed: at most its declared size (and the cap), exactly that
    size, matching its CRC. Raises McapError (or CRCValidationError, a ValueError) otherwise."""
    n = chunk.uncompressed_size
    cap = max_chunk_bytes()
    if cap is not None and n > cap:
        raise McapError(f"it declares {n} bytes decompressed, above the cap of {cap} (COSIM_MAX_CHUNK)")
    if chunk.compression == "zstd":
        import zstandard

        parts, got = [], 0
        with zstandard.ZstdDecompressor().stream_reader(chunk.data, read_across_frames=True) as r:
            while got <= n:
                part = r.read(n + 1 - got)
                if not part:
                    break
                parts.append(part)
                got += len(part)
        data = b"".join(parts)
    elif chunk.compression == "lz4":
        import lz4.frame

        data = lz4.frame.LZ4FrameDecompressor().decompress(chunk.data, max_length=n + 1)
    elif chunk.compression == "":
        data = bytes(chunk.data)
    else:
        raise McapError(f"unknown compression {chunk.compression[:40]!r}")
    if len(data) != n:
        more = "more than " if len(data) > n else ""
        raise McapError(f"it decompresses to {more}{len(data)} bytes, not the {n} it declares")
    if chunk.uncompressed_crc != 0 and zlib.crc32(data) != chunk.uncompressed_crc:
        raise McapError(f"CRC mismatch (declared {chunk.uncompressed_crc:#010x}, computed {zlib.crc32(data):#010x})")
    return data


def _chunk_records(chunk: Chunk) -> list[McapRecord]:
    """Schemas, channels and messages of a chunk (:func:`_chunk_data`); McapError if a record runs
    past the chunk's end or does not parse."""
    data = _chunk_data(chunk)
    n = len(data)
    out: list[McapRecord] = []
    u64, u16, u32 = _U64.unpack_from, _U16.unpack_from, _U32.unpack_from
    i = 0
    while i < n:
        if n - i < 9:
            raise McapError("a record header runs past the end of its chunk")
        op = data[i]
        start = i + 9
        end = start + u64(data, i + 1)[0]
        if end > n:
            raise McapError(f"a record of length {end - start} runs past the end of its chunk")
        if op == _MESSAGE:
            if end - start < 22:
                raise McapError("a message record shorter than its header")
            out.append(
                Message(
                    channel_id=u16(data, start)[0],
                    sequence=u32(data, start + 2)[0],
                    log_time=u64(data, start + 6)[0],
                    publish_time=u64(data, start + 14)[0],
                    data=data[start + 22 : end],
                )
            )
        elif op in (_CHANNEL, _SCHEMA):
            try:
                sub = ReadDataStream(io.BytesIO(data[start:end]))
                out.append(Channel.read(sub) if op == _CHANNEL else Schema.read(sub))
            except (*_READ_ERRORS, MemoryError) as e:
                kind = "channel" if op == _CHANNEL else "schema"
                raise McapError(f"a {kind} record does not parse: {_describe(e)}") from None
        i = end
    return out


_CHUNK_OP, _DATA_END, _FOOTER = 0x06, 0x0F, 0x02
_KNOWN_OPS = frozenset(range(0x01, 0x10))
_U32 = struct.Struct("<I")


def _chunk_at(buf, p: int, n: int) -> tuple[Chunk, int] | None:
    """The chunk whose frame starts at ``p`` if its fields are consistent (no decompression), and
    where it ends; None otherwise."""
    if n - p < 9 + 40 or buf[p] != _CHUNK_OP:
        return None
    length = _U64.unpack_from(buf, p + 1)[0]
    end = p + 9 + length
    if length < 40 or end > n:
        return None
    q = p + 9
    start_t, end_t, size = struct.unpack_from("<QQQ", buf, q)
    crc = _U32.unpack_from(buf, q + 24)[0]
    clen = _U32.unpack_from(buf, q + 28)[0]
    if clen > 16 or q + 32 + clen + 8 > end:
        return None
    comp = bytes(buf[q + 32 : q + 32 + clen])
    if comp not in (b"", b"zstd", b"lz4"):
        return None
    rlen = _U64.unpack_from(buf, q + 32 + clen)[0]
    if q + 32 + clen + 8 + rlen != end or start_t > end_t:
        return None
    data = bytes(buf[q + 40 + clen : end])
    chunk = Chunk(
        compression=comp.decode(),
        data=data,
        message_end_time=end_t,
        message_start_time=start_t,
        uncompressed_crc=crc,
        uncompressed_size=size,
    )
    return chunk, end


def _next_intact_chunk(buf, start: int, n: int):
    """The first offset from ``start`` holding a chunk whose frame, size and CRC check out, with
    that chunk's records and end; None if there is none."""
    i = start
    while True:
        i = buf.find(b"\x06", i, n)
        if i < 0:
            return None
        found = _chunk_at(buf, i, n)
        if found is not None:
            chunk, end = found
            try:
                return i, chunk, _chunk_records(chunk), end
            except (*_READ_ERRORS, MemoryError):
                pass
        i += 1


def _map(f: IO[bytes]):
    """The file's bytes without reading them into memory (a read-only map), or its bytes."""
    import mmap

    try:
        return mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    except (OSError, ValueError, io.UnsupportedOperation):  # an empty file, a pipe, an in-memory file
        f.seek(0)
        return f.read()


def _scan(f: IO[bytes], damage: list[str] | None = None, chunks: list[int] | None = None) -> Iterator[McapRecord]:
    """Every top-level record of an MCAP file's data section and the records of its intact chunks,
    in file order, resynchronizing after damage.

    A record whose frame does not hold (an unknown opcode, a length past the end, a chunk whose
    fields disagree, a record that does not parse) is damage: the scan moves on to the next offset
    where a chunk's frame, declared size and CRC all check out, and the bytes passed over are
    counted (``damage.skipped_bytes``). A chunk whose frame holds but whose data does not
    decompress to its declared size (at most :func:`max_chunk_bytes`) or fails its CRC is
    skipped by its length. A chunk identical to one before (same times, sizes and CRC) is
    dropped (``damage.duplicates``). What follows the last intact record and holds none is the
    tail a crash cut short: not damage.
    """
    buf = _map(f)
    n = len(buf)
    seen: set[tuple] = set()
    p = len(MCAP_MAGIC)

    def note(text: str) -> None:
        if damage is not None:
            damage.append(text)

    def add_skipped(k: int) -> None:
        if isinstance(damage, Damage):
            damage.skipped_bytes += k

    def take_chunk(chunk: Chunk, records: list, at: int):
        key = (
            chunk.message_start_time,
            chunk.message_end_time,
            chunk.uncompressed_size,
            chunk.uncompressed_crc,
            len(chunk.data),
        )
        if key in seen and chunk.uncompressed_crc != 0:
            if isinstance(damage, Damage):
                damage.duplicates += 1
            return []
        seen.add(key)
        if chunks is not None:
            chunks.append(at)
        return records

    try:
        while p < n:
            bad = None
            if n - p >= 9 and buf[p] in _KNOWN_OPS:
                op = buf[p]
                end = p + 9 + _U64.unpack_from(buf, p + 1)[0]
                if end > n:
                    bad = "a record runs past the end of the file"
                elif op == _CHUNK_OP:
                    found = _chunk_at(buf, p, n)
                    if found is None:
                        bad = "a chunk whose fields do not agree"
                    else:
                        chunk, end = found
                        try:
                            records = _chunk_records(chunk)
                        except (*_READ_ERRORS, MemoryError) as e:
                            note(f"chunk at byte {p}: {_describe(e)}")
                            p = end
                            continue
                        yield from take_chunk(chunk, records, p)
                        p = end
                        continue
                elif op in (_DATA_END, _FOOTER):
                    return  # the data section ends here
                elif op in (0x01, _SCHEMA, _CHANNEL, _MESSAGE, 0x0C):
                    try:
                        sub = ReadDataStream(io.BytesIO(bytes(buf[p + 9 : end])))
                        if op == 0x01:
                            from mcap.records import Header

                            yield Header.read(sub)
                        elif op == _SCHEMA:
                            yield Schema.read(sub)
                        elif op == _CHANNEL:
                            yield Channel.read(sub)
                        elif op == 0x0C:
                            from mcap.records import Metadata

                            yield Metadata.read(sub)
                        elif end - p - 9 >= 22:
                            cid, seq, lt, pt = struct.unpack_from("<HIQQ", buf, p + 9)
                            data = bytes(buf[p + 31 : end])
                            yield Message(channel_id=cid, sequence=seq, log_time=lt, publish_time=pt, data=data)
                        else:
                            raise McapError("a message record shorter than its header")
                    except (*_READ_ERRORS, MemoryError):
                        bad = "a record that does not parse"
                    else:
                        p = end
                        continue
                else:  # indexes, attachments, statistics: nothing a reader of the data needs
                    p = end
                    continue
            else:
                bad = "an unknown record" if n - p >= 9 else "a record cut short"
            found = _next_intact_chunk(buf, p + 1, n)
            if found is None:  # the tail a crash cut short (or garbage with no intact chunk after it)
                if isinstance(damage, Damage):
                    damage.tail_bytes = n - p
                return
            q, chunk, records, end = found
            add_skipped(q - p)
            note(f"{q - p} bytes at byte {p} skipped ({bad}); reading resumed at the intact chunk at byte {q}")
            yield from take_chunk(chunk, records, q)
            p = end
    finally:
        if not isinstance(buf, bytes):
            try:
                buf.close()
            except BufferError:  # pragma: no cover - a view still held
                pass
