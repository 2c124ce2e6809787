"""MCAP records and chunks read with damage in mind: the record scanner of an unfinished log,
chunk decompression with bounds, and :class:`Damage`, the account of what was skipped.

Every chunk is decompressed to at most its declared size, and at most :func:`max_chunk_bytes`
(a chunk that claims or expands to more is damage, not a memory bomb), and checked against its
CRC. A finished file's chunks are found through the summary's chunk index
(:func:`cosim.log.index._indexed_summary`, ``ChunkIndex.chunk_start_offset``), so damage inside one chunk cannot
hide the ones after it. An unfinished file is scanned (:func:`_scan`): after a record whose frame
is broken (a flipped length, an overwritten opcode, garbage) the scan resumes at the next offset
where a chunk's frame, size and CRC all check out, so one damaged record costs its own bytes and
no chunk after it; a chunk identical to an earlier one (a duplicated range) is dropped and
counted. Record layouts are those of the MCAP specification (opcode u8, length u64, fields).
"""

from __future__ import annotations

import io
import os
import re
import struct
import zlib
from collections.abc import Iterator
from typing import IO

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Header, McapRecord, Message, Metadata, Schema

try:  # zstandard is what the recorder compresses with; a truncated chunk fails inside it
    from zstandard import ZstdError as _ZstdError
except ImportError:  # pragma: no cover - mcap itself then refuses zstd chunks
    _ZstdError = McapError


#: The 8 bytes every MCAP file starts and (when finished) ends with.
MCAP_MAGIC = b"\x89MCAP0\r\n"


#: Record opcodes of the MCAP specification that the readers take apart.
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK_OP, _METADATA, _DATA_END = (
    0x01,
    0x02,
    0x03,
    0x04,
    0x05,
    0x06,
    0x0C,
    0x0F,
)
#: Every opcode the specification defines (0x01 to 0x0F); any other byte where a record starts is damage.
_KNOWN_OPS = frozenset(range(0x01, 0x10))
_U64 = struct.Struct("<Q")
_U32 = struct.Struct("<I")
_U16 = struct.Struct("<H")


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


def _describe(e: BaseException) -> str:
    text = str(e).splitlines()[0] if str(e) else ""
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def _check_magic(f: IO[bytes], path: str | os.PathLike[str]) -> None:
    """Raise ValueError unless `f` starts with the MCAP magic; leave it at offset 0."""
    head = f.read(len(MCAP_MAGIC))
    f.seek(0)
    if head != MCAP_MAGIC:
        raise ValueError(f"{os.fspath(path)}: not an MCAP file (it does not start with the MCAP magic bytes)")


#: Largest decompressed chunk a reader accepts (bytes); ``COSIM_MAX_CHUNK`` changes it (``0``: none).
DEFAULT_MAX_CHUNK = 512 * 1024 * 1024


class SettingError(RuntimeError):
    """An environment variable of the readers with a value they cannot use (not a ValueError, so
    that no reader takes it for a damaged chunk)."""


def max_chunk_bytes() -> int | None:
    """The cap on one chunk's decompressed size [bytes] (``COSIM_MAX_CHUNK``: ``1G``, ``64M``, bytes,
    ``0`` for none). Raises :class:`SettingError` on a value that is not a size."""
    raw = os.environ.get("COSIM_MAX_CHUNK", "").strip()
    if not raw:
        return DEFAULT_MAX_CHUNK
    m = re.fullmatch(r"(\d+(?:\.\d+)?)\s*([kKmMgGtT]?)[bB]?", raw)
    if not m:
        raise SettingError(
            f"COSIM_MAX_CHUNK={raw!r} is not a size: give the largest decompressed chunk a reader "
            "accepts as a number of bytes, with a unit (64M, 1G; k, M, G, T are powers of 1000), "
            "or 0 for no cap"
        )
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
    data = _one_zstd_frame(chunk.data, n) if chunk.compression == "zstd" else None
    if data is not None:
        pass  # one frame of the declared size: decompressed in one call
    elif chunk.compression == "zstd":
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


def _one_zstd_frame(raw, n: int) -> bytes | None:
    """``raw`` decompressed in one call when it is one zstd frame whose header declares the
    chunk's ``n`` bytes (what mcap's writer makes): a single allocation of a size already within
    the cap, 1.5 to 2 times faster than the stream reader. None (the stream reader then decides
    and says what is wrong) for anything else: no or another declared size, data after the
    frame, a frame that does not decompress."""
    import zstandard

    try:
        if zstandard.frame_content_size(raw) != n:
            return None
        return zstandard.ZstdDecompressor().decompress(raw, allow_extra_data=False)
    except (zstandard.ZstdError, TypeError, ValueError):  # TypeError: a zstandard without the option
        return None


def _record_spans(data: bytes) -> Iterator[tuple[int, int, int]]:
    """``(opcode, start, end)`` of each record in a chunk's decompressed ``data``, its content
    being ``data[start:end]``; McapError if a record runs past the chunk's end, or a message is
    shorter than its header (channel_id u16, sequence u32, log_time u64, publish_time u64)."""
    n = len(data)
    u64 = _U64.unpack_from
    i = 0
    while i < n:
        if n - i < 9:
            raise McapError("a record header runs past the end of its chunk")
        op = data[i]
        start = i + 9
        end = start + u64(data, i + 1)[0]
        if end > n:
            raise McapError(f"a record of length {end - start} runs past the end of its chunk")
        if op == _MESSAGE and end - start < 22:
            raise McapError("a message record shorter than its header")
        yield op, start, end
        i = end


def _channel_or_schema(op: int, content: bytes) -> Channel | Schema:
    """The Channel or Schema record of ``content``; McapError if it does not parse."""
    try:
        sub = ReadDataStream(io.BytesIO(content))
        return Channel.read(sub) if op == _CHANNEL else Schema.read(sub)
    except (*_READ_ERRORS, MemoryError) as e:
        kind = "channel" if op == _CHANNEL else "schema"
        raise McapError(f"a {kind} record does not parse: {_describe(e)}") from None


def _chunk_records(chunk: Chunk) -> list[McapRecord]:
    """Schemas, channels and messages of a chunk (:func:`_chunk_data`); McapError if a record runs
    past the chunk's end or does not parse."""
    data = _chunk_data(chunk)
    out: list[McapRecord] = []
    u64, u16, u32 = _U64.unpack_from, _U16.unpack_from, _U32.unpack_from
    for op, start, end in _record_spans(data):
        if op == _MESSAGE:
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
            out.append(_channel_or_schema(op, data[start:end]))
    return out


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
    try:
        yield from _scan_buffer(buf, _Account(damage, chunks))
    finally:
        if not isinstance(buf, bytes):
            try:
                buf.close()
            except BufferError:  # pragma: no cover - a view still held
                pass


class _Account:
    """What a scan reports as it goes: damage lines (into ``damage`` when given; the counts of
    skipped bytes, duplicates and the tail when it is a :class:`Damage`), and the offsets of the
    chunks it took (into ``chunks``)."""

    def __init__(self, damage: list[str] | None, chunks: list[int] | None):
        self.damage, self.chunks = damage, chunks
        self.counts = damage if isinstance(damage, Damage) else None
        self.seen: set[tuple] = set()

    def note(self, text: str) -> None:
        if self.damage is not None:
            self.damage.append(text)

    def skipped(self, k: int) -> None:
        if self.counts is not None:
            self.counts.skipped_bytes += k

    def tail(self, k: int) -> None:
        if self.counts is not None:
            self.counts.tail_bytes = k

    def take(self, chunk: Chunk, records: list, at: int) -> list:
        """The chunk's records, or none for a copy of a chunk taken before (counted)."""
        key = (
            chunk.message_start_time,
            chunk.message_end_time,
            chunk.uncompressed_size,
            chunk.uncompressed_crc,
            len(chunk.data),
        )
        if key in self.seen and chunk.uncompressed_crc != 0:
            if self.counts is not None:
                self.counts.duplicates += 1
            return []
        self.seen.add(key)
        if self.chunks is not None:
            self.chunks.append(at)
        return records


def _scan_buffer(buf, account: _Account) -> Iterator[McapRecord]:
    """:func:`_scan` over the file's bytes ``buf``, from the record after the magic."""
    n = len(buf)
    p = len(MCAP_MAGIC)
    while p < n:
        kind, value, end = _record_at(buf, p, n)
        if kind == "end":
            return
        if kind == "record":
            yield value
        elif kind == "chunk":
            yield from account.take(*value, p)
        elif kind == "damaged chunk":
            account.note(f"chunk at byte {p}: {value}")
        elif kind == "bad":
            found = _next_intact_chunk(buf, p + 1, n)
            if found is None:  # the tail a crash cut short (or garbage with no intact chunk after it)
                account.tail(n - p)
                return
            q, chunk, records, end = found
            account.skipped(q - p)
            account.note(
                f"{q - p} bytes at byte {p} skipped ({value}); reading resumed at the intact chunk at byte {q}"
            )
            yield from account.take(chunk, records, q)
        p = end


def _record_at(buf, p: int, n: int) -> tuple[str, object, int]:
    """The top-level record at ``p``, as ``(kind, value, end)``: ``"record"`` (a parsed header,
    schema, channel, metadata or message), ``"chunk"`` ((chunk, its records)), ``"damaged chunk"``
    (what is wrong: its frame holds, its data does not), ``"skip"`` (a record the readers do not
    need: indexes, attachments, statistics), ``"end"`` (the data section ends) or ``"bad"`` (why
    the frame does not hold; ``end`` is ``p``)."""
    if n - p < 9 or buf[p] not in _KNOWN_OPS:
        return "bad", "an unknown record" if n - p >= 9 else "a record cut short", p
    op = buf[p]
    end = p + 9 + _U64.unpack_from(buf, p + 1)[0]
    if end > n:
        return "bad", "a record runs past the end of the file", p
    if op == _CHUNK_OP:
        found = _chunk_at(buf, p, n)
        if found is None:
            return "bad", "a chunk whose fields do not agree", p
        chunk, end = found
        try:
            return "chunk", (chunk, _chunk_records(chunk)), end
        except (*_READ_ERRORS, MemoryError) as e:
            return "damaged chunk", _describe(e), end
    if op in (_DATA_END, _FOOTER):
        return "end", None, n
    if op in _PARSED:
        try:
            return "record", _parse_record(op, buf, p, end), end
        except (*_READ_ERRORS, MemoryError):
            return "bad", "a record that does not parse", p
    return "skip", None, end


def _parse_record(op: int, buf, p: int, end: int) -> McapRecord:
    """The header, schema, channel, metadata or message record at ``p`` (its frame checked)."""
    if op == _MESSAGE:
        if end - p - 9 < 22:
            raise McapError("a message record shorter than its header")
        cid, seq, lt, pt = struct.unpack_from("<HIQQ", buf, p + 9)
        return Message(channel_id=cid, sequence=seq, log_time=lt, publish_time=pt, data=bytes(buf[p + 31 : end]))
    return _PARSED[op].read(ReadDataStream(io.BytesIO(bytes(buf[p + 9 : end]))))


#: The top-level records a scan parses (besides chunks), by opcode.
_PARSED = {_HEADER: Header, _SCHEMA: Schema, _CHANNEL: Channel, _METADATA: Metadata, _MESSAGE: Message}
