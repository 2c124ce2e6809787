"""FMU ``AttitudeController``: the inner loop of Section 3.2 and the rotor speeds (32)."""

import operator

from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Status
from quadfmu import QuadSlave as Fmi2Slave  # the FMU binary looks for "class X(Fmi2Slave):"
from quadmodel.attitude import attitude_law
from quadmodel.gains import ANGLES, GAIN_RULES, attitude_gain_problems, attitude_gains

MEASURED = (
    ("phi", "rad", "measured roll angle"),
    ("theta", "rad", "measured pitch angle"),
    ("psi", "rad", "measured yaw angle"),
    ("phi_dot", "rad/s", "measured roll rate d(phi)/dt"),
    ("theta_dot", "rad/s", "measured pitch rate d(theta)/dt"),
    ("psi_dot", "rad/s", "measured yaw rate d(psi)/dt"),
)
SETPOINT = (
    ("phi_d", "rad", "desired roll angle"),
    ("theta_d", "rad", "desired pitch angle"),
    ("psi_d", "rad", "desired yaw angle"),
    ("phi_d1", "rad/s", "first derivative of phi_d"),
    ("theta_d1", "rad/s", "first derivative of theta_d"),
    ("psi_d1", "rad/s", "first derivative of psi_d"),
    ("phi_d2", "rad/s2", "second derivative of phi_d"),
    ("theta_d2", "rad/s2", "second derivative of theta_d"),
    ("psi_d2", "rad/s2", "second derivative of psi_d"),
    ("F", "N", "total thrust command from the posture loop"),
)
AIRFRAME = (
    ("airframe_Jxx", 4.856e-3, "kg.m2", "inertia about body x the law uses (from the plant)"),
    ("airframe_Jyy", 4.856e-3, "kg.m2", "inertia about body y the law uses (from the plant)"),
    ("airframe_Jzz", 8.801e-3, "kg.m2", "inertia about body z the law uses (from the plant)"),
    ("airframe_l", 0.225, "m", "arm length the mixer inverse uses (from the plant)"),
    ("airframe_k", 2.98e-6, "N.s2", "thrust coefficient the mixer inverse uses (from the plant)"),
    ("airframe_b", 1.14e-7, "N.m.s2", "drag-torque coefficient the mixer inverse uses (from the plant)"),
)
COMMANDS = (
    ("w1", "rad/s", "rotor 1 speed command (32)"),
    ("w2", "rad/s", "rotor 2 speed command (32)"),
    ("w3", "rad/s", "rotor 3 speed command (32)"),
    ("w4", "rad/s", "rotor 4 speed command (32)"),
    ("tau_phi", "N.m", "roll torque demand (7)"),
    ("tau_theta", "N.m", "pitch torque demand (7)"),
    ("tau_psi", "N.m", "yaw torque demand (7)"),
    ("saturated", "", "number of rotors whose w^2 from (32) was negative and clamped to 0"),
)
MAX_SATURATION_MESSAGES = 20
_SETPOINT_VALUES = operator.itemgetter(*(n for n, _, _ in SETPOINT))
_COMMAND_NAMES = tuple(n for n, _, _ in COMMANDS)
#: The inputs other FMUs provide that must be > 0: all of them 0 means nothing was exchanged yet.
EXCHANGED = tuple(n for n, _, _, _ in AIRFRAME) + ("t_ss_outer",)
#: Paper value of min(t_ss): the start value of the input t_ss_outer.
T_SS_PAPER = 7.227778012138198


class AttitudeController(Fmi2Slave):
    """Feedback linearisation of the attitude (29), (7) and the inverse mixer (32).

    The gains follow rule (30) from the outer settling time, which arrives as the input
    ``t_ss_outer`` (connect it to ``posture.t_ss_min``): so changing ``posture.mu_*`` keeps the two
    loops consistent. Because they depend on an input, the gains are outputs, recomputed whenever
    ``t_ss_outer`` changes. With ``extrapolate`` the setpoint is propagated between outer updates,
    eta_d + eta_d' dt + eta_d'' dt^2 / 2 with dt = time - t_sample (docs/paper.md, section 5).
    """

    author = "quadcopter-cosim"
    description = "Attitude (inner-loop) controller of the paper, Section 3.2, with rotor speed output (32)"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=60.0, step_size=0.002)

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare("rho", 0.2, "parameter", description="time-scale ratio of (30), in (0, 1)", min=0.0, max=1.0)
        self.declare(
            "gain_rule",
            "paper",
            "parameter",
            description="k1 from (31) ('paper') or from a damping ratio ('zeta'): " + ", ".join(GAIN_RULES),
            allowed=GAIN_RULES,
        )
        self.declare(
            "zeta", 1.0, "parameter", description="damping ratio of the inner error for gain_rule 'zeta', > 0", min=0.0
        )
        self.declare(
            "extrapolate",
            False,
            "parameter",
            description="extrapolate the setpoint between outer-loop updates from its derivatives",
        )
        inputs = [n for n, _, _ in MEASURED + SETPOINT] + [n for n, _, _, _ in AIRFRAME] + ["t_ss_outer", "t_sample"]
        for name, unit, text in MEASURED + SETPOINT:
            self.declare(name, 0.0, "input", unit=unit, description=text)
        for name, start, unit, text in AIRFRAME:
            self.declare(name, start, "input", unit=unit, description=text)
        self.declare(
            "t_ss_outer",
            T_SS_PAPER,
            "input",
            variability="discrete",
            unit="s",
            description="min outer settling time for rule (30) (connect to posture.t_ss_min)",
        )
        self.declare(
            "t_sample",
            0.0,
            "input",
            variability="discrete",
            unit="s",
            description="time the setpoint was computed (connect to posture.t_sample)",
        )
        params = ["rho", "gain_rule", "zeta"]
        for name, unit, text in COMMANDS:
            self.declare(name, 0.0, "output", unit=unit, description=text, depends_on=inputs)
        for a in ANGLES:
            for i, unit in ((1, "1/s2"), (2, "1/s")):
                self.declare(
                    f"k{i}_{a}",
                    0.0,
                    "output",
                    variability="discrete",
                    unit=unit,
                    description=f"inner gain k{i} of {a} (30)-(31)",
                    depends_on=["t_ss_outer"],
                    initial_depends_on=["t_ss_outer"] + params,
                )
        self.declare(
            "saturation_count",
            0.0,
            "output",
            variability="discrete",
            description="rotor commands with w^2 < 0 from (32) set to 0, so far",
            depends_on=[],
            initial_depends_on=[],
        )
        self._saturation_messages = 0
        self._gain_key = None
        self._k1 = self._k2 = 0.0
        self._t0 = None  # the time of the first evaluation: the start time (_waiting)

    def prepare(self):
        problems = attitude_gain_problems(self.t_ss_outer, self.rho, self.gain_rule, self.zeta)
        self._gain_key = None
        return problems

    def _update_gains(self):
        key = self.t_ss_outer
        if key != self._gain_key:
            problems = attitude_gain_problems(key, self.rho, self.gain_rule, self.zeta)
            if problems:
                self.fail(problems)
            g = attitude_gains(key, self.rho, self.gain_rule, self.zeta)
            for name, value in g.as_dict().items():
                setattr(self, name, value)
            self._k1, self._k2 = g.k1, g.k2
            self._gain_key = key

    def _waiting(self) -> bool:
        """Whether the inputs from other FMUs (:data:`EXCHANGED`) are all 0 at the start time.

        A host that sets connected inputs from outputs it has not read yet (fmpy's
        ``simulate_ssp`` hands 0 at its first step) gets rotor speeds of 0 for that step, not an
        error; after the start time a 0 is an error again.
        """
        if self._t0 is None:
            self._t0 = self.time
        d = self.__dict__
        if self.time == self._t0 and all(d[n] == 0.0 for n in EXCHANGED):
            self.log(
                f"t = {self.time:.4f} s: inputs {', '.join(EXCHANGED)} are 0 (not exchanged yet): "
                "rotor speeds held at 0 for this step; after the start time a 0 is an error",
                Fmi2Status.warning,
            )
            return True
        return False

    def evaluate(self):
        if self._waiting():
            for name, _, _ in COMMANDS:
                self.__dict__[name] = 0.0
            return
        self._update_gains()
        d = self.__dict__
        sp = list(_SETPOINT_VALUES(d))
        if d["extrapolate"]:
            dt = self.time - d["t_sample"]
            if dt > 0.0:
                for i in range(3):  # angle i, rate i + 3, acceleration i + 6
                    a2 = sp[i + 6]
                    sp[i] += (sp[i + 3] + 0.5 * a2 * dt) * dt
                    sp[i + 3] += a2 * dt
        out = attitude_law(
            d["phi"],
            d["theta"],
            d["psi"],
            d["phi_dot"],
            d["theta_dot"],
            d["psi_dot"],
            *sp,
            self._k1,
            self._k2,
            d["airframe_Jxx"],
            d["airframe_Jyy"],
            d["airframe_Jzz"],
            d["airframe_l"],
            d["airframe_k"],
            d["airframe_b"],
        )
        d.update(zip(_COMMAND_NAMES, out))
        if out[-1]:
            self.saturation_count += out[-1]
            self._saturation_messages += 1
            if self._saturation_messages <= MAX_SATURATION_MESSAGES:
                more = (
                    " (further saturation not logged)" if self._saturation_messages == MAX_SATURATION_MESSAGES else ""
                )
                self.log(
                    f"rotor command saturated at t = {self.time:.4f} s: {int(out[-1])} rotor(s) with w^2 < 0 "
                    f"from (32) set to 0{more}",
                    Fmi2Status.warning,
                )

    @property
    def time_dependent(self):
        return self.extrapolate
