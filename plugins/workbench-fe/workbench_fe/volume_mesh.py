"""Tetrahedral meshes on disk (``.vtu`` through meshio): nodes (x, y, z) in mm, linear
tetrahedra, named node sets and per-element data.

A node set ``NAME`` is stored as point data ``set_NAME`` (1 for the member nodes), because the
VTU format has no node sets of its own and ParaView then shows each set as a field; per-element
``fibre`` (unit reference direction) and ``region`` (integer) are cell data.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from workbench.errors import WorkbenchError

SET_PREFIX = "set_"


@dataclass
class TetMesh:
    """A linear tetrahedral mesh: ``points`` (n, 3) mm, ``tetrahedra`` (m, 4) node indices."""

    points: np.ndarray
    tetrahedra: np.ndarray
    node_sets: dict[str, np.ndarray] = field(default_factory=dict)
    fibres: np.ndarray | None = None
    regions: np.ndarray | None = None

    def volumes(self) -> np.ndarray:
        """Signed volume of every tetrahedron (mm³; positive for the right-handed node order)."""
        p = self.points[self.tetrahedra]
        return np.einsum("ij,ij->i", np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), p[:, 3] - p[:, 0]) / 6.0


#: the faces of a tetrahedron (a, b, c, d), each wound outwards for positive orientation
TETRAHEDRON_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])


def boundary_faces(tetrahedra: np.ndarray) -> np.ndarray:
    """(f, 3) the outward-wound boundary triangles (faces used by one tetrahedron only) of
    positively oriented tetrahedra."""
    faces = np.asarray(tetrahedra)[:, TETRAHEDRON_FACES].reshape(-1, 3)
    _, index, counts = np.unique(np.sort(faces, axis=1), axis=0, return_index=True, return_counts=True)
    return faces[index[counts == 1]]


def write_tet_mesh(mesh: TetMesh, path: str | Path, *, point_data=None, cell_data=None) -> Path:
    """Write ``mesh`` (plus extra point/cell data arrays) atomically as ``.vtu``."""
    import meshio

    from workbench.io import atomic_path

    point_data = dict(point_data or {})
    for name, nodes in mesh.node_sets.items():
        flags = np.zeros(len(mesh.points), np.uint8)
        flags[nodes] = 1
        point_data[SET_PREFIX + name] = flags
    cells = {name: [np.asarray(values)] for name, values in (cell_data or {}).items()}
    if mesh.fibres is not None:
        cells["fibre"] = [mesh.fibres]
    if mesh.regions is not None:
        cells["region"] = [mesh.regions.astype(np.int32)]
    out = meshio.Mesh(mesh.points, [("tetra", mesh.tetrahedra.astype(np.int64))], point_data=point_data, cell_data=cells)
    path = Path(path)
    with atomic_path(path) as tmp:
        meshio.write(tmp, out, file_format="vtu")
    return path


def read_tet_mesh(path: str | Path) -> TetMesh:
    """Read a tetrahedral mesh any format meshio knows (``.vtu``, ``.msh``, ``.inp`` …)."""
    import meshio

    path = Path(path)
    if not path.is_file():
        raise WorkbenchError("mesh file not found", source=path)
    try:
        data = meshio.read(path)
    except Exception as exc:  # meshio raises many kinds for a corrupt file
        raise WorkbenchError(f"cannot read the mesh ({exc.__class__.__name__}: {str(exc).splitlines()[0] if str(exc) else ''})",
                             source=path) from None
    blocks = [i for i, block in enumerate(data.cells) if block.type == "tetra"]
    if not blocks:
        raise WorkbenchError("has no linear tetrahedra (cell type 'tetra')", source=path)
    tets = np.concatenate([data.cells[i].data for i in blocks]).astype(np.int64)
    points = np.asarray(data.points, dtype=float)[:, :3]
    if not np.isfinite(points).all():
        raise WorkbenchError("non-finite node coordinates", source=path)
    if tets.min() < 0 or tets.max() >= len(points):
        raise WorkbenchError("an element refers to a node that does not exist", source=path)

    def cells(name):
        if name not in data.cell_data:
            return None
        return np.concatenate([np.asarray(data.cell_data[name][i]) for i in blocks])

    sets = {name[len(SET_PREFIX):]: np.flatnonzero(np.asarray(values) > 0)
            for name, values in data.point_data.items() if name.startswith(SET_PREFIX)}
    sets.update({name: np.asarray(nodes, dtype=np.int64).ravel() for name, nodes in data.point_sets.items()})
    mesh = TetMesh(points, tets, sets, cells("fibre"), cells("region"))
    if np.any(mesh.volumes() <= 0):
        bad = int(np.flatnonzero(mesh.volumes() <= 0)[0])
        raise WorkbenchError(f"element {bad} is inverted or flat (volume {mesh.volumes()[bad]:.3g} mm³)", source=path)
    return mesh
