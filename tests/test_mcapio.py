"""cosim/log/mcapio.py: the one copy of "the intact part of a log" that ``cosim recover`` and the
recorder's salvage of a log whose writer died both use. Both keep the header, the run's metadata
and the channels' metadata, and skip a damaged chunk in the middle while keeping the ones after.

The logs are written here with mcap's own Writer (uncompressed chunks of known contents), then
damaged by hand: one byte of the second chunk's records flipped, so that its CRC fails.
"""

from __future__ import annotations

import json
import struct

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from cosim.log.mcapio import copy_intact, recover
from cosim.log.reader import Damage
from cosim.log.writer import salvage

MAGIC = b"\x89MCAP0\r\n"
CHUNK, DATA_END = 0x06, 0x0F
PER_CHUNK = 5


def _write(path) -> None:
    """Three chunks of PER_CHUNK messages on /plant/outputs (value k) and one on /log each."""
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE, chunk_size=10**9)
        w.start(profile="cosim-test", library="a test's writer")
        w.add_metadata("cosim", {"scenario": "paper", "coupling": "jacobi"})
        sid = w.register_schema("plant", "jsonschema", b'{"type": "object", "properties": {"k": {"type": "number"}}}')
        out = w.register_channel("/plant/outputs", "json", sid, {"instance": "plant"})
        log = w.register_channel("/log", "json", 0, {})
        k = 0
        for chunk in range(3):
            for _ in range(PER_CHUNK):
                w.add_message(out, k * 1000, json.dumps({"k": k}).encode(), k * 1000)
                k += 1
            w.add_message(log, k * 1000, b'{"message": "chunk %d"}' % chunk, k * 1000)
            w.flush()  # close the chunk (what the recorder does every simulated second)
        w.finish()


def _records(data: bytes):
    """(offset, opcode, length) of the top-level records."""
    p = len(MAGIC)
    while p + 9 <= len(data):
        op, n = data[p], struct.unpack_from("<Q", data, p + 1)[0]
        yield p, op, n
        p += 9 + n


def _damage_second_chunk(path, *, unfinished: bool) -> None:
    data = bytearray(path.read_bytes())
    chunks = [(p, n) for p, op, n in _records(bytes(data)) if op == CHUNK]
    assert len(chunks) == 3
    p, n = chunks[1]
    data[p + 9 + n - 20] ^= 0xFF  # a byte of its last record: the chunk's CRC no longer holds
    if unfinished:  # what a killed run leaves: no data end, no summary, no footer
        (end,) = [q for q, op, _ in _records(bytes(data)) if op == DATA_END]
        del data[end:]
    path.write_bytes(bytes(data))


def _read(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        summary = reader.get_summary()
        channels = {c.topic: dict(c.metadata) for c in summary.channels.values()}
        ks = [json.loads(m.data)["k"] for _, c, m in reader.iter_messages(topics=["/plant/outputs"])]
        logs = [json.loads(m.data)["message"] for _, c, m in reader.iter_messages(topics=["/log"])]
    return header, metadata, channels, ks, logs


KEPT = list(range(PER_CHUNK)) + list(range(2 * PER_CHUNK, 3 * PER_CHUNK))  # chunks 1 and 3


@pytest.mark.parametrize("unfinished", [False, True], ids=["finished", "unfinished"])
def test_recover_keeps_the_runs_header_and_metadata_and_skips_only_the_damaged_chunk(tmp_path, unfinished):
    src, dst = tmp_path / "run.mcap", tmp_path / "run.recovered.mcap"
    _write(src)
    _damage_second_chunk(src, unfinished=unfinished)
    info = recover(src, dst)
    header, metadata, channels, ks, logs = _read(dst)
    assert (header.profile, header.library) == ("cosim-test", "a test's writer")
    assert metadata == {"cosim": {"scenario": "paper", "coupling": "jacobi"}}
    assert channels["/plant/outputs"] == {"instance": "plant"}
    assert ks == KEPT and logs == ["chunk 0", "chunk 2"]
    assert len(info["skipped"]) == 1 and "chunk" in info["skipped"][0]


def test_the_salvage_of_a_dead_writers_log_keeps_the_same_and_adds_its_note(tmp_path):
    partial, dest = tmp_path / "run.mcap.partial", tmp_path / "run.mcap.salvage"
    _write(partial)
    _damage_second_chunk(partial, unfinished=True)
    n = salvage(partial, dest, (5_000, 5, "cosim", "the log writer died"))
    header, metadata, channels, ks, logs = _read(dest)
    assert (header.profile, header.library) == ("cosim-test", "a test's writer")
    assert metadata == {"cosim": {"scenario": "paper", "coupling": "jacobi"}}
    assert channels["/plant/outputs"] == {"instance": "plant"}
    assert ks == KEPT and logs == ["chunk 0", "chunk 2", "the log writer died"]
    assert n == len(KEPT) + 2 + 1


def test_copy_intact_says_what_it_skipped(tmp_path):
    src = tmp_path / "run.mcap"
    _write(src)
    _damage_second_chunk(src, unfinished=True)
    damage = Damage()
    with open(src, "rb") as f, open(tmp_path / "copy.mcap", "wb") as out:
        copied = copy_intact(f, out, damage=damage)
    assert (copied.messages, copied.metadata, copied.last_time) == (len(KEPT) + 2, 1, 15_000)
    assert len(damage) == 1
