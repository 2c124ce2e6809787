"""Decimation of time series to what a figure can show, in memory independent of their length.

A figure's axis is a few hundred to a thousand pixels wide; a simulated hour of a 1 kHz plant
is 3.6 million samples. :class:`Envelope` keeps, for each of ``columns`` equal time intervals
("buckets", one or two per pixel column), the samples with the earliest and latest time and,
for each key, the samples with the smallest and largest value (the "M4" rule: first, last, min,
max per pixel column). Drawn as a line through these samples in time order, the figure is the
same as the line through every sample at that width: every peak and every trough stays, the
line enters and leaves each column where the full line does.

Buckets start at time 0 and are ``2**p`` nanoseconds wide, ``p`` the smallest with every time
seen below ``columns * 2**p``: the width doubles (pairs of buckets merge) as time grows, so
nothing needs the length of the run in advance. The merge of two buckets is exact (the first of
the union is the earlier first, its min the smaller min, ties to the earlier sample), so the
result depends only on the samples, not on the order or the batches they came in:

- at most ``(2 + 2 k) * columns`` samples are kept per trace (k keys: 1 for a time series, 3
  for a path in space), whatever the length of the input;
- in every bucket of the final width, the kept samples include the bucket's first and last
  sample and a sample with its minimum and its maximum of each key (NaN only where every value
  of the bucket is NaN);
- every kept sample is an input sample (its time and all its values), none is invented.
"""

from __future__ import annotations

import numpy as np

__all__ = ["COLUMNS", "Envelope"]

#: Buckets per trace: about twice the widest axis of the figures in pixels (9 in at 120 dpi).
COLUMNS = 2048

_EMPTY = np.iinfo(np.int64).min


class Envelope:
    """First, last, min and max of each key per time bucket of a stream of samples.

    Parameters
    ----------
    keys : int
        Values per sample (columns of the arrays given to :meth:`add`).
    columns : int
        Buckets kept (even, at least 2).
    """

    def __init__(self, keys: int = 1, columns: int = COLUMNS):
        if columns < 2 or columns % 2:
            raise ValueError(f"columns must be even and at least 2, got {columns}")
        self.keys = keys
        self.columns = columns
        self.shift = 0  # bucket width 2**shift ns
        self.count = 0  # samples seen
        # criteria: 0 first, 1 last, 2 + 2j min of key j, 3 + 2j max of key j
        n = 2 + 2 * keys
        self._t = np.full((n, columns), _EMPTY, dtype=np.int64)
        self._v = np.full((n, columns, keys), np.nan)

    @property
    def criteria(self) -> int:
        return self._t.shape[0]

    def add(self, t_ns: np.ndarray, values: np.ndarray) -> None:
        """Add samples: times [ns] (int64, >= 0) and values (shape ``(len(t_ns), keys)``)."""
        t = np.asarray(t_ns, dtype=np.int64)
        v = np.asarray(values, dtype=np.float64).reshape(len(t), self.keys)
        m = len(t)
        if m == 0:
            return
        self.count += m
        if m > 1 and np.any(t[1:] < t[:-1]):
            order = np.argsort(t, kind="stable")
            t, v = t[order], v[order]
        t = np.maximum(t, 0)
        if self.count == m:  # nothing kept yet: the width the first samples need, without merging
            while int(t[-1]) >> self.shift >= self.columns:
                self.shift += 1
        while int(t[-1]) >> self.shift >= self.columns:
            self._merge()
        b = t >> self.shift
        starts = np.flatnonzero(np.r_[True, b[1:] != b[:-1]])
        ends = np.r_[starts[1:], m]
        buckets = b[starts]
        picks = [starts, ends - 1]
        where = np.arange(m)
        sizes = ends - starts
        for j in range(self.keys):
            col = v[:, j]
            for reduce in (np.fmin, np.fmax):
                extreme = reduce.reduceat(col, starts)
                pos = np.where(col == np.repeat(extreme, sizes), where, m)
                first = np.minimum.reduceat(pos, starts)
                picks.append(np.where(first == m, starts, first))  # all NaN: any sample (NaN)
        for c, idx in enumerate(picks):
            self._offer(c, buckets, t[idx], v[idx])

    def _better(self, c: int, t_new, v_new, t_old, v_old) -> np.ndarray:
        """Where the candidate (new) beats the kept sample (old) for criterion c."""
        empty = t_old == _EMPTY
        if c == 0:
            return empty | ((t_new != _EMPTY) & (t_new < t_old))
        if c == 1:
            return empty | (t_new > t_old)
        j = (c - 2) // 2
        a, o = v_new[..., j], v_old[..., j]
        with np.errstate(invalid="ignore"):
            strictly = a < o if c % 2 == 0 else a > o
            tie = (a == o) & (t_new < t_old)
        nan_old = np.isnan(o) & ~np.isnan(a)
        return (t_new != _EMPTY) & (empty | strictly | tie | nan_old)

    def _offer(self, c: int, buckets: np.ndarray, t_new: np.ndarray, v_new: np.ndarray) -> None:
        t_old, v_old = self._t[c, buckets], self._v[c, buckets]
        take = self._better(c, t_new, v_new, t_old, v_old)
        self._t[c, buckets[take]] = t_new[take]
        self._v[c, buckets[take]] = v_new[take]

    def _merge(self) -> None:
        """Double the bucket width: bucket i takes the better of old buckets 2i and 2i + 1."""
        half = self.columns // 2
        t = np.full_like(self._t, _EMPTY)
        v = np.full_like(self._v, np.nan)
        for c in range(self.criteria):
            ta, tb = self._t[c, 0::2], self._t[c, 1::2]
            va, vb = self._v[c, 0::2], self._v[c, 1::2]
            take = self._better(c, tb, vb, ta, va)
            t[c, :half] = np.where(take, tb, ta)
            v[c, :half] = np.where(take[:, None], vb, va)
        self._t, self._v = t, v
        self.shift += 1

    def held(self) -> int:
        """Samples held now (bounded by ``criteria * columns``)."""
        return int(np.count_nonzero(self._t != _EMPTY))

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """The kept samples in time order: times [ns] (int64) and values ``(n, keys)``."""
        t = self._t.reshape(-1)
        v = self._v.reshape(-1, self.keys)
        keep = t != _EMPTY
        t, v = t[keep], v[keep]
        t, first = np.unique(t, return_index=True)  # sorted; one sample picked twice is kept once
        return t, v[first]
