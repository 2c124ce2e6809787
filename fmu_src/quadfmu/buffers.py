"""The copies between a slave's attributes and the buffers the project's FMI library shares with it.

:meth:`quadfmu.slave.QuadSlave.fmi2_buffers` hands the library one array of doubles and one of
ints indexed by value reference. Inputs the library writes there are taken into the attributes
(a pull) and outputs are written back from the attributes (a push), each by a plan made once
(:func:`io_plan`: the names and a byte string of (value reference, kind) pairs). The library
makes both copies itself, in C, around the slave's ``do_step`` and ``fmi2_sync``
(``fmi2_io_plans``, ``build_fmu/bridge/cosim_fmi2.c``); :func:`python_pull` and
:func:`python_push` make the same copies from the same plans where it does not, as in the unit
tests of the slaves, which run without the library.
"""

from __future__ import annotations

import sys
from array import array

REAL, INTEGER, BOOLEAN = 1, 2, 3  # the kinds of a plan, as the library's buffer protocol numbers them


def io_plan(triples) -> tuple[tuple[str, ...], bytes]:
    """(names, codes) of (vr, name, kind) triples: a copy the FMI library makes (fmi2_io_plans)."""
    codes = array("i", [x for vr, _, kind in triples for x in (vr, kind)])
    return tuple(sys.intern(n) for _, n, _ in triples), codes.tobytes()


def _entries(plan):
    names, codes = plan
    pairs = array("i")
    pairs.frombytes(codes)
    return zip(names, pairs[0::2], pairs[1::2])


def python_pull(plan, reals, ints, d: dict) -> None:
    """The inputs of ``plan`` from the buffers into the attribute dict ``d``, typed by their kind."""
    for name, vr, kind in _entries(plan):
        d[name] = reals[vr] if kind == REAL else ints[vr] if kind == INTEGER else ints[vr] != 0


def python_push(plan, reals, ints, d: dict) -> None:
    """The values of ``plan`` from ``d`` into the buffers (an int beyond a C int: OverflowError)."""
    for name, vr, kind in _entries(plan):
        if kind == REAL:
            reals[vr] = d[name]
        else:
            ints[vr] = d[name]
