"""Sweep specifications: the TOML file (package docstring), checked, every problem at once."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from cosim.scenario.load import SWEEPS_DIR, builtin_sweeps
from cosim.util.limits import ConfigFileError, read_config
from cosim.util.problems import ProblemsError

BUILTIN_DIR = SWEEPS_DIR


SPEC_KEYS = ("name", "description", "scenario", "stop_time", "parameters", "grid", "random")


class SweepError(ProblemsError):
    """A sweep specification or its output folder is invalid; ``problems`` lists every problem."""

    def __init__(self, source: str, problems: list[str]):
        super().__init__(problems, source)


@dataclass(frozen=True)
class Axis:
    """One key of ``[grid]`` or ``[random]``.

    Parameters
    ----------
    key : str
        The key as written (the column of results.csv).
    names : tuple of str
        The ``instance.variable`` names it sets (several for tied parameters).
    values : tuple
        Grid values (empty for a random axis).
    low, high : float or int, optional
        Bounds of a random axis.
    """

    key: str
    names: tuple[str, ...]
    values: tuple = ()
    low: float | int | None = None
    high: float | int | None = None


@dataclass(frozen=True)
class SweepSpec:
    """A sweep specification whose structure is valid (names are checked by :func:`prepare`)."""

    name: str
    scenario: str
    description: str = ""
    stop_time: float | None = None
    parameters: dict[str, object] = field(default_factory=dict)
    grid: tuple[Axis, ...] = ()
    random: tuple[Axis, ...] = ()
    n_random: int = 0
    seed: int = 0
    base: Path | None = None
    source: str = "sweep"

    @property
    def columns(self) -> list[str]:
        """The varied-parameter columns of results.csv: grid keys, then random keys."""
        return [a.key for a in self.grid + self.random]

    @property
    def n_runs(self) -> int:
        """How many runs the spec expands to."""
        n = math.prod(len(a.values) for a in self.grid) if self.grid else 1
        return n * (self.n_random if self.random else 1)


#: Runs a sweep may expand to unless ``COSIM_MAX_RUNS`` says otherwise (``0``: no cap).
DEFAULT_MAX_RUNS = 100_000


def max_runs() -> int | None:
    import os

    raw = os.environ.get("COSIM_MAX_RUNS", "").strip()
    if not raw:
        return DEFAULT_MAX_RUNS
    try:
        value = int(raw)
    except ValueError:
        raise SweepError("COSIM_MAX_RUNS", [f"{raw!r} is not a number of runs (e.g. 1000000, 0 for no cap)"]) from None
    return value if value > 0 else None


def _is_scalar(v) -> bool:
    return isinstance(v, (bool, int, float, str)) and not (isinstance(v, float) and not math.isfinite(v))


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _flatten(table: dict, where: str, problems: list[str], *, skip: tuple[str, ...] = ()) -> list[tuple[str, object]]:
    """``(key, value)`` pairs of a table; unquoted dotted keys (TOML nested tables) are joined."""
    out = []
    for key, value in table.items():
        if key in skip:
            continue
        if isinstance(value, dict):
            for var, v in value.items():
                if isinstance(v, dict):
                    problems.append(f'{where}: {key}.{var} is nested too deeply; write "instance.variable"')
                else:
                    out.append((f"{key}.{var}", v))
        else:
            out.append((key, value))
    return out


def _split_key(key: str, where: str, problems: list[str]) -> tuple[str, ...] | None:
    names = tuple(part.strip() for part in key.split(","))
    bad = False
    for n in names:
        instance, dot, var = n.partition(".")
        if not dot or not instance or not var:
            problems.append(f"{where}: {n!r} in key {key!r} must be instance.variable, e.g. posture.mu_x")
            bad = True
    if len(set(names)) != len(names):
        problems.append(f"{where}: key {key!r} names a parameter twice")
        bad = True
    return None if bad else names


def spec_from_dict(
    data: dict, *, source: str = "sweep", base: Path | None = None, default_name: str = "sweep"
) -> SweepSpec:
    """Validate the structure of a parsed sweep table (module docstring); every problem at once.

    Parameters
    ----------
    data : dict
        The parsed TOML.
    source : str
        Where it came from (for messages).
    base : path, optional
        Folder that a relative ``scenario`` path is resolved against.
    default_name : str
        Name when the table has none.

    Raises
    ------
    SweepError
        With every structural problem (unknown keys, lists that are not lists, bad ranges, a
        parameter named twice, nothing to vary).
    """
    r = _SpecReader()
    for key in data:
        if key not in SPEC_KEYS:
            r.problems.append(f"unknown key {key!r}; allowed: {', '.join(SPEC_KEYS)}")
    name, description, scenario, stop = r.header(data, default_name)
    fixed = r.parameters(data.get("parameters", {}))
    grid = r.grid(data.get("grid", {}))
    random_axes, n_random, seed = r.random(data.get("random"))
    if not grid and not random_axes and not r.problems:
        r.problems.append("nothing to vary: give a [grid] or a [random] table")
    n_runs = math.prod(len(a.values) for a in grid) * (n_random if random_axes else 1)
    cap = max_runs()
    if cap is not None and n_runs > cap:  # counted before a single run is built
        r.problems.append(
            f"the sweep expands to {n_runs} runs, more than the cap of {cap} "
            "(set COSIM_MAX_RUNS, e.g. COSIM_MAX_RUNS=1000000, to allow more)"
        )
    if r.problems:
        raise SweepError(source, r.problems)
    return SweepSpec(
        name=name,
        scenario=scenario,
        description=description,
        stop_time=float(stop) if stop is not None else None,
        parameters=fixed,
        grid=tuple(grid),
        random=tuple(random_axes),
        n_random=n_random if random_axes else 0,
        seed=seed,
        base=base,
        source=source,
    )


class _SpecReader:
    """Reads the tables of a sweep spec; ``problems`` collects every problem, ``seen`` who set a name."""

    def __init__(self):
        self.problems: list[str] = []
        self.seen: dict[str, str] = {}

    def claim(self, names: tuple[str, ...], where: str) -> None:
        """Note that ``where`` sets ``names``; a name set twice is a problem."""
        for n in names:
            if n in self.seen:
                self.problems.append(f"{where}: {n} is already set by {self.seen[n]}")
            else:
                self.seen[n] = where

    def header(self, data: dict, default_name: str):
        """``name, description, scenario, stop_time``."""
        problems = self.problems
        name = data.get("name", default_name)
        if not isinstance(name, str) or not name or "/" in name or "\\" in name:
            problems.append(f"name = {name!r} must be a non-empty string without '/'")
        description = data.get("description", "")
        if not isinstance(description, str):
            problems.append("description must be a string")
        scenario = data.get("scenario")
        if not isinstance(scenario, str) or not scenario:
            problems.append('scenario must name a scenario: a built-in name ("paper") or a file')
        stop = data.get("stop_time")
        if stop is not None and (not _is_number(stop) or stop <= 0):
            problems.append(f"stop_time = {stop!r} must be a number of seconds > 0")
        return name, description, scenario, stop

    def parameters(self, params) -> dict[str, object]:
        """``[parameters]``: name -> value, tied keys expanded."""
        fixed: dict[str, object] = {}
        if not isinstance(params, dict):
            self.problems.append('[parameters] must be a table of "instance.variable" = value')
            return fixed
        for key, value in _flatten(params, "parameters", self.problems):
            names = _split_key(key, "parameters", self.problems)
            if names is None:
                continue
            if not _is_scalar(value):
                self.problems.append(f"parameters.{key} = {value!r} must be a finite number, a boolean or a string")
                continue
            self.claim(names, f"parameters.{key!r}")
            for n in names:
                fixed[n] = value
        return fixed

    def grid(self, table) -> list[Axis]:
        """``[grid]``: one axis per key, its values distinct scalars."""
        grid: list[Axis] = []
        if not isinstance(table, dict):
            self.problems.append('[grid] must be a table of "instance.variable" = [values]')
            return grid
        for key, values in _flatten(table, "grid", self.problems):
            names = _split_key(key, "grid", self.problems)
            if names is None:
                continue
            if not isinstance(values, list) or not values:
                self.problems.append(f"grid.{key!r} = {values!r} must be a non-empty list of values")
                continue
            bad = [v for v in values if not _is_scalar(v)]
            if bad:
                self.problems.append(f"grid.{key!r}: {bad[0]!r} is not a finite number, a boolean or a string")
                continue
            if len({json.dumps(v) for v in values}) != len(values):
                self.problems.append(f"grid.{key!r}: a value is listed twice (two identical runs)")
                continue
            self.claim(names, f"grid.{key!r}")
            grid.append(Axis(key, names, tuple(values)))
        return grid

    def random(self, table) -> tuple[list[Axis], int, int]:
        """``[random]``: its axes (uniform in [low, high]), the number of draws and the seed."""
        axes: list[Axis] = []
        if table is None:
            return axes, 0, 0
        if not isinstance(table, dict):
            self.problems.append('[random] must be a table with n, seed and "instance.variable" = [low, high]')
            return axes, 0, 0
        n_random = table.get("n")
        if isinstance(n_random, bool) or not isinstance(n_random, int) or n_random < 1:
            self.problems.append(f"random.n = {n_random!r} must be an integer >= 1 (the number of draws)")
            n_random = 0
        seed = table.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            self.problems.append(f"random.seed = {seed!r} must be an integer >= 0")
            seed = 0
        keys = _flatten(table, "random", self.problems, skip=("n", "seed"))
        for key, bounds in keys:
            names = _split_key(key, "random", self.problems)
            if names is None:
                continue
            if not (isinstance(bounds, list) and len(bounds) == 2 and all(_is_number(b) for b in bounds)):
                self.problems.append(f"random.{key!r} = {bounds!r} must be [low, high], two finite numbers")
                continue
            low, high = bounds
            if low > high:
                self.problems.append(f"random.{key!r} = {bounds!r}: low must be <= high")
                continue
            self.claim(names, f"random.{key!r}")
            axes.append(Axis(key, names, (), low, high))
        if not keys:  # a key with a problem has its own message
            self.problems.append('[random] has no parameter to draw; add "instance.variable" = [low, high]')
        return axes, n_random, seed


def load_spec(name_or_path: str | Path) -> SweepSpec:
    """A sweep file, or a built-in sweep by name (:func:`builtin_sweeps`).

    Raises
    ------
    SweepError
        If the file is missing, not TOML, or its structure is invalid.
    """
    import tomllib

    text = str(name_or_path)
    path = Path(text)
    if not path.exists() and path.suffix.lower() != ".toml" and (BUILTIN_DIR / f"{text}.toml").exists():
        path = BUILTIN_DIR / f"{text}.toml"
    if not path.exists():
        raise SweepError(text, [f"no such sweep file (built-in sweeps: {', '.join(builtin_sweeps()) or 'none'})"])
    try:
        data = tomllib.loads(read_config(path, "a sweep (.toml)").decode())
    except ConfigFileError as e:
        raise SweepError(str(path), [str(e)]) from None
    except RecursionError:
        raise SweepError(str(path), ["nested too deeply to read (arrays or tables inside each other)"]) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise SweepError(str(path), [f"not valid TOML: {e}"]) from None
    except OSError as e:
        raise SweepError(str(path), [f"cannot read: {e}"]) from None
    return spec_from_dict(data, source=str(path), base=path.resolve().parent, default_name=path.stem)
