"""FMU ``Trajectory``: the reference xi_d(t) with derivatives 1-4 and psi_d with derivatives 1-2."""

from pythonfmu.default_experiment import DefaultExperiment

from quadfmu import QuadSlave as Fmi2Slave  # the FMU binary looks for "class X(Fmi2Slave):"
from quadmodel.trajectory import REFERENCE_NAMES, REFERENCE_UNITS, PaperTrajectory

_KINDS = ("paper",)
_GEOMETRY = {
    "radius": ("m", "circle radius R"),
    "period": ("s", "time per lap T"),
    "center_x": ("m", "circle centre, earth x"),
    "center_y": ("m", "circle centre, earth y"),
    "climb_height": ("m", "final altitude H of the cubic climb"),
    "climb_time": ("s", "duration T_c of the cubic climb"),
}
_ORDER_WORDS = ("", " (1st derivative)", " (2nd derivative)", " (3rd derivative)", " (4th derivative)")


class Trajectory(Fmi2Slave):
    """The paper's reference (Section 4): a circle of 2 m radius in 20 s with a cubic climb to 1 m.

    Outputs at a communication point t are the reference at t (a source: no inputs).
    """

    author = "quadcopter-cosim"
    description = "Reference trajectory of the paper's Section 4 with analytic derivatives to order 4"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=60.0, step_size=0.01)
    time_dependent = True

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare("kind", "paper", "parameter", description=f"trajectory family: {', '.join(_KINDS)}")
        defaults = PaperTrajectory()
        for name, (unit, text) in _GEOMETRY.items():
            self.declare(name, float(getattr(defaults, name)), "parameter", unit=unit, description=text)
        for name, unit in zip(REFERENCE_NAMES, REFERENCE_UNITS):
            base, order = (name[:-1], int(name[-1])) if name[-1].isdigit() else (name, 0)
            axis = base[:-2]
            what = "desired yaw angle" if axis == "psi" else f"desired position, earth {axis} (z up)"
            self.declare(name, 0.0, "output", unit=unit, description=what + _ORDER_WORDS[order])
        self._trajectory = defaults

    def prepare(self):
        if self.kind not in _KINDS:
            return [f"kind = {self.kind!r} must be one of {', '.join(_KINDS)}"]
        self._trajectory = PaperTrajectory(**{n: getattr(self, n) for n in _GEOMETRY})
        return self._trajectory.problems()

    def evaluate(self):
        d = self.__dict__
        for name, value in zip(REFERENCE_NAMES, self._trajectory.evaluate(self.time)):
            d[name] = value
