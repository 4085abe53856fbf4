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

from contextlib import contextmanager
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
#: metadata key of a bone's Surface layer: the 4 x 4 frame (``O0``, mm) its vertices were drawn at
FRAME_KEY = "workbench_frame"
#: meshes read by :func:`bone_surfaces`: (file, mtime_ns, size) -> (vertices (x, y, z) mm, faces)
_MESHES: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
_MESH_CACHE_SIZE = 256


def _mesh_arrays(file: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (mm, the bone frame) and faces of a mesh file, read once while it is unchanged."""
    stat = file.stat()
    key = (str(file.resolve()), stat.st_mtime_ns, stat.st_size)
    if key not in _MESHES:
        if len(_MESHES) >= _MESH_CACHE_SIZE:
            _MESHES.pop(next(iter(_MESHES)))
        mesh = read_mesh(file)
        _MESHES[key] = (np.asarray(mesh.vertices, float), np.asarray(mesh.faces))
    return _MESHES[key]


def to_napari(points) -> np.ndarray:
    """``(x, y, z)`` mm -> napari's ``(z, y, x)`` mm."""
    return np.asarray(points, float)[..., ::-1]


def bone_surfaces(model: Model, model_dir, posture: kin.Posture, *, bones=None) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Bone name -> ``(vertices (z, y, x) mm, faces)`` at ``posture`` (every bone with a mesh,
    or those named in ``bones``); mesh files are read once while they are unchanged."""
    out = {}
    for bone in model.bones:
        if bone.mesh is None or (bones is not None and bone.name not in bones):
            continue
        vertices, faces = _mesh_arrays(Path(model_dir) / bone.mesh)
        frame = posture.bones[bone.name]
        out[bone.name] = (to_napari(vertices @ frame[:3, :3].T + frame[:3, 3]), faces)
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

    A Shapes layer keeps its layer when the number of shapes is unchanged (each shape given its
    ``shape_type`` again, so paths stay paths) and is replaced otherwise: assigning a different
    number of shapes would reset their types.  Refreshing in place sends no layer-list events,
    so the docks' choice boxes and the active layer are left alone.
    """
    if name in viewer.layers:
        layer = viewer.layers[name]
        if kind != "shapes":
            layer.data = data
            return layer
        shape_type = kwargs.get("shape_type")
        if shape_type is not None and len(layer.data) == len(data) and set(layer.shape_type) <= {shape_type}:
            layer.data = [(np.asarray(shape), shape_type) for shape in data]
            return layer
        viewer.layers.remove(name)
    return getattr(viewer, f"add_{kind}")(data, name=name, **kwargs)


def _moved(viewer, name: str, frame) -> bool:
    """Whether bone layer ``name`` is missing or was drawn at a frame other than ``frame``."""
    return name not in viewer.layers or not np.array_equal(viewer.layers[name].metadata.get(FRAME_KEY), frame)


def show_model(viewer, model: Model, model_dir, posture: kin.Posture, *, prefix: str = "") -> None:
    """Bones, joint frames (reference blue, relative pink), joint sinus cones (translucent
    yellow; dimmer when inactive) and action lines on ``viewer``.

    Only bones whose frame changed since they were last drawn get new vertices (a joint slider
    moves the bones distal to its joint, not the whole skeleton), only cones that moved get new
    vertices, and the viewer's extent is updated once for the whole redraw
    (:func:`_one_extent_update`).  (Moving a bone by its layer's affine instead saves nothing in
    napari 0.9: an affine change re-slices the layer and vispy recomputes its normals too.)"""
    moved = [b.name for b in model.bones if b.mesh is not None and _moved(viewer, f"{prefix}bone {b.name}", posture.bones[b.name])]
    with _unsliced(viewer), _one_extent_update(viewer):
        for bone, surface in bone_surfaces(model, model_dir, posture, bones=moved).items():
            layer = show(viewer, "surface", f"{prefix}bone {bone}", surface, opacity=0.6)
            layer.metadata[FRAME_KEY] = np.array(posture.bones[bone], float)
        if posture.reference:
            show(viewer, "vectors", f"{prefix}reference frames", frame_vectors(posture.reference.values()), edge_color=REFERENCE_COLOUR, edge_width=1.5)
            show(viewer, "vectors", f"{prefix}relative frames", frame_vectors(posture.relative.values()), edge_color=RELATIVE_COLOUR, edge_width=1.5)
        for joint, (vertices, faces) in cone_surfaces(model, posture).items():
            active = model.joint(joint).cone.active
            if _unchanged(viewer, f"{prefix}cone {joint}", (vertices, faces, np.full(len(vertices), 1.0 if active else 0.4))):
                continue  # a cone on a bone the slider does not move: no new normals
            show(viewer, "surface", f"{prefix}cone {joint}", (vertices, faces, np.full(len(vertices), 1.0 if active else 0.4)),
                 colormap=CONE_COLOURMAP, contrast_limits=(0.0, 1.0), opacity=CONE_OPACITY, blending="translucent_no_depth")
        paths = list(action_line_paths(model, posture).values())
        if paths and not _unchanged(viewer, f"{prefix}action lines", paths):  # lines no moved bone carries keep their tubes
            show(viewer, "shapes", f"{prefix}action lines", paths, shape_type="path", edge_color="crimson", edge_width=1.0)


def _unchanged(viewer, name: str, data) -> bool:
    """Whether layer ``name`` exists and holds ``data`` (a surface's tuple of arrays, a Shapes
    layer's list of arrays) already."""
    if name not in viewer.layers:
        return False
    shown = viewer.layers[name].data
    return len(shown) == len(data) and all(np.shape(a) == np.shape(b) and np.array_equal(a, b) for a, b in zip(shown, data))


def _all_displayed(viewer) -> bool:
    return viewer.dims.ndisplay >= viewer.dims.ndim


@contextmanager
def _one_extent_update(viewer):
    """Hold back the viewer's extent update (napari's ``ViewerModel._on_layers_change``, which
    every layer's data or affine change calls, ~25 ms each on the template) while a redraw
    changes several layers, and run it once at the end.  Without that callback (another
    napari) nothing is held back."""
    from contextlib import ExitStack

    # a plugin dock's viewer is napari's PublicOnlyProxy, which hides (and wraps) private members:
    # the callback to hold back is the real viewer's bound method
    real = getattr(viewer, "__wrapped__", viewer)
    update = getattr(real, "_on_layers_change", None)
    if update is None:
        yield
        return
    with ExitStack() as stack:
        for layer in list(real.layers):
            for name in ("data", "affine"):
                stack.enter_context(getattr(layer.events, name).blocker(update))
        yield
    update()  # (napari's count of held-back calls is keyed weakly by the bound method: not reliable)


@contextmanager
def _unsliced(viewer):
    """While every axis is displayed (the 3-D view of 3-D layers), hold back the dims point
    events that a moved layer's new extent sends: napari would re-slice every layer for them
    (recomputing all bones' normals, ~0.5 s on the template), though a slice of a fully
    displayed layer does not depend on the point.  In a 2-D slice view nothing is held back."""
    dims = viewer.dims
    if not _all_displayed(viewer):
        yield
        return
    with dims.events.point.blocker(), dims.events.current_step.blocker():
        yield
