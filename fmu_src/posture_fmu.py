"""FMU ``PostureController``: the outer loop of Section 3.1 with LQR gains."""

from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status
from quadfmu import QuadSlave as Fmi2Slave  # the FMU binary looks for "class X(Fmi2Slave):"
from quadmodel.gains import AXES, MU_MAX, MU_MIN, posture_gain_problems, posture_gains
from quadmodel.posture import FEEDFORWARD_MODES, THRUST_ANGLE_MODES, W_MIN, posture_law
from quadmodel.problems import problem
from quadmodel.trajectory import REFERENCE_NAMES, REFERENCE_UNITS

#: Posture input names of the trajectory's outputs (yaw renamed: the outputs psi_d... are the commands).
MAX_GUARD_MESSAGES = 20

REFERENCE_INPUTS = tuple(n.replace("psi_d", "psi_ref") for n in REFERENCE_NAMES)

STATE_INPUTS = (
    ("x", "m", "measured position, earth x"),
    ("y", "m", "measured position, earth y"),
    ("z", "m", "measured position, earth z (up)"),
    ("vx", "m/s", "measured velocity, earth x"),
    ("vy", "m/s", "measured velocity, earth y"),
    ("vz", "m/s", "measured velocity, earth z"),
    ("phi", "rad", "measured roll angle"),
    ("theta", "rad", "measured pitch angle"),
    ("phi_dot", "rad/s", "measured roll rate d(phi)/dt"),
    ("theta_dot", "rad/s", "measured pitch rate d(theta)/dt"),
)
COMMANDS = (
    ("F", "N", "total thrust command (13)"),
    ("phi_d", "rad", "desired roll angle (16)"),
    ("theta_d", "rad", "desired pitch angle (19)"),
    ("psi_d", "rad", "desired yaw angle (from the trajectory)"),
    ("phi_d1", "rad/s", "first derivative of phi_d (feedforward)"),
    ("theta_d1", "rad/s", "first derivative of theta_d (feedforward)"),
    ("psi_d1", "rad/s", "first derivative of psi_d"),
    ("phi_d2", "rad/s2", "second derivative of phi_d (feedforward)"),
    ("theta_d2", "rad/s2", "second derivative of theta_d (feedforward)"),
    ("psi_d2", "rad/s2", "second derivative of psi_d"),
    ("r_x", "m/s2", "auxiliary control r_x (26)"),
    ("r_y", "m/s2", "auxiliary control r_y (26)"),
    ("r_z", "m/s2", "auxiliary control r_z (26)"),
    ("guard", "", "1 when a singularity guard saturated r_z + g or cos(theta)cos(phi), else 0"),
)
_COMMAND_NAMES = tuple(n for n, _, _ in COMMANDS)


class PostureController(Fmi2Slave):
    """Exact linearisation of the translational dynamics with LQR gains (Section 3.1).

    The gains come from ``control.lqr`` on (22)-(24) at initialization and are calculated
    parameters. ``t_ss_min`` = min(t_ss_x, t_ss_y, t_ss_z) is an output so that the attitude
    controller's rule (30) follows ``mu_*`` when it is connected to ``attitude.t_ss_outer``.
    Outputs at a communication point are computed from the inputs set at that point.
    """

    author = "quadcopter-cosim"
    description = "Posture (outer-loop) controller of the paper, Section 3.1, with LQR gains"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=60.0, step_size=0.01)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        for a in AXES:
            self.declare(
                f"mu_{a}",
                2.0,
                "parameter",
                description=f"LQR input weight of axis {a} in R (24), {MU_MIN:g} to {MU_MAX:g}",
                min=MU_MIN,
                max=MU_MAX,
            )
        self.declare(
            "feedforward",
            "state",
            "parameter",
            description="how phi_d', phi_d'' ... are computed: " + ", ".join(FEEDFORWARD_MODES),
            allowed=FEEDFORWARD_MODES,
        )
        self.declare(
            "thrust_angles",
            "desired",
            "parameter",
            description="angles at which (13) is evaluated: " + ", ".join(THRUST_ANGLE_MODES),
            allowed=THRUST_ANGLE_MODES,
        )
        params = [f"mu_{a}" for a in AXES]
        for a in AXES:
            self.declare(
                f"k1_{a}",
                0.0,
                "calculatedParameter",
                unit="1/s2",
                description=f"LQR position gain of axis {a} (25)",
                initial_depends_on=[f"mu_{a}"],
            )
            self.declare(
                f"k2_{a}",
                0.0,
                "calculatedParameter",
                unit="1/s",
                description=f"LQR velocity gain of axis {a} (25)",
                initial_depends_on=[f"mu_{a}"],
            )
        for a in AXES:
            self.declare(
                f"t_ss_{a}",
                0.0,
                "calculatedParameter",
                unit="s",
                description=f"settling time of axis {a}, 10 / k2 (27)",
                initial_depends_on=[f"mu_{a}"],
            )
            self.declare(
                f"zeta_{a}",
                0.0,
                "calculatedParameter",
                description=f"damping coefficient of axis {a}, k2 / (2 sqrt(k1)) (28)",
                initial_depends_on=[f"mu_{a}"],
            )
        self._inputs = [n for n, _, _ in STATE_INPUTS] + list(REFERENCE_INPUTS) + ["airframe_m", "airframe_g"]
        for name, unit, text in STATE_INPUTS:
            self.declare(name, 0.0, "input", unit=unit, description=text)
        for name, source, unit in zip(REFERENCE_INPUTS, REFERENCE_NAMES, REFERENCE_UNITS):
            self.declare(name, 0.0, "input", unit=unit, description=f"reference {source} from the trajectory")
        self.declare("airframe_m", 0.468, "input", unit="kg", description="mass the law cancels (from the plant)")
        self.declare("airframe_g", 9.81, "input", unit="m/s2", description="gravity the law cancels (from the plant)")
        for name, unit, text in COMMANDS:
            self.declare(name, 0.0, "output", unit=unit, description=text, depends_on=self._inputs)
        self.declare(
            "t_ss_min",
            0.0,
            "output",
            variability="discrete",
            unit="s",
            description="min(t_ss_x, t_ss_y, t_ss_z), for the attitude rule (30)",
            depends_on=[],
            initial_depends_on=params,
        )
        self.declare(
            "guard_count",
            0.0,
            "output",
            variability="discrete",
            description="evaluations in which a singularity guard acted, so far",
            depends_on=[],
            initial_depends_on=[],
        )
        self.declare(
            "t_sample",
            0.0,
            "output",
            variability="discrete",
            unit="s",
            description="time at which the commands were computed (for setpoint extrapolation)",
            depends_on=[],
            initial_depends_on=[],
        )
        self._gains = (0.0,) * 6
        self._t0 = None  # the time of the first evaluation: the start time (evaluate)

    def check_parameters(self):
        # the checks of prepare without the gains (the host's value check runs this)
        problems = posture_gain_problems(self.mu_x, self.mu_y, self.mu_z)
        if self.feedforward not in FEEDFORWARD_MODES:
            problems.append(problem("feedforward", self.feedforward, f"one of {', '.join(FEEDFORWARD_MODES)}"))
        if self.thrust_angles not in THRUST_ANGLE_MODES:
            problems.append(problem("thrust_angles", self.thrust_angles, f"one of {', '.join(THRUST_ANGLE_MODES)}"))
        return problems

    def prepare(self):
        problems = self.check_parameters()
        if problems:
            return problems
        gains = posture_gains(self.mu_x, self.mu_y, self.mu_z)
        for name, value in gains.as_dict().items():
            setattr(self, name, value)
        self.t_ss_min = gains.t_ss_min
        self._gains = (gains.k1_x, gains.k2_x, gains.k1_y, gains.k2_y, gains.k1_z, gains.k2_z)
        return []

    def evaluate(self):
        d = self.__dict__
        m, g = d["airframe_m"], d["airframe_g"]
        if self._t0 is None:
            self._t0 = self.time
        if m == 0.0 and g == 0.0 and self.time == self._t0:
            # at the start time, a host that sets connected inputs from outputs it has not read
            # yet (fmpy's simulate_ssp hands 0 at its first step): no airframe, no command
            for name, _, _ in COMMANDS:
                d[name] = 0.0
            d["t_sample"] = self.time
            self.log(
                f"t = {self.time:.4f} s: inputs airframe_m and airframe_g are 0 (not exchanged yet): "
                "commands held at 0 for this step; after the start time a 0 is an error",
                Fmi2Status.warning,
            )
            return
        if not (m > 0.0 and g > 0.0):
            self.fail([f"input airframe_m = {m!r} kg and airframe_g = {g!r} m/s2 must be > 0"])
        out = posture_law(
            d["x"],
            d["y"],
            d["z"],
            d["vx"],
            d["vy"],
            d["vz"],
            d["phi"],
            d["theta"],
            d["phi_dot"],
            d["theta_dot"],
            [d[n] for n in REFERENCE_INPUTS],
            self._gains,
            m,
            g,
            d["feedforward"],
            d["thrust_angles"],
        )
        d.update(zip(_COMMAND_NAMES, out))
        d["t_sample"] = self.time
        if out[-1]:
            self.guard_count += 1
            if self.guard_count <= MAX_GUARD_MESSAGES:
                more = " (further guards not logged)" if self.guard_count == MAX_GUARD_MESSAGES else ""
                self.log(
                    f"singularity guard at t = {self.time:.4f} s: r_z + g = {out[12] + g:.4g} m/s2 "
                    f"(>= {W_MIN}), thrust bounded to a tilt of at most 84 degrees{more}",
                    Fmi2Status.warning,
                )
