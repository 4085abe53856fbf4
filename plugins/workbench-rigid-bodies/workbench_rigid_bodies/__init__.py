"""Rigid-bodies plugin: homogeneous cylinders fitted to bones, mass and inertia (seed §2.3.4,
§5.2.4, Appendix A.3).

* :func:`fit_cylinder` -- the smallest cylinder enclosing a bone mesh (trimesh's
  ``minimum_cylinder``): axis = z of the returned frame, origin at the cylinder centre (mm, in the
  mesh's frame).
* :func:`cylinder_body` -- mass (kg), centre-of-mass frame and inertia (kg mm^2) of a homogeneous
  cylinder: ``I_x = I_y = m (r^2/4 + h^2/12)``, ``I_z = m r^2 / 2`` (eq. A.3.8).
* :func:`hand_forearm_cylinder` -- the hand-forearm equivalent cylinder (eq. 2.7-2.9, A.3.10).
  Its length uses the centre-of-mass condition of eq. A.3.6, ``m l / 2 = l2 (m3 + m2/2) + m3
  l3/2``; the printed eq. 2.8, ``l = l2 (1 + m3/m)``, drops the hand-length term ``m3 l3 / m``
  (it gives 350 mm instead of the 382.5 mm of the seed's Table 1; the condition gives 382.53 mm).
* :func:`share_cylinder` -- split one equivalent cylinder into equal shares over several bones
  (the seed's ulna/radius split).
* :func:`cylinder_volume_mm3`, :func:`mass_from_density`, :func:`density_from_mass` -- a
  homogeneous body's mass (kg) from its density (kg/m^3) and volume (mm^3), and back.
* :func:`set_body` -- one bone's rigid body replaced (the bones it shared a cylinder with no
  longer name it).

The napari dock (*Rigid bodies*, :mod:`workbench_rigid_bodies.napari`) edits a model through
:class:`workbench_rigid_bodies.editor.RigidBodyEditor`.

Steps (entry point ``workbench_rigid_bodies:STEPS``): ``rigid_bodies.cylinder``,
``rigid_bodies.hand_forearm``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from workbench.errors import WorkbenchError
from workbench.model.editing import MODEL_ARTEFACT, run_model_edit
from workbench.model.entities import Model, RigidBody, parse_model
from workbench.model.geometry import cylinder_inertia
from workbench.plugins import FunctionStep

__version__ = "0.1.0"


def fit_cylinder(mesh) -> tuple[np.ndarray, float, float]:
    """``(frame, radius_mm, height_mm)`` of the minimum enclosing cylinder of ``mesh`` (mm):
    ``frame`` (4 x 4, mesh frame) has z along the axis and its origin at the cylinder centre."""
    import trimesh

    fitted = trimesh.bounds.minimum_cylinder(mesh)
    return np.asarray(fitted["transform"], float), float(fitted["radius"]), float(fitted["height"])


def cylinder_body(*, mass_kg: float, radius_mm: float, height_mm: float, frame, shared_with=()) -> RigidBody:
    """A homogeneous-cylinder rigid body; ``frame`` is its centre-of-mass frame (z = axis) in
    the bone's geometric frame (4 x 4, mm)."""
    return RigidBody(
        mass_kg=mass_kg,
        inertia_kg_mm2=cylinder_inertia(mass_kg, radius_mm, height_mm).tolist(),
        inertial_frame=np.asarray(frame, float).tolist(),
        cylinder={"radius_mm": radius_mm, "height_mm": height_mm},
        shared_with=list(shared_with),
    )


#: mm^3 per m^3
MM3_PER_M3 = 1e9


def cylinder_volume_mm3(radius_mm: float, height_mm: float) -> float:
    """Volume (mm^3) of a cylinder: ``pi r^2 h``."""
    return float(np.pi * radius_mm**2 * height_mm)


def mass_from_density(density_kg_m3: float, volume_mm3: float) -> float:
    """Mass (kg) of ``volume_mm3`` (mm^3) filled homogeneously at ``density_kg_m3`` (kg/m^3)."""
    if not (density_kg_m3 > 0 and volume_mm3 > 0):
        raise WorkbenchError(f"density ({density_kg_m3!r} kg/m^3) and volume ({volume_mm3!r} mm^3) must be positive")
    return float(density_kg_m3 * volume_mm3 / MM3_PER_M3)


def density_from_mass(mass_kg: float, volume_mm3: float) -> float:
    """Density (kg/m^3) of ``mass_kg`` (kg) spread homogeneously over ``volume_mm3`` (mm^3)."""
    if not (mass_kg > 0 and volume_mm3 > 0):
        raise WorkbenchError(f"mass ({mass_kg!r} kg) and volume ({volume_mm3!r} mm^3) must be positive")
    return float(mass_kg / volume_mm3 * MM3_PER_M3)


def hand_forearm_cylinder(*, forearm_mass_kg: float, forearm_length_mm: float, forearm_radius_mm: float,
                          hand_mass_kg: float, hand_length_mm: float, hand_radius_mm: float) -> tuple[float, float, float]:
    """Mass (kg), length (mm) and radius (mm) of the cylinder equivalent to the forearm (2) with
    the hand (3) as its rigid prolongation (seed eq. 2.7, A.3.6, 2.9; see the module doc)."""
    m2, l2, r2 = forearm_mass_kg, forearm_length_mm, forearm_radius_mm
    m3, l3, r3 = hand_mass_kg, hand_length_mm, hand_radius_mm
    mass = m2 + m3  # eq. 2.7
    length = (l2 * (m2 + 2 * m3) + m3 * l3) / mass  # centre of mass, eq. A.3.6
    # eq. 2.9: equal inertia about the elbow O2, m (r^2/4 + l^2/3) = I2/O2 + I3/O2
    squared = m2 / mass * (r2**2 + 4 / 3 * l2**2) - 4 / 3 * length**2 + m3 / mass * (r3**2 + l3**2 / 3 + (2 * l2 + l3) ** 2)
    if squared <= 0:
        raise WorkbenchError(f"no equivalent cylinder for these segments (radius^2 = {squared:.3g} mm^2)")
    return mass, length, float(np.sqrt(squared))


def bone_mesh(model: Model, model_dir, bone: str):
    """The bone's mesh (vertices mm in its geometric frame), read from beside the model."""
    from workbench.surfaces.mesh import read_mesh

    entry = model.bone(bone)
    if entry.mesh is None:
        raise WorkbenchError(f"bone {bone!r} has no mesh to fit a cylinder to")
    return read_mesh(Path(model_dir) / entry.mesh)


def _with_bodies(model: Model, bodies: dict[str, RigidBody]) -> Model:
    data = model.to_json()
    for bone in data["bones"]:
        if bone["name"] in bodies:
            bone["rigid_body"] = bodies[bone["name"]].model_dump(mode="json")
    return parse_model(data)


def set_body(model: Model, bone: str, body: RigidBody) -> Model:
    """A copy of ``model`` whose ``bone`` carries ``body``; bones that shared an equivalent
    body with ``bone`` and are not named in ``body.shared_with`` drop ``bone`` from their
    ``shared_with`` (their own share is left as it was)."""
    model.bone(bone)
    bodies = {bone: body}
    for other in model.bones:
        stale = other.rigid_body is not None and bone in other.rigid_body.shared_with and other.name not in body.shared_with
        if stale and other.name != bone:
            bodies[other.name] = other.rigid_body.model_copy(update={"shared_with": [b for b in other.rigid_body.shared_with if b != bone]})
    return _with_bodies(model, bodies)


def assign_cylinder(model: Model, *, bone: str, mass_kg: float, mesh, radius_mm: Optional[float] = None,
                    height_mm: Optional[float] = None) -> Model:
    """A copy of ``model`` whose ``bone`` carries the cylinder fitted to ``mesh`` (bone frame,
    mm) with ``mass_kg``; ``radius_mm`` / ``height_mm`` override the fit (the seed adjusted
    them to biomechanical data)."""
    frame, radius, height = fit_cylinder(mesh)
    body = cylinder_body(mass_kg=mass_kg, radius_mm=radius_mm or radius, height_mm=height_mm or height, frame=frame)
    return _with_bodies(model, {bone: body})


def share_cylinder(model: Model, *, meshes: dict, mass_kg: float, radius_mm: float, height_mm: float) -> Model:
    """Split one cylinder (total ``mass_kg``) into equal shares on the bones of ``meshes``
    (bone -> mesh in its frame): each gets ``mass_kg / n`` with the same radius and height,
    centred on its own fitted cylinder's axis, and names the others in ``shared_with``."""
    if len(meshes) < 2:
        raise WorkbenchError("sharing a cylinder needs at least two bones")
    share = mass_kg / len(meshes)
    bodies = {}
    for bone, mesh in meshes.items():
        frame, _, _ = fit_cylinder(mesh)
        bodies[bone] = cylinder_body(mass_kg=share, radius_mm=radius_mm, height_mm=height_mm, frame=frame,
                                     shared_with=[b for b in meshes if b != bone])
    return _with_bodies(model, bodies)


# ----------------------------------------------------------------------------------------------
# steps
# ----------------------------------------------------------------------------------------------
class CylinderParameters(BaseModel):
    """``rigid_bodies.cylinder``: bone, mass kg; radius / height mm override the fit."""

    model_config = ConfigDict(extra="forbid")
    bone: str
    mass_kg: float = Field(gt=0)
    radius_mm: Optional[float] = Field(None, gt=0)
    height_mm: Optional[float] = Field(None, gt=0)


class HandForearmParameters(BaseModel):
    """``rigid_bodies.hand_forearm``: forearm and hand segments (kg, mm), shared by ``bones``;
    defaults are the seed's Table 1."""

    model_config = ConfigDict(extra="forbid")
    bones: list[str] = Field(default_factory=lambda: ["ulna", "radius"])
    forearm_mass_kg: float = Field(1.12, gt=0)
    forearm_length_mm: float = Field(271.3, gt=0)
    forearm_radius_mm: float = Field(25.35, gt=0)
    hand_mass_kg: float = Field(0.46, gt=0)
    hand_length_mm: float = Field(110.73, gt=0)
    hand_radius_mm: float = Field(24.67, gt=0)


def _cylinder_edit(model, model_dir, p: CylinderParameters):
    mesh = bone_mesh(model, model_dir, p.bone)
    return assign_cylinder(model, bone=p.bone, mass_kg=p.mass_kg, mesh=mesh, radius_mm=p.radius_mm, height_mm=p.height_mm), {}


def _hand_forearm_edit(model, model_dir, p: HandForearmParameters):
    mass, length, radius = hand_forearm_cylinder(**p.model_dump(exclude={"bones"}))
    meshes = {bone: bone_mesh(model, model_dir, bone) for bone in p.bones}
    return share_cylinder(model, meshes=meshes, mass_kg=mass, radius_mm=radius, height_mm=length), {}


STEPS = [
    FunctionStep("rigid_bodies.cylinder", lambda c, p: run_model_edit(c, p, _cylinder_edit), CylinderParameters,
                 reads=(MODEL_ARTEFACT,), writes=(MODEL_ARTEFACT,), version=__version__,
                 summary="fit a homogeneous cylinder to a bone mesh: mass, inertia, inertial frame"),
    FunctionStep("rigid_bodies.hand_forearm", lambda c, p: run_model_edit(c, p, _hand_forearm_edit), HandForearmParameters,
                 reads=(MODEL_ARTEFACT,), writes=(MODEL_ARTEFACT,), version=__version__,
                 summary="hand-forearm equivalent cylinder (eq. 2.7-2.9) split equally between ulna and radius"),
]
