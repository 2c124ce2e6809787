"""Reference trajectories with analytic derivatives up to order 4.

The paper's scenario (Section 4):

    x_d = c_x + R cos(2 pi t / T),   y_d = c_y + R sin(2 pi t / T)     (R = 2 m, T = 20 s, c = (-2, 0))
    z_d = H (3 (t/T_c)^2 - 2 (t/T_c)^3) for t < T_c, H afterwards      (H = 1 m, T_c = 30 s)
    psi_d = 0

so that x_d(0) = 0. Position and velocity of z_d are continuous at T_c; its acceleration jumps
from -6 H / T_c^2 to 0 there (PAPER_NOTES section 2).

Every trajectory returns the 18 values of :data:`REFERENCE_NAMES`: x_d, y_d, z_d with derivatives
1 to 4 (the outer loop's feedforward needs them, PAPER_NOTES section 4), and psi_d with its first
two derivatives.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import cos, isfinite, pi, sin

REFERENCE_NAMES = (
    "x_d", "x_d1", "x_d2", "x_d3", "x_d4",
    "y_d", "y_d1", "y_d2", "y_d3", "y_d4",
    "z_d", "z_d1", "z_d2", "z_d3", "z_d4",
    "psi_d", "psi_d1", "psi_d2",
)
REFERENCE_UNITS = (
    "m", "m/s", "m/s2", "m/s3", "m/s4",
    "m", "m/s", "m/s2", "m/s3", "m/s4",
    "m", "m/s", "m/s2", "m/s3", "m/s4",
    "rad", "rad/s", "rad/s2",
)


@dataclass(frozen=True)
class PaperTrajectory:
    """The paper's circle with a smooth climb (module docstring), parametrised.

    Parameters
    ----------
    radius : float
        Circle radius R [m] (2).
    period : float
        Time per lap T [s] (20).
    center_x, center_y : float
        Circle centre [m] (-2, 0).
    climb_height : float
        Final altitude H [m] (1).
    climb_time : float
        Duration of the cubic climb T_c [s] (30).
    """

    radius: float = 2.0
    period: float = 20.0
    center_x: float = -2.0
    center_y: float = 0.0
    climb_height: float = 1.0
    climb_time: float = 30.0

    def problems(self) -> list[str]:
        """Messages for every parameter outside its domain."""
        out = []
        for name in ("radius", "center_x", "center_y", "climb_height"):
            v = getattr(self, name)
            if not isfinite(v):
                out.append(f"{name} = {v!r} must be finite")
        for name in ("period", "climb_time"):
            v = getattr(self, name)
            if not (isfinite(v) and v > 0.0):
                out.append(f"{name} = {v!r} s must be finite and > 0")
        return out

    def evaluate(self, t: float) -> tuple[float, ...]:
        """The 18 reference values of :data:`REFERENCE_NAMES` at time t [s]."""
        R = self.radius
        w = 2.0 * pi / self.period
        c, s = cos(w * t), sin(w * t)
        w2 = w * w
        w3 = w2 * w
        w4 = w3 * w
        x = (self.center_x + R * c, -R * w * s, -R * w2 * c, R * w3 * s, R * w4 * c)
        y = (self.center_y + R * s, R * w * c, -R * w2 * s, -R * w3 * c, R * w4 * s)
        H, Tc = self.climb_height, self.climb_time
        if t < Tc:
            a, b = 3.0 * H / Tc**2, -2.0 * H / Tc**3
            z = (a * t * t + b * t**3, 2.0 * a * t + 3.0 * b * t * t, 2.0 * a + 6.0 * b * t, 6.0 * b, 0.0)
        else:
            z = (H, 0.0, 0.0, 0.0, 0.0)
        return x + y + z + (0.0, 0.0, 0.0)
