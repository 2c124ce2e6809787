"""Give the Python modules an FMU carries names keyed by their content.

Every FMU run by a Python interpreter shares that interpreter's module table (``sys.modules``)
with every other FMU in the process and with the host's own packages. pythonfmu bundles the
slave script, the project's packages and its own ``pythonfmu`` package under ``resources/``
with their plain names, so in one process

- the first FMU's ``quadmodel`` answers every later FMU's imports, even when that FMU was built
  from other code, and a submodule the first FMU never imported cannot be found any more once a
  host such as fmpy has deleted the first FMU's extracted folder;
- in a host that has the project installed, the installed ``quadmodel`` stands in for the FMU's.

:func:`key_modules` renames each top-level module and package under ``resources/`` to
``<name>_<key>``, where the key is a SHA-256 prefix over the module's files and the keys of the
bundled modules it imports, and rewrites the imports in every bundled file to match. Identical
code gets the same name in every FMU (and is imported once per process); different code never
does. The slave module is renamed too (``resources/slavemodule.txt`` follows), and it gets a
short prologue that adds its own folder to the search path of every keyed package already
imported, so a package first imported from another FMU's folder, since deleted, still finds its
remaining submodules (same key, same files).

Before that, the modules of pythonfmu that only build FMUs (its builder, CSV builder, deploy
tool and command line) are left out of the FMU's copy of pythonfmu (:data:`BUILD_ONLY`): a slave
never runs them, and they would make it import a good part of the standard library (zipfile,
tempfile, argparse, inspect, bz2, lzma) at every instantiation.

Only ``from NAME...`` and plain ``import NAME`` statements are rewritten; ``import NAME.sub``
(which binds ``NAME``) is refused with :class:`~build_fmu.validation.BuildError`.
"""

from __future__ import annotations

import ast
import hashlib
import os
import re
import zipfile
from pathlib import Path, PurePosixPath

from .validation import BuildError

RESOURCES = "resources/"
SLAVE_MODULE_FILE = "resources/slavemodule.txt"
KEY_LENGTH = 12
_KEYED = re.compile(rf"_[0-9a-f]{{{KEY_LENGTH}}}$")

#: Build-time modules of bundled packages, left out of the FMU; and the line of the package's
#: ``__init__.py`` that imports them. Left in place when the line is not found as written.
BUILD_ONLY = {
    "pythonfmu": (("builder.py", "csvbuilder.py", "deploy.py", "__main__.py"), "from .builder import FmuBuilder\n"),
}

PROLOGUE = """\
import os as _keyed_os, sys as _keyed_sys  # added by the builder: see build_fmu/isolate.py
for _keyed_name in {packages!r}:
    _keyed_dir = _keyed_os.path.join(_keyed_os.path.dirname(_keyed_os.path.abspath(__file__)), _keyed_name)
    _keyed_mod = _keyed_sys.modules.get(_keyed_name)
    if _keyed_mod is not None and _keyed_dir not in _keyed_mod.__path__:
        _keyed_mod.__path__.insert(0, _keyed_dir)
del _keyed_os, _keyed_sys, _keyed_name, _keyed_dir, _keyed_mod
"""


def _units(names: list[str]) -> dict[str, list[str]]:
    """Top-level modules and packages under resources/: name -> its .py members."""
    units: dict[str, list[str]] = {}
    for n in names:
        if not n.startswith(RESOURCES) or not n.endswith(".py"):
            continue
        parts = PurePosixPath(n[len(RESOURCES) :]).parts
        top = parts[0][:-3] if len(parts) == 1 else parts[0]
        if len(parts) > 1 and f"{RESOURCES}{parts[0]}/__init__.py" not in names:
            continue  # a folder that is not a package: data, not code
        units.setdefault(top, []).append(n)
    return units


def _import_pattern(name: str) -> re.Pattern:
    return re.compile(r"^(\s*)(from|import)(\s+)" + re.escape(name) + r"(?=[\s.,;]|$)(\.[\w.]+)?", re.MULTILINE)


def _references(text: str, names) -> set[str]:
    return {n for n in names if _import_pattern(n).search(text)}


def _rewrite(text: str, renames: dict[str, str], where: str) -> str:
    for old, new in renames.items():

        def sub(m: re.Match, old=old, new=new) -> str:
            indent, kw, space, sub_path = m.group(1), m.group(2), m.group(3), m.group(4) or ""
            if kw == "from":
                return f"{indent}from{space}{new}{sub_path}"
            if sub_path:
                raise BuildError(f"{where}: 'import {old}{sub_path}' cannot be renamed; use 'from {old}... import'")
            return f"{indent}import{space}{new} as {old}"

        text = _import_pattern(old).sub(sub, text)
    return text


def _with_prologue(text: str, packages: list[str], where: str) -> str:
    """``text`` with :data:`PROLOGUE` before its first statement after the docstring and
    ``from __future__`` imports."""
    try:
        body = ast.parse(text).body
    except SyntaxError as e:
        raise BuildError(f"{where}: {e}") from e
    first = 0
    while first < len(body):
        node = body[first]
        docstring = first == 0 and isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant)
        if not (docstring or (isinstance(node, ast.ImportFrom) and node.module == "__future__")):
            break
        first += 1
    lines = text.splitlines(keepends=True)
    at = body[first].lineno - 1 if first < len(body) else len(lines)
    return "".join(lines[:at]) + PROLOGUE.format(packages=tuple(packages)) + "".join(lines[at:])


def drop_build_only(files: dict[str, bytes]) -> dict[str, bytes]:
    """``files`` without the modules of :data:`BUILD_ONLY` (archive name -> bytes)."""
    out = dict(files)
    for pkg, (modules, line) in BUILD_ONLY.items():
        init = f"{RESOURCES}{pkg}/__init__.py"
        if init not in out or line.encode() not in out[init]:
            continue
        out[init] = out[init].replace(line.encode(), b"", 1)
        for m in modules:
            out.pop(f"{RESOURCES}{pkg}/{m}", None)
    return out


def module_keys(files: dict[str, bytes]) -> dict[str, str]:
    """``{name: name_<key>}`` for the bundled modules among ``files`` (archive name -> bytes)."""
    units = _units(sorted(files))
    already = [u for u in units if _KEYED.search(u)]
    if already:
        raise BuildError(f"the FMU's modules are keyed already: {', '.join(already)}")
    refs = {u: _references("\n".join(files[f].decode() for f in fs), units) - {u} for u, fs in units.items()}
    keys: dict[str, str] = {}

    def key(u: str, stack: tuple[str, ...] = ()) -> str:
        if u in keys:
            return keys[u]
        if u in stack:
            raise BuildError(f"bundled modules import each other in a cycle: {' -> '.join(stack + (u,))}")
        h = hashlib.sha256()
        for f in sorted(units[u]):
            h.update(f[len(RESOURCES) :].encode() + b"\0" + files[f] + b"\0")
        for r in sorted(refs[u]):
            h.update(f"uses {r} {key(r, stack + (u,))}\n".encode())
        keys[u] = h.hexdigest()[:KEY_LENGTH]
        return keys[u]

    return {u: f"{u}_{key(u)}" for u in units}


def key_modules(fmu: str | Path) -> dict[str, str]:
    """Rename the bundled modules of the pythonfmu FMU ``fmu`` in place; returns ``{old: new}``.

    The archive is rewritten through a temporary file and an atomic rename; members that are not
    Python code under ``resources/`` are copied unchanged.
    """
    fmu = Path(fmu)
    with zipfile.ZipFile(fmu) as z:
        files = drop_build_only({i.filename: z.read(i.filename) for i in z.infolist()})
        infos = [i for i in z.infolist() if i.filename in files]
    if SLAVE_MODULE_FILE not in files:
        raise BuildError(f"{fmu.name} is not a pythonfmu FMU (no {SLAVE_MODULE_FILE})")
    slave = files[SLAVE_MODULE_FILE].decode().strip()
    renames = module_keys(files)
    if slave not in renames:
        raise BuildError(f"{fmu.name}: the slave module {slave} is not under resources/")
    units = _units(sorted(files))
    member_unit = {f: u for u, fs in units.items() for f in fs}
    packages = sorted(renames[u] for u, fs in units.items() if len(fs) > 1 or fs[0].endswith("/__init__.py"))
    partial = fmu.with_name(fmu.name + ".partial")
    with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in infos:
            name, data = info.filename, files[info.filename]
            if name in member_unit:
                u = member_unit[name]
                text = _rewrite(data.decode(), renames, name)
                if u == slave:
                    text = _with_prologue(text, packages, name)
                rest = name[len(RESOURCES) + len(u) :]  # "/sub.py" for a package member, ".py" for a module
                name, data = f"{RESOURCES}{renames[u]}{rest}", text.encode()
            elif name == SLAVE_MODULE_FILE:
                data = renames[slave].encode()
            info.filename = name
            dst.writestr(info, data, compress_type=info.compress_type)
    os.replace(partial, fmu)
    return renames
