"""The compiled tick loop: ``tickloop.c`` beside this file, built, cached, laid out and driven.

:class:`~cosim.core.loops.TickLoops` is the reference; this module runs the same ticks in C
where nothing of Python is needed (what the C loop does and when it returns is in the header
of ``tickloop.c``; docs/design.md, "The compiled tick loop"). Python keeps what is Python's: the
manipulators (scenario events) before the ticks they act on, the progress observers, the stop
request, the hand-over of the log ring to its writer, a tick whose records need a wrap or a
wait, the final communication point, and turning an FMI status or a non-finite value into the
exception the Python loop raises (:meth:`FmuInstance._check <cosim.core.fmi.FmuInstance._check>`
stays the one place where statuses become exceptions).

Which loop runs (:func:`tick_loop_mode`): ``$COSIM_TICK_LOOP`` or the ``tick_loop`` argument of
:class:`~cosim.core.master.Execution`: ``python``, the reference; ``auto`` (default), the compiled
loop unless an instance has String variables (Python objects) or a manipulator does not say when
it acts (:meth:`~cosim.core.hooks.Manipulator.next_tick`); ``c``, the same, with a warning when it
cannot. Observers that sample in Python sample at the point of the tick where the Python loop
has them sample (the C loop stops there and goes on after them). Without a C compiler, or when
the compile fails, the Python loop runs and says so once per process (a :class:`TickLoopWarning`).

Built like the project's FMI library: the platform's compiler (``$CC``, else ``cc``, else
``gcc``), cached in ``$COSIM_CACHE_DIR`` (else ``~/.cache/quadcopter-cosim``) under the hash of
the source and the command, compiled to a temporary file and renamed into place.
"""

from __future__ import annotations

import ctypes
import math
import os
import warnings
from pathlib import Path

import numpy as np

from cosim.core.hooks import Manipulator, RunInterrupted, _stop_flag, _stop_request
from cosim.core.wiring import NS
from cosim.util.cache import compiled

SOURCE = Path(__file__).resolve().with_name("tickloop.c")
MODES = ("auto", "c", "python")
ENV = "COSIM_TICK_LOOP"
#: Ticks the C loop runs at most before Python looks at signals (C FMUs run no Python in between).
CHUNK = 1000
W_LIMIT, W_STOP, W_PYTHON_TICK, W_ERROR, W_NONFINITE, W_PUBLISH, W_PROGRESS, W_SAMPLES = 1, 2, 4, 8, 16, 32, 64, 128
KINDS = {"Real": 0, "Integer": 1, "Boolean": 2}
KIND_NAMES = ("Real", "Integer", "Boolean")


class TickLoopWarning(UserWarning):
    """The compiled tick loop is not used where it was asked for (the message says why)."""


def tick_loop_mode(mode: str | None = None) -> str:
    """``mode``, else ``$COSIM_TICK_LOOP``, else ``auto`` (ValueError for anything else)."""
    value = mode if mode is not None else (os.environ.get(ENV) or "auto")
    if value not in MODES:
        raise ValueError(f"tick loop {value!r}: expected one of {', '.join(MODES)}")
    return value


# -- build and cache -----------------------------------------------------------------------------


def build() -> Path:
    """The compiled library, from the cache or compiled now; OSError with the reason if it cannot be."""
    return compiled(SOURCE, "cosim_tickloop")


_library: list = []  # [CDLL] once loaded, [None] once it failed (the warning is given once)


def library():
    """The loaded C loop, or None (after one :class:`TickLoopWarning` per process) when it cannot be built."""
    if not _library:
        try:
            lib = ctypes.CDLL(str(build()))  # CDLL: the GIL is released while the loop runs
            lib.cosim_tick_loop_run.argtypes = (ctypes.POINTER(Ctx), ctypes.c_longlong, ctypes.c_longlong)
            lib.cosim_tick_loop_run.restype = ctypes.c_int
            _library.append(lib)
        except OSError as e:
            _library.append(None)
            warnings.warn(f"the compiled tick loop is not available ({e}): the Python loop runs", TickLoopWarning, 2)
    return _library[0]


# -- the layout, as tickloop.c declares it -------------------------------------------------------

_P = ctypes.c_void_p
_LL = ctypes.c_longlong


class Group(ctypes.Structure):
    _fields_ = [("period", _LL), ("count", _LL), ("dst", _P), ("src", _P), ("factor", _P), ("offset", _P)]


class Port(ctypes.Structure):
    _fields_ = [
        ("kind", ctypes.c_int),
        ("call", _P),
        ("component", _P),
        ("vrs", _P),
        ("n", _LL),
        ("values", _P),
        ("bus", _P),
        ("gather", _P),
        ("n_tr", _LL),
        ("tr_idx", _P),
        ("tr_f", _P),
        ("tr_o", _P),
        ("n_groups", _LL),
        ("groups", _P),
    ]


class Copy(ctypes.Structure):
    _fields_ = [("is_int", ctypes.c_int), ("a", _LL), ("b", _LL), ("src", _P)]


class CSlot(ctypes.Structure):
    _fields_ = [
        ("component", _P),
        ("do_step", _P),
        ("step_ns", _LL),
        ("decimation", _LL),
        ("n_outs", _LL),
        ("n_ins", _LL),
        ("outs", _P),
        ("ins", _P),
        ("time", ctypes.c_double),
        ("steps", _LL),
        ("rec_words", _LL),
        ("n_copies", _LL),
        ("copies", _P),
        ("aux", _LL),
    ]


class Ring(ctypes.Structure):
    _fields_ = [
        ("f64", _P),
        ("i64", _P),
        ("words", _LL),
        ("state", _P),
        ("head", _P),
        ("publish_words", _LL),
        ("publish_ns", _LL),
        ("point_ns", _LL),
        ("scene_ns", _LL),
        ("ref_src", _P),
        ("att_src", _P),
        ("ref_idx", _P),
        ("att_idx", _P),
    ]


class Ctx(ctypes.Structure):
    _fields_ = [
        ("n_slots", _LL),
        ("slots", _P),
        ("n_others", _LL),
        ("n_order", _LL),
        ("others", _P),
        ("order", _P),
        ("jacobi", ctypes.c_int),
        ("check_finite", ctypes.c_int),
        ("bus", _P),
        ("n_bus", _LL),
        ("start_ns", _LL),
        ("base_ns", _LL),
        ("progress_every", _LL),
        ("stop", _P),
        ("ring", _P),
        ("clock", _P),
        ("n", _LL),
        ("why", ctypes.c_int),
        ("err_slot", _LL),
        ("err_call", ctypes.c_int),
        ("err_kind", ctypes.c_int),
        ("err_status", ctypes.c_int),
        ("python_samples", ctypes.c_int),
        ("resume", ctypes.c_int),
    ]


def _address(obj) -> int:
    """The address of a ctypes object or numpy array (kept alive by the caller)."""
    if isinstance(obj, np.ndarray):
        return obj.ctypes.data
    return ctypes.addressof(obj)


def _function(f) -> int:
    return ctypes.cast(f, ctypes.c_void_p).value


class _Keep:
    """Everything the C structures point to, kept alive as long as they are."""

    def __init__(self):
        self.items: list = []

    def array(self, values, dtype) -> int:
        a = np.ascontiguousarray(np.asarray(values, dtype=dtype))
        if a.size == 0:
            return 0
        self.items.append(a)
        return a.ctypes.data

    def structs(self, cls, items: list) -> int:
        if not items:
            return 0
        arr = (cls * len(items))(*items)
        self.items.append(arr)
        return ctypes.addressof(arr)


def split_samplers(ex, samplers) -> tuple:
    """(the hand-over of the recorder whose samples the C loop makes, or None; the samplers that
    sample in Python).

    The C loop samples for a recorder beside samplers that only read (``reads_only``: the run's
    metrics and figures); beside any other, every sampler samples in Python in its order (an
    observer may hand the next one a changed value)."""
    recorders = [s for s in samplers if getattr(s, "c_sampler", None) is not None]
    if len(recorders) == 1 and all(getattr(s, "reads_only", False) for s in samplers if s is not recorders[0]):
        handover = recorders[0].c_sampler(ex)
        if handover is not None:
            return handover, [s for s in samplers if s is not recorders[0]]
    return None, list(samplers)


def supported(ex, samplers) -> str | None:
    """Why the C loop cannot serve this run (None when it can)."""
    for s in ex.slots:
        if any(p.type == "String" for p in s.other_inputs + s.other_outputs):
            return f"instance {s.name!r} has String variables (Python objects)"
    for m in ex.manipulators:
        if type(m).next_tick is Manipulator.next_tick:
            return f"manipulator {type(m).__name__} does not say when it acts (next_tick)"
    return None


def _port(keep: _Keep, inst, batch, *, kind: str, call, bus=None, gather=None, transform=None, groups=()) -> Port:
    p = Port(kind=KINDS[kind], call=_function(call), component=inst._component, vrs=ctypes.addressof(batch.vrs))
    p.n = batch.n
    p.values = ctypes.addressof(batch.values)
    if bus is not None:
        p.bus = _address(bus)
        p.gather = keep.array(gather, np.intp)
    if transform is not None:
        idx, factor, offset = transform
        p.n_tr = len(idx)
        p.tr_idx, p.tr_f, p.tr_o = keep.array(idx, np.intp), keep.array(factor, float), keep.array(offset, float)
    made = []
    for g in groups:
        period, dst, src = g[0], g[1], g[2]
        scale = g[3] if len(g) > 3 else None
        gr = Group(period=period, count=len(dst), dst=keep.array(dst, np.intp), src=keep.array(src, np.intp))
        if scale is not None:
            gr.factor, gr.offset = keep.array(scale[0], float), keep.array(scale[1], float)
        made.append(gr)
    p.n_groups = len(made)
    p.groups = keep.structs(Group, made)
    return p


def _slot(keep: _Keep, s, record, buses) -> CSlot:
    inst = s.instance
    outs = []
    if s.out_batch.n:
        outs.append(_port(keep, inst, s.out_batch, kind="Real", call=inst._get["Real"]))
    for p in s.other_outputs:
        outs.append(_port(keep, inst, p.batch, kind=p.type, call=inst._get[p.type]))
    ins = []
    if s.in_batch.n:
        ins.append(
            _port(
                keep,
                inst,
                s.in_batch,
                kind="Real",
                call=inst._set["Real"],
                bus=buses["Real"],
                gather=s.gather,
                transform=s.transform,
                groups=s.groups,
            )
        )
    for p in s.other_inputs:
        call, bus = inst._set[p.type], buses[p.type]
        ins.append(_port(keep, inst, p.batch, kind=p.type, call=call, bus=bus, gather=p.gather, groups=p.groups))
    c = CSlot(component=inst._component, do_step=_function(inst._do_step), step_ns=s.step_ns, decimation=s.decimation)
    c.n_outs, c.outs = len(outs), keep.structs(Port, outs)
    c.n_ins, c.ins = len(ins), keep.structs(Port, ins)
    c.time = inst.time if inst.time is not None else 0.0
    c.aux = -1
    if record is not None:
        words, copies, aux = record
        made = [Copy(is_int=int(is_int), a=a, b=b, src=_address(src)) for is_int, a, b, src in copies]
        for _, _, _, src in copies:
            keep.items.append(src)
        c.rec_words, c.n_copies, c.copies, c.aux = words, len(made), keep.structs(Copy, made), aux
    return c


class CompiledLoop:
    """One execution's ticks in C (module docstring); :meth:`run` replaces the Python tick loop."""

    def __init__(self, lib, ex, samplers, progress):
        self.lib, self.ex, self.progress = lib, ex, progress
        keep = self._keep = _Keep()
        self.ring, self.python_samplers = split_samplers(ex, samplers)
        period = math.lcm(*(s.decimation for s in ex.slots))  # the active instances of each tick phase
        self.active = [[s for s in ex.slots if n % s.decimation == 0] for n in range(period)]
        bus = ex.bus
        records = self.ring.records if self.ring is not None else [None] * len(ex.slots)
        self.slots = (CSlot * len(ex.slots))(*[_slot(keep, s, r, ex.buses) for s, r in zip(ex.slots, records)])
        others = [s.index for s in ex.slots if not s.feedthrough]
        order = [s.index for s in ex.order]
        self.clock = np.zeros(1, dtype=np.int64)
        ctx = self.ctx = Ctx(n_slots=len(ex.slots), slots=ctypes.addressof(self.slots))
        ctx.n_others, ctx.others = len(others), keep.array(others, np.int64)
        ctx.n_order, ctx.order = len(order), keep.array(order, np.int64)
        ctx.jacobi = int(ex.coupling.value == "jacobi")
        ctx.check_finite = int(bool(ex.check_finite))
        ctx.bus, ctx.n_bus = (bus.ctypes.data if bus.size else 0), bus.size
        ctx.start_ns, ctx.base_ns = ex.start_ns, ex.base_ns
        ctx.progress_every = max(1, round(ex.progress_interval * NS / ex.base_ns)) if progress else 0
        ctx.stop = ctypes.addressof(_stop_flag)
        ctx.clock = self.clock.ctypes.data
        ctx.python_samples = int(bool(self.python_samplers))
        if self.ring is not None:
            self._ring_struct = self.ring.struct()
            ctx.ring = ctypes.addressof(self._ring_struct)
        self.c_ticks = 0
        self.python_ticks = 0

    def run(self, tick) -> None:
        """Ticks 0 to the last before the stop time; ``tick(n, t_ns)`` is the Python loop's body."""
        ex, ctx, run = self.ex, self.ctx, self.lib.cosim_tick_loop_run
        start, base = ex.start_ns, ex.base_ns
        n_ticks = (ex.stop_ns - start) // base
        manip = ex.manipulators
        due = [m.next_tick(ex, 0) for m in manip]
        n = 0
        while n < n_ticks:
            t_ns = start + n * base
            ex.time_ns = t_ns
            if _stop_request:
                raise RunInterrupted(_stop_request[-1], (t_ns - start) / NS)
            if manip:
                for k, m in enumerate(manip):
                    if due[k] is not None and due[k] <= n:
                        m.before_tick(ex, n, t_ns)
                        due[k] = m.next_tick(ex, n + 1)
            limit = self._limit = min([n_ticks, n + CHUNK] + [d for d in due if d is not None and d > n])
            for s, c in zip(ex.slots, self.slots):  # a tick Python ran moved them
                c.time = s.instance.time if s.instance.time is not None else c.time
            ring = self.ring
            if ring is not None:
                ring.to_c()
            ex._clock = self.clock
            try:
                why = run(ctypes.byref(ctx), n, limit)
                while why & W_SAMPLES:  # the observers that sample in Python, where the Python loop does
                    if why & W_PUBLISH:  # the ring's records of this instant are in: hand them over
                        self._publish_inside_tick()
                    why = self._samples(ctx.n)
            finally:
                ex._clock = None
                self._from_c()
            done = ctx.n
            self.c_ticks += done - n
            if why & (W_ERROR | W_NONFINITE):
                ex.time_ns = start + done * base
                self._raise(why, done)
            if why & W_PYTHON_TICK:
                ex.time_ns = t_ns = start + done * base
                tick(done, t_ns)
                self.python_ticks += 1
                self._advanced(done, t_ns)
                n = done + 1
                continue
            if why & (W_PUBLISH | W_PROGRESS):
                ex.time_ns = t_ns = start + (done - 1) * base
                if why & W_PUBLISH:
                    ring.publish()
                if why & W_PROGRESS:
                    for o in self.progress:
                        o.advanced(ex, t_ns)
            n = done
        ex.time_ns = ex.stop_ns

    def _samples(self, n: int) -> int:
        """Python's samples of tick ``n`` (the C loop stopped before its steps), then the C loop again."""
        ex, active = self.ex, self.active
        t_ns = ex.start_ns + n * ex.base_ns
        for s in active[n % len(active)]:
            for o in self.python_samplers:
                o.sample(ex, s, t_ns)
        self.ctx.resume = 1
        return self.lib.cosim_tick_loop_run(ctypes.byref(self.ctx), n, self._limit)

    def _publish_inside_tick(self) -> None:
        """The ring handed over between a tick's samples and its steps, as the recorder does when
        it samples in Python (its positions taken from the C loop and given back)."""
        with self.ring.python_side():
            self.ring.publish()

    def _advanced(self, n: int, t_ns: int) -> None:
        if self.progress and n % self.ctx.progress_every == 0:
            for o in self.progress:
                o.advanced(self.ex, t_ns)

    def _from_c(self) -> None:
        """What the C loop changed that Python reads: step counts, instance times, the ring."""
        for s, c in zip(self.ex.slots, self.slots):
            s.steps += c.steps
            c.steps = 0
            s.instance.time = c.time
        if self.ring is not None:
            self.ring.from_c()

    def _raise(self, why: int, n: int) -> None:
        """The exception the Python loop raises at this point of tick ``n``."""
        ex, ctx = self.ex, self.ctx
        if why & W_NONFINITE:
            ex._check_bus(ex.start_ns + n * ex.base_ns)
            raise AssertionError("the C loop found a non-finite output the Python check does not")  # pragma: no cover
        s = ex.slots[ctx.err_slot]
        inst, status = s.instance, ctx.err_status
        if ctx.err_call == 3:  # fmi2DoStep: the instance's own handling (Discard asks how far it got)
            if status == 2:
                inst._discarded()
            inst._check(status, "fmi2DoStep")
        verb = "Get" if ctx.err_call == 1 else "Set"
        inst._check(status, f"fmi2{verb}{KIND_NAMES[ctx.err_kind]}")
        raise AssertionError(f"FMI status {status} did not raise")  # pragma: no cover


def compiled_loop(ex, samplers, progress, mode: str):
    """The :class:`CompiledLoop` for this run, or None where the Python loop runs (module docstring)."""
    if mode == "python":
        return None
    reason = supported(ex, samplers)
    if reason is not None:
        if mode == "c":
            warnings.warn(f"the compiled tick loop cannot run this: {reason}; the Python loop runs", TickLoopWarning, 3)
        return None
    lib = library()
    if lib is None:
        return None
    return CompiledLoop(lib, ex, samplers, progress)
