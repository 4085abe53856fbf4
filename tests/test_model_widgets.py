"""The joints and muscles dock widgets driven headlessly on a real napari viewer (skipped where
napari, the plugins' GUI parts or a display are missing; run under Xvfb or offscreen Qt)."""

from __future__ import annotations

import os

import numpy as np
import pytest

pytest.importorskip("napari")
pytest.importorskip("magicgui")
if not os.environ.get("DISPLAY") and os.environ.get("QT_QPA_PLATFORM") != "offscreen":
    pytest.skip("no display (run under xvfb-run or with QT_QPA_PLATFORM=offscreen)", allow_module_level=True)

from workbench.model import kinematics as kin  # noqa: E402
from workbench.model.entities import load_model, save_model  # noqa: E402
from workbench.model.template import upper_limb  # noqa: E402


@pytest.fixture
def template_path(tmp_path):
    model, meshes = upper_limb()
    return save_model(model, tmp_path / "arm" / "model.json", meshes=meshes)


@pytest.fixture
def viewer():
    import napari

    viewer = napari.Viewer(show=False)
    yield viewer
    viewer.close()


def _ulna_vertices(model_path, pose):
    import trimesh

    model = load_model(model_path)
    mesh = trimesh.load(model_path.parent / model.bone("ulna").mesh, force="mesh")
    frame = kin.forward_kinematics(model, pose).bones["ulna"]
    return (frame[:3, :3] @ mesh.vertices.T).T + frame[:3, 3]


def test_joints_widget_moves_the_elbow_and_sets_limits(viewer, template_path, tmp_path):
    from workbench_joints.napari import JointsWidget

    widget = JointsWidget(viewer, model_path=template_path)
    assert {"bone humerus", "reference frames", "relative frames", "action lines"} <= {layer.name for layer in viewer.layers}
    widget.joint.value = "UH"
    assert widget.parameter.choices == ("theta_u",)
    assert (widget.slider.min, widget.slider.max, widget.slider.value) == (-140, 0, -57)
    widget.slider.value = -100
    shown = np.asarray(viewer.layers["bone ulna"].data[0])
    np.testing.assert_allclose(shown[:, ::-1], _ulna_vertices(template_path, {"UH": {"theta_u": -100}}), atol=1e-6)
    widget.limit_buttons["max"].clicked()  # -100 is below the rest value -57: refused, shown
    assert widget.status.value.startswith("error:") and "rest -57 outside" in widget.status.value
    widget.slider.value = -120
    widget.limit_buttons["min"].clicked()
    widget.slider.value = -90
    widget.limit_buttons["rest"].clicked()
    widget.path.value = tmp_path / "edited" / "model.json"
    widget.save_button.clicked()
    assert widget.status.value.startswith("saved")
    edited = load_model(tmp_path / "edited" / "model.json")
    theta = edited.joint("UH").rotation[0]
    assert (theta.min, theta.max, theta.rest) == (-120, 0, -90)
    assert not kin.assembly_problems(edited)


def test_muscles_widget_brushes_attachments_and_builds_a_line(viewer, template_path, tmp_path):
    from workbench.napari.model_view import polylines_of
    from workbench_muscles.napari import BRUSH_LAYER, MusclesWidget

    widget = MusclesWidget(viewer, model_path=template_path)
    model = load_model(template_path)
    paths_before = len(polylines_of(viewer.layers["action lines"]))
    brush = viewer.layers[BRUSH_LAYER]
    posture = kin.forward_kinematics(model)
    for name, bone, kind, vertex in (("new.origin", "scapula", "origin", 0), ("new.insertion", "humerus", "insertion", 5)):
        import trimesh

        mesh = trimesh.load(template_path.parent / model.bone(bone).mesh, force="mesh")
        point = (posture.bones[bone] @ np.append(mesh.vertices[vertex], 1))[:3]
        brush.add(point[::-1])  # napari (z, y, x)
        widget.bone.value, widget.kind.value, widget.attachment_name.value = bone, kind, name
        widget.add_attachment_button.clicked()
        assert widget.status.value.startswith(f"attachment {name}:"), widget.status.value
    widget.line_name.value, widget.line_attachments.value, widget.pcsa.value = "new_line", "new.origin, new.insertion", 2.5
    widget.fibre_length.value, widget.pennation.value = 90.0, 5.0  # the tendon slack left to the default
    widget.add_line_button.clicked()
    assert len(polylines_of(viewer.layers["action lines"])) == paths_before + 1
    widget.muscle_name.value, widget.group_lines.value, widget.strength.value = "new_muscle", "new_line", 0.5
    widget.add_muscle_button.clicked()
    widget.line_attachments.value = "new.insertion, new.origin"  # wrong order: refused, shown
    widget.add_line_button.clicked()
    assert "needs origin, guides..., insertion" in widget.status.value
    widget.path.value = tmp_path / "edited" / "model.json"
    widget.save_button.clicked()
    edited = load_model(tmp_path / "edited" / "model.json")
    assert edited.muscle("new_muscle").action_lines == ["new_line"] and edited.muscle("new_muscle").material_strength_mpa == 0.5
    origin = edited.attachment("new.origin")
    assert origin.triangles and edited.action_line("new_line").pcsa_cm2 == 2.5
    architecture = edited.action_line("new_line").musculotendon
    assert (architecture.optimal_fibre_length_mm, architecture.tendon_slack_length_mm, architecture.pennation_deg) == (90.0, None, 5.0)


def test_polylines_round_trip_through_their_vectors_layer(viewer):
    """Action lines are one Vectors layer of segments: the paths come back point for point, in
    order, with their names; a moved path updates in place, an unchanged one leaves the data."""
    from workbench.napari.model_view import polyline_vectors, polylines_of, show_polylines

    paths = {"a": np.array([[0.0, 0, 0], [1, 2, 3], [4, 4, 4]]), "b": np.array([[5.0, 5, 5], [6, 5, 5]])}
    vectors, owner = polyline_vectors(paths.values())
    np.testing.assert_array_equal(owner, [0, 0, 1])
    np.testing.assert_allclose(vectors[1], [[1, 2, 3], [3, 2, 1]])  # start, displacement
    layer = show_polylines(viewer, "lines", paths, colour=[[1, 0, 0, 1], [0, 0, 1, 1]], width=1.0)
    shown = polylines_of(layer)
    assert list(shown) == ["a", "b"] and all(np.allclose(shown[k], paths[k]) for k in paths)
    np.testing.assert_allclose(np.asarray(layer.edge_color)[:, 0], [1, 1, 0])
    data = layer.data
    assert show_polylines(viewer, "lines", paths, colour="crimson", width=1.0) is layer and layer.data is data
    moved = paths | {"b": paths["b"] + 1.0}
    show_polylines(viewer, "lines", moved, colour="crimson", width=1.0)
    np.testing.assert_allclose(polylines_of(layer)["b"], paths["b"] + 1.0)
