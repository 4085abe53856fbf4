"""The rigid-body editor's state, independent of any GUI (the napari dock in
:mod:`workbench_rigid_bodies.napari` only wires controls to it): a bone's homogeneous cylinder
(fitted to its mesh, or the one the model stores), its mass from a density or given directly,
the rigid body written into the model.

Conventions: a bone's mesh, its cylinder frame and its inertial frame are in the bone's
geometric frame (4 x 4, mm; z of the cylinder frame along the axis, origin at the centre of
mass); mass kg, density kg/m^3, volume mm^3, inertia kg mm^2 about the centre of mass in the
inertial frame (the model's units).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np

from workbench.errors import WorkbenchError
from workbench.model.editing import ModelEditor
from workbench.model.entities import RigidBody
from workbench_rigid_bodies import bone_mesh, cylinder_body, cylinder_volume_mm3, fit_cylinder, mass_from_density, set_body


class Cylinder(NamedTuple):
    """A homogeneous cylinder of a bone: ``frame`` (4 x 4, mm, the bone's geometric frame; z
    the axis, origin the centre), ``radius_mm``, ``height_mm``."""

    frame: np.ndarray
    radius_mm: float
    height_mm: float

    @property
    def volume_mm3(self) -> float:
        return cylinder_volume_mm3(self.radius_mm, self.height_mm)


@dataclass
class RigidBodyEditor(ModelEditor):
    """A model open for rigid-body editing; ``fits`` holds the cylinders fitted so far (bone ->
    :class:`Cylinder`), which take the place of the stored ones until a body is set."""

    fits: dict[str, Cylinder] = field(default_factory=dict)

    def bones(self) -> list[str]:
        """Bones with a mesh (those a cylinder can be fitted to)."""
        return [b.name for b in self.model.bones if b.mesh is not None]

    def fit(self, bone: str) -> Cylinder:
        """Fit the smallest enclosing cylinder to ``bone``'s mesh (:func:`fit_cylinder`) and keep it."""
        self.fits[bone] = Cylinder(*fit_cylinder(bone_mesh(self.model, self.model_dir, bone)))
        return self.fits[bone]

    def cylinder(self, bone: str) -> Cylinder | None:
        """``bone``'s cylinder: the one fitted last, else the one its rigid body stores (its
        inertial frame), else ``None``."""
        if bone in self.fits:
            return self.fits[bone]
        body = self.model.bone(bone).rigid_body
        if body is None or body.cylinder is None:
            return None
        return Cylinder(np.asarray(body.inertial_frame, float), body.cylinder.radius_mm, body.cylinder.height_mm)

    def body(self, bone: str, amount: float, given: Literal["density", "mass"]) -> RigidBody:
        """The homogeneous-cylinder body of ``bone`` with mass ``amount`` kg (``given="mass"``)
        or density ``amount`` kg/m^3 (``given="density"``: mass = density x cylinder volume)."""
        cylinder = self.cylinder(bone)
        if cylinder is None:
            raise WorkbenchError(f"bone {bone!r} has no cylinder yet: fit one first")
        if given not in ("density", "mass"):
            raise WorkbenchError(f"give a density or a mass, not {given!r}")
        mass = amount if given == "mass" else mass_from_density(amount, cylinder.volume_mm3)
        if not mass > 0:
            raise WorkbenchError(f"the mass must be positive, got {mass!r} kg")
        return cylinder_body(mass_kg=mass, radius_mm=cylinder.radius_mm, height_mm=cylinder.height_mm, frame=cylinder.frame)

    def set(self, bone: str, amount: float, given: Literal["density", "mass"]) -> RigidBody:
        """Write :meth:`body` into the model (it no longer shares a cylinder with other bones)."""
        body = self.body(bone, amount, given)
        self.model = set_body(self.model, bone, body)
        self.fits.pop(bone, None)
        return body

