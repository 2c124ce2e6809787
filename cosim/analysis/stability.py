"""Stability of a design before it flies: the closed loop linearized about hover (``cosim check``).

Two loops are checked, both built from the model package (the same functions the FMUs run):

continuous
    x' = f(x): plant, posture law and attitude law evaluated continuously, as in the paper.
    The Jacobian at hover (central differences) gives the eigenvalues [rad/s]; the loop is
    stable when every real part is negative.
sampled
    The map over one period L (the least common multiple of the step sizes) of the multi-rate
    schedule the master runs in Gauss-Seidel coupling: posture and trajectory sampled at their
    steps, attitude at its step with the posture outputs held (or extrapolated), the plant
    integrated by RK4 with the rotor speeds held. Its Jacobian's spectral radius must be below 1.
    A loop can be stable in continuous time and unstable sampled (slow rates, high gains).

Modes are classed as inner (attitude) or outer (translation) by the nearest design pole;
the ratio of the slowest inner to the slowest outer decay rate says whether the time-scale
separation that Section 3 assumes holds (ratio > 1: the inner loop is faster).
docs/paper.md, section 4 gives the reference table: paper gains with ``reduced`` feedforward have a
real eigenvalue near +0.996 rad/s; with ``state`` feedforward they are stable with a slow inner
mode near -0.28 rad/s.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

import numpy as np
from quadmodel import attitude, dynamics, gains, posture
from quadmodel.params import get_preset, preset_overrides

from cosim.core.system import System
from cosim.core.wiring import coerce
from cosim.util.problems import ProblemsError

#: Instances and FMUs the check understands (the project's quadcopter system).
REQUIRED = {"posture": "PostureController", "attitude": "AttitudeController", "plant": "QuadcopterPlant"}
STATE_GROUPS = {"outer": range(0, 6), "inner": range(6, 12)}


#: Most plant RK4 sub-steps one evaluation of the sampled period map may take; the Jacobian
#: takes 2 n of them (n = 12 or 16 states). The paper's rates need 10.
MAX_PERIOD_SUBSTEPS = 20_000


class NotApplicable(ValueError):
    """The system is not the project's quadcopter loop, so there is nothing to linearize."""


class TooCostly(NotApplicable):
    """The sampled check of this design would take too long (tiny steps, huge ``substeps``)."""


class InvalidDesign(ProblemsError):
    """A design value is out of range (``problems`` lists every one); the run would fail too."""


def check_design(d: Design) -> None:
    """Raise InvalidDesign for values the loop cannot be built from, TooCostly when too slow."""
    problems = []
    if isinstance(d.substeps, bool) or not isinstance(d.substeps, int) or d.substeps < 1:
        problems.append(f"plant.substeps = {d.substeps!r} must be an integer >= 1")
    for name, h in (("outer (posture)", d.outer_step), ("inner (attitude)", d.inner_step), ("plant", d.plant_step)):
        if not (isinstance(h, (int, float)) and math.isfinite(h) and h > 0):
            problems.append(f"the {name} step {h!r} s must be a finite number > 0")
    if problems:
        raise InvalidDesign(problems)
    ns = [round(h * 1e9) for h in (d.outer_step, d.inner_step, d.plant_step)]
    if min(ns) < 1:
        raise InvalidDesign([f"step sizes {ns} ns: every step must be at least 1 ns"])
    L = math.lcm(*ns)
    work = (L // ns[2]) * d.substeps
    if work > MAX_PERIOD_SUBSTEPS:
        raise TooCostly(
            f"the sampled stability check was skipped: one period of the schedule ({L / 1e6:g} ms) takes "
            f"{work} plant sub-steps (substeps = {d.substeps}, plant step {d.plant_step:g} s), "
            f"more than the {MAX_PERIOD_SUBSTEPS} it allows"
        )


@dataclass(frozen=True)
class Design:
    """The parameters that decide the closed loop's stability (defaults: the paper's)."""

    mu_x: float = 2.0
    mu_y: float = 2.0
    mu_z: float = 2.0
    feedforward: str = "state"
    thrust_angles: str = "desired"
    rho: float = 0.2
    gain_rule: str = "paper"
    zeta: float = 1.0
    extrapolate: bool = False
    preset: str = "f450"
    overrides: dict = field(default_factory=dict)
    body: str = "paper"
    motor_tau: float = 0.0
    drag: float = 0.0
    g: float = 9.81
    outer_step: float = 0.01
    inner_step: float = 0.002
    plant_step: float = 0.001
    substeps: int = 1

    def airframe(self):
        return get_preset(self.preset).with_overrides(**self.overrides)


def design_from_system(
    system: System, values: dict[str, dict], step_sizes: dict[str, float], libraries: dict | None = None
) -> Design:
    """The effective design of a run: the FMUs' start values, then ``values``.

    ``values`` are every instance's effective values already of their FMI types, the system
    file's and the overrides (:attr:`cosim.scenario.resolve.ResolvedRun.values`), taken as they
    are; ``libraries`` the FMUs by instance, already read (else read here).
    """
    from cosim.core.fmi import FmuLibrary

    names = {c.name: c for c in system.components}
    for inst, model in REQUIRED.items():
        c = names.get(inst)
        if c is None or c.source.stem != model:
            raise NotApplicable(f"the system has no {model} instance called {inst!r}")
    design: dict[str, dict] = {}
    for inst in ("trajectory", "posture", "attitude", "plant"):
        c = names.get(inst)
        if c is None:
            continue
        lib = (libraries or {}).get(inst) or FmuLibrary.load(c.source)  # FmuError for a file that is no FMU
        merged = {}
        for v in lib.variables.values():  # the modelDescription's start values are text
            if v.causality == "parameter" and v.start is not None:
                merged[v.name] = coerce(v.start if v.type != "Boolean" else str(v.start).lower(), v.type)
        merged.update({k: val for k, val in values.get(inst, {}).items() if k in lib.variables})
        h = step_sizes.get(inst, c.step_size) or lib.default_step
        design[inst] = {**merged, "__step": h}
    p, a, q = design["posture"], design["attitude"], design["plant"]
    overrides = preset_overrides(q)
    return Design(
        mu_x=p["mu_x"],
        mu_y=p["mu_y"],
        mu_z=p["mu_z"],
        feedforward=p["feedforward"],
        thrust_angles=p["thrust_angles"],
        rho=a["rho"],
        gain_rule=a["gain_rule"],
        zeta=a["zeta"],
        extrapolate=bool(a["extrapolate"]),
        preset=q["preset"],
        overrides=overrides,
        body=q.get("body", "paper"),
        motor_tau=q.get("motor_tau", 0.0),
        drag=q.get("drag", 0.0),
        g=q.get("g", 9.81),
        outer_step=p["__step"],
        inner_step=a["__step"],
        plant_step=q["__step"],
        substeps=q.get("substeps", 1),
    )


class _Loop:
    """The closed loop of a design about hover at the origin (reference constant, psi_d = 0)."""

    def __init__(self, d: Design):
        self.d = d
        af = d.airframe()
        if d.g != af.g:
            af = replace(af, g=d.g)
        self.af = af
        pg = gains.posture_gains(d.mu_x, d.mu_y, d.mu_z)
        self.pg = pg
        self.gt = (pg.k1_x, pg.k2_x, pg.k1_y, pg.k2_y, pg.k1_z, pg.k2_z)
        self.ag = gains.attitude_gains(pg.t_ss_min, d.rho, d.gain_rule, d.zeta)
        self.ref = (0.0,) * 18
        self.w_hover = af.hover_speed
        self.n = 16 if d.motor_tau > 0 else 12
        self.options = dict(rigid=d.body == "rigid", drag=d.drag, wind=(0.0, 0.0, 0.0), motor_tau=d.motor_tau)

    def equilibrium(self) -> np.ndarray:
        x = np.zeros(self.n)
        if self.n == 16:
            x[12:] = self.w_hover
        return x

    def posture(self, s):
        af = self.af
        return posture.posture_law(
            *s[0:6], s[6], s[7], s[9], s[10], self.ref, self.gt, af.m, af.g, self.d.feedforward, self.d.thrust_angles
        )

    def attitude(self, s, out, dt=0.0):
        af = self.af
        sp = list(out[1:10])
        if self.d.extrapolate and dt > 0:
            for i in range(3):
                sp[i] += (sp[i + 3] + 0.5 * sp[i + 6] * dt) * dt
                sp[i + 3] += sp[i + 6] * dt
        return attitude.attitude_law(
            *s[6:12], *sp, out[0], self.ag.k1, self.ag.k2, af.Jxx, af.Jyy, af.Jzz, af.l, af.k, af.b
        )[:4]

    def rhs(self, s):
        w = self.attitude(s, self.posture(s))
        return np.array(dynamics.extended_derivative(list(s), w, self.af, **self.options))

    def period_map(self, s):
        """State after one period L of the Gauss-Seidel multi-rate schedule."""
        d = self.d
        ns = [round(h * 1e9) for h in (d.outer_step, d.inner_step, d.plant_step)]
        base = math.gcd(*ns)
        L = math.lcm(*ns)
        s = list(s)
        out = w = None
        t_out = 0
        for tick in range(L // base):
            t = tick * base
            if t % ns[0] == 0:
                out = self.posture(s)
                t_out = t
            if t % ns[1] == 0:
                w = self.attitude(s, out, (t - t_out) * 1e-9)
            if t % ns[2] == 0:
                h = ns[2] * 1e-9 / d.substeps
                for _ in range(d.substeps):
                    s = dynamics.rk4_step_extended(s, w, self.af, h, **self.options)
        return np.array(s), L * 1e-9


def _jacobian(f, x0, eps=1e-6):
    n = x0.size
    J = np.empty((n, n))
    for i in range(n):
        dx = np.zeros(n)
        dx[i] = eps
        J[:, i] = (np.asarray(f(x0 + dx)) - np.asarray(f(x0 - dx))) / (2 * eps)
    return J


def _classify(eigvals, inner_poles, outer_poles):
    """Attribute each eigenvalue to the loop whose design pole lies nearest.

    The design poles are the roots of s^2 + k2 s + k1 of the inner gains and of each outer axis:
    with exact cancellation (``state`` feedforward) the closed loop has exactly these; otherwise
    the coupling moves them, and the nearest one names the mode. (Eigenvector-based measures are
    ambiguous here: x, y and yaw share eigenvalues.)
    """
    kinds = []
    for e in eigvals:
        di = min(abs(e - p) for p in inner_poles)
        do = min(abs(e - p) for p in outer_poles)
        kinds.append("inner" if di < do else "outer")
    return kinds


@dataclass
class Stability:
    """Result of :func:`check` (see ``as_dict`` for the JSON of ``cosim check --json``)."""

    design: Design
    eigenvalues: np.ndarray
    kinds: list[str]
    stable: bool
    spectral_radius: float
    sampled_eigenvalues: np.ndarray
    period: float
    sampled_stable: bool
    design_poles: dict

    def slowest(self, kind: str) -> complex | None:
        vals = [e for e, k in zip(self.eigenvalues, self.kinds) if k == kind]
        return max(vals, key=lambda e: e.real) if vals else None

    @property
    def ratio(self) -> float:
        """Decay rate of the slowest inner mode over that of the slowest outer mode."""
        i, o = self.slowest("inner"), self.slowest("outer")
        if i is None or o is None or o.real == 0:
            return math.nan
        return float(i.real / o.real)

    def warnings(self) -> list[str]:
        out = []
        if not self.stable:
            worst = max(self.eigenvalues, key=lambda e: e.real)
            out.append(
                f"the continuous closed loop is UNSTABLE: eigenvalue {_fmt(worst)} rad/s has a positive real part"
            )
        if not self.sampled_stable:
            out.append(
                f"the sampled loop at the chosen rates is UNSTABLE: spectral radius {self.spectral_radius:.6g} "
                f"over {self.period * 1e3:g} ms (> 1)"
            )
        return out

    def notes(self) -> list[str]:
        out = []
        if self.stable and self.ratio < 1:
            out.append(
                f"the slowest inner mode ({_fmt(self.slowest('inner'))} rad/s) is slower than the slowest outer "
                f"mode ({_fmt(self.slowest('outer'))} rad/s): no time-scale separation (ratio {self.ratio:.3g})"
            )
        return out

    def as_dict(self) -> dict:
        pairs = lambda v: [[float(e.real), float(e.imag)] for e in v]  # noqa: E731
        si, so = self.slowest("inner"), self.slowest("outer")
        d = asdict(self.design)
        return {
            "stable": bool(self.stable),
            "eigenvalues": pairs(self.eigenvalues),
            "modes": [
                {"eigenvalue": [float(e.real), float(e.imag)], "kind": k} for e, k in zip(self.eigenvalues, self.kinds)
            ],
            "slowest_inner": [float(si.real), float(si.imag)] if si is not None else None,
            "slowest_outer": [float(so.real), float(so.imag)] if so is not None else None,
            "inner_outer_ratio": self.ratio,
            "sampled_stable": bool(self.sampled_stable),
            "spectral_radius": float(self.spectral_radius),
            "sampled_period_s": self.period,
            "sampled_eigenvalues": pairs(self.sampled_eigenvalues),
            "sampled_equivalent_eigenvalues": pairs(np.log(self.sampled_eigenvalues.astype(complex)) / self.period),
            "design_poles": {k: pairs(v) for k, v in self.design_poles.items()},
            "design": d,
            "warnings": self.warnings(),
            "notes": self.notes(),
        }


def _fmt(e: complex | None) -> str:
    if e is None:
        return "-"
    return f"{e.real:.4g}" if abs(e.imag) < 1e-9 else f"{e.real:.4g}{e.imag:+.4g}j"


def _sorted(v):
    return np.array(sorted(v, key=lambda e: (-e.real, e.imag)))


def check(design: Design) -> Stability:
    """Linearize the continuous and the sampled closed loop of ``design`` about hover.

    Raises InvalidDesign (a value out of range) or TooCostly (the sampled map would take more
    than :data:`MAX_PERIOD_SUBSTEPS` plant sub-steps) before any work is done.
    """
    check_design(design)
    loop = _Loop(design)
    x0 = loop.equilibrium()
    A = _jacobian(loop.rhs, x0)
    ev = _sorted(np.linalg.eigvals(A))
    x1, L = loop.period_map(x0)
    Phi = _jacobian(lambda x: loop.period_map(x)[0], x0)
    sev = _sorted(np.linalg.eigvals(Phi))
    radius = float(np.max(np.abs(sev)))
    poles = {
        "outer_x": np.roots([1, loop.pg.k2_x, loop.pg.k1_x]),
        "outer_y": np.roots([1, loop.pg.k2_y, loop.pg.k1_y]),
        "outer_z": np.roots([1, loop.pg.k2_z, loop.pg.k1_z]),
        "inner": np.roots([1, loop.ag.k2, loop.ag.k1]),
    }
    outer = np.concatenate([poles["outer_x"], poles["outer_y"], poles["outer_z"]])
    if design.motor_tau > 0:  # the rotor modes sit at -1 / motor_tau
        poles["motor"] = np.array([-1.0 / design.motor_tau])
    kinds = _classify(ev, np.concatenate([poles["inner"], poles.get("motor", [])]), outer)
    return Stability(
        design=design,
        eigenvalues=ev,
        kinds=kinds,
        stable=bool(np.all(ev.real < 0)),
        spectral_radius=radius,
        sampled_eigenvalues=sev,
        period=L,
        sampled_stable=radius < 1.0,
        design_poles={k: _sorted(v) for k, v in poles.items()},
    )


def check_scenario(scenario, fmu_dir=None, *, resolved=None) -> Stability:
    """:func:`check` of the design a scenario runs (NotApplicable for other systems).

    ``resolved``: the run's :class:`~cosim.scenario.resolve.ResolvedRun` when the caller resolved
    it already (else resolved here, which checks every value: ValidationError).
    """
    if resolved is None:
        from cosim.scenario.resolve import resolve_run

        resolved = resolve_run(scenario, fmu_dir)
    return check(design_from_system(resolved.system, resolved.values, scenario.step_sizes, resolved.libraries))


def format_report(st: Stability) -> str:
    """The human-readable report of ``cosim check``."""
    d = st.design
    lines = [
        f"design: mu = ({d.mu_x:g}, {d.mu_y:g}, {d.mu_z:g}), feedforward {d.feedforward}, rho = {d.rho:g}, "
        f"gain rule {d.gain_rule}"
        + (f" (zeta = {d.zeta:g})" if d.gain_rule == "zeta" else "")
        + f", preset {d.preset}, body {d.body}"
        + (f", motor lag {d.motor_tau:g} s" if d.motor_tau else ""),
        f"rates: outer {d.outer_step * 1e3:g} ms, inner {d.inner_step * 1e3:g} ms, plant {d.plant_step * 1e3:g} ms",
        "",
        f"continuous closed loop about hover: {'stable' if st.stable else 'UNSTABLE'}",
        "  eigenvalues [rad/s]:",
    ]
    for e, k in zip(st.eigenvalues, st.kinds):
        lines.append(f"    {_fmt(e):>22}  {k}")
    lines += [
        f"  slowest inner mode {_fmt(st.slowest('inner'))} rad/s, slowest outer mode {_fmt(st.slowest('outer'))} rad/s,"
        f" ratio {st.ratio:.3g}",
        f"sampled loop (period {st.period * 1e3:g} ms): {'stable' if st.sampled_stable else 'UNSTABLE'}, "
        f"spectral radius {st.spectral_radius:.6f}",
    ]
    for w in st.warnings():
        lines.append(f"warning: {w}")
    for n in st.notes():
        lines.append(f"note: {n}")
    return "\n".join(lines)
