"""Where the log's 3D scene comes from: the instances of a run that are the vehicle, its
reference and its desired attitude, found by the names of their variables (so that any system
with those outputs gets a scene, not only the paper's).
"""

from __future__ import annotations

from quadmodel.params import ROTORS

VEHICLE_POSE = ("x", "y", "z", "phi", "theta", "psi")
REFERENCE_POSITION = ("x_d", "y_d", "z_d")
DESIRED_ATTITUDE = ("phi_d", "theta_d", "psi_d")


def scene_sources(ex) -> dict | None:
    """Which instances the scene is drawn from, by their outputs: the vehicle (x, y, z, phi,
    theta, psi), the reference position (x_d, y_d, z_d) and desired attitude (phi_d, theta_d,
    psi_d), and in the vehicle the rotor speeds (its inputs w1..w4), thrusts f1..f4 and arm
    geometry; None when no instance is a vehicle."""
    vehicle = next((s for s in ex.slots if all(n in s.output_names for n in VEHICLE_POSE)), None)
    if vehicle is None:
        return None
    pose = [vehicle.output_names.index(n) for n in VEHICLE_POSE]
    ref = next((s for s in ex.slots if all(n in s.output_names for n in REFERENCE_POSITION)), None)
    att = next((s for s in ex.slots if all(n in s.output_names for n in DESIRED_ATTITUDE)), None)
    thrusts = (
        [vehicle.output_names.index(f"f{i}") for i in range(1, 5)]
        if all(f"f{i}" in vehicle.output_names for i in range(1, 5))
        else None
    )
    rotors = [vehicle.input_names.index(n) for n in ROTORS] if all(n in vehicle.input_names for n in ROTORS) else None
    k = vehicle.output_names.index("airframe_k") if "airframe_k" in vehicle.output_names else None
    l = vehicle.output_names.index("airframe_l") if "airframe_l" in vehicle.output_names else None
    return {
        "vehicle": vehicle.index,
        "pose": pose,
        "ref": (ref.index, [ref.output_names.index(n) for n in REFERENCE_POSITION]) if ref else None,
        "att": (att.index, [att.output_names.index(n) for n in DESIRED_ATTITUDE]) if att else None,
        "rotors": rotors,
        "thrusts": thrusts,
        "k": k,
        "l": l,
    }
