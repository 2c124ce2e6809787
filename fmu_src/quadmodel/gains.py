"""Controller gains: the LQR posture gains (22)-(28) and the attitude gain rules (30)-(31).

Posture
-------
The error dynamics (22) are three decoupled double integrators, e' = A e + B r^ with
e = (e_x, e_x', e_y, e_y', e_z, e_z'). The LQR minimises (23)

    J = integral_0^inf (e^T Q e + r^T R r) dt,   Q = I_6,   R = diag(mu_x, mu_y, mu_z)   (24)

and ``control.lqr`` gives K in the block form (25). Per axis the exact solution is
k1 = 1 / sqrt(mu) and k2 = sqrt((1 + 2 sqrt(mu)) / mu): the Riccati equation of one double
integrator with Q = I_2, R = mu solved by hand. :func:`posture_gains` computes that closed form
with the standard library only, so the FMUs need neither python-control nor numpy nor scipy at
run time; python-control stays the design tool (the tests check the closed form against
``control.lqr``).
(27): t_ss = 10 / k2; (28): zeta = k2 / (2 sqrt(k1)).

Attitude
--------
(30): k2 = 10 / (rho min(t_ss_x, t_ss_y, t_ss_z)) for all three angles. Then either the paper's
rule (31), k1 = sqrt(k2 / 2), or a damping-ratio rule, k1 = (k2 / (2 zeta))^2, which places the
inner error polynomial s^2 + k2 s + k1 at damping ratio zeta. docs/paper.md, section 4 shows why the
second exists: with (31) the slow inner pole (-0.28 rad/s for the paper's numbers) is slower than
the outer loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .problems import problem

AXES = ("x", "y", "z")
ANGLES = ("phi", "theta", "psi")
GAIN_RULES = ("paper", "zeta")


@dataclass(frozen=True)
class PostureGains:
    """LQR gains of the outer loop, per axis: k1 [1/s^2], k2 [1/s], t_ss (27) [s], zeta (28) [-]."""

    k1_x: float
    k2_x: float
    k1_y: float
    k2_y: float
    k1_z: float
    k2_z: float

    def t_ss(self, axis: str) -> float:
        """Settling time (27) of one axis [s]."""
        return 10.0 / getattr(self, f"k2_{axis}")

    def zeta(self, axis: str) -> float:
        """Damping coefficient (28) of one axis [-]."""
        return getattr(self, f"k2_{axis}") / (2.0 * math.sqrt(getattr(self, f"k1_{axis}")))

    @property
    def t_ss_min(self) -> float:
        """min(t_ss_x, t_ss_y, t_ss_z) [s], the input of rule (30)."""
        return min(self.t_ss(a) for a in AXES)

    def as_dict(self) -> dict[str, float]:
        """Gains, settling times and damping coefficients by their FMU variable names."""
        out = {}
        for a in AXES:
            out[f"k1_{a}"] = getattr(self, f"k1_{a}")
            out[f"k2_{a}"] = getattr(self, f"k2_{a}")
        for a in AXES:
            out[f"t_ss_{a}"] = self.t_ss(a)
            out[f"zeta_{a}"] = self.zeta(a)
        return out


@dataclass(frozen=True)
class AttitudeGains:
    """Gains of the inner loop (29), shared by the three angles: k1 [1/s^2], k2 [1/s]."""

    k1: float
    k2: float

    def as_dict(self) -> dict[str, float]:
        """Gains by their FMU variable names (k1_phi, k2_phi, ...)."""
        out = {}
        for a in ANGLES:
            out[f"k1_{a}"] = self.k1
            out[f"k2_{a}"] = self.k2
        return out


def _check_positive(name: str, value: float, problems: list[str]) -> None:
    if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0.0:
        problems.append(problem(name, value, "finite and > 0"))


#: Domain of the LQR weights. The closed form holds for every mu > 0; the domain is kept where
#: the numerical Riccati solution (control.lqr, the design tool) still agrees with it: to 1e-12
#: over [1e-4, 1e4], about 5e-11 at the ends; that solver fails (ill-conditioned Hamiltonian)
#: far outside, e.g. at mu = 5.6e14.
MU_MIN, MU_MAX = 1e-6, 1e6


def posture_gain_problems(mu_x: float, mu_y: float, mu_z: float) -> list[str]:
    """Messages for every mu outside [MU_MIN, MU_MAX], each naming the parameter, value and range."""
    problems: list[str] = []
    for name, value in (("mu_x", mu_x), ("mu_y", mu_y), ("mu_z", mu_z)):
        n = len(problems)
        _check_positive(name, value, problems)
        if len(problems) == n and not MU_MIN <= value <= MU_MAX:
            problems.append(problem(name, value, f"in [{MU_MIN:g}, {MU_MAX:g}]"))
    return problems


def posture_gains(mu_x: float, mu_y: float, mu_z: float) -> PostureGains:
    """LQR gains (25) of the error system (22) for Q = I_6, R = diag(mu) (24), in closed form.

    Parameters
    ----------
    mu_x, mu_y, mu_z : float
        Input weights in [MU_MIN, MU_MAX] = [1e-6, 1e6]. Larger values: slower convergence,
        smaller rotor effort.

    Returns
    -------
    PostureGains

    Raises
    ------
    ValueError
        If a weight is not finite and positive.
    """
    problems = posture_gain_problems(mu_x, mu_y, mu_z)
    if problems:
        raise ValueError("; ".join(problems))
    k1 = {a: 1.0 / math.sqrt(mu) for a, mu in zip(AXES, (mu_x, mu_y, mu_z))}
    k2 = {a: math.sqrt((1.0 + 2.0 * math.sqrt(mu)) / mu) for a, mu in zip(AXES, (mu_x, mu_y, mu_z))}
    return PostureGains(
        k1_x=k1["x"],
        k2_x=k2["x"],
        k1_y=k1["y"],
        k2_y=k2["y"],
        k1_z=k1["z"],
        k2_z=k2["z"],
    )


def posture_gains_lqr(mu_x: float, mu_y: float, mu_z: float) -> PostureGains:
    """The same gains as :func:`posture_gains`, from ``control.lqr`` on the 6-state system (22).

    The design tool's answer, for checks (the tests, ``cosim check``); imports python-control
    and numpy, which the FMUs never do.
    """
    problems = posture_gain_problems(mu_x, mu_y, mu_z)
    if problems:
        raise ValueError("; ".join(problems))
    import control
    import numpy as np

    A = np.zeros((6, 6))
    B = np.zeros((6, 3))
    for i in range(3):
        A[2 * i, 2 * i + 1] = 1.0
        B[2 * i + 1, i] = 1.0
    K, _, _ = control.lqr(A, B, np.eye(6), np.diag([mu_x, mu_y, mu_z]))
    K = np.asarray(K)
    return PostureGains(
        k1_x=float(K[0, 0]),
        k2_x=float(K[0, 1]),
        k1_y=float(K[1, 2]),
        k2_y=float(K[1, 3]),
        k1_z=float(K[2, 4]),
        k2_z=float(K[2, 5]),
    )


def attitude_gain_problems(t_ss_min: float, rho: float, rule: str, zeta: float) -> list[str]:
    """Messages for every attitude design value outside its domain."""
    problems: list[str] = []
    _check_positive("t_ss_outer", t_ss_min, problems)
    if not isinstance(rho, (int, float)) or not math.isfinite(rho) or not 0.0 < rho < 1.0:
        problems.append(problem("rho", rho, "in the open interval (0, 1)"))
    if rule not in GAIN_RULES:
        problems.append(problem("gain_rule", rule, f"one of {', '.join(GAIN_RULES)}"))
    elif rule == "zeta":
        _check_positive("zeta", zeta, problems)
    return problems


def attitude_gains(t_ss_min: float, rho: float, rule: str = "paper", zeta: float = 1.0) -> AttitudeGains:
    """Inner-loop gains from (30) and either (31) or a damping ratio.

    Parameters
    ----------
    t_ss_min : float
        min(t_ss_x, t_ss_y, t_ss_z) of the outer loop [s].
    rho : float
        Time-scale ratio in (0, 1) of (30).
    rule : {"paper", "zeta"}
        ``"paper"``: k1 = sqrt(k2 / 2) (31). ``"zeta"``: k1 = (k2 / (2 zeta))^2.
    zeta : float
        Damping ratio of the inner error dynamics, used by the ``"zeta"`` rule (> 0).

    Raises
    ------
    ValueError
        If a value is outside its domain.
    """
    problems = attitude_gain_problems(t_ss_min, rho, rule, zeta)
    if problems:
        raise ValueError("; ".join(problems))
    k2 = 10.0 / (rho * t_ss_min)
    k1 = math.sqrt(k2 / 2.0) if rule == "paper" else (k2 / (2.0 * zeta)) ** 2
    return AttitudeGains(k1=k1, k2=k2)
