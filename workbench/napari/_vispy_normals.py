"""Faster smooth-shading normals for every Surface layer: vispy's per-vertex normals by
``np.bincount`` instead of ``np.add.at``, and its face normals by a cross product without
``np.cross``'s copies.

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

The face normals (``vispy.geometry.meshdata._compute_face_normals``, each triangle's edge
vectors' cross product, which the vertex normals sum) go the same way: ``np.cross`` moves axes
and copies both operands before multiplying; :func:`face_normals` does the same float
multiplications and subtractions on column views, so its result is bit for bit vispy's (checked
in the same tests), ~2x faster (~2 ms of each 30 000-triangle bone a joint slider moves).

Both gathers of a smooth-shaded mesh -- its vertices by face corners (for the face normals) and
its vertex normals by face corners (what the shading filter uploads) -- are numpy fancy indexing
in vispy, ``array[faces]``, with napari's faces a reversed (negative-stride) view: 3-4x slower
than ``np.take(array, faces, axis=0)``, which gives the same array element for element (an
integer gather; out-of-range indices raise as indexing does).  :func:`install` therefore also
replaces ``MeshData.get_vertices`` and ``MeshData.get_vertex_normals`` by copies of vispy 0.17's
methods that gather with ``np.take`` -- only while vispy's methods are the ones copied (their
source text unchanged, :data:`_METHOD_SOURCES`); otherwise vispy's are kept.
"""

from __future__ import annotations

import hashlib
import inspect

import numpy as np

_SIGNATURE = ("face_normals", "faces", "vertices")
_FACE_SIGNATURE = ("vertices",)


def face_normals(vertices) -> np.ndarray:
    """Each triangle's (area-weighted) normal, ``(v1 - v0) x (v2 - v0)``, of ``vertices``
    ``(F, 3, 3)`` (each face's three corners): vispy's ``_compute_face_normals``, equal to it bit
    for bit (``np.cross``'s products and differences, in the vertices' dtype)."""
    vertices = np.asarray(vertices)
    if vertices.shape[1:] != (3, 3):
        raise ValueError(f"Expected (N, 3, 3) array of vertices repeated on the triangle corners, got {vertices.shape}.")
    a = vertices[:, 1] - vertices[:, 0]
    b = vertices[:, 2] - vertices[:, 0]
    out = np.empty_like(a)
    tmp = np.empty_like(a[:, 0])
    for axis, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):  # out_k = a_i b_j - a_j b_i, as np.cross computes it
        np.multiply(a[:, i], b[:, j], out=out[:, axis])
        np.multiply(a[:, j], b[:, i], out=tmp)
        out[:, axis] -= tmp
    return out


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
    norms = np.sqrt(np.einsum("ij,ij->i", summed, summed))[:, None]
    np.divide(summed, norms, out=summed, where=norms > 0)  # (not boolean indexing: the same quotients, faster)
    return summed.astype(vertices.dtype if vertices.dtype.kind == "f" else np.float64, copy=False)


#: vispy's own functions replaced by :func:`install`, by name (what the tests compare with)
REPLACED: dict[str, object] = {}
#: sha256 of ``inspect.getsource`` of the vispy 0.17 ``MeshData`` methods copied below
_METHOD_SOURCES = {"get_vertices": "dc0c2b2e2d309bb02307a03dac4e67743fba8e2b14fd983a1cc4c1594c374609",
                   "get_vertex_normals": "9dfeb23168da3b2f51e07ec58ef4d39d4cda436f464455b793b4a46c165ef82c"}


def _gather(array: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """``array[faces]`` for integer ``faces``, by ``np.take`` (the same result, faster)."""
    faces = np.asarray(faces)
    if faces.dtype.kind not in "iu":
        return array[faces]
    return np.take(array, faces, axis=0)


def get_vertices(self, indexed=None):
    """vispy's ``MeshData.get_vertices``, gathering by :func:`_gather`."""
    if indexed is None:
        if self._vertices is None and self._vertices_indexed_by_faces is not None:
            self._compute_unindexed_vertices()
        return self._vertices
    elif indexed == "faces":
        if self._vertices_indexed_by_faces is None and self._vertices is not None:
            self._vertices_indexed_by_faces = _gather(self._vertices, self.get_faces())
        return self._vertices_indexed_by_faces
    else:
        raise ValueError("Invalid indexing mode. Accepts: None, 'faces'")


def get_vertex_normals(self, indexed=None):
    """vispy's ``MeshData.get_vertex_normals``, gathering by :func:`_gather`."""
    from vispy.geometry import meshdata

    if indexed not in (None, "faces"):
        raise ValueError("Invalid indexing mode. Accepts: None, 'faces'")
    if self._vertex_normals is None:
        face_normals = self.get_face_normals()
        faces = self.get_faces()
        vertices = self.get_vertices()
        self._vertex_normals = meshdata._compute_vertex_normals(face_normals, faces, vertices)
    if indexed is None:
        return self._vertex_normals
    elif indexed == "faces":
        if self._vertex_normals_indexed_by_faces is None:
            self._vertex_normals_indexed_by_faces = _gather(self._vertex_normals, self.get_faces())
        return self._vertex_normals_indexed_by_faces


_METHODS = {"get_vertices": get_vertices, "get_vertex_normals": get_vertex_normals}


def _source_digest(function) -> str:
    return hashlib.sha256(inspect.getsource(function).encode()).hexdigest()


def _replace_method(cls, name: str) -> bool:
    current = cls.__dict__.get(name)
    if current is _METHODS[name]:
        return True
    if current is None or _source_digest(current) != _METHOD_SOURCES[name]:
        return False
    REPLACED[f"MeshData.{name}"] = current
    setattr(cls, name, _METHODS[name])
    return True


def _replace(module, name: str, function, signature: tuple) -> bool:
    current = getattr(module, name, None)
    if current is function:
        return True
    if current is None or tuple(inspect.signature(current).parameters) != signature:
        return False
    REPLACED[name] = current
    setattr(module, name, function)
    return True


def install() -> bool:
    """Make vispy use :func:`vertex_normals`, :func:`face_normals` and the ``np.take`` gathers;
    idempotent.  False if vispy's vertex-normal function is not there with the expected
    parameters (then vispy's is left alone; each other replacement is made only where vispy's
    original is the expected one)."""
    from vispy.geometry import meshdata

    _replace(meshdata, "_compute_face_normals", face_normals, _FACE_SIGNATURE)
    for name in _METHODS:
        _replace_method(meshdata.MeshData, name)
    return _replace(meshdata, "_compute_vertex_normals", vertex_normals, _SIGNATURE)
