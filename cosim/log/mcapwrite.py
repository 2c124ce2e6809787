"""The log's mcap writers: :func:`chunk_writer` for the inline path, :func:`fast_writer` for the
writer process, which writes the same bytes faster, a message or a block of messages at once.

mcap is imported when a writer is made, not with this module (``cosim info`` and ``--help``
import neither mcap's writer nor numpy).
"""

from __future__ import annotations

import struct
from itertools import repeat

_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel, sequence, log and publish time


_MESSAGE_OPCODE = 0x05


_HEAD = _MESSAGE_HEAD.size  # 31: a message record's bytes besides its data


#: The zstd level of the log's chunks (docs/design.md, "The log's compression": level 1 is about
#: twice as fast as zstandard's default 3 on these logs, and its chunks are smaller).
ZSTD_LEVEL = 1


_PRIVATE = (
    "_Writer__chunk_builder",
    "_Writer__statistics",
    "_Writer__chunk_size",
    "_Writer__finalize_chunk",
    "_Writer__flush",
    "_Writer__stream",
    "_Writer__record_builder",
    "_Writer__index_types",
    "_Writer__chunk_indices",
    "_Writer__enable_crcs",
    "_Writer__compression",
)


def chunk_writer(output, chunk_size: int):
    """The log's mcap ``Writer`` for the inline path: mcap's own ``add_message``, zstd chunks of
    ``chunk_size`` bytes at :data:`ZSTD_LEVEL` (mcap compresses at zstandard's default level and
    has no option for it; where its private state is not there, that is what is used)."""
    from mcap.writer import CompressionType, Writer

    w = _classes()[1](output, chunk_size=chunk_size, compression=CompressionType.ZSTD)
    if not _has_private(w):  # pragma: no cover - another mcap
        return Writer(output, chunk_size=chunk_size, compression=CompressionType.ZSTD)
    return w


def _has_private(w) -> bool:
    try:
        return (
            w._Writer__chunk_builder is not None
            and hasattr(w._Writer__chunk_builder.record_writer, "_buffer")
            and all(hasattr(w, name) for name in _PRIVATE)
        )
    except AttributeError:
        return False


def fast_writer(output, **kwargs):
    """An mcap ``Writer`` whose ``add_message`` writes the same bytes with one ``struct.pack``,
    and whose ``add_messages`` appends a block of messages with one write per chunk.

    mcap's own ``add_message`` builds a Message object and writes it field by field through
    its RecordBuilder (seven writes and two seeks), and each message index entry in two more:
    together three quarters of the encoder's time. This one updates the same statistics, chunk
    bounds and message index, appends the record to the chunk in progress in two writes and
    packs a chunk's message index at once. It relies on the Writer's private state
    (mcap 1.x); where that is not there, mcap's own method is used (and ``add_messages`` calls
    it per message). The writer process's file is compared byte for byte with one written by
    mcap's own method (tests/test_logwriter.py, tests/test_logbatch.py).
    """
    from mcap.writer import CompressionType, Writer

    kwargs.setdefault("compression", CompressionType.ZSTD)
    w = _classes()[2](output, **kwargs)
    if not _has_private(w):  # pragma: no cover - another mcap: its own method

        class _Plain(Writer):
            def add_messages(self, channel_ids, times, datas):
                for c, t, d in zip(channel_ids.tolist(), times.tolist(), datas):
                    self.add_message(c, t, d, t)

        return _Plain(output, **kwargs)
    return w


_CLASS: list = []


def _classes() -> tuple:
    """(the message index, the Writer with the chunks' level, the fast Writer), made once (mcap
    imported then)."""
    if not _CLASS:
        from mcap.records import MessageIndex
        from mcap.writer import Writer

        index = type("_FastIndex", (MessageIndex,), {"write": _write_index})
        leveled = type("_LevelWriter", (Writer,), {"_Writer__finalize_chunk": _finalize_chunk})
        fast = type(
            "_FastWriter",
            (leveled,),
            {"add_message": _add_message, "add_messages": _add_messages, "_append": _append},
        )
        _CLASS.extend((index, leveled, fast))
    return tuple(_CLASS)


def _finalize_chunk(self) -> None:
    """mcap 1.x's ``Writer.__finalize_chunk`` (the same records), compressing at ZSTD_LEVEL with
    one compressor per writer (a context made per chunk costs a third more)."""
    import zlib

    from mcap.records import Chunk, ChunkIndex
    from mcap.writer import CompressionType, IndexType

    cb = self._Writer__chunk_builder
    if cb is None or cb.num_messages == 0:
        return
    self._Writer__statistics.chunk_count += 1
    data = cb.end()
    if self._Writer__compression == CompressionType.ZSTD:
        compressor = self.__dict__.get("_zstd")
        if compressor is None:
            import zstandard

            compressor = self._zstd = zstandard.ZstdCompressor(level=ZSTD_LEVEL)
        compression, compressed = "zstd", compressor.compress(data)
    else:  # pragma: no cover - the log is always zstd
        raise ValueError(f"compression {self._Writer__compression} is not the log's")
    chunk = Chunk(
        compression=compression,
        data=compressed,
        message_start_time=cb.message_start_time,
        message_end_time=cb.message_end_time,
        uncompressed_crc=zlib.crc32(data) if self._Writer__enable_crcs else 0,
        uncompressed_size=len(data),
    )
    self._Writer__flush()
    rb = self._Writer__record_builder
    start = self._Writer__stream.tell()
    chunk.write(rb)
    index = ChunkIndex(
        message_start_time=chunk.message_start_time,
        message_end_time=chunk.message_end_time,
        chunk_start_offset=start,
        chunk_length=rb.count,
        message_index_offsets={},
        message_index_length=0,
        compression=chunk.compression,
        compressed_size=len(compressed),
        uncompressed_size=chunk.uncompressed_size,
    )
    self._Writer__flush()
    indices_start = self._Writer__stream.tell()
    if self._Writer__index_types & IndexType.MESSAGE:
        for channel_id, message_index in cb.message_indices.items():
            index.message_index_offsets[channel_id] = indices_start + rb.count
            message_index.write(rb)
    index.message_index_length = rb.count
    self._Writer__flush()
    self._Writer__chunk_indices.append(index)
    cb.reset()


def _write_index(self, stream) -> None:
    """A MessageIndex record as mcap writes it, its entries packed at once."""
    from mcap.opcode import Opcode

    records = self.records
    stream.start_record(Opcode.MESSAGE_INDEX)
    stream.write2(self.channel_id)
    stream.write4(len(records) * 16)
    stream.write(struct.pack(f"<{2 * len(records)}Q", *[v for entry in records for v in entry]))
    stream.finish_record()


def _index_of(cb, channel_id: int):
    """The chunk's message index of a channel, made at its first message."""
    index = cb.message_indices.get(channel_id)
    if index is None:
        index = cb.message_indices[channel_id] = _classes()[0](channel_id=channel_id, records=[])
    return index


def _add_message(self, channel_id, log_time, data, publish_time, sequence=0):
    cb = self._Writer__chunk_builder
    st = self._Writer__statistics
    if st.message_count == 0 or log_time < st.message_start_time:
        st.message_start_time = log_time
    if log_time > st.message_end_time:
        st.message_end_time = log_time
    st.channel_message_counts[channel_id] += 1
    st.message_count += 1
    buf = cb.record_writer._buffer
    pos = buf.tell()
    if cb.num_messages == 0 or log_time < cb.message_start_time:
        cb.message_start_time = log_time
    if log_time > cb.message_end_time:
        cb.message_end_time = log_time
    _index_of(cb, channel_id).records.append((log_time, pos))
    cb.num_messages += 1
    buf.write(_MESSAGE_HEAD.pack(_MESSAGE_OPCODE, 22 + len(data), channel_id, sequence, log_time, publish_time))
    buf.write(data)
    if buf.tell() > self._Writer__chunk_size:
        self._Writer__finalize_chunk()


def _add_messages(self, channel_ids, times, datas) -> None:
    """``add_message(c, t, d, t)`` for each message in order (numpy arrays of channel ids and log
    times, a list of data): the same records, chunks closed after the same message, the same
    index and statistics."""
    import numpy as np

    n = len(datas)
    sizes = np.fromiter(map(len, datas), dtype=np.int64, count=n) + _HEAD
    limit = self._Writer__chunk_size
    k = 0
    while k < n:
        buf = self._Writer__chunk_builder.record_writer._buffer
        ends = buf.tell() + np.cumsum(sizes[k:])
        over = int(np.searchsorted(ends, limit, side="right"))  # the first past the limit
        stop = k + over + 1 if over < n - k else n
        self._append(channel_ids[k:stop], times[k:stop], datas[k:stop], sizes[k:stop])
        if stop < n or buf.tell() > limit:
            self._Writer__finalize_chunk()
        k = stop


def _append(self, cids, times, datas, sizes) -> None:
    """Messages that fit in the chunk in progress: its bounds, the statistics, the index, the
    records in one write."""
    import numpy as np

    cb = self._Writer__chunk_builder
    st = self._Writer__statistics
    buf = cb.record_writer._buffer
    offsets = buf.tell() + np.cumsum(sizes) - sizes
    t0, t1 = int(times.min()), int(times.max())
    if st.message_count == 0 or t0 < st.message_start_time:
        st.message_start_time = t0
    if t1 > st.message_end_time:
        st.message_end_time = t1
    if cb.num_messages == 0 or t0 < cb.message_start_time:
        cb.message_start_time = t0
    if t1 > cb.message_end_time:
        cb.message_end_time = t1
    st.message_count += len(datas)
    cb.num_messages += len(datas)
    # the index entries per channel, the channels in the order of their first message
    order = np.argsort(cids, kind="stable")
    ids, first, counts = np.unique(cids, return_index=True, return_counts=True)
    starts = (np.cumsum(counts) - counts).tolist()
    counts = counts.tolist()
    ts, offs = times[order].tolist(), offsets[order].tolist()
    for k in np.argsort(first).tolist():
        cid, a, m = int(ids[k]), starts[k], counts[k]
        _index_of(cb, cid).records.extend(zip(ts[a : a + m], offs[a : a + m]))
        st.channel_message_counts[cid] += m
    tl = times.tolist()
    parts = [b""] * (2 * len(datas))
    lengths = (sizes - 9).tolist()  # a record's length after its opcode and length
    parts[::2] = map(_MESSAGE_HEAD.pack, repeat(_MESSAGE_OPCODE), lengths, cids.tolist(), repeat(0), tl, tl)
    parts[1::2] = datas
    buf.write(b"".join(parts))
