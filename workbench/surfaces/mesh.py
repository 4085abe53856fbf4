"""Triangle surfaces: post-processing, quality report, distances, skin thickness, mesh files.

Meshes are :class:`trimesh.Trimesh` with vertices ``(x, y, z)`` in millimetres.  Remeshing,
decimation, smoothing and point-to-surface distances are delegated to pymeshlab (MeshLab's
filters: isotropic explicit remeshing with reprojection, quadric edge collapse, Taubin
smoothing, exact closest-point distance on a spatial grid); topology checks and file IO to
trimesh.  Nothing here is hand-written beyond the glue and the triangle radius ratio.
"""

from __future__ import annotations

import functools
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from workbench.errors import WorkbenchError, plain

MESH_SUFFIXES = (".ply", ".stl", ".obj", ".off", ".glb")

# MeshLab keeps per-thread state: filters run from several threads corrupt the heap even when
# they take turns ("malloc_consolidate(): unaligned fastbin chunk" at exit), so every filter
# call runs on one dedicated thread.
_MESHLAB_THREAD = ThreadPoolExecutor(max_workers=1, thread_name_prefix="meshlab")


def _one_at_a_time(function):
    @functools.wraps(function)
    def on_meshlab_thread(*args, **kwargs):
        if threading.current_thread().name.startswith("meshlab"):
            return function(*args, **kwargs)
        return _MESHLAB_THREAD.submit(function, *args, **kwargs).result()

    return on_meshlab_thread


# ----------------------------------------------------------------------------------------------
# pymeshlab glue
# ----------------------------------------------------------------------------------------------
def _meshset(*meshes):
    import pymeshlab

    meshset = pymeshlab.MeshSet()
    for mesh in meshes:
        if hasattr(mesh, "faces"):
            meshset.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(mesh.vertices, float), face_matrix=np.asarray(mesh.faces, np.int32)))
        else:
            meshset.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(mesh, float).reshape(-1, 3)))
    return meshset


def _current(meshset):
    import trimesh

    current = meshset.current_mesh()
    return trimesh.Trimesh(current.vertex_matrix(), current.face_matrix(), process=True)


@_one_at_a_time
def point_distance(mesh, points, *, signed: bool = False) -> np.ndarray:
    """Exact distance (mm) from each ``(x, y, z)`` point to the surface (positive outside when
    ``signed``)."""
    import pymeshlab

    points = np.asarray(points, dtype=float).reshape(-1, 3)
    if not len(points):
        return np.empty(0)
    meshset = _meshset(points, mesh)
    reach = float(np.ptp(np.vstack([points, mesh.vertices]), axis=0).max()) * 4 + 1
    meshset.compute_scalar_by_distance_from_another_mesh_per_vertex(
        measuremesh=0, refmesh=1, signeddist=signed, maxdist=pymeshlab.PureValue(reach)
    )
    distance = meshset.mesh(0).vertex_scalar_array()
    return distance if signed else np.abs(distance)


@_one_at_a_time
def remesh(mesh, *, edge_length: float, iterations: int = 5):
    """Isotropic remeshing to a target edge length (mm): split, collapse, flip and tangential
    smoothing, every vertex reprojected onto the input surface after each pass (so contour
    fidelity survives; MeshLab's extra surface-distance check costs twice the time and changes
    nothing measurable after reprojection)."""
    import pymeshlab

    if edge_length <= 0:
        raise WorkbenchError(f"edge length must be positive, got {plain(edge_length)}")
    meshset = _meshset(mesh)
    meshset.meshing_isotropic_explicit_remeshing(
        iterations=iterations,
        targetlen=pymeshlab.PureValue(edge_length),
        checksurfdist=False,
        featuredeg=60,
        reprojectflag=True,
    )
    return _oriented(_current(meshset))


@_one_at_a_time
def decimate(mesh, *, faces: int):
    """Quadric edge-collapse decimation to about ``faces`` triangles, keeping topology."""
    meshset = _meshset(mesh)
    meshset.meshing_decimation_quadric_edge_collapse(
        targetfacenum=int(faces), preservetopology=True, preservenormal=True, optimalplacement=True, qualitythr=0.5
    )
    return _oriented(_current(meshset))


@_one_at_a_time
def smooth(mesh, *, iterations: int = 10):
    """Taubin (lambda | mu) smoothing: removes faceting without shrinking the volume."""
    meshset = _meshset(mesh)
    meshset.apply_coord_taubin_smoothing(stepsmoothnum=int(iterations))
    return _oriented(_current(meshset))


@_one_at_a_time
def repair(mesh):
    """Last-resort repair for a surface that is not a closed 2-manifold: non-manifold edges and
    vertices, holes, winding.  Reconstruction output does not need it; imported meshes may."""
    import trimesh

    meshset = _meshset(mesh)
    meshset.meshing_repair_non_manifold_edges()
    meshset.meshing_repair_non_manifold_vertices()
    meshset.meshing_close_holes(maxholesize=1000)
    fixed = _current(meshset)
    trimesh.repair.fix_normals(fixed)
    return _oriented(fixed)


def _oriented(mesh):
    if mesh.is_volume and mesh.volume < 0:
        mesh.invert()
    return mesh


# ----------------------------------------------------------------------------------------------
# quality
# ----------------------------------------------------------------------------------------------
def radius_ratio(mesh) -> np.ndarray:
    """Per-triangle ``2 r_in / r_circ``: 1 for equilateral, 0 for degenerate."""
    triangles = np.asarray(mesh.triangles, dtype=float)
    a = np.linalg.norm(triangles[:, 1] - triangles[:, 2], axis=1)
    b = np.linalg.norm(triangles[:, 2] - triangles[:, 0], axis=1)
    c = np.linalg.norm(triangles[:, 0] - triangles[:, 1], axis=1)
    # 2 r / R = 8 (s-a)(s-b)(s-c) / (a b c)
    s = 0.5 * (a + b + c)
    return np.clip(8 * (s - a) * (s - b) * (s - c) / np.maximum(a * b * c, 1e-300), 0.0, 1.0)


def is_two_manifold(mesh) -> bool:
    """Every edge shared by exactly two faces and the faces around every vertex one fan."""
    edges = np.asarray(mesh.edges_sorted, dtype=np.int64)
    _, counts = np.unique(edges[:, 0] * len(mesh.vertices) + edges[:, 1], return_counts=True)  # 1-D keys: unique(axis=0) is slow
    if len(counts) == 0 or not (counts == 2).all():
        return False
    return bool((_fans_per_vertex(mesh) == 1).all())


def _fans_per_vertex(mesh) -> np.ndarray:
    """How many edge-connected fans of faces meet at each vertex (1 on a manifold).

    Graph nodes are face corners ``(vertex, face)``; two corners of one vertex are joined when
    their faces share an edge through that vertex.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    faces = np.asarray(mesh.faces)
    n_faces = len(faces)
    corners = np.unique(faces.ravel().astype(np.int64) * n_faces + np.repeat(np.arange(n_faces), 3))
    pairs, shared = mesh.face_adjacency, mesh.face_adjacency_edges.astype(np.int64)
    ends = [np.searchsorted(corners, shared[:, k] * n_faces + pairs[:, side]) for k in (0, 1) for side in (0, 1)]
    rows = np.concatenate([ends[0], ends[2]])
    cols = np.concatenate([ends[1], ends[3]])
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(corners), len(corners)))
    _, fan = connected_components(graph, directed=False)
    vertex_fans = np.unique((corners // n_faces) * len(corners) + fan) // len(corners)  # distinct (vertex, fan) pairs
    return np.bincount(vertex_fans, minlength=len(mesh.vertices))


def quality_report(mesh, *, contour_points=None) -> dict:
    """Watertightness, manifoldness, topology, size, triangle shape and contour fidelity.

    ``contour_points`` are the input contour points ``(x, y, z)`` mm; their distance to the
    surface is the contour fidelity.
    """
    ratio = radius_ratio(mesh)
    euler = int(mesh.euler_number)
    components = int(len(mesh.split(only_watertight=False))) if len(mesh.faces) else 0
    edges = mesh.edges_unique_length
    report = {
        "vertices": int(len(mesh.vertices)),
        "faces": int(len(mesh.faces)),
        "watertight": bool(mesh.is_watertight),
        "winding_consistent": bool(mesh.is_winding_consistent),
        "manifold": is_two_manifold(mesh),
        "outward": bool(mesh.is_volume and mesh.volume > 0),
        "components": components,
        "euler_characteristic": euler,
        "genus": (2 * components - euler) / 2 if components else None,
        "volume_mm3": float(mesh.volume) if mesh.is_watertight else None,
        "area_mm2": float(mesh.area),
        "edge_length_mm": {"mean": float(edges.mean()), "min": float(edges.min()), "max": float(edges.max())},
        "radius_ratio": {f"p{q}": float(np.percentile(ratio, q)) for q in (1, 5, 50)} | {"min": float(ratio.min())},
    }
    if contour_points is not None and len(contour_points):
        distance = point_distance(mesh, contour_points)
        report["contour_fidelity_mm"] = {
            "mean": float(distance.mean()),
            "p95": float(np.percentile(distance, 95)),
            "max": float(distance.max()),
        }
    return report


# ----------------------------------------------------------------------------------------------
# skin thickness
# ----------------------------------------------------------------------------------------------
def skin_thickness(outer, inner) -> np.ndarray:
    """Local skin thickness (mm) at each vertex of the ``outer`` (skin) surface: its distance
    to the closest point of the ``inner`` (deep fascia) surface."""
    return point_distance(inner, outer.vertices)


def with_thickness(outer, inner):
    """A copy of ``outer`` carrying the vertex attribute ``thickness`` (mm), kept in PLY files."""
    copy = outer.copy()
    copy.vertex_attributes["thickness"] = skin_thickness(outer, inner).astype(np.float32)
    return copy


# ----------------------------------------------------------------------------------------------
# files
# ----------------------------------------------------------------------------------------------
def write_mesh(mesh, path: str | Path) -> Path:
    """Write ``.ply`` (binary, with vertex attributes), ``.stl``, ``.obj`` or ``.off`` atomically."""
    from workbench.io import atomic_path

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise WorkbenchError(f"unsupported mesh format {suffix or '(none)'}; use one of {', '.join(MESH_SUFFIXES)}", source=path)
    with atomic_path(path) as tmp:
        options = {"include_attributes": True} if suffix == ".ply" else {}
        data = mesh.export(file_type=suffix[1:], **options)
        Path(tmp).write_bytes(data if isinstance(data, bytes) else data.encode())
    return path


def read_mesh(path: str | Path):
    """Read a triangle mesh file (``(x, y, z)`` mm)."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise WorkbenchError("mesh file not found", source=path)
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds for corrupt files
        first_line = str(exc).splitlines()[0] if str(exc) else ""
        raise WorkbenchError(f"cannot read mesh ({exc.__class__.__name__}: {first_line})", source=path) from None
    if not isinstance(mesh, trimesh.Trimesh) or not len(mesh.faces):
        raise WorkbenchError("no triangle mesh in the file", source=path)
    if not np.isfinite(mesh.vertices).all():
        raise WorkbenchError("non-finite vertex coordinates", source=path)
    if path.suffix.lower() == ".stl":
        mesh.merge_vertices()  # STL stores every triangle's corners separately
    else:
        _restore_vertex_attributes(mesh)
    return mesh


def _restore_vertex_attributes(mesh) -> None:
    """trimesh keeps extra PLY vertex properties (e.g. ``thickness``) only in its raw metadata."""
    raw = mesh.metadata.get("_ply_raw", {}).get("vertex", {}).get("data")
    if raw is None or len(raw) != len(mesh.vertices):
        return
    for name in raw.dtype.names or ():
        if name not in ("x", "y", "z", "nx", "ny", "nz", "red", "green", "blue", "alpha"):
            mesh.vertex_attributes[name] = np.asarray(raw[name]).reshape(len(raw), -1).squeeze()
