"""FMU ``QuadcopterPlant``: the paper's model (5)-(6) driven by rotor speeds, integrated with RK4."""

import math

from pythonfmu.default_experiment import DefaultExperiment

from quadfmu import QuadSlave as Fmi2Slave  # the FMU binary looks for "class X(Fmi2Slave):"
from quadmodel.dynamics import STATE_NAMES, STATE_UNITS, mix, rk4_step, shaft_power
from quadmodel.params import DEFAULT_PRESET, DESCRIPTIONS, PRESETS, UNITS, get_preset

_STATE_TEXT = {
    "x": "position, earth x", "y": "position, earth y", "z": "position, earth z (up)",
    "vx": "velocity, earth x", "vy": "velocity, earth y", "vz": "velocity, earth z",
    "phi": "roll angle (2)", "theta": "pitch angle (2)", "psi": "yaw angle (2)",
    "phi_dot": "roll rate d(phi)/dt", "theta_dot": "pitch rate d(theta)/dt", "psi_dot": "yaw rate d(psi)/dt",
}
_INITIAL = {"x0": 0.0, "y0": 0.0, "z0": 0.0, "phi0": 0.0, "theta0": 0.0, "psi0": math.pi / 4}
_OVERRIDES = ("m", "Jxx", "Jyy", "Jzz", "l", "k", "b")
_APPLIED = (
    ("F", "N", "total thrust applied over the last step (10)-(11)"),
    ("tau_phi", "N.m", "roll torque applied over the last step"),
    ("tau_theta", "N.m", "pitch torque applied over the last step"),
    ("tau_psi", "N.m", "yaw torque applied over the last step"),
    ("power", "W", "rotor shaft power over the last step, sum b w_i^3"),
)
AIRFRAME_OUTPUTS = ("m", "g", "Jxx", "Jyy", "Jzz", "l", "k", "b")
HOVER_F450 = PRESETS["f450"].hover_speed


class QuadcopterPlant(Fmi2Slave):
    """The paper's quadcopter (5)-(6) with rotation (2) as printed and mixer (10) corrected.

    Inputs are rotor speeds [rad/s], held over each step; RK4 with ``substeps`` sub-steps per
    communication step. Outputs are the state at the communication point (no direct feedthrough)
    and the airframe constants, which the controllers take as inputs so that changing
    ``plant.preset`` alone keeps the controllers' model consistent with the plant.
    """

    author = "quadcopter-cosim"
    description = "Quadcopter plant of the paper, equations (2), (4)-(6), (10)-(11), fixed-step RK4"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=60.0, step_size=0.001)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare("preset", DEFAULT_PRESET, "parameter",
                     description="airframe: " + ", ".join(PRESETS) + " (quadmodel.params cites each source)")
        for name in _OVERRIDES:
            self.declare(name, 0.0, "parameter", unit=UNITS[name],
                         description=f"{DESCRIPTIONS[name]}; 0 takes the preset's value, otherwise > 0")
        self.declare("g", 9.81, "parameter", unit="m/s2", description="gravitational acceleration, > 0")
        for name, value in _INITIAL.items():
            unit = "m" if name[0] in "xyz" else "rad"
            self.declare(name, value, "parameter", unit=unit, description=f"initial {_STATE_TEXT[name[:-1]]}")
        self.declare("substeps", 1, "parameter", description="RK4 sub-steps per communication step, >= 1")
        for i in range(1, 5):
            self.declare(f"w{i}", HOVER_F450, "input", unit="rad/s",
                         description=f"rotor {i} speed, held over the step (start: hover of the f450 preset)")
        for name, unit in zip(STATE_NAMES, STATE_UNITS):
            self.declare(name, 0.0, "output", unit=unit, description=_STATE_TEXT[name], depends_on=[])
        for name, unit, text in _APPLIED:
            self.declare(name, 0.0, "output", unit=unit, description=text, depends_on=[])
        self.declare("energy", 0.0, "output", unit="J", description="rotor shaft energy since the start",
                     depends_on=[])
        for name in AIRFRAME_OUTPUTS:
            self.declare(f"airframe_{name}", 0.0, "output", variability="discrete", unit=UNITS[name],
                         description=f"{DESCRIPTIONS[name]} in use (for the controllers)", depends_on=[])
        self._state = [0.0] * 12
        self._airframe = get_preset(DEFAULT_PRESET)

    def prepare(self):
        problems = []
        try:
            base = get_preset(self.preset)
        except ValueError as e:
            return [str(e)]
        overrides = {}
        for name in _OVERRIDES + ("g",):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0.0 or (name == "g" and v == 0.0):
                problems.append(f"{name} = {v!r} {UNITS[name]} must be finite and > 0"
                                + ("" if name == "g" else " (or 0 for the preset's value)"))
            elif v > 0.0:
                overrides[name] = v
        for name in _INITIAL:
            if not math.isfinite(getattr(self, name)):
                problems.append(f"{name} = {getattr(self, name)!r} must be finite")
        if self.substeps < 1:
            problems.append(f"substeps = {self.substeps!r} must be an integer >= 1")
        if problems:
            return problems
        self._airframe = base.with_overrides(**overrides)
        for name in AIRFRAME_OUTPUTS:
            setattr(self, f"airframe_{name}", getattr(self._airframe, name))
        self._state = [self.x0, self.y0, self.z0, 0.0, 0.0, 0.0, self.phi0, self.theta0, self.psi0, 0.0, 0.0, 0.0]
        self.energy = 0.0
        self._publish()
        return []

    def _publish(self):
        d = self.__dict__
        for name, value in zip(STATE_NAMES, self._state):
            d[name] = value

    def step(self, t, h):
        af = self._airframe
        w1, w2, w3, w4 = self.w1, self.w2, self.w3, self.w4
        F, tp, tt, ty = mix(w1, w2, w3, w4, af.l, af.k, af.b)
        n = self.substeps
        hs = h / n
        s = self._state
        for _ in range(n):
            s = rk4_step(s, F, tp, tt, ty, af, hs)
        self._state = s
        self._publish()
        p = shaft_power(w1, w2, w3, w4, af.b)
        self.F, self.tau_phi, self.tau_theta, self.tau_psi, self.power = F, tp, tt, ty, p
        self.energy += p * h
        return True
