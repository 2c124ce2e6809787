"""FMU ``QuadcopterPlant``: the paper's model (5)-(6) driven by rotor speeds, integrated with RK4."""

import math
from math import sqrt

from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status
from quadfmu import QuadSlave as Fmi2Slave  # the FMU binary looks for "class X(Fmi2Slave):"
from quadmodel.dynamics import STATE_NAMES, STATE_UNITS, mix, mix_health, rk4_step, rk4_step_extended
from quadmodel.environment import SensorNoise, Wind, induced_power
from quadmodel.params import (
    AIRFRAME_NAMES,
    DEFAULT_PRESET,
    DESCRIPTIONS,
    PRESETS,
    UNITS,
    AirframeError,
    get_preset,
    preset_overrides,
)
from quadmodel.problems import problem

_STATE_TEXT = {
    "x": "position, earth x",
    "y": "position, earth y",
    "z": "position, earth z (up)",
    "vx": "velocity, earth x",
    "vy": "velocity, earth y",
    "vz": "velocity, earth z",
    "phi": "roll angle (2)",
    "theta": "pitch angle (2)",
    "psi": "yaw angle (2)",
    "phi_dot": "roll rate d(phi)/dt",
    "theta_dot": "pitch rate d(theta)/dt",
    "psi_dot": "yaw rate d(psi)/dt",
}
_INITIAL = {
    "x0": 0.0,
    "y0": 0.0,
    "z0": 0.0,
    "vx0": 0.0,
    "vy0": 0.0,
    "vz0": 0.0,
    "phi0": 0.0,
    "theta0": 0.0,
    "psi0": math.pi / 4,
    "phi_dot0": 0.0,
    "theta_dot0": 0.0,
    "psi_dot0": 0.0,
}
_APPLIED = (
    ("F", "N", "total thrust applied over the last step (10)-(11)"),
    ("tau_phi", "N.m", "roll torque applied over the last step"),
    ("tau_theta", "N.m", "pitch torque applied over the last step"),
    ("tau_psi", "N.m", "yaw torque applied over the last step"),
    ("power", "W", "rotor shaft power over the last step, sum b w_i^3"),
)
AIRFRAME_OUTPUTS = (
    "m",
    "g",
    "Jxx",
    "Jyy",
    "Jzz",
    "l",
    "k",
    "b",
    "w_max",
    "rotor_radius",
    "usable_energy",
    "efficiency",
)
BODY_MODELS = ("paper", "rigid")
#: Options beyond the paper: name -> (start, unit, description); all off by default.
FIDELITY = {
    "motor_tau": (0.0, "s", "first-order motor time constant (0: rotor speeds follow the commands at once)"),
    "rotor_limits": (False, "", "saturate rotor speed commands to [w_min, w_max of the preset]"),
    "w_min": (0.0, "rad/s", "minimum rotor speed when rotor_limits is on"),
    "drag": (0.0, "N.s/m", "linear aerodynamic drag coefficient on the airspeed"),
    "wind_speed": (0.0, "m/s", "constant horizontal wind speed"),
    "wind_direction": (0.0, "rad", "direction the wind blows towards, from the earth x axis"),
    "gust_intensity": (0.0, "m/s", "standard deviation of the turbulent gusts per earth axis (Dryden-like)"),
    "gust_length": (8.0, "m", "turbulence scale length L of the gusts (correlation time L / V)"),
    "noise_position": (0.0, "m", "standard deviation of the position measurement noise"),
    "noise_velocity": (0.0, "m/s", "standard deviation of the velocity measurement noise"),
    "noise_angle": (0.0, "rad", "standard deviation of the Euler-angle measurement noise"),
    "noise_rate": (0.0, "rad/s", "standard deviation of the Euler-rate measurement noise"),
    "seed": (0, "", "seed of the random generator for gusts and noise (runs are reproducible)"),
}
#: Faults (issue "Scenario events"): tunable, so that a scenario event can set them during a run;
#: name -> (start, unit, description); the starts change nothing.
FAULTS = {
    **{
        f"rotor_health_{i}": (
            1.0,
            "",
            f"fraction of rotor {i}'s thrust and drag torque it still produces, 0 to 1 (1: intact)",
        )
        for i in range(1, 5)
    },
    "payload_mass": (
        0.0,
        "kg",
        "mass carried by the body but not by the controllers' model of it (airframe_m stays the "
        "airframe's); a point mass at the centre of gravity (no inertia), >= 0",
    ),
    "sensor_freeze": (False, "", "the measured outputs (x_m ... psi_dot_m) hold their last values"),
}
#: Options of FIDELITY that may change during a run (the others shape the model at initialization).
TUNABLE_FIDELITY = ("wind_speed", "wind_direction")
MAX_SATURATION_MESSAGES = 20
_MEASURED_NAMES = tuple(f"{n}_m" for n in STATE_NAMES)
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
        self.declare(
            "preset",
            DEFAULT_PRESET,
            "parameter",
            description="airframe: " + ", ".join(PRESETS) + " (quadmodel.params cites each source)",
            allowed=tuple(PRESETS),
        )
        for name in AIRFRAME_NAMES:
            self.declare(
                name,
                0.0,
                "parameter",
                unit=UNITS[name],
                description=f"{DESCRIPTIONS[name]}; 0 takes the preset's value, otherwise > 0",
                min=0.0,
            )
        self.declare("g", 9.81, "parameter", unit="m/s2", description="gravitational acceleration, > 0", min=0.0)
        for name, value in _INITIAL.items():
            state = name[:-1]
            unit = STATE_UNITS[STATE_NAMES.index(state)]
            self.declare(name, value, "parameter", unit=unit, description=f"initial {_STATE_TEXT[state]}")
        self.declare("substeps", 1, "parameter", description="RK4 sub-steps per communication step, >= 1", min=1)
        self.declare(
            "body",
            "paper",
            "parameter",
            description="attitude dynamics: 'paper' (6) as printed, or 'rigid' (Euler's equations "
            "with the gyroscopic term and Euler rates consistent with (2))",
            allowed=BODY_MODELS,
        )
        for name, (start, unit, text) in FIDELITY.items():
            bounds = {} if isinstance(start, bool) or name == "wind_direction" else {"min": type(start)(0)}
            variability = "tunable" if name in TUNABLE_FIDELITY else None
            self.declare(name, start, "parameter", unit=unit, description=text, variability=variability, **bounds)
        for name, (start, unit, text) in FAULTS.items():
            bounds = (
                {}
                if isinstance(start, bool)
                else {"min": 0.0, "max": 1.0}
                if name.startswith("rotor_health")
                else {"min": 0.0}
            )
            self.declare(name, start, "parameter", unit=unit, description=text, variability="tunable", **bounds)
        for i in range(1, 5):
            self.declare(
                f"w{i}",
                HOVER_F450,
                "input",
                unit="rad/s",
                description=f"rotor {i} speed, held over the step (start: hover of the f450 preset)",
            )
        for name, unit in zip(STATE_NAMES, STATE_UNITS):
            self.declare(name, 0.0, "output", unit=unit, description=_STATE_TEXT[name], depends_on=[])
        for name, unit, text in _APPLIED:
            self.declare(name, 0.0, "output", unit=unit, description=text, depends_on=[])
        self.declare("energy", 0.0, "output", unit="J", description="rotor shaft energy since the start", depends_on=[])
        for i in range(1, 5):
            self.declare(f"f{i}", 0.0, "output", unit="N", description=f"rotor {i} thrust k w{i}^2", depends_on=[])
        for i in range(1, 5):
            self.declare(f"P{i}", 0.0, "output", unit="W", description=f"rotor {i} shaft power b w{i}^3", depends_on=[])
        for i in range(1, 5):
            self.declare(
                f"w{i}_act",
                0.0,
                "output",
                unit="rad/s",
                description=f"rotor {i} actual speed (after limits and motor lag)",
                depends_on=[],
            )
        self.declare(
            "induced_power",
            0.0,
            "output",
            unit="W",
            description="ideal induced power of the four rotors (momentum theory)",
            depends_on=[],
        )
        self.declare(
            "energy_induced", 0.0, "output", unit="J", description="ideal induced energy since the start", depends_on=[]
        )
        self.declare(
            "saturation_count",
            0.0,
            "output",
            variability="discrete",
            description="rotor speed commands clamped by the rotor limits so far",
            depends_on=[],
        )
        for axis in "xyz":
            self.declare(
                f"wind_{axis}", 0.0, "output", unit="m/s", description=f"wind velocity, earth {axis}", depends_on=[]
            )
        for name, unit in zip(STATE_NAMES, STATE_UNITS):
            self.declare(
                f"{name}_m",
                0.0,
                "output",
                unit=unit,
                description=f"measured {_STATE_TEXT[name]} (with sensor noise; what controllers see)",
                depends_on=[],
            )
        units = {**UNITS, "usable_energy": "J"}
        texts = {**DESCRIPTIONS, "usable_energy": "usable battery energy (capacity x voltage x usable fraction)"}
        for name in AIRFRAME_OUTPUTS:
            self.declare(
                f"airframe_{name}",
                0.0,
                "output",
                variability="discrete",
                unit=units[name],
                description=f"{texts[name]} in use",
                depends_on=[],
            )
        self._state = [0.0] * 12
        self._airframe = get_preset(DEFAULT_PRESET)
        self._noise = SensorNoise(0.0, 0.0, 0.0, 0.0, None)
        self._wind = None
        self._ideal = True
        self._induced_factor = 0.0
        self._health = None  # None: all rotors intact
        self._body = self._airframe  # the airframe with the payload, what the dynamics fly
        self._tuned = None  # the tunable values the plant was set up for (_tune)

    def prepare(self):
        problems = []
        if self.preset not in PRESETS:
            return [problem("preset", self.preset, f"one of {', '.join(sorted(PRESETS))}")]
        base = get_preset(self.preset)
        for name in AIRFRAME_NAMES + ("g",):
            v = getattr(self, name)
            if not math.isfinite(v) or v < 0.0 or (name == "g" and v == 0.0):
                rule = "finite and > 0" + ("" if name == "g" else " (or 0 for the preset's value)")
                problems.append(problem(name, v, rule, unit=UNITS[name]))
        for name in _INITIAL:
            if not math.isfinite(getattr(self, name)):
                problems.append(problem(name, getattr(self, name), "finite"))
        if self.substeps < 1:
            problems.append(problem("substeps", self.substeps, "an integer >= 1"))
        if self.body not in BODY_MODELS:
            problems.append(problem("body", self.body, f"one of {', '.join(BODY_MODELS)}"))
        for name, (start, unit, _) in FIDELITY.items():
            v = getattr(self, name)
            if isinstance(start, bool) or name == "seed":
                continue
            rule = {"gust_length": "finite and > 0", "wind_direction": "finite"}.get(name, "finite and >= 0")
            lo_ok = v > 0.0 if name == "gust_length" else v >= 0.0 or name == "wind_direction"
            if not (math.isfinite(v) and lo_ok):
                problems.append(problem(name, v, rule, unit=unit))
        if self.seed < 0:
            problems.append(problem("seed", self.seed, ">= 0"))
        problems += self._fault_problems()
        if problems:
            return problems
        try:
            self._airframe = base.with_overrides(**preset_overrides({n: getattr(self, n) for n in AIRFRAME_NAMES}))
        except AirframeError as e:
            return e.problems
        self._induced_factor = induced_power(1.0, self._airframe.rotor_radius)
        if self.rotor_limits and not self.w_min < self._airframe.w_max:
            return [problem("w_min", self.w_min, f"below w_max = {self._airframe.w_max!r} rad/s", unit="rad/s")]
        noisy = any(v > 0.0 for v in (self.noise_position, self.noise_velocity, self.noise_angle, self.noise_rate))
        wind_rng = noise_rng = None
        if self.gust_intensity > 0.0 or noisy:  # numpy only when randomness is asked for
            import numpy as np

            wind_rng, noise_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(self.seed).spawn(2))
        self._wind_rng = wind_rng
        self._wind = None
        self._noise = SensorNoise(
            self.noise_position, self.noise_velocity, self.noise_angle, self.noise_rate, noise_rng
        )
        self._tuned = None
        self._tune()
        self._saturation_messages = 0
        self.saturation_count = 0.0
        for name in AIRFRAME_OUTPUTS:
            setattr(self, f"airframe_{name}", getattr(self._airframe, name))
        self._state = [getattr(self, f"{n}0") for n in STATE_NAMES]
        if self.motor_tau > 0.0:  # rotors start at the commanded (start) speeds
            self._state += [self.w1, self.w2, self.w3, self.w4]
        self.energy = self.energy_induced = 0.0
        self._publish()
        self._publish_rotors(self._state[12:16] if self.motor_tau > 0.0 else [self.w1, self.w2, self.w3, self.w4])
        return []

    def _fault_problems(self) -> list[str]:
        problems = []
        for i in range(1, 5):
            v = getattr(self, f"rotor_health_{i}")
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                problems.append(problem(f"rotor_health_{i}", v, "in [0, 1]"))
        if not (math.isfinite(self.payload_mass) and self.payload_mass >= 0.0):
            problems.append(problem("payload_mass", self.payload_mass, "finite and >= 0", unit="kg"))
        return problems

    def _tune(self):
        """Apply the tunable parameters (faults, wind) if they changed since the last step."""
        key = (
            self.rotor_health_1,
            self.rotor_health_2,
            self.rotor_health_3,
            self.rotor_health_4,
            self.payload_mass,
            self.wind_speed,
            self.wind_direction,
        )
        if key == self._tuned:
            return
        problems = self._fault_problems()
        for name in TUNABLE_FIDELITY:
            v = getattr(self, name)
            if not math.isfinite(v) or (name == "wind_speed" and v < 0.0):
                rule = "finite" + (" and >= 0" if name == "wind_speed" else "")
                problems.append(problem(name, v, rule, unit=FIDELITY[name][1]))
        if problems:
            self.fail(problems)
        first = self._tuned is None
        self._tuned = key
        health = key[:4]
        self._health = None if health == (1.0, 1.0, 1.0, 1.0) else health
        af = self._airframe
        self._body = af.with_overrides(m=af.m + self.payload_mass) if self.payload_mass > 0.0 else af
        if self.wind_speed > 0.0 or self.gust_intensity > 0.0:
            if self._wind is None or first:
                self._wind = Wind(
                    self.wind_speed, self.wind_direction, self.gust_intensity, self.gust_length, self._wind_rng
                )
            else:  # the gusts go on; the mean wind follows the new speed and direction
                self._wind.mean = (
                    self.wind_speed * math.cos(self.wind_direction),
                    self.wind_speed * math.sin(self.wind_direction),
                    0.0,
                )
        else:
            self._wind = None
        self._ideal = (
            self.body == "paper"
            and self.motor_tau == 0.0
            and self.drag == 0.0
            and self._wind is None
            and self._health is None
            and self._body is af
        )

    def _publish(self):
        d = self.__dict__
        state = self._state
        d.update(zip(STATE_NAMES, state))
        if self.sensor_freeze:
            return  # the measured outputs hold
        d.update(zip(_MEASURED_NAMES, self._noise.measure(state[:12]) if self._noise.active else state))

    def _limit(self, w, t):
        lo, hi = self.w_min, self._airframe.w_max
        out = [min(max(v, lo), hi) for v in w]
        clamped = sum(1 for a, b in zip(w, out) if a != b)
        if clamped:
            if self._saturation_messages < MAX_SATURATION_MESSAGES:
                self._saturation_messages += 1
                more = "" if self._saturation_messages < MAX_SATURATION_MESSAGES else " (further saturation not logged)"
                cmd = ", ".join(f"{v:.1f}" for v in w)
                self.log(
                    f"rotor limits: commands [{cmd}] rad/s clamped to [{lo:g}, {hi:.1f}] at t = {t:.4f} s{more}",
                    Fmi2Status.warning,
                )
            self.saturation_count += clamped
        return out

    def _publish_rotors(self, w_act):
        """Rotor outputs for actual speeds w_act; returns the total shaft power [W]."""
        af = self._airframe
        k, b, l = af.k, af.b, af.l
        w1, w2, w3, w4 = w_act
        s1, s2, s3, s4 = w1 * w1, w2 * w2, w3 * w3, w4 * w4
        health = self._health
        if health is not None:  # a damaged rotor gives that fraction of its thrust and drag torque
            s1, s2, s3, s4 = s1 * health[0], s2 * health[1], s3 * health[2], s4 * health[3]
        f1, f2, f3, f4 = k * s1, k * s2, k * s3, k * s4
        P1, P2, P3, P4 = b * s1 * abs(w1), b * s2 * abs(w2), b * s3 * abs(w3), b * s4 * abs(w4)
        d = self.__dict__
        if health is None:
            d["F"], d["tau_phi"], d["tau_theta"], d["tau_psi"] = mix(w1, w2, w3, w4, l, k, b)
        else:
            d["F"], d["tau_phi"], d["tau_theta"], d["tau_psi"] = mix_health(w1, w2, w3, w4, l, k, b, health)
        d["f1"], d["f2"], d["f3"], d["f4"] = f1, f2, f3, f4
        d["P1"], d["P2"], d["P3"], d["P4"] = P1, P2, P3, P4
        d["w1_act"], d["w2_act"], d["w3_act"], d["w4_act"] = w1, w2, w3, w4
        d["power"] = p = P1 + P2 + P3 + P4
        c = self._induced_factor  # P_induced = f^(3/2) / sqrt(2 rho_air pi r^2)
        d["induced_power"] = c * (f1 * sqrt(f1) + f2 * sqrt(f2) + f3 * sqrt(f3) + f4 * sqrt(f4))
        return p

    def step(self, t, h):
        self._tune()
        af = self._body
        w = [self.w1, self.w2, self.w3, self.w4]
        if self.rotor_limits:
            w = self._limit(w, t)
        n = self.substeps
        hs = h / n
        s = self._state
        if self._ideal:
            # the rotor outputs of this step are the wrench the step applies: compute them once
            self.energy += self._publish_rotors(w) * h
            F, tp, tt, ty = self.F, self.tau_phi, self.tau_theta, self.tau_psi
            for _ in range(n):
                s = rk4_step(s, F, tp, tt, ty, af, hs)
            self._state = s
            self._publish()
        else:
            wind = self._wind.step(h) if self._wind is not None else (0.0, 0.0, 0.0)
            self.wind_x, self.wind_y, self.wind_z = wind
            lag = self.motor_tau > 0.0
            p0 = self.power
            options = dict(
                rigid=self.body == "rigid", drag=self.drag, wind=wind, motor_tau=self.motor_tau, health=self._health
            )
            for _ in range(n):
                s = rk4_step_extended(s, w, af, hs, **options)
            self._state = s
            self._publish()
            p = self._publish_rotors(s[12:16] if lag else w)
            self.energy += 0.5 * (p0 + p) * h if lag else p * h  # trapezoid while the speeds move
        self.energy_induced += self.induced_power * h
        return True
