"""The multibody system of a topological model, built in Pinocchio.

The model's joint tree (the scapulo-thoracic loop opened at its ellipsoid joint, seed eq.
5.1-5.3) becomes a Pinocchio kinematic tree with one 1-DOF joint per *free* joint parameter, in
the model's order ``Trans(x) Trans(y) Trans(z) R_Z(theta) R_X(phi) R_Y(psi)`` (a right-side joint
rotates about -Z and -Y, the mirrored sequence of :mod:`workbench.model.kinematics`).  Fixed
parameters become constant placements; a joint with no free parameter welds its bone to the
reference bone's body; bones no joint moves are welded to the ground (``O0``).  The 1-DOF
sub-joints of a ball-and-socket joint are joined by massless links; the moving bone's mass sits
on the last one.  Pinocchio (BSD) provides every rigid-body algorithm (RNEA, ABA, CRBA,
Jacobians); nothing here re-implements a recursion.

Units and frames.  Pinocchio works in SI inside this module: metres, kilograms, seconds,
radians, newtons; its world frame is ``O0``; gravity is -z of ``O0`` (9.80665 m/s^2) unless
given.  The user-facing side stays in the model's units: coordinates are named
``JOINT.parameter`` (``UH.theta_u``), angles in degrees, translations in mm, generalised forces
in N mm (rotational coordinates) or N (translational ones), points ``(x, y, z)`` mm in ``O0``.
:class:`Coordinate` carries the conversion.

Masses: each moving bone's rigid body (mass, inertia about the centre of mass in its inertial
frame, seed App. A.3).  A moving bone without one is an error naming it, unless a density is
given: then its mass and inertia are those of its mesh (closed, in mm) filled homogeneously at
that density (kg/m^3; trimesh's mass properties).
"""

from __future__ import annotations

from functools import cached_property
from dataclasses import dataclass, field

import numpy as np

from workbench.errors import WorkbenchError
from workbench.model import kinematics as kin
from workbench.model.entities import Joint, Model
from workbench.model.geometry import filled_mesh_body

MM = 1e-3
DEG = np.pi / 180.0
STANDARD_GRAVITY = 9.80665
_AXES = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class Coordinate:
    """One generalised coordinate: a free joint parameter.

    ``name`` is ``JOINT.parameter``; ``rotational`` coordinates are degrees in the model and
    radians in Pinocchio (``scale`` = pi/180), translational ones mm and metres (``scale`` =
    1e-3); ``min``/``max``/``rest`` are in the model's units.  Generalised forces convert with
    ``force_scale``: N m -> N mm (1000) for rotations, N -> N (1) for translations.
    """

    name: str
    joint: str
    parameter: str
    rotational: bool
    min: float
    max: float
    rest: float

    @property
    def scale(self) -> float:
        return DEG if self.rotational else MM

    @property
    def force_scale(self) -> float:
        return 1000.0 if self.rotational else 1.0

    @property
    def unit(self) -> str:
        return "deg" if self.rotational else "mm"

    @property
    def force_unit(self) -> str:
        return "N mm" if self.rotational else "N"


@dataclass(frozen=True)
class PointLoad:
    """A point mass (kg) fixed to ``bone`` at ``point`` ((x, y, z) mm of ``O0`` at the rest
    posture) -- a load held in the hand."""

    mass_kg: float
    bone: str
    point: tuple[float, float, float]


@dataclass
class Multibody:
    """A Pinocchio model of a topological model, with the maps back to it.

    ``bone_placements[bone] = (joint id, 4 x 4)``: the bone's geometric frame in the frame of the
    Pinocchio joint that carries it (metres; joint 0 is the ground).  ``q`` vectors are radians /
    metres in ``coordinates`` order (one Pinocchio joint each, so ``nq == nv``).
    """

    source: Model
    pin_model: object
    coordinates: list[Coordinate]
    bone_placements: dict[str, tuple[int, np.ndarray]]
    masses: dict[str, str] = field(default_factory=dict)
    loads: list[PointLoad] = field(default_factory=list)

    def __post_init__(self):
        self.data = self.pin_model.createData()

    # conversions -----------------------------------------------------------------------------
    @property
    def names(self) -> list[str]:
        return [c.name for c in self.coordinates]

    @property
    def scales(self) -> np.ndarray:
        return np.array([c.scale for c in self.coordinates])

    @property
    def force_scales(self) -> np.ndarray:
        return np.array([c.force_scale for c in self.coordinates])

    def rest(self) -> np.ndarray:
        """The rest posture as a Pinocchio ``q`` (rad / m)."""
        return np.array([c.rest for c in self.coordinates]) * self.scales

    def q_from_values(self, values: dict[str, float] | None = None) -> np.ndarray:
        """``q`` (rad / m) from ``{"JOINT.parameter": value}`` (deg / mm; rest where not given)."""
        values = dict(values or {})
        unknown = sorted(set(values) - set(self.names))
        if unknown:
            raise WorkbenchError(f"no coordinate {unknown[0]!r} in the model (has {', '.join(self.names)})")
        return np.array([values.get(c.name, c.rest) for c in self.coordinates], dtype=float) * self.scales

    def pose_of(self, q) -> dict[str, dict[str, float]]:
        """The ``{joint: {parameter: value}}`` pose (deg / mm) of ``q`` (rad / m), for
        :func:`workbench.model.kinematics.forward_kinematics`."""
        pose: dict[str, dict[str, float]] = {}
        for coordinate, value in zip(self.coordinates, np.asarray(q, float) / self.scales):
            pose.setdefault(coordinate.joint, {})[coordinate.parameter] = float(value)
        return pose

    # kinematics ------------------------------------------------------------------------------
    def bone_frames(self, q) -> dict[str, np.ndarray]:
        """Every bone's geometric frame in ``O0`` at ``q`` (4 x 4, mm), from Pinocchio."""
        import pinocchio as pin

        pin.forwardKinematics(self.pin_model, self.data, np.asarray(q, float))
        frames = {}
        for bone, (joint_id, placement) in self.bone_placements.items():
            frame = self.data.oMi[joint_id].homogeneous @ placement
            frame[:3, 3] /= MM
            frames[bone] = frame
        return frames

    def kinematics_along(self, qs, *, bones) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """At each row of ``qs`` (rad / m): ``bones``' geometric frames (``(frames, 4, 4)`` each,
        mm) and Pinocchio's world Jacobian (``(frames, 6, nv)``, m and rad: column ``k`` the
        motion of coordinate ``k``, its linear part the velocity of the point at ``O0``'s origin;
        a point carried by joint ``j`` moves only by the columns ``supports[j]``) -- one Pinocchio
        pass per row."""
        joints = sorted({self.bone_placements[bone][0] for bone in bones})
        qs = np.atleast_2d(qs)
        placed = np.empty((len(qs), len(joints), 4, 4))
        jacobians = np.empty((len(qs), 6, self.pin_model.nv))
        for row, q in enumerate(qs):
            self.update_jacobians(q)
            placed[row] = [self.data.oMi[joint_id].homogeneous for joint_id in joints]
            jacobians[row] = self.data.J
        frames = {}
        for bone in bones:
            joint_id, placement = self.bone_placements[bone]
            frames[bone] = placed[:, joints.index(joint_id)] @ placement
            frames[bone][:, :3, 3] /= MM
        return frames, jacobians

    @cached_property
    def supports(self) -> np.ndarray:
        """``(njoints, nv)``: which coordinates move the points carried by each joint (its own
        and its ancestors'; none for joint 0, the ground)."""
        model = self.pin_model
        moved = np.zeros((model.njoints, model.nv), bool)
        for joint_id in range(1, model.njoints):
            for ancestor in list(model.supports[joint_id])[1:]:
                joint = model.joints[ancestor]
                moved[joint_id, joint.idx_v:joint.idx_v + joint.nv] = True
        return moved

    def update_jacobians(self, q) -> None:
        """Forward kinematics and every joint Jacobian at ``q`` (rad / m)."""
        import pinocchio as pin

        pin.computeJointJacobians(self.pin_model, self.data, np.asarray(q, float))

    def check_limits(self, values: np.ndarray, *, where: str = "") -> None:
        """One-line error for the first coordinate outside its limits (``values`` in deg / mm,
        one row per frame, columns in ``coordinates`` order)."""
        values = np.atleast_2d(values)
        for index, coordinate in enumerate(self.coordinates):
            column = values[:, index]
            outside = np.flatnonzero((column < coordinate.min - 1e-9) | (column > coordinate.max + 1e-9))
            if outside.size:
                row = int(outside[0])
                raise WorkbenchError(f"{where}frame {row}: {coordinate.name} = {column[row]:g} {coordinate.unit} outside its limits "
                                     f"[{coordinate.min:g}, {coordinate.max:g}] (use --clamp to clamp with a warning)")


# ----------------------------------------------------------------------------------------------
# building
# ----------------------------------------------------------------------------------------------
def build_multibody(model: Model, *, density_kg_m3: float | None = None, loads=(), gravity=(0.0, 0.0, -STANDARD_GRAVITY),
                    meshes: dict | None = None, kinematic_only: bool = False, locked=()) -> Multibody:
    """The Pinocchio multibody system of ``model`` (see the module docstring).

    Parameters
    ----------
    model : Model
        A validated topological model (frames mm in ``O0``).
    density_kg_m3 : float, optional
        Density (kg/m^3) filling the mesh of a moving bone that has no rigid body; without it
        such a bone is an error naming it.
    loads : sequence of PointLoad
        Point masses fixed to bones (kg; points (x, y, z) mm of ``O0`` at the rest posture).
    gravity : (3,) float
        Gravity in ``O0`` (m/s^2); default -z.
    meshes : dict, optional
        Bone name -> trimesh in the bone's geometric frame (mm), needed with ``density_kg_m3``.
    kinematic_only : bool
        Leave bones without mass properties massless instead of refusing them (enough for
        kinematics and moment arms, not for dynamics).
    locked : sequence of str
        Coordinates (``JOINT.parameter``) or whole joints (``JOINT``) held at their rest value,
        as OpenSim's locked coordinates: they are no degrees of freedom of the system.

    Examples
    --------
    >>> from workbench.model.template import upper_limb
    >>> model, files = upper_limb()
    >>> body = build_multibody(model, density_kg_m3=1100, meshes={b.name: files[b.mesh] for b in model.bones})
    >>> body.names[:3], len(body.names)
    (['SC.theta_c', 'SC.phi_c', 'SC.psi_c'], 11)
    """
    import pinocchio as pin

    pin_model = pin.Model()
    pin_model.name = model.name
    pin_model.gravity = pin.Motion(np.concatenate([np.asarray(gravity, float), np.zeros(3)]))
    moved = {j.moving_bone for j in model.tree_joints()}
    placements: dict[str, tuple[int, np.ndarray]] = {b.name: (0, _si(b.frame)) for b in model.bones if b.name not in moved}
    coordinates: list[Coordinate] = []
    locked = _locked_coordinates(model, locked)
    for joint in model.tree_joints():
        placements[joint.moving_bone] = _add_joint(pin_model, joint, placements[joint.reference_bone], coordinates, locked)
    body = Multibody(model, pin_model, coordinates, placements)
    for bone in model.bones:
        joint_id, placement = placements[bone.name]
        if joint_id == 0 or (kinematic_only and bone.rigid_body is None and density_kg_m3 is None):
            continue
        mass, centre, inertia, how = _mass_properties(bone, density_kg_m3, (meshes or {}).get(bone.name))
        frame = placement[:3, :3]
        pin_model.appendBodyToJoint(joint_id, pin.Inertia(mass, placement[:3, :3] @ centre + placement[:3, 3], frame @ inertia @ frame.T),
                                    pin.SE3.Identity())
        body.masses[bone.name] = how
    for load in loads:
        _add_load(body, load)
    body.data = pin_model.createData()
    return body


def _si(frame) -> np.ndarray:
    frame = np.array(frame, dtype=float)
    frame[:3, 3] *= MM
    return frame


def _locked_coordinates(model: Model, names) -> set[str]:
    """``JOINT.parameter`` names of the free parameters ``names`` lock (a joint name locks all)."""
    free = {j.name: [f"{j.name}.{p.name}" for p in j.parameters() if p.free] for j in model.tree_joints()}
    locked: set[str] = set()
    for name in names:
        if name in free:
            locked.update(free[name])
        elif any(name in coordinates for coordinates in free.values()):
            locked.add(name)
        else:
            raise WorkbenchError(f"--lock {name!r}: no joint or free coordinate of that name (joints: {', '.join(free)})")
    return locked


def _add_joint(pin_model, joint: Joint, parent: tuple[int, np.ndarray], coordinates: list[Coordinate], locked: set[str]) -> tuple[int, np.ndarray]:
    """Add the free parameters of ``joint`` as 1-DOF Pinocchio joints; returns the moving bone's
    ``(joint id, placement)``."""
    import pinocchio as pin

    parent_id, placement = parent
    pending = placement @ _si(joint.reference_frame)
    sign = {"left": 1.0, "right": -1.0}[joint.side]
    sequence = [(p, False, np.eye(3)[i], 1.0) for i, p in enumerate(joint.translation)]
    sequence += [(p, True, axis, s) for p, axis, s in zip(joint.rotation, np.eye(3)[[2, 0, 1]], (sign, 1.0, sign))]
    for parameter, rotational, axis, axis_sign in sequence:
        name = f"{joint.name}.{parameter.name}"
        if not parameter.free or name in locked:
            pending = pending @ _elementary(rotational, axis * axis_sign, parameter.rest * (DEG if rotational else MM))
            continue
        parent_id = pin_model.addJoint(parent_id, _joint_model(rotational, axis * axis_sign), pin.SE3(pending[:3, :3], pending[:3, 3]), name)
        coordinates.append(Coordinate(name, joint.name, parameter.name, rotational, parameter.min, parameter.max, parameter.rest))
        pending = np.eye(4)
    return parent_id, pending @ np.linalg.inv(_si(joint.relative_frame))


def _elementary(rotational: bool, axis, value: float) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    frame = np.eye(4)
    if rotational:
        frame[:3, :3] = Rotation.from_rotvec(np.asarray(axis) * value).as_matrix()
    else:
        frame[:3, 3] = np.asarray(axis) * value
    return frame


def _joint_model(rotational: bool, axis):
    import pinocchio as pin

    index = int(np.flatnonzero(np.abs(axis) > 0.5)[0])
    if axis[index] > 0:
        return (pin.JointModelRX, pin.JointModelRY, pin.JointModelRZ)[index]() if rotational else \
            (pin.JointModelPX, pin.JointModelPY, pin.JointModelPZ)[index]()
    unaligned = pin.JointModelRevoluteUnaligned if rotational else pin.JointModelPrismaticUnaligned
    return unaligned(np.asarray(axis, float))


def _mass_properties(bone, density_kg_m3, mesh) -> tuple[float, np.ndarray, np.ndarray, str]:
    """Mass (kg), centre of mass (m) and inertia about it (kg m^2), both in the bone's
    geometric frame, and where they came from."""
    rigid = bone.rigid_body
    if rigid is not None:
        frame = _si(rigid.inertial_frame)
        inertia = frame[:3, :3] @ np.asarray(rigid.inertia_kg_mm2, float) @ frame[:3, :3].T * MM**2
        return rigid.mass_kg, frame[:3, 3], inertia, "rigid body"
    if density_kg_m3 is None:
        raise WorkbenchError(f"bone {bone.name!r}: moves but has no rigid body (mass, inertia); add one (rigid_bodies.cylinder) "
                             "or give --density KG_PER_M3 to fill its mesh")
    if mesh is None:
        raise WorkbenchError(f"bone {bone.name!r}: has no rigid body and no mesh to fill with --density")
    try:
        mass, centre, inertia = filled_mesh_body(mesh, density_kg_m3)
    except WorkbenchError as exc:
        raise WorkbenchError(f"bone {bone.name!r}: {exc} (--density)") from None
    return mass, centre * MM, inertia * MM**2, f"mesh volume {mesh.volume / 1e3:.1f} cm^3 x {density_kg_m3:g} kg/m^3"


def _add_load(body: Multibody, load: PointLoad) -> None:
    import pinocchio as pin

    if load.bone not in body.bone_placements:
        raise WorkbenchError(f"--load: no bone {load.bone!r} in the model")
    joint_id, _ = body.bone_placements[load.bone]
    if joint_id == 0:
        raise WorkbenchError(f"--load: bone {load.bone!r} does not move (it is fixed to the ground)")
    body.bone_frames(body.rest())  # places the joints at the rest posture
    carrier = body.data.oMi[joint_id].homogeneous
    local = np.linalg.inv(carrier) @ np.append(np.asarray(load.point, float) * MM, 1.0)
    body.pin_model.appendBodyToJoint(joint_id, pin.Inertia(load.mass_kg, local[:3], np.zeros((3, 3))), pin.SE3.Identity())
    body.loads.append(load)


def merge_point_mass(model: Model, bone: str, point, mass_kg: float) -> Model:
    """``model`` with a point mass (kg at ``point``, (x, y, z) mm of ``O0`` at the rest posture)
    merged into ``bone``'s rigid body: total mass, combined centre of mass, inertia about it by
    the parallel-axis theorem (kg mm^2, the body's inertial axes).  For exports to tools that
    have no point loads (OpenSim's model file); :class:`PointLoad` is the same load here."""
    target = model.bone(bone)
    rigid = target.rigid_body
    if rigid is None:
        raise WorkbenchError(f"bone {bone!r}: has no rigid body to add the point mass to")
    frame = np.asarray(rigid.inertial_frame, float)
    rest = kin.forward_kinematics(model).bones[bone]
    local = (kin.inverse(rest @ frame) @ np.append(np.asarray(point, float), 1.0))[:3]  # in the inertial frame
    total = rigid.mass_kg + mass_kg
    centre = local * mass_kg / total
    inertia = np.asarray(rigid.inertia_kg_mm2, float) + _parallel_axis(rigid.mass_kg, -centre) + _parallel_axis(mass_kg, local - centre)
    moved = frame.copy()
    moved[:3, 3] = frame[:3, :3] @ centre + frame[:3, 3]
    body = rigid.model_copy(update={"mass_kg": total, "inertia_kg_mm2": inertia.tolist(), "inertial_frame": moved.tolist(), "cylinder": None})
    bones = [b.model_copy(update={"rigid_body": body}) if b.name == bone else b for b in model.bones]
    return model.model_copy(update={"bones": bones})


def _parallel_axis(mass: float, offset) -> np.ndarray:
    offset = np.asarray(offset, float)
    return mass * (offset @ offset * np.eye(3) - np.outer(offset, offset))


def parse_load(text: str) -> PointLoad:
    """``KG@BONE:x,y,z`` (kg, bone name, mm of ``O0`` at rest) -> :class:`PointLoad`."""
    try:
        mass, rest = text.split("@", 1)
        bone, point = rest.split(":", 1)
        values = tuple(float(v) for v in point.split(","))
        mass_kg = float(mass)
    except ValueError:
        raise WorkbenchError(f"--load {text!r}: expected KG@BONE:x,y,z (e.g. 2@radius:490,117,-752)") from None
    if len(values) != 3 or not np.isfinite([mass_kg, *values]).all() or mass_kg <= 0:
        raise WorkbenchError(f"--load {text!r}: needs a positive mass and three finite coordinates (mm)")
    return PointLoad(mass_kg, bone.strip(), values)


def rest_frames_agree(body: Multibody) -> float:
    """Largest distance (mm) between Pinocchio's and the workbench's bone frames at rest (a
    self-check of the conversion)."""
    ours = kin.forward_kinematics(body.source).bones
    theirs = body.bone_frames(body.rest())
    return max(float(np.abs(ours[b][:3, 3] - theirs[b][:3, 3]).max() + 1000 * np.abs(ours[b][:3, :3] - theirs[b][:3, :3]).max())
               for b in ours)
