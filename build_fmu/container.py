"""The closed loop as one FMU: a container of the system's FMUs, for tools that take one FMU only.

Built with fmu-manipulation-toolbox's FMU Container (``FMUContainer``, through its
``AssemblyNode``): an FMI 2.0 co-simulation FMU whose binary is the toolbox's ``container.so``,
with the embedded FMUs and a ``container.txt`` that wires them.

Rate
----
The toolbox's runtime steps every FMU of a container at one internal step; it has no per-FMU
rate. So the container runs every component at the system's base step (the FixedStepAlgorithm
base step of the .ssd, else the gcd of the step sizes: 1 ms for the quadcopter, where the
system file runs trajectory and posture at 10 ms and attitude at 2 ms). Nesting one container
per rate would give multi-rate stepping, but the runtime initializes in one pass over the FMUs
in topological order and cuts a loop at a container boundary with zeros: the loop posture ->
attitude -> plant -> posture then reaches the attitude controller as ``t_ss_outer = 0`` and its
initialization fails. In one flat container the loop is cut at the plant, whose outputs (its
state) do not depend on its inputs, exactly where the project master and libcosim start.

Coupling
--------
The toolbox's default parallel mode: at each internal step every embedded FMU gets the values
its links hold, all step from the same time, then all outputs are read. This is libcosim's
fixed-step rule, and the project master's ``coupling = "jacobi"``, with every step size equal to
the container's step.

Interface
---------
Every output of every component is an output of the container named ``<instance>.<variable>``
(``plant.x``); every parameter is a parameter of the container under the same kind of name
(``posture.mu_x``), with the system file's value as its start value. The components' inputs are
all connected inside, so the container has no inputs. Its default experiment is the system's
(0 to 60 s) with the container's step as step size.
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

from cosim.core.system import System
from cosim.util.problems import ProblemsError

from .validation import BuildError

CONTAINER_FILE = "QuadcopterSystem.fmu"
TOOLBOX_LOGGER = "fmu_manipulation_toolbox"


class ContainerError(BuildError, ProblemsError):
    """The container could not be built or did not validate; ``problems`` lists why."""

    def __init__(self, problems: list[str]):
        ProblemsError.__init__(self, problems, "container FMU")


@dataclass
class ContainerResult:
    """What :func:`build_container` produced."""

    path: Path
    step_size: float  # [s], the container's internal and default-experiment step
    order: list[str]  # instances in the container's configuration (initialization) order
    outputs: list[str]  # "<instance>.<variable>"
    parameters: list[str]  # "<instance>.<variable>"
    warnings: list[str] = field(default_factory=list)  # the toolbox's warnings


class _Collect(logging.Handler):
    """Keeps the toolbox's warnings and errors (library code does not print)."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


def _exact(seconds: float) -> Fraction:
    return Fraction(repr(float(seconds)))


def container_step(system: System) -> float:
    """The container's step [s]: the system's base step, else the gcd of its components' steps.

    Raises
    ------
    ContainerError
        Without a base step, if a component has no step size; or if a component's step is not a
        multiple of the base step.
    """
    steps = {c.name: c.step_size for c in system.components}
    if system.base_step is not None:
        base = _exact(system.base_step)
    else:
        missing = [f"component {n!r} has no step size (StepSizeHint)" for n, h in steps.items() if not h]
        if missing:
            raise ContainerError(missing)
        fractions = [_exact(h) for h in steps.values()]
        base = Fraction(math.gcd(*(f.numerator for f in fractions)), math.lcm(*(f.denominator for f in fractions)))
    problems = [
        f"step size {h} s of {n!r} is not a multiple of the base step {float(base)} s"
        for n, h in steps.items()
        if h and (_exact(h) / base).denominator != 1
    ]
    if problems:
        raise ContainerError(problems)
    return float(base)


def configuration_order(system: System, descriptions: dict) -> list[str]:
    """Instances without direct feedthrough first, then the others in dependency order.

    The toolbox initializes the FMUs in topological order of the links and cuts a loop before
    the first FMU of the configuration: this order makes that FMU one whose outputs do not
    depend on its inputs (the plant), as the project master does.
    """
    connected = {c.name: set() for c in system.components}
    for k in system.connections:
        connected[k.end_element].add(k.end_connector)

    def feedthrough(name: str) -> bool:
        for u in descriptions[name].outputs:
            if u.dependencies is None:  # not declared: depends on every input (FMI 2.0)
                if connected[name]:
                    return True
            elif any(d.name in connected[name] for d in u.dependencies):
                return True
        return False

    names = [c.name for c in system.components]
    first = [n for n in names if not feedthrough(n)]
    rest = [n for n in names if n not in first]
    order = list(first)
    while rest:
        ready = [
            n
            for n in rest
            if all(k.start_element in order or k.start_element == n for k in system.connections if k.end_element == n)
        ]
        pick = ready[0] if ready else rest[0]  # an algebraic loop: file order decides, the toolbox warns
        order.append(pick)
        rest.remove(pick)
    return order


def build_container(system: System, dest: str | Path, *, name: str = CONTAINER_FILE) -> ContainerResult:
    """Build the container FMU of ``system`` into the folder ``dest`` and validate it with fmpy.

    The FMUs are copied to a temporary folder, the container is built there and moved to
    ``dest / name`` only once fmpy's validation reports no problem.

    Raises
    ------
    ContainerError
        If the toolbox refuses the assembly or logs an error, or fmpy's validation finds a problem.
    """
    from fmpy import read_model_description

    try:
        from fmu_manipulation_toolbox.assembly import AssemblyError, AssemblyNode
        from fmu_manipulation_toolbox.container import FMUContainerError
    except ImportError as e:
        from cosim.util.extras import MissingExtra

        raise MissingExtra("interop", str(e)) from None

    from .validation import check_fmu

    dest = Path(dest)
    step = container_step(system)
    descriptions = {c.name: read_model_description(str(c.source)) for c in system.components}
    by_name = {c.name: c for c in system.components}
    order = configuration_order(system, descriptions)
    # Embedded FMUs are named after their instance: the toolbox names a link's local variable
    # "<lowercase stem of the embedded name>.<port>", which must not clash with "<instance>.<port>".
    embedded = {n: f"{n}_fmu.fmu" for n in order}
    source = {n: f"{i:02d}_{Path(by_name[n].source).name}" for i, n in enumerate(order)}

    node = AssemblyNode(name, step_size=step, auto_link=False, auto_input=False, auto_output=False)
    for n in order:
        node.add_fmu(embedded[n], source[n])
    outputs, parameters = [], []
    for n in order:
        for v in descriptions[n].modelVariables:
            port = f"{n}.{v.name}"
            if v.causality == "output":
                node.add_output(embedded[n], v.name, port)
                outputs.append(port)
            elif v.causality == "parameter":
                node.add_input(port, embedded[n], v.name)
                if v.name in by_name[n].parameters:
                    node.add_start_value(embedded[n], v.name, _start_text(by_name[n].parameters[v.name]))
                parameters.append(port)
    for k in system.connections:
        node.add_link(embedded[k.start_element], k.start_connector, embedded[k.end_element], k.end_connector)

    toolbox_log = logging.getLogger(TOOLBOX_LOGGER)
    collect = _Collect()
    saved = (toolbox_log.level, toolbox_log.propagate)
    toolbox_log.addHandler(collect)
    toolbox_log.setLevel(logging.WARNING)
    toolbox_log.propagate = False
    try:
        with tempfile.TemporaryDirectory(prefix="cosim-container-") as tmp:
            work = Path(tmp)
            for n in order:
                shutil.copy2(by_name[n].source, work / source[n])
            try:
                node.make_fmu(work)
            except (AssemblyError, FMUContainerError) as e:
                raise ContainerError([f"fmu-manipulation-toolbox: {getattr(e, 'reason', e)}"]) from None
            errors = [r.getMessage() for r in collect.records if r.levelno >= logging.ERROR]
            if errors:
                raise ContainerError([f"fmu-manipulation-toolbox: {m}" for m in errors])
            built = work / name
            _fix_string_starts(built)
            problems = [f"{name}: {p}" for p in check_fmu(built)]
            if problems:
                raise ContainerError(problems)
            dest.mkdir(parents=True, exist_ok=True)
            partial = dest / f"{name}.partial"
            shutil.copyfile(built, partial)
            os.replace(partial, dest / name)
    finally:
        toolbox_log.removeHandler(collect)
        toolbox_log.setLevel(saved[0])
        toolbox_log.propagate = saved[1]
    warnings = [r.getMessage() for r in collect.records if r.levelno < logging.ERROR]
    return ContainerResult(dest / name, step, order, outputs, parameters, warnings)


def _fix_string_starts(fmu: Path) -> None:
    """Strip the newline the toolbox puts before String start values in modelDescription.xml.

    fmu-manipulation-toolbox 2.0 formats a String start value for ``container.txt`` (the value on
    the next line) and writes the same text into the container's modelDescription, so a host
    that applies start values would set ``"\\nf450"``. The runtime reads ``container.txt``, which
    stays as it is.
    """
    import zipfile
    from xml.etree import ElementTree as ET

    with zipfile.ZipFile(fmu) as z:
        members = [(info, z.read(info.filename)) for info in z.infolist()]
    changed = False
    out = []
    for info, data in members:
        if info.filename == "modelDescription.xml":
            root = ET.fromstring(data)
            for node in root.iter("String"):
                start = node.get("start")
                if start is not None and start.startswith("\n"):
                    node.set("start", start[1:])
                    changed = True
            data = ET.tostring(root, encoding="UTF-8", xml_declaration=True)
        out.append((info, data))
    if changed:
        partial = fmu.with_suffix(".fmu.partial")
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as z:
            for info, data in out:
                z.writestr(info, data, compress_type=info.compress_type)
        os.replace(partial, fmu)


def _start_text(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(value) if isinstance(value, float) else str(value)


def ensure_container(out_dir: str | Path, *, force: bool = False, announce=None) -> Path:
    """``out_dir / QuadcopterSystem.fmu`` from the quadcopter FMUs in ``out_dir``, rebuilt if older than them.

    ``announce(message)`` is called before a (re)build, which takes several seconds.
    """
    from . import quadcopter

    out_dir = Path(out_dir)
    system = quadcopter.system(out_dir)
    path = out_dir / CONTAINER_FILE
    newest = max(Path(c.source).stat().st_mtime for c in system.components)
    if force or not path.exists() or path.stat().st_mtime < newest:
        if announce is not None:
            announce(f"building {CONTAINER_FILE} in {out_dir} with fmu-manipulation-toolbox (several seconds)")
        build_container(system, out_dir)
    return path
