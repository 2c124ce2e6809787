"""An independent continuous-time solution of the paper's closed loop, for comparison with the co-simulation.

The loop is written here from the model package (not from the FMUs): plant (5)-(6) with the
mixer (10)-(11), the posture law and the attitude law evaluated continuously (no sampling, no
hold), integrated by scipy's ``solve_ivp`` with tight tolerances. The trajectory's acceleration
jumps at the end of the climb, so the integration restarts there.
"""

from __future__ import annotations

import math

import numpy as np
from quadmodel import attitude, dynamics, gains, posture, trajectory
from quadmodel.params import get_preset
from scipy.integrate import solve_ivp


def closed_loop_solution(
    t_end: float = 60.0,
    *,
    mu: float = 2.0,
    rho: float = 0.2,
    rule: str = "paper",
    zeta: float = 1.0,
    feedforward: str = "state",
    preset: str = "f450",
    psi0: float = math.pi / 4,
    rtol: float = 1e-11,
    atol: float = 1e-12,
):
    """Dense solution of the continuous closed loop: returns a callable t -> 12-state array."""
    af = get_preset(preset)
    pg = gains.posture_gains(mu, mu, mu)
    gt = (pg.k1_x, pg.k2_x, pg.k1_y, pg.k2_y, pg.k1_z, pg.k2_z)
    ag = gains.attitude_gains(pg.t_ss_min, rho, rule, zeta)
    tr = trajectory.PaperTrajectory()

    def rhs(t, s):
        out = posture.posture_law(*s[0:6], s[6], s[7], s[9], s[10], tr.evaluate(t), gt, af.m, af.g, feedforward)
        w = attitude.attitude_law(*s[6:12], *out[1:10], out[0], ag.k1, ag.k2, af.Jxx, af.Jyy, af.Jzz, af.l, af.k, af.b)
        F, tp, tt, ty = dynamics.mix(*w[:4], af.l, af.k, af.b)
        return dynamics.plant_derivative(s, F, tp, tt, ty, af)

    s0 = np.zeros(12)
    s0[8] = psi0
    pieces = []
    t0 = 0.0
    for t1 in sorted({min(30.0, t_end), t_end}):
        if t1 <= t0:
            continue
        sol = solve_ivp(rhs, (t0, t1), s0, method="DOP853", rtol=rtol, atol=atol, dense_output=True)
        if not sol.success:
            raise RuntimeError(sol.message)
        pieces.append((t0, t1, sol.sol))
        s0 = sol.y[:, -1]
        t0 = t1

    def at(t):
        t = np.asarray(t, dtype=float)
        out = np.empty((12, t.size))
        for i, (a, b, f) in enumerate(pieces):
            last = i == len(pieces) - 1
            mask = (t >= a) & ((t <= b) | last) if i else (t <= b) | last
            if mask.any():
                out[:, mask] = f(t[mask])
        return out

    return at
