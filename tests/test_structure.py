"""The house: no import cycle between the project's modules, nothing imports the command line."""

from __future__ import annotations

import textwrap

from tests import structure


def test_the_project_has_no_import_cycle():
    mods = structure.modules()
    assert {"cosim.cli", "cosim.core.master", "cosim.sweep.driver", "cosim.live.server", "quadmodel.gains"} <= set(mods)
    edges = structure.graph(mods)
    assert "cosim.core.fmi" in edges["cosim.core.master"]  # the graph sees the master's imports at all
    assert structure.cycles(edges) == []


def test_every_module_imports_only_from_its_layer_and_below():
    edges = structure.graph(structure.modules())
    assert structure.upward_imports(edges) == []
    # the check itself: the master importing the recorder would be an upward import
    planted = {**edges, "cosim.core.master": edges["cosim.core.master"] | {"cosim.log.recorder"}}
    assert structure.upward_imports(planted) == ["cosim.core.master (layer 5) imports cosim.log.recorder (layer 10)"]


def test_no_module_imports_the_command_line():
    edges = structure.graph(structure.modules())
    assert structure.importers(edges, "cosim.cli") == set()
    # the command modules are assembled by the CLI alone, and import only shared helpers of theirs
    assert structure.importers(edges, "cosim.commands") == {"cosim.cli"}
    for m, out in edges.items():
        if m != "cosim.cli" and not m.startswith("cosim.commands"):
            assert not {t for t in out if t.startswith("cosim.commands")}, m


def _package(tmp_path, files: dict[str, str]):
    for name, text in files.items():
        path = tmp_path / "pkg" / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    return structure.modules(tmp_path, {"pkg": "pkg"})


def test_a_cycle_through_a_deferred_relative_import_is_found(tmp_path):
    mods = _package(
        tmp_path,
        {
            "__init__.py": "",
            "a.py": "from .b import f\n",
            "b.py": "def f():\n    from .sub import c\n",
            "sub/__init__.py": "",
            "sub/c.py": "from .. import a\n",
            "d.py": "import pkg.a\n",
        },
    )
    edges = structure.graph(mods)
    assert edges["pkg.b"] == {"pkg.sub.c"} and edges["pkg.sub.c"] == {"pkg.a"} and edges["pkg.d"] == {"pkg.a"}
    assert structure.cycles(edges) == [["pkg.a", "pkg.b", "pkg.sub.c"]]


def test_type_checking_imports_are_no_cycle(tmp_path):
    mods = _package(
        tmp_path,
        {
            "__init__.py": "",
            "a.py": "from typing import TYPE_CHECKING\nfrom . import b\nif TYPE_CHECKING:\n    from .b import X\n",
            "b.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .a import Y\nelse:\n    pass\n",
        },
    )
    edges = structure.graph(mods)
    assert edges == {"pkg": set(), "pkg.a": {"pkg.b"}, "pkg.b": set()}
    assert structure.cycles(edges) == []


def test_importing_the_command_line_loads_no_command():
    """cosim.cli's main installs the signal handling before the commands import numpy and the master
    (a signal during those imports is then no traceback: test_robustness)."""
    import subprocess
    import sys

    code = "import sys, cosim.cli; print(sorted(m for m in ('numpy', 'cosim.core.master', 'cosim.commands.run') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_the_layers_are_packages():
    assert structure.layer_packages(structure.modules()) == []
    # the check itself: a module beside the packages is found
    planted = {**structure.modules(), "cosim.helpers": structure.ROOT / "cosim" / "helpers.py"}
    assert structure.layer_packages(planted) == ["cosim.helpers"]


def test_every_citation_can_be_followed_from_a_clone(tmp_path):
    """Documents the code cites are in the repository (docs/), and no issue numbers: a clone has neither
    the project's notes outside the repository nor its tracker."""
    assert structure.dead_citations(structure.tracked_text_files()) == []
    # the check itself: a missing document, a moved module and an issue number are each found
    planted = tmp_path / "planted.py"
    notes, moved, issue = (
        "PIT" + "FALLS",
        "cosim/" + "master.py",
        "iss" + "ue 17",
    )  # in pieces: not citations of this file
    planted.write_text(f"# see {notes} 4\n# in {moved} ({issue})\n# docs/paper.md is here\n")
    assert structure.dead_citations([planted]) == [
        f"{planted}:1: {notes}",
        f"{planted}:2: {issue}",
        f"{planted}:2: {moved}",
    ]


def test_pyproject_installs_every_package_and_data_file():
    """A non-editable install carries what the tree has: every package folder is listed in
    pyproject.toml, and every file in it that is not Python matches a package-data pattern."""
    import fnmatch
    import tomllib

    cfg = tomllib.loads((structure.ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    folders = {
        name: structure.ROOT / cfg.get("package-dir", {}).get(name, name.replace(".", "/")) for name in cfg["packages"]
    }
    listed = {f.resolve() for f in folders.values()}
    missing, unshipped = [], []
    for top in ("cosim", "build_fmu"):
        for init in (structure.ROOT / top).rglob("__init__.py"):
            if init.parent.resolve() not in listed:
                missing.append(str(init.parent.relative_to(structure.ROOT)))
    tracked = set(structure.tracked_text_files())
    for name, folder in folders.items():
        patterns = cfg.get("package-data", {}).get(name, [])
        for f in folder.rglob("*"):
            if f.is_file() and f.suffix not in (".py", ".pyc") and f in tracked and "__pycache__" not in f.parts:
                rel = f.relative_to(folder).as_posix()
                # a file of a listed sub-package is that package's to ship
                sub = any(g != folder and g.is_relative_to(folder) and f.is_relative_to(g) for g in folders.values())
                if not sub and not any(fnmatch.fnmatch(rel, p) for p in patterns):
                    unshipped.append(str(f.relative_to(structure.ROOT)))
    assert missing == [] and unshipped == []


def test_modules_and_functions_stay_within_the_house_limits():
    big, long = structure.oversized(structure.modules())
    assert (big, long) == (structure.OVERSIZED_MODULES, structure.OVERSIZED_FUNCTIONS)
