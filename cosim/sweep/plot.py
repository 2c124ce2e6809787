"""The trade-off of a sweep: rotor energy against RMS tracking error, Pareto front marked.

Reads only a sweep's output folder (``results.csv`` and ``sweep.json``, :mod:`cosim.sweep.results`), never
the master. One panel per varied parameter, each point a run that finished ``ok``, coloured by
that parameter (a colour bar for numbers, logarithmic when they span a decade or more; a legend
for names). The Pareto front, the runs that no other run beats in both energy and error, is
joined by a line and ringed in every panel.
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from cosim.log.files import write_atomically

X_METRIC = "rms_position_error_m"
Y_METRIC = "energy_J"
LABELS = {X_METRIC: "RMS position error [m]", Y_METRIC: "rotor shaft energy [J]"}
FRONT_LABEL = "Pareto front"


def pareto_front(x, y) -> np.ndarray:
    """Which points are Pareto-optimal when both ``x`` and ``y`` are to be minimized.

    A point is dominated when another has ``x' <= x`` and ``y' <= y`` with one of them strict;
    the front is every point that is not dominated (identical points are all on it). Points with
    a non-finite coordinate are never on the front.

    Parameters
    ----------
    x, y : array_like
        Coordinates, same length.

    Returns
    -------
    numpy.ndarray of bool

    Examples
    --------
    >>> pareto_front([1, 2, 3, 2], [3, 1, 0, 2]).tolist()
    [True, True, True, False]
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.shape != y.shape:
        raise ValueError(f"x and y differ in shape: {x.shape} and {y.shape}")
    front = np.zeros(x.shape, dtype=bool)
    ok = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
    order = ok[np.lexsort((y[ok], x[ok]))]
    best = math.inf
    i = 0
    while i < len(order):
        j = i
        while j < len(order) and x[order[j]] == x[order[i]]:
            j += 1
        group = order[i:j]
        low = y[group].min()
        if low < best:
            front[group[y[group] == low]] = True
            best = low
        i = j
    return front


def _number(text: str) -> float | None:
    try:
        v = float(text)
    except (TypeError, ValueError):
        return None
    return v


def load_sweep(folder: str | Path) -> tuple[str, list[str], list[dict[str, str]]]:
    """A sweep folder's name, varied-parameter columns and rows (strings, as in results.csv)."""
    from .results import MANIFEST_FILE, RESULTS_FILE, read_manifest, read_results

    folder = Path(folder)
    header, rows = read_results(folder / RESULTS_FILE)
    data = read_manifest(folder / MANIFEST_FILE) or {}
    name, params = data.get("name", folder.name), data.get("parameters")
    if not isinstance(name, str):
        name = folder.name
    if not params:
        params = [c for c in header if "." in c]
    return name, [p for p in params if p in header], rows


def _ok_points(rows: list[dict[str, str]]) -> tuple[list[dict[str, str]], np.ndarray, np.ndarray]:
    good, xs, ys = [], [], []
    for r in rows:
        if r.get("status") != "ok":
            continue
        x, y = _number(r.get(X_METRIC, "")), _number(r.get(Y_METRIC, ""))
        if x is None or y is None or not (math.isfinite(x) and math.isfinite(y)):
            continue
        good.append(r)
        xs.append(x)
        ys.append(y)
    return good, np.array(xs), np.array(ys)


def tradeoff_figure(rows: list[dict[str, str]], params: list[str], *, title: str = "", color: str | None = None):
    """The figure: one panel per parameter of ``params`` (or only ``color``).

    Parameters
    ----------
    rows : list of dict
        Rows of results.csv.
    params : list of str
        The varied-parameter columns.
    title : str
        Figure title.
    color : str, optional
        The one parameter to colour by.

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ValueError
        If no run is ``ok`` with both metrics, or ``color`` is not a varied parameter.
    """
    from matplotlib import colors as mcolors
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D

    if color is not None and color not in params:
        raise ValueError(f"--color {color!r} is not a varied parameter; the sweep varies {', '.join(params)}")
    panels = [color] if color is not None else (params or [None])
    good, x, y = _ok_points(rows)
    if not good:
        raise ValueError(f"no run finished ok with {X_METRIC} and {Y_METRIC}; nothing to plot")
    front = pareto_front(x, y)
    fi = np.flatnonzero(front)
    fi = fi[np.lexsort((y[fi], x[fi]))]
    failed = sum(1 for r in rows if r.get("status") != "ok")

    fig = Figure(figsize=(5.6 * len(panels), 4.6), layout="constrained")
    for k, param in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), k + 1)
        if param is None:
            ax.scatter(x, y, s=28, color="tab:blue", zorder=2)
        else:
            raw = [r.get(param, "") for r in good]
            nums = [_number(v) for v in raw]
            if all(v is not None for v in nums) and len(set(nums)) > 1:
                c = np.array(nums, dtype=float)
                norm = None
                if c.min() > 0 and c.max() / c.min() >= 10:
                    norm = mcolors.LogNorm(c.min(), c.max())
                sc = ax.scatter(x, y, c=c, cmap="viridis", norm=norm, s=28, zorder=2)
                fig.colorbar(sc, ax=ax, label=param)
            else:  # strings, or a single value (a colour bar of one value says nothing)
                cats = sorted(set(raw))
                cmap = [f"C{i % 10}" for i in range(len(cats))]
                for cat, col in zip(cats, cmap, strict=True):
                    sel = np.array([v == cat for v in raw])
                    ax.scatter(x[sel], y[sel], color=col, s=28, zorder=2, label=f"{param} = {cat}")
        ax.plot(x[fi], y[fi], "-", color="black", lw=1.0, zorder=3, label=f"{FRONT_LABEL} ({len(fi)} runs)")
        ax.scatter(x[fi], y[fi], s=90, facecolors="none", edgecolors="black", lw=1.2, zorder=4)
        for values, setter in ((x, ax.set_xscale), (y, ax.set_yscale)):
            if values.min() > 0 and values.max() / values.min() >= 10:
                setter("log")
        for axis in (ax.xaxis, ax.yaxis):  # energies near 6542 J: plain numbers, no "+6.54e3" offset
            fmt = axis.get_major_formatter()
            if hasattr(fmt, "set_useOffset"):
                fmt.set_useOffset(False)
        ax.set_xlabel(LABELS[X_METRIC])
        ax.set_ylabel(LABELS[Y_METRIC])
        ax.grid(True, alpha=0.3)
        handles, labels = ax.get_legend_handles_labels()
        ring = Line2D([], [], marker="o", ls="-", color="black", markerfacecolor="none", markersize=8)
        handles = [ring if lab.startswith(FRONT_LABEL) else h for h, lab in zip(handles, labels, strict=True)]
        ax.legend(handles, labels, fontsize="small", loc="best")
        if param is not None:
            ax.set_title(f"coloured by {param}", fontsize="medium")
    note = f"{len(good)} runs" + (f", {failed} failed (not shown)" if failed else "")
    fig.suptitle(f"{title}: {note}" if title else note)
    return fig


def plot_sweep(folder: str | Path, out: str | Path | None = None, *, color: str | None = None, dpi: int = 120) -> Path:
    """Draw the trade-off of the sweep in ``folder`` as PNG (default ``folder/tradeoff.png``).

    Raises
    ------
    ValueError
        If nothing can be plotted (see :func:`tradeoff_figure`).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    folder = Path(folder)
    name, params, rows = load_sweep(folder)
    fig = tradeoff_figure(rows, params, title=name, color=color)
    path = Path(out) if out is not None else folder / "tradeoff.png"
    path.parent.mkdir(parents=True, exist_ok=True)
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, dpi=dpi, format=path.suffix[1:].lower() or "png")
    write_atomically(path, buf.getvalue())  # never through a link
    return path


def pareto_rows(folder: str | Path) -> list[str]:
    """The Pareto-optimal runs of a sweep, one line each, by increasing RMS error."""
    _, params, rows = load_sweep(folder)
    good, x, y = _ok_points(rows)
    if not good:
        return []
    fi = np.flatnonzero(pareto_front(x, y))
    fi = fi[np.lexsort((y[fi], x[fi]))]
    lines = []
    for i in fi:
        r = good[i]
        values = " ".join(f"{p}={r.get(p, '')}" for p in params)
        lines.append(f"{r.get('run_id', '')}  {values}  {X_METRIC}={x[i]:.6g}  {Y_METRIC}={y[i]:.6g}")
    return lines
