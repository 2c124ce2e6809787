"""Rotations and the airframe's geometry for the 3D messages (quaternions as ``(x, y, z, w)``).

The body-to-earth rotation is ``R = Rx(phi) @ Ry(theta) @ Rz(psi)``, the paper's matrix (2) as
printed (docs/paper.md, 3.1); ``world`` is the earth frame (z up), ``base_link`` the body frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Quaternion = tuple[float, float, float, float]
Point = tuple[float, float, float]

_IDENTITY_Q: Quaternion = (0.0, 0.0, 0.0, 1.0)
_S = math.sqrt(0.5)
#: Rotation turning an arrow's +x direction into +z (rotation of -90 degrees about y).
_X_TO_Z: Quaternion = (0.0, -_S, 0.0, _S)
#: Rotation turning +x into -z (rotation of +90 degrees about y).
_X_TO_MINUS_Z: Quaternion = (0.0, _S, 0.0, _S)
#: Rotation turning +x into +y (rotation of +90 degrees about z).
_X_TO_Y: Quaternion = (0.0, 0.0, _S, _S)


def quaternion_multiply(a: Sequence[float], b: Sequence[float]) -> Quaternion:
    """Hamilton product ``a * b`` of quaternions given as ``(x, y, z, w)``.

    The rotation of the product is ``R(a) @ R(b)``.
    """
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def quaternion_conjugate(q: Sequence[float]) -> Quaternion:
    """Conjugate (inverse, for a unit quaternion) of ``q = (x, y, z, w)``."""
    x, y, z, w = q
    return (-x, -y, -z, w)


def quaternion_from_euler(phi: float, theta: float, psi: float) -> Quaternion:
    """Unit quaternion of the body-to-earth rotation ``R = Rx(phi) @ Ry(theta) @ Rz(psi)``.

    This is the rotation matrix printed in the paper, in exactly this order (not the aerospace
    z-y-x convention): ``q = qx(phi) * qy(theta) * qz(psi)`` with Hamilton products, where
    ``qx(a) = (sin(a/2), 0, 0, cos(a/2))`` and likewise for y and z. A vector ``v_b`` in body
    coordinates has earth coordinates ``R @ v_b``.

    Parameters
    ----------
    phi, theta, psi : float
        Roll, pitch and yaw angles in radians.

    Returns
    -------
    tuple of float
        ``(x, y, z, w)``, as used by ``foxglove.Quaternion``.
    """
    sx, cx = math.sin(0.5 * phi), math.cos(0.5 * phi)
    sy, cy = math.sin(0.5 * theta), math.cos(0.5 * theta)
    sz, cz = math.sin(0.5 * psi), math.cos(0.5 * psi)
    # (qx * qy) * qz expanded.
    return (
        sx * cy * cz + cx * sy * sz,
        cx * sy * cz - sx * cy * sz,
        cx * cy * sz + sx * sy * cz,
        cx * cy * cz - sx * sy * sz,
    )


def rotor_positions(arm_length: float) -> tuple[Point, Point, Point, Point]:
    """Rotor hub positions in the body frame (x forward, y left, z up), rotors 1 to 4.

    Chosen so that a thrust ``f_i`` along +z at rotor ``i`` gives the paper's mixer torques
    ``tau_phi = l (f2 - f1)`` and ``tau_theta = l (f4 - f3)`` (torque ``r x f``, so about +x it is
    ``y f`` and about +y it is ``-x f``):

    - rotor 1 at ``(0, -l, 0)``
    - rotor 2 at ``(0, +l, 0)``
    - rotor 3 at ``(+l, 0, 0)``
    - rotor 4 at ``(-l, 0, 0)``

    Parameters
    ----------
    arm_length : float
        Distance ``l`` from the centre of mass to each rotor, in metres.
    """
    arm = float(arm_length)
    return ((0.0, -arm, 0.0), (0.0, arm, 0.0), (arm, 0.0, 0.0), (-arm, 0.0, 0.0))
