"""napari reader for the finite-element meshes and run steps (``.vtu``): the mesh's boundary as
a surface layer, deformed by its ``displacement`` and coloured by a field.

The colour is the von Mises stress (MPa) of a run step, averaged from the elements onto the
nodes, else the displacement magnitude (mm), else the fibre direction's z component of a bare
mesh.  Vertices are shown in napari's (z, y, x) world order, in mm, like every workbench layer.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from workbench_fe.volume_mesh import boundary_faces


def get_reader(path):
    """npe2 reader hook: ``.vtu`` files holding linear tetrahedra."""
    if isinstance(path, list):
        path = path[0] if len(path) == 1 else None
    if path is None or Path(path).suffix.lower() != ".vtu" or not Path(path).is_file():
        return None
    return read_vtu_layers


def von_mises(cauchy: np.ndarray) -> np.ndarray:
    """Von Mises stress of (m, 3, 3) Cauchy stresses (MPa)."""
    deviator = cauchy - np.trace(cauchy, axis1=1, axis2=2)[:, None, None] * np.eye(3) / 3.0
    return np.sqrt(1.5 * np.einsum("mij,mij->m", deviator, deviator))


def nodal_average(tetrahedra: np.ndarray, values: np.ndarray, nodes: int) -> np.ndarray:
    total = np.zeros(nodes)
    count = np.zeros(nodes)
    np.add.at(total, tetrahedra.ravel(), np.repeat(values, 4))
    np.add.at(count, tetrahedra.ravel(), 1)
    return total / np.maximum(count, 1)


def read_vtu_layers(path) -> list[tuple]:
    import meshio

    path = Path(path[0] if isinstance(path, list) else path)
    data = meshio.read(path)
    tetrahedra = np.concatenate([block.data for block in data.cells if block.type == "tetra"])
    points = np.asarray(data.points, float)[:, :3]
    displacement = data.point_data.get("displacement")
    deformed = points + (displacement if displacement is not None else 0.0)
    if "cauchy_stress" in data.cell_data:
        stress = np.concatenate(data.cell_data["cauchy_stress"]).reshape(-1, 3, 3)
        values, label = nodal_average(tetrahedra, von_mises(stress), len(points)), "von Mises stress (MPa)"
    elif displacement is not None:
        values, label = np.linalg.norm(displacement, axis=1), "displacement (mm)"
    elif "fibre" in data.cell_data:
        fibres = np.concatenate(data.cell_data["fibre"])
        values, label = nodal_average(tetrahedra, np.abs(fibres[:, 2]), len(points)), "|fibre z|"
    else:
        values, label = np.zeros(len(points)), "none"
    faces = boundary_faces(tetrahedra)
    vertices = deformed[:, ::-1].astype(np.float32)  # (x, y, z) mm -> napari (z, y, x)
    # 1st-99th percentiles: a clamped edge's stress peak must not wash out the rest of the body
    low, high = (float(v) for v in np.percentile(values, [1, 99]))
    kwargs = {"name": path.name, "colormap": "viridis", "shading": "smooth", "units": ("mm",) * 3,
              "contrast_limits": (low, max(high, low + 1e-12)),
              "metadata": {"workbench_fe_field": label, "tetrahedra": int(len(tetrahedra))}}
    return [((vertices, faces.astype(np.int32), values.astype(np.float32)), kwargs, "surface")]
