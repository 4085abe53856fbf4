"""The reaching dock (issue 16 item 4) opened from the Plugins menu in a shown viewer (Xvfb):
its cones drawn on the template, a commanded motion played by key events on the time slider,
a cone edited with key events and saved, a screenshot and an animation exported."""

import numpy as np
import pytest
from support import gui_unavailable

pytestmark = pytest.mark.skipif(gui_unavailable() is not None, reason=str(gui_unavailable()))
pytest.importorskip("pinocchio")
pytest.importorskip("daqp")


@pytest.fixture
def arm(tmp_path):
    from workbench.model.entities import save_model
    from workbench.model.template import upper_limb

    model, meshes = upper_limb()
    path = save_model(model, tmp_path / "arm" / "model.json", meshes=meshes)
    commands = tmp_path / "reach.toml"
    commands.write_text('rate_hz = 10\neffector = "radius:490,117,-752"\n[[command]]\nreach = [440.0, 150.0, -640.0]\nduration = 0.5\n'
                        "[[command]]\nset = { UH.theta_u = -90 }\nduration = 0.5\n")
    return path, commands


def test_the_dock_plays_commands_with_cones_edits_a_cone_and_exports(make_napari_viewer, qtbot, arm, tmp_path):
    import imageio.v3 as iio
    from qtpy.QtCore import Qt
    from qtpy.QtWidgets import QDoubleSpinBox, QSlider

    from workbench.model import kinematics as kin
    from workbench.model.cones import margin_deg
    from workbench.model.entities import load_model

    model_path, commands = arm
    viewer = make_napari_viewer(show=True)
    dock, widget = viewer.window.add_plugin_dock_widget("workbench-dynamics", "Reaching")
    assert type(widget).__name__ == "ReachingWidget"
    widget.path.value = model_path
    assert not widget.status.value.startswith("error"), widget.status.value
    assert list(widget.cone.choices) == ["SC", "AC", "GH"]
    model = load_model(model_path)
    rest = kin.forward_kinematics(model)
    for name in ("SC", "AC", "GH"):
        joint = model.joint(name)
        apex = (rest.bones[joint.reference_bone] @ np.asarray(joint.reference_frame))[:3, 3]
        np.testing.assert_allclose(viewer.layers[f"cone {name}"].data[0][0][::-1], apex, atol=1e-9)

    widget.commands_file.value = commands
    assert widget.time.max == 10 and "frames" in widget.status.value, widget.status.value
    assert len(viewer.layers["reach targets"].data) == 5
    slider = widget.time.native.findChild(QSlider)
    slider.setFocus()
    for _ in range(7):
        qtbot.keyClick(slider, Qt.Key.Key_Right)
    assert widget.time.value == 7
    posture = kin.forward_kinematics(model, widget.body.pose_of(widget.frames[1][7] * widget.body.scales), check=False)
    ulna = viewer.layers["bone ulna"].data[0][:, ::-1]
    import trimesh

    mesh = trimesh.load(model_path.parent / model.bone("ulna").mesh, force="mesh")
    np.testing.assert_allclose(ulna, (posture.bones["ulna"][:3, :3] @ mesh.vertices.T).T + posture.bones["ulna"][:3, 3], atol=1e-6)

    # play from frame 7 to the end with the button, then it stops by itself
    widget.play_button.native.click()
    qtbot.waitUntil(lambda: widget.time.value == widget.time.max and widget._timer is None, timeout=60000)
    widget.time.value = 7

    # edit the GH cone's long half-angle by typing in its box
    widget.cone.value = "GH"
    box = widget.long_angle.native if isinstance(widget.long_angle.native, QDoubleSpinBox) else widget.long_angle.native.findChild(QDoubleSpinBox)
    box.selectAll()
    qtbot.keyClicks(box, "55")
    qtbot.keyClick(box, Qt.Key.Key_Return)
    cone = widget.body.source.joint("GH").cone
    assert cone.half_angles_deg[0] == pytest.approx(55.0)
    vertices = viewer.layers["cone GH"].data[0][:, ::-1]
    posture = kin.forward_kinematics(widget.body.source, widget.body.pose_of(widget.frames[1][7] * widget.body.scales), check=False)
    frame = posture.bones["scapula"] @ np.asarray(cone.frame)
    rim = (vertices[1] - frame[:3, 3]) @ frame[:3, :3]
    assert abs(margin_deg(cone, rim)) < 1e-4  # the drawing follows the edit

    # turn its axis by 10 deg about the cone's x axis with the dock's button
    axis_before = np.asarray(cone.frame)[:3, 2]
    widget.turn_x.value = 10.0
    widget.turn_button.native.click()
    turned = widget.body.source.joint("GH").cone
    assert np.degrees(np.arccos(np.clip(axis_before @ np.asarray(turned.frame)[:3, 2], -1, 1))) == pytest.approx(10.0, abs=1e-6)
    assert np.asarray(turned.frame)[:3, 3] == pytest.approx(np.asarray(cone.frame)[:3, 3])  # the apex stays

    widget.save_as.value = tmp_path / "edited" / "model.json"
    widget.save_button.native.click()
    saved = load_model(tmp_path / "edited" / "model.json").joint("GH").cone
    assert saved.half_angles_deg[0] == pytest.approx(55.0)
    np.testing.assert_allclose(saved.frame, turned.frame, atol=1e-9)

    widget.export_to.value = tmp_path / "frame.png"
    widget.export_button.native.click()
    image = iio.imread(tmp_path / "frame.png")
    assert image.ndim == 3 and image[..., :3].std() > 1.0  # not a blank canvas
    widget.export_to.value = tmp_path / "reach.gif"
    widget.export_button.native.click()
    assert sum(1 for _ in iio.imiter(tmp_path / "reach.gif")) == 11, widget.status.value
