"""The quadcopter system: the four instances, their connections, rates and the paper's parameters.

Instance names are a contract (docs/design.md): ``trajectory``, ``posture``, ``attitude``,
``plant``. They are listed in signal-flow order, which is the master's Gauss-Seidel order.
"""

from __future__ import annotations

from pathlib import Path

from quadmodel.params import ROTORS

from cosim.core.system import Component, Connection, Connector, System

#: instance -> (FMU model identifier, default step size [s]).
INSTANCES = {
    "trajectory": ("Trajectory", 0.01),
    "posture": ("PostureController", 0.01),
    "attitude": ("AttitudeController", 0.002),
    "plant": ("QuadcopterPlant", 0.001),
}
BASE_STEP = 0.001
STOP_TIME = 60.0

REFERENCE = [f"{a}_d{s}" for a in "xyz" for s in ("", "1", "2", "3", "4")] + ["psi_d", "psi_d1", "psi_d2"]
PLANT_TO_POSTURE = ["x", "y", "z", "vx", "vy", "vz", "phi", "theta", "phi_dot", "theta_dot", "airframe_m", "airframe_g"]
PLANT_TO_ATTITUDE = ["phi", "theta", "psi", "phi_dot", "theta_dot", "psi_dot"] + [
    f"airframe_{n}" for n in ("Jxx", "Jyy", "Jzz", "l", "k", "b")
]
POSTURE_TO_ATTITUDE = [f"{a}_d{s}" for s in ("", "1", "2") for a in ("phi", "theta", "psi")] + ["F", "t_sample"]

#: The paper's design (Section 4), written into the system file so that it says what it runs.
PAPER_PARAMETERS = {
    "posture": {"mu_x": 2.0, "mu_y": 2.0, "mu_z": 2.0, "feedforward": "state", "thrust_angles": "desired"},
    "attitude": {"rho": 0.2, "gain_rule": "paper", "zeta": 1.0, "extrapolate": False},
    "plant": {"preset": "f450", "substeps": 1},
    "trajectory": {"kind": "paper"},
}


def _measured(name: str) -> str:
    """The controllers see the plant's measured outputs (x_m, ...: equal to the state without noise)."""
    return name if name.startswith("airframe_") else f"{name}_m"


def connections() -> list[Connection]:
    """Every connection of the closed loop."""
    out = [Connection("trajectory", n, "posture", n.replace("psi_d", "psi_ref")) for n in REFERENCE]
    out += [Connection("plant", _measured(n), "posture", n) for n in PLANT_TO_POSTURE]
    out += [Connection("plant", _measured(n), "attitude", n) for n in PLANT_TO_ATTITUDE]
    out += [Connection("posture", n, "attitude", n) for n in POSTURE_TO_ATTITUDE]
    out.append(Connection("posture", "t_ss_min", "attitude", "t_ss_outer"))
    out += [Connection("attitude", n, "plant", n) for n in ROTORS]
    return out


def system(fmu_dir: str | Path) -> System:
    """The closed loop with the FMUs in ``fmu_dir`` at the default rates and the paper's parameters."""
    fmu_dir = Path(fmu_dir)
    links = connections()
    components = []
    for name, (model, step) in INSTANCES.items():
        connectors = []
        for k in links:
            if k.start_element == name:
                connectors.append(Connector(k.start_connector, "output", "Real"))
            if k.end_element == name:
                connectors.append(Connector(k.end_connector, "input", "Real"))
        components.append(
            Component(
                name=name,
                source=fmu_dir / f"{model}.fmu",
                step_size=step,
                parameters=dict(PAPER_PARAMETERS[name]),
                connectors=list(dict.fromkeys(connectors)),
            )
        )
    return System(
        name="quadcopter",
        components=components,
        connections=links,
        start_time=0.0,
        stop_time=STOP_TIME,
        base_step=BASE_STEP,
    )
