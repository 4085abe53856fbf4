"""Joint sinus cones: elliptic cones bounding the direction of a moving bone (seed ch. 7).

A cone (:class:`~workbench.model.entities.SinusCone`) hangs on a ball-and-socket joint.  Its
frame is fixed to the joint's *reference* bone, with the apex at the joint centre and the axis
along z; its two half-angles ``a`` (about the frame's x direction) and ``b`` (y) bound the
direction ``u`` of the moving bone's axis, expressed in the cone frame::

    inside  <=>  f(u) = sqrt((u_x / tan a)^2 + (u_y / tan b)^2) - u_z <= 0

``f`` is convex in ``u`` (a norm minus a linear term: the cone is a second-order cone), so its
linearisation is a safe constraint for the small QP of each inverse-kinematics step.  The
angular *margin* -- the signed angle from ``u`` to the nearest ray of the cone's boundary,
positive inside -- is what users read ("12 deg from the boundary").

The seed's Table 7.1 (``workbench/data/upper_limb/joint_sinus_cones.csv``) gives each cone as a
height and the long and short axes of its elliptic basis (mm), read here as *semi*-axes (half
angles ``atan(axis / height)``: SC 22.8 x 14.0 deg, AC 19.3 x 15.1 deg, GH 67.4 x 47.7 deg), and
an axis-angle vector orienting the cone's z axis "with respect to the rest posture of the moving
bone".  The seed applies it in the *limb* frame: the joint's last elementary frame turned by the
smallest rotation that takes its z axis onto the bone axis (seed Fig. 7.8-7.9, eq. 7.6), which
:func:`cone_from_table` reproduces on this model's joints.  The seed's BODY skeleton and this
model (CHARM, ch. 5) do not share joint frames, so the roll of the ellipse about its axis is an
approximation to edit in the napari model view; the tilt of the axis from the rest direction
(5.5 and 3.2 deg for the left SC and AC, 37.3 deg for GH) does not depend on it.

Conventions: points ``(x, y, z)`` mm; frames 4 x 4 (column vectors, ``p_parent = M @ p``);
angles in degrees at the interface.
"""

from __future__ import annotations

import math

import numpy as np

from workbench.errors import WorkbenchError
from workbench.model.entities import Joint, Model, SinusCone
from workbench.model.frames import joint_transform


def tangents(cone: SinusCone) -> tuple[float, float]:
    """``(tan a, tan b)`` of the cone's long and short half-angles."""
    long, short = cone.half_angles_deg
    return math.tan(math.radians(long)), math.tan(math.radians(short))


def excess(cone: SinusCone, direction) -> tuple[float, np.ndarray]:
    """``f(u)`` of the module docstring (<= 0 inside) and its gradient with respect to ``u``,
    for a direction ``u`` (3,) in the cone frame (normalised here)."""
    u = np.asarray(direction, float)
    u = u / np.linalg.norm(u)
    ta, tb = tangents(cone)
    sx, sy = u[0] / ta, u[1] / tb
    radius = math.hypot(sx, sy)
    if radius < 1e-12:  # on the axis: the norm's gradient is undefined, and the cone far away
        return -u[2], np.array([0.0, 0.0, -1.0])
    return radius - u[2], np.array([sx / (ta * radius), sy / (tb * radius), -1.0])


def boundary_rays(cone: SinusCone, count: int | None = None) -> np.ndarray:
    """Unit rays ``(count, 3)`` of the cone's boundary, in the cone frame (``count`` defaults to
    the cone's ``basis_nodes``)."""
    ta, tb = tangents(cone)
    t = np.linspace(0.0, 2.0 * np.pi, count or cone.basis_nodes, endpoint=False)
    rays = np.column_stack([ta * np.cos(t), tb * np.sin(t), np.ones_like(t)])
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def margin_deg(cone: SinusCone, direction) -> float:
    """Signed angle (degrees) from ``direction`` (3,) in the cone frame to the nearest ray of
    the cone's boundary: positive inside, negative outside.

    The nearest ray is found on 720 rays, then refined by a bounded scalar search on the
    ellipse's parameter (the angle to a ray is smooth in it).
    """
    from scipy.optimize import minimize_scalar

    u = np.asarray(direction, float)
    u = u / np.linalg.norm(u)
    ta, tb = tangents(cone)

    def angle(t):  # atan2 of |u x ray| and u . ray: exact near zero, where acos is not
        ray = np.array([ta * math.cos(t), tb * math.sin(t), 1.0])
        return math.atan2(float(np.linalg.norm(np.cross(u, ray))), float(u @ ray))

    grid = np.linspace(0.0, 2.0 * np.pi, 720, endpoint=False)
    rays = np.column_stack([ta * np.cos(grid), tb * np.sin(grid), np.ones_like(grid)])
    best = grid[int(np.argmax(rays @ u / np.linalg.norm(rays, axis=1)))]
    step = grid[1] - grid[0]
    nearest = minimize_scalar(angle, bounds=(best - step, best + step), method="bounded", options={"xatol": 1e-10}).fun
    inside = excess(cone, u)[0] <= 0.0
    return math.degrees(nearest if inside else -nearest)


def direction_in_cone(cone: SinusCone, reference_frame, moving_frame) -> np.ndarray:
    """The moving bone's axis (unit, 3,) in the cone frame, from the reference and moving
    bones' geometric frames (4 x 4, in any common frame, e.g. ``O0`` at a posture)."""
    reference, moving = np.asarray(reference_frame, float), np.asarray(moving_frame, float)
    axis = moving[:3, :3] @ np.asarray(cone.bone_axis, float)
    rotation = reference[:3, :3] @ np.asarray(cone.frame, float)[:3, :3]
    return rotation.T @ axis


def joint_margins(model: Model, bone_frames: dict[str, np.ndarray], *, active_only: bool = False) -> dict[str, float]:
    """``{joint: margin (deg)}`` of every cone of ``model`` at the posture whose bone frames
    (4 x 4 in ``O0``, e.g. ``forward_kinematics(model, pose).bones``) are given."""
    margins = {}
    for joint in model.joints:
        if joint.cone is None or (active_only and not joint.cone.active):
            continue
        direction = direction_in_cone(joint.cone, bone_frames[joint.reference_bone], bone_frames[joint.moving_bone])
        margins[joint.name] = margin_deg(joint.cone, direction)
    return margins


def in_cones(model: Model, bone_frames: dict[str, np.ndarray], *, tolerance_deg: float = 1e-6) -> bool:
    """True when every active cone holds its bone's axis (within ``tolerance_deg``)."""
    return all(m >= -tolerance_deg for m in joint_margins(model, bone_frames, active_only=True).values())


def cone_surface(cone: SinusCone, reference_frame) -> tuple[np.ndarray, np.ndarray]:
    """A drawing of the cone: vertices ``(n, 3)`` (x, y, z) mm in the frame ``reference_frame``
    (the reference bone's geometric frame in, e.g., ``O0``) and triangles ``(m, 3)``: the apex,
    and ``basis_nodes`` points of the elliptic basis at ``height_mm`` along the axis."""
    rays = boundary_rays(cone)
    height = cone.height_mm
    basis = rays * (height / rays[:, 2:3])  # on the plane z = height
    local = np.vstack([[0.0, 0.0, 0.0], basis, [0.0, 0.0, height]])
    frame = np.asarray(reference_frame, float) @ np.asarray(cone.frame, float)
    vertices = local @ frame[:3, :3].T + frame[:3, 3]
    count = len(rays)
    ring = np.arange(count)
    side = np.column_stack([np.zeros(count, int), 1 + ring, 1 + (ring + 1) % count])
    cap = np.column_stack([np.full(count, count + 1), 1 + (ring + 1) % count, 1 + ring])
    return vertices, np.vstack([side, cap])


# ----------------------------------------------------------------------------------------------
# the seed's table
# ----------------------------------------------------------------------------------------------
def _axis_angle(vector) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_rotvec(np.asarray(vector, float)).as_matrix()


def smallest_rotation(a, b) -> np.ndarray:
    """The 3 x 3 rotation of smallest angle taking unit direction ``a`` onto ``b`` (seed
    Fig. 7.8: axis ``a x b``, angle ``acos(a . b)``)."""
    a, b = np.asarray(a, float) / np.linalg.norm(a), np.asarray(b, float) / np.linalg.norm(b)
    axis = np.cross(a, b)
    sine, cosine = float(np.linalg.norm(axis)), float(a @ b)
    if sine < 1e-12:
        if cosine > 0:
            return np.eye(3)
        perpendicular = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return _axis_angle(np.pi * perpendicular / np.linalg.norm(perpendicular))
    return _axis_angle(axis / sine * math.atan2(sine, cosine))


def distal_joint(model: Model, joint: Joint) -> Joint:
    """The joint whose reference bone is ``joint``'s moving bone (the bone's distal end)."""
    children = [j for j in model.joints if j.reference_bone == joint.moving_bone and not j.closes_loop]
    if not children:
        raise WorkbenchError(f"joint {joint.name!r}: bone {joint.moving_bone!r} has no distal joint to give the axis a cone bounds")
    return children[0]


def cone_from_table(model: Model, joint: Joint, row: dict) -> SinusCone:
    """The cone of a row of ``joint_sinus_cones.csv`` on ``joint`` of ``model`` at its assembly
    (rest) posture; see the module docstring for how the row is read."""
    frames = {bone.name: np.asarray(bone.frame, float) for bone in model.bones}
    reference, moving = frames[joint.reference_bone], frames[joint.moving_bone]
    centre = (reference @ np.asarray(joint.reference_frame, float))[:3, 3]
    child = distal_joint(model, joint)
    distal = (moving @ np.asarray(child.reference_frame, float))[:3, 3]
    axis_world = (distal - centre) / np.linalg.norm(distal - centre)
    last = np.asarray(joint.reference_frame, float) @ joint_transform(joint)  # in the reference bone's frame
    axis_reference = reference[:3, :3].T @ axis_world
    limb = smallest_rotation(last[:3, 2], axis_reference) @ last[:3, :3]
    rotation = limb @ _axis_angle([float(row[f"axis_angle_{c}"]) for c in "xyz"])
    frame = np.eye(4)
    frame[:3, :3], frame[:3, 3] = rotation, last[:3, 3]
    height = float(row["height_mm"])
    half_angles = [math.degrees(math.atan2(float(row[k]), height)) for k in ("long_axis_mm", "short_axis_mm")]
    return SinusCone(frame=frame.tolist(), half_angles_deg=half_angles, bone_axis=(moving[:3, :3].T @ axis_world).tolist(),
                     height_mm=height, basis_nodes=int(row["nbnodes"]))
