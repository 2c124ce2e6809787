"""A pythonfmu slave base class with declared units and dependencies and lazily computed outputs.

Life cycle, as the FMU binary calls it (FMI 2.0 co-simulation)::

    __init__                 declare every variable (also run by the builder, so it must be cheap)
    set parameters, inputs   marks the slave dirty
    setup_experiment         sets the internal time
    enter_initialization_mode
    set / get                a get first validates the parameters (prepare) and evaluates outputs
    exit_initialization_mode validates the parameters once more (fmi2Fatal with a message if not)
    repeat:
        set inputs           marks the slave dirty
        get outputs          evaluate() if dirty: outputs follow the inputs of this instant
        do_step(t, h)        evaluate() if dirty, then step() advances internal state to t + h
    terminate

Outputs are computed on demand: a controller's outputs at a communication point are a function of
the inputs set at that point (direct feedthrough, declared in ModelStructure), so that a
Gauss-Seidel master sees no artificial delay and a Jacobi master sees exactly one step.

A parameter problem is written to the FMU log with status Error, naming the parameter, its value
and the allowed range, and then raised: the project's FMI library (``build_fmu/bridge``) answers
the call with fmi2Error; pythonfmu's own binary, the fallback, answers every exception with
fmi2Fatal and drops its text, so the log line is what says what is wrong there.

Values through the project's FMI library (its buffer protocol, ``build_fmu/bridge/cosim_fmi2.c``):
:meth:`QuadSlave.fmi2_buffers` hands the library one array of doubles and one of ints indexed by
value reference, which mirror the attributes; the library writes inputs into them and reads every
value out of them without calling Python, and calls :meth:`QuadSlave.fmi2_sync` before a read
when inputs were written or outputs changed since the last one. A slave none of whose outputs
depends on an input (the plant, the trajectory) publishes its outputs at the end of its step,
so that a master's get after the step calls no Python: one Python call per step. With pythonfmu's binary the
``get_*``/``set_*`` methods serve instead.
"""

from __future__ import annotations

import operator
import sys
from array import array
from collections.abc import Sequence
from dataclasses import dataclass
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Initial, Fmi2Status

from .buffers import BOOLEAN, INTEGER, REAL, io_plan, python_pull, python_push

#: References to slave modules' globals that pythonfmu's binary releases (QuadSlave.__init_subclass__).
_MODULE_GLOBALS_REFS: list[dict] = []
#: The module the project's FMI library puts in sys.modules before it imports a slave.
BRIDGE_MARKER = "_cosim_fmi2_bridge"
#: kinds of the buffer protocol: the FMI type of each value reference, and 0x10 for inputs
_KIND = {Real: 1, Integer: 2, Boolean: 3, String: 4}
_DIRECT = 0x10


class ParameterError(ValueError):
    """A parameter (or a design input) is outside its domain."""


@dataclass(frozen=True)
class Declaration:
    """One FMU variable: what :meth:`QuadSlave.declare` was told."""

    name: str
    type: type
    causality: str
    variability: str
    unit: str
    description: str
    depends_on: tuple[str, ...] | None
    initial_depends_on: tuple[str, ...] | None
    min: float | int | None = None
    max: float | int | None = None
    allowed: tuple[str, ...] | None = None


_TYPES = {float: Real, int: Integer, bool: Boolean, str: String}


class QuadSlave(Fmi2Slave):
    """Base class of the project's four slaves (see the module docstring for the life cycle).

    Subclasses declare variables in ``__init__`` with :meth:`declare` and override:

    - :meth:`prepare`: validate parameters and compute what depends on them only (gains);
      return a list of problems (empty when valid); :meth:`check_parameters` when the
      validation alone is cheaper;
    - :meth:`evaluate`: compute the outputs from the current inputs and internal state;
    - :meth:`step`: advance internal state from ``t`` to ``t + h``.

    Class attribute ``time_dependent``: whether outputs change with time alone (re-evaluate
    after every step even when no input was set).
    """

    time_dependent = False

    def __init_subclass__(cls, **kwargs):
        """Keep one reference to the defining module's globals per class definition.

        pythonfmu 0.7's binary, at every fmi2Instantiate, imports the module named in
        slavemodule.txt, executes its code once more to find the slave class, and then releases a
        reference it does not own on that module's globals (``Py_DECREF`` on the borrowed
        ``PyModule_GetDict``). Left alone, the module's dict is freed after one to a few
        instantiations in a process: "module has no attribute ...", segmentation faults, heap
        corruption at exit. The re-executed code defines the slave class again, so this hook
        adds exactly the reference that the binary takes away, before it takes it (and one spare
        at the first import).
        """
        super().__init_subclass__(**kwargs)
        if BRIDGE_MARKER in sys.modules:  # the project's FMI library takes no reference it does not own
            return
        module = sys.modules.get(cls.__module__)
        if module is not None:
            _MODULE_GLOBALS_REFS.append(module.__dict__)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.decls: list[Declaration] = []
        self._names: dict[type, dict[int, str]] = {t: {} for t in _TYPES.values()}
        self._parameter_vrs: set[int] = set()
        self._tunable_vrs: set[int] = set()  # parameters a step takes up itself (no new prepare)
        self._getters: dict = {}
        self._dirty = True
        self._prepared = False
        self.time = 0.0
        self._fast = False  # True once the FMI library took the buffers (fmi2_buffers)
        self._eager = False  # set with the buffers: a step publishes its outputs (do_step)

    # -- declaration -------------------------------------------------------------------------

    def declare(
        self,
        name: str,
        start,
        causality: str,
        *,
        description: str,
        unit: str = "",
        variability: str | None = None,
        depends_on: Sequence[str] | None = None,
        initial_depends_on: Sequence[str] | None = None,
        min: float | None = None,
        max: float | None = None,
        allowed: Sequence[str] | None = None,
    ) -> None:
        """Declare one variable and set its start value as an attribute of the same name.

        Parameters
        ----------
        name : str
            Variable name (also the attribute name).
        start : float, int, bool or str
            Start value; its Python type gives the FMI type.
        causality : {"parameter", "calculatedParameter", "input", "output"}
        description : str
            What the variable is, with its frame where it has one.
        unit : str
            Unit of a Real variable ("" for dimensionless).
        variability : str, optional
            FMI variability; default ``fixed`` for parameters, ``continuous`` for Real inputs and
            outputs, ``discrete`` for other inputs and outputs. A ``tunable`` parameter may be set
            during a run: it does not run :meth:`prepare` again, the slave takes it up in its step.
        depends_on : sequence of str, optional
            Outputs only: the inputs this output depends on at the same communication point
            (ModelStructure/Outputs). Default: none.
        initial_depends_on : sequence of str, optional
            Outputs and calculated parameters: the knowns they depend on during initialization
            (ModelStructure/InitialUnknowns). Default: ``depends_on`` plus every parameter.
        min, max : float or int, optional
            Real and Integer variables: the inclusive bounds written to modelDescription.xml
            (FMI 2.0 ``min``/``max``); an open bound (rho in (0, 1)) is the closed one here and
            the strict test is :meth:`prepare`'s.
        allowed : sequence of str, optional
            String variables: the values :meth:`prepare` accepts. FMI 2.0 has no enumeration of
            strings, so they are named in the description (appended when it does not name them).
        """
        vtype = _TYPES[type(start)]
        if (min is not None or max is not None) and vtype not in (Real, Integer):
            raise TypeError(f"{name}: min/max apply to Real and Integer variables only")
        if allowed is not None:
            if vtype is not String:
                raise TypeError(f"{name}: allowed values apply to String variables only")
            allowed = tuple(allowed)
            if not all(repr(a) in description or a in description.replace(",", " ").split() for a in allowed):
                description = f"{description}; one of: {', '.join(allowed)}"
        if variability is None:
            if causality in ("parameter", "calculatedParameter"):
                variability = "fixed"
            else:
                variability = "continuous" if vtype is Real else "discrete"
        initial = None
        if causality == "parameter":
            initial = Fmi2Initial.exact
        elif causality == "calculatedParameter":
            initial = Fmi2Initial.calculated
        setattr(self, name, start)
        kwargs = dict(
            causality=getattr(Fmi2Causality, causality),
            variability=getattr(Fmi2Variability, variability),
            description=description,
        )
        if initial is not None:
            kwargs["initial"] = initial
        var = vtype(name, **kwargs)
        self.register_variable(var, nested=False)
        self._names[vtype][var.value_reference] = name
        if causality == "parameter":
            self._parameter_vrs.add(var.value_reference)
            if variability == "tunable":
                self._tunable_vrs.add(var.value_reference)
        self.decls.append(
            Declaration(
                name=name,
                type=vtype,
                causality=causality,
                variability=variability,
                unit=unit,
                description=description,
                depends_on=tuple(depends_on) if depends_on is not None else None,
                initial_depends_on=tuple(initial_depends_on) if initial_depends_on is not None else None,
                min=min,
                max=max,
                allowed=allowed,
            )
        )

    # -- hooks for subclasses ----------------------------------------------------------------

    def prepare(self) -> list[str]:
        """Validate parameters, compute parameter-only quantities; return problems."""
        return []

    def check_parameters(self) -> list[str]:
        """The problems :meth:`prepare` would return, without computing anything from the values.

        The host checks a run's values with it before any FMU is loaded; a slave whose
        ``prepare`` computes something costly (the posture's LQR gains) overrides it with its
        checks alone. The default runs :meth:`prepare`.
        """
        return self.prepare()

    def evaluate(self) -> None:
        """Compute the outputs from the current inputs and state."""

    def step(self, t: float, h: float) -> bool:
        """Advance internal state from t to t + h; return False to reject the step (Discard)."""
        return True

    # -- machinery ---------------------------------------------------------------------------

    def fail(self, problems: Sequence[str]) -> None:
        """Log every problem with status Error, then raise :class:`ParameterError`."""
        for p in problems:
            self.log(f"{self.instance_name}: {p}", Fmi2Status.error)
        raise ParameterError(f"{self.instance_name}: " + "; ".join(problems))

    def _refresh(self) -> None:
        if not self._prepared:
            problems = self.prepare()
            if problems:
                self.fail(problems)
            self._prepared = True
            self._push_all = True  # calculated parameters and start values changed
        self.evaluate()
        self._dirty = False
        if self._fast:
            self._flags[1] = 1

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self.time = float(start_time)
        self._dirty = True

    def exit_initialization_mode(self):
        self._prepared = False
        self._refresh()

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self._fast:
            flags = self._flags
            if flags[0]:
                self._pull()
            if self._dirty:
                self._refresh()
            ok = self.step(current_time, step_size)
            self.time = current_time + step_size
            if self.time_dependent:
                self._dirty = True
            if self._eager:
                # no output depends on an input: the outputs at t + h are published now, and the
                # next get needs no call into Python (one call per step)
                if self._dirty:
                    self._refresh()
                if not self._library_io:
                    self._push()
            else:
                flags[1] = 1
            return ok
        if self._dirty:
            self._refresh()
        ok = self.step(current_time, step_size)
        self.time = current_time + step_size
        self._dirty = True if self.time_dependent else self._dirty
        return ok

    # -- the FMI library's buffer protocol (module docstring) -----------------------------------

    def fmi2_buffers(self):
        """(reals, ints, flags, kinds) for the project's FMI library; called once per instance."""
        n = len(self.vars)
        kinds = bytearray(n)
        real_in, int_in, bool_in = [], [], []
        real_out, int_out = [], []
        decls = {d.name: d for d in self.decls}
        for vr, var in self.vars.items():
            vtype = type(var)
            kind = _KIND[vtype]
            decl = decls[var.name]
            if decl.causality == "input" and vtype is not String:
                kind |= _DIRECT
                (real_in if vtype is Real else int_in if vtype is Integer else bool_in).append((vr, decl.name))
            if vtype is not String:
                (real_out if vtype is Real else int_out).append((vr, decl.name, decl.causality == "output"))
            kinds[vr] = kind
        self._reals = array("d", bytes(8 * n))
        self._ints = array("i", bytes(4 * n))
        self._flags = array("i", [0, 1])
        # the copies, made by the library (fmi2_io_plans) or by _pull and _push
        self._pull_io = io_plan(
            [(vr, n, k) for pairs, k in ((real_in, REAL), (int_in, INTEGER), (bool_in, BOOLEAN)) for vr, n in pairs]
        )
        self._push_io = tuple(  # (outputs only, every value)
            io_plan([(vr, n, k) for out, k in ((real_out, REAL), (int_out, INTEGER)) for vr, n, o in out if o or a])
            for a in (0, 1)
        )
        self._library_io = False  # True once the library makes the copies (fmi2_io_plans)
        self._push_all = True
        self._fast = True
        #: whether a step publishes its outputs itself (do_step): none of them depends on an input
        self._eager = not any(d.depends_on for d in self.decls if d.causality == "output")
        self._push()
        return self._reals, self._ints, self._flags, bytes(kinds)

    def fmi2_io_plans(self):
        """The copies between the buffers and the attributes, for the FMI library to make in C
        around do_step and fmi2_sync (after fmi2_buffers): then these copy nothing themselves."""
        self._library_io = True
        return (self.__dict__, *self._pull_io, *self._push_io[0], *self._push_io[1], self._eager)

    def fmi2_sync(self) -> None:
        """Take the inputs the library wrote, evaluate if needed, and publish every value."""
        if self._library_io:
            if self._dirty:
                self._refresh()
            return
        if self._flags[0]:
            self._pull()
        if self._dirty:
            self._refresh()
        self._push()

    def _pull(self) -> None:
        python_pull(self._pull_io, self._reals, self._ints, self.__dict__)
        self._flags[0] = 0
        if not self._eager:  # no output depends on an input: new inputs change none of them
            self._dirty = True

    def _push(self) -> None:
        python_push(self._push_io[self._push_all], self._reals, self._ints, self.__dict__)
        self._push_all = False
        self._flags[1] = 0

    def _get(self, vtype, vrs, cast):
        if self._dirty:
            self._refresh()
        if not vrs:
            return []
        d = self.__dict__
        key = (vtype, tuple(vrs))
        getter = self._getters.get(key)
        if getter is None:  # a master asks for the same batch every step: build its getter once
            names = self._names[vtype]
            getter = self._getters[key] = (operator.itemgetter(*[names[vr] for vr in vrs]), cast, len(vrs))
        items, cast_, n = getter
        values = items(d)
        if n == 1:
            values = (values,)
        return [cast_(v) for v in values] if vtype is not Real else list(values)

    def _set(self, vtype, vrs, values, cast):
        d = self.__dict__
        names = self._names[vtype]
        for vr, v in zip(vrs, values):
            d[names[vr]] = cast(v)
            if vr in self._parameter_vrs and vr not in self._tunable_vrs:
                self._prepared = False
        self._dirty = True
        if self._fast:  # keep the buffers the attributes' mirror (the library reads them directly)
            buf = self._reals if vtype is Real else self._ints if vtype is not String else None
            if buf is not None:
                for vr in vrs:
                    buf[vr] = d[names[vr]]
            self._push_all = True
            self._flags[1] = 1

    def get_real(self, vrs):
        return self._get(Real, vrs, float)

    def get_integer(self, vrs):
        return self._get(Integer, vrs, int)

    def get_boolean(self, vrs):
        return self._get(Boolean, vrs, bool)

    def get_string(self, vrs):
        return self._get(String, vrs, str)

    def set_real(self, vrs, values):
        self._set(Real, vrs, values, float)

    def set_integer(self, vrs, values):
        self._set(Integer, vrs, values, int)

    def set_boolean(self, vrs, values):
        self._set(Boolean, vrs, values, bool)

    def set_string(self, vrs, values):
        self._set(String, vrs, values, str)

    # -- model description (build time only) ------------------------------------------------

    def to_xml(self, model_options: dict | None = None) -> Element:
        """pythonfmu's description plus units and a complete ModelStructure (docs/pitfalls.md, pythonfmu 1)."""
        self._dirty = False  # start values are the declared ones; do not evaluate at build time
        root = super().to_xml(model_options or {})
        variables = root.find("ModelVariables")
        units = set()
        for decl, node in zip(self.decls, variables):
            if decl.unit and decl.type is Real:
                node.find("Real").set("unit", decl.unit)
                units.add(decl.unit)
            for bound in ("min", "max"):
                value = getattr(decl, bound)
                if value is not None:
                    node.find(decl.type.__name__).set(
                        bound, repr(float(value)) if decl.type is Real else str(int(value))
                    )
        if units:
            ud = Element("UnitDefinitions")
            for u in sorted(units):
                SubElement(ud, "Unit", name=u)
            root.insert(list(root).index(root.find("CoSimulation")) + 1, ud)

        root.remove(root.find("ModelStructure"))
        structure = SubElement(root, "ModelStructure")
        index = {d.name: str(i + 1) for i, d in enumerate(self.decls)}
        parameters = [d.name for d in self.decls if d.causality == "parameter"]
        outputs = [d for d in self.decls if d.causality == "output"]
        if outputs:
            node = SubElement(structure, "Outputs")
            for d in outputs:
                deps = " ".join(index[n] for n in (d.depends_on or ()))
                SubElement(node, "Unknown", index=index[d.name], dependencies=deps)
        initial = [d for d in self.decls if d.causality in ("output", "calculatedParameter")]
        if initial:
            node = SubElement(structure, "InitialUnknowns")
            for d in initial:
                names = d.initial_depends_on
                if names is None:
                    names = tuple(d.depends_on or ()) + tuple(parameters)
                deps = " ".join(sorted({index[n] for n in names}, key=int))
                SubElement(node, "Unknown", index=index[d.name], dependencies=deps)
        return root
