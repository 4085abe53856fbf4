"""Anatomical landmarks of the phantom, exact in both modalities (for matching tests and runs).

The points are defined on the phantom's anatomy in world millimetres (which is the CT's
physical frame): the centres of radius and ulna at several levels and the skin surface in four
directions at several levels.  In the cryosection's physical frame they are the same points
mapped by the inverse of ``cryo_to_ct``.  Points are physical ``(x, y, z)`` mm.
"""

from __future__ import annotations

import numpy as np

from workbench.matching import Landmarks, apply_matrix
from workbench.phantom import Anatomy, Phantom

BONE_LEVELS_MM = (8.0, 16.0, 24.0, 32.0)
SKIN_LEVELS_MM = (10.0, 20.0, 30.0)
SKIN_DIRECTIONS = {"lateral": 0.0, "dorsal": 90.0, "medial": 180.0, "palmar": 270.0}


def _skin_point(anatomy: Anatomy, z: float, degrees: float) -> np.ndarray:
    """Where the ray from the limb axis at level ``z`` towards ``degrees`` leaves the skin."""
    from scipy.optimize import brentq

    u = anatomy._u(z)
    centre = np.array([0.6 * np.sin(2 * u), 0.4 * u])  # the body centre line of Anatomy.body
    heading = np.array([np.cos(np.radians(degrees)), np.sin(np.radians(degrees))])

    def field(distance):
        x, y = centre + distance * heading
        return float(anatomy.body(np.array(x), np.array(y), np.array(z)))

    distance = brentq(field, 0.0, 100.0, xtol=1e-9)
    return np.array([*(centre + distance * heading), z])


def world_landmarks(phantom: Phantom) -> Landmarks:
    """The landmarks in world = CT physical ``(x, y, z)`` mm."""
    anatomy = Anatomy(phantom.seed, phantom.spec)
    labels, points = [], []
    for name in ("radius", "ulna"):
        for z in BONE_LEVELS_MM:
            labels.append(f"{name}_centre_z{z:g}")
            points.append([*anatomy._bone_centre(getattr(anatomy, name), z), z])
    for z in SKIN_LEVELS_MM:
        for side, degrees in SKIN_DIRECTIONS.items():
            labels.append(f"skin_{side}_z{z:g}")
            points.append(_skin_point(anatomy, z, degrees))
    return Landmarks(labels, points, "phantom")


def phantom_landmarks(phantom: Phantom) -> dict[str, Landmarks]:
    """``{"ct": ..., "cryo": ...}``: the same anatomical points in each modality's physical
    ``(x, y, z)`` mm frame; matching cryo (moving) onto CT (fixed) recovers ``cryo_to_ct``."""
    world = world_landmarks(phantom)
    cryo = world.with_points(apply_matrix(np.linalg.inv(phantom.cryo_to_ct), world.points))
    return {"ct": Landmarks(world.labels, world.points, "phantom ct"), "cryo": Landmarks(cryo.labels, cryo.points, "phantom cryo")}
