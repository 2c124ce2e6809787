"""The messages of a block of samples from one JSON array of its rows, in C (``jsonrows.c``).

The writer process encodes a channel's block with one ``orjson.dumps`` of its 2-D array and
then needs one message per row: ``{"name":value,...}``. Cutting each row at its commas and
filling a ``%s`` template in Python costs about 8 us per row of 64 fields, four times the
encoding itself; :func:`rows` does the same in C in a fraction of that. The C library is built
and cached like the compiled tick loop (:func:`cosim.util.cache.compiled`); without a compiler
:func:`rows` answers None and the caller fills its template in Python, which gives the same
bytes (tests/test_logbatch.py compares them).
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np
import orjson

SOURCE = Path(__file__).resolve().with_name("jsonrows.c")

_library: list = []  # [CDLL], or [None] once it could not be built


def _lib():
    if not _library:
        try:
            from cosim.util.cache import compiled

            lib = ctypes.CDLL(str(compiled(SOURCE, "cosim_jsonrows")))
            f = lib.cosim_json_rows
            f.argtypes = [ctypes.c_char_p, ctypes.c_longlong, ctypes.c_longlong, ctypes.c_longlong]
            f.argtypes += [ctypes.c_char_p, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_longlong, ctypes.c_void_p]
            f.restype = ctypes.c_longlong
            _library.append(lib)
        except OSError:
            _library.append(None)
    return _library[0]


class Pieces:
    """A channel's message around its values: ``{"name_0":``, ``,"name_k":``, ..., ``}``."""

    __slots__ = ("data", "ends", "size", "n")

    def __init__(self, names: list[str]):
        parts = [(b"{" if k == 0 else b",") + orjson.dumps(n) + b":" for k, n in enumerate(names)] + [b"}"]
        self.data = b"".join(parts)
        self.ends = np.cumsum([len(p) for p in parts]).astype(np.int64)
        self.size = len(self.data)
        self.n = len(names)


class _Scratch:
    """The output buffer and the rows' ends, kept between calls: a fresh buffer of a few
    megabytes per block (zeroed, its pages faulted in) cost three times the filling itself."""

    def __init__(self):
        self.buf, self.addr, self.ends = bytearray(0), 0, np.empty(0, dtype=np.int64)

    def fit(self, size: int, n_rows: int) -> None:
        if size > len(self.buf):
            self.buf = bytearray(max(size, 2 * len(self.buf)))
            self.addr = ctypes.addressof(ctypes.c_char.from_buffer(self.buf))
        if n_rows > self.ends.size:
            self.ends = np.empty(max(n_rows, 2 * self.ends.size), dtype=np.int64)


_scratch = _Scratch()


def rows(text: bytes, n_rows: int, pieces: Pieces) -> list[bytes] | None:
    """The ``n_rows`` messages of ``text`` (orjson's ``[[...],...]`` of the block), or None when
    the C library is not there."""
    lib = _lib()
    if lib is None:
        return None
    cap = len(text) + n_rows * pieces.size
    sc = _scratch
    sc.fit(cap, n_rows)
    total = lib.cosim_json_rows(
        text, len(text), n_rows, pieces.n, pieces.data, pieces.ends.ctypes.data, sc.addr, cap, sc.ends.ctypes.data
    )
    if total < 0:
        raise ValueError(f"a block's JSON is not {n_rows} rows of {pieces.n} numbers")
    data = bytes(memoryview(sc.buf)[:total])
    e = sc.ends[:n_rows].tolist()
    return [data[a:b] for a, b in zip([0, *e[:-1]], e)]
