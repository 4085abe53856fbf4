"""Picking on bone surfaces, headless: the bone surface point a click in a viewer shows, shared
by the model docks (attachments brushed in the muscles dock, joint frames placed in the joints
dock).

Coordinates: meshes hold ``(x, y, z)`` mm in their bone's geometric frame; ``frames`` place
each bone (4 x 4, column vectors, mm) in the frame the click is given in -- ``O0`` at whatever
posture the viewer shows.  Results are in that same frame.  napari's ``(z, y, x)`` order is the
caller's business (reverse before and after).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from workbench.model.frames import inverse
from workbench.model.geometry import ray_hit


@dataclass(frozen=True)
class SurfacePick:
    """A picked surface point: ``bone``, ``point`` (mm) and the unit outward ``normal`` of the
    triangle ``face`` it lies on, both in the frame the bone frames were given in."""

    bone: str
    point: np.ndarray
    normal: np.ndarray
    face: int


def _pick(name, mesh, frame, local_point, face) -> SurfacePick:
    normal = frame[:3, :3] @ np.asarray(mesh.face_normals[face], float)
    return SurfacePick(name, frame[:3, :3] @ local_point + frame[:3, 3], normal / np.linalg.norm(normal), int(face))


def pick_surface(meshes: Mapping, frames: Mapping, point, direction=None) -> SurfacePick | None:
    """The bone surface point a click at ``point`` shows, or ``None`` when it shows no bone.

    Parameters
    ----------
    meshes : mapping of str to trimesh.Trimesh
        The pickable bones' meshes (mm, bone frame), e.g. the visible ones.
    frames : mapping of str to (4, 4) array
        Each bone's frame in the click's frame (``O0`` at the shown posture).
    point : 3 floats
        The click (mm): in a 3-D view any point of the view ray through the clicked pixel
        (napari's ``event.position``), in a 2-D slice view the point on the slice plane.
    direction : 3 floats, optional
        3-D view: the view direction (from the camera into the scene); the pick is the first
        surface the whole line through ``point`` meets from the camera's side.  ``None`` (2-D
        slice view): the surface point nearest ``point``, exact when the click lies on the
        surface's cut through the slice.
    """
    import trimesh

    point = np.asarray(point, float)
    frames = {name: np.asarray(frames[name], float) for name in meshes}
    if direction is not None:
        direction = np.asarray(direction, float) / np.linalg.norm(direction)
        # start the ray before every bone along the view: past the farthest box corner
        corners = [frames[n][:3, :3] @ corner + frames[n][:3, 3] for n, mesh in meshes.items() for corner in trimesh.bounds.corners(mesh.bounds)]
        origin = point - (max([0.0, *(float((point - c) @ direction) for c in corners)]) + 1.0) * direction
        best = None
        for name, mesh in meshes.items():
            to_local = inverse(frames[name])
            hit = ray_hit(mesh, to_local[:3, :3] @ origin + to_local[:3, 3], to_local[:3, :3] @ direction)
            if hit is not None and (best is None or hit[2] < best[0]):
                best = (hit[2], _pick(name, mesh, frames[name], hit[0], hit[1]))
        return None if best is None else best[1]

    def box_distance(name):
        local = (inverse(frames[name]) @ np.append(point, 1.0))[:3]
        low, high = meshes[name].bounds
        return float(np.linalg.norm(np.clip(local, low, high) - local))

    best = None
    for distance, name in sorted((box_distance(n), n) for n in meshes):
        if best is not None and distance > best[0]:
            break  # no nearer surface can lie in a box farther than the best point
        local = (inverse(frames[name]) @ np.append(point, 1.0))[:3]
        closest, gap, face = trimesh.proximity.closest_point(meshes[name], local.reshape(1, 3))
        if best is None or gap[0] < best[0]:
            best = (float(gap[0]), _pick(name, meshes[name], frames[name], closest[0], face[0]))
    return None if best is None else best[1]
