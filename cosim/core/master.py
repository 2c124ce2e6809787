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
from pathlib import Path

import numpy as np

from cosim.core.cloop import compiled_loop, tick_loop_mode
from cosim.core.fmi import FmuError, FmuInstance, InstancePool, StepDiscarded
from cosim.core.hooks import (
    Manipulator,
    NonFiniteError,
    Observer,
    RunInterrupted,
    clear_stop_request,
    request_stop,
)
from cosim.core.loops import TickLoops
from cosim.core.slot import Port, Slot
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
    "clear_stop_request",
    "coerce",
    "request_stop",
    "run_system",
]


class Coupling(str, enum.Enum):
    """How values move between instances within a tick (module docstring)."""

    GAUSS_SEIDEL = "gauss-seidel"
    JACOBI = "jacobi"


class Execution(TickLoops):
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
    tick_loop : "auto", "c", "python" or None
        Which tick loop runs (:mod:`cosim.core.cloop`); None: ``$COSIM_TICK_LOOP``, else
        ``auto``. After :meth:`run`, ``tick_loop_used`` says which one ran (``c`` or ``python``).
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
        tick_loop: str | None = None,
    ):
        self.tick_loop = tick_loop_mode(tick_loop)
        self.tick_loop_used: str | None = None
        self._clock = None  # while the compiled loop runs: the array that holds the tick's time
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
            self._compiled = compiled_loop(self, samplers, progress, self.tick_loop)
            self.tick_loop_used = "python" if self._compiled is None else "c"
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
    def time_ns(self) -> int:
        """The communication point the execution is at [ns] (also inside a tick of the compiled loop)."""
        clock = self._clock
        return self._time_ns if clock is None else int(clock[0])

    @time_ns.setter
    def time_ns(self, value: int) -> None:
        self._time_ns = value

    @property
    def stop_time(self) -> float:
        """The absolute stop time [s], as the constructor's ``stop_time`` and FMI's stopTime."""
        return self.stop_ns / NS

    @property
    def duration(self) -> float:
        """Simulated seconds from the start time to the stop time."""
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
