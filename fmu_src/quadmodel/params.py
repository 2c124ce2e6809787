"""Airframe parameter presets.

The paper gives no physical parameters (docs/paper.md, section 6). With an exact model the tracking
errors do not depend on them (the controllers cancel them); rotor speeds, saturation and energy
do. Each preset is a frozen, validated :class:`Airframe`; each value has its unit in
:data:`UNITS`, and each set cites its source.

Sources
-------
f450
    T. Luukkonen, "Modelling and control of quadcopter", Independent research project in applied
    mathematics, Aalto University, 2011 (table 1). States no motor limit: ``w_max`` assumes a
    thrust-to-weight ratio of 2 (w_max = sqrt(2) w_hover = 877.7 rad/s). Propeller radius, battery
    and efficiency are assumptions for this frame class (10-inch propellers, 3S 2200 mAh, 70 %).
    Note: with this ``b`` the shaft power at hover (109 W) is large next to the ideal induced
    power of 10-inch rotors (14 W): a figure of merit of 0.13, where real rotors reach 0.4-0.7;
    so energy figures of this preset are pessimistic.
os4
    S. Bouabdallah, R. Siegwart, "Backstepping and sliding-mode techniques applied to an indoor
    micro quadrotor", ICRA 2005 (their ``b`` is the thrust factor, here ``k``; their ``d`` the drag
    factor, here ``b``). ``w_max`` assumes a thrust-to-weight ratio of 2.
crazyflie
    RotorPy, ``rotorpy/vehicles/crazyflie_params.py`` (mass, inertia, arm length, k_eta, k_m,
    rotor_speed_max = 2500 rad/s, rotor_radius); stock 250 mAh battery.

Battery usable fraction 0.8 and motor/ESC efficiency 0.7 are stated assumptions for all presets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

from .problems import problem

#: Unit of every field of :class:`Airframe`.
UNITS = {
    "m": "kg",
    "Jxx": "kg.m2",
    "Jyy": "kg.m2",
    "Jzz": "kg.m2",
    "l": "m",
    "k": "N.s2",
    "b": "N.m.s2",
    "g": "m/s2",
    "w_max": "rad/s",
    "rotor_radius": "m",
    "battery_capacity": "A.h",
    "battery_voltage": "V",
    "battery_usable": "1",
    "efficiency": "1",
}

#: Plain-language meaning of every numeric field of :class:`Airframe`.
DESCRIPTIONS = {
    "m": "vehicle mass",
    "Jxx": "moment of inertia about the body x axis",
    "Jyy": "moment of inertia about the body y axis",
    "Jzz": "moment of inertia about the body z axis",
    "l": "arm length, centre of mass to rotor axis",
    "k": "rotor thrust coefficient, f_i = k w_i^2 (11)",
    "b": "rotor drag-torque coefficient, tau_psi = b sum(+-w_i^2)",
    "g": "gravitational acceleration",
    "w_max": "maximum rotor speed (used only when rotor limits are enabled)",
    "rotor_radius": "propeller radius, for the ideal induced power (momentum theory)",
    "battery_capacity": "battery capacity",
    "battery_voltage": "battery nominal voltage",
    "battery_usable": "usable fraction of the battery energy, in (0, 1]",
    "efficiency": "motor and ESC efficiency, shaft power / electrical power, in (0, 1]",
}

NUMERIC_FIELDS = tuple(UNITS)


class AirframeError(ValueError):
    """An airframe with out-of-domain values; ``problems`` lists each (:mod:`quadmodel.problems`)."""

    def __init__(self, message: str, problems: list):
        super().__init__(message)
        self.problems = list(problems)


@dataclass(frozen=True)
class Airframe:
    """Physical parameters of one quadcopter.

    Parameters
    ----------
    name : str
        Preset name, or ``"custom"``.
    source : str
        Where the numbers come from.
    m : float
        Mass [kg].
    Jxx, Jyy, Jzz : float
        Principal moments of inertia [kg m^2]; the inertia matrix J is diagonal.
    l : float
        Arm length [m].
    k : float
        Thrust coefficient [N s^2]: f_i = k w_i^2.
    b : float
        Drag-torque coefficient [N m s^2]: tau_psi = b (-w1^2 - w2^2 + w3^2 + w4^2).
    g : float
        Gravitational acceleration [m/s^2].
    w_max : float
        Maximum rotor speed [rad/s].
    rotor_radius : float
        Propeller radius [m], for the ideal induced power P = f^(3/2) / sqrt(2 rho_air pi r^2).
    battery_capacity, battery_voltage : float
        Battery [A h] and [V]: energy = capacity * voltage * 3600 J.
    battery_usable : float
        Usable fraction of that energy, in (0, 1].
    efficiency : float
        Motor and ESC efficiency (shaft power over electrical power), in (0, 1].

    Raises
    ------
    ValueError
        If any value is non-finite or not strictly positive; the message lists every problem.
    """

    name: str
    source: str
    m: float
    Jxx: float
    Jyy: float
    Jzz: float
    l: float
    k: float
    b: float
    g: float = 9.81
    w_max: float = math.inf
    rotor_radius: float = 0.1
    battery_capacity: float = 2.2
    battery_voltage: float = 11.1
    battery_usable: float = 0.8
    efficiency: float = 0.7

    def __post_init__(self) -> None:
        problems = self.problems()
        if problems:
            raise AirframeError(f"invalid airframe {self.name!r}: " + "; ".join(problems), problems)

    def problems(self) -> list[str]:
        """Every out-of-domain value, as messages naming the field, value and allowed range."""
        out = []
        for f in fields(self):
            if f.name not in UNITS:
                continue
            value = getattr(self, f.name)
            if f.name == "w_max" and value == math.inf:
                continue
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0.0:
                out.append(problem(f.name, value, "finite and > 0", unit=UNITS[f.name]))
            elif f.name in ("battery_usable", "efficiency") and value > 1.0:
                out.append(problem(f.name, value, "in (0, 1]"))
        return out

    @property
    def usable_energy(self) -> float:
        """Usable battery energy [J]."""
        return self.battery_capacity * self.battery_voltage * 3600.0 * self.battery_usable

    @property
    def hover_speed(self) -> float:
        """Rotor speed at hover [rad/s]: sqrt(m g / (4 k))."""
        return math.sqrt(self.m * self.g / (4.0 * self.k))

    def with_overrides(self, **values: float) -> Airframe:
        """A copy with some fields replaced (name becomes ``"<name>+custom"``)."""
        if not values:
            return self
        return replace(self, name=f"{self.name}+custom", **values)


def _limit(m: float, k: float, g: float = 9.81, thrust_to_weight: float = 2.0) -> float:
    return math.sqrt(thrust_to_weight * m * g / (4.0 * k))


PRESETS: dict[str, Airframe] = {
    "f450": Airframe(
        name="f450",
        source='T. Luukkonen, "Modelling and control of quadcopter", Aalto University, 2011',
        m=0.468,
        Jxx=4.856e-3,
        Jyy=4.856e-3,
        Jzz=8.801e-3,
        l=0.225,
        k=2.98e-6,
        b=1.14e-7,
        w_max=_limit(0.468, 2.98e-6),
        rotor_radius=0.127,  # 10-inch propellers (assumed; the source gives none)
        battery_capacity=2.2,  # 3S 2200 mAh LiPo, typical for the F450 frame (assumed)
        battery_voltage=11.1,
        battery_usable=0.8,
        efficiency=0.7,
    ),
    "os4": Airframe(
        name="os4",
        source="S. Bouabdallah, R. Siegwart, ICRA 2005 (their b is thrust, d is drag)",
        m=0.65,
        Jxx=7.5e-3,
        Jyy=7.5e-3,
        Jzz=1.3e-2,
        l=0.23,
        k=3.13e-5,
        b=7.5e-7,
        w_max=_limit(0.65, 3.13e-5),
        rotor_radius=0.15,  # OS4 propeller radius (Bouabdallah's thesis, EPFL 2007)
        battery_capacity=2.3,  # 3S LiPo (assumed)
        battery_voltage=11.1,
        battery_usable=0.8,
        efficiency=0.7,
    ),
    "crazyflie": Airframe(
        name="crazyflie",
        source="RotorPy, vehicles/crazyflie_params.py",
        m=0.030,
        Jxx=1.43e-5,
        Jyy=1.43e-5,
        Jzz=2.89e-5,
        l=0.043,
        k=2.3e-8,
        b=7.8e-10,
        w_max=2500.0,
        rotor_radius=0.023,  # RotorPy crazyflie_params rotor_radius
        battery_capacity=0.25,  # stock 1S 250 mAh LiPo of the Crazyflie 2.x
        battery_voltage=3.7,
        battery_usable=0.8,
        efficiency=0.7,
    ),
}

DEFAULT_PRESET = "f450"


#: The plant's rotor speed inputs [rad/s], rotors 1 to 4 (the attitude controller's outputs (32)).
ROTORS = ("w1", "w2", "w3", "w4")

#: The airframe values a plant parameter may set instead of its preset's.
AIRFRAME_NAMES = (
    "m",
    "Jxx",
    "Jyy",
    "Jzz",
    "l",
    "k",
    "b",
    "w_max",
    "rotor_radius",
    "battery_capacity",
    "battery_voltage",
    "battery_usable",
    "efficiency",
)


def preset_overrides(values) -> dict[str, float]:
    """The values of ``values`` (a mapping by :data:`AIRFRAME_NAMES`) that replace the preset's.

    The plant's rule: 0 (or a missing name) takes the preset's value, a positive value replaces it;
    ``get_preset(p).with_overrides(**preset_overrides(values))`` is the airframe flown. Checking
    that each value is finite and not negative is the caller's (it names the FMU parameter).
    """
    return {k: float(values[k]) for k in AIRFRAME_NAMES if values.get(k, 0.0) > 0.0}


def get_preset(name: str) -> Airframe:
    """The preset called ``name``.

    Raises
    ------
    ValueError
        If there is no such preset; the message lists the valid names.
    """
    try:
        return PRESETS[name]
    except KeyError:
        valid = ", ".join(sorted(PRESETS))
        raise ValueError(f"preset = {name!r} is not a known airframe; choose one of {valid}") from None
