"""A finite-element run step opened in a shown viewer (Xvfb) the way a user drops it: napari
picks the workbench-fe reader, shows the boundary of the deformed mesh coloured by the von Mises
stress of the step."""

import numpy as np
import pytest
from support import gui_unavailable

pytestmark = pytest.mark.skipif(gui_unavailable() is not None, reason=str(gui_unavailable()))
pytest.importorskip("skfem")
pytest.importorskip("pymetis")


def test_a_run_step_opens_deformed_and_coloured_by_von_mises(make_napari_viewer, tmp_path):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent.parent))
    from test_fe import write_case

    from workbench_fe.napari import von_mises
    from workbench_fe.volume_mesh import boundary_faces
    from workbench_fe.run import solve_case
    from workbench_fe.volume_mesh import read_tet_mesh

    case = write_case(tmp_path, force=4.0)
    solve_case(case, tmp_path / "run")
    step = tmp_path / "run" / "step_003.vtu"
    viewer = make_napari_viewer(show=True)
    layers = viewer.open(str(step), plugin="workbench-fe")
    assert len(layers) == 1 and type(layers[0]).__name__ == "Surface"
    vertices, faces, values = layers[0].data
    import meshio

    data = meshio.read(step)
    mesh = read_tet_mesh(tmp_path / "box.vtu")
    deformed = mesh.points + data.point_data["displacement"]
    np.testing.assert_allclose(vertices, deformed[:, ::-1], atol=1e-5)  # napari (z, y, x)
    assert len(faces) == len(boundary_faces(mesh.tetrahedra)) == 2 * 2 * (2 * 2 + 2 * 4 + 2 * 4)
    # uniaxial tension: the von Mises stress is the axial Cauchy stress, uniform over the body
    stress = data.cell_data["cauchy_stress"][0].reshape(-1, 3, 3)
    np.testing.assert_allclose(von_mises(stress), np.abs(stress[:, 2, 2]), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(values, np.abs(stress[:, 2, 2]).mean(), rtol=1e-4)
    assert layers[0].colormap.name == "viridis"
