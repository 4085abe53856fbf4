"""Closed surfaces to tetrahedra for mechanics: fTetWild (``pytetwild``, MPL-2.0) with a quality
report, attachment node sets and fibre directions.

* :func:`check_surface` refuses what no mesher can fill: an open or inconsistently wound surface
  (trimesh) or a self-intersecting one (MeshLab's face test through pymeshlab), naming the first
  defect's location.
* :func:`tetrahedralize` meshes it at a target edge length (mm).
* :func:`mesh_quality` reports the minimum dihedral angle, radius-ratio percentiles and the volume
  against the surface's.
* :func:`attachment_patch` selects the boundary nodes of an attachment (a point and a radius).
* :func:`laplace_fibres` gives each element the direction of ``∇φ`` where ``Δφ = 0``, ``φ = 0`` on
  the origin patch and 1 on the insertion patch (scikit-fem), the usual rule-based fibre field
  of muscle models; :func:`axis_fibres` the mesh's principal axis when there are no patches.

Coordinates (x, y, z) in mm throughout.
"""

from __future__ import annotations

import contextlib
import os
import tempfile

import numpy as np

from workbench.errors import WorkbenchError

from workbench_fe.volume_mesh import TETRAHEDRON_FACES, TetMesh, boundary_faces


def check_surface(mesh, *, source=None) -> None:
    """Raise a one-line :class:`WorkbenchError` if the trimesh ``mesh`` is not a closed,
    consistently wound, self-intersection-free surface."""
    import trimesh

    if not mesh.is_watertight:
        edges = trimesh.grouping.group_rows(mesh.edges_sorted, require_count=1)
        where = mesh.vertices[mesh.edges_sorted[edges[0]]].mean(axis=0) if len(edges) else mesh.centroid
        raise WorkbenchError(f"surface is open: {len(edges)} boundary edges, the first at "
                             f"({where[0]:.2f}, {where[1]:.2f}, {where[2]:.2f}) mm", source=source)
    if not mesh.is_winding_consistent:
        raise WorkbenchError("surface is not consistently wound (some faces point inwards)", source=source)
    crossing = self_intersecting_faces(mesh.vertices, mesh.faces)
    if len(crossing):
        where = mesh.triangles_center[crossing[0]]
        raise WorkbenchError(f"surface intersects itself: {len(crossing)} faces, the first at "
                             f"({where[0]:.2f}, {where[1]:.2f}, {where[2]:.2f}) mm", source=source)


def self_intersecting_faces(vertices, faces) -> np.ndarray:
    """Indices of the faces that cross another face (MeshLab's test)."""
    import pymeshlab

    meshset = pymeshlab.MeshSet()
    meshset.add_mesh(pymeshlab.Mesh(np.asarray(vertices, float), np.asarray(faces, np.int32)))
    meshset.compute_selection_by_self_intersections_per_face()
    return np.flatnonzero(meshset.current_mesh().face_selection_array())


def tetrahedralize(vertices, faces, *, edge_length_mm: float, epsilon: float = 1e-3) -> TetMesh:
    """Tetrahedra filling the closed surface ``(vertices, faces)`` with edges of about
    ``edge_length_mm`` (fTetWild's envelope ``epsilon`` relative to the bounding-box diagonal)."""
    import pytetwild

    try:
        with _in_scratch_folder():
            points, tets = pytetwild.tetrahedralize(np.asarray(vertices, float), np.asarray(faces, np.int32),
                                                    edge_length_abs=float(edge_length_mm), epsilon=epsilon, quiet=True)
    except Exception as exc:  # the C++ mesher reports failures as generic runtime errors
        raise WorkbenchError(f"fTetWild could not mesh the surface ({exc})") from None
    if len(tets) == 0:
        raise WorkbenchError("fTetWild produced no tetrahedra (is the surface closed and not degenerate?)")
    mesh = TetMesh(np.asarray(points, float), np.asarray(tets, np.int64))
    flipped = mesh.volumes() < 0
    mesh.tetrahedra[flipped] = mesh.tetrahedra[flipped][:, [0, 2, 1, 3]]
    return _without_unused_nodes(mesh)


@contextlib.contextmanager
def _in_scratch_folder():
    """Run in a temporary working folder: fTetWild writes ``__tracked_surface.stl`` into the
    current folder and offers no way to turn that off, and a user's folder must not get it.
    (The working folder is per process: do not mesh from several threads at once.)"""
    previous = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="workbench-ftetwild-") as folder:
        os.chdir(folder)
        try:
            yield
        finally:
            os.chdir(previous)


def _without_unused_nodes(mesh: TetMesh) -> TetMesh:
    used = np.unique(mesh.tetrahedra)
    index = np.full(len(mesh.points), -1)
    index[used] = np.arange(len(used))
    return TetMesh(mesh.points[used], index[mesh.tetrahedra])


def _dihedral_angles(p: np.ndarray) -> np.ndarray:
    """(m, 6) dihedral angles (degrees) of tetrahedra with corner coordinates ``p`` (m, 4, 3)."""
    normals = []
    for a, b, c in TETRAHEDRON_FACES:
        n = np.cross(p[:, b] - p[:, a], p[:, c] - p[:, a])
        normals.append(n / np.linalg.norm(n, axis=1, keepdims=True))
    angles = []
    for i in range(4):
        for j in range(i + 1, 4):
            cosine = np.clip(-np.einsum("ij,ij->i", normals[i], normals[j]), -1.0, 1.0)
            angles.append(np.degrees(np.arccos(cosine)))
    return np.stack(angles, axis=1)


def radius_ratio(p: np.ndarray) -> np.ndarray:
    """``3 r_in / r_circ`` of each tetrahedron (1 for the regular one, 0 for a flat one)."""
    volume = np.abs(np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0])) / 6.0
    area = sum(0.5 * np.linalg.norm(np.cross(p[:, b] - p[:, a], p[:, c] - p[:, a]), axis=1)
               for a, b, c in TETRAHEDRON_FACES)
    inradius = 3.0 * volume / area
    # circumradius: |a|² (b × c) + |b|² (c × a) + |c|² (a × b) over 12 V, edges from corner 0
    a, b, c = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], p[:, 3] - p[:, 0]
    numerator = (np.sum(a * a, 1)[:, None] * np.cross(b, c) + np.sum(b * b, 1)[:, None] * np.cross(c, a)
                 + np.sum(c * c, 1)[:, None] * np.cross(a, b))
    circumradius = np.linalg.norm(numerator, axis=1) / (12.0 * volume)
    return 3.0 * inradius / circumradius


def mesh_quality(mesh: TetMesh, surface_volume_mm3: float | None = None) -> dict:
    """Quality figures of ``mesh``: counts, dihedral angles, radius ratios, volume (mm³)."""
    p = mesh.points[mesh.tetrahedra]
    dihedral = _dihedral_angles(p)
    ratio = radius_ratio(p)
    volume = float(mesh.volumes().sum())
    report = {
        "nodes": int(len(mesh.points)), "tetrahedra": int(len(mesh.tetrahedra)),
        "min_dihedral_deg": float(dihedral.min()), "max_dihedral_deg": float(dihedral.max()),
        "radius_ratio": {f"p{q}": float(np.percentile(ratio, q)) for q in (0, 1, 5, 50)},
        "volume_mm3": volume,
    }
    if surface_volume_mm3:
        report["surface_volume_mm3"] = float(surface_volume_mm3)
        report["volume_error_percent"] = 100.0 * (volume - surface_volume_mm3) / surface_volume_mm3
    return report


def boundary_nodes(mesh: TetMesh) -> np.ndarray:
    """Indices of the nodes on the mesh's boundary (faces used by one tetrahedron only)."""
    return np.unique(boundary_faces(mesh.tetrahedra))


def attachment_patch(mesh: TetMesh, point, radius_mm: float, *, minimum: int = 3) -> np.ndarray:
    """Boundary nodes within ``radius_mm`` of ``point`` (x, y, z mm); at least the ``minimum``
    nearest boundary nodes, so that a patch always holds a facet."""
    surface = boundary_nodes(mesh)
    distance = np.linalg.norm(mesh.points[surface] - np.asarray(point, float), axis=1)
    inside = surface[distance <= radius_mm]
    if len(inside) >= minimum:
        return inside
    return surface[np.argsort(distance)[:minimum]]


def laplace_fibres(mesh: TetMesh, origin_nodes, insertion_nodes) -> np.ndarray:
    """(m, 3) unit fibre direction per element: ``∇φ / |∇φ|`` of the harmonic ``φ`` that is 0 on
    ``origin_nodes`` and 1 on ``insertion_nodes``."""
    from skfem import Basis, BilinearForm, ElementTetP1, MeshTet, condense, solve
    from skfem.helpers import dot, grad

    skmesh = MeshTet(np.ascontiguousarray(mesh.points.T), np.ascontiguousarray(mesh.tetrahedra.T))
    basis = Basis(skmesh, ElementTetP1(), intorder=1)
    laplace = BilinearForm(lambda u, v, w: dot(grad(u), grad(v))).assemble(basis)
    phi = np.zeros(basis.N)
    phi[np.asarray(insertion_nodes)] = 1.0
    fixed = np.union1d(origin_nodes, insertion_nodes)
    phi = solve(*condense(laplace, np.zeros(basis.N), x=phi, D=fixed))
    gradient = np.asarray(basis.interpolate(phi).grad)[:, :, 0].T
    norm = np.linalg.norm(gradient, axis=1, keepdims=True)
    fallback = np.asarray(mesh.points[insertion_nodes].mean(0) - mesh.points[origin_nodes].mean(0))
    fallback = fallback / np.linalg.norm(fallback)
    return np.where(norm > 1e-12, gradient / np.maximum(norm, 1e-300), fallback)


def axis_fibres(mesh: TetMesh) -> np.ndarray:
    """(m, 3) the mesh's principal (longest) axis for every element."""
    centred = mesh.points - mesh.points.mean(axis=0)
    axis = np.linalg.svd(centred, full_matrices=False)[2][0]
    return np.tile(axis, (len(mesh.tetrahedra), 1))
