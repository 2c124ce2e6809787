"""The paper's figures 3-6 as PNG files, drawn from the MCAP log of a run.

Figures (Section 4 of the paper, "Numerical simulation"):

- ``fig3_path.png``: the flown path (plant x, y, z) and the desired trajectory
  (x_d, y_d, z_d) in space.
- ``fig4_states.png``: position xi = (x, y, z) and attitude eta = (phi, theta, psi) over time,
  desired values dashed (x_d, y_d, z_d from the trajectory, phi_d, theta_d, psi_d from the posture
  controller's outputs).
- ``fig5_errors.png``: position errors x - x_d, ... as the posture controller saw them
  (``/posture/inputs``) and attitude errors phi - phi_d, ... as the attitude controller saw them
  (``/attitude/inputs``).
- ``fig6_inputs.png``: the control inputs: thrust F (``/posture/outputs``), torques tau_phi,
  tau_theta, tau_psi and rotor speeds w1..w4 (``/attitude/outputs``).

A figure is drawn only when every topic and field it plots is in the log with at least one
message; otherwise it is skipped. Drawing uses matplotlib's object API with the Agg canvas
(:class:`matplotlib.figure.Figure` and ``FigureCanvasAgg``), never ``pyplot``, so it leaves the
global backend and figure state of the process alone.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from cosim.logread import Series, read_topics

__all__ = ["FIGURES", "plot_log"]

PLANT_OUT = "/plant/outputs"
TRAJ_OUT = "/trajectory/outputs"
POSTURE_IN = "/posture/inputs"
POSTURE_OUT = "/posture/outputs"
ATTITUDE_IN = "/attitude/inputs"
ATTITUDE_OUT = "/attitude/outputs"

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

_Logs = dict[str, Series]


def _fig3(logs: _Logs) -> Figure:
    plant, traj = logs[PLANT_OUT], logs[TRAJ_OUT]
    fig = _figure((7.0, 6.0))
    ax = fig.add_subplot(projection="3d")
    ax.plot(plant["x"], plant["y"], plant["z"], label="flown (x, y, z)", **_ACTUAL)
    ax.plot(traj["x_d"], traj["y_d"], traj["z_d"], label="desired (x_d, y_d, z_d)", **_DESIRED)
    ax.scatter([plant["x"][0]], [plant["y"][0]], [plant["z"][0]], marker="o", label="start")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(loc="upper left")
    ax.set_title("Fig. 3. Trajectory of the quadcopter in space")
    return fig


def _fig4(logs: _Logs) -> Figure:
    plant, traj, posture = logs[PLANT_OUT], logs[TRAJ_OUT], logs[POSTURE_OUT]
    fig = _figure((10.0, 7.5))
    axes = fig.subplots(3, 2, sharex=True)
    rows = [
        (("x", "m", traj, "x_d"), ("phi", "rad", posture, "phi_d")),
        (("y", "m", traj, "y_d"), ("theta", "rad", posture, "theta_d")),
        (("z", "m", traj, "z_d"), ("psi", "rad", posture, "psi_d")),
    ]
    for row, cells in zip(axes, rows, strict=True):
        for ax, (name, unit, ref, ref_name) in zip(row, cells, strict=True):
            ax.plot(plant.t, plant[name], label=_greek(name), **_ACTUAL)
            ax.plot(ref.t, ref[ref_name], label=_greek(ref_name), **_DESIRED)
            ax.set_ylabel(f"{_greek(name)} [{unit}]")
            ax.legend(loc="best", fontsize="small")
            ax.grid(True, alpha=0.3)
    axes[0][0].set_title("position ξ")
    axes[0][1].set_title("attitude η")
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle("Fig. 4. Graphics of ξ and η (desired dashed)")
    return fig


def _fig5(logs: _Logs) -> Figure:
    posture, attitude = logs[POSTURE_IN], logs[ATTITUDE_IN]
    fig = _figure((10.0, 7.5))
    axes = fig.subplots(3, 2, sharex=True)
    rows = [(("x", "m"), ("phi", "rad")), (("y", "m"), ("theta", "rad")), (("z", "m"), ("psi", "rad"))]
    for row, cells in zip(axes, rows, strict=True):
        for ax, (name, unit) in zip(row, cells, strict=True):
            src = posture if unit == "m" else attitude
            ax.plot(src.t, src[name] - src[f"{name}_d"], **_ACTUAL)
            ax.axhline(0.0, color="0.5", linewidth=0.8)
            ax.set_ylabel(f"e_{_greek(name)} [{unit}]")
            ax.grid(True, alpha=0.3)
    axes[0][0].set_title("posture errors e = ξ - ξ_d")
    axes[0][1].set_title("orientation errors e = η - η_d")
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    fig.suptitle("Fig. 5. Graphics of posture and orientation errors")
    return fig


def _fig6(logs: _Logs) -> Figure:
    posture, attitude = logs[POSTURE_OUT], logs[ATTITUDE_OUT]
    fig = _figure((9.0, 10.0))
    ax_f, ax_tau, ax_w, ax_dw = fig.subplots(4, 1, sharex=True)
    ax_f.plot(posture.t, posture["F"], label="F", **_ACTUAL)
    ax_f.set_ylabel("thrust F [N]")
    for name in ("tau_phi", "tau_theta", "tau_psi"):
        ax_tau.plot(attitude.t, attitude[name], label=_greek(name), **_ACTUAL)
    ax_tau.set_ylabel("torque [N m]")
    # near hover the four speeds lie within a few rad/s of each other: each rotor has its own
    # colour and line style, and the panel below shows each one's difference from their mean
    names = ("w1", "w2", "w3", "w4")
    mean = sum(np.asarray(attitude[n], dtype=float) for n in names) / 4.0
    for name, style in zip(names, ROTOR_STYLES, strict=True):
        ax_w.plot(attitude.t, attitude[name], label=name, **style)
        ax_dw.plot(attitude.t, np.asarray(attitude[name], dtype=float) - mean, label=f"{name} - mean", **style)
    ax_w.set_ylabel("rotor speed [rad/s]")
    ax_dw.set_ylabel("w_i - mean [rad/s]")
    ax_dw.set_xlabel("time [s]")
    for ax in (ax_f, ax_tau, ax_w, ax_dw):
        ax.legend(loc="best", fontsize="small", ncol=4)
        ax.grid(True, alpha=0.3)
    fig.suptitle("Fig. 6. Graphics of control inputs")
    return fig


#: (file name, drawing function, {topic: fields it needs}) for each figure, in paper order.
FIGURES: tuple[tuple[str, Callable[[_Logs], Figure], dict[str, tuple[str, ...]]], ...] = (
    (
        "fig3_path.png",
        _fig3,
        {PLANT_OUT: ("x", "y", "z"), TRAJ_OUT: ("x_d", "y_d", "z_d")},
    ),
    (
        "fig4_states.png",
        _fig4,
        {
            PLANT_OUT: ("x", "y", "z", "phi", "theta", "psi"),
            TRAJ_OUT: ("x_d", "y_d", "z_d"),
            POSTURE_OUT: ("phi_d", "theta_d", "psi_d"),
        },
    ),
    (
        "fig5_errors.png",
        _fig5,
        {
            POSTURE_IN: ("x", "y", "z", "x_d", "y_d", "z_d"),
            ATTITUDE_IN: ("phi", "theta", "psi", "phi_d", "theta_d", "psi_d"),
        },
    ),
    (
        "fig6_inputs.png",
        _fig6,
        {
            POSTURE_OUT: ("F",),
            ATTITUDE_OUT: ("tau_phi", "tau_theta", "tau_psi", "w1", "w2", "w3", "w4"),
        },
    ),
)


def plot_log(path: str | os.PathLike[str], out_dir: str | os.PathLike[str], *, prefix: str | None = None) -> list[Path]:
    """Draw the paper's figures 3-6 from an MCAP log and write them as PNG files.

    Parameters
    ----------
    path : str or os.PathLike
        MCAP log of a run (finished or not; see :func:`cosim.logread.read_topics`).
    out_dir : str or os.PathLike
        Directory for the PNG files; created if missing.
    prefix : str, optional
        Prepended as is to every file name (``prefix="run1_"`` gives ``run1_fig3_path.png``).

    Returns
    -------
    list of pathlib.Path
        The files written, in figure order. A figure whose topics or fields are missing from the
        log (or have no message) is skipped and not listed.

    Raises
    ------
    ValueError
        If `path` is not an MCAP file, or a topic a figure needs is not a JSON channel of flat
        numeric objects.

    Examples
    --------
    >>> plot_log("logs/paper.mcap", "logs/plots")  # doctest: +SKIP
    [PosixPath('logs/plots/fig3_path.png'), ..., PosixPath('logs/plots/fig6_inputs.png')]
    """
    needed = list(dict.fromkeys(topic for _, _, needs in FIGURES for topic in needs))
    logs = read_topics(path, needed)
    out = Path(out_dir)
    written: list[Path] = []
    for name, draw, needs in FIGURES:
        if not _available(logs, needs):
            continue
        out.mkdir(parents=True, exist_ok=True)
        target = out / f"{prefix or ''}{name}"
        fig = draw(logs)
        fig.savefig(target, dpi=_DPI, format="png")
        written.append(target)
    return written


def _available(logs: _Logs, needs: dict[str, Sequence[str]]) -> bool:
    for topic, fields in needs.items():
        series = logs.get(topic)
        if series is None or len(series) == 0 or any(f not in series for f in fields):
            return False
    return True


def _figure(size: tuple[float, float]) -> Figure:
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


_GREEK = {"phi": "φ", "theta": "θ", "psi": "ψ", "tau": "τ"}


def _greek(name: str) -> str:
    """``"tau_phi"`` -> ``"τ_φ"``, ``"x"`` -> ``"x"``."""
    return "_".join(_GREEK.get(part, part) for part in name.split("_"))
