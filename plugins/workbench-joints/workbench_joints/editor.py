"""The joint editor's state, independent of any GUI: the model being edited, the pose the
sliders show, the joint being built by hand (its reference and relative frames and the surface
patch brushed for a fit), and the edits the buttons make (headless, testable; the napari dock
widget in :mod:`workbench_joints.napari` only wires controls to it).

Angles are degrees, lengths mm.  Points, normals and frames (4 x 4, column vectors) are
``(x, y, z)`` in ``O0`` at the model's *assembly* posture -- where a joint's frames are placed
(:func:`workbench_joints.create_joint`) -- unless a method says it takes the posture the
viewer shows.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from workbench.errors import WorkbenchError
from workbench.model import kinematics as kin
from workbench.model.editing import ModelEditor
from workbench.model.geometry import centre_on_axis, surface_patch
from workbench.model.picking import SurfacePick, pick_surface
from workbench_joints import align_to, centre_on_sphere, create_joint, frame_on_surface, permute_axes, rotate_frame, set_limits

#: the two frames of a joint: on the reference bone (drawn blue) and on the moving bone (pink)
FRAMES = ("reference", "relative")
#: a fitted sphere or cylinder whose radius exceeds this many times the patch's extent is refused
#: (a flat patch: the fit's centre would lie far off in the bone's surroundings)
FLAT_PATCH_RATIO = 20.0
#: the rotation parameters a new joint of each type moves (the others are fixed at 0)
ROTATIONS = {"ball_and_socket": ("theta", "phi", "psi"), "hinge": ("theta",), "ellipsoid": ()}


@dataclass
class Draft:
    """A joint being built: its frames (``None`` until placed; the relative frame coincides with
    the reference until it is placed or edited itself), whether each frame's z axis was chosen
    (a hinge turns about it), and the brushed patch (bone, triangles) the fits use."""

    frames: dict = field(default_factory=lambda: dict.fromkeys(FRAMES))
    axis_chosen: dict = field(default_factory=lambda: dict.fromkeys(FRAMES, False))
    patch_bone: str | None = None
    patch: np.ndarray = field(default_factory=lambda: np.empty(0, int))


@dataclass
class JointEditor(ModelEditor):
    """A model open for joint editing; ``pose`` holds the slider values (joint -> parameter ->
    value), ``draft`` the joint being built by hand."""

    pose: dict[str, dict[str, float]] = field(default_factory=dict)
    draft: Draft = field(default_factory=Draft)
    meshes: dict = field(default_factory=dict)

    def posture(self) -> kin.Posture:
        return kin.forward_kinematics(self.model, self.pose)

    def parameters(self, joint: str) -> list[str]:
        """The free parameters of ``joint`` (those a slider can move)."""
        return [p.name for p in self.model.joint(joint).parameters() if p.free]

    def value(self, joint: str, parameter: str) -> float:
        return self.pose.get(joint, {}).get(parameter, self.model.joint(joint).rest()[parameter])

    def move(self, joint: str, parameter: str, value: float) -> kin.Posture:
        """Set a slider; values outside the joint's limits are refused with a one-line error."""
        trial = {**self.pose, joint: {**self.pose.get(joint, {}), parameter: float(value)}}
        posture = kin.forward_kinematics(self.model, trial)
        self.pose = trial
        return posture

    def set_limit(self, joint: str, parameter: str, which: str) -> None:
        """Make the slider's current value the parameter's ``min``, ``max`` or ``rest``."""
        spec = {p.name: p for p in self.model.joint(joint).parameters()}[parameter]
        bounds = {"min": spec.min, "max": spec.max, "rest": None}
        if which not in bounds:
            raise WorkbenchError(f"limit must be min, max or rest, not {which!r}")
        value = self.value(joint, parameter)
        bounds[which] = value
        low, high = bounds["min"], bounds["max"]
        self.model = set_limits(self.model, joint=joint, parameter=parameter, min=low, max=high, rest=bounds["rest"])
        if which == "rest":  # the assembly moved to this value: the slider is at rest now
            self.pose.get(joint, {}).pop(parameter, None)


    # picking -------------------------------------------------------------------------------------
    def mesh(self, bone: str):
        """The bone's mesh (vertices mm in its geometric frame), read once."""
        from workbench.surfaces.mesh import read_mesh

        if bone not in self.meshes:
            entry = self.model.bone(bone)
            if entry.mesh is None:
                raise WorkbenchError(f"bone {bone!r} has no mesh")
            self.meshes[bone] = read_mesh(self.model_dir / entry.mesh)
        return self.meshes[bone]

    def pick(self, point, direction=None, *, bones=None) -> SurfacePick | None:
        """The bone surface point a click shows *at the posture the sliders show* (``point``,
        ``direction`` in ``O0`` there; see :func:`workbench.model.picking.pick_surface`), returned
        with its normal in ``O0`` at the assembly posture (where frames are placed), or ``None``."""
        names = [b.name for b in self.model.bones if b.mesh is not None] if bones is None else list(bones)
        shown = self.posture().bones
        hit = pick_surface({n: self.mesh(n) for n in names}, {n: shown[n] for n in names}, point, direction)
        if hit is None:
            return None
        back = self.model.bone(hit.bone).frame @ kin.inverse(shown[hit.bone])  # shown O0 -> assembly O0
        return SurfacePick(hit.bone, back[:3, :3] @ hit.point + back[:3, 3], back[:3, :3] @ hit.normal, hit.face)

    # the joint built by hand -------------------------------------------------------------------
    def frame(self, which: str) -> np.ndarray:
        """The draft's ``"reference"`` or ``"relative"`` frame (``O0``, assembly); the relative
        frame is the reference one until placed itself."""
        if which not in FRAMES:
            raise WorkbenchError(f"frame must be 'reference' or 'relative', not {which!r}")
        frame = self.draft.frames[which]
        if frame is None and which == "relative":
            frame = self.draft.frames["reference"]
        if frame is None:
            raise WorkbenchError("place the reference frame first: click on the reference bone")
        return np.array(frame, float)

    def placed(self, which: str) -> bool:
        return self.draft.frames[which] is not None or (which == "relative" and self.draft.frames["reference"] is not None)

    def _set(self, which: str, frame, *, axis_chosen: bool | None = None) -> np.ndarray:
        self.draft.frames[which] = np.asarray(frame, float)
        if axis_chosen is not None:
            self.draft.axis_chosen[which] = axis_chosen or self.draft.axis_chosen[which]
        if which == "reference" and self.draft.frames["relative"] is None:
            self.draft.axis_chosen["relative"] = self.draft.axis_chosen["reference"]
        return self.draft.frames[which]

    def place(self, which: str, pick: SurfacePick, *, along_normal: bool = False) -> np.ndarray:
        """Put ``which`` frame's origin at a picked surface point (assembly ``O0``); a frame not
        placed before takes the picked bone's axes.  With ``along_normal`` its z axis is laid
        along the surface's outward normal there (x as close to the old x as it can)."""
        start = self.frame(which) if self.placed(which) else np.asarray(self.model.bone(pick.bone).frame, float)
        return self._set(which, frame_on_surface(start, pick.point, pick.normal if along_normal else None), axis_chosen=along_normal)

    def move_origin(self, which: str, origin) -> np.ndarray:
        """Drag: ``which`` frame's origin to ``origin`` (mm, assembly ``O0``), axes kept."""
        return self._set(which, frame_on_surface(self.frame(which), origin))

    def rotate(self, which: str, axis: str, degrees: float) -> np.ndarray:
        """Turn ``which`` frame by ``degrees`` about its own ``axis`` (x, y or z)."""
        return self._set(which, rotate_frame(self.frame(which), axis, degrees), axis_chosen=axis != "z")

    def permute(self, which: str, order: str) -> np.ndarray:
        """Rearrange ``which`` frame's axes (:func:`workbench_joints.permute_axes`, e.g. ``"yzx"``)."""
        return self._set(which, permute_axes(self.frame(which), order), axis_chosen=True)

    def align(self, which: str) -> np.ndarray:
        """Give ``which`` frame the other frame's axes, its origin kept."""
        other = FRAMES[1 - FRAMES.index(which)]
        chosen = self.draft.axis_chosen[other]
        return self._set(which, align_to(self.frame(which), self.frame(other)), axis_chosen=chosen)

    def brush(self, pick: SurfacePick, *, radius_mm: float) -> np.ndarray:
        """Add the triangles within ``radius_mm`` of a picked point to the patch the fits use (a
        stroke stays on one bone: a pick on another bone starts a new patch).  Returns the
        patch's triangles."""
        bone_frame = np.asarray(self.model.bone(pick.bone).frame, float)
        local = (kin.inverse(bone_frame) @ np.append(pick.point, 1.0))[:3]
        triangles, _ = surface_patch(self.mesh(pick.bone), local, radius_mm=radius_mm)
        if pick.bone != self.draft.patch_bone:
            self.draft.patch_bone, self.draft.patch = pick.bone, np.empty(0, int)
        self.draft.patch = np.union1d(self.draft.patch, triangles).astype(int)
        return self.draft.patch

    def clear_patch(self) -> None:
        self.draft.patch_bone, self.draft.patch = None, np.empty(0, int)

    def patch_points(self) -> np.ndarray:
        """The brushed patch's vertices, ``(n, 3)`` mm in assembly ``O0`` (what the fits fit)."""
        if self.draft.patch_bone is None or not len(self.draft.patch):
            return np.empty((0, 3))
        mesh, frame = self.mesh(self.draft.patch_bone), np.asarray(self.model.bone(self.draft.patch_bone).frame, float)
        vertices = mesh.vertices[np.unique(mesh.faces[self.draft.patch])]
        return vertices @ frame[:3, :3].T + frame[:3, 3]

    def _patch_or_error(self, minimum: int) -> np.ndarray:
        points = self.patch_points()
        if len(points) < minimum:
            raise WorkbenchError(f"brush a patch on the bone first ({len(points)} of at least {minimum} surface points)")
        return points

    @staticmethod
    def _round_enough(points, radius: float, shape: str) -> None:
        """Refuse a fit to a flat patch: points within 1e-3 of the patch's extent of one plane
        (no curvature to fit), or a radius over :data:`FLAT_PATCH_RATIO` times the extent."""
        offsets = points - points.mean(axis=0)
        extent = float(np.linalg.norm(offsets, axis=1).max())
        thickness = float(np.linalg.svd(offsets, compute_uv=False)[-1] / np.sqrt(len(points)))
        if not np.isfinite(radius) or radius > FLAT_PATCH_RATIO * extent or thickness < 1e-3 * extent:
            raise WorkbenchError(f"the patch is too flat for a {shape} (fitted radius {radius:.3g} mm, patch {extent:.3g} mm across "
                                 f"and {thickness:.2g} mm thick): brush a rounder patch")

    def centre_on_sphere(self, which: str) -> tuple[float, float]:
        """Move ``which`` frame's origin to the centre of the sphere fitted to the patch (axes
        kept); returns the sphere's radius and rms distance of the patch from it (mm).  A patch
        too flat for the fit (see :data:`FLAT_PATCH_RATIO`) is a one-line error."""
        points = self._patch_or_error(4)
        start = self.frame(which) if self.placed(which) else np.asarray(self.model.bone(self.draft.patch_bone).frame, float)
        frame, radius = centre_on_sphere(start, points)
        self._round_enough(points, radius, "sphere")
        self._set(which, frame)
        return radius, float(np.sqrt(np.mean((np.linalg.norm(points - frame[:3, 3], axis=1) - radius) ** 2)))

    def centre_on_cylinder(self, which: str) -> float:
        """Lay ``which`` frame's z axis on the axis of the cylinder fitted to the patch, its
        origin moved onto that axis (:func:`workbench.model.geometry.centre_on_axis`); returns
        the cylinder's radius (mm)."""
        points = self._patch_or_error(6)
        start = self.frame(which) if self.placed(which) else np.asarray(self.model.bone(self.draft.patch_bone).frame, float)
        frame, radius = centre_on_axis(start, points)
        self._round_enough(points, radius, "cylinder")
        self._set(which, frame, axis_chosen=True)
        return radius

    def create(self, *, name: str, type: str, reference_bone: str, moving_bone: str, side: str = "left",
               range_deg: tuple[float, float] = (-90.0, 90.0), ellipsoid_semi_axes_mm=None) -> None:
        """Add the draft as joint ``name`` between two bones, its rotation parameters (theta for
        a hinge; theta, phi, psi for a ball-and-socket) free over ``range_deg``, the translations
        fixed; rest values are read off the assembly (:func:`workbench_joints.create_joint`).

        One-line :class:`WorkbenchError` for a missing or taken name, the same bone twice, an
        unplaced reference frame or a hinge without an axis (its z axis never chosen -- by a
        cylinder fit, the surface normal, a permutation or a turn about x or y -- or an empty
        range); the model is unchanged then.  The draft is cleared after success.
        """
        name = name.strip()
        if not name:
            raise WorkbenchError("name the joint")
        if name in {j.name for j in self.model.joints}:
            raise WorkbenchError(f"a joint named {name!r} exists already; choose another name")
        if reference_bone == moving_bone:
            raise WorkbenchError(f"reference and moving bone are both {moving_bone!r}; a joint links two bones")
        low, high = map(float, range_deg)
        if type == "hinge" and not (self.draft.axis_chosen["reference"] and high - low > 0):
            why = "its range is empty" if self.draft.axis_chosen["reference"] else "its z axis was never chosen"
            raise WorkbenchError(f"hinge {name!r} has no axis to turn about ({why}): fit a cylinder, lay z along the surface normal, "
                                 "or permute / turn the axes, and give it a range (min < max)")
        reference, relative = self.frame("reference"), self.frame("relative")
        limits = {parameter: (low, high) for parameter in ROTATIONS[type]}
        self.model = create_joint(self.model, name=name, type=type, reference_bone=reference_bone, moving_bone=moving_bone,
                                  reference_frame_o0=reference, relative_frame_o0=relative, side=side, limits=limits,
                                  ellipsoid_semi_axes_mm=ellipsoid_semi_axes_mm)
        self.draft = Draft()
