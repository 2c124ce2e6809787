"""Drawing: the paper's figures 3-6 and the per-instance figures of other systems, from the
collected data (:class:`cosim.analysis.figdata.FigureData`), on matplotlib's Agg canvas (the
object API, never ``pyplot``), and their PNG files.
"""

from __future__ import annotations

import io
from collections.abc import Callable, Iterable
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from quadmodel.params import ROTORS

from cosim.analysis.figdata import (
    ATTITUDE_IN,
    ATTITUDE_OUT,
    FIGURE_NEEDS,
    PLANT_OUT,
    POSTURE_IN,
    POSTURE_OUT,
    TRAJ_OUT,
    FigureData,
)

_DPI = 120


_DESIRED = {"linestyle": "--", "linewidth": 1.2}


#: Rotors 1-4 in figure 6: a colour and a line style each, so that overlapping curves stay apart.
ROTOR_STYLES = (
    {"color": "tab:red", "linestyle": "-", "linewidth": 1.4},
    {"color": "tab:blue", "linestyle": "--", "linewidth": 1.4},
    {"color": "tab:green", "linestyle": ":", "linewidth": 1.8},
    {"color": "tab:purple", "linestyle": "-.", "linewidth": 1.4},
)


_ACTUAL = {"linewidth": 1.2}


def _fig3(data: FigureData) -> Figure:
    _, flown = data.points(PLANT_OUT, "x, y, z")
    _, desired = data.points(TRAJ_OUT, "x_d, y_d, z_d")
    fig = _figure((7.0, 6.0), margins={"left": 0.0, "right": 1.0, "bottom": 0.03, "top": 0.93})
    ax = fig.add_subplot(projection="3d")
    ax.plot(flown[:, 0], flown[:, 1], flown[:, 2], label="flown (x, y, z)", **_ACTUAL)
    ax.plot(desired[:, 0], desired[:, 1], desired[:, 2], label="desired (x_d, y_d, z_d)", **_DESIRED)
    ax.scatter([flown[0, 0]], [flown[0, 1]], [flown[0, 2]], marker="o", label="start")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(loc="upper left")
    ax.set_title("Fig. 3. Trajectory of the quadcopter in space")
    return fig


def _fig4(data: FigureData) -> Figure:
    fig = _figure((10.0, 7.5), margins=_GRID_3X2)
    axes = fig.subplots(3, 2, sharex=True)
    rows = [
        (("x", "m", TRAJ_OUT, "x_d"), ("phi", "rad", POSTURE_OUT, "phi_d")),
        (("y", "m", TRAJ_OUT, "y_d"), ("theta", "rad", POSTURE_OUT, "theta_d")),
        (("z", "m", TRAJ_OUT, "z_d"), ("psi", "rad", POSTURE_OUT, "psi_d")),
    ]
    for row, cells in zip(axes, rows, strict=True):
        for ax, (name, unit, ref, ref_name) in zip(row, cells, strict=True):
            ax.plot(*data.line(PLANT_OUT, name), label=_greek(name), **_ACTUAL)
            ax.plot(*data.line(ref, ref_name), label=_greek(ref_name), **_DESIRED)
            ax.set_ylabel(f"{_greek(name)} [{unit}]")
            ax.legend(loc="best", fontsize="small")
            ax.grid(True, alpha=0.3)
    return _titled(fig, axes, ("position ξ", "attitude η"), "Fig. 4. Graphics of ξ and η (desired dashed)")


def _fig5(data: FigureData) -> Figure:
    fig = _figure((10.0, 7.5), margins=_GRID_3X2)
    axes = fig.subplots(3, 2, sharex=True)
    rows = [(("x", "m"), ("phi", "rad")), (("y", "m"), ("theta", "rad")), (("z", "m"), ("psi", "rad"))]
    for row, cells in zip(axes, rows, strict=True):
        for ax, (name, unit) in zip(row, cells, strict=True):
            src = POSTURE_IN if unit == "m" else ATTITUDE_IN
            ax.plot(*data.line(src, f"{name} - {name}_d"), **_ACTUAL)
            ax.axhline(0.0, color="0.5", linewidth=0.8)
            ax.set_ylabel(f"e_{_greek(name)} [{unit}]")
            ax.grid(True, alpha=0.3)
    columns = ("posture errors e = ξ - ξ_d", "orientation errors e = η - η_d")
    return _titled(fig, axes, columns, "Fig. 5. Graphics of posture and orientation errors")


def _titled(fig: Figure, axes, columns: tuple[str, str], title: str) -> Figure:
    """A 3x2 grid's column titles, time axes along its bottom row and the figure's title."""
    axes[0][0].set_title(columns[0])
    axes[0][1].set_title(columns[1])
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle(title)
    return fig


def _fig6(data: FigureData) -> Figure:
    fig = _figure((9.0, 10.0), margins={"left": 0.13, "right": 0.98, "bottom": 0.05, "top": 0.95, "hspace": 0.1})
    ax_f, ax_tau, ax_w, ax_dw = fig.subplots(4, 1, sharex=True)
    ax_f.plot(*data.line(POSTURE_OUT, "F"), label="F", **_ACTUAL)
    ax_f.set_ylabel("thrust F [N]")
    for name in ("tau_phi", "tau_theta", "tau_psi"):
        ax_tau.plot(*data.line(ATTITUDE_OUT, name), label=_greek(name), **_ACTUAL)
    ax_tau.set_ylabel("torque [N m]")
    # near hover the four speeds lie within a few rad/s of each other: each rotor has its own
    # colour and line style, and the panel below shows each one's difference from their mean
    for name, style in zip(ROTORS, ROTOR_STYLES, strict=True):
        ax_w.plot(*data.line(ATTITUDE_OUT, name), label=name, **style)
        ax_dw.plot(*data.line(ATTITUDE_OUT, f"{name} - mean"), label=f"{name} - mean", **style)
    ax_w.set_ylabel("rotor speed [rad/s]")
    ax_dw.set_ylabel("w_i - mean [rad/s]")
    ax_dw.set_xlabel("time [s]")
    for ax in (ax_f, ax_tau, ax_w, ax_dw):
        ax.legend(loc="best", fontsize="small", ncol=4)
        ax.grid(True, alpha=0.3)
    fig.suptitle("Fig. 6. Graphics of control inputs")
    return fig


#: (file name, drawing function, {topic: fields it needs}) for each figure, in paper order.
FIGURES: tuple[tuple[str, Callable[[FigureData], Figure], dict[str, tuple[str, ...]]], ...] = tuple(
    (name, draw, FIGURE_NEEDS[name])
    for name, draw in (
        ("fig3_path.png", _fig3),
        ("fig4_states.png", _fig4),
        ("fig5_errors.png", _fig5),
        ("fig6_inputs.png", _fig6),
    )
)


_MAX_LINES_PER_AXIS = 6


def _save_png(fig, target: Path) -> None:
    """The figure as PNG at ``target``, created without following a link (CannotWrite, an OSError)."""
    from cosim.log.files import write_atomically

    buf = io.BytesIO()
    fig.savefig(buf, dpi=_DPI, format="png", pil_kwargs=_PNG)
    write_atomically(target, buf.getvalue())


def _instance_figure(instance: str, data: FigureData, topic: str, names: list[str], types: dict[str, str]) -> Figure:
    """One axis per field up to eight fields, else up to six fields per axis."""
    per_axis = 1 if len(names) <= 8 else _MAX_LINES_PER_AXIS
    groups = [names[i : i + per_axis] for i in range(0, len(names), per_axis)]
    fig = _figure((9.0, 1.2 + 1.6 * len(groups)))
    axes = fig.subplots(len(groups), 1, sharex=True, squeeze=False)[:, 0]
    for ax, group in zip(axes, groups, strict=True):
        for name in group:
            kind = types.get(name, "number")
            style = {"drawstyle": "steps-post"} if kind in ("integer", "boolean") else {}
            label = f"{name} ({kind})" if kind != "number" else name
            ax.plot(*data.line(topic, name), label=label, **_ACTUAL, **style)
        if per_axis == 1:
            ax.set_ylabel(group[0], rotation=0, ha="right")
            if types.get(group[0]) == "boolean":
                ax.set_yticks([0, 1], ["false", "true"])
        ax.legend(loc="best", fontsize="small", ncol=3)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"/{instance}/outputs")
    return fig


def _mark_events(fig: Figure, events: Iterable[tuple[float, str]]) -> None:
    for i, ax in enumerate(fig.axes):
        for t, label in events:
            ax.axvline(t, color="0.35", linestyle=":", linewidth=1.0)
            if i == 0:
                ax.annotate(
                    label,
                    (t, 1.0),
                    xycoords=("data", "axes fraction"),
                    fontsize=7,
                    rotation=90,
                    va="top",
                    ha="right",
                    color="0.35",
                )


def _figure(size: tuple[float, float], margins: dict[str, float] | None = None) -> Figure:
    """A figure on the Agg canvas: with ``margins`` (``subplots_adjust``'s) fixed, else laid out.

    The paper's figures have fixed margins, chosen once for their fixed labels: matplotlib's
    constrained layout measures every label by drawing the figure once more before it is
    saved, half of the drawing time (tests/test_plot.py checks that the labels stay inside).
    The per-instance figures of other systems, whose labels are the variables' names, are laid
    out by it.
    """
    fig = Figure(figsize=size, layout=None if margins is not None else "constrained")
    if margins is not None:
        fig.subplots_adjust(**margins)
    FigureCanvasAgg(fig)
    return fig


#: The margins of the paper's 3 x 2 grids of time plots (figures 4 and 5).
_GRID_3X2 = {"left": 0.1, "right": 0.98, "bottom": 0.07, "top": 0.9, "wspace": 0.25, "hspace": 0.12}


#: PNG compression of the figures: zlib level 1 (the default, 6, took a fifth of the drawing
#: time for files 0 to 20 % smaller: the paper's four, 524 kB against 580 kB).
_PNG = {"compress_level": 1}


_GREEK = {"phi": "φ", "theta": "θ", "psi": "ψ", "tau": "τ"}


def _greek(name: str) -> str:
    """``"tau_phi"`` -> ``"τ_φ"``, ``"x"`` -> ``"x"``."""
    return "_".join(_GREEK.get(part, part) for part in name.split("_"))
