"""The project's module graph from its source: imports, cycles, the largest modules and functions.

Every import counts, also one inside a function (it runs when the function does) and a relative
one; only ``if TYPE_CHECKING:`` blocks are left out (they never run). Importing ``a.b.c`` is an
edge to the module ``a.b.c`` (not to the packages above it); ``from a.b import c`` is an edge to
``a.b.c`` when that is a module, else to ``a.b``.

``python -m tests.structure`` prints the cycles, the largest modules and the longest functions.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
#: import name -> folder, as pyproject.toml maps them
PACKAGES = {"cosim": "cosim", "build_fmu": "build_fmu", "quadmodel": "fmu_src/quadmodel", "quadfmu": "fmu_src/quadfmu"}

#: The layers, lowest first (README, "How it is built"): a module imports only from its own layer
#: and the ones below. A name stands for the module and every module under it.
LAYERS = (
    ("quadmodel",),
    ("quadfmu",),
    ("cosim.util",),
    ("cosim.core.fmu_library", "cosim.core.fmi", "cosim.core.system"),
    ("cosim.core.wiring",),
    ("cosim.core.hooks", "cosim.core.slot", "cosim.core.loops", "cosim.core.cloop", "cosim.core.master"),
    ("cosim.core.events",),
    ("build_fmu",),
    ("cosim.scenario.load",),
    ("cosim.scenario.resolve", "cosim.scenario.validate", "cosim.scenario.identity"),
    ("cosim.log",),
    (
        "cosim.analysis.metrics",
        "cosim.analysis.figdata",
        "cosim.analysis.figures",
        "cosim.analysis.plot",
        "cosim.analysis.drawer",
    ),
    ("cosim.analysis.stability",),
    ("cosim.run",),
    ("cosim.live",),
    ("cosim.sweep",),
    ("cosim.bench",),
    ("cosim.commands",),
    ("cosim.cli",),
    ("cosim",),
)


def modules(root: Path = ROOT, packages: dict[str, str] = PACKAGES) -> dict[str, Path]:
    """Every module of the packages: dotted name -> file."""
    found = {}
    for name, folder in packages.items():
        base = root / folder
        for f in sorted(base.rglob("*.py")):
            parts = [name, *f.relative_to(base).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            found[".".join(parts)] = f
    return found


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.AST):
    """Import nodes that can run (``if TYPE_CHECKING:`` bodies skipped)."""
    stack = [tree]
    while stack:
        node = stack.pop()
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
        children = list(ast.iter_child_nodes(node))
        if isinstance(node, ast.If) and _is_type_checking(node):
            children = node.orelse
        stack.extend(children)


def graph(mods: dict[str, Path]) -> dict[str, set[str]]:
    """module -> the project's modules it imports."""

    def resolve(name: str) -> str | None:
        while name and name not in mods:
            name = name.rpartition(".")[0]
        return name or None

    edges: dict[str, set[str]] = {}
    for mod, path in mods.items():
        package = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
        out = set()
        for node in _imports(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = node.module or ""
                if node.level:
                    up = package[: len(package) - (node.level - 1)]
                    base = ".".join([*up, base] if base else up)
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            out |= {t for t in map(resolve, targets) if t is not None and t != mod}
        edges[mod] = out
    return edges


def cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10 * len(edges) + 100))
    try:
        for v in sorted(edges):
            if v not in index:
                visit(v)
    finally:
        sys.setrecursionlimit(limit)
    return sorted(found)


def layer(module: str, layers=LAYERS) -> int | None:
    """The index of the layer ``module`` belongs to (its longest matching name), or None."""
    best = None
    for i, names in enumerate(layers):
        for name in names:
            if (module == name or module.startswith(name + ".")) and (best is None or len(name) > best[1]):
                best = (i, len(name))
    return best[0] if best else None


def upward_imports(edges: dict[str, set[str]], layers=LAYERS) -> list[str]:
    """Every import of a module from a higher layer (or of or by a module in no layer), as text."""
    found = []
    for m, out in sorted(edges.items()):
        for t in sorted(out):
            lm, lt = layer(m, layers), layer(t, layers)
            if lm is None or lt is None or lt > lm:
                found.append(f"{m} (layer {lm}) imports {t} (layer {lt})")
    return found


def importers(edges: dict[str, set[str]], target: str) -> set[str]:
    """The modules that import ``target``."""
    return {m for m, out in edges.items() if target in out}


def largest_modules(mods: dict[str, Path], n: int = 10) -> list[tuple[int, str]]:
    """(lines, module) of the ``n`` longest modules."""
    return sorted(((len(p.read_text().splitlines()), m) for m, p in mods.items()), reverse=True)[:n]


def _code_lines(node: ast.AST) -> int:
    """Lines of a function without its docstring."""
    lines = node.end_lineno - node.lineno + 1
    body = getattr(node, "body", [])
    if body and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant):
        if isinstance(body[0].value.value, str):
            lines -= body[0].end_lineno - body[0].lineno + 1
    return lines


def longest_functions(mods: dict[str, Path], n: int = 10) -> list[tuple[int, str]]:
    """(lines without the docstring, module:qualified name) of the ``n`` longest functions and methods."""
    found = []
    for m, p in mods.items():
        tree = ast.parse(p.read_text())

        def walk(node, prefix=""):
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    found.append((_code_lines(child), f"{m}:{prefix}{child.name}"))
                    walk(child, f"{prefix}{child.name}.")
                elif isinstance(child, ast.ClassDef):
                    found.append((child.end_lineno - child.lineno + 1, f"{m}:{prefix}{child.name} (class)"))
                    walk(child, f"{prefix}{child.name}.")

        walk(tree)
    functions = [f for f in found if not f[1].endswith("(class)")]
    return sorted(functions, reverse=True)[:n]


def main() -> int:
    mods = modules()
    edges = graph(mods)
    print("import cycles:", cycles(edges) or "none")
    print("imports from a higher layer:", upward_imports(edges) or "none")
    print("largest modules (lines):")
    for lines, m in largest_modules(mods):
        print(f"  {lines:5d}  {m}")
    print("longest functions (lines without the docstring):")
    for lines, f in longest_functions(mods):
        print(f"  {lines:5d}  {f}")
    return 0


#: Text the repository's files may cite: a path of the repository (``docs/paper.md``,
#: ``cosim/core/master.py``, ``tests/tiny_fmus/tbridge_plain.py``).
CITED_PATH = re.compile(r"(?<![\w./-])((?:docs|cosim|tests|build_fmu|fmu_src)/[\w./-]*\w\.(?:py|md|toml|json|c))\b")
#: Names of documents that are not part of the repository, and issue numbers (a clone has no tracker).
#: (Spelled in pieces so that this file does not cite them itself.)
FOREIGN = re.compile(r"\b(?:PAPER" r"_NOTES|PIT" r"FALLS|ARCHI" r"TECTURE\.md|STY" r"LE\.md)\b|\b[Ii]ssues? #?\d+\b")


def tracked_text_files(root: Path = ROOT) -> list[Path]:
    """The repository's own text files (git's list; the log, build and cache folders are not in it)."""
    out = subprocess.run(["git", "-C", str(root), "ls-files"], capture_output=True, text=True, check=True).stdout
    return [
        root / f
        for f in out.split()
        if Path(f).suffix in (".py", ".md", ".toml", ".c", ".json", ".txt") or f.startswith(".ci/")
    ]


def dead_citations(files: list[Path], root: Path = ROOT) -> list[str]:
    """``file:line: text`` for each citation that a clone of the repository cannot follow."""
    found = []
    for f in files:
        try:
            lines = f.read_text(encoding="utf-8").splitlines()
        except (OSError, UnicodeDecodeError):
            continue
        for n, line in enumerate(lines, 1):
            bad = [m.group(0) for m in FOREIGN.finditer(line)]
            bad += [p for p in CITED_PATH.findall(line) if "*" not in p and not (root / p).exists()]
            name = f.relative_to(root) if f.is_relative_to(root) else f
            found += [f"{name}:{n}: {b}" for b in bad]
    return found


def layer_packages(mods: dict[str, Path]) -> list[str]:
    """Modules directly in ``cosim/`` that are neither the CLI nor a package: each layer is a package."""
    return sorted(
        m
        for m, f in mods.items()
        if m.count(".") == 1 and m.startswith("cosim.") and f.name != "__init__.py" and m != "cosim.cli"
    )


#: The house's limits: a module of at most 500 lines, a function of at most 80 (without its
#: docstring). The ones listed below are over them today and are to be split; the test of these
#: limits fails for any other, and also when a listed one gets under its limit (so that the lists
#: stay true). The FMI library in C is not counted.
MAX_MODULE_LINES = 500
MAX_FUNCTION_LINES = 80
OVERSIZED_MODULES: set[str] = set()
OVERSIZED_FUNCTIONS: set[str] = set()


def oversized(mods: dict[str, Path]) -> tuple[set[str], set[str]]:
    """The modules over :data:`MAX_MODULE_LINES` and the functions over :data:`MAX_FUNCTION_LINES`."""
    big = {m for lines, m in largest_modules(mods, len(mods)) if lines > MAX_MODULE_LINES}
    long = {f for lines, f in longest_functions(mods, 10**6) if lines > MAX_FUNCTION_LINES}
    return big, long


if __name__ == "__main__":
    sys.exit(main())
