"""Kinematics of the topological model: Euler angles, joint transforms, forward kinematics,
the hierarchical <-> non-hierarchical conversion (seed eq. 5.1-5.3) and the scapulo-thoracic
contact on the thorax ellipsoid.

Conventions: frames are 4 x 4 homogeneous matrices (column vectors, ``p_parent = M @ p_local``)
with translations in millimetres; every frame below is in the absolute frame ``O0`` unless its
name says otherwise.  Angles are degrees.

Euler sequence (seed §2.3.3, Fig. 2.24, and the header of ``joint_limits.csv``): for the left
side the gyroscopic sequence ``M(theta, phi, psi) = R_Z(theta) R_X(phi) R_Y(psi)`` (rotations
about the moving axes, i.e. scipy's intrinsic ``"ZXY"``).  The right side uses the mirrored
sequence: a right-side joint frame is the mirror image of the left one with its X axis reversed
so that it stays direct, so the same anatomical motion has the same angles when ``M_right =
D M_left D`` with ``D = diag(-1, 1, 1)``, i.e. ``R_Z(-theta) R_X(phi) R_Y(-psi)``.

What is hand-written and why: rotations and Euler decompositions are scipy's
(:class:`scipy.spatial.transform.Rotation`); the frame chaining of the seed's data structure,
the choice among equivalent Euler triples by joint limits and the ellipsoidal coordinates are
specific to this model and exist in no library.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydantic import ValidationError

from workbench.errors import WorkbenchError
from workbench.model.entities import Joint, Model
from workbench.model.frames import (  # noqa: F401  (the frame algebra is part of this module's API)
    ASSEMBLY_TOLERANCE_DEG, ASSEMBLY_TOLERANCE_MM, assembly_problems, euler_to_matrix, frame_difference, homogeneous, inverse,
    joint_transform, joint_values, matrix_to_euler, nearest_rigid, transform_to_values,
)

# ----------------------------------------------------------------------------------------------
# forward kinematics (non-hierarchical form)
# ----------------------------------------------------------------------------------------------
#: Largest gap (mm) between the moving bone's contact point and the thorax ellipsoid that a
#: gliding contact may have and still be *within limits*.  The template's rest posture has a
#: 0.34 mm gap (its frames are tabulated to three decimals); inverse kinematics closes the gap to
#: below 1e-3 mm.  With SC at (theta_c, phi_c) = (30, 40) deg the scapula is 18.4 mm off the
#: ellipsoid: outside.
CONTACT_TOLERANCE_MM = 1.0


@dataclass
class Contact:
    """A gliding contact on an ellipsoid: the point (mm, ``O0``), its ellipsoidal angles
    (degrees) and the distance (mm) from the moving bone's contact frame origin to it.

    ``within_limits`` is true when both angles are inside the joint's longitude and latitude
    ranges *and* ``gap_mm <= CONTACT_TOLERANCE_MM`` (the bone stays on the ellipsoid).
    """

    point: np.ndarray
    angles_deg: tuple[float, float]
    gap_mm: float
    within_limits: bool


@dataclass
class Posture:
    """Frames at one pose, all in ``O0`` (4 x 4, mm): bones' geometric frames, each joint's
    reference and relative frames, the contacts of ellipsoid joints and the values used."""

    bones: dict[str, np.ndarray]
    reference: dict[str, np.ndarray]
    relative: dict[str, np.ndarray]
    contacts: dict[str, Contact] = field(default_factory=dict)
    values: dict[str, dict[str, float]] = field(default_factory=dict)


_JSON_TYPES = {list: "an array", str: "a string", int: "a number", float: "a number", bool: "true/false"}


def resolve_pose(model: Model, pose: dict | None, *, check: bool = True) -> dict[str, dict[str, float]]:
    """Joint name -> parameter values for every tree joint (rest where ``pose`` says nothing).

    ``pose`` maps joint names to ``{parameter: value}`` (mm / degrees).  Ellipsoid joints are not
    posed: their angles follow from the moving bone (seed §2.3.2).
    """
    if pose is not None and not isinstance(pose, dict):
        raise WorkbenchError(f"pose: 'joints' must be an object of joint names to parameter values, got {_JSON_TYPES.get(type(pose), type(pose).__name__)}")
    pose = dict(pose or {})
    joints = {j.name: j for j in model.joints}
    for name in pose:
        if name not in joints:
            raise WorkbenchError(f"pose: no joint {name!r} in the model")
        if joints[name].closes_loop:
            raise WorkbenchError(f"pose: joint {name!r} is a gliding contact; its angles follow from the other joints")
        if not isinstance(pose[name], dict):
            raise WorkbenchError(f"pose: joint {name!r} needs an object of parameter values")
    return {j.name: joint_values(j, pose.get(j.name), check=check) for j in model.tree_joints()}


def forward_kinematics(model: Model, pose: dict | None = None, *, check: bool = True) -> Posture:
    """Bone and joint frames in ``O0`` at ``pose`` (default: every joint at rest).

    A bone no joint moves keeps its assembly ``frame``; a moving bone follows
    ``M_moving = M_reference @ reference_frame @ J(values) @ inverse(relative_frame)``.
    """
    values = resolve_pose(model, pose, check=check)
    bones = {b.name: np.asarray(b.frame, float) for b in model.bones}
    reference, relative = {}, {}
    for joint in model.tree_joints():
        reference[joint.name] = bones[joint.reference_bone] @ np.asarray(joint.reference_frame, float)
        relative[joint.name] = reference[joint.name] @ joint_transform(joint, values[joint.name], check=False)
        bones[joint.moving_bone] = relative[joint.name] @ inverse(joint.relative_frame)
    posture = Posture(bones, reference, relative, values=values)
    for joint in model.joints:
        if joint.closes_loop:
            reference[joint.name] = bones[joint.reference_bone] @ np.asarray(joint.reference_frame, float)
            relative[joint.name] = bones[joint.moving_bone] @ np.asarray(joint.relative_frame, float)
            posture.contacts[joint.name] = ellipsoid_contact(joint, reference[joint.name], relative[joint.name][:3, 3])
    return posture


# ----------------------------------------------------------------------------------------------
# the scapulo-thoracic ellipsoid
# ----------------------------------------------------------------------------------------------
def ellipsoid_point(semi_axes, theta: float, phi: float) -> np.ndarray:
    """``(a cos(phi) cos(theta), b cos(phi) sin(theta), c sin(phi))`` in mm in the ellipsoid's
    frame; ``theta`` longitude and ``phi`` latitude in degrees (seed Table 5.6)."""
    a, b, c = semi_axes
    t, p = np.radians(theta), np.radians(phi)
    return np.array([a * np.cos(p) * np.cos(t), b * np.cos(p) * np.sin(t), c * np.sin(p)])


def ellipsoid_angles(semi_axes, point) -> tuple[float, float]:
    """Ellipsoidal longitude and latitude (degrees) of a point (mm, ellipsoid frame): the
    angles of its central projection in the coordinates scaled to the unit sphere."""
    u = np.asarray(point, float) / np.asarray(semi_axes, float)
    return float(np.degrees(np.arctan2(u[1], u[0]))), float(np.degrees(np.arctan2(u[2], np.hypot(u[0], u[1]))))


def ellipsoid_contact(joint: Joint, reference_frame, point) -> Contact:
    """Contact of ``point`` (mm, ``O0``; the moving bone's contact frame origin) on the joint's
    ellipsoid placed at ``reference_frame`` (``O0``): same ellipsoidal angles, on the surface."""
    local = (inverse(reference_frame) @ np.append(point, 1.0))[:3]
    theta, phi = ellipsoid_angles(joint.ellipsoid.semi_axes_mm, local)
    surface = (np.asarray(reference_frame) @ np.append(ellipsoid_point(joint.ellipsoid.semi_axes_mm, theta, phi), 1.0))[:3]
    gap = float(np.linalg.norm(surface - np.asarray(point, float)))
    inside = all(p.min <= v <= p.max for p, v in ((joint.ellipsoid.longitude, theta), (joint.ellipsoid.latitude, phi)))
    return Contact(surface, (theta, phi), gap, inside and gap <= CONTACT_TOLERANCE_MM)


# ----------------------------------------------------------------------------------------------
# hierarchical form (seed §5.3.1, eq. 5.1-5.3)
# ----------------------------------------------------------------------------------------------
@dataclass
class Hierarchy:
    """The hierarchical form: every frame expressed in its *father* frame.

    The father frame of a bone is the relative frame of the joint that moves it, or ``O0`` for a
    bone no joint moves.  ``joints[j]`` is joint j's reference frame in the father frame of its
    reference bone (``N_A1``, ``N_AB`` of the seed), ``bones[b]`` bone b's geometric frame in its
    father frame (``N_A2 = M_A2^-1``; ``M_b`` itself for fixed bones), ``contacts[j] = (reference,
    relative)`` the two frames of a loop-closing ellipsoid joint in the father frames of its
    bones.  Joint parameters are unchanged and stay in the model.
    """

    joints: dict[str, np.ndarray]
    bones: dict[str, np.ndarray]
    contacts: dict[str, tuple[np.ndarray, np.ndarray]]


def _mover(model: Model) -> dict[str, Joint]:
    return {j.moving_bone: j for j in model.tree_joints()}


def to_hierarchical(model: Model) -> Hierarchy:
    """Father-relative frames from the non-hierarchical model (eq. 5.1, 5.2)."""
    mover = _mover(model)

    def in_father(bone: str, frame) -> np.ndarray:  # a frame given in ``bone``'s geometric frame
        frame = np.asarray(frame, float)
        if bone in mover:
            return inverse(mover[bone].relative_frame) @ frame
        return np.asarray(model.bone(bone).frame, float) @ frame

    joints = {j.name: in_father(j.reference_bone, j.reference_frame) for j in model.tree_joints()}
    bones = {b.name: in_father(b.name, np.eye(4)) for b in model.bones}
    contacts = {
        j.name: (in_father(j.reference_bone, j.reference_frame), in_father(j.moving_bone, j.relative_frame))
        for j in model.joints if j.closes_loop
    }
    return Hierarchy(joints, bones, contacts)


def from_hierarchical(hierarchy: Hierarchy, model: Model) -> Model:
    """Back to global bone frames and bone-relative joint frames at the rest posture (eq. 5.3),
    using ``model`` for the joints' bones and parameters; returns a new model."""
    father: dict[str, np.ndarray] = {b.name: np.eye(4) for b in model.bones}
    reference, relative = {}, {}
    for joint in model.tree_joints():
        reference[joint.name] = father[joint.reference_bone] @ hierarchy.joints[joint.name]
        relative[joint.name] = reference[joint.name] @ joint_transform(joint, check=False)
        father[joint.moving_bone] = relative[joint.name]
    frames = {name: father[name] @ hierarchy.bones[name] for name in father}

    def local(bone: str, global_frame) -> list:
        return (inverse(frames[bone]) @ global_frame).tolist()

    joints = []
    for joint in model.joints:
        if joint.closes_loop:
            ref, rel = hierarchy.contacts[joint.name]
            update = {"reference_frame": local(joint.reference_bone, father[joint.reference_bone] @ ref),
                      "relative_frame": local(joint.moving_bone, father[joint.moving_bone] @ rel)}
        else:
            update = {"reference_frame": local(joint.reference_bone, reference[joint.name]),
                      "relative_frame": local(joint.moving_bone, relative[joint.name])}
        joints.append(joint.model_copy(update=update))
    bones = [b.model_copy(update={"frame": frames[b.name].tolist()}) for b in model.bones]
    return model.model_copy(update={"bones": bones, "joints": joints})


#: Departure (mm or degrees) from a parameter's range that :func:`rest_from_assembly` treats as
#: floating-point residue of the frame algebra.
_RESIDUE = 1e-9


def rest_from_assembly(model: Model, joint: Joint) -> Joint:
    """The joint with rest values read off the bones' assembly frames (seed §5.2.2: "the resting
    state of the skeleton was automatically derived from the skeleton assembly"), limits widened
    to include them.

    A value within ``1e-9`` (mm or degrees: floating-point residue, far below the assembly
    tolerance) of its parameter's range is clamped into that range instead, so a fixed parameter
    (e.g. a hinge's translation ``z = 0``) keeps its exact value when the assembly yields a
    residue such as ``2.5e-17`` mm.  A larger departure still widens the range, and the parameter
    stays fixed as long as that range is empty within
    :data:`~workbench.model.entities.FIXED_TOLERANCE` (:attr:`Parameter.free`).
    """
    transform = (inverse(np.asarray(model.bone(joint.reference_bone).frame) @ np.asarray(joint.reference_frame))
                 @ np.asarray(model.bone(joint.moving_bone).frame) @ np.asarray(joint.relative_frame))
    values = transform_to_values(joint, transform)
    document = joint.model_dump()
    for group in ("translation", "rotation"):
        for parameter in document[group]:
            value = values[parameter["name"]]
            if parameter["min"] - _RESIDUE <= value <= parameter["max"] + _RESIDUE:
                value = min(max(value, parameter["min"]), parameter["max"])
            parameter.update(rest=value, min=min(parameter["min"], value), max=max(parameter["max"], value))
    try:
        return Joint.model_validate(document)
    except ValidationError as exc:
        raise WorkbenchError(f"joint {joint.name!r}: the assembly does not fit the joint ({exc.errors()[0]['msg'].removeprefix('Value error, ')})") from None


def posture_document(model, pose: dict | None) -> dict:
    """Every joint's reference and relative frame in ``O0`` (4 x 4, mm, row-major), its values
    and scapulo-thoracic contact, and every bone frame, at ``pose`` (``{joint: {parameter:
    value}}``, deg / mm; ``None``: the rest posture) -- the ``workbench model pose`` document."""
    posture = forward_kinematics(model, pose)
    joints = {}
    for joint in model.joints:
        entry = {"reference": posture.reference[joint.name].tolist(), "relative": posture.relative[joint.name].tolist()}
        if joint.name in posture.values:
            entry["values"] = posture.values[joint.name]
        if joint.name in posture.contacts:
            contact = posture.contacts[joint.name]
            entry |= {"contact": contact.point.tolist(), "ellipsoidal_angles_deg": list(contact.angles_deg),
                      "gap_mm": contact.gap_mm, "within_limits": contact.within_limits}
        joints[joint.name] = entry
    contact = posture.contacts.get("ST") or next(iter(posture.contacts.values()), None)
    return {
        "frame": "O0",
        "units": {"length": "mm", "angle": "deg"},
        "joints": joints,
        "bones": {name: frame.tolist() for name, frame in posture.bones.items()},
        "scapulothoracic_contact": contact.point.tolist() if contact is not None else None,
    }


def load_pose(path) -> dict:
    """The ``{joint: {parameter: value}}`` pose (deg / mm) of a POSE.json file (``{"joints":
    {...}}`` or the mapping itself, as ``workbench model pose`` reads it); one-line errors naming
    the file when it is not such a mapping.  Values are checked against the model later, by
    :func:`resolve_pose`."""
    from workbench.io import read_json

    document = read_json(path)
    joints = document.get("joints", document) if isinstance(document, dict) else document
    if not isinstance(joints, dict) or not all(isinstance(v, dict) for v in joints.values()):
        raise WorkbenchError('a pose must map joint names to {parameter: value} objects, e.g. {"joints": {"UH": {"theta_u": -90}}}',
                             source=path)
    return joints
