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

Scenario events (``/events``, cosim.events) are marked in the figures over time as dotted
vertical lines at the times they took effect, named on the top axes.

A figure is drawn only when every topic and field it plots is in the log with at least one
message; otherwise it is skipped.

Other systems: a log whose instances are not (a part of) the paper's system (``trajectory``,
``posture``, ``attitude``, ``plant``) and from which no paper figure can be drawn gets one
figure per instance instead, ``<instance>_outputs.png``: every numeric output channel field
over simulation time (Real as lines, Integer and Boolean as steps, since they hold between
communication points). What cannot be drawn (String fields, channels without messages or not
of flat numbers) is said in :attr:`PlotReport.notes`; :func:`plot_report` returns both. Drawing uses matplotlib's object API with the Agg canvas
(:class:`matplotlib.figure.Figure` and ``FigureCanvasAgg``), never ``pyplot``, so it leaves the
global backend and figure state of the process alone.
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from cosim.logread import IO_TOPIC, Series, read_topics, summary_info

__all__ = ["FIGURES", "PlotReport", "plot_log", "plot_report"]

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
    return plot_report(path, out_dir, prefix=prefix).written


@dataclass
class PlotReport:
    """What :func:`plot_report` drew and what it could not.

    Attributes
    ----------
    written : list of pathlib.Path
        The PNG files written.
    notes : list of str
        One line per thing that could not be drawn, naming it and why.
    paper : bool
        Whether the log was treated as the paper's system (figures 3-6) or generically.
    """

    written: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    paper: bool = True


PAPER_INSTANCES = frozenset({"trajectory", "posture", "attitude", "plant"})
_OUTPUTS = re.compile(r"^/([^/]+)/outputs$")
_MAX_LINES_PER_AXIS = 6


def plot_report(
    path: str | os.PathLike[str], out_dir: str | os.PathLike[str], *, prefix: str | None = None
) -> PlotReport:
    """Draw what can be drawn from a log: the paper's figures, or one figure per instance.

    The paper's figures 3-6 (as :func:`plot_log` documents) when the log is of the paper's
    system: some paper figure can be drawn, or every instance in the log is one of the paper's.
    Otherwise every numeric field of every ``/<instance>/outputs`` channel over time, one figure
    per instance (``<prefix><instance>_outputs.png``). Raises ValueError if `path` is not MCAP.
    """
    info = summary_info(path)
    instances = {t.split("/")[1] for t in info["topics"] if IO_TOPIC.match(t)}
    needed = list(dict.fromkeys(topic for _, _, needs in FIGURES for topic in needs))
    logs = read_topics(path, [t for t in needed if t in info["topics"]])
    events = _events(path) if "/events" in info["topics"] else []
    out = Path(out_dir)
    report = PlotReport()
    drawable = [(name, draw, needs) for name, draw, needs in FIGURES if _available(logs, needs)]
    if drawable or (instances and instances <= PAPER_INSTANCES):
        for name, draw, needs in FIGURES:
            if (name, draw, needs) not in drawable:
                missing = [
                    f"{t} {', '.join(f for f in fields if t not in logs or f not in logs[t]) or '(no messages)'}"
                    for t, fields in needs.items()
                    if t not in logs or len(logs[t]) == 0 or any(f not in logs[t] for f in fields)
                ]
                report.notes.append(f"{name}: not drawn, the log lacks {'; '.join(missing)}")
                continue
            out.mkdir(parents=True, exist_ok=True)
            target = out / f"{prefix or ''}{name}"
            fig = draw(logs)
            if events and name != "fig3_path.png":
                _mark_events(fig, events)
            fig.savefig(target, dpi=_DPI, format="png")
            report.written.append(target)
        return report
    report.paper = False
    topics = [t for t in info["topics"] if _OUTPUTS.match(t)]
    if not topics:
        report.notes.append("the log has no /<instance>/outputs channel: nothing to draw")
        return report
    for topic in topics:
        instance = _OUTPUTS.match(topic).group(1)
        types = info["fields"].get(topic, {})
        try:
            series = read_topics(path, [topic]).get(topic)
        except ValueError as e:
            report.notes.append(f"{topic}: not drawn ({e})")
            continue
        if series is None or len(series) == 0:
            report.notes.append(f"{topic}: not drawn, the channel has no message")
            continue
        for name in series.strings:
            report.notes.append(f"{topic} field {name!r}: not drawn, it is a String")
        names = [n for n in series.fields if not all(math.isnan(v) for v in series[n])]
        if not names:
            report.notes.append(f"{topic}: not drawn, it has no numeric field")
            continue
        out.mkdir(parents=True, exist_ok=True)
        target = out / f"{prefix or ''}{instance}_outputs.png"
        _instance_figure(instance, series, names, types).savefig(target, dpi=_DPI, format="png")
        report.written.append(target)
    return report


def _instance_figure(instance: str, series: Series, names: list[str], types: dict[str, str]) -> Figure:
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
            ax.plot(series.t, series[name], label=label, **_ACTUAL, **style)
        if per_axis == 1:
            ax.set_ylabel(group[0], rotation=0, ha="right")
            if types.get(group[0]) == "boolean":
                ax.set_yticks([0, 1], ["false", "true"])
        ax.legend(loc="best", fontsize="small", ncol=3)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"/{instance}/outputs")
    return fig


def _events(path) -> list[tuple[float, str]]:
    """(time [s], "variable = value") of each applied event in the log's /events channel."""
    import json

    from mcap.reader import make_reader

    out = []
    try:
        with open(path, "rb") as f:
            for _, _, m in make_reader(f).iter_messages(topics=["/events"]):
                e = json.loads(m.data)
                out.append((float(e["time"]), f"{e['variable'].split('.', 1)[-1]} = {e['value_text']}"))
    except Exception:  # an unfinished log: the figures are still drawn, without the marks
        return out
    return out


def _mark_events(fig: Figure, events: list[tuple[float, str]]) -> None:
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
