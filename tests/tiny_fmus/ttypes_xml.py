"""Build-time helper of the typed test FMUs (tests/test_types.py): bounds and an enumeration.

pythonfmu 0.7 writes neither ``min``/``max`` nor Enumeration variables; the test FMUs add them to
their modelDescription with :func:`patch` from their ``to_xml`` (which runs only at build time).
The FMU binary keeps seeing the variable as an Integer (fmi2Integer is how Enumerations travel).
"""

from xml.etree.ElementTree import Element, SubElement


def patch(root: Element, *, bounds=None, enumerations=None, items=None) -> Element:
    """Add ``bounds`` ``{name: (min, max)}`` and turn ``enumerations`` ``{name: type}`` into
    Enumeration variables of the type ``items`` ``{type: [(item, value), ...]}``."""
    by_name = {v.get("name"): v for v in root.find("ModelVariables")}
    for name, (lo, hi) in (bounds or {}).items():
        node = next(iter(by_name[name]))
        if lo is not None:
            node.set("min", str(lo))
        if hi is not None:
            node.set("max", str(hi))
    for name, type_name in (enumerations or {}).items():
        node = next(iter(by_name[name]))
        node.tag = "Enumeration"
        node.set("declaredType", type_name)
    if items:
        types = Element("TypeDefinitions")
        for type_name, entries in items.items():
            simple = SubElement(types, "SimpleType", name=type_name)
            enum = SubElement(simple, "Enumeration")
            for item, value in entries:
                SubElement(enum, "Item", name=item, value=str(value))
        children = list(root)
        after = root.find("UnitDefinitions")
        if after is None:
            after = root.find("CoSimulation")
        root.insert(children.index(after) + 1, types)
    return root
