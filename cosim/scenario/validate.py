"""Every problem with a run's parameter values, found before any FMU is instantiated.

``cosim run``, ``cosim check`` and ``cosim sweep`` call :func:`check_values` (through
:func:`validate_scenario` and the sweep's ``prepare``) after the system is resolved and before
the master loads a binary, and exit 2 listing every problem, each at the place the value came
from (``file:line`` of a scenario file, ``--set NAME=VALUE``, the system file, a sweep key).

What is checked, per instance:

- every component (any FMU): the name is a variable of its modelDescription, a parameter or an
  input, and the value converts to its FMI type (the master's own conversion, ``coerce``);
- the project's four FMUs (recognised by model name and author): the declared bounds and
  allowed strings of :meth:`quadfmu.QuadSlave.declare` (the same ``min``/``max`` the FMUs'
  modelDescription.xml carries), then the model package's own rules, by running the slave's
  ``check_parameters`` (its ``prepare`` without what is computed from the values, such as the
  posture's LQR gains) on the values in this process without an FMU (presets, enumerations, open
  intervals such as rho in (0, 1), w_min below w_max, waypoints that parse, ...). The slave
  returns structured problems (:mod:`quadmodel.problems`: the parameter, its value, what would
  be right); :meth:`Problem.of_model` reads their fields and :meth:`Problem.about` words them, so
  the model's sentences are no interface (docs/design.md, "Problems as data").

:func:`typed_values` is the run's one conversion of its values (docs/design.md, "A parameter's
path"): :func:`cosim.scenario.resolve.resolve_run` keeps what it returns.

:data:`CHECKS` is the one entry point: a list of functions ``(component, library, values) ->
list[Problem]`` that :func:`check_values` runs for every component. Generic checks of a foreign
FMU's declared min/max, enumerations and ranges belong there (one more function in the list).
"""

from __future__ import annotations

import importlib.util
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from cosim.core.wiring import coerce
from cosim.util.problems import ProblemsError, with_article

#: The author the project's slaves write in their modelDescription (with a model name of
#: build_fmu.builder.SLAVES, that is how an FMU is recognised as one of the project's).
PROJECT_AUTHOR = "quadcopter-cosim"


@dataclass(frozen=True)
class Problem:
    """One problem: the instance, the variable it is about (or None) and what is wrong.

    ``message`` is the sentence without the instance; ``subject`` says whether it begins with
    the variable's name (``rho = 2.0 must be ...``), so that :attr:`text` names it as
    ``attitude.rho = 2.0 ...``, or not (``attitude: unknown variable ...``).
    """

    instance: str
    name: str | None
    message: str
    subject: bool = False

    @property
    def key(self) -> str | None:
        return f"{self.instance}.{self.name}" if self.name else None

    @property
    def text(self) -> str:
        """The sentence as the command line prints it, with the instance (module docstring)."""
        return f"{self.instance}.{self.message}" if self.subject else f"{self.instance}: {self.message}"

    @classmethod
    def about(cls, instance: str, name: str, value, expected: str, *, unit: str = "", wrong: str | None = None):
        """A problem of one variable's value: the one place where the host words such problems."""
        shown = f"{name} = {value!r}" + (f" {unit}" if unit else "")
        return cls(instance, name, f"{shown}: {wrong}" if wrong else f"{shown} must be {expected}", True)

    @classmethod
    def of_model(cls, instance: str, found) -> Problem:
        """A problem the model's checks returned: its fields (quadmodel.problems.Problem), never its wording."""
        name = getattr(found, "name", None)
        if name is None:  # not a structured problem (a model function that raised): its text as it is
            return cls(instance, None, str(found))
        return cls.about(instance, name, found.value, found.expected, unit=found.unit, wrong=found.wrong)


class ValidationError(ProblemsError):
    """Parameter values that the FMUs would reject; ``problems`` lists every one, located."""


# -- the project's slaves, without an FMU ---------------------------------------------------------

_SLAVE_CLASSES: dict[str, type] = {}


def _slave_class(model: str):
    """The slave class of one of the project's FMUs, imported from its script (cached)."""
    if model in _SLAVE_CLASSES:
        return _SLAVE_CLASSES[model]
    from build_fmu.builder import FMU_SRC, SLAVES

    script = FMU_SRC / SLAVES[model]
    # a private module name: the FMUs' own copies of the slave modules never collide with it
    spec = importlib.util.spec_from_file_location(f"_cosim_validate_{script.stem}", script)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    cls = getattr(module, model)
    _SLAVE_CLASSES[model] = cls
    return cls


def project_model(library) -> str | None:
    """The model name if ``library`` (an :class:`~cosim.core.fmi.FmuLibrary`) is one of the project's FMUs."""
    from build_fmu.builder import SLAVES

    md = library.model_description
    if md.modelName in SLAVES and (md.author or "") == PROJECT_AUTHOR:
        return md.modelName
    return None


def slave_declarations(model: str) -> dict:
    """``name -> Declaration`` of one of the project's slaves (what its FMU declares)."""
    return {d.name: d for d in _slave_class(model)(instance_name="validate").decls}


def _bound_text(value) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def model_problems(model: str, instance: str, values: dict[str, object]) -> list[Problem]:
    """Every problem of ``values`` (already of their FMI types) for the project's ``model``.

    The declared bounds and allowed strings first; then the slave's own ``prepare`` on the
    values that passed them (the others keep their start values, so each problem is named once).
    """
    cls = _slave_class(model)
    slave = cls(instance_name=instance)
    decls = {d.name: d for d in slave.decls}
    problems: list[Problem] = []
    out_of_bounds: dict[str, Problem] = {}  # name -> the declaration's problem, if prepare says nothing
    for name, value in values.items():
        d = decls.get(name)
        if d is None or d.causality != "parameter":
            continue
        if d.allowed is not None and value not in d.allowed:
            # keep the start value: prepare then checks everything else (a bad preset stops it)
            problems.append(Problem.about(instance, name, value, f"one of {', '.join(d.allowed)}"))
            continue
        if isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value):
            lo, hi = d.min, d.max
            if (lo is not None and value < lo) or (hi is not None and value > hi):
                if lo is not None and hi is not None:
                    rng = f"in [{_bound_text(lo)}, {_bound_text(hi)}]"
                else:
                    rng = f">= {_bound_text(lo)}" if lo is not None else f"<= {_bound_text(hi)}"
                out_of_bounds[name] = Problem.about(instance, name, value, rng, unit=d.unit or "")
        setattr(slave, name, value)
    try:
        found = slave.check_parameters()
    except Exception as e:  # a model function that raises instead of returning its problems
        found = [f"{type(e).__name__}: {e}"]
    model = [Problem.of_model(instance, p) for p in found]
    mentioned = {p.name for p in model}
    # the model's own words first (open intervals, what 0 means); the declared bounds otherwise
    return problems + model + [p for n, p in out_of_bounds.items() if n not in mentioned]


# -- the checks -------------------------------------------------------------------------------


def check_names_and_types(component, library, values: dict[str, object]) -> tuple[list[Problem], dict]:
    """Names that the FMU does not declare as parameters or inputs, values not of their type."""
    problems = []
    typed = {}
    for name, value in values.items():
        v = library.variables.get(name)
        if v is None:
            settable = sorted(n for n, x in library.variables.items() if x.causality == "parameter")
            problems.append(
                Problem(component.name, name, f"unknown variable {name}; the parameters are {', '.join(settable)}")
            )
        elif v.causality not in ("parameter", "input"):
            problems.append(
                Problem(component.name, name, f"{name} is {with_article(v.causality)}, not a parameter or input", True)
            )
        else:
            try:
                # a foreign FMU's declared bounds and enumeration items; the project's own FMUs
                # say it better by their model rules (check_project_model), so only the type here
                own = project_model(library) is not None
                typed[name] = coerce(value, v.type, variable=None if own else v)
            except ValueError as e:
                problems.append(Problem.about(component.name, name, value, v.type, wrong=f"{e} ({name} is {v.type})"))
    return problems, typed


def check_project_model(component, library, values: dict[str, object]) -> list[Problem]:
    """The model package's rules for the project's FMUs (:func:`model_problems`); others: none."""
    model = project_model(library)
    if model is None:
        return []
    key = (model, component.name, tuple(sorted((k, type(v).__name__, v) for k, v in values.items())))
    if key not in _MEMO:  # a sweep checks the same values of an instance for many runs
        _MEMO[key] = model_problems(model, component.name, values)
    return list(_MEMO[key])


_MEMO: dict[tuple, list[Problem]] = {}


#: The checks run on the typed values of every component (module docstring).
CHECKS: list[Callable] = [check_project_model]


def check_values(system, parameters: dict[str, dict[str, object]]) -> list[Problem]:
    """Every problem of the effective parameter values of a run of ``system`` (:func:`typed_values`)."""
    return typed_values(system, parameters)[0]


def typed_values(system, parameters: dict[str, dict[str, object]]) -> tuple[list[Problem], dict, dict]:
    """Every problem of the effective parameter values of a run of ``system``, the values converted
    to their FMI types, and the FMUs read for it: the one conversion of a run's values.

    Parameters
    ----------
    system : cosim.core.system.System
    parameters : dict
        ``instance -> {variable: value}`` overrides (TOML values or command-line strings); the
        system file's own values are checked with them.

    Returns
    -------
    problems : list of Problem
        Empty when every value is valid.
    values : dict
        ``instance -> {variable: typed value}``: the system file's values, then the overrides,
        each of its FMI type (those that convert; an instance whose FMU cannot be read: none).
    libraries : dict
        ``instance -> FmuLibrary`` of the FMUs that could be read.
    """
    from cosim.core.fmi import FmuLibrary

    problems: list[Problem] = [
        Problem(inst, None, f"unknown instance {inst!r}; the system has {', '.join(system.names)}")
        for inst in parameters
        if inst not in system.names
    ]
    values_by_instance: dict[str, dict] = {}
    libraries = {}
    for c in system.components:
        try:
            libraries[c.name] = library = FmuLibrary.load(c.source)
        except Exception:  # FmuError or fmpy's plain exceptions: the master reports them in its words
            continue
        values = {**c.parameters, **parameters.get(c.name, {})}
        found, typed = check_names_and_types(c, library, values)
        values_by_instance[c.name] = typed
        problems += found
        for check in CHECKS if values else ():
            problems += check(c, library, typed)
    return problems, values_by_instance, libraries


# -- located messages -----------------------------------------------------------------------------


def _scenario_file_values(scenario) -> tuple[dict[str, object], str | None]:
    """The parameters written in the scenario's own .toml file, and its text (for lines)."""
    src = scenario.source
    if src is None or Path(src).suffix.lower() != ".toml":
        return {}, None
    from cosim.scenario.load import ScenarioError, load_scenario

    try:
        text = Path(src).read_text()
        return load_scenario(src).flat_parameters(), text
    except (OSError, ScenarioError):
        return {}, None


def locate_print_problems(scenario, system, problems: list[Problem]) -> list[str]:
    """``file:line: message`` for values of the scenario file, ``--set NAME=VALUE: message`` for
    the command line's, ``SYSTEM: message`` for the system file's."""
    from cosim.scenario.load import _line_of

    in_file, text = _scenario_file_values(scenario)
    current = scenario.flat_parameters()
    system_values = {f"{c.name}.{k}": v for c in system.components for k, v in c.parameters.items()}
    out = []
    for p in problems:
        key = p.key
        message = p.text
        if key is not None and key in current:
            value = current[key]
            if key in in_file and in_file[key] == value:
                line = _line_of(text, key)
                out.append(f"{scenario.source}:{line}: {message}" if line else f"{scenario.source}: {message}")
            else:
                out.append(f"--set {key}={value}: {message}")
        elif key is not None and key in system_values:
            src = getattr(system, "path", None) or "system file"
            out.append(f"{src}: {message}")
        else:
            out.append(message)
    return out


def validate_scenario(scenario, system) -> tuple[dict, dict]:
    """The typed values and the FMUs of :func:`typed_values`; :class:`ValidationError` with every
    located problem of ``scenario`` on ``system``."""
    problems, values, libraries = typed_values(system, scenario.parameters)
    if problems:
        raise ValidationError(locate_print_problems(scenario, system, problems))
    return values, libraries
