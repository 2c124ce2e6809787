"""A log's chunks and their records, found through a finished file's chunk index, or by the
record scanner (:func:`cosim.log.records._scan`) in a file without a usable index.

A summary is used only when the file ends with the MCAP magic, the summary reads, and every chunk
index points at a chunk record of the indexed length; otherwise (bytes inserted or removed
before the summary, an unfinished file) the file is scanned.
"""

from __future__ import annotations

import io
from collections.abc import Iterator
from typing import IO

from mcap.reader import make_reader
from mcap.records import Chunk, McapRecord, Message
from mcap.stream_reader import StreamReader
from mcap.summary import Summary

from cosim.log.records import _READ_ERRORS, _U64, MCAP_MAGIC, _chunk_data, _chunk_records, _describe, _scan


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


def _indexed_summary(f: IO[bytes]) -> Summary | None:
    """Return the file's summary if its chunk index matches the chunks, else None (no summary,
    one that cannot be read, or an index that points elsewhere: the file is then scanned)."""
    summary, fits = _summary_section(f)
    return summary if fits else None


def _summary_section(f: IO[bytes]) -> tuple[Summary | None, bool]:
    """The file's summary (None if it has none or it cannot be read: the file is not finished),
    and whether its chunk index points at the chunks (bytes inserted or removed before the
    summary, a duplicated chunk, move them: the index is then of no use).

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
    fits = summary is not None and _index_fits(f, summary, size)
    f.seek(0)
    return summary, fits


def _has_footer(f: IO[bytes]) -> bool:
    """Whether the file ends as a finished MCAP file does: a footer record (opcode 0x02, 20
    bytes) and the magic, whether or not the summary it points at is still where it says."""
    size = f.seek(0, io.SEEK_END)
    tail = 9 + 20 + len(MCAP_MAGIC)
    if size < len(MCAP_MAGIC) + tail:
        f.seek(0)
        return False
    f.seek(size - tail)
    end = f.read(tail)
    f.seek(0)
    return end[0] == 0x02 and _U64.unpack_from(end, 1)[0] == 20 and end[-len(MCAP_MAGIC) :] == MCAP_MAGIC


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
