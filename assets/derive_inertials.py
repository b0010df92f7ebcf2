"""Derive the Racer-5 link inertials written in ``racer5.xml``.

The Comau/LMS CAD inertials (``CAD_LINKS``) describe the cast links only: they sum to
20.37 kg, while the datasheet gives 32 kg for the robot. The missing 11.63 kg are the
motors and gearboxes. We add them as solid spheres (``DRIVES``, radius 4 cm) at chosen
places near the joints they drive, then merge each link's CAD solid and its drives into
one rigid body with the parallel-axis theorem. Positions, masses and radii of the drives
are *chosen* (no public source measures them); the CAD numbers are *sourced*.

Run ``python assets/derive_inertials.py`` to print the ``<inertial>`` elements. The test
suite checks that ``racer5.xml`` holds exactly these numbers.
"""

from __future__ import annotations

import numpy as np

# link: (mass kg, CoM xyz m, (Ixx, Iyy, Izz, Ixy, Ixz, Iyz) kg m^2 about the CoM)
# Source: Comau/LMS CAD URDF (identical in Comau's official ROS2 CAD URDF).
CAD_LINKS: dict[str, tuple[float, tuple[float, float, float], tuple[float, ...]]] = {
    "base_link": (
        6.215,
        (-0.017279, 0.00078009, 0.14492),
        (0.05293, 0.060873, 0.042672, 1.9878e-05, -0.0043586, 5.4713e-06),
    ),
    "link_1": (
        5.468142,
        (0.037525, -0.004733, 0.119959),
        (0.055948, 0.033210, 0.044297, 9.666e-05, -0.0041756, 1.377e-05),
    ),
    "link_2": (
        3.497039,
        (-0.019082, -0.007750, 0.199983),
        (0.067799, 0.067601, 0.016428, 0.00038094, -0.00085578, 0.0016683),
    ),
    "link_3": (
        2.683317,
        (-0.017470, -0.001089, -0.008465),
        (0.0068507, 0.0078532, 0.0055839, 0.00011264, 0.0018695, -0.00011171),
    ),
    "link_4": (
        1.629844,
        (-0.002278, -0.001234, 0.062423),
        (0.0063679, 0.0070040, 0.0028376, -2.818e-06, -7.629e-05, -3.849e-05),
    ),
    "link_5": (
        0.805335,
        (8.42e-06, 0.000438, 0.036420),
        (0.00045088, 0.00048213, 0.00053178, -1.63e-07, 5.48e-08, 2.29e-06),
    ),
    "link_6": (
        0.073,
        (5.64e-05, -4.3e-07, 0.003656),
        (6.94e-06, 6.89e-06, 9.67e-06, -4.0e-10, -3.16e-08, 3.0e-10),
    ),
}

DRIVE_RADIUS = 0.04  # m, chosen: a solid sphere roughly the size of a servo motor

# link: [(mass kg, position in the link frame m, what it stands for)]. Chosen.
DRIVES: dict[str, list[tuple[float, tuple[float, float, float], str]]] = {
    "base_link": [(2.63, (0.0, 0.0, 0.10), "J1 motor and gearbox")],
    "link_1": [(3.00, (0.05, -0.09, 0.1755), "J2 motor and gearbox, on the J2 axis")],
    "link_2": [(1.00, (0.0, 0.0, 0.37), "J3 gearbox, on the J3 axis")],
    "link_3": [
        (2.00, (0.0, 0.08, 0.0), "J3 motor, beside the elbow"),
        (2.00, (-0.05, 0.0, 0.06), "J4, J5, J6 motors, at the rear of the forearm"),
    ],
    "link_4": [(0.80, (0.0, 0.0, 0.20), "wrist transmission in the forearm tube")],
    "link_5": [(0.20, (0.0, 0.0, 0.04), "J6 gearbox in the wrist")],
}

DATASHEET_MASS = 32.0  # kg, Comau datasheet


def _tensor(i: tuple[float, ...]) -> np.ndarray:
    ixx, iyy, izz, ixy, ixz, iyz = i
    return np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])


def _shift(mass: float, offset: np.ndarray) -> np.ndarray:
    """Parallel-axis term: inertia of a point mass at ``offset`` about the origin."""
    return mass * (offset @ offset * np.eye(3) - np.outer(offset, offset))


def merged_inertial(link: str) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, CoM and inertia about the CoM of a link's CAD solid plus its drives."""
    m0, c0, i0 = CAD_LINKS[link]
    parts = [(m0, np.array(c0), _tensor(i0))]
    sphere = 0.4 * DRIVE_RADIUS**2
    for m, p, _ in DRIVES.get(link, []):
        parts.append((m, np.array(p), m * sphere * np.eye(3)))
    mass = float(sum(m for m, _, _ in parts))
    com = np.sum([m * c for m, c, _ in parts], axis=0) / mass
    inertia = np.sum([i + _shift(m, c - com) for m, c, i in parts], axis=0)
    return mass, com, inertia


def inertial_xml(link: str) -> str:
    mass, com, inertia = merged_inertial(link)
    full = (inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2])
    pos = " ".join(f"{x:.6g}" for x in com)
    fi = " ".join(f"{x:.6g}" for x in full)
    return f'<inertial mass="{mass:.6g}" pos="{pos}" fullinertia="{fi}"/>'


if __name__ == "__main__":
    total = 0.0
    for name in CAD_LINKS:
        total += merged_inertial(name)[0]
        print(f"{name:10s} {inertial_xml(name)}")
    print(f"total mass {total:.3f} kg (datasheet {DATASHEET_MASS} kg)")
