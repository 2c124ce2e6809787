"""Building the tiny test FMUs (``tests/tiny_fmus/``), and reusing them between mutmut's mutants.

A normal test session builds every tiny FMU afresh with pythonfmu. Under mutmut
(``MUTANT_UNDER_TEST`` set) each mutant is its own pytest session, so the same FMUs would be
built again for each of the master's 1,350 mutants (about 0.4 s each, 2 s a session here). There they
are built once into ``.tiny_fmu_cache/`` of the working folder (``mutants/``) and copied into the
test's folder from there. Each build has a folder named by the SHA-256 of what it reads: the
builder's own :func:`build_fmu.builder.source_hash` (the builder, the FMI library, pythonfmu's
version) and the script and files bundled with it. The master and wiring (the modules a master
mutant changes) are not part of an FMU, so the cached FMUs are exactly what a fresh build gives.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
TINY = HERE / "tiny_fmus"
QUADFMU = HERE.parent / "fmu_src" / "quadfmu"

#: model -> slave script in tests/tiny_fmus, for :func:`build_models`
SCRIPTS = {
    "Counter": "tmaster_counter.py",
    "Gain": "tmaster_gain.py",
    "Mix": "tmaster_mix.py",
    "TypesSource": "ttypes_source.py",
    "TypesRelay": "ttypes_relay.py",
}


def _files(path: Path):
    if path.is_dir():
        yield from sorted(p for p in path.rglob("*") if p.is_file() and "__pycache__" not in p.parts)
    else:
        yield path


def build_key(script: Path, project_files, bridge_kind: str) -> str:
    """The SHA-256 of the build's inputs: the builder's source hash, then the script and the bundled files."""
    from build_fmu.builder import choose_bridge, source_hash

    digest = hashlib.sha256(source_hash(choose_bridge(bridge_kind)).encode())
    for root in (Path(script), *map(Path, project_files)):
        for f in _files(root):
            digest.update(str(f.relative_to(root.parent)).encode() + b"\0")
            digest.update(f.read_bytes())
    return digest.hexdigest()


def under_mutmut() -> bool:
    return os.environ.get("MUTANT_UNDER_TEST") is not None


def build_tiny(script: str | Path, dest: str | Path, project_files=(), *, bridge_kind: str = "auto") -> Path:
    """``build_fmu.build_slave`` of ``script`` into ``dest``; under mutmut from the cache."""
    from build_fmu import build_slave

    script = Path(script)
    if not under_mutmut():
        return build_slave(script, dest, project_files, bridge_kind=bridge_kind)
    cache = Path.cwd() / ".tiny_fmu_cache"
    cache.mkdir(exist_ok=True)
    entry = cache / build_key(script, project_files, bridge_kind)
    if not entry.is_dir():
        # Built aside and renamed into place: mutants that run side by side never see half a build.
        scratch = Path(tempfile.mkdtemp(dir=cache, prefix=".build-"))
        build_slave(script, scratch, project_files, bridge_kind=bridge_kind)
        try:
            scratch.rename(entry)
        except OSError:  # another mutant finished the same build first
            shutil.rmtree(scratch, ignore_errors=True)
    (fmu,) = entry.glob("*.fmu")
    return Path(shutil.copy2(fmu, Path(dest) / fmu.name))


def build_models(dest: str | Path, models) -> dict[str, Path]:
    """The tiny FMUs of ``models`` (names in :data:`SCRIPTS`) built into ``dest``: model -> FMU path."""
    project = [QUADFMU, TINY / "ttypes_xml.py"]
    return {model: build_tiny(TINY / SCRIPTS[model], dest, project) for model in models}


def tiny_system(fmus, components, connections=(), *, stop=0.01, start=0.0, base_step=None, transformations=None):
    """A :class:`~cosim.core.system.System` of tiny FMUs, for the master's tests; it lasts ``stop`` s from ``start``.

    ``fmus``: model name -> FMU path; ``components``: ``(instance, model, step [s] or None,
    {parameter: value}, [Connector, ...])`` with the last two optional; ``connections``:
    ``"a.y -> b.u"``; ``transformations``: connection text -> :class:`~cosim.core.system.Transformation`.
    """
    from cosim.core.system import Component, Connection, System

    comps = []
    for instance, model, step, *rest in components:
        comp = Component(instance, fmus[model], step_size=step, parameters=dict(rest[0] if rest else {}))
        comp.connectors = list(rest[1] if len(rest) > 1 else [])
        comps.append(comp)
    conns = []
    for text in connections:
        a, b = (x.strip() for x in text.split("->"))
        conns.append(Connection(*a.split("."), *b.split("."), (transformations or {}).get(text)))
    return System(
        name="tiny",
        components=comps,
        connections=conns,
        start_time=start,
        stop_time=start + stop,
        base_step=base_step,
    )
