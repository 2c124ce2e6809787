"""The multi-rate master algorithm: integer-nanosecond time, decimation, two coupling modes.

An :class:`Execution` runs one :class:`~cosim.system.System`. Its life cycle::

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
bindings) are converted by :func:`coerce` and checked against the declared ``min``/``max``,
the int32 range and an Enumeration's items; every problem of a system is listed at once
(:class:`ConfigurationError`).

Discard and termination
-----------------------
When ``fmi2DoStep`` returns fmi2Discard, the adapter asks ``fmi2GetBooleanStatus
(fmi2Terminated)`` and ``fmi2GetRealStatus(fmi2LastSuccessfulTime)`` (FMI 2.0, section 4.2.3).
Every active instance is sampled before any of them steps, so the observers have seen the
whole communication point. If the FMU asks to terminate, the run ends there without an error:
``Execution.terminated`` holds the :class:`~cosim.fmi.StepDiscarded`, ``time_ns`` the time,
and the observers finish normally. Otherwise the step cannot be repeated with a smaller one
(the master does not roll FMU states back) and the run stops with that StepDiscarded.

Observers (:class:`Observer`) watch; manipulators (:class:`Manipulator`) act before a tick. The
algorithm does neither.
"""

from __future__ import annotations

import ctypes
import enum
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .fmi import INT32_MAX, INT32_MIN, Batch, FmuError, FmuInstance, FmuLibrary, StepDiscarded, Variable
from .system import System

NS = 1_000_000_000


class Coupling(str, enum.Enum):
    """How values move between instances within a tick (module docstring)."""

    GAUSS_SEIDEL = "gauss-seidel"
    JACOBI = "jacobi"


class ConfigurationError(ValueError):
    """The system cannot be run as described; ``problems`` lists every problem."""

    def __init__(self, problems: list[str]):
        self.problems = problems
        super().__init__("; ".join(problems))


class NonFiniteError(RuntimeError):
    """An output that feeds a connection or the log is NaN or infinite."""

    def __init__(self, instance: str, signal: str, value: float, time: float):
        self.instance, self.signal, self.value, self.time = instance, signal, value, time
        super().__init__(
            f"non-finite value {value!r} of {instance}.{signal} (produced by instance {instance!r}) at t = {time:.6g} s"
        )


def system_label(system: System) -> str:
    """How messages name a system: its file name, else its name."""
    return system.path.name if system.path is not None else f"system {system.name!r}"


def seconds_to_ns(value: float, what: str) -> int:
    """Nanoseconds of a time in seconds (ValueError when not a whole number of nanoseconds)."""
    if not math.isfinite(value):
        raise ValueError(f"{what} = {value!r} s is not finite")
    ns = round(value * NS)
    if abs(ns - value * NS) > 1e-9 * abs(value * NS) + 1e-6:
        raise ValueError(f"{what} = {value!r} s is not a whole number of nanoseconds")
    return ns


def coerce(value: object, fmi_type: str, *, variable: Variable | None = None) -> object:
    """``value`` (a TOML value, an SSP binding or a command-line string) as a value of FMI type ``fmi_type``.

    Accepted: Real, a number (not a Boolean); Integer, a whole number (also ``5.0`` and ``"5"``)
    in the fmi2Integer range (int32: 4294967297 is an error, never 1); Boolean, true/false or
    1/0 (also as strings); String, anything (turned into text); Enumeration, an item's name or
    its value. With ``variable`` (the :class:`~cosim.fmi.Variable` the value is for), the
    declared ``min``/``max`` are checked too, and an Enumeration value must be one of its items.
    ValueError names what is wrong and what would be right.
    """
    if fmi_type == "String":
        return str(value)
    if fmi_type == "Boolean":
        if isinstance(value, bool):
            return value
        if isinstance(value, int) and value in (0, 1):
            return bool(value)
        if isinstance(value, str) and value.strip().lower() in ("true", "false", "1", "0"):
            return value.strip().lower() in ("true", "1")
        raise ValueError("expected a Boolean (true, false, 1 or 0)")
    if fmi_type == "Enumeration" and variable is not None and variable.items and isinstance(value, str):
        by_name = dict(variable.items)
        if value.strip() in by_name:
            return by_name[value.strip()]
    if fmi_type in ("Integer", "Enumeration"):
        out = None
        if isinstance(value, bool):
            pass
        elif isinstance(value, int):
            out = value
        elif isinstance(value, float) and value.is_integer():
            out = int(value)
        elif isinstance(value, str):
            try:
                out = int(value.strip())
            except ValueError:
                pass
        if out is None:
            if fmi_type == "Enumeration" and variable is not None and variable.items:
                raise ValueError(f"expected one of {_items_text(variable)}")
            raise ValueError("expected an Integer (a whole number)")
        if not INT32_MIN <= out <= INT32_MAX:
            raise ValueError(f"outside the fmi2Integer range {INT32_MIN} to {INT32_MAX}")
        if fmi_type == "Enumeration" and variable is not None and variable.items:
            if out not in {v for _, v in variable.items}:
                raise ValueError(
                    f"not an item of {variable.declared_type or 'the enumeration'}: expected one of "
                    f"{_items_text(variable)}"
                )
        _check_bounds(out, variable)
        return out
    if isinstance(value, bool):
        raise ValueError("expected a Real number")
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError("expected a Real number") from None
    if variable is not None and not math.isfinite(out):
        raise ValueError("expected a finite Real number")
    _check_bounds(out, variable)
    return out


def _items_text(variable: Variable) -> str:
    return ", ".join(f"{n} ({v})" for n, v in variable.items)


def _check_bounds(value: float | int, variable: Variable | None) -> None:
    if variable is None:
        return
    lo, hi = variable.min, variable.max
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        lo_text = "-inf" if lo is None else f"{lo:g}"
        hi_text = "inf" if hi is None else f"{hi:g}"
        raise ValueError(f"outside the declared range [{lo_text}, {hi_text}] of {variable.name}")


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


#: The FMI 2 transfer types other than Real, in the order their batches are handled.
OTHER_TYPES = ("Integer", "Boolean", "String")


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
        Simulated seconds between ``Observer.advanced`` calls.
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
    ):
        self.system = system
        self.coupling = Coupling(coupling)
        self.observers = list(observers or [])
        self.manipulators = list(manipulators or [])
        self.check_finite = check_finite
        self.slots: list[Slot] = []
        self._initialized = False
        self._closed = False
        self.error: BaseException | None = None
        self.terminated: StepDiscarded | None = None  # set when an FMU asked to end the run (fmi2Terminated)
        self.time_ns = 0
        problems: list[str] = []

        stop = stop_time if stop_time is not None else system.stop_time
        if stop is None:
            problems.append("no stop time: give one (--stop-time) or put it in the system's DefaultExperiment")
        elif not (isinstance(stop, (int, float)) and math.isfinite(stop) and stop > 0):
            problems.append(f"stop time = {stop!r} s must be a finite number > 0")
        step_sizes = dict(step_sizes or {})
        parameters = {k: dict(v) for k, v in (parameters or {}).items()}
        for name in list(step_sizes) + list(parameters):
            if name not in system.names:
                problems.append(f"unknown instance {name!r}; the system has {', '.join(system.names)}")
        if problems:
            raise ConfigurationError(problems)

        # Load FMUs and instantiate (instances are freed by close() whatever happens next).
        self.start_ns = seconds_to_ns(system.start_time, "start time")
        self.stop_ns = seconds_to_ns(float(stop), "stop time")  # absolute, as FMI's stopTime
        if self.stop_ns <= self.start_ns:
            raise ConfigurationError([f"stop time {stop!r} s must be after the start time {system.start_time!r} s"])
        libraries = {}
        for c in system.components:
            try:
                libraries[c.name] = FmuLibrary.load(c.source)
            except FmuError as e:
                problems.append(f"component {c.name!r}: {e}")
            except Exception as e:  # fmpy raises plain exceptions for unreadable files
                problems.append(f"component {c.name!r}: cannot read FMU {c.source}: {e}")
        if problems:
            raise ConfigurationError(problems)

        steps_ns = {}
        for c in system.components:
            h = step_sizes.get(c.name, c.step_size)
            if h is None:
                h = libraries[c.name].default_step or system.base_step
            if h is None:
                problems.append(
                    f"instance {c.name!r}: no step size (StepSizeHint, FMU default experiment or base step)"
                )
                continue
            try:
                if not (math.isfinite(h) and h > 0):
                    raise ValueError(f"step size of {c.name!r} = {h!r} s must be > 0")
                steps_ns[c.name] = seconds_to_ns(float(h), f"step size of {c.name!r}")
            except (ValueError, TypeError) as e:
                problems.append(str(e))
        if problems:
            raise ConfigurationError(problems)
        if system.base_step is not None and not step_sizes:
            base = seconds_to_ns(system.base_step, "base step")
        else:
            base = 0
            for h in steps_ns.values():
                base = math.gcd(base, h)
        for name, h in steps_ns.items():
            if h % base:
                problems.append(
                    f"step size of {name!r} ({h / NS!r} s) is not a multiple of the base step {base / NS!r} s"
                )
        total = self.stop_ns - self.start_ns
        for name, h in steps_ns.items():
            if total % h:
                problems.append(
                    f"stop time {total / NS!r} s is not a multiple of the step size of {name!r} ({h / NS!r} s)"
                )
        self.base_ns = base

        # Connections: resolve variables, check types, causalities, connectors, transformations.
        problems += self._connector_problems(system, libraries)
        incoming: dict[str, list[tuple[str, Variable, Variable]]] = {c.name: [] for c in system.components}
        linear: dict[tuple[str, str], tuple[float, float]] = {}  # (end element, input) -> (factor, offset)
        sources_used: dict[str, list[str]] = {c.name: [] for c in system.components}
        for k in system.connections:
            try:
                src = libraries[k.start_element].variables[k.start_connector]
            except KeyError:
                problems.append(f"connection {k}: {k.start_element!r} has no variable {k.start_connector!r}")
                continue
            try:
                dst = libraries[k.end_element].variables[k.end_connector]
            except KeyError:
                problems.append(f"connection {k}: {k.end_element!r} has no variable {k.end_connector!r}")
                continue
            if src.causality != "output":
                problems.append(f"connection {k}: the start {src.name!r} is a {src.causality}, not an output")
            if dst.causality != "input":
                problems.append(f"connection {k}: the end {dst.name!r} is a {dst.causality}, not an input")
            if src.transfer_type != dst.transfer_type:
                problems.append(
                    f"connection {k}: types differ ({src.type} -> {dst.type}); connect variables of the same FMI "
                    "type (Enumeration and Integer both travel as fmi2Integer)"
                )
            elif src.transfer_type not in ("Real", *OTHER_TYPES):
                problems.append(f"connection {k}: variables of type {src.type} cannot be connected")
            elif (
                src.type == dst.type == "Enumeration"
                and src.declared_type != dst.declared_type
                and set(src.items) != set(dst.items)
            ):
                problems.append(
                    f"connection {k}: enumerations differ ({src.declared_type} -> {dst.declared_type}) "
                    "and their items are not the same"
                )
            tr = k.transformation
            if tr is not None:
                if tr.kind != "Linear":
                    problems.append(
                        f"connection {k}: ssc:{tr.kind}Transformation is not supported "
                        "(only ssc:LinearTransformation, on Real connections)"
                    )
                elif src.type != "Real" or dst.type != "Real":
                    problems.append(
                        f"connection {k}: ssc:LinearTransformation applies to Real connections only, "
                        f"not {src.type} -> {dst.type}"
                    )
                elif (tr.factor, tr.offset) != (1.0, 0.0):
                    linear[(k.end_element, dst.name)] = (tr.factor, tr.offset)
            if any(d.name == dst.name for _, _, d in incoming[k.end_element]):
                problems.append(f"connection {k}: input {k.end_element}.{dst.name} is connected twice")
            incoming[k.end_element].append((k.start_element, src, dst))
            sources_used[k.start_element].append(src.name)
        for name, values in parameters.items():
            problems += self._coerce_parameters(name, libraries[name], values, "")
        component_params = {}
        for c in system.components:
            # a binding overridden by the scenario or --set is never used, so never checked
            bound = {k: v for k, v in c.parameters.items() if k not in parameters.get(c.name, {})}
            problems += self._coerce_parameters(c.name, libraries[c.name], bound, f"{system_label(system)}: ")
            component_params[c.name] = bound
        if problems:
            raise ConfigurationError(problems)

        # The buses: every instance's outputs of interest, one contiguous array per FMI type
        # (float64 Real, int32 Integer and Boolean, str objects String).
        order_out: dict[str, dict[str, list[str]]] = {}
        for c in system.components:
            lib = libraries[c.name]
            per_type = {t: [] for t in ("Real", *OTHER_TYPES)}
            for v in lib.outputs():
                if v.transfer_type in per_type:
                    per_type[v.transfer_type].append(v.name)
            if record_outputs is not None:
                wanted = set(record_outputs.get(c.name, ())) | set(sources_used[c.name])
                per_type = {t: [n for n in names if n in wanted] for t, names in per_type.items()}
            order_out[c.name] = per_type
        offsets: dict[str, dict[str, int]] = {t: {} for t in ("Real", *OTHER_TYPES)}
        sizes = dict.fromkeys(offsets, 0)
        for c in system.components:
            for t in offsets:
                offsets[t][c.name] = sizes[t]
                sizes[t] += len(order_out[c.name][t])
        self.bus = np.zeros(sizes["Real"])
        self.buses = {
            "Real": self.bus,
            "Integer": np.zeros(sizes["Integer"], dtype=np.int32),
            "Boolean": np.zeros(sizes["Boolean"], dtype=np.int32),
            "String": np.full(sizes["String"], "", dtype=object),
        }

        feedthrough = self._feedthrough(libraries, incoming)
        self._component_params = {
            c.name: {**component_params[c.name], **parameters.get(c.name, {})} for c in system.components
        }
        try:
            for i, c in enumerate(system.components):
                lib = libraries[c.name]
                inst = FmuInstance(lib, c.name, logging_on=fmu_logging)
                out_names = order_out[c.name]["Real"]
                out_batch = inst.batch(out_names)
                n_out = len(out_names)
                off = offsets["Real"][c.name]
                # point the output batch's values at the bus (no copy between get and observers)
                out_batch.values = (
                    (ctypes.c_double * n_out).from_buffer(self.bus, off * 8) if n_out else out_batch.values
                )
                real_in = [(s, src, d) for s, src, d in incoming[c.name] if d.transfer_type == "Real"]
                in_names = [d.name for _, _, d in real_in]
                in_batch = inst.batch(in_names)
                gather = np.array(
                    [offsets["Real"][s] + order_out[s]["Real"].index(src.name) for s, src, _ in real_in], dtype=np.intp
                )
                transform = None
                scaled = [(j, linear[(c.name, n)]) for j, n in enumerate(in_names) if (c.name, n) in linear]
                if scaled:
                    transform = (
                        np.array([j for j, _ in scaled], dtype=np.intp),
                        np.array([f for _, (f, _) in scaled]),
                        np.array([o for _, (_, o) in scaled]),
                    )
                h = steps_ns[c.name]
                slot = Slot(
                    index=i,
                    name=c.name,
                    instance=inst,
                    step_ns=h,
                    decimation=h // base,
                    feedthrough=feedthrough[c.name],
                    input_names=in_names,
                    output_names=out_names,
                    inputs=np.frombuffer(in_batch.values, dtype=np.float64) if in_names else np.zeros(0),
                    outputs=self.bus[off : off + n_out],
                    in_batch=in_batch,
                    out_batch=out_batch,
                    gather=gather,
                    transform=transform,
                )
                for t in OTHER_TYPES:
                    names = order_out[c.name][t]
                    if names:
                        b = inst.batch(names)
                        o = offsets[t][c.name]
                        view = self.buses[t][o : o + len(names)]
                        if t != "String":
                            b.values = (ctypes.c_int * len(names)).from_buffer(self.buses[t], o * 4)
                        slot.other_outputs.append(Port(t, names, view, b))
                    conns = [(s, src, d) for s, src, d in incoming[c.name] if d.transfer_type == t]
                    if conns:
                        b = inst.batch([d.name for _, _, d in conns])
                        g = np.array(
                            [offsets[t][s] + order_out[s][t].index(src.name) for s, src, _ in conns], dtype=np.intp
                        )
                        if t == "String":
                            values = np.full(len(conns), "", dtype=object)
                        else:
                            values = np.frombuffer(b.values, dtype=np.int32)
                        slot.other_inputs.append(Port(t, [d.name for _, _, d in conns], values, b, gather=g))
                self.slots.append(slot)
        except BaseException:
            self.close()
            raise
        by_name = {s.name: s for s in self.slots}
        for s in self.slots:
            by_type: dict[str, dict[int, tuple[list[int], list[int]]]] = {}
            counters = dict.fromkeys(("Real", *OTHER_TYPES), 0)
            for src_name, _, dst in incoming[s.name]:
                t = dst.transfer_type
                j = counters[t]
                counters[t] += 1
                src = by_name[src_name]
                L = s.decimation * src.decimation // math.gcd(s.decimation, src.decimation)
                gather = s.gather if t == "Real" else next(p.gather for p in s.other_inputs if p.type == t)
                dst_idx, src_idx = by_type.setdefault(t, {}).setdefault(L, ([], []))
                dst_idx.append(j)
                src_idx.append(int(gather[j]))
            groups = []
            for L, (d, b) in by_type.get("Real", {}).items():
                scale = None
                if s.transform is not None:
                    pos = {int(j): k for k, j in enumerate(s.transform[0])}
                    if any(j in pos for j in d):
                        f = np.array([s.transform[1][pos[j]] if j in pos else 1.0 for j in d])
                        o = np.array([s.transform[2][pos[j]] if j in pos else 0.0 for j in d])
                        scale = (f, o)
                groups.append((L, np.array(d, dtype=np.intp), np.array(b, dtype=np.intp), scale))
            s.groups = groups
            for p in s.other_inputs:
                p.groups = [
                    (L, np.array(d, dtype=np.intp), np.array(b, dtype=np.intp))
                    for L, (d, b) in by_type.get(p.type, {}).items()
                ]
        self.order = self._evaluation_order(by_name, incoming)
        self._by_name = by_name

    @staticmethod
    def _connector_problems(system: System, libraries) -> list[str]:
        """Connectors the system file declares, checked against the FMUs (kind and ssc: type)."""
        problems = []
        kinds = {
            "input": "input",
            "output": "output",
            "parameter": "parameter",
            "calculatedParameter": "calculatedParameter",
            "inout": None,
        }
        for c in system.components:
            variables = libraries[c.name].variables
            for k in c.connectors:
                v = variables.get(k.name)
                if v is None:
                    problems.append(f"component {c.name!r}: connector {k.name!r} is not a variable of its FMU")
                    continue
                if kinds.get(k.kind, v.causality) not in (None, v.causality):
                    problems.append(
                        f"component {c.name!r}: connector {k.name!r} has kind {k.kind!r}, its FMU variable is a "
                        f"{v.causality}"
                    )
                if k.type is not None and k.type != v.type:
                    problems.append(
                        f"component {c.name!r}: connector {k.name!r} is declared ssc:{k.type}, its FMU variable is "
                        f"{v.type}"
                    )
        return problems

    @staticmethod
    def _coerce_parameters(instance: str, lib: FmuLibrary, values: dict, where: str) -> list[str]:
        """Convert and range-check ``values`` in place; return every problem."""
        problems = []
        for var, value in values.items():
            v = lib.variables.get(var)
            if v is None:
                settable = sorted(n for n, x in lib.variables.items() if x.causality == "parameter")
                problems.append(
                    f"{where}unknown variable {instance}.{var}; the parameters of {instance!r} are {', '.join(settable)}"
                )
            elif v.causality not in ("parameter", "input"):
                problems.append(f"{where}{instance}.{var} is a {v.causality}, not a parameter or input")
            else:
                try:
                    values[var] = coerce(value, v.type, variable=v)
                except ValueError as e:
                    problems.append(f"{where}{instance}.{var} = {value!r}: {e} ({var} is {v.type})")
        return problems

    # -- structure ------------------------------------------------------------------------------

    @staticmethod
    def _feedthrough(libraries, incoming) -> dict[str, bool]:
        """Whether an instance's connected outputs depend directly on its connected inputs."""
        out = {}
        for name, lib in libraries.items():
            md = lib.model_description
            connected = {d.name for _, _, d in incoming[name]}
            ft = False
            for u in md.outputs:
                deps = u.dependencies
                if deps is None:  # not declared: depends on every input (FMI 2.0 default)
                    ft = ft or bool(connected)
                else:
                    ft = ft or any(d.name in connected for d in deps)
            out[name] = ft
        return out

    def _evaluation_order(self, by_name, incoming) -> list[Slot]:
        """Feedthrough instances in dependency order (file order breaks ties)."""
        ft = [s for s in self.slots if s.feedthrough]
        ft_names = {s.name for s in ft}
        deps = {s.name: {src for src, _, _ in incoming[s.name] if src in ft_names and src != s.name} for s in ft}
        order, done = [], set()
        while len(order) < len(ft):
            ready = [s for s in ft if s.name not in done and deps[s.name] <= done]
            if not ready:
                loop = sorted(n for n in ft_names if n not in done)
                raise ConfigurationError(
                    [
                        f"algebraic loop through the direct feedthrough of {', '.join(loop)}: "
                        "declare output dependencies in the FMUs, or use coupling = 'jacobi'"
                    ]
                )
            order.append(ready[0])
            done.add(ready[0].name)
        return order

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
            np.take(self.bus, s.gather, out=s.inputs)
            if s.transform is not None:
                idx, factor, offset = s.transform
                s.inputs[idx] = s.inputs[idx] * factor + offset
            s.instance.set_batch(s.in_batch)
        if s.other_inputs:
            buses = self.buses
            for p in s.other_inputs:
                np.take(buses[p.type], p.gather, out=p.values)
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
        if math.isfinite(bus.sum()):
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
        except BaseException as e:
            error = e
            self.error = e
            raise
        finally:
            for o in started:
                try:
                    o.finish(self, error)
                except Exception as e:  # an observer failing to finish must not hide the run's error
                    if error is None:
                        error = e
                        raise

    def _ticks(self, progress):
        base, start = self.base_ns, self.start_ns
        n_ticks = (self.stop_ns - start) // base
        every = max(1, round(0.1 * NS / base))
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
    from .system import load_system

    ex = Execution(load_system(path), **kwargs)
    try:
        ex.run()
    finally:
        ex.close()
    return ex
