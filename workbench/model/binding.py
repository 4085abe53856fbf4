"""Registering a template bone to a reconstructed one: a similarity (rotation, translation,
uniform scale) by iterative closest points, and the surface distances that measure it.

Points and meshes are ``(x, y, z)`` in mm in ``O0``; a similarity is a 4 x 4 matrix
``[[s R, t], [0, 1]]`` with ``p_reconstruction = M @ [p_template, 1]``.

The fit (:func:`register_similarity`) is a symmetric, trimmed ICP: every iteration pairs each
template point with its nearest reconstruction point *and* each reconstruction point with its
nearest (moved) template point (scipy's ``cKDTree``), drops the pairs farther than
:data:`TRIM_FACTOR` times the median pair distance (a partial reconstruction, or extra surface
the template lacks, then does not pull the fit), and solves the paired points in closed form
(Umeyama, :func:`workbench.registration.matching.fit_transform`).  Pairing both ways keeps
the free scale from shrinking the template onto a part of the reconstruction.  It is started
from the centroids and principal axes of both point sets -- the four proper sign choices of
the axes -- and from the template's own orientation (a reconstruction already near the
template); each start is iterated :data:`START_ITERATIONS` times and the one with the smallest
mean symmetric distance is iterated on to convergence.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.errors import WorkbenchError

#: pairs farther than this many times the median pair distance are left out of a step
TRIM_FACTOR = 2.5
#: at most this many points of each side are paired per iteration (evenly strided; the nearest
#: neighbours are searched among all points)
MAX_QUERY_POINTS = 4000
#: ICP iterations run from every start before the best start is iterated to convergence
START_ITERATIONS = 8
#: at most this many vertices (evenly strided) of each side are measured for the residuals
MAX_RESIDUAL_POINTS = 6000


@dataclass
class Similarity:
    """A fitted similarity and how well it fits.

    Attributes
    ----------
    matrix : (4, 4) ndarray
        ``[[s R, t], [0, 1]]``, template ``O0`` (mm) -> reconstruction ``O0`` (mm).
    scale : float
        The uniform scale ``s``.
    rotation : (3, 3) ndarray
        The proper rotation ``R``.
    iterations : int
        ICP iterations of the winning start.
    start : str
        Which start won (``"axes+++"`` ... or ``"template"``).
    """

    matrix: np.ndarray
    scale: float
    rotation: np.ndarray
    iterations: int
    start: str

    def apply(self, points) -> np.ndarray:
        """``points`` (N, 3) mm moved by the similarity."""
        points = np.asarray(points, float).reshape(-1, 3)
        return points @ self.matrix[:3, :3].T + self.matrix[:3, 3]

    def rigid(self, frame) -> np.ndarray:
        """A rigid frame (4 x 4, mm) moved by the similarity: its origin mapped, its axes
        turned by ``R`` (the scale stretches no axis)."""
        frame = np.asarray(frame, float)
        out = np.eye(4)
        out[:3, :3] = self.rotation @ frame[:3, :3]
        out[:3, 3] = self.apply(frame[:3, 3])[0]
        return out


def _principal(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    centre = points.mean(axis=0)
    covariance = np.cov((points - centre).T)
    values, vectors = np.linalg.eigh(covariance)
    order = np.argsort(values)[::-1]
    vectors = vectors[:, order]
    if np.linalg.det(vectors) < 0:
        vectors[:, 2] *= -1
    return centre, vectors, float(np.sqrt(max(values.sum(), 1e-300)))


def _starts(source: np.ndarray, target: np.ndarray) -> list[tuple[str, np.ndarray]]:
    cs, vs, spread_s = _principal(source)
    ct, vt, spread_t = _principal(target)
    scale = spread_t / spread_s
    starts = []
    for signs in ((1, 1, 1), (-1, -1, 1), (-1, 1, -1), (1, -1, -1)):
        rotation = vt @ np.diag(signs) @ vs.T
        starts.append(("axes" + "".join("+" if s > 0 else "-" for s in signs), _matrix(scale, rotation, ct - scale * rotation @ cs)))
    starts.append(("template", _matrix(scale, np.eye(3), ct - scale * cs)))
    return starts


def _matrix(scale: float, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, :3] = scale * rotation
    matrix[:3, 3] = translation
    return matrix


def _strided(count: int, limit: int) -> np.ndarray:
    return np.arange(count) if count <= limit else np.linspace(0, count - 1, limit).round().astype(int)


def _icp(source, target, target_tree, matrix, *, iterations: int, tolerance_mm: float):
    from scipy.spatial import cKDTree

    from workbench.registration.matching import fit_transform

    query_s = source[_strided(len(source), MAX_QUERY_POINTS)]
    query_t = target[_strided(len(target), MAX_QUERY_POINTS)]
    extent = float(np.ptp(target, axis=0).max()) or 1.0
    done = 0
    for done in range(1, iterations + 1):
        moved = source @ matrix[:3, :3].T + matrix[:3, 3]
        moved_query = query_s @ matrix[:3, :3].T + matrix[:3, 3]
        d_st, i_st = target_tree.query(moved_query)
        d_ts, i_ts = cKDTree(moved).query(query_t)
        distances = np.concatenate([d_st, d_ts])
        keep = distances <= TRIM_FACTOR * np.median(distances) + 1e-12 * extent
        moving = np.vstack([query_s, source[i_ts]])[keep]
        fixed = np.vstack([target[i_st], query_t])[keep]
        if len(moving) < 4:
            break
        try:
            updated = fit_transform(moving, fixed, model="similarity")
        except WorkbenchError:
            break
        step = float(np.abs((updated - matrix)[:3] @ np.append(np.ptp(source, axis=0), 1.0)).max())
        matrix = updated
        if step < tolerance_mm:
            break
    moved_query = query_s @ matrix[:3, :3].T + matrix[:3, 3]
    d_st, _ = target_tree.query(moved_query)
    d_ts, _ = cKDTree(source @ matrix[:3, :3].T + matrix[:3, 3]).query(query_t)
    return matrix, float(np.concatenate([d_st, d_ts]).mean()), done


def register_similarity(source, target, *, iterations: int = 60, tolerance_mm: float = 1e-6) -> Similarity:
    """The similarity that lays the ``source`` points onto the ``target`` points.

    Parameters
    ----------
    source : (N, 3) array_like
        Template surface points, ``(x, y, z)`` mm in ``O0`` (e.g. a placeholder's vertices).
    target : (M, 3) array_like
        Reconstruction surface points, ``(x, y, z)`` mm in ``O0``.
    iterations : int
        Most ICP iterations per start.
    tolerance_mm : float
        Stop when a step moves no corner of the source's bounding box by more than this (mm).

    Returns
    -------
    Similarity
        The best of the five starts (module docstring).  ``iterations`` counts the winning
        start's.

    Raises
    ------
    WorkbenchError
        Fewer than 4 points on either side.
    """
    from scipy.spatial import cKDTree

    source = np.asarray(source, float).reshape(-1, 3)
    target = np.asarray(target, float).reshape(-1, 3)
    if len(source) < 4 or len(target) < 4:
        raise WorkbenchError(f"a registration needs at least 4 points on each side, got {len(source)} and {len(target)}")
    tree = cKDTree(target)
    best = None
    for name, start in _starts(source, target):
        matrix, score, done = _icp(source, target, tree, start, iterations=START_ITERATIONS, tolerance_mm=tolerance_mm)
        if best is None or score < best[1]:
            best = (matrix, score, done, name)
    matrix, _, done, name = best
    if done >= START_ITERATIONS:
        matrix, _, more = _icp(source, target, tree, matrix, iterations=iterations, tolerance_mm=tolerance_mm)
        done += more
    scale = float(np.cbrt(np.linalg.det(matrix[:3, :3])))
    u, _, vt = np.linalg.svd(matrix[:3, :3] / scale)
    return Similarity(matrix=matrix, scale=scale, rotation=u @ vt, iterations=done, start=name)


def surface_residuals(points, mesh) -> tuple[float, float]:
    """RMS and largest distance from points to a surface.

    Parameters
    ----------
    points : (N, 3) array_like
        ``(x, y, z)`` mm, in the mesh's frame.
    mesh : trimesh.Trimesh
        Vertices ``(x, y, z)`` mm.

    Returns
    -------
    rms, largest : float
        mm; trimesh's exact closest points on the triangles.
    """
    import trimesh

    points = np.asarray(points, float).reshape(-1, 3)
    _, distance, _ = trimesh.proximity.closest_point(mesh, points)
    return float(np.sqrt(np.mean(distance**2))), float(distance.max())


def registration_residuals(template_mesh, reconstruction, similarity: Similarity) -> dict:
    """Surface distances (mm) of a registration, both ways.

    Parameters
    ----------
    template_mesh : trimesh.Trimesh
        The template's surface in ``O0`` (mm) before the similarity.
    reconstruction : trimesh.Trimesh
        The reconstructed surface in ``O0`` (mm).
    similarity : Similarity
        Template -> reconstruction.

    Returns
    -------
    dict
        The four distances below (mm).

    Notes
    -----

    ``rms_mm`` / ``max_mm``: the vertices of the moved template mesh to the reconstruction's
    surface; ``reverse_rms_mm`` / ``reverse_max_mm``: the reconstruction's vertices to the moved
    template's surface (each side: up to :data:`MAX_RESIDUAL_POINTS` evenly strided vertices) (large where the
    reconstruction has surface the template lacks, or covers only part of the bone).
    """
    moved = template_mesh.copy()
    moved.apply_transform(similarity.matrix)
    ours = np.asarray(moved.vertices)
    rms, largest = surface_residuals(ours[_strided(len(ours), MAX_RESIDUAL_POINTS)], reconstruction)
    theirs = np.asarray(reconstruction.vertices)
    reverse_rms, reverse_max = surface_residuals(theirs[_strided(len(theirs), MAX_RESIDUAL_POINTS)], moved)
    return {"rms_mm": rms, "max_mm": largest, "reverse_rms_mm": reverse_rms, "reverse_max_mm": reverse_max}


def fit_sphere(points) -> tuple[np.ndarray, float, float]:
    """Least-squares sphere through surface points.

    Parameters
    ----------
    points : (N, 3) array_like
        ``(x, y, z)`` mm, at least 4.

    Returns
    -------
    centre : (3,) ndarray
        mm, the points' frame (trimesh's ``nsphere.fit_nsphere``).
    radius : float
        mm.
    rms : float
        RMS of the points' distances to the sphere (mm).
    """
    import trimesh

    points = np.asarray(points, float).reshape(-1, 3)
    if len(points) < 4:
        raise WorkbenchError(f"a sphere fit needs at least 4 points, got {len(points)}")
    centre, radius, _ = trimesh.nsphere.fit_nsphere(points)
    rms = float(np.sqrt(np.mean((np.linalg.norm(points - centre, axis=1) - radius) ** 2)))
    return np.asarray(centre, float), float(radius), rms
