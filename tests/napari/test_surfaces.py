"""Surface layers: physical mm meshes shown in the image layers' (z, y, x) world frame."""

import numpy as np
import pytest

from workbench.napari.surfaces import build_surfaces, report_text, surface_layer_tuples, world_from_physical
from workbench.volume import Volume


def test_world_frame_is_the_image_layers_scale_and_translate():
    from scipy.spatial.transform import Rotation

    direction = Rotation.from_euler("xyz", [10, -25, 40], degrees=True).as_matrix()
    volume = Volume(np.zeros((5, 6, 7)), spacing=(2.0, 0.5, 0.7), origin=(4.0, -3.0, 11.0), direction=direction)
    indices = np.array([[0, 0, 0], [4, 5, 6], [1.5, 2.25, 3.0]])
    physical = volume.index_to_physical(indices)
    # an image layer shows voxel (k, j, i) at translate + scale * (k, j, i)
    expected = np.asarray(volume.origin)[::-1] + indices * np.asarray(volume.spacing)
    np.testing.assert_allclose(world_from_physical(physical, origin=volume.origin, direction=direction), expected, atol=1e-9)


def test_layers_keep_the_physical_winding_in_the_reversed_world_axes():
    from workbench import shapes
    from workbench.contours import ContourDocument

    document = shapes.contour_stack({"ball": shapes.Sphere((0.0, 0.0, 0.0), 6.0)}, np.arange(-5.0, 5.5, 1.0))
    document = ContourDocument.model_validate(document.to_json() | {"contours": document.to_json()["contours"] + [{"label": "dot", "slice": 3, "points": [[1, 1], [1, 3], [3, 3]]}]})
    surfaces, reports, warnings = build_surfaces(document, edge_length=1.0)
    assert set(surfaces) == {"ball"}  # a label on one slice only is left out, not an error
    (vertices, faces), kwargs, kind = surface_layer_tuples(surfaces, origin=document.origin)[0]
    assert kind == "surface" and kwargs["name"] == "surface: ball"
    # napari reverses (z, y, x) back to (x, y, z) for vispy: there the volume must be positive
    a, b, c = (vertices[faces[:, i]][:, ::-1].astype(float) for i in range(3))
    signed = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6
    assert signed == pytest.approx(reports["ball"]["volume_mm3"], rel=1e-3)
    assert "ball" in report_text(reports, warnings)
