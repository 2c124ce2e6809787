"""The FMU adapter: one FMI 2.0 co-simulation instance, over fmpy, with batched value transfer.

Two layers, as in fmpy: the loaded library (:class:`FmuLibrary`, fmpy's FMU2Slave holding the raw
ctypes functions) and the instance (:class:`FmuInstance`). Status codes become exceptions in
exactly one place, :meth:`FmuInstance._check`, which raises :class:`FmuError` naming the
instance, the call, the simulation time and the FMU's last log lines.

Life cycle of an instance (the order FMI 2.0 requires)::

    FmuInstance(library, name)            fmi2Instantiate
    setup_experiment(start, stop)         fmi2SetupExperiment
    set_values({...})                     start values of parameters and inputs
    enter_initialization_mode()
    [set / get]                           initial values
    exit_initialization_mode()
    {set / get / do_step}*                values move in batches (:class:`Batch`)
    terminate(); free()                   fmi2Terminate, fmi2FreeInstance

Which FMI library an FMU carries matters in two places, and :attr:`FmuLibrary.native` says it
(the project's library exports ``cosim_fmi2_bridge_version``, :mod:`build_fmu.bridge`):

- logging: the project's library always passes warnings and errors to the logger, so instances
  are created with loggingOn = false unless debug messages are asked for; pythonfmu's binary
  drops every message, errors included, unless loggingOn = true, so its instances always get it;
- exit: a process that loaded pythonfmu's binary can abort at interpreter exit (docs/pitfalls.md,
  pythonfmu 9), so :meth:`FmuLibrary.needs_hard_exit` tells the CLI and the test session to leave
  with ``os._exit``; with only the project's library loaded the process exits normally.

Libraries are loaded once per process and kept loaded (fmpy's ``FMU2Slave`` objects stay
referenced): nothing requires it of the project's library, which may be freed, unloaded and
loaded again (tests/test_bridge.py does), but loading costs a few milliseconds per instance.
"""

from __future__ import annotations

import ctypes
import itertools
import weakref
from collections import deque
from pathlib import Path

from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

from cosim.core.fmu_library import FmuError, FmuLibrary, StepDiscarded, Variable, transfer_type

__all__ = [
    "INT32_MAX",
    "INT32_MIN",
    "Batch",
    "FmuError",
    "FmuInstance",
    "FmuLibrary",
    "StepDiscarded",
    "Variable",
    "transfer_type",
]

STATUS = ("OK", "Warning", "Discard", "Error", "Fatal", "Pending")
LOG_LINES = 50

#: ctypes element of each FMI 2 transfer type (fmi2Boolean is an int; Enumeration travels as Integer).
_C_TYPES = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "Boolean": ctypes.c_int, "String": ctypes.c_char_p}

#: The range of fmi2Integer (a C int, 32 bits on every platform FMI 2 binaries exist for).
INT32_MIN, INT32_MAX = -(2**31), 2**31 - 1

FMI2_LAST_SUCCESSFUL_TIME = 2  # fmi2StatusKind
FMI2_TERMINATED = 3


# fmpy's native logger proxy (which formats the variadic message) keeps one global target, the
# last one registered: so every instance registers the same dispatcher, and messages are routed
# to their instance by the componentEnvironment pointer, which is the instance's id here.
_LOG_TARGETS: dict[int, weakref.ref[FmuInstance]] = {}
_NEXT_ENV = itertools.count(1)


def _dispatch_log(env, instance_name, status, category, message):
    ref = _LOG_TARGETS.get(env or 0)
    inst = ref() if ref is not None else None
    if inst is not None:
        inst._on_log(status, category, message)


_DISPATCH = fmi2CallbackLoggerTYPE(_dispatch_log)


class Batch:
    """Preallocated value references and values of one transfer type for one instance.

    ``values`` is a ctypes array (double, int, or char* for String; Enumeration variables travel
    in Integer batches); :meth:`FmuInstance.get_batch` fills it with one FMI call and
    :meth:`FmuInstance.set_batch` sends it with one call. The strings an fmi2GetString call
    returns belong to the FMU and are valid until its next call: read them at once.
    """

    __slots__ = ("names", "type", "n", "vrs", "values")

    def __init__(self, variables: list[Variable]):
        types = {v.transfer_type for v in variables}
        if len(types) > 1:
            raise ValueError(f"a batch holds one type, got {sorted(types)}")
        self.names = [v.name for v in variables]
        self.type = types.pop() if types else "Real"
        if self.type not in _C_TYPES:
            raise ValueError(f"variables of type {self.type} cannot be transferred in batches")
        self.n = len(variables)
        self.vrs = (ctypes.c_uint * self.n)(*[v.vr for v in variables])
        self.values = (_C_TYPES[self.type] * self.n)()


class FmuInstance:
    """One FMI 2.0 co-simulation instance (life cycle in the module docstring)."""

    def __init__(self, library: FmuLibrary, name: str, *, logging_on: bool | None = None):
        self.library = library
        self.name = name
        self.variables = library.variables
        self.log: deque[str] = deque(maxlen=LOG_LINES)
        self.time: float | None = None
        self._terminated = False
        self._freed = False
        self._initialized = False
        self.fatal = False
        self.failed = False  # a call returned fmi2Error or worse: not reused (InstancePool)
        self.on_log = None  # optional callable(instance, status, category, message)
        self._slave = library.new_slave(name)
        if logging_on is None:  # debug messages only when asked for; pythonfmu's binary needs it on
            logging_on = not library.native
        self.logging_on = bool(logging_on)  # what fmi2Instantiate was given
        f = self._slave._functions
        self._do_step = f["fmi2DoStep"]
        self._get = {t: f[f"fmi2Get{t}"] for t in _C_TYPES}
        self._set = {t: f[f"fmi2Set{t}"] for t in _C_TYPES}
        self._env = next(_NEXT_ENV)
        _LOG_TARGETS[self._env] = weakref.ref(self)
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = _DISPATCH
        self._callbacks.componentEnvironment = self._env
        from fmpy import calloc, free

        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(ctypes.byref(self._callbacks))
        except Exception:  # pragma: no cover - fmpy without its native logging helper
            pass
        self._slave.callbacks = self._callbacks
        comp = self._slave.fmi2Instantiate(
            name.encode(),
            1,
            library.model_description.guid.encode(),
            (Path(library.unzip_dir) / "resources").as_uri().encode(),
            ctypes.byref(self._callbacks),
            0,
            1 if logging_on else 0,
        )
        if not comp:
            raise FmuError(name, "fmi2Instantiate", "Error", None, list(self.log), f"FMU {library.path.name}")
        self._slave.component = comp
        self._component = comp

    # -- logging ------------------------------------------------------------------------------

    def _on_log(self, status, category, message):
        text = message.decode("utf-8", "replace") if message else ""
        label = STATUS[status] if 0 <= status < len(STATUS) else str(status)
        self.log.append(f"[{label}] {text}")
        if self.on_log is not None:
            self.on_log(self.name, label, (category or b"").decode("utf-8", "replace"), text)

    def _check(self, status: int, call: str) -> None:
        """The one place where an FMI status becomes an exception."""
        if status > 1:
            self.failed = True
            if status == 4:
                self.fatal = True  # FMI 2.0: no further call to this FMU, not even freeInstance
            label = STATUS[status] if status < len(STATUS) else str(status)
            raise FmuError(self.name, call, label, self.time, list(self.log))

    def _call(self, call: str, *args) -> None:
        try:
            getattr(self._slave, call)(self._component, *args)
        except FMICallException as e:
            self._check(max(e.status, 2), call)

    # -- life cycle ---------------------------------------------------------------------------

    def setup_experiment(self, start: float, stop: float | None = None) -> None:
        self.time = start
        self._initialized = True
        self._call("fmi2SetupExperiment", 0, 0.0, start, 1 if stop is not None else 0, stop or 0.0)

    def enter_initialization_mode(self) -> None:
        self._call("fmi2EnterInitializationMode")

    def exit_initialization_mode(self) -> None:
        self._call("fmi2ExitInitializationMode")

    def do_step(self, t: float, h: float) -> None:
        """fmi2DoStep from t over h [s]."""
        self.time = t
        status = self._do_step(self._component, t, h, 1)
        if status:
            if status == 2:
                self._discarded()
            self._check(status, "fmi2DoStep")
        self.time = t + h

    def _discarded(self) -> None:
        """After fmi2Discard: ask the FMU whether it wants to terminate, and how far it got."""
        f = self._slave._functions
        terminated, last = False, None
        flag = ctypes.c_int(0)
        try:
            if f["fmi2GetBooleanStatus"](self._component, FMI2_TERMINATED, ctypes.byref(flag)) == 0:
                terminated = bool(flag.value)
        except (KeyError, OSError):  # pragma: no cover - a library without the status functions
            pass
        real = ctypes.c_double(0.0)
        try:
            if f["fmi2GetRealStatus"](self._component, FMI2_LAST_SUCCESSFUL_TIME, ctypes.byref(real)) == 0:
                last = real.value
        except (KeyError, OSError):  # pragma: no cover
            pass
        raise StepDiscarded(
            self.name, "fmi2DoStep", self.time, list(self.log), terminated=terminated, last_successful_time=last
        )

    def terminate(self) -> None:
        if not self._terminated and not self._freed and not self.fatal:
            self._terminated = True
            self._call("fmi2Terminate")

    def reset(self) -> None:
        """fmi2Reset: the instance as after fmi2Instantiate (start values), for another run.

        FMI 2.0 allows it in every state but after fmi2Fatal (a run stopped in initialization
        mode too, where fmi2Terminate is not allowed). Raises FmuError when the FMU refuses.
        """
        if self._freed or self.fatal or self.failed:
            raise FmuError(self.name, "fmi2Reset", "Error", self.time, list(self.log), "instance not reusable")
        self._call("fmi2Reset")
        self.time = None
        self._terminated = False
        self._initialized = False
        self.log.clear()

    def free(self) -> None:
        """fmi2FreeInstance (the library stays loaded)."""
        if not self._freed:
            self._freed = True
            # not after fmi2Fatal (FMI 2.0), and, with pythonfmu's binary, not before setup:
            # freeing its instance that was never set up crashes at the next garbage collection
            if not self.fatal and (self._initialized or self.library.native):
                self._slave.fmi2FreeInstance(self._component)
            _LOG_TARGETS.pop(self._env, None)

    # -- values -------------------------------------------------------------------------------

    def variable(self, name: str) -> Variable:
        try:
            return self.variables[name]
        except KeyError:
            raise KeyError(f"FMU {self.library.path.name} (instance {self.name!r}) has no variable {name!r}") from None

    def batch(self, names: list[str]) -> Batch:
        """A :class:`Batch` for these variables (all of one type)."""
        return Batch([self.variable(n) for n in names])

    def get_batch(self, b: Batch) -> None:
        """Fill ``b.values`` with one FMI get call."""
        if b.n:
            status = self._get[b.type](self._component, b.vrs, b.n, b.values)
            if status:
                self._check(status, f"fmi2Get{b.type}")

    def set_batch(self, b: Batch) -> None:
        """Send ``b.values`` with one FMI set call."""
        if b.n:
            status = self._set[b.type](self._component, b.vrs, b.n, b.values)
            if status:
                self._check(status, f"fmi2Set{b.type}")

    def set_values(self, values: dict[str, object]) -> None:
        """Set start values by name, any type (strings included); not for hot paths."""
        for name, value in values.items():
            v = self.variable(name)
            vr = [v.vr]
            t = v.transfer_type
            call = {"Real": "setReal", "Integer": "setInteger", "Boolean": "setBoolean", "String": "setString"}.get(t)
            if call is None:
                raise ValueError(f"{self.name}.{name}: cannot set a variable of type {v.type}")
            if t == "String":
                value = [str(value)]
            elif t == "Boolean":
                value = [bool(value)]
            elif t == "Integer":
                value = int(value)
                if not INT32_MIN <= value <= INT32_MAX:  # ctypes would silently keep the low 32 bits
                    raise ValueError(
                        f"{self.name}.{name} = {value}: outside the fmi2Integer range {INT32_MIN} to {INT32_MAX}"
                    )
                value = [value]
            else:
                value = [float(value)]
            try:
                getattr(self._slave, call)(vr, value)
            except FMICallException as e:
                self._check(max(e.status, 2), f"fmi2{call[0].upper()}{call[1:]}")

    def get_values(self, names: list[str]) -> dict[str, object]:
        """Read values by name, any type; not for hot paths."""
        out = {}
        for name in names:
            v = self.variable(name)
            call = {"Real": "getReal", "Integer": "getInteger", "Boolean": "getBoolean", "String": "getString"}[
                v.transfer_type
            ]
            try:
                value = getattr(self._slave, call)([v.vr])[0]
            except FMICallException as e:
                self._check(max(e.status, 2), f"fmi2{call[0].upper()}{call[1:]}")
            if v.transfer_type == "Boolean":
                value = bool(value)  # fmpy hands fmi2Boolean back as an int
            out[name] = value.decode() if isinstance(value, bytes) else value
        return out


class InstancePool:
    """FMU instances kept between runs in one process, reset (fmi2Reset) instead of freed.

    A sweep worker runs the same FMUs many times: :meth:`take` gives an idle instance of the
    same library and name (reset when it was given back) or instantiates one; :meth:`give`
    resets an instance and keeps it, or frees it when it failed (an fmi2Error or worse) or the
    FMU refuses the reset. Only FMUs with the project's FMI library are kept (pythonfmu's own
    binary is freed as before). ``created`` and ``reused`` count what happened.
    """

    def __init__(self):
        self._idle: dict[tuple, list[FmuInstance]] = {}
        self.created = 0
        self.reused = 0

    def take(self, library: FmuLibrary, name: str, *, logging_on: bool | None = None) -> FmuInstance:
        idle = self._idle.get((library, name, logging_on))
        if idle:
            self.reused += 1
            return idle.pop()
        self.created += 1
        inst = FmuInstance(library, name, logging_on=logging_on)
        inst._pool_key = (library, name, logging_on)
        return inst

    def give(self, inst: FmuInstance) -> None:
        key = getattr(inst, "_pool_key", None)
        if key is None or not inst.library.native or inst.failed or inst.fatal:
            inst.free()
            return
        try:
            inst.reset()
        except FmuError:
            inst.free()
            return
        self._idle.setdefault(key, []).append(inst)

    def idle(self) -> int:
        """How many instances are kept."""
        return sum(len(v) for v in self._idle.values())

    def close(self) -> None:
        """Free every kept instance."""
        for insts in self._idle.values():
            for inst in insts:
                inst.free()
        self._idle.clear()
