"""The paper's quadcopter model: rotation (2), Euler-rate matrix (4), plant (5)-(6), mixer (10)-(11).

Frames and conventions
----------------------
Position xi = (x, y, z) [m] in the earth frame, z up; Euler angles eta = (phi, theta, psi) [rad].
The rotation matrix is (2) *as printed*, which is Rx(phi) Ry(theta) Rz(psi) although the text says
Rz Ry Rx (docs/paper.md, 3.1): only the printed matrix makes psi vanish from (8).

The attitude model (6), J W_n eta'' = tau - J dW_n/dt eta', is implemented as printed (erratum 2):
it is a model in its own right, not an exact rigid body (no gyroscopic term).

The mixer (10) is used with its third row corrected to [0, 0, -l, l] (erratum 3), so that
tau_theta = l (f4 - f3) as the text says; with (11), tau_psi = b (-w1^2 - w2^2 + w3^2 + w4^2).

Everything here is plain float arithmetic: the plant is evaluated four times per RK4 step at
1 kHz, where numpy on 3-vectors would cost more than it saves.
"""

from __future__ import annotations

from math import cos, sin, sqrt

from .params import Airframe

# State layout of the plant: position, velocity, Euler angles, Euler-angle rates.
STATE_NAMES = ("x", "y", "z", "vx", "vy", "vz", "phi", "theta", "psi", "phi_dot", "theta_dot", "psi_dot")
STATE_UNITS = ("m", "m", "m", "m/s", "m/s", "m/s", "rad", "rad", "rad", "rad/s", "rad/s", "rad/s")


def rotation(phi: float, theta: float, psi: float) -> tuple[tuple[float, ...], ...]:
    """Body-to-earth rotation matrix R_b^e exactly as printed in (2) (row-major 3x3)."""
    cf, sf = cos(phi), sin(phi)
    ct, st = cos(theta), sin(theta)
    cp, sp = cos(psi), sin(psi)
    return (
        (cp * ct, -ct * sp, st),
        (cf * sp + cp * sf * st, cf * cp - sf * sp * st, -ct * sf),
        (sf * sp - cf * cp * st, cp * sf + cf * sp * st, cf * ct),
    )


def euler_rate_matrix(phi: float, theta: float) -> tuple[tuple[float, ...], ...]:
    """W_n of (4): Omega = W_n eta' (row-major 3x3)."""
    cf, sf = cos(phi), sin(phi)
    ct, st = cos(theta), sin(theta)
    return ((1.0, 0.0, -st), (0.0, cf, ct * sf), (0.0, -sf, ct * cf))


def euler_rate_matrix_dot(phi: float, theta: float, phi_dot: float, theta_dot: float) -> tuple[tuple[float, ...], ...]:
    """Time derivative of W_n along (phi', theta') (row-major 3x3)."""
    cf, sf = cos(phi), sin(phi)
    ct, st = cos(theta), sin(theta)
    return (
        (0.0, 0.0, -ct * theta_dot),
        (0.0, -sf * phi_dot, -st * sf * theta_dot + ct * cf * phi_dot),
        (0.0, -cf * phi_dot, -st * cf * theta_dot - ct * sf * phi_dot),
    )


def translational_acceleration(F: float, phi: float, theta: float, m: float, g: float) -> tuple[float, float, float]:
    """xi'' from (5), which with (2) is (8): (F/m) (s_theta, -c_theta s_phi, c_theta c_phi) - g e_z.

    psi does not enter: that is the point of the printed rotation order.
    """
    a = F / m
    ct = cos(theta)
    return a * sin(theta), -a * ct * sin(phi), a * ct * cos(phi) - g


def angular_acceleration(
    tau_phi: float,
    tau_theta: float,
    tau_psi: float,
    phi: float,
    theta: float,
    phi_dot: float,
    theta_dot: float,
    psi_dot: float,
    Jxx: float,
    Jyy: float,
    Jzz: float,
) -> tuple[float, float, float]:
    """eta'' from (6): J W_n eta'' = tau - J dW_n/dt eta', i.e. eta'' = W_n^-1 (J^-1 tau - W_n' eta').

    Singular at theta = +-pi/2 (W_n has determinant cos theta).
    """
    cf, sf = cos(phi), sin(phi)
    ct, st = cos(theta), sin(theta)
    # u = J^-1 tau - W_n' eta'
    u0 = tau_phi / Jxx + ct * theta_dot * psi_dot
    u1 = tau_theta / Jyy + sf * phi_dot * theta_dot - (-st * sf * theta_dot + ct * cf * phi_dot) * psi_dot
    u2 = tau_psi / Jzz + cf * phi_dot * theta_dot - (-st * cf * theta_dot - ct * sf * phi_dot) * psi_dot
    # W_n^-1 = (1 / c_theta) [[c_theta, s_phi s_theta, c_phi s_theta], [0, c_phi c_theta, -s_phi c_theta], [0, s_phi, c_phi]]
    inv_ct = 1.0 / ct
    return (
        u0 + (sf * st * u1 + cf * st * u2) * inv_ct,
        cf * u1 - sf * u2,
        (sf * u1 + cf * u2) * inv_ct,
    )


def mixer_matrix(l: float, k: float, b: float) -> tuple[tuple[float, ...], ...]:
    """The mixer (10) with the corrected third row, mapping (f1..f4) to (F, tau_phi, tau_theta, tau_psi)."""
    r = b / k
    return ((1.0, 1.0, 1.0, 1.0), (-l, l, 0.0, 0.0), (0.0, 0.0, -l, l), (-r, -r, r, r))


def mix(w1: float, w2: float, w3: float, w4: float, l: float, k: float, b: float) -> tuple[float, float, float, float]:
    """(F [N], tau_phi, tau_theta, tau_psi [N m]) from rotor speeds [rad/s] by (10)-(11)."""
    s1, s2, s3, s4 = w1 * w1, w2 * w2, w3 * w3, w4 * w4
    return (
        k * (s1 + s2 + s3 + s4),
        l * k * (s2 - s1),
        l * k * (s4 - s3),
        b * (-s1 - s2 + s3 + s4),
    )


def mix_health(
    w1: float, w2: float, w3: float, w4: float, l: float, k: float, b: float, health: tuple[float, float, float, float]
) -> tuple[float, float, float, float]:
    """:func:`mix` for damaged rotors: rotor i gives ``health[i]`` of its thrust k w^2 and its
    drag torque b w^2 (0: none, 1: intact), so every term of (10)-(11) scales with it."""
    h1, h2, h3, h4 = health
    s1, s2, s3, s4 = h1 * w1 * w1, h2 * w2 * w2, h3 * w3 * w3, h4 * w4 * w4
    return (
        k * (s1 + s2 + s3 + s4),
        l * k * (s2 - s1),
        l * k * (s4 - s3),
        b * (-s1 - s2 + s3 + s4),
    )


def unmix_squared(
    F: float, tau_phi: float, tau_theta: float, tau_psi: float, l: float, k: float, b: float
) -> tuple[float, float, float, float]:
    """Squared rotor speeds [rad^2/s^2] from (32): w^2 = (1/k) M^-1 (F, tau).

    The result can be negative when the demanded torques exceed what the thrust allows; the
    caller decides how to saturate.
    """
    yaw = tau_psi * k / b
    s12 = 0.5 * (F - yaw)  # f1 + f2
    s34 = 0.5 * (F + yaw)  # f3 + f4
    dphi = tau_phi / l  # f2 - f1
    dtheta = tau_theta / l  # f4 - f3
    inv = 0.5 / k
    return (s12 - dphi) * inv, (s12 + dphi) * inv, (s34 - dtheta) * inv, (s34 + dtheta) * inv


def plant_derivative(
    s: list[float] | tuple[float, ...],
    F: float,
    tau_phi: float,
    tau_theta: float,
    tau_psi: float,
    af: Airframe,
) -> tuple[float, ...]:
    """Time derivative of the 12-element plant state (STATE_NAMES) under (5)-(6)."""
    phi, theta = s[6], s[7]
    ax, ay, az = translational_acceleration(F, phi, theta, af.m, af.g)
    pdd, tdd, ydd = angular_acceleration(
        tau_phi, tau_theta, tau_psi, phi, theta, s[9], s[10], s[11], af.Jxx, af.Jyy, af.Jzz
    )
    return (s[3], s[4], s[5], ax, ay, az, s[9], s[10], s[11], pdd, tdd, ydd)


def rk4_step(
    s: list[float],
    F: float,
    tau_phi: float,
    tau_theta: float,
    tau_psi: float,
    af: Airframe,
    h: float,
) -> list[float]:
    """One classical Runge-Kutta step of length h [s] with the inputs held constant.

    The same operations in the same order as :func:`rk4_step_reference` (bit for bit: tested),
    written out for the 12-element state: the stages are not lists, the accelerations of (5)
    and (6) are computed in place, and the stages' positions and yaw angle, which no
    derivative reads, are not formed. This is the plant's inner loop.
    """
    if len(s) != 12:
        return rk4_step_reference(s, F, tau_phi, tau_theta, tau_psi, af, h)
    s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, s10, s11 = s
    acc = _accelerations
    q = (F, tau_phi, tau_theta, tau_psi, af.m, af.g, af.Jxx, af.Jyy, af.Jzz)
    h2 = 0.5 * h
    a1 = acc(s6, s7, s9, s10, s11, *q)
    v3, v4, v5 = s3 + h2 * a1[0], s4 + h2 * a1[1], s5 + h2 * a1[2]
    e6, e7 = s6 + h2 * s9, s7 + h2 * s10
    r9, r10, r11 = s9 + h2 * a1[3], s10 + h2 * a1[4], s11 + h2 * a1[5]
    a2 = acc(e6, e7, r9, r10, r11, *q)
    w3, w4, w5 = s3 + h2 * a2[0], s4 + h2 * a2[1], s5 + h2 * a2[2]
    f6, f7 = s6 + h2 * r9, s7 + h2 * r10
    p9, p10, p11 = s9 + h2 * a2[3], s10 + h2 * a2[4], s11 + h2 * a2[5]
    a3 = acc(f6, f7, p9, p10, p11, *q)
    u3, u4, u5 = s3 + h * a3[0], s4 + h * a3[1], s5 + h * a3[2]
    g6, g7 = s6 + h * p9, s7 + h * p10
    z9, z10, z11 = s9 + h * a3[3], s10 + h * a3[4], s11 + h * a3[5]
    a4 = acc(g6, g7, z9, z10, z11, *q)
    h6 = h / 6.0
    return [
        s0 + h6 * (s3 + 2.0 * (v3 + w3) + u3),
        s1 + h6 * (s4 + 2.0 * (v4 + w4) + u4),
        s2 + h6 * (s5 + 2.0 * (v5 + w5) + u5),
        s3 + h6 * (a1[0] + 2.0 * (a2[0] + a3[0]) + a4[0]),
        s4 + h6 * (a1[1] + 2.0 * (a2[1] + a3[1]) + a4[1]),
        s5 + h6 * (a1[2] + 2.0 * (a2[2] + a3[2]) + a4[2]),
        s6 + h6 * (s9 + 2.0 * (r9 + p9) + z9),
        s7 + h6 * (s10 + 2.0 * (r10 + p10) + z10),
        s8 + h6 * (s11 + 2.0 * (r11 + p11) + z11),
        s9 + h6 * (a1[3] + 2.0 * (a2[3] + a3[3]) + a4[3]),
        s10 + h6 * (a1[4] + 2.0 * (a2[4] + a3[4]) + a4[4]),
        s11 + h6 * (a1[5] + 2.0 * (a2[5] + a3[5]) + a4[5]),
    ]


def _accelerations(phi, theta, phi_dot, theta_dot, psi_dot, F, tau_phi, tau_theta, tau_psi, m, g, Jxx, Jyy, Jzz):
    """(x'', y'', z'', phi'', theta'', psi''): :func:`translational_acceleration` and
    :func:`angular_acceleration` in one call, with their operations unchanged."""
    cf, sf = cos(phi), sin(phi)
    ct, st = cos(theta), sin(theta)
    a = F / m
    u0 = tau_phi / Jxx + ct * theta_dot * psi_dot
    u1 = tau_theta / Jyy + sf * phi_dot * theta_dot - (-st * sf * theta_dot + ct * cf * phi_dot) * psi_dot
    u2 = tau_psi / Jzz + cf * phi_dot * theta_dot - (-st * cf * theta_dot - ct * sf * phi_dot) * psi_dot
    inv_ct = 1.0 / ct
    return (
        a * st,
        -a * ct * sf,
        a * ct * cf - g,
        u0 + (sf * st * u1 + cf * st * u2) * inv_ct,
        cf * u1 - sf * u2,
        (sf * u1 + cf * u2) * inv_ct,
    )


def rk4_step_reference(
    s: list[float],
    F: float,
    tau_phi: float,
    tau_theta: float,
    tau_psi: float,
    af: Airframe,
    h: float,
) -> list[float]:
    """One classical Runge-Kutta step of length h [s] with the inputs held constant, over any
    state whose first 12 elements are STATE_NAMES (the plain form of :func:`rk4_step`)."""
    f = plant_derivative
    k1 = f(s, F, tau_phi, tau_theta, tau_psi, af)
    h2 = 0.5 * h
    k2 = f([a + h2 * b for a, b in zip(s, k1)], F, tau_phi, tau_theta, tau_psi, af)
    k3 = f([a + h2 * b for a, b in zip(s, k2)], F, tau_phi, tau_theta, tau_psi, af)
    k4 = f([a + h * b for a, b in zip(s, k3)], F, tau_phi, tau_theta, tau_psi, af)
    h6 = h / 6.0
    return [a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]


def shaft_power(w1: float, w2: float, w3: float, w4: float, b: float) -> float:
    """Total rotor shaft power [W]: sum of drag torque times speed, b w_i^3 (docs/paper.md, section 7)."""
    return b * (abs(w1) ** 3 + abs(w2) ** 3 + abs(w3) ** 3 + abs(w4) ** 3)


def hover_rotor_speed(af: Airframe) -> float:
    """Rotor speed [rad/s] that holds the vehicle at rest: sqrt(m g / (4 k))."""
    return sqrt(af.m * af.g / (4.0 * af.k))


# -- beyond the paper: a consistent rigid body, drag, motor lag ---------------------------------


def body_rate_matrix(phi: float, theta: float, psi: float) -> tuple[tuple[float, ...], ...]:
    """W with Omega = W eta' for the printed rotation R = Rx(phi) Ry(theta) Rz(psi) (body rates Omega).

    From R^T R' = [Omega]x: Omega = Rz^T Ry^T e1 phi' + Rz^T e2 theta' + e3 psi'. This is the
    Euler-rate kinematics consistent with (2); the paper's W_n (4) belongs to the Z-Y-X order
    instead (docs/paper.md, 3.2).
    """
    ct, st = cos(theta), sin(theta)
    cp, sp = cos(psi), sin(psi)
    return ((cp * ct, sp, 0.0), (-sp * ct, cp, 0.0), (st, 0.0, 1.0))


def rigid_angular_acceleration(
    tau_phi: float,
    tau_theta: float,
    tau_psi: float,
    phi: float,
    theta: float,
    psi: float,
    phi_dot: float,
    theta_dot: float,
    psi_dot: float,
    Jxx: float,
    Jyy: float,
    Jzz: float,
) -> tuple[float, float, float]:
    """eta'' of a rigid body: J Omega' = tau - Omega x (J Omega), Omega = W eta' (body_rate_matrix)."""
    ct, st = cos(theta), sin(theta)
    cp, sp = cos(psi), sin(psi)
    # body rates
    p = cp * ct * phi_dot + sp * theta_dot
    q = -sp * ct * phi_dot + cp * theta_dot
    r = st * phi_dot + psi_dot
    # Euler's equations with the gyroscopic term
    pd = (tau_phi - (Jzz - Jyy) * q * r) / Jxx
    qd = (tau_theta - (Jxx - Jzz) * r * p) / Jyy
    rd = (tau_psi - (Jyy - Jxx) * p * q) / Jzz
    # subtract W' eta'
    pd -= (-sp * psi_dot * ct - cp * st * theta_dot) * phi_dot + cp * psi_dot * theta_dot
    qd -= (-cp * psi_dot * ct + sp * st * theta_dot) * phi_dot - sp * psi_dot * theta_dot
    rd -= ct * theta_dot * phi_dot
    # eta'' = W^-1 (Omega' - W' eta')
    phi_dd = (cp * pd - sp * qd) / ct
    theta_dd = sp * pd + cp * qd
    psi_dd = rd - st * phi_dd
    return phi_dd, theta_dd, psi_dd


def extended_derivative(
    s,
    w_cmd,
    af: Airframe,
    *,
    rigid: bool,
    drag: float,
    wind: tuple[float, float, float],
    motor_tau: float,
    health: tuple[float, float, float, float] | None = None,
) -> list[float]:
    """Derivative of the plant state with the options beyond the paper.

    ``s`` holds the 12 states of STATE_NAMES, then, when ``motor_tau`` > 0, the four actual rotor
    speeds (first-order lag w' = (w_cmd - w) / motor_tau); otherwise ``w_cmd`` drives the rotors
    directly. ``drag`` [N s/m] acts on the airspeed v - wind. ``health``: the fraction of thrust
    and drag torque each rotor still produces (:func:`mix_health`; None: all intact). A payload
    is an airframe ``af`` with the payload's mass added to ``m``.
    """
    if motor_tau > 0.0:
        w1, w2, w3, w4 = s[12], s[13], s[14], s[15]
    else:
        w1, w2, w3, w4 = w_cmd
    if health is None:
        F, tp, tt, ty = mix(w1, w2, w3, w4, af.l, af.k, af.b)
    else:
        F, tp, tt, ty = mix_health(w1, w2, w3, w4, af.l, af.k, af.b, health)
    phi, theta, psi = s[6], s[7], s[8]
    ax, ay, az = translational_acceleration(F, phi, theta, af.m, af.g)
    if drag > 0.0:
        c = drag / af.m
        ax -= c * (s[3] - wind[0])
        ay -= c * (s[4] - wind[1])
        az -= c * (s[5] - wind[2])
    if rigid:
        pdd, tdd, ydd = rigid_angular_acceleration(
            tp, tt, ty, phi, theta, psi, s[9], s[10], s[11], af.Jxx, af.Jyy, af.Jzz
        )
    else:
        pdd, tdd, ydd = angular_acceleration(tp, tt, ty, phi, theta, s[9], s[10], s[11], af.Jxx, af.Jyy, af.Jzz)
    out = [s[3], s[4], s[5], ax, ay, az, s[9], s[10], s[11], pdd, tdd, ydd]
    if motor_tau > 0.0:
        inv = 1.0 / motor_tau
        out += [(w_cmd[0] - w1) * inv, (w_cmd[1] - w2) * inv, (w_cmd[2] - w3) * inv, (w_cmd[3] - w4) * inv]
    return out


def rk4_step_extended(s, w_cmd, af: Airframe, h: float, **options) -> list[float]:
    """One RK4 step of :func:`extended_derivative` with ``w_cmd`` and the wind held."""
    f = extended_derivative
    k1 = f(s, w_cmd, af, **options)
    h2 = 0.5 * h
    k2 = f([a + h2 * b for a, b in zip(s, k1)], w_cmd, af, **options)
    k3 = f([a + h2 * b for a, b in zip(s, k2)], w_cmd, af, **options)
    k4 = f([a + h * b for a, b in zip(s, k3)], w_cmd, af, **options)
    h6 = h / 6.0
    return [a + h6 * (b1 + 2.0 * (b2 + b3) + b4) for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]
