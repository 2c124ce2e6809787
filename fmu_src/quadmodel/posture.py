"""The outer (posture) loop of Section 3.1: (13), (16), (19), (26), and the attitude feedforward.

The law, in the paper's computational order:

    r_i   = xi_d,i'' - k2_i e_i' - k1_i e_i                          (26), e = xi - xi_d (20)
    phi_d = arctan(-r_y / (r_z + g))                                 (16)
    theta_d = arctan(r_x cos(phi_d) / (r_z + g))                     (19)
    F     = m (r_z + g) / (cos theta cos phi)                        (13)

(13) is evaluated at the desired angles, as Section 3.1 says (``thrust_angles="desired"``), or at
the measured ones (``"measured"``, tilt compensation).

The inner loop (29) also needs eta_d' and eta_d''. Three ways (docs/paper.md, section 4):

``state`` (default)
    Differentiate (16) and (19) along the actual motion: the actual acceleration is (8) with the
    measured angles and the F really applied, its derivative uses the measured angle rates and F'.
    Exact; the inner error then decays on its own.
``reduced``
    Differentiate assuming the outer error obeys e'' = r^ exactly (ignores the attitude error).
``none``
    eta_d' = eta_d'' = 0.

With the paper's inner gains only ``state`` is stable; see :mod:`quadmodel.gains`.

Singularities
-------------
(16) and (19) need r_z + g > 0 (the vehicle cannot pull itself down faster than g): the value is
saturated at ``W_MIN`` and the output ``guard`` says so. (13) needs cos theta cos phi > 0 (tilt
below 90 degrees): the product, at the desired or the measured angles, is saturated at
``COS_MIN`` (a tilt of about 84 degrees), which bounds the thrust command. Both are counted by
the FMU, logged, and reported in the run's summary; neither ever turns into NaN.
"""

from __future__ import annotations

from math import atan2, cos, sin

FEEDFORWARD_MODES = ("state", "reduced", "none")
THRUST_ANGLE_MODES = ("desired", "measured")

#: Smallest admitted r_z + g [m/s^2] (a tenth of g): below it (16) and (19) would flip.
W_MIN = 0.981
#: Smallest admitted cos(theta) cos(phi) in (13) with measured angles (tilt of about 84 degrees).
COS_MIN = 0.1

#: Names of the values returned by :func:`posture_law`, in order.
OUTPUT_NAMES = (
    "F",
    "phi_d",
    "theta_d",
    "psi_d",
    "phi_d1",
    "theta_d1",
    "psi_d1",
    "phi_d2",
    "theta_d2",
    "psi_d2",
    "r_x",
    "r_y",
    "r_z",
    "guard",
)


def _atan_derivatives(N: float, N1: float, N2: float, D: float, D1: float, D2: float) -> tuple[float, float]:
    """First and second time derivative of atan(N / D) from those of N and D."""
    Q = N * N + D * D
    P = N1 * D - N * D1
    Q1 = 2.0 * (N * N1 + D * D1)
    P1 = N2 * D - N * D2
    d1 = P / Q
    d2 = (P1 * Q - P * Q1) / (Q * Q)
    return d1, d2


def posture_law(
    x: float,
    y: float,
    z: float,
    vx: float,
    vy: float,
    vz: float,
    phi: float,
    theta: float,
    phi_dot: float,
    theta_dot: float,
    ref: tuple[float, ...] | list[float],
    gains: tuple[float, float, float, float, float, float],
    m: float,
    g: float,
    feedforward: str = "state",
    thrust_angles: str = "desired",
) -> tuple[float, ...]:
    """Evaluate the posture law and the attitude feedforward.

    Parameters
    ----------
    x, y, z : float
        Measured position [m].
    vx, vy, vz : float
        Measured velocity [m/s].
    phi, theta : float
        Measured roll and pitch [rad] (used by ``state`` feedforward and ``measured`` thrust).
    phi_dot, theta_dot : float
        Measured roll and pitch rates [rad/s] (used by ``state`` feedforward).
    ref : sequence of 18 floats
        Reference: x_d and its derivatives 1-4, the same for y_d and z_d, then psi_d, psi_d', psi_d''.
    gains : (k1_x, k2_x, k1_y, k2_y, k1_z, k2_z)
        Posture gains (25).
    m, g : float
        Mass [kg] and gravity [m/s^2] of the controller's model.
    feedforward : {"state", "reduced", "none"}
        How eta_d' and eta_d'' are obtained (module docstring).
    thrust_angles : {"desired", "measured"}
        Angles at which (13) is evaluated.

    Returns
    -------
    tuple
        Values named by :data:`OUTPUT_NAMES`: F [N]; phi_d, theta_d, psi_d [rad]; their first
        [rad/s] and second [rad/s^2] derivatives; r_x, r_y, r_z [m/s^2]; guard (1.0 when a
        singularity guard saturated a value, else 0.0).
    """
    k1x, k2x, k1y, k2y, k1z, k2z = gains
    (xd, xd1, xd2, xd3, xd4, yd, yd1, yd2, yd3, yd4, zd, zd1, zd2, zd3, zd4, psid, psid1, psid2) = ref

    ex, ey, ez = x - xd, y - yd, z - zd
    evx, evy, evz = vx - xd1, vy - yd1, vz - zd1
    rx = xd2 - k2x * evx - k1x * ex
    ry = yd2 - k2y * evy - k1y * ey
    rz = zd2 - k2z * evz - k1z * ez

    w, guard, phid, thetad, c, F = _thrust(rx, ry, rz, phi, theta, m, g, thrust_angles)
    if feedforward == "none":
        return (F, phid, thetad, psid, 0.0, 0.0, psid1, 0.0, 0.0, psid2, rx, ry, rz, guard)
    measured = (phi, theta, phi_dot, theta_dot)
    law = (rx, ry, rz, w, guard, phid, thetad, c, F)
    phid1, thetad1, phid2, thetad2 = _feedforward(
        law, (evx, evy, evz), measured, ref, gains, m, g, feedforward, thrust_angles
    )
    return (F, phid, thetad, psid, phid1, thetad1, psid1, phid2, thetad2, psid2, rx, ry, rz, guard)


def _thrust(rx: float, ry: float, rz: float, phi: float, theta: float, m: float, g: float, thrust_angles: str):
    """``(w, guard, phi_d, theta_d, c, F)``: the desired angles (16), (19) and the thrust (13) for
    the virtual input r, with ``w = r_z + g`` and ``c`` the cosine product F is computed at."""
    guard = 0.0
    w = rz + g
    if not w >= W_MIN:  # also catches NaN
        w = W_MIN
        guard = 1.0

    phid = atan2(-ry, w)  # (16); w > 0, so atan2 equals arctan
    cphid = cos(phid)
    thetad = atan2(rx * cphid, w)  # (19)
    cthetad = cos(thetad)

    if thrust_angles == "measured":
        c = cos(theta) * cos(phi)
        if c < COS_MIN:
            c = COS_MIN
            guard = 1.0
        F = m * w / c
    else:
        c = cthetad * cphid
        if c < COS_MIN:
            c = COS_MIN
            guard = 1.0
        F = m * w / c  # (13)

    return w, guard, phid, thetad, c, F


def _feedforward(law, velocity_errors, measured, ref, gains, m: float, g: float, feedforward: str, thrust_angles: str):
    """``(phi_d', theta_d', phi_d'', theta_d'')`` of :func:`posture_law` (its ``feedforward``)."""
    rx, ry, rz, w, guard, phid, thetad, c, F = law
    evx, evy, evz = velocity_errors
    phi, theta, phi_dot, theta_dot = measured
    k1x, k2x, k1y, k2y, k1z, k2z = gains
    (_, _, xd2, xd3, xd4, _, _, yd2, yd3, yd4, _, _, zd2, zd3, zd4, _, _, _) = ref
    cphid, sphid = cos(phid), sin(phid)
    cthetad, sthetad = cos(thetad), sin(thetad)
    # Actual acceleration: (8) for the applied F and the measured angles, or r for "reduced".
    if feedforward == "state":
        sth, cth, sph, cph = sin(theta), cos(theta), sin(phi), cos(phi)
        a_m = F / m
        ax, ay, az = a_m * sth, -a_m * cth * sph, a_m * cth * cph - g
    else:
        ax, ay, az = rx, ry, rz
    # r' from differentiating (26): r' = xi_d''' - k2 (xi'' - xi_d'') - k1 e'
    rx1 = xd3 - k2x * (ax - xd2) - k1x * evx
    ry1 = yd3 - k2y * (ay - yd2) - k1y * evy
    rz1 = zd3 - k2z * (az - zd2) - k1z * evz
    w1 = rz1 if guard == 0.0 else 0.0

    # phi_d' from (16): N = -r_y, D = r_z + g
    Q = ry * ry + w * w
    phid1 = (-ry1 * w + ry * w1) / Q
    # theta_d' from (19): N = r_x cos(phi_d), D = r_z + g
    Nt = rx * cphid
    Nt1 = rx1 * cphid - rx * sphid * phid1
    Qt = Nt * Nt + w * w
    thetad1 = (Nt1 * w - Nt * w1) / Qt

    # Actual jerk
    if feedforward == "state":
        # F' from F = m w / c, with c the cosine product the applied F was computed at
        if thrust_angles == "measured":
            c1 = -sin(theta) * theta_dot * cos(phi) - cos(theta) * sin(phi) * phi_dot
        else:
            c1 = -sthetad * thetad1 * cphid - cthetad * sphid * phid1
        F1 = m * w1 / c - F * c1 / c
        a1 = F1 / m
        jx = a1 * sth + a_m * cth * theta_dot
        jy = -a1 * cth * sph + a_m * (sth * sph * theta_dot - cth * cph * phi_dot)
        jz = a1 * cth * cph + a_m * (-sth * cph * theta_dot - cth * sph * phi_dot)
    else:
        jx, jy, jz = rx1, ry1, rz1
    rx2 = xd4 - k2x * (jx - xd3) - k1x * (ax - xd2)
    ry2 = yd4 - k2y * (jy - yd3) - k1y * (ay - yd2)
    rz2 = zd4 - k2z * (jz - zd3) - k1z * (az - zd2)
    w2 = rz2 if guard == 0.0 else 0.0

    _, phid2 = _atan_derivatives(-ry, -ry1, -ry2, w, w1, w2)
    Nt2 = rx2 * cphid - 2.0 * rx1 * sphid * phid1 - rx * (cphid * phid1 * phid1 + sphid * phid2)
    _, thetad2 = _atan_derivatives(Nt, Nt1, Nt2, w, w1, w2)

    return phid1, thetad1, phid2, thetad2
