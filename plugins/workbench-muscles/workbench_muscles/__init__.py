"""Muscles plugin: attachments from triangle selections, action lines, muscles.

Headless API of the topological modeler's muscle tool (seed §5.2.3): select triangles on a bone
surface to make an attachment (origin, insertion or guide) whose centroid is the area-weighted
centroid of the selection, build action lines by the ordered selection of attachments, group
them into muscles, enter mass (kg), PCSA (cm^2) and material strength (MPa = MN/m^2), and place
wrapping surfaces (cylinders, spheres) on bones for action lines to wrap over.  Points
are ``(x, y, z)`` mm: in the bone's geometric frame for attachments (the frame of its mesh
vertices), in ``O0`` for the polylines returned by :func:`action_line_polylines`.

Steps (entry point ``workbench_muscles:STEPS``): ``muscles.attachment``, ``muscles.action_line``,
``muscles.muscle``, ``muscles.wrap_surface``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from workbench.errors import WorkbenchError
from workbench.model import kinematics as kin
from workbench.model.editing import MODEL_ARTEFACT, run_model_edit, with_entity
from workbench.model.entities import ActionLine, Attachment, Model, Muscle, WrapSurface, parse_model
from workbench.model.export import max_isometric_force
from workbench.model.geometry import attachment_centroid, surface_patch
from workbench.model.paths import line_path, path_polyline
from workbench.plugins import FunctionStep

__version__ = "0.1.0"
__all__ = ["add_attachment", "add_action_line", "add_muscle", "add_wrap_surface", "select_triangles", "action_line_polylines",
           "max_isometric_force", "STEPS"]


def select_triangles(mesh, *, centre_mm, radius_mm: float) -> np.ndarray:
    """Triangles of the surface patch around the surface point nearest ``centre_mm`` (mesh
    frame, mm): every triangle whose centre lies within ``radius_mm`` of it -- the headless
    stand-in for brushing triangles in the 3-D view."""
    return surface_patch(mesh, centre_mm, radius_mm=radius_mm)[0]


def bone_mesh(model: Model, model_dir, bone: str):
    """The bone's mesh (vertices mm in its geometric frame), read from beside the model."""
    from workbench.surfaces.mesh import read_mesh

    entry = model.bone(bone)
    if entry.mesh is None:
        raise WorkbenchError(f"bone {bone!r} has no mesh to select triangles on")
    return read_mesh(Path(model_dir) / entry.mesh)


def add_attachment(model: Model, *, name: str, bone: str, kind: Literal["origin", "insertion", "guide"], triangles, mesh) -> Model:
    """A copy of ``model`` with attachment ``name``: the ``triangles`` (face indices) of
    ``bone``'s ``mesh`` and their area-weighted centroid (mm, bone frame)."""
    model.bone(bone)
    triangles = sorted({int(t) for t in np.asarray(triangles).ravel()})
    try:
        centroid = attachment_centroid(mesh, triangles)
    except WorkbenchError as exc:
        raise WorkbenchError(f"attachment {name!r} on bone {bone!r}: {exc}") from None
    attachment = Attachment(name=name, bone=bone, kind=kind, triangles=triangles, centroid=centroid.tolist())
    return with_entity(model, "attachments", attachment)


def add_action_line(model: Model, *, name: str, attachments: list[str], muscle: Optional[str] = None, pcsa_cm2: Optional[float] = None,
                    mass_kg: Optional[float] = None, activation: float = 0.0, wrap_surfaces: Optional[list[str]] = None,
                    musculotendon: Optional[dict] = None) -> Model:
    """A copy of ``model`` with action line ``name`` through ``attachments`` in order (origin,
    guides, insertion), added to ``muscle`` (created if needed, default: a muscle of its own),
    wrapping over ``wrap_surfaces`` (default: those of the line it replaces, else none), with
    the Zajac architecture ``musculotendon`` (the fields of
    :class:`~workbench.model.entities.Musculotendon`: mm, deg; default: that of the line it
    replaces, else the defaults derived from the rest path).  A bad value is a one-line error
    naming the line."""
    replaced = next((l for l in model.action_lines if l.name == name), None)
    if wrap_surfaces is None:
        wrap_surfaces = replaced.wrap_surfaces if replaced else []
    if musculotendon is None and replaced is not None and replaced.musculotendon is not None:
        musculotendon = replaced.musculotendon.model_dump(mode="json")
    line = ActionLine(name=name, attachments=list(attachments), pcsa_cm2=pcsa_cm2, mass_kg=mass_kg, activation=activation,
                      wrap_surfaces=list(wrap_surfaces))
    muscle_name = muscle or name
    existing = next((m for m in model.muscles if m.name == muscle_name), None)
    if existing:
        owner = existing.model_copy(update={"action_lines": [*dict.fromkeys([*existing.action_lines, name])]})
    else:
        owner = Muscle(name=muscle_name, action_lines=[name])
    data = model.to_json()
    entry = line.model_dump(mode="json", exclude={"musculotendon"})
    if musculotendon is not None:
        entry["musculotendon"] = dict(musculotendon)
    data["action_lines"] = [l for l in data["action_lines"] if l["name"] != name] + [entry]
    data["muscles"] = [m for m in data["muscles"] if m["name"] != muscle_name] + [owner.model_dump(mode="json")]
    return parse_model(data)


def add_muscle(model: Model, *, name: str, action_lines: list[str], material_strength_mpa: Optional[float] = None) -> Model:
    """A copy of ``model`` with muscle ``name`` grouping ``action_lines`` (taken from the
    muscles that held them; a muscle left with no line is dropped)."""
    data = model.to_json()
    for muscle in data["muscles"]:
        muscle["action_lines"] = [l for l in muscle["action_lines"] if l not in action_lines]
    data["muscles"] = [m for m in data["muscles"] if m["action_lines"] and m["name"] != name]
    data["muscles"].append(Muscle(name=name, action_lines=list(action_lines), material_strength_mpa=material_strength_mpa).model_dump(mode="json"))
    return parse_model(data)


def add_wrap_surface(model: Model, *, name: str, bone: str, radius_mm: Optional[float] = None,
                     type: Literal["cylinder", "sphere", "ellipsoid"] = "cylinder", frame=None, length_mm: Optional[float] = None,
                     semi_axes_mm=None, quadrant: str = "all", lines: tuple[str, ...] = (), description: str = "") -> Model:
    """A copy of ``model`` with wrapping surface ``name`` on ``bone`` (``frame``: 4 x 4 mm in the
    bone's geometric frame, a cylinder along its z axis, a sphere or an ellipsoid -- semi-axes
    ``semi_axes_mm`` along the frame's x, y, z, mm -- at its origin) and each of ``lines``
    wrapping over it (appended to the lines' surfaces, in the order they are applied)."""
    try:
        surface = WrapSurface(name=name, bone=bone, type=type, frame=np.eye(4).tolist() if frame is None else np.asarray(frame).tolist(),
                              radius_mm=radius_mm, length_mm=length_mm, quadrant=quadrant, description=description,
                              semi_axes_mm=None if semi_axes_mm is None else [float(v) for v in semi_axes_mm])
    except ValidationError as exc:
        error = exc.errors()[0]
        where = ".".join(str(part) for part in error["loc"])
        raise WorkbenchError(f"wrap surface {name!r}: {where + ': ' if where else ''}{error['msg'].removeprefix('Value error, ')}") from None
    data = with_entity(model, "wrap_surfaces", surface).to_json()
    for line in data["action_lines"]:
        if line["name"] in lines and name not in line.setdefault("wrap_surfaces", []):
            line["wrap_surfaces"].append(name)
    missing = sorted(set(lines) - {line["name"] for line in data["action_lines"]})
    if missing:
        raise WorkbenchError(f"wrap surface {name!r}: no action line {missing[0]!r} in the model")
    return parse_model(data)


def action_line_polylines(model: Model, pose: Optional[dict] = None) -> dict[str, np.ndarray]:
    """Each action line's path at ``pose`` (default rest) as ``(N, 3)`` mm in ``O0``: its
    attachment centroids in order, with its wraps over wrapping surfaces sampled on the
    surfaces -- what the 3-D view draws."""
    posture = kin.forward_kinematics(model, pose)
    return {line.name: path_polyline(model, posture, line_path(model, posture, line.name)) for line in model.action_lines}


# ----------------------------------------------------------------------------------------------
# steps
# ----------------------------------------------------------------------------------------------
class AttachmentParameters(BaseModel):
    """``muscles.attachment``: either ``triangles`` (face indices of the bone mesh) or a brush
    ``centre_mm`` (bone frame, mm) + ``radius_mm``."""

    model_config = ConfigDict(extra="forbid")
    name: str
    bone: str
    kind: Literal["origin", "insertion", "guide"]
    triangles: list[int] = Field(default_factory=list)
    centre_mm: Optional[list[float]] = None
    radius_mm: float = Field(2.0, gt=0)


class ActionLineParameters(BaseModel):
    """``muscles.action_line``: ordered attachments, PCSA cm^2, mass kg, activation 0..1, and the
    Zajac architecture ``musculotendon`` (``optimal_fibre_length_mm``, ``tendon_slack_length_mm``,
    ``pennation_deg``, ``max_contraction_velocity``, ``tendon_strain_at_max``; validated with the model)."""

    model_config = ConfigDict(extra="forbid")
    name: str
    attachments: list[str]
    muscle: Optional[str] = None
    pcsa_cm2: Optional[float] = None
    mass_kg: Optional[float] = None
    activation: float = 0.0
    wrap_surfaces: Optional[list[str]] = None
    musculotendon: Optional[dict] = None


class MuscleParameters(BaseModel):
    """``muscles.muscle``: group action lines; material strength MPa (default 0.7)."""

    model_config = ConfigDict(extra="forbid")
    name: str
    action_lines: list[str]
    material_strength_mpa: Optional[float] = None


class WrapSurfaceParameters(BaseModel):
    """``muscles.wrap_surface``: a cylinder (radius, length, quadrant), sphere (radius) or
    ellipsoid (``semi_axes_mm``) on a bone, its frame (4 x 4, mm, bone frame; default identity),
    the action lines wrapping over it."""

    model_config = ConfigDict(extra="forbid")
    name: str
    bone: str
    type: Literal["cylinder", "sphere", "ellipsoid"] = "cylinder"
    radius_mm: Optional[float] = Field(None, gt=0)
    length_mm: Optional[float] = Field(None, gt=0)
    semi_axes_mm: Optional[list[float]] = None
    quadrant: Literal["all", "+x", "-x", "+y", "-y"] = "all"
    frame: Optional[list[list[float]]] = None
    lines: list[str] = Field(default_factory=list)
    description: str = ""


def _attachment_edit(model, model_dir, p: AttachmentParameters):
    mesh = bone_mesh(model, model_dir, p.bone)
    triangles = p.triangles
    if not triangles:
        if p.centre_mm is None:
            raise WorkbenchError(f"attachment {p.name!r}: give triangles or centre_mm")
        triangles = select_triangles(mesh, centre_mm=p.centre_mm, radius_mm=p.radius_mm)
    return add_attachment(model, name=p.name, bone=p.bone, kind=p.kind, triangles=triangles, mesh=mesh), {}


STEPS = [
    FunctionStep("muscles.attachment", lambda c, p: run_model_edit(c, p, _attachment_edit), AttachmentParameters,
                 reads=(MODEL_ARTEFACT,), writes=(MODEL_ARTEFACT,), version=__version__,
                 summary="attachment (origin/insertion/guide) from triangles of a bone surface; centroid = area-weighted"),
    FunctionStep("muscles.action_line", lambda c, p: run_model_edit(c, p, lambda m, _d, q: (add_action_line(m, **q.model_dump()), {})),
                 ActionLineParameters, reads=(MODEL_ARTEFACT,), writes=(MODEL_ARTEFACT,), version=__version__,
                 summary="action line through ordered attachments, with PCSA/mass/activation"),
    FunctionStep("muscles.muscle", lambda c, p: run_model_edit(c, p, lambda m, _d, q: (add_muscle(m, **q.model_dump()), {})),
                 MuscleParameters, reads=(MODEL_ARTEFACT,), writes=(MODEL_ARTEFACT,), version=__version__,
                 summary="group action lines into a muscle with its material strength"),
    FunctionStep("muscles.wrap_surface",
                 lambda c, p: run_model_edit(c, p, lambda m, _d, q: (add_wrap_surface(m, **q.model_dump() | {"lines": tuple(q.lines)}), {})),
                 WrapSurfaceParameters, reads=(MODEL_ARTEFACT,), writes=(MODEL_ARTEFACT,), version=__version__,
                 summary="wrapping surface (cylinder, sphere or ellipsoid, as OpenSim's) on a bone, and the action lines wrapping over it"),
]
