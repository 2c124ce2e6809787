"""The copies between a slave's attributes and the buffers the project's FMI library shares with it.

:meth:`quadfmu.slave.QuadSlave.fmi2_buffers` hands the library one array of doubles and one of
ints indexed by value reference. Inputs the library writes there are taken into the attributes
(a pull) and outputs are written back from the attributes (a push). The library makes both
copies itself, in C, around the slave's ``do_step`` and ``fmi2_sync`` (``fmi2_io_plans``,
``build_fmu/bridge/cosim_fmi2.c``), from :func:`io_plan` plans; the Python plans
(:func:`pull_plan`, :func:`push_runs`) serve where it does not, as in the unit tests of the
slaves, which run without the library.
"""

from __future__ import annotations

import operator
import struct
import sys
from array import array


def pull_plan(pairs, cast):
    """(getter over a buffer, attribute names, cast) for the inputs ``pairs`` of (vr, name)."""
    vrs = [vr for vr, _ in pairs]
    return (operator.itemgetter(*vrs) if vrs else None, [n for _, n in pairs], cast)


def io_plan(triples) -> tuple[tuple[str, ...], bytes]:
    """(names, codes) of (vr, name, kind) triples: a copy the FMI library makes (fmi2_io_plans)."""
    codes = array("i", [x for vr, _, kind in triples for x in (vr, kind)])
    return tuple(sys.intern(n) for _, n, _ in triples), codes.tobytes()


def push_runs(pairs, code: str):
    """(packer, byte offset, getter over the attribute dict) per run of consecutive value references
    of a buffer of struct ``code`` ('d', 'i'): one ``pack_into`` per run, no temporary array."""
    runs, start = [], 0
    size = struct.calcsize(code)
    for i in range(1, len(pairs) + 1):
        if i == len(pairs) or pairs[i][0] != pairs[i - 1][0] + 1:
            names = [n for _, n in pairs[start:i]]
            getter = operator.itemgetter(*names)
            if len(names) == 1:
                getter = (lambda g: lambda d: (g(d),))(getter)
            runs.append((struct.Struct(f"{len(names)}{code}").pack_into, pairs[start][0] * size, getter))
            start = i
    return runs


def python_pull(plan, d: dict) -> None:
    """The inputs into the attribute dict ``d`` by the :func:`pull_plan` of each buffer."""
    for buf, (getter, names, cast) in plan:
        if names:
            values = getter(buf)
            if len(names) == 1:
                values = (values,)
            d.update(zip(names, map(cast, values) if cast is not float else values))


def python_push(runs, reals, ints, d: dict) -> None:
    """The values of ``d`` into the buffers by the :func:`push_runs` of the reals and the ints."""
    real_runs, int_runs = runs
    for pack, offset, getter in real_runs:
        pack(reals, offset, *getter(d))
    for pack, offset, getter in int_runs:
        pack(ints, offset, *getter(d))
