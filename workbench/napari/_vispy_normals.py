"""Faster smooth-shading normals for every Surface layer: vispy's per-vertex normals by
``np.bincount`` instead of ``np.add.at``.

Why by hand: vispy (0.17) sums each vertex's face normals with ``np.add.at``, the slow path of
numpy's unbuffered scatter-add.  For smooth shading napari recomputes them on every change of a
Surface layer's data, in the GUI thread: 40-60 ms of the ~150 ms it takes to show the phantom's
rebuilt 110 000-triangle flexors (issue 19) and of every joint-slider redraw of the template
(issue 17).  Per-column ``np.bincount`` gives the same sums 3-4x faster.  napari's Surface layer
takes no precomputed normals, so the replacement goes where vispy looks the function up,
``vispy.geometry.meshdata._compute_vertex_normals``, with the same signature and result (equal
to float32 rounding, checked against vispy's own in ``tests/napari/test_vispy_normals.py``).  It
changes every Surface layer of the process, only in speed; the upstream fix is the same change.
If a vispy release renames or re-signs the function, :func:`install` leaves vispy alone.
"""

from __future__ import annotations

import inspect

import numpy as np

_SIGNATURE = ("face_normals", "faces", "vertices")


def vertex_normals(face_normals, faces, vertices) -> np.ndarray:
    """Unit per-vertex normals: each vertex's sum of the (area-weighted) normals of the faces
    around it, normalised; zero for a vertex no face uses.  ``face_normals`` (F, 3),
    ``faces`` (F, 3) vertex indices, ``vertices`` (N, 3) in any frame (only their count and
    dtype are used).  vispy's ``_compute_vertex_normals``, by ``np.bincount``."""
    face_normals, faces, vertices = np.asarray(face_normals), np.asarray(faces), np.asarray(vertices)
    for name, array, shape in (("face normals", face_normals, "(F, 3)"), ("faces", faces, "(F, 3)"), ("vertices", vertices, "(N, 3)")):
        if array.ndim != 2 or array.shape[1] != 3:
            raise ValueError(f"Expected {shape} array of {name}, got {array.shape}.")
    count = len(vertices)
    corners = faces.ravel()
    summed = np.empty((count, 3), dtype=np.float64)
    for axis in range(3):
        summed[:, axis] = np.bincount(corners, weights=np.repeat(face_normals[:, axis], 3), minlength=count)[:count]
    norms = np.sqrt(np.einsum("ij,ij->i", summed, summed))
    used = norms > 0
    summed[used] /= norms[used, None]
    return summed.astype(vertices.dtype if vertices.dtype.kind == "f" else np.float64, copy=False)


def install() -> bool:
    """Make vispy use :func:`vertex_normals`; idempotent.  False (vispy untouched) if vispy's
    function is not there with the expected parameters."""
    from vispy.geometry import meshdata

    current = getattr(meshdata, "_compute_vertex_normals", None)
    if current is vertex_normals:
        return True
    if current is None or tuple(inspect.signature(current).parameters) != _SIGNATURE:
        return False
    meshdata._compute_vertex_normals = vertex_normals
    return True
