"""The FMU file as a loaded library: its model description read into :class:`Variable` records,
its binary loaded once per process (:class:`FmuLibrary`), and the errors of FMU calls.

:mod:`cosim.core.fmi` builds instances on it; scripts import both names from there.
"""

from __future__ import annotations

import threading
import zipfile
from dataclasses import dataclass
from pathlib import Path

from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave


def transfer_type(fmi_type: str) -> str:
    """The FMI 2 get/set family of a variable type: Enumeration values are fmi2Integer."""
    return "Integer" if fmi_type == "Enumeration" else fmi_type


class FmuError(RuntimeError):
    """An FMU call returned Discard, Error or Fatal (or an FMU could not be loaded).

    Attributes
    ----------
    instance : str
        Instance name.
    call : str
        The FMI function, e.g. ``fmi2DoStep``.
    time : float or None
        Simulation time of the call [s].
    status : str
        ``Discard``, ``Error`` or ``Fatal``.
    log : list of str
        The FMU's last log lines.
    """

    def __init__(self, instance: str, call: str, status: str, time: float | None, log: list[str], detail: str = ""):
        self.instance, self.call, self.status, self.time, self.log = instance, call, status, time, log
        at = f" at t = {time:.6g} s" if time is not None else ""
        text = f"FMU instance {instance!r}: {call} returned {status}{at}"
        if detail:
            text += f" ({detail})"
        if log:
            text += "\n  FMU log:\n    " + "\n    ".join(log[-10:])
        super().__init__(text)


class StepDiscarded(FmuError):
    """fmi2DoStep returned fmi2Discard (FMI 2.0, section 4.2.3).

    Attributes
    ----------
    terminated : bool
        What ``fmi2GetBooleanStatus(fmi2Terminated)`` said: the FMU asks to end the simulation
        (False also when the FMU cannot say).
    last_successful_time : float or None
        ``fmi2GetRealStatus(fmi2LastSuccessfulTime)`` [s], None when the FMU cannot say.
    """

    def __init__(self, instance, call, time, log, *, terminated: bool, last_successful_time: float | None):
        self.terminated = terminated
        self.last_successful_time = last_successful_time
        if terminated:
            detail = "the FMU asks to terminate the simulation (fmi2Terminated)"
        else:
            detail = "the FMU could not complete the step and did not ask to terminate"
        if last_successful_time is not None:
            detail += f"; its last successful time is {last_successful_time:.6g} s"
        if not terminated:
            detail += "; the master cannot repeat a step with a smaller one (no FMU state rollback), so the run ends"
        super().__init__(instance, call, "Discard", time, log, detail)


def _number(raw, cast):
    if raw is None or raw == "":
        return None
    try:
        return cast(raw)
    except (TypeError, ValueError):
        return None


@dataclass(frozen=True)
class Variable:
    """What the master needs to know of one model variable.

    ``min`` and ``max`` are the declared bounds (the variable's own, else its declared type's;
    None when not declared); ``items`` are an Enumeration's ``(name, value)`` pairs.
    """

    name: str
    vr: int
    type: str
    causality: str
    variability: str
    start: object
    unit: str | None
    description: str | None
    min: float | int | None = None
    max: float | int | None = None
    items: tuple[tuple[str, int], ...] = ()
    declared_type: str | None = None

    @property
    def transfer_type(self) -> str:
        return transfer_type(self.type)


class FmuLibrary:
    """An FMU file extracted and its model description read, loaded once per process."""

    _cache: dict[tuple[str, float], FmuLibrary] = {}
    _lock = threading.Lock()

    def __init__(self, path: Path):
        self.path = path
        self.model_description = read_model_description(str(path))
        md = self.model_description
        if md.coSimulation is None:
            raise FmuError(path.name, "load", "Error", None, [], "the FMU does not support co-simulation")
        if md.fmiVersion != "2.0":
            raise FmuError(path.name, "load", "Error", None, [], f"FMI {md.fmiVersion} is not supported, only 2.0")
        self.unzip_dir = _extract(path)
        self.model_identifier = md.coSimulation.modelIdentifier
        import fmpy

        binary = Path(self.unzip_dir, "binaries", fmpy.platform, self.model_identifier + fmpy.sharedLibraryExtension)
        if not binary.exists():
            raise FmuError(
                path.name, "load", "Error", None, [], f"the FMU has no binary for this platform ({fmpy.platform})"
            )
        self.variables: dict[str, Variable] = {}
        for v in md.modelVariables:
            dt = v.declaredType
            unit = v.unit if getattr(v, "unit", None) else (dt.unit if dt else None)
            cast = float if v.type == "Real" else int
            lo = _number(getattr(v, "min", None) or (dt.min if dt else None), cast)
            hi = _number(getattr(v, "max", None) or (dt.max if dt else None), cast)
            items = ()
            if v.type == "Enumeration" and dt is not None:
                items = tuple((i.name, int(i.value)) for i in dt.items if _number(i.value, int) is not None)
            self.variables[v.name] = Variable(
                v.name,
                v.valueReference,
                v.type,
                v.causality,
                v.variability,
                v.start,
                unit,
                v.description,
                min=lo,
                max=hi,
                items=items,
                declared_type=dt.name if dt else None,
            )
        self.default_step = md.defaultExperiment.stepSize if md.defaultExperiment else None
        self.default_stop = md.defaultExperiment.stopTime if md.defaultExperiment else None
        self._slaves: list[FMU2Slave] = []
        self.native: bool | None = None  # known once the binary is loaded (new_slave)

    @classmethod
    def load(cls, path: str | Path) -> FmuLibrary:
        """The library for ``path``, loaded on first use (reloaded if the file changed).

        Raises FmuError (call ``load``) for a file that is not a readable FMU: not a zip, a
        malformed modelDescription.xml, no binary for this platform, too large to extract.
        """
        path = Path(path).resolve()
        if not path.exists():
            raise FmuError(path.name, "load", "Error", None, [], f"no FMU file at {path}")
        key = (str(path), path.stat().st_mtime)
        with cls._lock:
            lib = cls._cache.get(key)
            if lib is None:
                try:
                    lib = cls(path)
                except FmuError:
                    raise
                except Exception as e:  # BadZipFile, XMLSyntaxError, ValidationError, OSError, ...
                    detail = str(e).splitlines()[0] if str(e) else type(e).__name__
                    raise FmuError(path.name, "load", "Error", None, [], f"cannot read {path}: {detail}") from None
                cls._cache[key] = lib
            return lib

    @classmethod
    def loaded(cls) -> bool:
        """Whether this process has loaded any FMU library."""
        return bool(cls._cache)

    @classmethod
    def needs_hard_exit(cls) -> bool:
        """Whether a library loaded in this process is pythonfmu's (module docstring: exit)."""
        return any(lib.native is False for lib in cls._cache.values())

    def new_slave(self, instance_name: str) -> FMU2Slave:
        # One fmpy object per instance (fmpy stores the component on it); the shared object is
        # loaded by the dynamic linker once per path and stays loaded (see the module docstring).
        slave = FMU2Slave(
            guid=self.model_description.guid,
            unzipDirectory=self.unzip_dir,
            modelIdentifier=self.model_identifier,
            instanceName=instance_name,
        )
        self._slaves.append(slave)  # keep the ctypes library object alive
        if self.native is None:
            self.native = hasattr(slave.dll, "cosim_fmi2_bridge_version")
        return slave

    def outputs(self) -> list[Variable]:
        return [v for v in self.variables.values() if v.causality == "output"]

    def inputs(self) -> list[Variable]:
        return [v for v in self.variables.values() if v.causality == "input"]


def _extract(path: Path) -> str:
    """Unzip an FMU below the process's temporary folder (removed at exit), size-capped."""
    from cosim.util import scratch

    with zipfile.ZipFile(path) as z:
        scratch.check_archive(z, str(path))
    return extract(str(path), unzipdir=str(scratch.subdir(f"{path.stem}-")))
