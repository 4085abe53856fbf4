"""The topological model: bones, joints, attachments, action lines, muscles and skin.

The entities mirror the classes of the CHARM data structure (seed thesis §5.1.4, §5.2) and their
cardinalities: a bone carries many attachments and joints, an attachment lies on exactly one
bone, an action line is an ordered list of attachments (origin, guides, insertion) and belongs to
exactly one muscle, a muscle has one or more action lines, a joint connects a reference bone and
a moving bone.  This is the *non-hierarchical* form of the seed: every bone has its global frame
at the assembly (rest) posture, and joint frames are given in the frames of their bones;
:mod:`workbench.model.kinematics` converts to and from the hierarchical form (eq. 5.1-5.3).

Conventions (every coordinate in a model document):

* Lengths and points are millimetres, ``(x, y, z)``.  The absolute frame is ``O0`` (the frame
  of the scan the bones were reconstructed from).
* Frames are 4 x 4 homogeneous matrices, row-major, column-vector convention: ``p_parent =
  M @ p_local``.  ``Bone.frame`` is the bone's geometric frame (the frame its mesh vertices and
  attachment centroids are expressed in) in ``O0`` at the assembly posture.
* Angles are degrees; masses kg; inertia kg mm^2; PCSA cm^2; material strength MPa (= MN/m^2).

Validation is done by pydantic (per-entity fields) plus :func:`check_integrity` (references
between entities and the joint tree); :func:`parse_model` turns the first problem into a one-line
:class:`~workbench.errors.WorkbenchError` naming the entity.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal, Optional

import numpy as np
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from workbench.errors import WorkbenchError, plain
from workbench.model.frames import assembly_problems

FORMAT = "workbench.model/1"
#: Largest |R^T R - I| entry accepted for the rotation part of a frame (matrices typed with
#: six decimals pass; the seed's three-decimal tables are snapped to the nearest rotation).
ROTATION_TOLERANCE = 1e-4
JOINT_TYPES = ("ball_and_socket", "hinge", "ellipsoid")
ATTACHMENT_KINDS = ("origin", "insertion", "guide")
#: OpenSim's ``quadrant`` of a wrap object: the side of its frame a path must wrap over
#: (``all``: either side, wrapping only where the straight path would cut the surface).
WRAP_QUADRANTS = ("all", "+x", "-x", "+y", "-y")
#: Material strength k of F = k * PCSA when a muscle sets none (seed: 0.7 MN/m^2).
DEFAULT_STRENGTH_MPA = 0.7
#: Widest range (mm for x, y, z; degrees for angles) a joint parameter may span and still be
#: *fixed*: a range ``max - min <= FIXED_TOLERANCE`` is empty within tolerance -- a rounding
#: residue such as ``[0, 2.5e-17]`` read off an assembly, not a degree of freedom.  Equal to the
#: assembly tolerance of :mod:`workbench.model.frames` (1e-3 mm / 1e-3 deg), the precision to which
#: stored bone frames must sit at the rest posture anyway.
FIXED_TOLERANCE = 1e-3

Matrix4 = Annotated[list[Annotated[list[float], Field(min_length=4, max_length=4)]], Field(min_length=4, max_length=4)]
Point3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Name = Annotated[str, Field(min_length=1, pattern=r"^[A-Za-z0-9_.+-]+$")]


def _inside_model_folder(value: str) -> str:
    """A file the model names stays inside the model's folder: relative, no ``..``."""
    parts = value.replace("\\", "/").split("/")
    if value.startswith("/") or (len(value) > 1 and value[1] == ":") or any(part in ("..", "") for part in parts):
        raise ValueError(f"file {value!r} must be a relative path inside the model folder (no '..', not absolute)")
    return value


#: a file named by the model, relative to ``model.json`` and confined to its folder
ModelFile = Annotated[str, Field(min_length=1), AfterValidator(_inside_model_folder)]


class _Entity(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


def rotation_problem(matrix) -> str | None:
    """Why ``matrix`` (4 x 4, row-major) is not a rigid frame, or ``None`` when it is."""
    m = np.asarray(matrix, dtype=float)
    if m.shape != (4, 4) or not np.isfinite(m).all():
        return "must be a finite 4 x 4 matrix"
    if not np.allclose(m[3], [0, 0, 0, 1], atol=1e-9):
        return f"last row must be [0, 0, 0, 1], got {m[3].tolist()}"
    rotation = m[:3, :3]
    error = float(np.abs(rotation.T @ rotation - np.eye(3)).max())
    if error > ROTATION_TOLERANCE:
        return f"rotation part is not orthonormal (|R^T R - I| = {error:.2g} > {ROTATION_TOLERANCE:g})"
    if np.linalg.det(rotation) < 0:
        return "rotation part is a reflection (determinant -1), not a rotation"
    return None


def _frame(value):
    problem = rotation_problem(value)
    if problem:
        raise ValueError(f"not a rotation frame: {problem}")
    return value


IDENTITY: list[list[float]] = np.eye(4).tolist()
#: A rigid frame: 4 x 4, row-major, rotation part orthonormal with determinant +1.
Frame = Annotated[Matrix4, AfterValidator(_frame)]


def _identity() -> list[list[float]]:
    return [row[:] for row in IDENTITY]


# ----------------------------------------------------------------------------------------------
# joints
# ----------------------------------------------------------------------------------------------
class Parameter(_Entity):
    """One joint coordinate with its range: millimetres (Cartesian) or degrees (angular).

    A parameter is *free* (a coordinate of the joint: a slider in the docks, a ``Coordinate`` in
    the OpenSim export) only when its range is wider than :data:`FIXED_TOLERANCE`; otherwise it
    is fixed at ``rest``.
    """

    name: Name
    min: float = 0.0
    max: float = 0.0
    rest: float = 0.0

    @model_validator(mode="after")
    def _ordered(self):
        if self.min > self.max:
            raise ValueError(f"parameter {self.name!r}: min {self.min:g} > max {self.max:g}")
        if not self.min <= self.rest <= self.max:
            raise ValueError(f"parameter {self.name!r}: rest {self.rest:g} outside [{self.min:g}, {self.max:g}]")
        return self

    @property
    def free(self) -> bool:
        """True when the range is not empty within :data:`FIXED_TOLERANCE` (mm or degrees)."""
        return self.max - self.min > FIXED_TOLERANCE


def _fixed(name: str) -> Parameter:
    return Parameter(name=name)


class Ellipsoid(_Entity):
    """The thorax ellipsoid of an ellipsoid (gliding contact) joint.

    Semi-axes ``a, b, c`` (mm) lie along x, y, z of the joint's reference frame, centred at its
    origin; the contact at ellipsoidal longitude ``theta`` and latitude ``phi`` (degrees) is
    ``(a cos(phi) cos(theta), b cos(phi) sin(theta), c sin(phi))``.
    """

    semi_axes_mm: Point3
    longitude: Parameter = Field(default_factory=lambda: Parameter(name="theta", min=-180, max=180))
    latitude: Parameter = Field(default_factory=lambda: Parameter(name="phi", min=-90, max=90))

    @field_validator("semi_axes_mm")
    @classmethod
    def _positive(cls, value):
        if min(value) <= 0:
            raise ValueError(f"semi-axes must be positive, got {plain(value)}")
        return value


class SinusCone(_Entity):
    """A joint sinus cone (seed ch. 7, after Engin & Tumer 1989): the elliptic cone bounding the
    direction of the moving bone's axis.

    ``frame`` (4 x 4, mm) is the cone's frame in the *reference* bone's geometric frame (the cone
    follows the reference bone): its origin is the apex (the joint centre), its z axis the cone
    axis and its x axis the direction of the long half-angle.  ``half_angles_deg`` are the half
    opening angles (degrees, each in (0, 90)) about the x (long) and y (short) directions: a
    direction ``(x, y, z)`` of the cone frame is inside when ``z > 0`` and
    ``(x / tan a)^2 + (y / tan b)^2 <= z^2``.  ``bone_axis`` is the bounded direction, a unit vector
    in the *moving* bone's geometric frame (from the joint centre towards the bone's distal joint).
    ``height_mm`` and ``basis_nodes`` only shape the drawing; ``active`` says whether inverse
    kinematics enforces the cone.  See :mod:`workbench.model.cones`.
    """

    frame: Frame = Field(default_factory=_identity)
    half_angles_deg: Annotated[list[float], Field(min_length=2, max_length=2)]
    bone_axis: Point3 = Field(default_factory=lambda: [0.0, 0.0, 1.0])
    height_mm: float = Field(40.0, gt=0)
    basis_nodes: int = Field(24, ge=3, le=360)
    active: bool = True

    @field_validator("half_angles_deg")
    @classmethod
    def _opening(cls, value):
        for angle in value:
            if not 0.0 < angle < 90.0:
                raise ValueError(f"half-angles must lie in (0, 90) degrees, got {plain(value)}")
        return value

    @field_validator("bone_axis")
    @classmethod
    def _unit(cls, value):
        norm = float(np.linalg.norm(value))
        if not np.isfinite(norm) or norm < 1e-9:
            raise ValueError(f"bone_axis must be a finite non-zero direction, got {plain(value)}")
        return (np.asarray(value, float) / norm).tolist()


class Joint(_Entity):
    """A joint between a reference bone and a moving bone (seed §2.3.3, §5.2.2).

    ``reference_frame`` is the joint's reference frame in the reference bone's geometric frame,
    ``relative_frame`` its relative frame in the moving bone's geometric frame (4 x 4, mm).  The
    joint transform (relative frame in reference frame) is ``Trans(x, y, z) @ Rot(theta, phi,
    psi)`` with the side's Euler sequence (see :func:`workbench.model.kinematics.euler_to_matrix`).
    ``translation`` holds x, y, z (mm), ``rotation`` theta (about Z), phi (X), psi (Y) in degrees.
    A hinge rotates about Z only.  An ellipsoid joint is the scapulo-thoracic gliding contact: it
    does not move its bone (the shoulder loop is opened there); its contact point follows from
    the moving bone's position and the ``ellipsoid``.
    """

    name: Name
    type: Literal["ball_and_socket", "hinge", "ellipsoid"]
    side: Literal["left", "right"] = "left"
    reference_bone: Name
    moving_bone: Name
    reference_frame: Frame = Field(default_factory=_identity)
    relative_frame: Frame = Field(default_factory=_identity)
    translation: list[Parameter] = Field(default_factory=lambda: [_fixed("x"), _fixed("y"), _fixed("z")], min_length=3, max_length=3)
    rotation: list[Parameter] = Field(default_factory=lambda: [_fixed("theta"), _fixed("phi"), _fixed("psi")], min_length=3, max_length=3)
    ellipsoid: Optional[Ellipsoid] = None
    cone: Optional[SinusCone] = None


    @model_validator(mode="after")
    def _type_rules(self):
        if self.reference_bone == self.moving_bone:
            raise ValueError(f"reference and moving bone are both {self.moving_bone!r}")
        if self.type == "hinge" and (self.rotation[1].free or self.rotation[2].free):
            raise ValueError("a hinge rotates about Z only (phi and psi must have min = max)")
        if self.cone is not None and self.type != "ball_and_socket":
            raise ValueError("only a ball-and-socket joint may have a sinus cone")
        if (self.type == "ellipsoid") != (self.ellipsoid is not None):
            raise ValueError("an ellipsoid joint needs 'ellipsoid' and only an ellipsoid joint may have one")
        names = [p.name for p in self.parameters()]
        if len(set(names)) != len(names):
            raise ValueError(f"parameter names repeat: {names}")
        return self

    def parameters(self) -> list[Parameter]:
        """Cartesian (mm), Euler (degrees) and, for ellipsoid joints, ellipsoidal (degrees)."""
        extra = [self.ellipsoid.longitude, self.ellipsoid.latitude] if self.ellipsoid else []
        return [*self.translation, *self.rotation, *extra]

    def rest(self) -> dict[str, float]:
        return {p.name: p.rest for p in self.parameters()}

    @property
    def closes_loop(self) -> bool:
        """True for the gliding contact joints where the seed opens kinematic loops."""
        return self.type == "ellipsoid"


# ----------------------------------------------------------------------------------------------
# bones
# ----------------------------------------------------------------------------------------------
class Cylinder(_Entity):
    """Homogeneous cylinder of a rigid body (seed App. A.3): axis = z of the inertial frame,
    centre of mass at its origin; radius and height in mm."""

    radius_mm: float = Field(gt=0)
    height_mm: float = Field(gt=0)


class RigidBody(_Entity):
    """Mass (kg), inertia (kg mm^2, about the centre of mass, in the inertial frame) and the
    inertial frame (4 x 4, mm) in the bone's geometric frame."""

    mass_kg: float = Field(gt=0)
    inertia_kg_mm2: Annotated[list[Annotated[list[float], Field(min_length=3, max_length=3)]], Field(min_length=3, max_length=3)]
    inertial_frame: Frame = Field(default_factory=_identity)
    cylinder: Optional[Cylinder] = None
    shared_with: list[Name] = Field(default_factory=list, description="bones sharing one equivalent body (e.g. ulna + radius)")


    @field_validator("inertia_kg_mm2")
    @classmethod
    def _inertia(cls, value):
        matrix = np.asarray(value, dtype=float)
        if not np.allclose(matrix, matrix.T, atol=1e-9 * max(1.0, np.abs(matrix).max())):
            raise ValueError("inertia matrix must be symmetric")
        if np.linalg.eigvalsh(matrix).min() < 0:
            raise ValueError("inertia matrix must be positive semi-definite")
        return value


class Bone(_Entity):
    """A bone: its mesh file (relative to the model file; vertices in the bone's geometric frame,
    mm), the geometric frame in ``O0`` at the assembly posture, and rigid-body properties."""

    name: Name
    mesh: Optional[ModelFile] = None
    frame: Frame = Field(default_factory=_identity)
    placeholder: bool = Field(False, description="mesh is stand-in geometry, not a reconstruction")
    rigid_body: Optional[RigidBody] = None



# ----------------------------------------------------------------------------------------------
# muscles
# ----------------------------------------------------------------------------------------------
class Attachment(_Entity):
    """An attachment site: triangles (face indices) of its bone's mesh and their centroid
    ``(x, y, z)`` in mm in the bone's geometric frame; empty ``triangles`` when only the point is
    known (e.g. the template before meshes are bound)."""

    name: Name
    bone: Name
    kind: Literal["origin", "insertion", "guide"]
    centroid: Point3
    triangles: list[Annotated[int, Field(ge=0)]] = Field(default_factory=list)

    @field_validator("triangles")
    @classmethod
    def _unique(cls, value):
        if len(set(value)) != len(value):
            raise ValueError("triangle indices repeat")
        return value


class WrapSurface(_Entity):
    """A wrapping surface fixed to a bone, as OpenSim's ``WrapCylinder``, ``WrapSphere`` or
    ``WrapEllipsoid``.

    ``frame`` (4 x 4, mm) is the surface's frame in the geometric frame of ``bone``: a cylinder of
    ``radius_mm`` and ``length_mm`` lies along its z axis, a sphere of ``radius_mm`` is centred at
    its origin, an ellipsoid of ``semi_axes_mm`` (its semi-axes along the frame's x, y and z, mm)
    is centred at its origin.  ``quadrant`` (OpenSim's wrap quadrant, cylinders only) restricts
    wrapping to the side of the frame's x or y axis it names; see
    :func:`workbench.model.paths.cylinder_wrap` for when a path wraps.  Action lines name the
    surfaces they wrap over (:attr:`ActionLine.wrap_surfaces`).
    """

    name: Name
    bone: Name
    type: Literal["cylinder", "sphere", "ellipsoid"] = "cylinder"
    frame: Frame = Field(default_factory=_identity)
    radius_mm: Optional[float] = Field(None, gt=0)
    length_mm: Optional[float] = Field(None, gt=0)
    semi_axes_mm: Optional[list[float]] = None
    quadrant: Literal[WRAP_QUADRANTS] = "all"
    description: str = ""

    @field_validator("semi_axes_mm")
    @classmethod
    def _semi_axes(cls, value):
        if value is not None and (len(value) != 3 or not all(np.isfinite(v) and v > 0 for v in value)):
            raise ValueError(f"must be three positive lengths (mm along the frame's x, y, z), got {list(value)}")
        return value

    @model_validator(mode="after")
    def _shape(self):
        if self.type == "ellipsoid":
            if self.semi_axes_mm is None or self.radius_mm is not None or self.length_mm is not None or self.quadrant != "all":
                raise ValueError("an ellipsoid has semi_axes_mm only and wraps on every side (no radius_mm or length_mm, quadrant 'all')")
            return self
        if self.semi_axes_mm is not None:
            raise ValueError(f"only an ellipsoid has semi_axes_mm (this surface is a {self.type})")
        if self.radius_mm is None:
            raise ValueError(f"a {self.type} needs radius_mm")
        if self.type == "cylinder" and self.length_mm is None:
            raise ValueError("a cylinder needs length_mm")
        if self.type == "sphere" and (self.length_mm is not None or self.quadrant != "all"):
            raise ValueError("a sphere has a radius only and wraps on every side (no length_mm, quadrant 'all')")
        return self


class Musculotendon(_Entity):
    """Zajac's (1989) musculotendon architecture of one action line (seed §3.3.2, Fig. 3.17).

    ``optimal_fibre_length_mm`` (mm; l_0^M, where the fibres develop F_max) and
    ``tendon_slack_length_mm`` (mm; l_0^T) left unset are derived from the line's path length at
    the rest posture, 60 % fibre / 40 % tendon (the split the OpenSim export always used; the seed
    gives no architecture).  ``pennation_deg`` (deg) is the pennation at optimal fibre length,
    ``max_contraction_velocity`` (optimal fibre lengths per second) and ``tendon_strain_at_max``
    (the tendon strain at F_max, dimensionless; Zajac's 0.033) complete the seed's parameter list."""

    optimal_fibre_length_mm: Optional[float] = Field(None, gt=0)
    tendon_slack_length_mm: Optional[float] = Field(None, ge=0)
    pennation_deg: float = Field(0.0, ge=0, lt=60)
    max_contraction_velocity: float = Field(10.0, gt=0, le=100)
    tendon_strain_at_max: float = Field(0.033, gt=0, lt=0.5)


class ActionLine(_Entity):
    """A line of action (seed §5.2.3): ordered attachments from origin through guides to
    insertion, mass (kg), activation (0..1) and physiological cross-section area (cm^2);
    ``wrap_surfaces`` names the wrapping surfaces its path wraps over, applied in that order;
    ``musculotendon`` its Zajac architecture (:class:`Musculotendon`; unset: the defaults)."""

    name: Name
    attachments: list[Name] = Field(min_length=2)
    wrap_surfaces: list[Name] = Field(default_factory=list)
    pcsa_cm2: Optional[float] = Field(None, gt=0)
    mass_kg: Optional[float] = Field(None, gt=0)
    activation: float = Field(0.0, ge=0, le=1)
    musculotendon: Optional[Musculotendon] = None


class Muscle(_Entity):
    """A muscle: its action lines and the material strength (MPa = MN/m^2) common to them."""

    name: Name
    action_lines: list[Name]
    material_strength_mpa: Optional[float] = Field(None, gt=0)

    @field_validator("action_lines")
    @classmethod
    def _some(cls, value):
        if not value:
            raise ValueError("a muscle needs at least one action line")
        return value

    @property
    def strength_mpa(self) -> float:
        return self.material_strength_mpa or DEFAULT_STRENGTH_MPA


class Skin(_Entity):
    """Skin (seed §5.2.5): outer and inner reconstructed surfaces (files relative to the model);
    the outer PLY carries the per-vertex ``thickness`` (mm) attribute; ``thickness_mm`` its
    summary (mean/min/max)."""

    name: Name = "skin"
    outer: ModelFile
    inner: Optional[ModelFile] = None
    thickness_mm: dict[str, float] = Field(default_factory=dict)


# ----------------------------------------------------------------------------------------------
# the model
# ----------------------------------------------------------------------------------------------
class Model(_Entity):
    """A whole topological model (``"format": "workbench.model/1"``); see the module docstring."""

    format: Literal["workbench.model/1"] = FORMAT
    name: str = "model"
    frame: Literal["O0"] = "O0"
    units: dict[str, str] = Field(
        default_factory=lambda: {"length": "mm", "angle": "deg", "mass": "kg", "inertia": "kg mm^2", "pcsa": "cm^2", "strength": "MPa"}
    )
    source: dict = Field(default_factory=dict, description="provenance (free form)")
    bones: list[Bone] = Field(default_factory=list)
    joints: list[Joint] = Field(default_factory=list)
    attachments: list[Attachment] = Field(default_factory=list)
    action_lines: list[ActionLine] = Field(default_factory=list)
    muscles: list[Muscle] = Field(default_factory=list)
    skins: list[Skin] = Field(default_factory=list)
    wrap_surfaces: list[WrapSurface] = Field(default_factory=list)

    # lookups -------------------------------------------------------------------------------
    def bone(self, name: str) -> Bone:
        return _find(self.bones, name, "bone")

    def joint(self, name: str) -> Joint:
        return _find(self.joints, name, "joint")

    def attachment(self, name: str) -> Attachment:
        return _find(self.attachments, name, "attachment")

    def action_line(self, name: str) -> ActionLine:
        return _find(self.action_lines, name, "action line")

    def muscle(self, name: str) -> Muscle:
        return _find(self.muscles, name, "muscle")

    def wrap_surface(self, name: str) -> WrapSurface:
        return _find(self.wrap_surfaces, name, "wrap surface")

    def lines_over(self, surface: str) -> list[str]:
        """The action lines that wrap over wrapping surface ``surface``."""
        return [line.name for line in self.action_lines if surface in line.wrap_surfaces]

    def muscle_of(self, action_line: str) -> Muscle:
        return next(m for m in self.muscles if action_line in m.action_lines)

    def tree_joints(self) -> list[Joint]:
        """The joints that move bones, parents before children (ellipsoid joints excluded)."""
        return _tree_order(self)

    def to_json(self) -> dict:
        """The document; empty ``wrap_surfaces`` lists, unset ``musculotendon`` entries and a wrap
        surface's unset ``radius_mm`` / ``semi_axes_mm`` are left out, so a model without them
        reads and writes as it did before they existed."""
        data = self.model_dump(mode="json")
        for entry in (data, *data["action_lines"]):
            if not entry["wrap_surfaces"]:
                del entry["wrap_surfaces"]
        for entry in data["action_lines"]:
            if entry["musculotendon"] is None:
                del entry["musculotendon"]
        for entry in data["joints"]:
            if entry["cone"] is None:
                del entry["cone"]
        for entry in data.get("wrap_surfaces", []):
            for key in ("radius_mm", "semi_axes_mm"):
                if entry[key] is None:
                    del entry[key]
        return data


def _find(items, name, what):
    for item in items:
        if item.name == name:
            return item
    raise WorkbenchError(f"no {what} named {name!r}")


# ----------------------------------------------------------------------------------------------
# referential integrity
# ----------------------------------------------------------------------------------------------
def check_integrity(model: Model) -> None:
    """Raise a one-line :class:`WorkbenchError` for the first broken relation between entities."""
    for items, what in ((model.bones, "bone"), (model.joints, "joint"), (model.attachments, "attachment"),
                        (model.action_lines, "action line"), (model.muscles, "muscle"), (model.skins, "skin"),
                        (model.wrap_surfaces, "wrap surface")):
        seen = set()
        for item in items:
            if item.name in seen:
                raise WorkbenchError(f"{what} {item.name!r}: defined twice")
            seen.add(item.name)
    bones = {b.name for b in model.bones}
    for joint in model.joints:
        for role in ("reference_bone", "moving_bone"):
            if getattr(joint, role) not in bones:
                raise WorkbenchError(f"joint {joint.name!r}: {role} {getattr(joint, role)!r} is not a bone of the model")
    for attachment in model.attachments:
        if attachment.bone not in bones:
            raise WorkbenchError(f"attachment {attachment.name!r}: bone {attachment.bone!r} is not a bone of the model")
    for surface in model.wrap_surfaces:
        if surface.bone not in bones:
            raise WorkbenchError(f"wrap surface {surface.name!r}: bone {surface.bone!r} is not a bone of the model")
    _check_action_lines(model)
    _check_muscles(model)
    _tree_order(model)
    problems = assembly_problems(model)
    if problems:
        raise WorkbenchError(problems[0])


def _check_action_lines(model: Model) -> None:
    attachments = {a.name: a for a in model.attachments}
    for line in model.action_lines:
        for name in line.attachments:
            if name not in attachments:
                raise WorkbenchError(f"action line {line.name!r}: attachment {name!r} does not exist")
        if len(set(line.attachments)) != len(line.attachments):
            raise WorkbenchError(f"action line {line.name!r}: an attachment appears twice")
        surfaces = {s.name for s in model.wrap_surfaces}
        for name in line.wrap_surfaces:
            if name not in surfaces:
                raise WorkbenchError(f"action line {line.name!r}: wrap surface {name!r} does not exist")
        if len(set(line.wrap_surfaces)) != len(line.wrap_surfaces):
            raise WorkbenchError(f"action line {line.name!r}: a wrap surface appears twice")
        kinds = [attachments[name].kind for name in line.attachments]
        if kinds[0] != "origin" or kinds[-1] != "insertion" or any(k != "guide" for k in kinds[1:-1]):
            raise WorkbenchError(f"action line {line.name!r}: needs origin, guides..., insertion in order, got {', '.join(kinds)}")


def _check_muscles(model: Model) -> None:
    lines = {line.name for line in model.action_lines}
    owner: dict[str, str] = {}
    for muscle in model.muscles:
        for name in muscle.action_lines:
            if name not in lines:
                raise WorkbenchError(f"muscle {muscle.name!r}: action line {name!r} does not exist")
            if name in owner:
                raise WorkbenchError(f"muscle {muscle.name!r}: action line {name!r} already belongs to muscle {owner[name]!r}")
            owner[name] = muscle.name
    for line in model.action_lines:
        if line.name not in owner:
            raise WorkbenchError(f"action line {line.name!r}: belongs to no muscle")


def _tree_order(model: Model) -> list[Joint]:
    """Tree joints parents-first; error if a bone has two moving joints or the joints cycle.

    Bones no joint moves are fixed in ``O0`` (the ground): with the ground as one node and the
    loop-closing ellipsoid joints removed, the joint graph must be a tree.
    """
    tree = [j for j in model.joints if not j.closes_loop]
    mover: dict[str, Joint] = {}
    for joint in tree:
        if joint.moving_bone in mover:
            raise WorkbenchError(
                f"joint {joint.name!r}: bone {joint.moving_bone!r} is already moved by joint {mover[joint.moving_bone].name!r} "
                "(the joint graph must be a tree once the loop is opened at the ellipsoid joint)"
            )
        mover[joint.moving_bone] = joint
    ordered: list[Joint] = []
    placed: set[str] = set()
    for joint in tree:
        chain, bone = [], joint.moving_bone
        while bone in mover and mover[bone].name not in placed:
            if mover[bone] in chain:
                loop = " -> ".join(j.name for j in chain)
                raise WorkbenchError(f"joint {joint.name!r}: the joints form a closed loop ({loop}); open it with an ellipsoid joint")
            chain.append(mover[bone])
            bone = mover[bone].reference_bone
        for link in reversed(chain):
            ordered.append(link)
            placed.add(link.name)
    return ordered


# ----------------------------------------------------------------------------------------------
# documents
# ----------------------------------------------------------------------------------------------
def parse_model(data: dict, *, source: str | Path | None = None) -> Model:
    """Validate a model document; one-line :class:`WorkbenchError` naming the entity."""
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        found = data.get("format") if isinstance(data, dict) else None
        raise WorkbenchError(f"not a {FORMAT} document (format is {found!r})", source=source)
    try:
        model = Model.model_validate(data)
    except ValidationError as exc:
        error = exc.errors()[0]
        message = error["msg"].removeprefix("Value error, ")
        raise WorkbenchError(f"{_entity_location(data, error['loc'])}: {message}", source=source) from None
    try:
        check_integrity(model)
    except WorkbenchError as exc:
        raise WorkbenchError(str(exc), source=source) from None
    return model


_SINGULAR = {"bones": "bone", "joints": "joint", "attachments": "attachment", "action_lines": "action line", "muscles": "muscle", "skins": "skin",
             "wrap_surfaces": "wrap surface"}


def _entity_location(data: dict, loc: tuple) -> str:
    """``('joints', 2, 'reference_frame')`` -> ``joint 'GH': reference_frame``."""
    if len(loc) >= 2 and loc[0] in _SINGULAR and isinstance(loc[1], int):
        entries = data.get(loc[0]) or []
        entry = entries[loc[1]] if loc[1] < len(entries) else None
        name = entry.get("name") if isinstance(entry, dict) else None
        label = f"{_SINGULAR[loc[0]]} {name!r}" if name else f"{loc[0]}[{loc[1]}]"
        rest = ".".join(str(part) for part in loc[2:])
        return f"{label}: {rest}" if rest else label
    return ".".join(str(part) for part in loc) or "model"


def load_model(path: str | Path, *, check_meshes: bool = True) -> Model:
    """Read and validate ``model.json``; with ``check_meshes`` also check that every mesh file
    exists and that attachment triangle indices fit their bone's mesh."""
    from workbench.io import read_json

    path = Path(path)
    model = parse_model(read_json(path), source=path)
    if check_meshes:
        _check_mesh_files(model, path.parent, source=path)
    return model


#: Largest distance (mm) between a stored attachment centroid and its triangles' centroid.
CENTROID_TOLERANCE_MM = 1e-3


def _check_mesh_files(model: Model, folder: Path, *, source) -> None:
    """Mesh files exist; attachment triangles exist on their bone's mesh and their area-weighted
    centroid is the stored one."""
    from workbench.surfaces.mesh import read_mesh
    from workbench.model.geometry import attachment_centroid

    meshes = {}
    for bone in model.bones:
        if bone.mesh is None:
            continue
        file = folder / bone.mesh
        if not file.is_file():
            raise WorkbenchError(f"bone {bone.name!r}: mesh file {bone.mesh!r} not found beside the model", source=source)
        meshes[bone.name] = read_mesh(file)
    for skin in model.skins:
        for role in ("outer", "inner"):
            name = getattr(skin, role)
            if name is not None and not (folder / name).is_file():
                raise WorkbenchError(f"skin {skin.name!r}: {role} surface {name!r} not found beside the model", source=source)
    for attachment in model.attachments:
        if not attachment.triangles:
            continue
        mesh = meshes.get(attachment.bone)
        if mesh is None:
            raise WorkbenchError(f"attachment {attachment.name!r}: has triangles but bone {attachment.bone!r} has no mesh", source=source)
        if max(attachment.triangles) >= len(mesh.faces):
            raise WorkbenchError(
                f"attachment {attachment.name!r}: triangle {max(attachment.triangles)} does not exist "
                f"(bone {attachment.bone!r} has {len(mesh.faces)})", source=source)
        offset = float(np.linalg.norm(attachment_centroid(mesh, attachment.triangles) - np.asarray(attachment.centroid)))
        if offset > CENTROID_TOLERANCE_MM:
            raise WorkbenchError(f"attachment {attachment.name!r}: centroid is {offset:.3g} mm from the centroid of its triangles", source=source)


def referenced_files(model: Model) -> list[str]:
    """Every file the model names (bone meshes, skin surfaces), relative to the model file."""
    files = [b.mesh for b in model.bones if b.mesh is not None]
    files += [name for skin in model.skins for name in (skin.outer, skin.inner) if name is not None]
    return files


def save_model(model: Model, path: str | Path, *, meshes: dict | None = None, copy_from: str | Path | None = None) -> Path:
    """Validate, then write ``meshes`` (file name -> trimesh, vertices in mm) beside ``path``,
    copy the other referenced files from the folder ``copy_from`` (when the model moves to a
    new folder) and write the model document -- every file atomically, nothing at all when
    validation fails."""
    import shutil

    from workbench.io import atomic_path, write_json
    from workbench.surfaces.mesh import write_mesh

    path = Path(path)
    model = parse_model(model.to_json(), source=path)
    meshes = dict(meshes or {})
    for name in meshes:
        try:
            _inside_model_folder(name)
        except ValueError as exc:
            raise WorkbenchError(str(exc), source=path) from None
    if copy_from is not None:
        for name in referenced_files(model):
            source, target = Path(copy_from) / name, path.parent / name
            if name in meshes or (target.exists() and target.resolve() == source.resolve()):
                continue
            if not source.is_file():
                raise WorkbenchError(f"file {name!r} named by the model is missing", source=Path(copy_from))
            with atomic_path(target) as tmp:
                shutil.copyfile(source, tmp)
    for name, mesh in meshes.items():
        write_mesh(mesh, path.parent / name)
    _check_mesh_files(model, path.parent, source=path)
    return write_json(path, model.to_json())
