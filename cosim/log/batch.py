"""The writer process's samples in blocks: every sample record between two ``/log`` calls (or
hand-overs) of the ring encoded at once, in the order and with the bytes the
:class:`~cosim.log.encoder.Encoder` writes them one by one.

Per instance, the records' values are gathered as one 2-D array per channel and checked for NaN
and infinities as a block. A channel of Real fields is then one ``orjson.dumps`` of that array
(orjson writes a float64 of numpy as it writes a Python float: tests/test_logbatch.py checks it),
split into rows and values, each row put into a template of the message with the field names
encoded once (in C, :mod:`cosim.log.jsonrows`; in Python, with the same bytes, without a
compiler): orjson's cost is mostly per call, so one call per block instead of one per
message halves the encoding. A channel with Integer or Boolean fields is a dict and a
``dumps`` per message, as in the Encoder. The messages are appended to the chunk in record
order, a block's at once (:meth:`add_messages <cosim.log.mcapwrite.fast_writer>`: one write per
chunk, the index entries per channel as one ``extend``); at each sample after which the Encoder
has more to do (the scene's messages, the end of a chunk by the flush interval) the Encoder
does it as for a single sample, its messages joining the block's in their place.
A block with a non-finite value is left to the Encoder record by record (:meth:`Blocks.take`
says so), so that its error is raised at the same message with everything before it written;
so is one whose times go back, since the block's flush and scene points are found by a binary
search over its times.
"""

from __future__ import annotations

import numpy as np
import orjson

from cosim.log import jsonrows


def _template(names: list[str]) -> bytes | None:
    """``{"name":%s,...}``: a message whose ``%s`` take its encoded values, the names encoded
    once; None when names repeat (a dict keeps the last: the Encoder's way is taken then)."""
    if len(set(names)) != len(names):
        return None
    return b"{" + b",".join(orjson.dumps(n).replace(b"%", b"%%") + b":%s" for n in names) + b"}"


class _Channel:
    """One channel of an instance, as the ring holds its values: the Real fields' words of a
    record, then the other ports' (words, whether Boolean)."""

    __slots__ = ("id", "names", "real", "others", "template", "pieces")

    def __init__(self, ch, real: tuple[int, int], others: list[tuple[int, int, bool]]):
        self.id, self.names = ch.id, ch.names
        self.real, self.others = real, others
        self.template = None if others else _template(ch.names)
        self.pieces = jsonrows.Pieces(ch.names) if self.template is not None else None

    def encode(self, f64: np.ndarray, i64: np.ndarray, rows: np.ndarray) -> list[bytes] | None:
        """The JSON of the records at word offsets ``rows``; None if a Real value is not finite."""
        a, b = self.real
        block = f64[rows[:, None] + np.arange(a, b)]
        if not np.isfinite(block).all():
            return None
        template = self.template
        if template is not None:  # the block's numbers in one call, the rows into the template
            text = orjson.dumps(block, option=orjson.OPT_SERIALIZE_NUMPY)
            made = jsonrows.rows(text, len(rows), self.pieces)  # in C; None without a compiler
            if made is not None:
                return made
            return [template % tuple(row.split(b",")) for row in text[2:-2].split(b"],[")]
        values = block.tolist()
        for a, b, is_bool in self.others:
            part = i64[rows[:, None] + np.arange(a, b)]
            values = [v + o for v, o in zip(values, ((part != 0) if is_bool else part).tolist())]
        names = self.names
        return [orjson.dumps(dict(zip(names, v))) for v in values]


class Blocks:
    """The samples of a block of the ring into an :class:`~cosim.log.encoder.Encoder` writing
    through a :func:`~cosim.log.mcapwrite.fast_writer` (module docstring).

    ``layout`` is :func:`~cosim.log.protocol.record_layout` of the Encoder's plan, ``f64`` and
    ``i64`` the ring's words, ``local`` per instance the buffer of a record that the Encoder's
    arrays view (a sample the Encoder finishes itself is copied there first).
    """

    def __init__(self, enc, layout, f64: np.ndarray, i64: np.ndarray, local: list[np.ndarray]):
        self.enc, self.f64, self.i64, self.local = enc, f64, i64, local
        self.lengths = [n for n, _, _ in layout]
        self.channels: list[list[_Channel]] = []
        for spec, (_, parts, _), opened in zip(enc.plan.slots, layout, enc._by_slot):
            k = 2 + len(spec.outputs_ports)
            others = {"outputs": parts[2:k], "inputs": parts[k:]}
            real = {"outputs": parts[0][:2], "inputs": parts[1][:2]}
            opened = iter(opened)
            chans = []
            for kind in ("outputs", "inputs"):
                if spec.fields(kind):
                    ch = next(opened)[0]
                    kinds = [(a, b, t == "Boolean") for (a, b, _), (t, _) in zip(others[kind], spec.ports(kind))]
                    chans.append(_Channel(ch, real[kind], kinds))
            self.channels.append(chans)
        self.counts = np.array([len(c) for c in self.channels], dtype=np.int64)

    def take(self, locs: list[int], tags: list[int]) -> bool:
        """The samples at word offsets ``locs`` of instances ``tags``, in that order; False (and
        nothing written) when the block must go through the Encoder record by record."""
        locs_a = np.asarray(locs, dtype=np.intp)
        tags_a = np.asarray(tags, dtype=np.intp)
        times = self.i64[locs_a]
        if times.size > 1 and (np.diff(times) < 0).any():
            return False
        counts = self.counts[tags_a]
        first = np.cumsum(counts) - counts  # each record's first message
        datas = np.empty(int(counts.sum()), dtype=object)
        ids = np.empty(datas.size, dtype=np.int64)
        for i, chans in enumerate(self.channels):
            sel = np.flatnonzero(tags_a == i)
            if not sel.size:
                continue
            rows = locs_a[sel]
            for c, ch in enumerate(chans):
                encoded = ch.encode(self.f64, self.i64, rows)
                if encoded is None:
                    return False
                datas[first[sel] + c] = encoded
                ids[first[sel] + c] = ch.id
        rel = np.repeat(times - self.enc.start_ns, counts)
        self._write(tags_a, times, counts, first, ids, rel, datas.tolist(), locs_a)
        return True

    def _write(self, tags, times, counts, first, ids, rel, datas, locs) -> None:
        """The messages in record order; at each sample the Encoder has more to do after (the
        scene's messages, a flush), it does that, its messages joining the same run."""
        enc = self.enc
        run = enc.w = _Run(enc.w)
        try:
            vehicle = enc._vehicle
            vrec = np.flatnonzero(tags == vehicle) if vehicle >= 0 else np.empty(0, dtype=np.intp)
            vtimes = times[vrec]
            n = len(tags)
            j = 0
            while j < n:
                flush_at, scene_at = enc.due()
                e = max(j, int(np.searchsorted(times, flush_at)))
                if scene_at is not None:
                    m = max(int(np.searchsorted(vrec, j)), int(np.searchsorted(vtimes, scene_at)))
                    if m < vrec.size and vrec[m] < e:
                        e = int(vrec[m])
                end = min(e + 1, n)
                s, t = int(first[j]), int(first[end - 1] + counts[end - 1])
                if t > s:
                    run.extend(ids[s:t], rel[s:t], datas[s:t])
                    enc.messages += t - s
                if e < n:
                    i = int(tags[e])
                    loc = int(locs[e])
                    self.local[i][:] = self.f64[loc : loc + self.lengths[i]]
                    enc.after_sample(i, int(times[e]))
                j = end
        finally:
            enc.w = run.w
            run.drain()


class _Run:
    """The Encoder's writer while a block is written: its messages are collected and handed to
    the writer's ``add_messages`` at once, before a flush and at the block's end."""

    def __init__(self, w):
        self.w = w
        self.ids: list[np.ndarray] = []
        self.times: list[np.ndarray] = []
        self.datas: list[bytes] = []

    def extend(self, ids: np.ndarray, times: np.ndarray, datas: list[bytes]) -> None:
        self.ids.append(ids)
        self.times.append(times)
        self.datas += datas

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int) -> None:
        self.extend(np.array([channel_id], dtype=np.int64), np.array([log_time], dtype=np.int64), [data])

    def drain(self) -> None:
        if self.datas:
            ids, times, datas = np.concatenate(self.ids), np.concatenate(self.times), self.datas
            self.ids, self.times, self.datas = [], [], []
            self.w.add_messages(ids, times, datas)

    def flush(self) -> None:
        self.drain()
        self.w.flush()

    def __getattr__(self, name):  # register_schema, register_channel: the writer's own
        return getattr(self.w, name)
