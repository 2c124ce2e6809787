"""The inner (attitude) loop of Section 3.2: (29), (7) and the rotor speeds (32).

    tau~_i = eta_d,i'' - k2 (eta_i' - eta_d,i') - k1 (eta_i - eta_d,i)      (29)
    tau    = J (W_n tau~ + W_n' eta')                                     (7), C = J W_n'
    w_i^2  = (1/k) M^-1 (F, tau)                                          (32)

The yaw error is wrapped to (-pi, pi] so that a heading setpoint along the path does not make the
vehicle turn the long way round; for the paper's scenario (psi(0) = pi/4, psi_d = 0) this changes
nothing. Negative w_i^2 (torque demand beyond what the thrust allows) is saturated at zero and
reported by the ``saturated`` count of :func:`attitude_law`.
"""

from __future__ import annotations

from math import cos, pi, sin, sqrt

from .dynamics import unmix_squared

TWO_PI = 2.0 * pi

#: Names of the values returned by :func:`attitude_law`, in order.
OUTPUT_NAMES = ("w1", "w2", "w3", "w4", "tau_phi", "tau_theta", "tau_psi", "saturated")


def wrap_angle(a: float) -> float:
    """a wrapped to (-pi, pi]."""
    if -pi < a <= pi:
        return a
    a = (a + pi) % TWO_PI - pi
    return pi if a == -pi else a


def attitude_law(
    phi: float,
    theta: float,
    psi: float,
    phi_dot: float,
    theta_dot: float,
    psi_dot: float,
    phi_d: float,
    theta_d: float,
    psi_d: float,
    phi_d1: float,
    theta_d1: float,
    psi_d1: float,
    phi_d2: float,
    theta_d2: float,
    psi_d2: float,
    F: float,
    k1: float,
    k2: float,
    Jxx: float,
    Jyy: float,
    Jzz: float,
    l: float,
    k: float,
    b: float,
) -> tuple[float, ...]:
    """Rotor speed commands from the attitude error.

    Parameters
    ----------
    phi, theta, psi, phi_dot, theta_dot, psi_dot : float
        Measured Euler angles [rad] and their rates [rad/s].
    phi_d ... psi_d2 : float
        Desired angles [rad], first [rad/s] and second [rad/s^2] derivatives.
    F : float
        Thrust command [N] from the posture loop.
    k1, k2 : float
        Inner gains (angle [1/s^2], rate [1/s]).
    Jxx, Jyy, Jzz, l, k, b : float
        The controller's model of the airframe (units as in :mod:`quadmodel.params`).

    Returns
    -------
    tuple
        Values named by :data:`OUTPUT_NAMES`: w1..w4 [rad/s], the torques tau [N m] of (7), and
        the number of rotors whose w^2 was negative and saturated at zero.
    """
    a_phi = phi_d2 - k2 * (phi_dot - phi_d1) - k1 * (phi - phi_d)
    a_theta = theta_d2 - k2 * (theta_dot - theta_d1) - k1 * (theta - theta_d)
    a_psi = psi_d2 - k2 * (psi_dot - psi_d1) - k1 * wrap_angle(psi - psi_d)

    cf, sf = cos(phi), sin(phi)
    ct, st = cos(theta), sin(theta)
    # W_n tau~ + W_n' eta'
    u0 = a_phi - st * a_psi - ct * theta_dot * psi_dot
    u1 = (
        cf * a_theta + ct * sf * a_psi - sf * phi_dot * theta_dot + (-st * sf * theta_dot + ct * cf * phi_dot) * psi_dot
    )
    u2 = (
        -sf * a_theta
        + ct * cf * a_psi
        - cf * phi_dot * theta_dot
        + (-st * cf * theta_dot - ct * sf * phi_dot) * psi_dot
    )
    tau_phi, tau_theta, tau_psi = Jxx * u0, Jyy * u1, Jzz * u2

    s1, s2, s3, s4 = unmix_squared(F, tau_phi, tau_theta, tau_psi, l, k, b)
    saturated = 0
    if s1 < 0.0:
        s1, saturated = 0.0, saturated + 1
    if s2 < 0.0:
        s2, saturated = 0.0, saturated + 1
    if s3 < 0.0:
        s3, saturated = 0.0, saturated + 1
    if s4 < 0.0:
        s4, saturated = 0.0, saturated + 1
    return (sqrt(s1), sqrt(s2), sqrt(s3), sqrt(s4), tau_phi, tau_theta, tau_psi, float(saturated))
