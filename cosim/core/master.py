"""The multi-rate master algorithm: integer-nanosecond time, decimation, two coupling modes.

An :class:`Execution` runs one :class:`~cosim.core.system.System`. Its life cycle::

    Execution(system, coupling=..., ...)   load FMUs, instantiate, resolve value references once
    initialize()                           setup experiment, parameters, initial values
    run()                                  ticks until the stop time; observers watch
    close()                                terminate and free every instance (always; also on error)

or simply ``with Execution(...) as ex: ex.run()``.

Time
----
Time is an integer count of nanoseconds. The base step is the greatest common divisor of the
component steps (or the system's FixedStepAlgorithm base step); component i steps when the tick
count is a multiple of its decimation factor d_i, from t = t0 + n * base. Float time is never
accumulated.

Communication points and what is recorded
-----------------------------------------
At each of its communication points t, an instance is *sampled*: the observers see the inputs
in effect for its step from t and its outputs at t. Over a run of N steps an instance is sampled
N + 1 times (t0 up to and including the stop time; the last sample has no step after it).

Coupling
--------
``gauss-seidel`` (default): at a tick, instances whose outputs depend directly on their inputs
(declared in ModelStructure/Outputs) are evaluated in dependency order, each reading its inputs
from the values of this instant; then the others read theirs; then all step. A sampled-data
controller therefore acts on the measurement of the same instant, as in the paper's
continuous-time loop: no artificial delay. This is the default because it is what the paper's
design assumes and what the continuous-time reference solution is.

``jacobi``: libcosim's fixed-step rule. All active instances step from the same time with the
inputs they hold; each reads its outputs after its step; a connection transfers its value at a
tick that is a multiple of the lcm of its source's and target's decimation factors. Every
instance then sees its producers one step late, as a real distributed computer would.

Values move in batches: per instance and FMI type one get of all its connected and recorded
outputs and one set of all its connected inputs, value references resolved once, buffers
preallocated. Between a producer's steps its outputs are held (zero-order hold).

Types
-----
Every FMI 2 type moves: Real on a float64 bus, Integer (Enumerations included: they are
fmi2Integer) and Boolean on int32 buses, String as ``str`` objects. A connection joins two
variables of the same type (an Enumeration may feed an Integer and the reverse); an SSP
``ssc:LinearTransformation`` is applied on Real connections, and a transformation the master
cannot apply is a configuration error. Parameter and start values (scenario, ``--set``, SSP
bindings) are converted by :func:`~cosim.core.wiring.coerce` and checked against the declared ``min``/``max``,
the int32 range and an Enumeration's items; every problem of a system is listed at once
before any instance exists (:mod:`cosim.core.wiring`, :class:`ConfigurationError`).

Discard and termination
-----------------------
When ``fmi2DoStep`` returns fmi2Discard, the adapter asks ``fmi2GetBooleanStatus
(fmi2Terminated)`` and ``fmi2GetRealStatus(fmi2LastSuccessfulTime)`` (FMI 2.0, section 4.2.3).
Every active instance is sampled before any of them steps, so the observers have seen the
whole communication point. If the FMU asks to terminate, the run ends there without an error:
``Execution.terminated`` holds the :class:`~cosim.core.fmi.StepDiscarded`, ``time_ns`` the time,
and the observers finish normally. Otherwise the step cannot be repeated with a smaller one
(the master does not roll FMU states back) and the run stops with that StepDiscarded.

Observers (:class:`Observer`) watch; manipulators (:class:`Manipulator`) act before a tick. The
algorithm does neither.
"""

from __future__ import annotations

import ctypes
import enum
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cosim.core.fmi import Batch, FmuError, FmuInstance, InstancePool, StepDiscarded
from cosim.core.system import System
from cosim.core.wiring import (
    NS,
    OTHER_TYPES,
    TYPES,
    ConfigurationError,
    Wiring,
    check_request,
    coerce,
    evaluation_order,
    load_libraries,
    wire,
)

__all__ = [
    "NS",
    "ConfigurationError",
    "Coupling",
    "Execution",
    "Manipulator",
    "NonFiniteError",
    "Observer",
    "Port",
    "RunInterrupted",
    "Slot",
    "coerce",
    "run_system",
]


class Coupling(str, enum.Enum):
    """How values move between instances within a tick (module docstring)."""

    GAUSS_SEIDEL = "gauss-seidel"
    JACOBI = "jacobi"


class NonFiniteError(RuntimeError):
    """An output that feeds a connection or the log is NaN or infinite."""

    def __init__(self, instance: str, signal: str, value: float, time: float):
        self.instance, self.signal, self.value, self.time = instance, signal, value, time
        super().__init__(
            f"non-finite value {value!r} of {instance}.{signal} (produced by instance {instance!r}) at t = {time:.6g} s"
        )


class RunInterrupted(Exception):
    """The run was asked to stop (SIGINT, SIGTERM) and stopped between two ticks."""

    def __init__(self, reason: str, time: float):
        self.reason, self.time = reason, time
        super().__init__(f"stopped by {reason} at t = {time:.6g} s")


_stop_request: list[str] = []


def request_stop(reason: str) -> None:
    """Ask every running execution to stop at its next tick (safe to call from a signal handler).

    Stopping between ticks, not inside an FMU call, matters for pythonfmu FMUs: a Python
    exception raised inside the FMU's own code would come back as fmi2Fatal instead.
    """
    _stop_request.append(reason)


def clear_stop_request() -> None:
    _stop_request.clear()


class Observer:
    """Watches an execution; override what you need. Called by the master, never the reverse.

    Call order: ``start`` once before initialization (instances and variables are known, values
    are not yet); ``sample`` at every communication point of
    every instance (only for observers that override it); ``advanced`` every ``progress_interval``
    of simulated time; ``finish`` exactly once, also when the run fails (``error`` set).
    """

    def start(self, ex: Execution) -> None:
        """The run is about to initialize; instances and their variables are known."""

    def sample(self, ex: Execution, slot: Slot, t_ns: int) -> None:
        """``slot.inputs`` / ``slot.outputs`` hold the values of the instance at ``t_ns``."""

    def advanced(self, ex: Execution, t_ns: int) -> None:
        """Simulated time reached ``t_ns``."""

    def finish(self, ex: Execution, error: BaseException | None) -> None:
        """The run ended (``error`` is None on success)."""


class Manipulator:
    """Changes an execution before a tick (scenario events, overrides)."""

    def before_tick(self, ex: Execution, n: int, t_ns: int) -> None:
        """Called before tick ``n`` at time ``t_ns``; may call :meth:`Execution.set_input`."""


@dataclass
class Port:
    """The inputs or outputs of one instance of one FMI type other than Real (read-only for observers).

    ``values`` holds the current values: int32 for Integer (Enumerations included) and Boolean
    (0 or 1, as fmi2Boolean), Python ``str`` objects for String. For outputs it is a view on the
    execution's bus of that type; for numeric inputs a view on the batch's ctypes array.
    """

    type: str
    names: list[str]
    values: np.ndarray
    batch: Batch
    gather: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))  # inputs: bus index
    groups: list[tuple[int, np.ndarray, np.ndarray]] = field(default_factory=list)  # Jacobi: (lcm, dst, src)


@dataclass
class Slot:
    """One instance in the execution with its buffers (read-only for observers).

    ``inputs``/``outputs`` (and ``input_names``/``output_names``) are the Real ones, float64;
    the other FMI types are in ``other_inputs``/``other_outputs``, one :class:`Port` per type
    present (Integer, Boolean, String, in that order). :meth:`signals` lists them all.
    """

    index: int
    name: str
    instance: FmuInstance
    step_ns: int
    decimation: int
    feedthrough: bool
    input_names: list[str]
    output_names: list[str]
    inputs: np.ndarray  # current input values (view on the input batch)
    outputs: np.ndarray  # current output values (view on the execution's bus)
    in_batch: Batch
    out_batch: Batch
    gather: np.ndarray  # bus index of each input's source (-1: unconnected)
    groups: list[tuple] = field(default_factory=list)  # Jacobi: (lcm, dst, src, scale or None)
    steps: int = 0
    other_inputs: list[Port] = field(default_factory=list)
    other_outputs: list[Port] = field(default_factory=list)
    transform: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # Real inputs: (index, factor, offset)

    def signals(self, kind: str) -> list[tuple[str, str, np.ndarray, int]]:
        """``(name, FMI type, values array, index)`` of every ``"inputs"`` or ``"outputs"`` signal.

        The type is the variable's own (``Enumeration`` stays ``Enumeration``).
        """
        names, values = (self.input_names, self.inputs) if kind == "inputs" else (self.output_names, self.outputs)
        ports = self.other_inputs if kind == "inputs" else self.other_outputs
        variables = self.instance.variables
        out = [(n, "Real", values, j) for j, n in enumerate(names)]
        for p in ports:
            out += [(n, variables[n].type, p.values, j) for j, n in enumerate(p.names)]
        return out

    def value(self, name: str) -> object:
        """The current value of one input or output by name (not for hot paths)."""
        for kind in ("outputs", "inputs"):
            for n, t, values, j in self.signals(kind):
                if n == name:
                    v = values[j]
                    return bool(v) if t == "Boolean" else (v if t == "String" else v.item())
        raise KeyError(f"instance {self.name!r} has no connected input or recorded output {name!r}")


class Execution:
    """One run of a system (life cycle and semantics in the module docstring).

    Parameters
    ----------
    system : System
        What to run.
    stop_time : float, optional
        Absolute stop time [s] (like FMI's stopTime); default: the system's default experiment.
    coupling : Coupling or str
        ``gauss-seidel`` (default) or ``jacobi``.
    step_sizes : dict, optional
        Step size [s] per instance, overriding the system file.
    parameters : dict, optional
        ``{instance: {variable: value}}`` overriding the system file's parameter values.
    observers, manipulators : list, optional
    record_outputs : dict, optional
        ``{instance: [names]}`` of outputs to keep in the bus beyond the connected ones;
        default: every output of every instance.
    progress_interval : float
        Simulated seconds between ``Observer.advanced`` calls, rounded to whole base steps (at
        least one); ``advanced`` is also called at the stop time.
    check_finite : bool
        Stop with :class:`NonFiniteError` when an output becomes NaN or infinite.
    """

    def __init__(
        self,
        system: System,
        *,
        stop_time: float | None = None,
        coupling: Coupling | str = Coupling.GAUSS_SEIDEL,
        step_sizes: dict[str, float] | None = None,
        parameters: dict[str, dict[str, object]] | None = None,
        observers: list[Observer] | None = None,
        manipulators: list[Manipulator] | None = None,
        record_outputs: dict[str, list[str]] | None = None,
        progress_interval: float = 0.1,
        check_finite: bool = True,
        fmu_logging: bool | None = None,
        pool: InstancePool | None = None,
    ):
        self.system = system
        self.pool = pool  # instances taken from it and given back (reset) by close()
        self.coupling = Coupling(coupling)
        self.observers = list(observers or [])
        self.manipulators = list(manipulators or [])
        self.check_finite = check_finite
        self.progress_interval = progress_interval
        self.slots: list[Slot] = []
        self._initialized = False
        self._closed = False
        self.error: BaseException | None = None
        self.terminated: StepDiscarded | None = None  # set when an FMU asked to end the run (fmi2Terminated)
        self.loop_s: float | None = None  # wall time of run()'s tick loop (not loading nor initializing)

        # Check and lay out everything before any instance exists (cosim.core.wiring).
        stop = stop_time if stop_time is not None else system.stop_time
        step_sizes = dict(step_sizes or {})
        parameters = {k: dict(v) for k, v in (parameters or {}).items()}
        check_request(system, stop, step_sizes, parameters, progress_interval)
        libraries = load_libraries(system)
        w = wire(
            system,
            libraries,
            stop=stop,
            step_sizes=step_sizes,
            parameters=parameters,
            record_outputs=record_outputs,
        )
        self.start_ns, self.stop_ns, self.base_ns = w.start_ns, w.stop_ns, w.base_ns
        self.time_ns = w.start_ns  # the communication point the execution is at
        self._component_params = w.parameters
        order = evaluation_order(w, system.names)

        # The buses: every instance's outputs of interest, one contiguous array per FMI type.
        self.bus = np.zeros(w.sizes["Real"])
        self.buses = {
            "Real": self.bus,
            "Integer": np.zeros(w.sizes["Integer"], dtype=np.int32),
            "Boolean": np.zeros(w.sizes["Boolean"], dtype=np.int32),
            "String": np.full(w.sizes["String"], "", dtype=object),
        }
        try:  # instances are freed by close() whatever happens next
            for i, c in enumerate(system.components):
                if pool is not None:
                    inst = pool.take(libraries[c.name], c.name, logging_on=fmu_logging)
                else:
                    inst = FmuInstance(libraries[c.name], c.name, logging_on=fmu_logging)
                self.slots.append(self._make_slot(i, c.name, inst, w))
        except BaseException:
            self.close()
            raise
        self._by_name = {s.name: s for s in self.slots}
        for s in self.slots:
            self._group_transfers(s, w.incoming[s.name])
        self.order = [self._by_name[n] for n in order]

    def _make_slot(self, index: int, name: str, inst: FmuInstance, w: Wiring) -> Slot:
        """An instance's slot: its batches pointed at the buses, its inputs' sources, its transformation."""
        out_names = w.outputs[name]["Real"]
        out_batch = inst.batch(out_names)
        n_out = len(out_names)
        off = w.offsets["Real"][name]
        if n_out:  # the output batch's values are the bus itself: no copy between get and observers
            out_batch.values = (ctypes.c_double * n_out).from_buffer(self.bus, off * 8)
        real_in = [(src, s, d) for src, s, d in w.incoming[name] if d.transfer_type == "Real"]
        in_names = [d.name for _, _, d in real_in]
        in_batch = inst.batch(in_names)
        scaled = [(j, w.linear[(name, n)]) for j, n in enumerate(in_names) if (name, n) in w.linear]
        transform = None
        if scaled:
            transform = (
                np.array([j for j, _ in scaled], dtype=np.intp),
                np.array([f for _, (f, _) in scaled]),
                np.array([o for _, (_, o) in scaled]),
            )
        h = w.steps_ns[name]
        slot = Slot(
            index=index,
            name=name,
            instance=inst,
            step_ns=h,
            decimation=h // w.base_ns,
            feedthrough=w.feedthrough[name],
            input_names=in_names,
            output_names=out_names,
            inputs=np.frombuffer(in_batch.values, dtype=np.float64) if in_names else np.zeros(0),
            outputs=self.bus[off : off + n_out],
            in_batch=in_batch,
            out_batch=out_batch,
            gather=np.array([w.bus_index("Real", src, s.name) for src, s, _ in real_in], dtype=np.intp),
            transform=transform,
        )
        for t in OTHER_TYPES:
            self._add_ports(slot, name, t, w)
        return slot

    def _add_ports(self, slot: Slot, name: str, t: str, w: Wiring) -> None:
        """The slot's outputs and connected inputs of FMI type ``t`` (not Real), if it has any."""
        inst = slot.instance
        names = w.outputs[name][t]
        if names:
            b = inst.batch(names)
            o = w.offsets[t][name]
            if t != "String":
                b.values = (ctypes.c_int * len(names)).from_buffer(self.buses[t], o * 4)
            slot.other_outputs.append(Port(t, names, self.buses[t][o : o + len(names)], b))
        conns = [(src, s, d) for src, s, d in w.incoming[name] if d.transfer_type == t]
        if conns:
            b = inst.batch([d.name for _, _, d in conns])
            gather = np.array([w.bus_index(t, src, s.name) for src, s, _ in conns], dtype=np.intp)
            values = np.full(len(conns), "", dtype=object) if t == "String" else np.frombuffer(b.values, dtype=np.int32)
            slot.other_inputs.append(Port(t, [d.name for _, _, d in conns], values, b, gather=gather))

    def _group_transfers(self, s: Slot, incoming) -> None:
        """Jacobi: the slot's inputs grouped by the tick period (lcm of decimations) of their transfer."""
        by_type: dict[str, dict[int, tuple[list[int], list[int]]]] = {}
        counters = dict.fromkeys(TYPES, 0)
        for src_name, _, dst in incoming:
            t = dst.transfer_type
            j = counters[t]
            counters[t] += 1
            src = self._by_name[src_name]
            period = math.lcm(s.decimation, src.decimation)
            gather = s.gather if t == "Real" else next(p.gather for p in s.other_inputs if p.type == t)
            dst_idx, src_idx = by_type.setdefault(t, {}).setdefault(period, ([], []))
            dst_idx.append(j)
            src_idx.append(int(gather[j]))
        groups = []
        for period, (d, b) in by_type.get("Real", {}).items():
            scale = None
            if s.transform is not None:
                pos = {int(j): k for k, j in enumerate(s.transform[0])}
                if any(j in pos for j in d):
                    f = np.array([s.transform[1][pos[j]] if j in pos else 1.0 for j in d])
                    o = np.array([s.transform[2][pos[j]] if j in pos else 0.0 for j in d])
                    scale = (f, o)
            groups.append((period, np.array(d, dtype=np.intp), np.array(b, dtype=np.intp), scale))
        s.groups = groups
        for p in s.other_inputs:
            p.groups = [
                (period, np.array(d, dtype=np.intp), np.array(b, dtype=np.intp))
                for period, (d, b) in by_type.get(p.type, {}).items()
            ]

    # -- life cycle -------------------------------------------------------------------------------

    def __enter__(self) -> Execution:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def slot(self, name: str) -> Slot:
        return self._by_name[name]

    def initialize(self) -> None:
        """Setup experiment, set parameter values, enter and leave initialization with initial values.

        In initialization mode the master propagates values along the connections in
        dependency order (twice, so that values computed from other instances' initial outputs
        settle); then every instance leaves initialization in the same order.
        """
        t0 = self.start_ns / NS
        stop = self.stop_ns / NS
        for s in self.slots:
            s.instance.setup_experiment(t0, stop)
            s.instance.set_values(self._component_params[s.name])
        for s in self.slots:
            s.instance.enter_initialization_mode()
        order = [s for s in self.slots if not s.feedthrough] + self.order
        for _ in range(2):
            for s in order:
                self._pull(s)
                self._get(s)
        for s in order:
            self._pull(s)
            s.instance.exit_initialization_mode()
            self._get(s)
        self.time_ns = self.start_ns
        self._initialized = True

    def _pull(self, s: Slot) -> None:
        """Gauss-Seidel: read every connected input from the buses and set it, one call per type."""
        if s.gather.size:
            self.bus.take(s.gather, out=s.inputs)  # the method: numpy's np.take wrapper costs more than the copy
            if s.transform is not None:
                idx, factor, offset = s.transform
                s.inputs[idx] = s.inputs[idx] * factor + offset
            s.instance.set_batch(s.in_batch)
        if s.other_inputs:
            buses = self.buses
            for p in s.other_inputs:
                buses[p.type].take(p.gather, out=p.values)
                self._set_port(s, p)

    @staticmethod
    def _set_port(s: Slot, p: Port) -> None:
        if p.type == "String":
            p.batch.values[:] = [v.encode("utf-8") for v in p.values]
        s.instance.set_batch(p.batch)

    @staticmethod
    def _get(s: Slot) -> None:
        """Read an instance's outputs into the buses: one get per FMI type."""
        s.instance.get_batch(s.out_batch)
        if s.other_outputs:
            Execution._get_other(s)

    @staticmethod
    def _get_other(s: Slot) -> None:
        inst = s.instance
        for p in s.other_outputs:
            inst.get_batch(p.batch)
            if p.type == "String":  # the FMU owns the returned strings until its next call: copy now
                p.values[:] = [b.decode("utf-8", "replace") if b is not None else "" for b in p.batch.values]

    def _check_bus(self, t_ns: int) -> None:
        """Stop with NonFiniteError if any output is NaN or infinite (one sum per tick)."""
        bus = self.bus
        if math.isfinite(np.add.reduce(bus)):  # the ufunc itself: ndarray.sum's wrapper costs more
            return
        bad = np.flatnonzero(~np.isfinite(bus))
        if bad.size == 0:  # a finite sum that overflowed
            return
        j = int(bad[0])
        for s in self.slots:
            start = s.outputs.__array_interface__["data"][0] - bus.__array_interface__["data"][0]
            k = j - start // 8
            if 0 <= k < s.outputs.size:
                raise NonFiniteError(s.name, s.output_names[k], float(bus[j]), (t_ns - self.start_ns) / NS)

    def run(self) -> None:
        """Initialize if needed, then step to the stop time; observers see every sample."""
        samplers = [o for o in self.observers if type(o).sample is not Observer.sample]
        progress = [o for o in self.observers if type(o).advanced is not Observer.advanced]
        error = None
        started = []
        try:
            for o in self.observers:
                o.start(self)
                started.append(o)
            if not self._initialized:
                self.initialize()
            loop0 = time.perf_counter()
            try:
                if self.coupling is Coupling.GAUSS_SEIDEL:
                    self._run_gauss_seidel(samplers, progress)
                else:
                    self._run_jacobi(samplers, progress)
            except StepDiscarded as e:
                if not e.terminated:
                    raise
                # FMI 2.0 (4.2.3): the FMU asks to end the simulation; every instance was sampled
                # at this communication point, the run ends here and is not an error
                self.terminated = e
                for o in progress:
                    o.advanced(self, self.time_ns)
            self.loop_s = time.perf_counter() - loop0
        except BaseException as e:
            error = e
            self.error = e
            raise
        finally:
            # every observer that started finishes (a recorder closes its log), even after
            # another one failed to; the first such failure is raised only when the run succeeded,
            # so it never hides the run's own error
            failure = None
            for o in started:
                try:
                    o.finish(self, error)
                except Exception as e:
                    failure = failure or e
            if failure is not None and error is None:
                raise failure

    def _ticks(self, progress):
        base, start = self.base_ns, self.start_ns
        n_ticks = (self.stop_ns - start) // base
        every = max(1, round(self.progress_interval * NS / base))  # ticks between advanced() calls
        manip = self.manipulators
        stop = _stop_request
        for n in range(n_ticks):
            t_ns = start + n * base
            self.time_ns = t_ns
            if stop:
                raise RunInterrupted(stop[-1], (t_ns - start) / NS)
            if manip:
                for m in manip:
                    m.before_tick(self, n, t_ns)
            yield n, t_ns
            if progress and n % every == 0:
                for o in progress:
                    o.advanced(self, t_ns)
        self.time_ns = self.stop_ns

    def _phases(self, *groups: list[Slot]) -> list[tuple[list[Slot], ...]]:
        """For each tick phase n mod lcm(decimations), the active members of each group.

        Precomputed so that the loop neither tests every instance's decimation nor builds lists.
        """
        period = math.lcm(*(s.decimation for s in self.slots))
        return [tuple([s for s in g if n % s.decimation == 0] for g in groups) for n in range(period)]

    def _run_gauss_seidel(self, samplers, progress) -> None:
        others = [s for s in self.slots if not s.feedthrough]
        phases = self._phases(others, self.order, self.slots)
        period = len(phases)
        pull = self._pull
        get_other = self._get_other
        check = self.check_finite
        for n, t_ns in self._ticks(progress):
            t = t_ns / NS
            state_like, feedthrough, active = phases[n % period]
            # outputs of this instant: a state-like instance publishes what its last step
            # reached only now, at its own communication point (zero-order hold in between)
            for s in state_like:
                s.instance.get_batch(s.out_batch)
                if s.other_outputs:
                    get_other(s)
            for s in feedthrough:
                pull(s)
                s.instance.get_batch(s.out_batch)
                if s.other_outputs:
                    get_other(s)
            for s in state_like:
                pull(s)
            if check:
                self._check_bus(t_ns)
            for s in active:
                for o in samplers:
                    o.sample(self, s, t_ns)
            for s in active:
                s.instance.do_step(t, s.step_ns / NS)
                s.steps += 1
        # final communication point: outputs at the stop time, no step
        for s in others:
            self._get(s)
        for s in self.order:
            pull(s)
            self._get(s)
        for s in others:
            pull(s)
        if check:
            self._check_bus(self.stop_ns)
        self._final_samples(samplers, progress)

    def _final_samples(self, samplers, progress) -> None:
        """The last communication point: every instance sampled at the stop time, no step."""
        for s in self.slots:
            for o in samplers:
                o.sample(self, s, self.stop_ns)
        for o in progress:
            o.advanced(self, self.stop_ns)

    def _transfer(self, n: int) -> None:
        bus = self.bus
        for s in self.slots:
            changed = False
            for L, dst, src, scale in s.groups:
                if n % L == 0:
                    if scale is None:
                        s.inputs[dst] = bus[src]
                    else:
                        s.inputs[dst] = bus[src] * scale[0] + scale[1]
                    changed = True
            if changed:
                s.instance.set_batch(s.in_batch)
            if s.other_inputs:
                for p in s.other_inputs:
                    changed = False
                    for L, dst, src in p.groups:
                        if n % L == 0:
                            p.values[dst] = self.buses[p.type][src]
                            changed = True
                    if changed:
                        self._set_port(s, p)

    def _run_jacobi(self, samplers, progress) -> None:
        phases = self._phases(self.slots)
        period = len(phases)
        for n, t_ns in self._ticks(progress):
            if n:
                self._transfer(n)
            t = t_ns / NS
            (active,) = phases[n % period]
            if self.check_finite:
                self._check_bus(t_ns)
            for s in active:
                for o in samplers:
                    o.sample(self, s, t_ns)
            for s in active:
                s.instance.do_step(t, s.step_ns / NS)
                s.steps += 1
            for s in active:
                s.instance.get_batch(s.out_batch)
                if s.other_outputs:
                    self._get_other(s)
        n_final = (self.stop_ns - self.start_ns) // self.base_ns
        self._transfer(n_final)
        if self.check_finite:
            self._check_bus(self.stop_ns)
        self._final_samples(samplers, progress)

    def set_input(self, instance: str, name: str, value: object) -> None:
        """Override one input or tunable parameter of any type now (for manipulators).

        Integers outside the int32 range are refused (ValueError), never wrapped.
        """
        s = self._by_name[instance]
        s.instance.set_values({name: value})

    def close(self) -> None:
        """Terminate and free every instance (idempotent; safe after any error)."""
        if self._closed:
            return
        self._closed = True
        for s in self.slots:
            if self.pool is not None:  # reset for the next run (from any state), or freed
                self.pool.give(s.instance)
                continue
            try:
                if self._initialized:
                    s.instance.terminate()
            except FmuError:
                pass
            finally:
                s.instance.free()

    @property
    def stop_time(self) -> float:
        return (self.stop_ns - self.start_ns) / NS


def run_system(path: str | Path, **kwargs) -> Execution:
    """Load a system file and run it to its stop time (convenience for scripts and tests)."""
    from cosim.core.system import load_system

    ex = Execution(load_system(path), **kwargs)
    try:
        ex.run()
    finally:
        ex.close()
    return ex
