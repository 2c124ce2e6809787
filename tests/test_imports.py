"""Every import of the project's own modules names something that exists, also the imports inside
functions that only some paths run (the figures after a run, an error's message): a module split
or a rename that leaves one of them behind is found here, not by a user."""

from __future__ import annotations

import ast
import importlib

from tests import structure

PROJECT = ("cosim", "build_fmu", "quadmodel", "quadfmu")


def _absolute(module: str, node: ast.ImportFrom, is_package: bool) -> str | None:
    if node.level == 0:
        return node.module
    parts = module.split(".")
    base = parts if is_package else parts[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def unresolved(mods) -> list[str]:
    """``module:line: what`` for each ``from X import Y`` of the project whose X or Y does not exist."""
    bad = []
    for name, path in sorted(mods.items()):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if not isinstance(node, ast.ImportFrom):
                continue
            target = _absolute(name, node, path.name == "__init__.py")
            if target is None or target.split(".")[0] not in PROJECT:
                continue
            try:
                mod = importlib.import_module(target)
            except ImportError as e:
                bad.append(f"{name}:{node.lineno}: {target}: {e}")
                continue
            for alias in node.names:
                if alias.name == "*" or hasattr(mod, alias.name):
                    continue
                try:
                    importlib.import_module(f"{target}.{alias.name}")
                except ImportError:
                    bad.append(f"{name}:{node.lineno}: {target} has no {alias.name}")
    return bad


def test_every_import_of_the_project_resolves():
    assert unresolved(structure.modules()) == []


def test_the_check_finds_a_name_a_module_no_longer_has(tmp_path):
    planted = tmp_path / "planted.py"
    planted.write_text("def f():\n    from cosim.log.recorder import JSON_TYPES\n")
    assert unresolved({"planted": planted}) == ["planted:2: cosim.log.recorder has no JSON_TYPES"]
