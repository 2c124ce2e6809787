"""How a system is wired before anything is instantiated: times, connections, parameters, buses.

:func:`wire` checks a :class:`~cosim.core.system.System` against its loaded FMUs and lays out what
the master (:mod:`cosim.core.master`) builds its instances and buffers from: the run's interval and
base step, each instance's step, every connection resolved to its two variables (types,
causalities, connectors and SSP transformations checked), the parameter values converted to
their FMI types (:func:`coerce`), and the buses, one contiguous array per FMI type holding
every instance's outputs of interest. Every problem of a system is listed at once
(:class:`ConfigurationError`); nothing here calls an FMU, so nothing needs freeing when it
fails.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cosim.core.fmi import INT32_MAX, INT32_MIN, FmuError, FmuLibrary, Variable
from cosim.core.system import System
from cosim.util.problems import ProblemsError, with_article
from cosim.util.units import NS

#: The FMI 2 transfer types other than Real, in the order their batches are handled.
OTHER_TYPES = ("Integer", "Boolean", "String")
#: Every transfer type, in bus order.
TYPES = ("Real", *OTHER_TYPES)

#: A connection into an instance: (source instance, source variable, destination variable).
Incoming = tuple[str, Variable, Variable]


class ConfigurationError(ProblemsError):
    """The system cannot be run as described; ``problems`` lists every problem."""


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
    its value. With ``variable`` (the :class:`~cosim.core.fmi.Variable` the value is for), the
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
        return check_typed(out, fmi_type, variable=variable)
    if isinstance(value, bool):
        raise ValueError("expected a Real number")
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError("expected a Real number") from None
    return check_typed(out, fmi_type, variable=variable)


#: The Python type of a value of each FMI type, as :func:`coerce` returns it.
PYTHON_TYPES = {"Real": float, "Integer": int, "Enumeration": int, "Boolean": bool, "String": str}


def is_typed(value: object, fmi_type: str) -> bool:
    """Whether ``value`` is already a value of ``fmi_type`` as :func:`coerce` returns it (nothing to convert)."""
    return type(value) is PYTHON_TYPES.get(fmi_type)


def check_typed(value, fmi_type: str, *, variable: Variable | None = None):
    """``value``, already of FMI type ``fmi_type``, after the checks :func:`coerce` makes of a
    converted value: the fmi2Integer range, an Enumeration's items, a finite Real and the declared
    ``min``/``max`` (the last three with ``variable``). ValueError as :func:`coerce`'s."""
    if fmi_type in ("Integer", "Enumeration"):
        if not INT32_MIN <= value <= INT32_MAX:
            raise ValueError(f"outside the fmi2Integer range {INT32_MIN} to {INT32_MAX}")
        if fmi_type == "Enumeration" and variable is not None and variable.items:
            if value not in {v for _, v in variable.items}:
                raise ValueError(
                    f"not an item of {variable.declared_type or 'the enumeration'}: expected one of "
                    f"{_items_text(variable)}"
                )
    elif fmi_type == "Real" and variable is not None and not math.isfinite(value):
        raise ValueError("expected a finite Real number")
    if fmi_type in ("Integer", "Enumeration", "Real"):
        _check_bounds(value, variable)
    return value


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


@dataclass
class Wiring:
    """What :func:`wire` found: everything the master needs to build a run, checked."""

    start_ns: int
    stop_ns: int
    base_ns: int
    steps_ns: dict[str, int]  # instance -> step size
    incoming: dict[str, list[Incoming]]  # instance -> its connected inputs, in file order
    linear: dict[tuple[str, str], tuple[float, float]]  # (instance, input) -> (factor, offset)
    outputs: dict[str, dict[str, list[str]]]  # instance -> FMI type -> names on the bus, in bus order
    offsets: dict[str, dict[str, int]]  # FMI type -> instance -> index of its first output on the bus
    sizes: dict[str, int]  # FMI type -> length of its bus
    feedthrough: dict[str, bool]  # instance -> its connected outputs depend on its connected inputs
    parameters: dict[str, dict[str, object]]  # instance -> values set before initialization, converted

    def bus_index(self, fmi_type: str, instance: str, name: str) -> int:
        """Where output ``instance.name`` of transfer type ``fmi_type`` is on its bus."""
        return self.offsets[fmi_type][instance] + self.outputs[instance][fmi_type].index(name)


def check_request(system: System, stop, step_sizes: dict, parameters: dict, progress_interval: float) -> None:
    """The run's own arguments: a stop time, a progress interval, overrides only for instances the system has."""
    problems = []
    if not (isinstance(progress_interval, (int, float)) and math.isfinite(progress_interval) and progress_interval > 0):
        problems.append(f"progress interval = {progress_interval!r} s must be a finite number > 0")
    if stop is None:
        problems.append("no stop time: give one (--stop-time) or put it in the system's DefaultExperiment")
    elif not (isinstance(stop, (int, float)) and math.isfinite(stop) and stop > 0):
        problems.append(f"stop time = {stop!r} s must be a finite number > 0")
    for name in list(step_sizes) + list(parameters):
        if name not in system.names:
            problems.append(f"unknown instance {name!r}; the system has {', '.join(system.names)}")
    if problems:
        raise ConfigurationError(problems)


def load_libraries(system: System) -> dict[str, FmuLibrary]:
    """Every component's FMU, loaded once (ConfigurationError lists every one that cannot be read)."""
    libraries, problems = {}, []
    for c in system.components:
        try:
            libraries[c.name] = FmuLibrary.load(c.source)
        except FmuError as e:  # FmuLibrary.load turns fmpy's exceptions of every kind into one
            problems.append(f"component {c.name!r}: {e}")
    if problems:
        raise ConfigurationError(problems)
    return libraries


def wire(
    system: System,
    libraries: dict[str, FmuLibrary],
    *,
    stop: float,
    step_sizes: dict[str, float],
    parameters: dict[str, dict[str, object]],
    record_outputs: dict[str, list[str]] | None,
) -> Wiring:
    """Check ``system`` against its FMUs and lay it out (module docstring); ``parameters`` are converted in place.

    ``record_outputs`` (``{instance: [names]}``) limits the buses to those outputs and the
    connected ones; None keeps every output.
    """
    times, problems = {}, []
    for what, value in (("start time", system.start_time), ("stop time", stop)):  # stop: absolute, as FMI's
        try:
            times[what] = seconds_to_ns(float(value), what)
        except ValueError as e:
            problems.append(str(e))
    if problems:
        raise ConfigurationError(problems)
    start_ns, stop_ns = times["start time"], times["stop time"]
    if stop_ns <= start_ns:
        raise ConfigurationError([f"stop time {stop!r} s must be after the start time {system.start_time!r} s"])
    steps_ns = _step_sizes(system, libraries, step_sizes)
    base_ns, problems = _base_step(system, steps_ns, step_sizes, stop_ns - start_ns)
    problems += connector_problems(system, libraries)
    incoming, linear, more = _connections(system, libraries)
    problems += more
    bound, more = _parameters(system, libraries, parameters)
    problems += more
    if problems:
        raise ConfigurationError(problems)
    outputs = _bus_outputs(system, libraries, incoming, record_outputs)
    offsets: dict[str, dict[str, int]] = {t: {} for t in TYPES}
    sizes = dict.fromkeys(TYPES, 0)
    for c in system.components:
        for t in TYPES:
            offsets[t][c.name] = sizes[t]
            sizes[t] += len(outputs[c.name][t])
    return Wiring(
        start_ns=start_ns,
        stop_ns=stop_ns,
        base_ns=base_ns,
        steps_ns=steps_ns,
        incoming=incoming,
        linear=linear,
        outputs=outputs,
        offsets=offsets,
        sizes=sizes,
        feedthrough=feedthrough(libraries, incoming),
        parameters={c.name: {**bound[c.name], **parameters.get(c.name, {})} for c in system.components},
    )


def _step_sizes(system: System, libraries, step_sizes: dict[str, float]) -> dict[str, int]:
    """Each instance's step in ns: the override, the system's hint, the FMU's default, the base step."""
    steps_ns, problems = {}, []
    for c in system.components:
        h = step_sizes.get(c.name, c.step_size)
        if h is None:
            h = libraries[c.name].default_step or system.base_step
        if h is None:
            problems.append(f"instance {c.name!r}: no step size (StepSizeHint, FMU default experiment or base step)")
            continue
        try:
            if not (math.isfinite(h) and h > 0):
                raise ValueError(f"step size of {c.name!r} = {h!r} s must be > 0")
            steps_ns[c.name] = seconds_to_ns(float(h), f"step size of {c.name!r}")
        except (ValueError, TypeError) as e:
            problems.append(str(e))
    if problems:
        raise ConfigurationError(problems)
    return steps_ns


def _base_step(system: System, steps_ns: dict[str, int], step_sizes: dict, total_ns: int) -> tuple[int, list[str]]:
    """The base step (the system's, else the gcd of the steps) and the steps that do not fit it."""
    if system.base_step is not None and not step_sizes:
        try:
            base = seconds_to_ns(system.base_step, "base step")
        except ValueError as e:
            return 0, [str(e)]
    else:
        base = 0
        for h in steps_ns.values():
            base = math.gcd(base, h)
    problems = [
        f"step size of {name!r} ({h / NS!r} s) is not a multiple of the base step {base / NS!r} s"
        for name, h in steps_ns.items()
        if h % base
    ]
    problems += [
        f"stop time {total_ns / NS!r} s is not a multiple of the step size of {name!r} ({h / NS!r} s)"
        for name, h in steps_ns.items()
        if total_ns % h
    ]
    return base, problems


def _connections(system: System, libraries) -> tuple[dict[str, list[Incoming]], dict, list[str]]:
    """Every connection resolved and checked: incoming per instance, linear transformations, problems."""
    problems: list[str] = []
    incoming: dict[str, list[Incoming]] = {c.name: [] for c in system.components}
    linear: dict[tuple[str, str], tuple[float, float]] = {}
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
        problems += _connection_problems(k, src, dst)
        tr = k.transformation
        if (
            tr is not None
            and tr.kind == "Linear"
            and src.type == dst.type == "Real"
            and (tr.factor, tr.offset) != (1.0, 0.0)
        ):
            linear[(k.end_element, dst.name)] = (tr.factor, tr.offset)
        if any(d.name == dst.name for _, _, d in incoming[k.end_element]):
            problems.append(f"connection {k}: input {k.end_element}.{dst.name} is connected twice")
        incoming[k.end_element].append((k.start_element, src, dst))
    return incoming, linear, problems


def _connection_problems(k, src: Variable, dst: Variable) -> list[str]:
    """What is wrong with one connection: causalities, types, its transformation."""
    problems = []
    if src.causality != "output":
        problems.append(f"connection {k}: the start {src.name!r} is {with_article(src.causality)}, not an output")
    if dst.causality != "input":
        problems.append(f"connection {k}: the end {dst.name!r} is {with_article(dst.causality)}, not an input")
    if src.transfer_type != dst.transfer_type:
        problems.append(
            f"connection {k}: types differ ({src.type} -> {dst.type}); connect variables of the same FMI "
            "type (Enumeration and Integer both travel as fmi2Integer)"
        )
    elif src.transfer_type not in TYPES:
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
    return problems


def _parameters(system: System, libraries, parameters: dict) -> tuple[dict[str, dict], list[str]]:
    """The overrides and the system file's bindings, converted; a binding overridden is never checked."""
    problems = []
    for name, values in parameters.items():
        problems += coerce_parameters(name, libraries[name], values, "")
    bound = {}
    for c in system.components:
        values = {k: v for k, v in c.parameters.items() if k not in parameters.get(c.name, {})}
        problems += coerce_parameters(c.name, libraries[c.name], values, f"{system_label(system)}: ")
        bound[c.name] = values
    return bound, problems


def _bus_outputs(system: System, libraries, incoming, record_outputs) -> dict[str, dict[str, list[str]]]:
    """Per instance and transfer type, the outputs on the bus: every one, or the recorded and connected ones."""
    used: dict[str, set[str]] = {c.name: set() for c in system.components}
    for conns in incoming.values():
        for src_name, src, _ in conns:
            used[src_name].add(src.name)
    outputs = {}
    for c in system.components:
        per_type: dict[str, list[str]] = {t: [] for t in TYPES}
        for v in libraries[c.name].outputs():
            if v.transfer_type in per_type:
                per_type[v.transfer_type].append(v.name)
        if record_outputs is not None:
            wanted = set(record_outputs.get(c.name, ())) | used[c.name]
            per_type = {t: [n for n in names if n in wanted] for t, names in per_type.items()}
        outputs[c.name] = per_type
    return outputs


def evaluation_order(w: Wiring, names: list[str]) -> list[str]:
    """The feedthrough instances in dependency order (``names``' order breaks ties).

    ConfigurationError names an algebraic loop.
    """
    ft = [n for n in names if w.feedthrough[n]]
    deps = {n: {src for src, _, _ in w.incoming[n] if w.feedthrough[src] and src != n} for n in ft}
    order: list[str] = []
    done: set[str] = set()
    while len(order) < len(ft):
        ready = [n for n in ft if n not in done and deps[n] <= done]
        if not ready:
            loop = sorted(n for n in ft if n not in done)
            raise ConfigurationError(
                [
                    f"algebraic loop through the direct feedthrough of {', '.join(loop)}: "
                    "declare output dependencies in the FMUs, or use coupling = 'jacobi'"
                ]
            )
        order.append(ready[0])
        done.add(ready[0])
    return order


def connector_problems(system: System, libraries) -> list[str]:
    """Connectors the system file declares, checked against the FMUs (kind and ssc: type)."""
    problems = []
    checked = ("input", "output", "parameter", "calculatedParameter")  # an SSP inout may be either
    for c in system.components:
        variables = libraries[c.name].variables
        for k in c.connectors:
            v = variables.get(k.name)
            if v is None:
                problems.append(f"component {c.name!r}: connector {k.name!r} is not a variable of its FMU")
                continue
            if k.kind in checked and k.kind != v.causality:
                problems.append(
                    f"component {c.name!r}: connector {k.name!r} has kind {k.kind!r}, its FMU variable is "
                    f"{with_article(v.causality)}"
                )
            if k.type is not None and k.type != v.type:
                problems.append(
                    f"component {c.name!r}: connector {k.name!r} is declared ssc:{k.type}, its FMU variable is {v.type}"
                )
    return problems


def coerce_parameters(instance: str, lib: FmuLibrary, values: dict, where: str) -> list[str]:
    """Convert and range-check ``values`` in place; return every problem.

    A value already of its variable's FMI type (a run's resolved values,
    :class:`cosim.scenario.resolve.ResolvedRun`) is taken as it is and only range-checked
    (:func:`check_typed`); the others (a system file's bindings, a caller's text) are converted.
    """
    problems = []
    for var, value in values.items():
        v = lib.variables.get(var)
        if v is None:
            settable = sorted(n for n, x in lib.variables.items() if x.causality == "parameter")
            problems.append(
                f"{where}unknown variable {instance}.{var}; the parameters of {instance!r} are {', '.join(settable)}"
            )
        elif v.causality not in ("parameter", "input"):
            problems.append(f"{where}{instance}.{var} is {with_article(v.causality)}, not a parameter or input")
        else:
            try:
                if is_typed(value, v.type):
                    values[var] = check_typed(value, v.type, variable=v)
                else:
                    values[var] = coerce(value, v.type, variable=v)
            except ValueError as e:
                problems.append(f"{where}{instance}.{var} = {value!r}: {e} ({var} is {v.type})")
    return problems


def feedthrough(libraries, incoming) -> dict[str, bool]:
    """Whether an instance's connected outputs depend directly on its connected inputs."""
    out = {}
    for name, lib in libraries.items():
        md = lib.model_description
        connected = {d.name for _, _, d in incoming[name]}
        # an output without declared dependencies depends on every input (FMI 2.0 default)
        out[name] = any(
            bool(connected) if u.dependencies is None else any(d.name in connected for d in u.dependencies)
            for u in md.outputs
        )
    return out
