"""The topological modeler's docks opened as a user opens them -- from the Plugins menu of a
shown viewer (Xvfb) -- on the upper-limb template and on an annotated forearm whose hinge
carries the stray translational parameter of issue 17 (``z`` in [0, 2.5e-17]): no choice box is
empty, nothing aborts, the controls are driven by mouse and key events, and closing a dock
releases every callback it bound."""

from __future__ import annotations

import json

import numpy as np
import pytest
from support import gui_unavailable

pytestmark = pytest.mark.skipif(gui_unavailable() is not None, reason=str(gui_unavailable()))

#: (plugin, widget) of every model dock of the npe2 manifests, with the choice boxes it has
MODEL_DOCKS = {("workbench-joints", "Joints"): ("joint", "parameter"), ("workbench-muscles", "Muscles"): ("bone", "wrap_axis")}


@pytest.fixture(scope="module")
def template_path(tmp_path_factory):
    from workbench.model.entities import save_model
    from workbench.model.template import upper_limb

    model, meshes = upper_limb()
    return save_model(model, tmp_path_factory.mktemp("template") / "arm" / "model.json", meshes=meshes)


@pytest.fixture(scope="module")
def stray_hinge_path(tmp_path_factory):
    """A forearm annotated from the phantom's true surfaces (``phantom -> reconstruct (truth) ->
    assemble -> annotate_forearm``), its UR hinge then given the stray ``z`` range [0, 2.5e-17]
    that the main job's model carried."""
    from conftest import REPO  # noqa: F401  (the tests' root on sys.path)
    from workbench.pipeline.run import run_recipe

    base = tmp_path_factory.mktemp("annotated")
    recipe = base / "annotate.toml"
    recipe.write_text("\n".join([
        'format = "workbench.recipe/1"', 'name = "annotate_small"',
        '[[steps]]', 'id = "phantom"',
        '[[steps]]', 'id = "reconstruct"', '[steps.parameters]', 'modality = "ct"', 'source = "truth"',
        '[[steps]]', 'id = "assemble"',
        '[[steps]]', 'id = "annotate_forearm"', '[steps.parameters]', 'hinge = { name = "UR", min_deg = -80, max_deg = 85 }', ""]))
    run_recipe(recipe, base / "run")
    path = base / "run" / "annotate_forearm" / "annotated_model" / "model.json"
    document = json.loads(path.read_text())
    (hinge,) = document["joints"]
    hinge["translation"][2].update(max=2.5e-17, rest=2.5e-17)
    stray = path.parent / "stray.json"
    stray.write_text(json.dumps(document))
    return stray


def hooks(viewer) -> dict:
    """The callbacks napari holds on the viewer's layer list, per emitter."""
    return {name: len(emitter.callbacks) for name, emitter in viewer.layers.events.emitters.items()}


def open_dock(viewer, plugin, name):
    from qtpy.QtWidgets import QApplication

    dock, widget = viewer.window.add_plugin_dock_widget(plugin, name)
    QApplication.processEvents()
    return dock, widget


def close_with_the_cross(qtbot, dock):
    from qtpy.QtCore import Qt

    qtbot.mouseClick(dock.titleBarWidget().close_button, Qt.MouseButton.LeftButton)


def choices_of(widget, boxes):
    return {box: getattr(widget, box).choices for box in boxes}


@pytest.mark.parametrize("which", ["template", "stray"])
def test_every_model_dock_from_the_plugins_menu_keeps_its_choices(make_napari_viewer, qtbot, template_path, stray_hinge_path, which):
    from workbench.model.entities import load_model

    path = template_path if which == "template" else stray_hinge_path
    model = load_model(path)
    viewer = make_napari_viewer(show=True)
    baseline = hooks(viewer)
    docks = {}
    for (plugin, name), boxes in MODEL_DOCKS.items():
        dock, widget = open_dock(viewer, plugin, name)
        widget.path.value = path
        assert not widget.status.value.startswith("error"), widget.status.value
        docks[name] = (dock, widget, boxes)
    # every dock drew layers after the others opened: each layer change reset every choice box
    viewer.add_points(np.zeros((1, 3)), name="a new layer")
    viewer.layers.remove("a new layer")
    joints = docks["Joints"][1]
    assert joints.joint.choices == tuple(j.name for j in model.tree_joints())
    assert joints.parameter.choices == tuple(p.name for p in model.joint(joints.joint.value).parameters() if p.free)
    muscles = docks["Muscles"][1]
    assert muscles.bone.choices == tuple(b.name for b in model.bones if b.mesh is not None)
    for _, widget, boxes in docks.values():
        assert all(choices_of(widget, boxes).values()), choices_of(widget, boxes)
    if which == "stray":  # the stray z is fixed: the hinge offers its one angle
        assert joints.parameter.choices == ("theta_r",)
        assert joints.slider.enabled and (joints.slider.min, joints.slider.max) == (-80, 85)
    for dock, widget, _ in docks.values():
        close_with_the_cross(qtbot, dock)
        assert widget.closed
    assert hooks(viewer) == baseline


def test_the_joint_slider_moves_the_elbow_by_keys(make_napari_viewer, qtbot, template_path):
    """Choose UH in the box with the mouse and keys, step the slider with the arrow keys: the
    ulna drawn is the ulna of forward kinematics at the slider's value."""
    import trimesh
    from qtpy.QtCore import Qt
    from qtpy.QtWidgets import QSlider

    from workbench.model import kinematics as kin
    from workbench.model.entities import load_model

    viewer = make_napari_viewer(show=True)
    dock, widget = open_dock(viewer, "workbench-joints", "Joints")
    widget.path.value = template_path
    box = widget.joint.native
    box.setFocus()
    while widget.joint.value != "UH":
        qtbot.keyClick(box, Qt.Key.Key_Down)
    assert widget.parameter.choices == ("theta_u",)
    assert (widget.slider.min, widget.slider.max, widget.slider.value) == (-140, 0, -57)
    slider = widget.slider.native.findChild(QSlider)
    slider.setFocus()
    for _ in range(3):
        qtbot.keyClick(slider, Qt.Key.Key_PageUp)
    value = widget.slider.value
    assert value > -57
    model = load_model(template_path)
    frame = kin.forward_kinematics(model, {"UH": {"theta_u": value}}).bones["ulna"]
    mesh = trimesh.load(template_path.parent / model.bone("ulna").mesh, force="mesh")
    expected = (frame[:3, :3] @ mesh.vertices.T).T + frame[:3, 3]
    np.testing.assert_allclose(np.asarray(viewer.layers["bone ulna"].data[0])[:, ::-1], expected, atol=1e-6)
    close_with_the_cross(qtbot, dock)


def test_the_gui_command_opens_a_model_in_the_model_docks(qtbot, stray_hinge_path, tmp_path):
    """``workbench gui --model MODEL.json`` (in-process): the viewer shows the model, both docks
    have it open, and a screenshot of the 3-D view is written."""
    import imageio.v3 as iio

    from workbench.napari.app import open_model_viewer, screenshot

    viewer, widgets = open_model_viewer(stray_hinge_path, show=True)
    try:
        assert set(widgets) == {"Joints", "Muscles"}
        assert widgets["Joints"].joint.choices == ("UR",) and widgets["Joints"].parameter.choices == ("theta_r",)
        assert {"bone ulna", "bone radius", "reference frames", "relative frames", "action lines"} <= {layer.name for layer in viewer.layers}
        shot = screenshot(viewer, tmp_path / "shot.png", view="stack")
        image = iio.imread(shot)
        assert image.ndim == 3 and image[..., :3].std() > 1.0  # something drawn, not a blank frame
    finally:
        viewer.close()
