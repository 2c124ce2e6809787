"""Reference trajectories with analytic derivatives up to order 4.

The paper's scenario (Section 4):

    x_d = c_x + R cos(2 pi t / T),   y_d = c_y + R sin(2 pi t / T)     (R = 2 m, T = 20 s, c = (-2, 0))
    z_d = H (3 (t/T_c)^2 - 2 (t/T_c)^3) for t < T_c, H afterwards      (H = 1 m, T_c = 30 s)
    psi_d = 0

so that x_d(0) = 0. Position and velocity of z_d are continuous at T_c; its acceleration jumps
from -6 H / T_c^2 to 0 there (docs/paper.md, section 2).

Every trajectory returns the 18 values of :data:`REFERENCE_NAMES`: x_d, y_d, z_d with derivatives
1 to 4 (the outer loop's feedforward needs them, docs/paper.md, section 4), and psi_d with its first
two derivatives.
"""

from __future__ import annotations

from dataclasses import dataclass
from math import atan2, cos, isfinite, pi, sin

from .problems import problem

REFERENCE_NAMES = (
    "x_d",
    "x_d1",
    "x_d2",
    "x_d3",
    "x_d4",
    "y_d",
    "y_d1",
    "y_d2",
    "y_d3",
    "y_d4",
    "z_d",
    "z_d1",
    "z_d2",
    "z_d3",
    "z_d4",
    "psi_d",
    "psi_d1",
    "psi_d2",
)
REFERENCE_UNITS = (
    "m",
    "m/s",
    "m/s2",
    "m/s3",
    "m/s4",
    "m",
    "m/s",
    "m/s2",
    "m/s3",
    "m/s4",
    "m",
    "m/s",
    "m/s2",
    "m/s3",
    "m/s4",
    "rad",
    "rad/s",
    "rad/s2",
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
                out.append(problem(name, v, "finite"))
        for name in ("period", "climb_time"):
            v = getattr(self, name)
            if not (isfinite(v) and v > 0.0):
                out.append(problem(name, v, "finite and > 0", unit="s"))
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


def _climb(t: float, H: float, Tc: float) -> tuple[float, float, float, float, float]:
    """The paper's cubic climb to H in Tc (z and derivatives 1-4)."""
    if t < Tc:
        a, b = 3.0 * H / Tc**2, -2.0 * H / Tc**3
        return (a * t * t + b * t**3, 2.0 * a * t + 3.0 * b * t * t, 2.0 * a + 6.0 * b * t, 6.0 * b, 0.0)
    return (H, 0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Hover:
    """Hold (x, y) and climb to H with the paper's cubic (H = 0: hold the start point)."""

    x: float = 0.0
    y: float = 0.0
    climb_height: float = 1.0
    climb_time: float = 30.0

    def problems(self) -> list[str]:
        out = [
            problem(n, getattr(self, n), "finite") for n in ("x", "y", "climb_height") if not isfinite(getattr(self, n))
        ]
        if not (isfinite(self.climb_time) and self.climb_time > 0):
            out.append(problem("climb_time", self.climb_time, "finite and > 0", unit="s"))
        return out

    def evaluate(self, t: float) -> tuple[float, ...]:
        return (
            (self.x, 0.0, 0.0, 0.0, 0.0, self.y, 0.0, 0.0, 0.0, 0.0)
            + _climb(t, self.climb_height, self.climb_time)
            + (0.0, 0.0, 0.0)
        )


@dataclass(frozen=True)
class Helix:
    """The paper's circle with a constant climb rate: z = climb_rate * t."""

    radius: float = 2.0
    period: float = 20.0
    center_x: float = -2.0
    center_y: float = 0.0
    climb_rate: float = 0.05

    def problems(self) -> list[str]:
        return PaperTrajectory(self.radius, self.period, self.center_x, self.center_y).problems()

    def evaluate(self, t: float) -> tuple[float, ...]:
        v = PaperTrajectory(self.radius, self.period, self.center_x, self.center_y, 0.0, 1.0).evaluate(t)
        return v[:10] + (self.climb_rate * t, self.climb_rate, 0.0, 0.0, 0.0) + (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class FigureEight:
    """Lemniscate of Gerono: x = cx + R sin(w t), y = cy + (R / 2) sin(2 w t), the paper's climb in z."""

    radius: float = 2.0
    period: float = 20.0
    center_x: float = 0.0
    center_y: float = 0.0
    climb_height: float = 1.0
    climb_time: float = 30.0

    def problems(self) -> list[str]:
        return PaperTrajectory(
            self.radius, self.period, self.center_x, self.center_y, self.climb_height, self.climb_time
        ).problems()

    def evaluate(self, t: float) -> tuple[float, ...]:
        R, w = self.radius, 2.0 * pi / self.period
        s, c = sin(w * t), cos(w * t)
        s2, c2 = sin(2 * w * t), cos(2 * w * t)
        x = (self.center_x + R * s, R * w * c, -R * w**2 * s, -R * w**3 * c, R * w**4 * s)
        h, w2 = 0.5 * R, 2.0 * w
        y = (self.center_y + h * s2, h * w2 * c2, -h * w2**2 * s2, -h * w2**3 * c2, h * w2**4 * s2)
        return x + y + _climb(t, self.climb_height, self.climb_time) + (0.0, 0.0, 0.0)


def _septic(s: float) -> tuple[float, float, float, float, float]:
    """sigma(s) = 35 s^4 - 84 s^5 + 70 s^6 - 20 s^7 and its derivatives 1-4 in s (rest to rest)."""
    s2, s3 = s * s, s * s * s
    s4 = s2 * s2
    return (
        s4 * (35.0 - 84.0 * s + 70.0 * s2 - 20.0 * s3),
        s3 * (140.0 - 420.0 * s + 420.0 * s2 - 140.0 * s3),
        s2 * (420.0 - 1680.0 * s + 2100.0 * s2 - 840.0 * s3),
        s * (840.0 - 5040.0 * s + 8400.0 * s2 - 4200.0 * s3),
        840.0 - 10080.0 * s + 25200.0 * s2 - 16800.0 * s3,
    )


@dataclass(frozen=True)
class Waypoints:
    """Rest-to-rest minimum-snap segments through waypoints.

    Each segment of duration ``segment_time`` is the 7th-order polynomial that starts and ends
    at rest (velocity, acceleration and jerk zero): the minimum-snap curve for those boundary
    conditions. The first waypoint is the start; after the last one the reference holds it.
    ``points`` is parsed from "x,y,z; x,y,z; ..." [m].
    """

    points: tuple[tuple[float, float, float], ...] = (
        (0.0, 0.0, 0.0),
        (0.0, 0.0, 1.0),
        (2.0, 0.0, 1.0),
        (2.0, 2.0, 1.5),
        (0.0, 2.0, 1.0),
        (0.0, 0.0, 1.0),
    )
    segment_time: float = 8.0

    @staticmethod
    def parse(text: str) -> tuple[tuple[float, float, float], ...]:
        """Points from "x,y,z; x,y,z; ..." (ValueError naming the bad item)."""
        out = []
        for i, item in enumerate(p for p in text.replace("\n", ";").split(";") if p.strip()):
            parts = item.split(",")
            if len(parts) != 3:
                raise ValueError(f"waypoint {i + 1} {item.strip()!r} must be 'x,y,z'")
            try:
                xyz = tuple(float(v) for v in parts)
            except ValueError:
                raise ValueError(f"waypoint {i + 1} {item.strip()!r} is not three numbers") from None
            if not all(isfinite(v) for v in xyz):
                raise ValueError(f"waypoint {i + 1} {item.strip()!r} must be finite")
            out.append(xyz)
        if len(out) < 2:
            raise ValueError("waypoints need at least two points 'x,y,z; x,y,z'")
        return tuple(out)

    def problems(self) -> list[str]:
        out = []
        if not (isfinite(self.segment_time) and self.segment_time > 0):
            out.append(problem("segment_time", self.segment_time, "finite and > 0", unit="s"))
        if len(self.points) < 2:
            out.append(problem("waypoints", self.points, "at least two points"))
        return out

    def evaluate(self, t: float) -> tuple[float, ...]:
        T = self.segment_time
        n = len(self.points) - 1
        i = int(t // T) if t > 0 else 0
        if i >= n:
            p = self.points[-1]
            return (p[0], 0.0, 0.0, 0.0, 0.0, p[1], 0.0, 0.0, 0.0, 0.0, p[2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        s = (t - i * T) / T
        sig = _septic(max(0.0, s))
        a, b = self.points[i], self.points[i + 1]
        out: tuple[float, ...] = ()
        for axis in range(3):
            d = b[axis] - a[axis]
            out += (a[axis] + d * sig[0], d * sig[1] / T, d * sig[2] / T**2, d * sig[3] / T**3, d * sig[4] / T**4)
        return out + (0.0, 0.0, 0.0)


def heading_along_path(ref: tuple[float, ...], previous: float | None, min_speed: float = 1e-3) -> tuple[float, ...]:
    """``ref`` with psi_d = atan2(y_d', x_d') and its two derivatives (Section 3.2's suggestion).

    The angle is unwrapped against ``previous`` (the last psi_d) so that it is continuous. Below
    ``min_speed`` [m/s] of horizontal speed the heading is held with zero derivatives.
    """
    x1, x2, x3 = ref[1], ref[2], ref[3]
    y1, y2, y3 = ref[6], ref[7], ref[8]
    v2 = x1 * x1 + y1 * y1
    if v2 < min_speed * min_speed:
        psi = previous if previous is not None else ref[15]
        return ref[:15] + (psi, 0.0, 0.0)
    psi = atan2(y1, x1)
    if previous is not None:
        psi = previous + ((psi - previous + pi) % (2.0 * pi) - pi)
    num = x1 * y2 - y1 * x2
    psi1 = num / v2
    psi2 = ((x1 * y3 - y1 * x3) * v2 - num * 2.0 * (x1 * x2 + y1 * y2)) / (v2 * v2)
    return ref[:15] + (psi, psi1, psi2)
