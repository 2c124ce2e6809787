"""Effects beyond the paper's ideal plant: aerodynamics, wind, sensor noise, motors.

All are off by default (the paper's behaviour); each is a plant parameter.

Induced power (momentum theory)
    P_i = f_i^(3/2) / sqrt(2 rho_air A), A = pi r^2: the ideal power of a rotor of radius r that
    produces thrust f_i in hover. Real rotors need more: the figure of merit
    FM = sum P_induced / sum P_shaft is 0.4-0.7 for real propellers (docs/paper.md, section 7).
Linear drag
    F_drag = -c (v - v_wind) [N], isotropic, c [N s/m].
Wind
    A constant wind of ``speed`` [m/s] blowing towards ``direction`` [rad, from the earth x axis
    in the horizontal plane] plus turbulent gusts: in each earth axis an independent first-order
    Gauss-Markov process with the Dryden model's correlation time L / V (L the turbulence scale
    length [m], V the airspeed scale, here max(speed, 1 m/s)) and standard deviation
    ``intensity`` [m/s], updated exactly once per plant step (the discrete process has the same
    variance and correlation as the continuous one at any step size).
Sensor noise
    White Gaussian noise of given standard deviations on what the controllers measure (position,
    velocity, angles, angle rates), drawn once per plant step.

Randomness comes from ``numpy.random.Generator`` objects seeded by the caller, so that a run is
reproducible from its seed; numbers are drawn in blocks to keep the per-step cost low.
"""

from __future__ import annotations

import math

RHO_AIR = 1.225  # kg/m^3, ISA sea level


def induced_power(thrust: float, rotor_radius: float, rho_air: float = RHO_AIR) -> float:
    """Ideal induced power [W] of one rotor producing ``thrust`` [N] (0 for thrust <= 0)."""
    if thrust <= 0.0:
        return 0.0
    return thrust**1.5 / math.sqrt(2.0 * rho_air * math.pi * rotor_radius * rotor_radius)


class NormalStream:
    """Standard normal numbers from a seeded numpy Generator, drawn in blocks."""

    __slots__ = ("_rng", "_block", "_buf", "_i")

    def __init__(self, rng, block: int = 4096):
        self._rng = rng
        self._block = block
        self._buf: list[float] = []
        self._i = 0

    def next(self) -> float:
        if self._i >= len(self._buf):
            self._buf = self._rng.standard_normal(self._block).tolist()
            self._i = 0
        v = self._buf[self._i]
        self._i += 1
        return v


class Wind:
    """Constant wind plus Dryden-like gusts (module docstring); call :meth:`step` once per plant step."""

    def __init__(self, speed: float, direction: float, intensity: float, scale_length: float, rng):
        self.mean = (speed * math.cos(direction), speed * math.sin(direction), 0.0)
        self.intensity = intensity
        self.tau = scale_length / max(speed, 1.0)
        self.gust = [0.0, 0.0, 0.0]
        self._noise = NormalStream(rng) if intensity > 0.0 else None
        if self._noise is not None:  # start in the stationary distribution
            self.gust = [intensity * self._noise.next() for _ in range(3)]

    def step(self, h: float) -> tuple[float, float, float]:
        """Advance the gusts by h [s]; return the wind velocity [m/s] for the coming step."""
        if self._noise is not None:
            a = math.exp(-h / self.tau)
            b = self.intensity * math.sqrt(1.0 - a * a)
            g = self.gust
            for i in range(3):
                g[i] = a * g[i] + b * self._noise.next()
        m, g = self.mean, self.gust
        return m[0] + g[0], m[1] + g[1], m[2] + g[2]


class SensorNoise:
    """Additive white noise on the 12 measured plant quantities (position, velocity, angles, rates)."""

    def __init__(self, position: float, velocity: float, angle: float, rate: float, rng):
        self.sigma = (position,) * 3 + (velocity,) * 3 + (angle,) * 3 + (rate,) * 3
        self.active = any(s > 0.0 for s in self.sigma)
        self._noise = NormalStream(rng) if self.active else None

    def measure(self, state) -> list[float]:
        """``state`` (12 values) with noise added."""
        if not self.active:
            return list(state)
        n = self._noise
        return [v + s * n.next() if s > 0.0 else v for v, s in zip(state, self.sigma)]
