"""System descriptions: SSP's SystemStructure.ssd, read and written, and .ssp archives.

A :class:`System` is what the master runs: components (an FMU and an instance name, a step size,
parameter values), connections between their variables, and a default experiment. It is read from
and written to the SSP 1.0 ``SystemStructure.ssd`` form, with each component's step size as an
Open Simulation Platform ``StepSizeHint`` annotation and the OSP fixed-step algorithm on the
default experiment, so that libcosim runs the same file (docs/pitfalls.md, libcosim).

The master steps components in the order the file lists them (the Gauss-Seidel order).
"""

from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from urllib.parse import unquote, urlparse
from xml.etree import ElementTree as ET

from cosim.util.limits import ConfigFileError, read_config
from cosim.util.problems import ProblemsError

SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OSP_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
OSP_ANNOTATION = "com.opensimulationplatform"
FMU_MIME = "application/x-fmu-sharedlibrary"

_NS = {"ssd": SSD_NS, "ssc": SSC_NS, "ssv": SSV_NS, "osp": OSP_NS}
for _prefix, _uri in _NS.items():
    ET.register_namespace(_prefix, _uri)

#: Python type of a parameter value -> SSP type element name.
_SSV_TYPES = {bool: "Boolean", int: "Integer", float: "Real", str: "String"}


class SystemFileError(ProblemsError):
    """A system description is malformed; ``problems`` lists every problem found."""

    def __init__(self, path: str | Path, problems: list[str]):
        self.path = str(path)
        super().__init__(problems, path)


@dataclass(frozen=True)
class Connector:
    """A variable of a component that the system file declares.

    ``type`` is the ``ssc:`` type element the file states (Real, Integer, Boolean, String,
    Enumeration, Binary), None when it states none; the master checks it against the FMU.
    """

    name: str
    kind: str  # input, output, parameter, calculatedParameter
    type: str | None  # Real, Integer, Boolean, String, Enumeration; None: not stated


@dataclass
class Component:
    """One FMU instance of a system.

    Parameters
    ----------
    name : str
        Instance name (unique in the system).
    source : Path
        The FMU file.
    step_size : float or None
        Communication step [s]; None: the FMU's default experiment, else the base step.
    parameters : dict
        Start values to set before initialization, by variable name.
    connectors : list of Connector
        Declared variables (informative; the FMU's modelDescription is authoritative).
    """

    name: str
    source: Path
    step_size: float | None = None
    parameters: dict[str, float | int | bool | str] = field(default_factory=dict)
    connectors: list[Connector] = field(default_factory=list)


@dataclass(frozen=True)
class Transformation:
    """An SSP connection transformation (``ssc:LinearTransformation`` and the mapping ones).

    ``kind`` is the element name without ``Transformation`` (``Linear``, ``BooleanMapping``,
    ``IntegerMapping``, ``EnumerationMapping``). A linear one gives the target
    ``factor * source + offset``; the master applies it on Real connections (SSP 1.0 defines it
    for Real) and refuses every transformation it cannot apply, rather than ignore it.
    """

    kind: str
    factor: float = 1.0
    offset: float = 0.0


@dataclass(frozen=True)
class Connection:
    """A value flowing from an output to an input: (start element, connector) -> (end element, connector)."""

    start_element: str
    start_connector: str
    end_element: str
    end_connector: str
    transformation: Transformation | None = None

    def __str__(self) -> str:
        return f"{self.start_element}.{self.start_connector} -> {self.end_element}.{self.end_connector}"


@dataclass
class System:
    """Components, connections and the default experiment of one co-simulation."""

    name: str
    components: list[Component]
    connections: list[Connection]
    start_time: float = 0.0
    stop_time: float | None = None
    base_step: float | None = None
    path: Path | None = None

    def component(self, name: str) -> Component:
        """The component called ``name`` (KeyError with the known names otherwise)."""
        for c in self.components:
            if c.name == name:
                return c
        raise KeyError(f"no component {name!r} in system {self.name!r}; it has {', '.join(self.names)}")

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.components]


def _q(prefix: str, tag: str) -> str:
    return f"{{{_NS[prefix]}}}{tag}"


def _format_float(v: float) -> str:
    return repr(float(v))


def write_ssd(system: System, path: str | Path, *, source_prefix: str | None = None) -> Path:
    """Write ``system`` as SystemStructure.ssd and return the path written.

    FMU sources are written relative to the file's folder, or as ``source_prefix + file name``
    when a prefix is given (``"resources/"`` inside an .ssp archive).
    """
    import os

    path = Path(path)

    def source(c: Component) -> str:
        if source_prefix is not None:
            return source_prefix + Path(c.source).name
        return Path(os.path.relpath(Path(c.source).resolve(), path.resolve().parent)).as_posix()

    root = ET.Element(_q("ssd", "SystemStructureDescription"), {"version": "1.0", "name": system.name})
    sysnode = ET.SubElement(root, _q("ssd", "System"), {"name": system.name})
    elements = ET.SubElement(sysnode, _q("ssd", "Elements"))
    for c in system.components:
        comp = ET.SubElement(
            elements,
            _q("ssd", "Component"),
            {"name": c.name, "source": source(c), "type": FMU_MIME},
        )
        if c.connectors:
            conns = ET.SubElement(comp, _q("ssd", "Connectors"))
            for k in c.connectors:
                node = ET.SubElement(conns, _q("ssd", "Connector"), {"name": k.name, "kind": k.kind})
                if k.type:
                    ET.SubElement(node, _q("ssc", k.type))
        if c.parameters:
            bindings = ET.SubElement(comp, _q("ssd", "ParameterBindings"))
            binding = ET.SubElement(bindings, _q("ssd", "ParameterBinding"))
            values = ET.SubElement(binding, _q("ssd", "ParameterValues"))
            pset = ET.SubElement(values, _q("ssv", "ParameterSet"), {"version": "1.0", "name": c.name})
            params = ET.SubElement(pset, _q("ssv", "Parameters"))
            for name, value in c.parameters.items():
                p = ET.SubElement(params, _q("ssv", "Parameter"), {"name": name})
                tname = _SSV_TYPES[type(value)]
                text = (
                    str(value).lower()
                    if isinstance(value, bool)
                    else (_format_float(value) if isinstance(value, float) else str(value))
                )
                ET.SubElement(p, _q("ssv", tname), {"value": text})
        if c.step_size is not None:
            ann = ET.SubElement(comp, _q("ssd", "Annotations"))
            a = ET.SubElement(ann, _q("ssc", "Annotation"), {"type": OSP_ANNOTATION})
            ET.SubElement(a, _q("osp", "StepSizeHint"), {"value": _format_float(c.step_size)})
    connections = ET.SubElement(sysnode, _q("ssd", "Connections"))
    for k in system.connections:
        node = ET.SubElement(
            connections,
            _q("ssd", "Connection"),
            {
                "startElement": k.start_element,
                "startConnector": k.start_connector,
                "endElement": k.end_element,
                "endConnector": k.end_connector,
            },
        )
        tr = k.transformation
        if tr is not None:
            attrs = (
                {"factor": _format_float(tr.factor), "offset": _format_float(tr.offset)} if tr.kind == "Linear" else {}
            )
            ET.SubElement(node, _q("ssc", f"{tr.kind}Transformation"), attrs)
    attrs = {"startTime": _format_float(system.start_time)}
    if system.stop_time is not None:
        attrs["stopTime"] = _format_float(system.stop_time)
    exp = ET.SubElement(root, _q("ssd", "DefaultExperiment"), attrs)
    if system.base_step is not None:
        ann = ET.SubElement(exp, _q("ssd", "Annotations"))
        a = ET.SubElement(ann, _q("ssc", "Annotation"), {"type": OSP_ANNOTATION})
        alg = ET.SubElement(a, _q("osp", "Algorithm"))
        ET.SubElement(alg, _q("osp", "FixedStepAlgorithm"), {"baseStepSize": _format_float(system.base_step)})
    ET.indent(root)
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(path, encoding="UTF-8", xml_declaration=True)
    return path


def _parse_value(node: ET.Element, where: str, problems: list[str]):
    tag = node.tag.split("}")[-1]
    raw = node.get("value")
    if raw is None:
        problems.append(f"{where}: ssv:{tag} has no value attribute")
        return None
    try:
        if tag == "Real":
            return float(raw)
        if tag == "Integer":
            return int(raw)
        if tag == "Enumeration":  # SSV 1.0: the item's name; the master resolves it against the FMU
            return raw
        if tag == "Boolean":
            if raw not in ("true", "false", "1", "0"):
                raise ValueError(raw)
            return raw in ("true", "1")
        if tag == "String":
            return raw
    except ValueError:
        problems.append(f"{where}: {raw!r} is not a valid {tag}")
        return None
    problems.append(f"{where}: unsupported parameter type ssv:{tag}")
    return None


#: ssc: connector type elements (SSP 1.0).
_SSC_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration", "Binary")


def _transformation(node: ET.Element, where: str, problems: list[str]) -> Transformation | None:
    """The transformation a connection states, if any."""
    for e in node:
        tag = e.tag.split("}")[-1]
        if not (e.tag.startswith(f"{{{SSC_NS}}}") and tag.endswith("Transformation")):
            continue
        kind = tag[: -len("Transformation")]
        if kind != "Linear":
            return Transformation(kind)
        values = []
        for attr, default in (("factor", 1.0), ("offset", 0.0)):
            raw = e.get(attr)
            try:
                v = default if raw is None else float(raw)
            except ValueError:
                v = None
            if v is None or not math.isfinite(v):
                problems.append(f"{where}: ssc:LinearTransformation {attr}={raw!r} is not a finite number")
                v = default
            values.append(v)
        return Transformation("Linear", *values)
    return None


def _parameter_set_file(base: Path, source: str, where: str, problems: list[str]) -> list[ET.Element]:
    """The ssv:ParameterSet of a binding's ``source`` file (an .ssv), relative to ``base``."""
    if source.startswith("file:"):
        source = unquote(urlparse(source).path)
    path = (base / source).resolve()
    try:
        root = ET.fromstring(read_config(path, "a parameter values (.ssv)"))
    except (ET.ParseError, OSError, ConfigFileError) as e:
        problems.append(f"{where} source={source!r}: cannot read the parameter values file {path}: {e}")
        return []
    if root.tag != _q("ssv", "ParameterSet"):
        problems.append(f"{where} source={source!r}: the root of {path} is {root.tag}, not ssv:ParameterSet")
        return []
    return [root]


def _positive_float(raw: str | None, where: str, problems: list[str]) -> float | None:
    if raw is None:
        return None
    try:
        v = float(raw)
    except ValueError:
        problems.append(f"{where}: {raw!r} is not a number")
        return None
    if not (math.isfinite(v) and v > 0):
        problems.append(f"{where}: {raw!r} must be a finite number > 0")
        return None
    return v


def read_ssd(path: str | Path, *, resources: str | Path | None = None) -> System:
    """Read a SystemStructure.ssd.

    Parameters
    ----------
    path : path
        The .ssd file.
    resources : path, optional
        Folder that FMU sources are relative to (default: the file's folder).

    Raises
    ------
    SystemFileError
        With every problem found (missing FMU files, bad values, unknown elements in connections).
    """
    path = Path(path)
    base = Path(resources) if resources is not None else path.parent
    try:
        root = ET.fromstring(read_config(path, "a system (.ssd)"))
    except ConfigFileError as e:
        raise SystemFileError(path, [str(e)]) from None
    except (ET.ParseError, OSError) as e:
        raise SystemFileError(path, [f"cannot read the system file: {e}"]) from None
    problems: list[str] = []
    if root.tag != _q("ssd", "SystemStructureDescription"):
        raise SystemFileError(path, [f"root element is {root.tag}, not ssd:SystemStructureDescription"])
    sysnode = root.find("ssd:System", _NS)
    if sysnode is None:
        raise SystemFileError(path, ["no ssd:System element"])
    elements = sysnode.findall("ssd:Elements/ssd:Component", _NS)
    components = [c for c in (_component(node, base, problems) for node in elements) if c is not None]
    names = {c.name for c in components}
    if len(names) != len(components):
        problems.append("component names are not unique")
    links = sysnode.findall("ssd:Connections/ssd:Connection", _NS)
    connections = [_connection(node, names, problems) for node in links]
    start, stop, base_step = _experiment(root.find("ssd:DefaultExperiment", _NS), problems)
    if problems:
        raise SystemFileError(path, problems)
    return System(
        name=sysnode.get("name") or root.get("name") or path.stem,
        components=components,
        connections=connections,
        start_time=start,
        stop_time=stop,
        base_step=base_step,
        path=path,
    )


def _component(node, base: Path, problems: list[str]) -> Component | None:
    """One ssd:Component (None if it has no name or source); its problems go to ``problems``."""
    name = node.get("name")
    source = node.get("source")
    if not name or not source:
        problems.append(f"line {getattr(node, 'sourceline', '?')}: ssd:Component needs name and source")
        return None
    if source.startswith("file:"):
        source = unquote(urlparse(source).path)
    fmu = (base / source).resolve()
    if not fmu.exists():
        problems.append(f"component {name!r}: FMU file {fmu} does not exist")
    elif not fmu.is_file():  # a device (/dev/zero), a FIFO: never read as an archive
        problems.append(f"component {name!r}: FMU file {fmu} is not a regular file; give an .fmu file")
    step = None
    for hint in node.iterfind("ssd:Annotations/ssc:Annotation/osp:StepSizeHint", _NS):
        step = _positive_float(hint.get("value"), f"component {name!r} StepSizeHint", problems)
    params = _component_parameters(node, name, base, problems)
    connectors = []
    for k in node.iterfind("ssd:Connectors/ssd:Connector", _NS):
        typed = [e for e in k if e.tag.startswith(f"{{{SSC_NS}}}") and e.tag.split("}")[-1] in _SSC_TYPES]
        ctype = typed[0].tag.split("}")[-1] if typed else None
        connectors.append(Connector(k.get("name", ""), k.get("kind", ""), ctype))
    return Component(name=name, source=fmu, step_size=step, parameters=params, connectors=connectors)


def _component_parameters(node, name: str, base: Path, problems: list[str]) -> dict:
    """The values of a component's ssd:ParameterBindings (inline and in .ssv files)."""
    params: dict = {}
    for binding in node.iterfind("ssd:ParameterBindings/ssd:ParameterBinding", _NS):
        where = f"component {name!r}: ssd:ParameterBinding"
        if binding.get("prefix"):
            problems.append(f"{where} prefix={binding.get('prefix')!r} is not supported; name the parameters in full")
        sets = binding.findall("ssd:ParameterValues/ssv:ParameterSet", _NS)
        if binding.get("source") is not None:
            sets += _parameter_set_file(base, binding.get("source"), where, problems)
        for pset in sets:
            for p in pset.iterfind("ssv:Parameters/ssv:Parameter", _NS):
                pname = p.get("name")
                typed = [e for e in p if e.tag.startswith(f"{{{SSV_NS}}}")]
                if not pname or not typed:
                    problems.append(f"component {name!r}: a parameter without name or value")
                    continue
                value = _parse_value(typed[0], f"parameter {name}.{pname}", problems)
                if value is not None:
                    params[pname] = value
    return params


def _connection(node, names: set[str], problems: list[str]) -> Connection:
    """One ssd:Connection; a connection to a component that does not exist is a problem."""
    where = f"connection {node.get('startElement', '')}.{node.get('startConnector', '')} -> " + (
        f"{node.get('endElement', '')}.{node.get('endConnector', '')}"
    )
    k = Connection(
        node.get("startElement", ""),
        node.get("startConnector", ""),
        node.get("endElement", ""),
        node.get("endConnector", ""),
        _transformation(node, where, problems),
    )
    for element in (k.start_element, k.end_element):
        if element not in names:
            problems.append(f"connection {k}: no component called {element!r}")
    return k


def _experiment(exp, problems: list[str]) -> tuple[float, float | None, float | None]:
    """``(start, stop, base step)`` of the ssd:DefaultExperiment (0, None, None without one)."""
    start, stop, base_step = 0.0, None, None
    if exp is None:
        return start, stop, base_step
    try:
        start = float(exp.get("startTime", "0"))
        if not math.isfinite(start):
            problems.append(f"DefaultExperiment startTime {exp.get('startTime')!r} must be a finite number")
            start = 0.0
    except ValueError:
        problems.append(f"DefaultExperiment startTime {exp.get('startTime')!r} is not a number")
    stop = _positive_float(exp.get("stopTime"), "DefaultExperiment stopTime", problems)
    for alg in exp.iterfind("ssd:Annotations/ssc:Annotation/osp:Algorithm/osp:FixedStepAlgorithm", _NS):
        base_step = _positive_float(alg.get("baseStepSize"), "FixedStepAlgorithm baseStepSize", problems)
    return start, stop, base_step


def read_ssp(path: str | Path, *, extract_to: str | Path | None = None) -> System:
    """Read an .ssp archive: extract it and read its SystemStructure.ssd (sources relative to the root).

    The archive goes to a new folder below the process's temporary folder (removed at exit,
    :mod:`cosim.util.scratch`) unless ``extract_to`` is given, and only if the sizes it declares stay
    under the cap (1 GB unless ``COSIM_MAX_EXTRACT`` says otherwise).
    """
    from cosim.util import scratch

    path = Path(path)
    try:
        target = scratch.extract(path, "ssp-", target=extract_to)
    except scratch.ArchiveTooLarge as e:
        raise SystemFileError(path, [str(e)]) from None
    except (zipfile.BadZipFile, OSError, ValueError) as e:
        raise SystemFileError(path, [f"cannot open the SSP archive: {e}"]) from None
    ssd = target / "SystemStructure.ssd"
    if not ssd.exists():
        raise SystemFileError(path, ["the archive has no SystemStructure.ssd at its root"])
    system = read_ssd(ssd, resources=target)
    system.path = path
    return system


def load_system(path: str | Path) -> System:
    """Read a system from an .ssd or .ssp file."""
    path = Path(path)
    if path.suffix.lower() == ".ssp":
        return read_ssp(path)
    return read_ssd(path)
