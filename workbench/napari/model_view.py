"""What the 3-D view of the topological modeler shows, and the calls that show it on a viewer
(the plugins' model docks draw through here).  Moved from ``workbench.model.display``: the
headless model package never touches a viewer.

napari orders world axes like the volume layers of the workbench GUI, ``(z, y, x)`` in mm, so
every point here is the model's ``(x, y, z)`` mm in ``O0`` reversed.  Bones are posed surfaces,
joint frames three axis vectors (reference frames drawn blue, relative frames pink, as in the
seed's modeler), action lines polylines through their attachment centroids and over their
wrapping surfaces.
:func:`show` adds or refreshes a layer on anything with napari's ``layers`` / ``add_<kind>``
interface, so the dock widgets of the plugins share one way of drawing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench.surfaces.mesh import read_mesh
from workbench.model import kinematics as kin
from workbench.model.paths import line_path, path_polyline
from workbench.model.entities import Model

REFERENCE_COLOUR = "royalblue"
RELATIVE_COLOUR = "hotpink"
CONE_COLOURMAP = "yellow"
CONE_OPACITY = 0.25


def to_napari(points) -> np.ndarray:
    """``(x, y, z)`` mm -> napari's ``(z, y, x)`` mm."""
    return np.asarray(points, float)[..., ::-1]


def bone_surfaces(model: Model, model_dir, posture: kin.Posture) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Bone name -> ``(vertices (z, y, x) mm, faces)`` at ``posture``."""
    out = {}
    for bone in model.bones:
        if bone.mesh is None:
            continue
        mesh = read_mesh(Path(model_dir) / bone.mesh)
        vertices = (posture.bones[bone.name] @ np.column_stack([mesh.vertices, np.ones(len(mesh.vertices))]).T).T[:, :3]
        out[bone.name] = (to_napari(vertices), np.asarray(mesh.faces))
    return out


def frame_vectors(frames, *, length_mm: float = 20.0) -> np.ndarray:
    """napari vectors ``(3 n, 2, 3)`` (origin, direction) of the x, y, z axes of 4 x 4 frames."""
    out = []
    for frame in frames:
        frame = np.asarray(frame, float)
        for axis in range(3):
            out.append([to_napari(frame[:3, 3]), to_napari(frame[:3, axis] * length_mm)])
    return np.asarray(out).reshape(-1, 2, 3)


def cone_surfaces(model: Model, posture: kin.Posture) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Joint -> ``(vertices (z, y, x) mm, faces)`` of its sinus cone, on its reference bone at
    ``posture`` (:func:`workbench.model.cones.cone_surface`)."""
    from workbench.model.cones import cone_surface

    out = {}
    for joint in model.joints:
        if joint.cone is not None:
            vertices, faces = cone_surface(joint.cone, posture.bones[joint.reference_bone])
            out[joint.name] = (to_napari(vertices), faces)
    return out


def action_line_paths(model: Model, posture: kin.Posture) -> dict[str, np.ndarray]:
    """Action line -> ``(N, 3)`` napari points of its path: attachment centroids in order, its
    wraps over wrapping surfaces sampled on the surfaces."""
    return {line.name: to_napari(path_polyline(model, posture, line_path(model, posture, line.name))) for line in model.action_lines}


def show(viewer, kind: str, name: str, data, **kwargs):
    """Refresh layer ``name`` with ``data``, or add it with ``viewer.add_<kind>``.

    Shapes layers are replaced rather than refreshed: assigning new data to one would reset the
    shape types of paths whose count changed.
    """
    if name in viewer.layers:
        if kind != "shapes":
            layer = viewer.layers[name]
            layer.data = data
            return layer
        viewer.layers.remove(name)
    return getattr(viewer, f"add_{kind}")(data, name=name, **kwargs)


def show_model(viewer, model: Model, model_dir, posture: kin.Posture, *, prefix: str = "") -> None:
    """Bones, joint frames (reference blue, relative pink), joint sinus cones (translucent
    yellow; dimmer when inactive) and action lines on ``viewer``."""
    for bone, surface in bone_surfaces(model, model_dir, posture).items():
        show(viewer, "surface", f"{prefix}bone {bone}", surface, opacity=0.6)
    if posture.reference:
        show(viewer, "vectors", f"{prefix}reference frames", frame_vectors(posture.reference.values()), edge_color=REFERENCE_COLOUR, edge_width=1.5)
        show(viewer, "vectors", f"{prefix}relative frames", frame_vectors(posture.relative.values()), edge_color=RELATIVE_COLOUR, edge_width=1.5)
    for joint, (vertices, faces) in cone_surfaces(model, posture).items():
        active = model.joint(joint).cone.active
        show(viewer, "surface", f"{prefix}cone {joint}", (vertices, faces, np.full(len(vertices), 1.0 if active else 0.4)),
             colormap=CONE_COLOURMAP, contrast_limits=(0.0, 1.0), opacity=CONE_OPACITY, blending="translucent_no_depth")
    paths = list(action_line_paths(model, posture).values())
    if paths:
        show(viewer, "shapes", f"{prefix}action lines", paths, shape_type="path", edge_color="crimson", edge_width=1.0)
