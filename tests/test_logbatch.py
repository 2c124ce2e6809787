"""The log writer process takes the ring's records in blocks (cosim.log.batch): the file must be
the one the inline path writes, message for message and byte for byte, whatever falls inside a
block: a chunk closed by its size, a chunk closed by the flush interval, the scene's messages, a
``/log`` call between two samples, a non-finite value.

A real writer process is fed through its real ring the records the recorder makes (values of a
made-up system with a vehicle, a controller at half its rate with Integer and Boolean ports, and
a reference), and its file is compared with an :class:`~cosim.log.encoder.Encoder` writing
through mcap's own ``Writer`` the same samples one by one, as ``--log-writer inline`` does.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from mcap.reader import make_reader

from cosim.log.encoder import Encoder, Plan, RecorderError, SlotPlan
from cosim.log.mcapwrite import chunk_writer
from cosim.log.protocol import record_layout
from cosim.log.ring import WriterProcess
from cosim.util.units import NS

STEP = NS // 1000
VEH_OUT = ["x", "y", "z", "phi", "theta", "psi", "f1", "f2", "f3", "f4", "airframe_l"] + [f"s{i}" for i in range(30)]
VEH_OUT += ["odd%name", 'q"uote']
CTL_OUT = ["w1", "w2", "w3", "w4", "x_d", "y_d", "z_d", "phi_d", "theta_d", "psi_d", "odd%name", 'q"uote']


def _plan(chunk_size: int, stop_ns: int) -> Plan:
    veh_fields = (VEH_OUT, ["Real"] * len(VEH_OUT))
    veh = SlotPlan("veh", len(VEH_OUT), 4, (), (), veh_fields, (["w1", "w2", "w3", "w4"], ["Real"] * 4))
    ctl_fields = (CTL_OUT + ["mode", "n", "armed"], ["Real"] * len(CTL_OUT) + ["Integer", "Integer", "Boolean"])
    ctl = SlotPlan("ctl", len(CTL_OUT), 2, (("Integer", 2), ("Boolean", 1)), (), ctl_fields, (["a", "b"], ["Real"] * 2))
    quiet = SlotPlan("quiet", 3, 0, (), (), None, None)  # sampled, but no channel
    dup = SlotPlan("dup", 3, 0, (), (), (["a", "a", "b"], ["Real"] * 3), None)  # a name twice: a dict keeps the last
    scene = {
        "vehicle": 0,
        "pose": [0, 1, 2, 3, 4, 5],
        "ref": (1, [4, 5, 6]),
        "att": (1, [7, 8, 9]),
        "rotors": [0, 1, 2, 3],
        "thrusts": [6, 7, 8, 9],
        "k": None,
        "l": 10,
    }
    return Plan(
        start_ns=5 * NS,
        stop_ns=5 * NS + stop_ns,
        flush_ns=251 * STEP,  # at odd ticks, where only the vehicle is sampled
        scene_ns=NS // 50,
        path_ns=NS // 2,
        point_ns=NS // 10,
        chunk_size=chunk_size,
        metadata={"test": "blocks"},
        slots=(veh, ctl, quiet, dup),
        scene=scene,
    )


class _System:
    """The instances' values at each tick (deterministic), in the arrays the Encoder reads."""

    def __init__(self, plan: Plan, nan_at: tuple[int, int] | None = None):
        self.plan = plan
        self.real = [(np.zeros(s.n_out), np.zeros(s.n_in)) for s in plan.slots]
        self.ints = [np.zeros(2, dtype=np.int64), np.zeros(1, dtype=np.int64)]
        self.rng = np.random.default_rng(7)
        self.nan_at = nan_at

    def arrays(self) -> list:
        (vo, vi), (co, ci), (qo, qi), (do, di) = self.real
        return [(vo, vi, [], []), (co, ci, self.ints, []), (qo, qi, [], []), (do, di, [], [])]

    def ticks(self):
        """(tick, instance) in the master's order: the controller and the quiet one every other tick."""
        n = (self.plan.stop_ns - self.plan.start_ns) // STEP
        for k in range(n + 1):
            for i in (1, 2, 3, 0) if k % 2 == 0 else (0,):
                yield k, i

    def set(self, k: int, i: int) -> None:
        out, inp = self.real[i]
        out[:] = self.rng.standard_normal(out.size) * np.logspace(-7, 4, out.size)
        if out.size > 3:
            out[3] = 0.0 if k % 3 else -0.0
        inp[:] = self.rng.standard_normal(inp.size) * 700.0
        if i == 1:
            self.ints[0][:] = (k, -k * 1000003)
            self.ints[1][0] = k % 5 == 0
        if self.nan_at == (k, i):
            out[-1] = math.nan
        if self.nan_at == (k, i, "inputs"):  # the second channel of the sample
            inp[-1] = math.nan


def _record(rw: WriterProcess, layout, system: _System, i: int, t_ns: int, due: bool) -> None:
    """One sample into the ring, as the recorder's ``_sample_process`` makes it."""
    n, parts, aux = layout[i]
    p = rw.reserve(n)
    rw.i64[p], rw.i64[p + 1] = t_ns, i
    out, inp = system.real[i]
    sources = [out, inp] + (system.ints if i == 1 else [])
    for (a, b, is_int), src in zip(parts, sources):
        (rw.i64 if is_int else rw.f64)[p + a : p + b] = src
    if aux >= 0 and due:
        co = system.real[1][0]
        rw.f64[p + aux : p + aux + 6] = co[[4, 5, 6, 7, 8, 9]]
    rw.commit(n)


#: After each _run: (samples recorded into the ring, samples the writer took a block at a time).
TAKEN: list[tuple[int, int]] = []


def _run(tmp_path, chunk_size: int, stop_ns: int, nan_at=None, logs=()):
    """The same samples through the inline path and the writer process; both files' paths
    (and in TAKEN how many samples the writer took in blocks)."""
    plan = _plan(chunk_size, stop_ns)
    layout = record_layout(plan)
    inline, process = tmp_path / "inline.mcap", tmp_path / "process.mcap"
    # the inline path: one sample at a time through mcap's own Writer
    system = _System(plan, nan_at)
    with open(inline, "wb") as f:
        w = chunk_writer(f, chunk_size=chunk_size)
        co = system.real[1][0]
        enc = Encoder(w, plan, system.arrays(), (co, [4, 5, 6]), (co, [7, 8, 9]))
        enc.open()
        error = None
        for k, i in system.ticks():
            system.set(k, i)
            t = plan.start_ns + k * STEP
            try:
                enc.sample(i, t)
            except RecorderError as e:
                error = str(e)
                break
            if (k, i) in logs:
                enc.log(t, 3, "ctl", f"a message at tick {k}")
        enc.log(plan.stop_ns, 2, "cosim", "run finished")
        enc.finish()
    # the writer process: the same samples as records of its ring
    system = _System(plan, nan_at)
    rw = WriterProcess(256 * 1024, publish_bytes=48 * 1024)
    got_error = None
    recorded = 0
    try:
        rw.wait_ready()
        with open(process, "wb") as f:
            rw.open(plan, f)
            next_point = next_scene = plan.start_ns
            for k, i in system.ticks():
                system.set(k, i)
                t = plan.start_ns + k * STEP
                due = False
                if i == 0 and t >= next_point:
                    next_point += plan.point_ns
                    due = True
                if i == 0 and t >= next_scene:
                    next_scene += plan.scene_ns
                    due = True
                try:
                    _record(rw, layout, system, i, t, due)
                    recorded += 1
                    if (k, i) in logs:
                        rw.call("log", t, 3, "ctl", f"a message at tick {k}")
                except RecorderError as e:
                    got_error = str(e)
                    break
            pending = rw.settle()
            if pending is not None:
                got_error = str(pending)
            rw.call("log", plan.stop_ns, 2, "cosim", "run finished")
            messages = rw.finish()
    finally:
        rw.close()
    TAKEN.append((recorded, rw.block_samples))
    return inline, process, messages, error, got_error


def _read(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        msgs = [
            (c.topic, m.log_time, m.publish_time, bytes(m.data))
            for _, c, m in reader.iter_messages(log_time_order=False)
        ]
        summary = reader.get_summary()
    return msgs, summary


def test_blocks_write_the_inline_file_byte_for_byte_across_chunk_boundaries(tmp_path):
    """Chunks of 20 kB close inside the writer's blocks of 48 kB, the flush interval and the
    scene's messages fall inside them too, and /log calls sit between two samples."""
    logs = {(101, 0), (102, 1), (777, 0), (1500, 2)}
    inline, process, messages, error, got_error = _run(tmp_path, 20_000, 2 * NS, logs=logs)
    assert error is None and got_error is None
    ref, ref_summary = _read(inline)
    new, summary = _read(process)
    assert len(ref_summary.chunk_indexes) > 20  # boundaries by size, many inside a block
    recorded, in_blocks = TAKEN[-1]
    assert in_blocks == recorded > 3000  # every sample went through the blocks, none one by one
    assert len(new) == len(ref) == messages
    for i, (a, b) in enumerate(zip(new, ref)):
        assert a == b, f"message {i} differs: {a[:3]} != {b[:3]}"
    assert process.read_bytes() == inline.read_bytes()
    # each /log call is between the samples it was made between
    order = [m[0] for m in new]
    at = [j for j, m in enumerate(new) if m[0] == "/log" and b"tick 777" in m[3]][0]
    assert order[at - 2 : at] == ["/veh/outputs", "/veh/inputs"] and new[at - 1][1] == 777 * STEP
    assert new[at + 1][1] == 778 * STEP
    # every message's time is its sample's, in every chunk
    assert summary.statistics.message_count == messages
    assert sum(c.message_end_time >= c.message_start_time for c in summary.chunk_indexes) == len(summary.chunk_indexes)
    by_topic = {}
    for topic, t, pt, _ in new:
        assert t == pt
        by_topic.setdefault(topic, []).append(t)
    assert by_topic["/veh/outputs"] == [k * STEP for k in range(2001)]
    assert by_topic["/ctl/outputs"] == [k * STEP for k in range(0, 2001, 2)]


def test_a_non_finite_value_inside_a_block_is_refused_after_the_messages_before_it(tmp_path):
    inline, process, messages, error, got_error = _run(tmp_path, 4 * 1024 * 1024, NS, nan_at=(613, 0))
    assert error == 'non-finite value of /veh/outputs field q"uote at t = 0.613 s'
    assert got_error == error
    ref, _ = _read(inline)
    new, _ = _read(process)
    assert len(new) == len(ref) == messages
    veh = [t for topic, t, _, _ in new if topic == "/veh/outputs"]
    assert veh[-1] == 612 * STEP and len(veh) == 613  # everything before the refused value
    assert [t for topic, t, _, _ in new if topic == "/ctl/outputs"][-1] == 612 * STEP
    assert process.read_bytes() == inline.read_bytes()


def test_a_non_finite_input_counts_the_outputs_message_written_before_it(tmp_path):
    """The sample's first channel (outputs) is written before its second (inputs) is refused:
    the count the writer reports is the number of messages in the file."""
    inline, process, messages, error, got_error = _run(tmp_path, 4 * 1024 * 1024, NS, nan_at=(613, 0, "inputs"))
    assert error == got_error == "non-finite value of /veh/inputs field w4 at t = 0.613 s"
    new, _ = _read(process)
    assert len(new) == messages and len(_read(inline)[0]) == messages
    assert [t for topic, t, _, _ in new if topic == "/veh/outputs"][-1] == 613 * STEP
    assert process.read_bytes() == inline.read_bytes()


def test_a_field_name_that_needs_escaping_is_written_as_json(tmp_path):
    inline, process, messages, _, _ = _run(tmp_path, 4 * 1024 * 1024, NS // 10)
    import json

    new, _ = _read(process)
    ctl = [json.loads(d) for topic, _, _, d in new if topic == "/ctl/outputs"]
    veh = [json.loads(d) for topic, _, _, d in new if topic == "/veh/outputs"]
    assert "odd%name" in ctl[0] and 'q"uote' in ctl[0] and ctl[3]["n"] == -6 * 1000003 and ctl[5]["armed"] is True
    assert list(veh[0])[-2:] == ["odd%name", 'q"uote']
    dup = [json.loads(d) for topic, _, _, d in new if topic == "/dup/outputs"]
    assert len(dup) == len(ctl) and list(dup[0]) == ["a", "b"]
    assert process.read_bytes() == inline.read_bytes()


def test_the_chunks_are_compressed_at_the_logs_zstd_level(tmp_path):
    """Both paths compress each chunk at ZSTD_LEVEL (not zstandard's default), each chunk a zstd
    frame that decompresses to its declared size and CRC."""
    import zlib

    import zstandard
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    from cosim.log.mcapwrite import ZSTD_LEVEL

    assert ZSTD_LEVEL == 1
    inline, process, _, _, _ = _run(tmp_path, 50_000, NS // 2)
    for path in (inline, process):
        with open(path, "rb") as f:
            chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
        assert len(chunks) > 3
        other = 0  # chunks zstandard's default level would have written otherwise
        for c in chunks:
            assert c.compression == "zstd"
            data = zstandard.decompress(c.data, max_output_size=c.uncompressed_size)
            assert len(data) == c.uncompressed_size and zlib.crc32(data) == c.uncompressed_crc
            assert zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress(data) == c.data
            other += zstandard.ZstdCompressor(level=3).compress(data) != c.data
        assert other > 3


def test_orjson_writes_numpys_float64_as_it_writes_pythons_float():
    """The blocks encode numpy's float64 (one orjson call per block), the Encoder Python's floats:
    the same text, or the writer process and the inline path would write different logs."""
    import orjson

    rng = np.random.default_rng(3)
    bits = rng.integers(0, 2**64 - 1, 100_000, dtype=np.uint64, endpoint=True)
    values = bits.view(np.float64)
    edges = [0.0, -0.0, 1.0, 1e16, 1e15, 1e-5, 1e-7, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, 0.1]
    values = np.concatenate([edges, -np.array(edges), values[np.isfinite(values)]])
    values = values[: values.size // 4 * 4].reshape(-1, 4)
    assert orjson.dumps(values, option=orjson.OPT_SERIALIZE_NUMPY) == orjson.dumps(values.tolist())


def test_the_c_row_filler_writes_the_python_templates_bytes_and_refuses_what_is_not_its_rows():
    """cosim.log.jsonrows against the template of batch.py, over blocks with every kind of number
    orjson writes (signed zeros, subnormals, 1e300, integral values, 17 digits) and names that
    need escaping; malformed text is refused rather than cut wrongly."""
    import orjson

    from cosim.log import jsonrows
    from cosim.log.batch import _template

    if jsonrows._lib() is None:
        pytest.skip("no C compiler: the Python template is the only path")
    rng = np.random.default_rng(27)
    names = ["x", 'q"uote', "odd%name", "é", "a,b", "c]d"]
    pieces = jsonrows.Pieces(names)
    template = _template(names)
    for _ in range(200):
        n = int(rng.integers(1, 400))
        block = rng.standard_normal((n, len(names))) * 10.0 ** rng.integers(-310, 308, size=len(names))
        block[rng.random(block.shape) < 0.05] = -0.0
        block[rng.random(block.shape) < 0.05] = 5e-324
        block[rng.random(block.shape) < 0.05] = 3.0
        text = orjson.dumps(block, option=orjson.OPT_SERIALIZE_NUMPY)
        expected = [template % tuple(row.split(b",")) for row in text[2:-2].split(b"],[")]
        assert jsonrows.rows(text, n, pieces) == expected
    two = jsonrows.Pieces(["a", "b"])
    assert jsonrows.rows(b"[[1.0,2.0],[3.0,4.5]]", 2, two) == [b'{"a":1.0,"b":2.0}', b'{"a":3.0,"b":4.5}']
    for bad, n in ((b"[[1,2],[3]]", 2), (b"[[1,2],[3,4]", 2), (b"[[1,2],[3,4]]x", 2), (b"[[1,,2]]", 1)):
        with pytest.raises(ValueError, match="not 2 rows|not 1 rows"):
            jsonrows.rows(bad, n, two)
    for bad, n in ((b"[[1,2,3]]", 1), (b"[[1,2]]", 2), (b"[[1,2],[3,4]]", 1)):
        with pytest.raises(ValueError):
            jsonrows.rows(bad, n, two)


def test_without_a_compiler_the_writer_fills_its_rows_in_python_and_the_file_is_the_same(tmp_path, monkeypatch):
    """The writer process with no C compiler and an empty cache (so no row filler): the file is
    still the inline path's byte for byte."""
    monkeypatch.setenv("CC", str(tmp_path / "no-such-compiler"))
    monkeypatch.setenv("COSIM_CACHE_DIR", str(tmp_path / "cache"))
    inline, process, messages, _, _ = _run(tmp_path, 4 * 1024 * 1024, NS // 5)
    assert not list((tmp_path / "cache").glob("cosim_jsonrows-*"))
    assert process.read_bytes() == inline.read_bytes() and messages > 100
