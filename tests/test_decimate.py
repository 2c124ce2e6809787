"""cosim.log.decimate.Envelope against a brute-force envelope of the same samples."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.log.decimate import Envelope


def _brute(t, v, cols):
    """(shift, {bucket: (first t, last t, min per key, max per key)}) of every sample."""
    p = 0
    while int(t.max()) >> p >= cols:
        p += 1
    b = t >> p
    out = {}
    for bb in np.unique(b):
        s = b == bb
        out[int(bb)] = (t[s][0], t[s][-1], np.nanmin(v[s], axis=0), np.nanmax(v[s], axis=0))
    return p, out


@pytest.mark.parametrize("seed", range(6))
def test_envelope_keeps_first_last_min_max_of_every_bucket_in_any_batching(seed):
    rng = np.random.default_rng(seed)
    n, cols, keys = int(rng.integers(500, 30_000)), int(rng.choice([2, 16, 128])), int(rng.integers(1, 4))
    t = np.cumsum(rng.integers(1, 5000, n)).astype(np.int64)
    v = rng.normal(size=(n, keys))
    v[rng.integers(0, n, 20), 0] = 1e3  # spikes, one sample wide
    v[rng.random((n, keys)) < 0.02] = np.nan
    env = Envelope(keys, cols)
    parts = np.split(np.arange(n), np.sort(rng.integers(0, n, 7)))
    rng.shuffle(parts)  # batches out of time order too
    for part in parts:
        env.add(t[part], v[part])
    kt, kv = env.result()
    p, buckets = _brute(t, v, cols)
    assert env.shift == p and env.count == n
    assert len(kt) <= (2 + 2 * keys) * cols and env.held() <= (2 + 2 * keys) * cols
    row = {int(x): i for i, x in enumerate(t)}
    np.testing.assert_array_equal(kv, v[[row[int(x)] for x in kt]])  # kept samples are samples
    kb = kt >> p
    for b, (first, last, lo, hi) in buckets.items():
        mine = kv[kb == b]
        assert first in kt and last in kt
        np.testing.assert_array_equal(np.nanmin(mine, axis=0), lo)
        np.testing.assert_array_equal(np.nanmax(mine, axis=0), hi)
    assert 1e3 in kv[:, 0]  # the spikes stay


def test_envelope_holds_a_bounded_number_of_samples_whatever_the_length():
    held = []
    for n in (10_000, 1_000_000):
        env = Envelope(1, 64)
        t = np.arange(n, dtype=np.int64) * 1_000_000  # 1 kHz
        for start in range(0, n, 4096):
            env.add(t[start : start + 4096], np.sin(t[start : start + 4096] / 1e8))
        held.append(env.held())  # storage slots in use (a sample both first and min fills two)
        assert len(env.result()[0]) <= env.held() <= 4 * 64
        # the buckets widened instead: between half of them and all of them are in use
        assert 32 <= len(np.unique(env.result()[0] >> env.shift)) <= 64
    assert max(held) <= 4 * 64  # a hundred times the samples, the same bound
