"""Damaged logs: one damaged record costs its own chunk and nothing after it, in info, recover,
plot and replay alike; what was skipped is said; bombs are refused.

The logs are written here with mcap's writer (small chunks, one JSON message ``{"i": n}`` per
number), finished or cut where a killed run's file ends (before ``DataEnd``), and damaged by hand.
"""

from __future__ import annotations

import json
import struct
import zlib

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cosim.log.mcapio import NothingToRecover, recover
from cosim.log.reader import iter_batches, summary_info

from .test_cli import cosim

N_MESSAGES = 400


def _log_bytes(n=N_MESSAGES, chunk_size=1200) -> bytes:
    import io

    from mcap.writer import CompressionType, Writer

    buf = io.BytesIO()
    w = Writer(buf, compression=CompressionType.ZSTD, chunk_size=chunk_size)
    w.start(profile="", library="test")
    sid = w.register_schema(
        "s", "jsonschema", json.dumps({"type": "object", "properties": {"i": {"type": "number"}}}).encode()
    )
    ch = w.register_channel("/x/outputs", "json", sid)
    for i in range(n):
        w.add_message(ch, i * 1_000_000, json.dumps({"i": i}).encode(), i * 1_000_000)
    w.finish()
    return buf.getvalue()


def _top_records(data: bytes):
    """(offset, opcode, end) of the top-level records after the magic, up to the footer."""
    p = 8
    out = []
    while p + 9 <= len(data):
        op = data[p]
        end = p + 9 + struct.unpack_from("<Q", data, p + 1)[0]
        out.append((p, op, end))
        if op == 0x02:
            break
        p = end
    return out


FINISHED = _log_bytes()
RECORDS = _top_records(FINISHED)
CHUNKS = [(p, end) for p, op, end in RECORDS if op == 0x06]
DATA_END = next(p for p, op, _ in RECORDS if op == 0x0F)
UNFINISHED = FINISHED[:DATA_END]  # what a killed run leaves: every chunk, no summary


def _ids_of_chunk(k: int) -> set[int]:
    import io

    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader, breakup_chunk

    p, end = CHUNKS[k]
    chunk = next(StreamReader(io.BytesIO(FINISHED[p:end]), skip_magic=True, emit_chunks=True).records)
    assert isinstance(chunk, Chunk)
    return {json.loads(r.data)["i"] for r in breakup_chunk(chunk) if hasattr(r, "log_time")}


CHUNK_IDS = [_ids_of_chunk(k) for k in range(len(CHUNKS))]


def _ids(path) -> list[int]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [json.loads(m.data)["i"] for _, _, m in make_reader(f).iter_messages()]


def test_the_logs_have_many_chunks():
    assert len(CHUNKS) >= 8 and set().union(*CHUNK_IDS) == set(range(N_MESSAGES))


def _flip_length_bit(data: bytes, k: int, bit: int = 40) -> bytes:
    p, _ = CHUNKS[k]
    b = bytearray(data)
    b[p + 1 + bit // 8] ^= 1 << (bit % 8)
    return bytes(b)


@pytest.mark.parametrize("bit", [3, 20, 40, 62])
def test_a_flipped_length_bit_costs_one_chunk_in_an_unfinished_log(tmp_path, bit):
    src = tmp_path / "flipped.mcap.partial"
    src.write_bytes(_flip_length_bit(UNFINISHED, 3, bit))
    r = cosim("recover", src, "--out", tmp_path / "out.mcap")
    assert r.returncode == 0, r.stderr
    kept = _ids(tmp_path / "out.mcap")
    expected = set(range(N_MESSAGES)) - CHUNK_IDS[3]
    assert expected <= set(kept) and len(kept) == len(set(kept))
    assert "bytes" in r.stderr and "skipped" in r.stderr  # it says what it passed over
    info = summary_info(src)
    assert info["skipped_bytes"] > 0 and info["damaged"] >= 1
    assert sum(info["topics"].values()) == len(kept)
    r = cosim("info", src)
    assert r.returncode == 6 and "skipped" in r.stdout and "DAMAGED" in r.stdout  # 6: damaged chunks
    with pytest.warns(UserWarning, match="bytes skipped"):
        batches = list(iter_batches(src, {"/x/outputs": None}))
    assert sum(len(b[1]) for b in batches) == len(kept)


def test_an_overwritten_chunk_opcode_is_said(tmp_path):
    b = bytearray(UNFINISHED)
    b[CHUNKS[2][0]] = 0x42
    src = tmp_path / "opcode.mcap.partial"
    src.write_bytes(bytes(b))
    info = summary_info(src)
    assert info["damaged"] == 1 and info["skipped_bytes"] >= CHUNKS[2][1] - CHUNKS[2][0]
    r = cosim("recover", src, "--out", tmp_path / "out.mcap")
    assert r.returncode == 0 and "skipped" in r.stderr
    assert set(_ids(tmp_path / "out.mcap")) == set(range(N_MESSAGES)) - CHUNK_IDS[2]


def test_garbage_after_the_magic_recovers_nothing_and_exits_2(tmp_path):
    import random

    rnd = random.Random(1)
    src = tmp_path / "garbage.mcap"
    src.write_bytes(b"\x89MCAP0\r\n" + bytes(rnd.getrandbits(8) for _ in range(1 << 20)))
    r = cosim("recover", src, "--out", tmp_path / "out.mcap")
    assert r.returncode == 2 and "no intact message" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert not (tmp_path / "out.mcap").exists() and not (tmp_path / "out.mcap.partial").exists()
    with pytest.raises(NothingToRecover):
        recover(src, tmp_path / "out2.mcap")
    r = cosim("info", src)
    assert r.returncode == 5 and f"the last {(1 << 20)} bytes hold no intact record" in r.stdout, r.stdout  # unfinished


def test_a_duplicated_chunk_is_dropped_and_counted(tmp_path):
    p, end = CHUNKS[4]
    for name, data in (("finished", FINISHED), ("unfinished", UNFINISHED)):
        src = tmp_path / f"{name}.mcap"
        src.write_bytes(data[:end] + data[p:end] + data[end:])  # chunk 4 twice, one after the other
        info = summary_info(src)
        assert info["duplicates"] == 1 and sum(info["topics"].values()) == N_MESSAGES, (name, info)
        out = tmp_path / f"{name}.out.mcap"
        r = cosim("recover", src, "--out", out)
        assert r.returncode == 0 and "duplicated" in r.stdout, r.stdout + r.stderr
        assert sorted(_ids(out)) == list(range(N_MESSAGES))


def test_a_finished_log_with_a_duplicated_chunk_is_finished_and_not_as_written(tmp_path):
    """Its summary and footer are there, so it is finished; its chunk index no longer matches the
    chunks (the copy moved every chunk after it), so it is read by scanning and info says so,
    with exit 6 (not as written: recover makes a copy whose index matches)."""
    p, end = CHUNKS[4]
    src = tmp_path / "dup.mcap"
    src.write_bytes(FINISHED[:end] + FINISHED[p:end] + FINISHED[end:])
    info = summary_info(src)
    assert info["complete"] and not info["indexed"] and info["duplicates"] == 1, info
    assert sum(info["topics"].values()) == N_MESSAGES
    r = cosim("info", src)
    assert "NOT finished" not in r.stdout and "index does not match" in r.stdout, r.stdout
    assert "duplicates: 1" in r.stdout and r.returncode == 6, (r.returncode, r.stdout)
    intact = tmp_path / "intact.mcap"
    intact.write_bytes(FINISHED)
    assert summary_info(intact)["indexed"] and cosim("info", intact).returncode == 0


def _bomb_chunk(declared: int, real: int) -> bytes:
    """A chunk record whose zstd data expands to ``real`` bytes and declares ``declared``."""
    import zstandard

    payload = b"\x00" * real
    data = zstandard.ZstdCompressor().compress(payload)
    comp = b"zstd"
    body = struct.pack("<QQQI", 0, 0, declared, zlib.crc32(payload)) + struct.pack("<I", len(comp)) + comp
    body += struct.pack("<Q", len(data)) + data
    return b"\x06" + struct.pack("<Q", len(body)) + body


@pytest.mark.parametrize("declared, real", [(64 << 20, 64 << 20), (1000, 64 << 20)])
def test_a_chunk_that_expands_beyond_its_size_or_the_cap_is_refused(tmp_path, monkeypatch, declared, real):
    """A chunk declaring 64 MiB (over a 16 MiB cap), or declaring 1000 bytes and holding 64 MiB:
    damage, not memory; every other chunk is kept."""
    monkeypatch.setenv("COSIM_MAX_CHUNK", "16M")
    p, _ = CHUNKS[1]
    src = tmp_path / "bomb.mcap.partial"
    src.write_bytes(UNFINISHED[:p] + _bomb_chunk(declared, real) + UNFINISHED[p:])
    info = summary_info(src)
    assert info["damaged"] == 1 and sum(info["topics"].values()) == N_MESSAGES
    r = cosim("info", src)
    assert r.returncode == 6 and "DAMAGED" in r.stdout


def _mutate(data: bytes, k: int, kind: str, a: int, b: int, value: int) -> tuple[bytes, set[int]]:
    """``data`` with chunk ``k`` damaged; the ids that must survive."""
    p, end = CHUNKS[k]
    span = end - p
    i, j = p + a % span, p + b % span
    others = set().union(*(ids for n, ids in enumerate(CHUNK_IDS) if n != k))
    m = bytearray(data)
    if kind == "flip":
        m[i] ^= 1 << (value % 8)
    elif kind == "overwrite":
        for x in range(i, min(i + 1 + value % 64, end)):
            m[x] = (value * 31 + x) % 256
    elif kind == "truncate":
        return bytes(m[:i]), set().union(*CHUNK_IDS[:k]) if k else set()
    elif kind == "duplicate":
        lo, hi = min(i, j), max(i, j) + 1
        m[hi:hi] = m[lo:hi]  # a range of the chunk, twice
    return bytes(m), others


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    finished=st.booleans(),
    k=st.integers(1, len(CHUNKS) - 1),
    kind=st.sampled_from(["flip", "overwrite", "truncate", "duplicate"]),
    a=st.integers(0, 1 << 20),
    b=st.integers(0, 1 << 20),
    value=st.integers(0, 255),
)
def test_fuzz_every_message_of_every_other_chunk_survives_recover(tmp_path, finished, k, kind, a, b, value):
    """Bit flips, overwritten bytes, truncations and duplicated ranges in one chunk. Not the first
    chunk: it holds the schema and channel records, without which no message has a topic (a
    finished file repeats them in its summary, an unfinished one has them only there)."""
    data, must = _mutate(FINISHED if finished else UNFINISHED, k, kind, a, b, value)
    src = tmp_path / "fuzz.mcap"
    out = tmp_path / "fuzz.out.mcap"
    src.write_bytes(data)
    out.unlink(missing_ok=True)
    try:
        recover(src, out)
    except NothingToRecover:
        assert not must
        return
    kept = _ids(out)
    assert must <= set(kept), sorted(must - set(kept))[:10]
    assert len(kept) == len(set(kept))  # nothing twice
    assert set(kept) <= set(range(N_MESSAGES))  # and nothing made up


def test_a_message_record_shorter_than_its_header_is_damage_for_both_chunk_walks():
    """Both walks of a chunk (every record; the fast one of wanted topics) cut records with one
    function, which refuses a message too short for its header instead of reading past it."""
    import struct
    import zlib

    from mcap.exceptions import McapError
    from mcap.records import Chunk

    from cosim.log.reader import _chunk_items
    from cosim.log.records import _chunk_records

    short = bytes([0x05]) + struct.pack("<Q", 10) + struct.pack("<HIL", 1, 0, 7)  # 10 of 22 header bytes
    whole = bytes([0x05]) + struct.pack("<Q", 22) + struct.pack("<HIQQ", 1, 0, 7, 7)
    for data, bad in ((whole, False), (short, True)):
        chunk = Chunk(
            compression="",
            data=data,
            message_end_time=0,
            message_start_time=0,
            uncompressed_crc=zlib.crc32(data),
            uncompressed_size=len(data),
        )
        for walk in (_chunk_records, lambda c: _chunk_items(c, set(), {1})):
            if bad:
                with pytest.raises(McapError, match="shorter than its header"):
                    walk(chunk)
            else:
                assert len(walk(chunk)) == 1


def _zstd_chunk(payload: bytes, *, declared: int | None = None, crc_of: bytes | None = None):
    from mcap.records import Chunk

    data = payload if crc_of is None else crc_of
    return Chunk(
        compression="zstd",
        data=payload,
        message_end_time=0,
        message_start_time=0,
        uncompressed_crc=zlib.crc32(data),
        uncompressed_size=len(data) if declared is None else declared,
    )


def test_a_chunk_of_one_zstd_frame_is_checked_whole_and_anything_more_is_damage():
    """A chunk whose one frame declares the chunk's size is decompressed in one call; a frame
    after it (the first one's bytes and CRC as declared), a frame that declares another size and a
    flipped byte are damage as before."""
    import zstandard

    from cosim.log.records import McapError, _chunk_data, _one_zstd_frame

    records = bytes(range(256)) * 200
    one = zstandard.ZstdCompressor(level=3).compress(records)
    assert _chunk_data(_zstd_chunk(one, crc_of=records)) == records
    assert _one_zstd_frame(one, len(records)) == records  # the one-call path is the one taken
    more = one + zstandard.ZstdCompressor(level=3).compress(b"x" * 100)
    assert _one_zstd_frame(more, len(records)) is None and _one_zstd_frame(one, len(records) - 100) is None
    with pytest.raises(McapError, match="more than"):
        _chunk_data(_zstd_chunk(more, crc_of=records))
    with pytest.raises(McapError):  # declares 100 bytes fewer than its frame holds
        _chunk_data(_zstd_chunk(one, declared=len(records) - 100, crc_of=records))
    flipped = bytearray(one)
    flipped[len(one) // 2] ^= 0x10
    with pytest.raises((McapError, ValueError)):
        _chunk_data(_zstd_chunk(bytes(flipped), crc_of=records))
