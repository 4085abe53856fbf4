"""The muscle editor's state, independent of any GUI: attachments brushed on bone surfaces,
action lines from ordered attachments, muscles (headless, testable; the napari dock widget in
:mod:`workbench_muscles.napari` only wires controls to it).

Brush points are ``(x, y, z)`` mm in ``O0`` at the model's assembly posture (what the 3-D view
shows before any joint moves); attachments store bone-frame centroids.  :meth:`MuscleEditor.pick`
turns a click into such a point on a bone surface (:func:`workbench.model.picking.pick_surface`):
the first surface along the view ray in a 3-D view, the nearest surface point in a 2-D slice view.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from workbench.model import kinematics as kin
from workbench.model.editing import ModelEditor
from workbench.model.geometry import frame_from_axis
from workbench.model.picking import pick_surface
from workbench_muscles import add_action_line, add_attachment, add_muscle, add_wrap_surface, bone_mesh, select_triangles


@dataclass
class MuscleEditor(ModelEditor):
    """A model open for muscle editing (bone meshes read once, on first use)."""

    meshes: dict = field(default_factory=dict)

    def mesh(self, bone: str):
        if bone not in self.meshes:
            self.meshes[bone] = bone_mesh(self.model, self.model_dir, bone)
        return self.meshes[bone]

    def brush(self, bone: str, point_o0, *, radius_mm: float = 2.0) -> np.ndarray:
        """Triangles of ``bone`` within ``radius_mm`` of the surface point nearest ``point_o0``."""
        local = (kin.inverse(self.model.bone(bone).frame) @ np.append(np.asarray(point_o0, float), 1.0))[:3]
        return select_triangles(self.mesh(bone), centre_mm=local, radius_mm=radius_mm)

    def brush_all(self, bone: str, points_o0, *, radius_mm: float = 2.0) -> np.ndarray:
        """The union of :meth:`brush` over ``points_o0`` (``(n, 3)`` mm, ``O0``): the triangles a
        stroke of brush clicks selects."""
        selected = [self.brush(bone, point, radius_mm=radius_mm) for point in np.asarray(points_o0, float).reshape(-1, 3)]
        return np.unique(np.concatenate(selected)).astype(int) if selected else np.empty(0, int)

    def pick(self, point_o0, direction_o0=None, *, bones=None) -> tuple[str, np.ndarray] | None:
        """The bone and the point on its surface (``(x, y, z)`` mm, ``O0`` at the assembly
        posture) that a click at ``point_o0`` shows, or ``None`` when it shows no bone.

        Parameters
        ----------
        point_o0 : 3 floats
            The click in ``O0`` (mm): in a 3-D view any point of the view ray through the clicked
            pixel (napari's ``event.position``), in a 2-D slice view the point on the slice plane.
        direction_o0 : 3 floats, optional
            3-D view: the view direction (from the camera into the scene, ``O0``); the pick is the
            first bone surface the whole line through ``point_o0`` meets from the camera's side.
            ``None`` (2-D slice view): the bone surface point nearest ``point_o0``, exact when the
            click lies on the surface's cut through the slice.
        bones : list of str, optional
            The bones that can be picked (default: every bone with a mesh), e.g. the visible ones.
        """
        names = [b.name for b in self.model.bones if b.mesh is not None] if bones is None else list(bones)
        hit = pick_surface({n: self.mesh(n) for n in names}, {n: self.model.bone(n).frame for n in names}, point_o0, direction_o0)
        return None if hit is None else (hit.bone, hit.point)

    def add_attachment(self, *, name: str, bone: str, kind: str, point_o0=None, triangles=None, radius_mm: float = 2.0) -> None:
        """Add (or replace) an attachment from ``triangles`` or a brush at ``point_o0``."""
        if triangles is None:
            triangles = self.brush(bone, point_o0, radius_mm=radius_mm)
        self.model = add_attachment(self.model, name=name, bone=bone, kind=kind, triangles=triangles, mesh=self.mesh(bone))

    def add_action_line(self, **line) -> None:
        """See :func:`workbench_muscles.add_action_line`."""
        self.model = add_action_line(self.model, **line)

    def add_muscle(self, **muscle) -> None:
        """See :func:`workbench_muscles.add_muscle`."""
        self.model = add_muscle(self.model, **muscle)

    def add_wrap_surface(self, *, name: str, bone: str, point_o0, axis_joint: str | None = None, **surface) -> None:
        """Add (or replace) a wrapping surface on ``bone`` centred at ``point_o0`` (mm, ``O0`` at
        the assembly posture), a cylinder's axis (an ellipsoid's z semi-axis) along the z axis of
        joint ``axis_joint``'s reference frame (a hinge's axis) and its x axis (which the quadrant
        names) along that frame's x; see :func:`workbench_muscles.add_wrap_surface`."""
        posture = kin.forward_kinematics(self.model)
        axes = posture.reference[axis_joint][:3, :3] if axis_joint else np.eye(3)
        frame = kin.inverse(posture.bones[bone]) @ frame_from_axis(np.asarray(point_o0, float), axes[:, 2], x_hint=axes[:, 0])
        self.model = add_wrap_surface(self.model, name=name, bone=bone, frame=frame, **surface)

