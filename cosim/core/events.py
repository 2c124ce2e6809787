"""Scenario events: timed changes of variables during a run (a fault, a gust, a setpoint jump).

In a scenario file (**contract**)::

    [[events]]
    time = 30.0                                   # simulated seconds
    set = { "plant.rotor_health_1" = 0.6 }        # one or more variables, each instance.name

    [[events]]
    time = 40.0
    ramp = 2.0                                    # optional: linear over 2 s (Real only)
    set = { "plant.wind_speed" = 3.0 }

and on the command line, repeatable: ``--event TIME[+RAMP]:NAME=VALUE[,NAME=VALUE...]``, e.g.
``--event "30:plant.rotor_health_1=0.6"`` or ``--event "40+2:plant.wind_speed=3"``.

A libcosim scenario file (JSON, as libcosim's ``scenario_parser`` reads it: ``defaults`` with
``model``, ``variable``, ``action``; ``events`` with ``time``, ``model``, ``variable``,
``action``, ``value``) is read by :func:`load_libcosim` (``cosim run --scenario-events FILE``):
its models are this system's instance names, ``override`` sets the value, ``bias`` adds the
value to what the variable holds at that time, ``reset`` restores the value it had before the
first event that touched it. Its ``end`` is not used (the scenario's stop time is); YAML
scenario files are not read.

Rules, checked before the run with every problem listed (:func:`check_events`): an event sets a
tunable parameter or an input that no connection drives, with a value of the variable's type; a
ramp sets Real variables only. An event at or after the stop time is a warning
(:func:`late_events`), not an error: a shortened run of a scenario with events is legitimate. Events act between communication points, at the first tick at or
after their time, in the order given; a ramp then moves the value linearly from what it was at
that tick to the target, at every tick, reaching it at time + ramp. Each applied change is
reported to the :class:`EventManipulator`'s listeners (the recorder's ``/events`` channel and
``/log``, the run's summary) with the time actually applied.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from cosim.core.master import NS, Execution, Manipulator
from cosim.core.wiring import coerce


@dataclass(frozen=True)
class Event:
    """One timed change: at ``time`` [s], set each ``instance.variable`` of ``values``."""

    time: float
    values: dict[str, object]
    ramp: float = 0.0
    where: str = ""  # where it was given (file:line or --event '...'), for messages
    action: str = "set"  # or, from libcosim scenario files, "bias" (add) and "reset" (restore)

    def __post_init__(self):
        object.__setattr__(self, "values", dict(self.values))


@dataclass
class Applied:
    """An event's change as applied: ``time`` [s] is the tick it took effect at."""

    time: float
    scheduled: float
    variable: str
    value: object
    ramp: float = 0.0

    def as_dict(self) -> dict:
        return {
            "time": self.time,
            "scheduled": self.scheduled,
            "variable": self.variable,
            "value": self.value,
            "ramp": self.ramp,
        }


def _number(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float)) and math.isfinite(v)


#: The latest event time and the longest ramp [s]: simulation time is counted in int64 nanoseconds.
MAX_TIME = 9.0e9


def parse_table(items: object, where: Callable[[int], str]) -> tuple[list[Event], list[str]]:
    """``[[events]]`` of a scenario file: (events, problems); ``where(i)`` names event i's place."""
    if not isinstance(items, list):
        return [], [f"{where(0)}: events must be an array of tables ([[events]])"]
    events, problems = [], []
    for i, item in enumerate(items):
        event, bad = parse_event(item, where(i))
        events += [event] if event is not None else []
        problems += bad
    return events, problems


def parse_event(item: object, at: str) -> tuple[Event | None, list[str]]:
    """One table of ``[[events]]`` at place ``at``: (its event, or None; its problems)."""
    if not isinstance(item, dict):
        return None, [f"{at}: an event must be a table with time and set"]
    problems = []
    unknown = sorted(set(item) - {"time", "set", "ramp"})
    if unknown:
        problems.append(f"{at}: unknown key(s) {', '.join(unknown)}; an event has time, set and ramp")
    t = item.get("time")
    ramp = item.get("ramp", 0.0)
    for key, v in (("time", t), ("ramp", ramp)):
        if not _number(v) or v < 0:
            problems.append(f"{at}: {key} = {v!r} must be a number of seconds >= 0")
        elif v > MAX_TIME:
            problems.append(f"{at}: {key} = {v!r} must be at most {MAX_TIME:g} s (int64 nanoseconds)")
    values = _flatten(item.get("set"), at, problems)
    if _number(t) and 0 <= t <= MAX_TIME and _number(ramp) and 0 <= ramp <= MAX_TIME and values:
        return Event(float(t), values, float(ramp), at), problems
    return None, problems


def _flatten(table: object, at: str, problems: list[str]) -> dict[str, object]:
    """``{"plant.a" = 1}`` or TOML's dotted ``{plant = {a = 1}}`` -> ``{"plant.a": 1}``."""
    if not isinstance(table, dict) or not table:
        problems.append(
            f'{at}: set must be a table of "instance.variable" = value, e.g. {{ "plant.rotor_health_1" = 0.6 }}'
        )
        return {}
    out = {}
    for key, value in table.items():
        if isinstance(value, dict):
            for var, v in value.items():
                out[f"{key}.{var}"] = v
        else:
            out[key] = value
    for key, value in list(out.items()):
        instance, dot, var = key.partition(".")
        if not dot or not instance or not var:
            problems.append(f"{at}: {key!r} must be instance.variable, e.g. plant.rotor_health_1")
            del out[key]
        elif isinstance(value, (dict, list)):
            problems.append(f"{at}: {key} must be a number, boolean or string")
            del out[key]
    return out


def parse_option(items: list[str]) -> tuple[list[Event], list[str]]:
    """``--event TIME[+RAMP]:NAME=VALUE[,NAME=VALUE...]`` options: (events, problems)."""
    events, problems = [], []
    for item in items:
        at = f"--event {item!r}"
        when, colon, sets = item.partition(":")
        t_text, plus, ramp_text = when.partition("+")
        try:
            t = float(t_text)
            ramp = float(ramp_text) if plus else 0.0
        except ValueError:
            t = ramp = math.nan
        in_range = math.isfinite(t) and 0 <= t <= MAX_TIME and math.isfinite(ramp) and 0 <= ramp <= MAX_TIME
        if not colon or not in_range:
            problems.append(f"{at} must be TIME[+RAMP]:NAME=VALUE[,NAME=VALUE...], e.g. 30:plant.rotor_health_1=0.6")
            continue
        values = {}
        for part in sets.split(","):
            name, eq, value = part.partition("=")
            if not eq or "." not in name.strip():
                problems.append(f"{at}: {part!r} must be instance.variable=value")
                continue
            values[name.strip()] = value.strip()
        if values:
            events.append(Event(t, values, ramp, at))
    return events, problems


LIBCOSIM_ACTIONS = {"override": "set", "bias": "bias", "reset": "reset"}


def load_libcosim(path) -> tuple[list[Event], list[str]]:
    """A libcosim scenario file (module docstring): (events, problems)."""
    import json
    from pathlib import Path

    from cosim.util.limits import ConfigFileError, read_config

    path = Path(path)
    try:
        data = json.loads(read_config(path, "a libcosim scenario (.json)").decode())
    except ConfigFileError as e:
        return [], [f"{path}: {e}"]
    except (OSError, UnicodeDecodeError) as e:
        return [], [f"{path}: cannot read the scenario events: {e}"]
    except RecursionError:
        return [], [f"{path}: nested too deeply to read (arrays or objects inside each other)"]
    except json.JSONDecodeError as e:
        return [], [f"{path}:{e.lineno}: not valid JSON ({e.msg}); libcosim scenario files are read as JSON only"]
    if not isinstance(data, dict) or not isinstance(data.get("events"), list):
        return [], [f'{path}: a libcosim scenario is an object with "events": [{{"time", "model", "variable", ...}}]']
    defaults = data.get("defaults") or {}
    if not isinstance(defaults, dict):
        return [], [f'{path}: "defaults" = {defaults!r} must be an object of defaults ("model", "variable", "action")']
    events, problems = [], []
    for i, item in enumerate(data["events"]):
        at = f"{path}: events[{i}]"
        found = len(problems)
        e = {**defaults, **item} if isinstance(item, dict) else {}
        t, model, var = e.get("time"), e.get("model"), e.get("variable")
        action = LIBCOSIM_ACTIONS.get(e.get("action", "override"))
        if not _number(t) or t < 0:
            problems.append(f"{at}: time = {t!r} must be a number of seconds >= 0")
        if not isinstance(model, str) or not isinstance(var, str):
            problems.append(f"{at}: model and variable must name an instance and one of its variables")
        if action is None:
            problems.append(f"{at}: action {e.get('action')!r} must be one of {', '.join(LIBCOSIM_ACTIONS)}")
        if action != "reset" and "value" not in e:
            problems.append(f"{at}: an {e.get('action', 'override')} needs a value")
        if len(problems) == found:
            events.append(Event(float(t), {f"{model}.{var}": e.get("value")}, 0.0, at, action))
    return events, problems


def override(events: tuple[Event, ...], fields: dict[str, object]) -> tuple[tuple[Event, ...], list[str]]:
    """Events with fields replaced, as sweeps and ``--set`` name them: ``events.N.time``,
    ``events.N.ramp``, ``events.N.set.instance.variable`` (``fields`` without the ``events.``)."""
    out, problems = list(events), []
    for key, value in fields.items():
        index, _, field_name = key.partition(".")
        if not index.isdigit() or int(index) >= len(out):
            problems.append(
                f"events.{key}: the scenario has {len(out)} event(s); name one as events.N.time, "
                "events.N.ramp or events.N.set.instance.variable with N from 0"
            )
            continue
        e = out[int(index)]
        if field_name in ("time", "ramp"):
            try:
                number = float(value)
            except (TypeError, ValueError):
                number = math.nan
            if not (math.isfinite(number) and number >= 0):
                problems.append(f"events.{key} = {value!r} must be a number of seconds >= 0")
                continue
            out[int(index)] = Event(
                number if field_name == "time" else e.time,
                e.values,
                number if field_name == "ramp" else e.ramp,
                e.where,
            )
        elif field_name.startswith("set.") and "." in field_name[4:]:
            out[int(index)] = Event(e.time, {**e.values, field_name[4:]: value}, e.ramp, e.where)
        else:
            problems.append(f"events.{key}: an event's fields are time, ramp and set.instance.variable")
    return tuple(out), problems


def check_events(events: list[Event], ex: Execution) -> list[str]:
    """Every problem of ``events`` against the loaded system (module docstring's rules)."""
    problems = []
    driven = {(k.end_element, k.end_connector) for k in ex.system.connections}
    by_name = {s.name: s for s in ex.slots}
    for e in events:
        for key, value in e.values.items():
            instance, _, name = key.partition(".")
            slot = by_name.get(instance)
            if slot is None:
                problems.append(f"{e.where}: no instance {instance!r} (instances: {', '.join(by_name)})")
                continue
            var = slot.instance.variables.get(name)
            if var is None:
                problems.append(f"{e.where}: instance {instance!r} has no variable {name!r}")
                continue
            tunable = var.causality == "parameter" and var.variability == "tunable"
            if not (tunable or var.causality == "input"):
                problems.append(
                    f"{e.where}: {key} is a {var.variability} {var.causality}: an event may set a tunable "
                    "parameter or an input that no connection drives"
                )
                continue
            if var.causality == "input" and (instance, name) in driven:
                problems.append(f"{e.where}: {key} is driven by a connection; an event may set only an undriven input")
                continue
            if e.action == "bias" and var.type not in ("Real", "Integer"):
                problems.append(f"{e.where}: a bias adds to a number; {key} is {var.type}")
                continue
            try:
                if e.action == "bias":  # what it adds to is known only then: a finite number
                    v = coerce(value, var.type)
                    if not math.isfinite(v):
                        raise ValueError("expected a finite number to add")
                elif e.action != "reset":  # the declared bounds and finiteness, before the run
                    coerce(value, var.type, variable=var)
            except ValueError as err:
                problems.append(f"{e.where}: {key} = {value!r}: {err} ({var.type} variable)")
                continue
            if e.ramp > 0 and var.type != "Real":
                problems.append(f"{e.where}: ramp applies to Real variables only; {key} is {var.type}")
    return problems


def late_events(events: list[Event], stop_time: float) -> list[str]:
    """Warnings for events that never act because the run ends first (a shortened run of a
    scenario with events, say): not errors, the run is still what was asked for."""
    return [
        f"{e.where}: time = {e.time:g} s is not before the stop time {stop_time:g} s: it will not act"
        for e in events
        if e.time >= stop_time
    ]


@dataclass
class _Ramp:
    instance: str
    name: str
    v0: float
    v1: float
    t0_ns: int
    t1_ns: int
    event: Event
    key: str


@dataclass
class EventManipulator(Manipulator):
    """Applies events at their ticks (module docstring); ``listeners`` get each :class:`Applied`."""

    events: list[Event]
    listeners: list[Callable[[Applied], None]] = field(default_factory=list)
    applied: list[Applied] = field(default_factory=list)

    def __post_init__(self):
        self._queue = sorted(enumerate(self.events), key=lambda p: (p[1].time, p[0]))
        self._next = 0
        self._ramps: list[_Ramp] = []
        self._original: dict[str, object] = {}  # each variable's value before its first event
        self._next_ns = round(self._queue[0][1].time * NS) if self._queue else None

    def before_tick(self, ex: Execution, n: int, t_ns: int) -> None:
        if self._ramps:
            self._advance_ramps(ex, t_ns)
        while self._next_ns is not None and t_ns - ex.start_ns >= self._next_ns:
            event = self._queue[self._next][1]
            self._next += 1
            self._next_ns = round(self._queue[self._next][1].time * NS) if self._next < len(self._queue) else None
            self._apply(ex, event, t_ns)

    def next_tick(self, ex: Execution, n: int) -> int | None:
        """The tick of the next event, or ``n`` while a ramp runs (:meth:`Manipulator.next_tick`)."""
        if self._ramps:
            return n
        if self._next_ns is None:
            return None
        return max(n, -(-self._next_ns // ex.base_ns))  # the first tick with t - start >= the event's time

    def _apply(self, ex: Execution, event: Event, t_ns: int) -> None:
        t = (t_ns - ex.start_ns) / NS
        for key, value in event.values.items():
            instance, _, name = key.partition(".")
            inst = ex.slot(instance).instance
            var = inst.variables[name]
            if key not in self._original:
                self._original[key] = inst.get_values([name])[name]
            if event.action == "reset":
                target = self._original[key]
            elif event.action == "bias":
                target = inst.get_values([name])[name] + coerce(value, var.type)
            else:
                target = coerce(value, var.type)
            if event.ramp > 0:
                v0 = float(ex.slot(instance).instance.get_values([name])[name])
                ramp = _Ramp(instance, name, v0, float(target), t_ns, t_ns + round(event.ramp * NS), event, key)
                self._ramps = [r for r in self._ramps if r.key != key] + [ramp]
                self._tell(Applied(t, event.time, key, v0, event.ramp))
            else:
                self._ramps = [r for r in self._ramps if r.key != key]  # a later set ends a ramp
                ex.set_input(instance, name, target)
                self._tell(Applied(t, event.time, key, target))

    def _advance_ramps(self, ex: Execution, t_ns: int) -> None:
        done = []
        for r in self._ramps:
            if t_ns >= r.t1_ns:
                ex.set_input(r.instance, r.name, r.v1)
                done.append(r)
                self._tell(Applied((t_ns - ex.start_ns) / NS, r.event.time + r.event.ramp, r.key, r.v1))
            else:
                ex.set_input(r.instance, r.name, r.v0 + (r.v1 - r.v0) * (t_ns - r.t0_ns) / (r.t1_ns - r.t0_ns))
        if done:
            self._ramps = [r for r in self._ramps if r not in done]

    def _tell(self, a: Applied) -> None:
        self.applied.append(a)
        for listener in self.listeners:
            listener(a)
