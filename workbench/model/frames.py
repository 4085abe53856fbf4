"""Frame algebra of the topological model: 4 x 4 frames, Euler angles, joint transforms.

The part of the kinematics that the entities themselves need (a model checks that its stored
bone frames sit at the joints' rest posture), so it depends on no entity class at run time:
joints and models are used through their attributes.  :mod:`workbench.model.kinematics`
builds forward kinematics and the hierarchical form on it and re-exports these names.

Conventions: frames are 4 x 4 homogeneous matrices (column vectors, ``p_parent = M @ p_local``)
with translations in millimetres, in ``O0`` unless a name says otherwise; angles are degrees.
The Euler sequences are described in :mod:`workbench.model.kinematics`.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from workbench import ranges
from workbench.errors import WorkbenchError

#: Per side, the sign applied to (theta, phi, psi) before the left-side sequence.
_MIRROR = {"left": np.array([1.0, 1.0, 1.0]), "right": np.array([-1.0, 1.0, -1.0])}
#: Largest disagreement between stored bone frames and the rest posture (mm, degrees).
ASSEMBLY_TOLERANCE_MM = 1e-3
ASSEMBLY_TOLERANCE_DEG = 1e-3


# ----------------------------------------------------------------------------------------------
# small frame algebra
# ----------------------------------------------------------------------------------------------
def homogeneous(rotation=None, translation=None) -> np.ndarray:
    """A 4 x 4 frame from a 3 x 3 rotation and a translation (mm)."""
    m = np.eye(4)
    if rotation is not None:
        m[:3, :3] = rotation
    if translation is not None:
        m[:3, 3] = translation
    return m


def inverse(frame) -> np.ndarray:
    """Inverse of a rigid frame, or of each of a stack (``(..., 4, 4)``): transpose of the
    rotation, no general matrix inverse."""
    frame = np.asarray(frame, dtype=float)
    rotation = np.swapaxes(frame[..., :3, :3], -1, -2)
    result = np.zeros_like(frame)
    result[..., :3, :3] = rotation
    result[..., :3, 3] = -np.einsum("...ij,...j->...i", rotation, frame[..., :3, 3])
    result[..., 3, 3] = 1.0
    return result


def nearest_rigid(frame) -> np.ndarray:
    """The rigid frame nearest to ``frame`` (rotation part projected on SO(3) by scipy)."""
    frame = np.asarray(frame, dtype=float)
    return homogeneous(Rotation.from_matrix(frame[:3, :3]).as_matrix(), frame[:3, 3])


def frame_difference(a, b) -> tuple[float, float]:
    """Translation (mm) and rotation angle (degrees) between two frames."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    angle = Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).magnitude()
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), float(np.degrees(angle))


# ----------------------------------------------------------------------------------------------
# Euler angles
# ----------------------------------------------------------------------------------------------
def euler_to_matrix(theta: float, phi: float, psi: float, *, side: str) -> np.ndarray:
    """Rotation of the gyroscopic sequence for ``side`` (angles in degrees, see module doc)."""
    angles = _MIRROR[side] * np.array([theta, phi, psi], dtype=float)
    return Rotation.from_euler("ZXY", angles, degrees=True).as_matrix()


def matrix_to_euler(rotation, *, side: str, limits=None) -> np.ndarray:
    """``(theta, phi, psi)`` in degrees with ``euler_to_matrix(*angles, side=side) == rotation``.

    Every rotation has two Euler triples (``phi`` in [-90, 90] and its mirror beyond); with
    ``limits`` (three ``(min, max)`` pairs, degrees) the triple inside the limits is returned
    when there is one, else the one closest to them.
    """
    first = Rotation.from_matrix(np.asarray(rotation, float)).as_euler("ZXY", degrees=True)
    second = np.array([first[0] + 180.0, 180.0 - first[1], first[2] + 180.0])
    # the mirror signs are their own inverse: side angles = signs * left-sequence angles
    candidates = [_wrap(c) * _MIRROR[side] for c in (first, second)]
    if limits is not None:
        low, high = np.asarray(limits, float).T
        candidates = [_nearest_turn(c, low, high) for c in candidates]
        candidates.sort(key=lambda c: float(np.sum(np.clip(low - c, 0, None) + np.clip(c - high, 0, None))))
    return candidates[0]


def _wrap(angles) -> np.ndarray:
    return (np.asarray(angles) + 180.0) % 360.0 - 180.0


def _nearest_turn(angles, low, high) -> np.ndarray:
    """Shift each angle by whole turns to the value nearest the range [low, high]."""
    centre = 0.5 * (low + high)
    return angles + 360.0 * np.round((centre - angles) / 360.0)


# ----------------------------------------------------------------------------------------------
# joints
# ----------------------------------------------------------------------------------------------
def joint_values(joint, values: dict | None = None, *, check: bool = True) -> dict[str, float]:
    """The joint's parameter values (rest where not given); with ``check``, a one-line error for
    an unknown parameter or a value outside [min, max]."""
    values = dict(values or {})
    known = {p.name: p for p in joint.parameters()}
    for name in values:
        if name not in known:
            raise WorkbenchError(f"joint {joint.name!r}: no parameter {name!r} (has {', '.join(known)})")
    out = {}
    for name, parameter in known.items():
        value = ranges.JOINT_VALUE.check(values.get(name, parameter.rest), name=f"joint {joint.name!r}: {name}")
        if check and not parameter.min - 1e-9 <= value <= parameter.max + 1e-9:
            raise WorkbenchError(f"joint {joint.name!r}: {name} = {value:g} outside its limits [{parameter.min:g}, {parameter.max:g}]")
        out[name] = value
    return out


def joint_transform(joint, values: dict | None = None, *, check: bool = True) -> np.ndarray:
    """The joint's relative frame in its reference frame: ``Trans(x, y, z) @ Rot(theta, phi,
    psi)`` (mm, degrees; rest values where not given)."""
    values = joint_values(joint, values, check=check)
    translation = [values[p.name] for p in joint.translation]
    angles = [values[p.name] for p in joint.rotation]
    return homogeneous(euler_to_matrix(*angles, side=joint.side), translation)


def transform_to_values(joint, transform) -> dict[str, float]:
    """Inverse of :func:`joint_transform`: Cartesian (mm) and Euler (degrees) values of a
    relative-in-reference frame, Euler triple chosen within the joint's limits."""
    transform = np.asarray(transform, float)
    limits = [(p.min, p.max) for p in joint.rotation]
    angles = matrix_to_euler(transform[:3, :3], side=joint.side, limits=limits)
    names = [p.name for p in (*joint.translation, *joint.rotation)]
    return dict(zip(names, [*map(float, transform[:3, 3]), *map(float, angles)]))


def assembly_problems(model) -> list[str]:
    """Tree joints whose stored bone frames are not at the joint's rest values (the assembly
    posture must be the rest posture for the two forms to convert into each other)."""
    problems = []
    for joint in model.tree_joints():
        expected = (np.asarray(model.bone(joint.reference_bone).frame) @ np.asarray(joint.reference_frame)
                    @ joint_transform(joint, check=False) @ inverse(joint.relative_frame))
        distance, angle = frame_difference(expected, model.bone(joint.moving_bone).frame)
        if distance > ASSEMBLY_TOLERANCE_MM or angle > ASSEMBLY_TOLERANCE_DEG:
            problems.append(f"joint {joint.name!r}: bone {joint.moving_bone!r} is {distance:.3g} mm / {angle:.3g} deg away from the joint's rest posture")
    return problems
