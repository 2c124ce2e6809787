"""FMU ``Trajectory``: the reference xi_d(t) with derivatives 1-4 and psi_d with derivatives 1-2."""

import math

from pythonfmu.default_experiment import DefaultExperiment
from quadfmu import QuadSlave as Fmi2Slave  # the FMU binary looks for "class X(Fmi2Slave):"
from quadmodel.problems import problem
from quadmodel.trajectory import (
    REFERENCE_NAMES,
    REFERENCE_UNITS,
    FigureEight,
    Helix,
    Hover,
    PaperTrajectory,
    Waypoints,
    heading_along_path,
)

KINDS = ("paper", "hover", "helix", "figure8", "waypoints")
HEADINGS = ("fixed", "path")
_DEFAULT_WAYPOINTS = "; ".join(",".join(f"{v:g}" for v in p) for p in Waypoints().points)
_PARAMETERS = {
    "radius": (2.0, "m", "circle radius R (paper, helix), lobe size (figure8)"),
    "period": (20.0, "s", "time per lap T (paper, helix, figure8)"),
    "center_x": (-2.0, "m", "circle centre, earth x; hover and figure8 are centred on (center_x + radius, center_y)"),
    "center_y": (0.0, "m", "circle centre, earth y"),
    "climb_height": (1.0, "m", "final altitude H of the cubic climb (paper, hover, figure8)"),
    "climb_time": (30.0, "s", "duration T_c of the cubic climb"),
    "climb_rate": (0.05, "m/s", "constant climb rate of the helix"),
    "segment_time": (8.0, "s", "duration of each waypoint segment"),
    "yaw": (0.0, "rad", "psi_d when heading is 'fixed'"),
}
_ORDER_WORDS = ("", " (1st derivative)", " (2nd derivative)", " (3rd derivative)", " (4th derivative)")


class Trajectory(Fmi2Slave):
    """Reference trajectories; the default is the paper's (Section 4): a 2 m circle in 20 s, climb to 1 m.

    Outputs at a communication point t are the reference at t (a source: no inputs). Families
    (``kind``): paper, hover, helix, figure8, waypoints (rest-to-rest minimum-snap segments); every
    one has analytic derivatives to order 4 and starts at (center_x + radius, center_y, 0), the
    paper's start point. ``heading = "path"`` points psi_d along the horizontal velocity.
    """

    author = "quadcopter-cosim"
    description = "Reference trajectory (the paper's Section 4 and more) with analytic derivatives to order 4"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=60.0, step_size=0.01)
    time_dependent = True

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare("kind", "paper", "parameter", description=f"trajectory family: {', '.join(KINDS)}", allowed=KINDS)
        for name, (start, unit, text) in _PARAMETERS.items():
            self.declare(name, start, "parameter", unit=unit, description=text)
        self.declare(
            "waypoints",
            _DEFAULT_WAYPOINTS,
            "parameter",
            description="waypoints 'x,y,z; x,y,z; ...' [m] for kind 'waypoints' (first = start)",
        )
        self.declare(
            "heading",
            "fixed",
            "parameter",
            description="psi_d: 'fixed' (the yaw parameter) or 'path' (along the horizontal velocity)",
            allowed=HEADINGS,
        )
        for name, unit in zip(REFERENCE_NAMES, REFERENCE_UNITS):
            base, order = (name[:-1], int(name[-1])) if name[-1].isdigit() else (name, 0)
            axis = base[:-2]
            what = "desired yaw angle" if axis == "psi" else f"desired position, earth {axis} (z up)"
            self.declare(name, 0.0, "output", unit=unit, description=what + _ORDER_WORDS[order])
        self._trajectory = PaperTrajectory()
        self._psi = None

    def prepare(self):
        problems = []
        if self.kind not in KINDS:
            problems.append(problem("kind", self.kind, f"one of {', '.join(KINDS)}"))
        if self.heading not in HEADINGS:
            problems.append(problem("heading", self.heading, f"one of {', '.join(HEADINGS)}"))
        for name in _PARAMETERS:
            if not math.isfinite(getattr(self, name)):
                problems.append(problem(name, getattr(self, name), "finite"))
        if problems:
            return problems
        x0 = self.center_x + self.radius
        if self.kind == "paper":
            tr = PaperTrajectory(
                self.radius, self.period, self.center_x, self.center_y, self.climb_height, self.climb_time
            )
        elif self.kind == "hover":
            tr = Hover(x0, self.center_y, self.climb_height, self.climb_time)
        elif self.kind == "helix":
            tr = Helix(self.radius, self.period, self.center_x, self.center_y, self.climb_rate)
        elif self.kind == "figure8":
            tr = FigureEight(self.radius, self.period, x0, self.center_y, self.climb_height, self.climb_time)
        else:
            try:
                tr = Waypoints(Waypoints.parse(self.waypoints), self.segment_time)
            except ValueError as e:
                return [
                    problem("waypoints", self.waypoints, "'x,y,z; x,y,z; ...' with at least two points", wrong=str(e))
                ]
        self._trajectory = tr
        self._psi = None
        return tr.problems()

    def evaluate(self):
        ref = self._trajectory.evaluate(self.time)
        if self.heading == "path":
            ref = heading_along_path(ref, self._psi)
            self._psi = ref[15]
        else:
            ref = ref[:15] + (self.yaw, 0.0, 0.0)
        d = self.__dict__
        for name, value in zip(REFERENCE_NAMES, ref):
            d[name] = value
