"""The topological modeler's docks opened as a user opens them -- from the Plugins menu of a
shown viewer (Xvfb) -- on the upper-limb template and on an annotated forearm whose hinge
carries the stray translational parameter of issue 17 (``z`` in [0, 2.5e-17]): no choice box is
empty, nothing aborts, the controls are driven by mouse and key events, and closing a dock
releases every callback it bound."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from support import gui_unavailable

pytestmark = pytest.mark.skipif(gui_unavailable() is not None, reason=str(gui_unavailable()))

#: (plugin, widget) of every model dock of the npe2 manifests, with the choice boxes it has
MODEL_DOCKS = {("workbench-joints", "Joints"): ("joint", "parameter"), ("workbench-muscles", "Muscles"): ("bone", "wrap_axis"),
               ("workbench-rigid-bodies", "Rigid bodies"): ("bone",), ("workbench-skin", "Skin"): ()}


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
    assert docks["Rigid bodies"][1].bone.choices == muscles.bone.choices
    for skin in model.skins:  # the annotated forearm's skin, coloured by its stored thickness map
        layer = viewer.layers[f"skin {skin.name}"]
        assert np.asarray(layer.data[2]).min() == pytest.approx(skin.thickness_mm["min"], abs=1e-5)
        assert np.asarray(layer.data[2]).max() == pytest.approx(skin.thickness_mm["max"], abs=1e-5)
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
    """Choose UH in the box with keys, step the slider with Page Up in the 3-D view: every bone
    and action line drawn is where forward kinematics puts it at the slider's value."""
    import trimesh
    from qtpy.QtCore import Qt
    from qtpy.QtWidgets import QSlider

    from workbench.model import kinematics as kin
    from workbench.model.entities import load_model
    from workbench.napari.model_view import action_line_paths

    viewer = make_napari_viewer(show=True)
    dock, widget = open_dock(viewer, "workbench-joints", "Joints")
    viewer.dims.ndisplay = 3  # the view the modeler works in (layer updates skip re-slicing there)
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
    posture = kin.forward_kinematics(model, {"UH": {"theta_u": value}})
    # every bone is drawn where it is (those the slider moves were redrawn, the others kept)
    for bone in model.bones:
        mesh = trimesh.load(template_path.parent / bone.mesh, force="mesh")
        frame = posture.bones[bone.name]
        expected = (frame[:3, :3] @ mesh.vertices.T).T + frame[:3, 3]
        np.testing.assert_allclose(np.asarray(viewer.layers[f"bone {bone.name}"].data[0])[:, ::-1], expected, atol=1e-6)
    lines = viewer.layers["action lines"]
    assert set(lines.shape_type) == {"path"} and len(lines.data) == len(model.action_lines)
    for shown, path in zip(lines.data, action_line_paths(model, posture).values()):
        np.testing.assert_allclose(shown, path, atol=1e-9)
    close_with_the_cross(qtbot, dock)


def test_the_gui_command_opens_a_model_in_the_model_docks(stray_hinge_path, tmp_path):
    """``workbench gui --model MODEL.json --screenshot shot.png --view stack`` (its own process,
    as a user runs it) on the model with the stray parameter: no abort, a drawn 3-D frame."""
    import os
    import subprocess
    import sys

    import imageio.v3 as iio

    shot = tmp_path / "shot.png"
    result = subprocess.run([sys.executable, "-m", "workbench.cli", "gui", "--model", str(stray_hinge_path), "--screenshot", str(shot),
                             "--view", "stack"], capture_output=True, text=True, timeout=300, env=os.environ.copy())
    assert result.returncode == 0, result.stderr[-2000:]
    frame = iio.imread(shot)
    assert frame.ndim == 3 and frame.shape[0] > 400 and frame[..., :3].std() > 10


def test_the_model_viewer_docks_both_widgets_on_the_model(make_napari_viewer, stray_hinge_path):
    """What ``--model`` opens, in this process: both docks through their manifests, the model
    loaded in each, bones, frames and action lines drawn."""
    from workbench.napari.app import dock_model

    viewer = make_napari_viewer(show=True)
    widgets = dock_model(viewer, stray_hinge_path)
    assert set(widgets) == {"Joints", "Muscles", "Rigid bodies", "Skin"}
    assert widgets["Joints"].joint.choices == ("UR",) and widgets["Joints"].parameter.choices == ("theta_r",)
    assert {"bone ulna", "bone radius", "reference frames", "relative frames", "action lines", "attachments", "inertia ellipsoids",
            "skin skin"} <= {layer.name for layer in viewer.layers}
    assert viewer.dims.ndisplay == 3


# -- picking on the surface (issue 17, item 2) ----------------------------------------------------
CENTRE = np.array([40.0, -20.0, 15.0])  # the ball's centre, (x, y, z) mm
RADIUS = 10.0


@pytest.fixture(scope="module")
def ball_path(tmp_path_factory):
    """A model of two bones with analytic shapes: a ball (icosphere of radius 10 mm, 10242
    vertices on the sphere) and a pebble (radius 4 mm) 40 mm behind it along +y, on the view
    ray through the ball's centre in the first 3-D view (which must pick the ball, the first
    surface from the camera)."""
    import trimesh

    from workbench.model.entities import Model, save_model

    ball = trimesh.creation.icosphere(subdivisions=5, radius=RADIUS)
    ball.apply_translation(CENTRE)
    pebble = trimesh.creation.icosphere(subdivisions=3, radius=4.0)
    pebble.apply_translation(CENTRE + [0.0, 40.0, 0.0])
    model = Model.model_validate({"bones": [{"name": "ball", "mesh": "meshes/ball.ply"}, {"name": "pebble", "mesh": "meshes/pebble.ply"}]})
    return save_model(model, tmp_path_factory.mktemp("ball") / "model.json", meshes={"meshes/ball.ply": ball, "meshes/pebble.ply": pebble})


def camera_of(viewer):
    return viewer.scene.camera if hasattr(viewer, "scene") else viewer.camera  # renamed in napari 0.9


def canvas_of(viewer):
    # the vispy canvas's Qt widget, where napari receives mouse events; napari has no public handle on it
    return viewer.window._qt_viewer.canvas


def sphere_entry(origin, direction):
    """Where the line ``origin + t direction`` (mm, (x, y, z)) first enters the analytic ball."""
    direction = direction / np.linalg.norm(direction)
    offset = origin - CENTRE
    b = direction @ offset
    t = -b - np.sqrt(b * b - (offset @ offset - RADIUS**2))
    return origin + t * direction


def click(qtbot, viewer, col, row):
    from qtpy.QtCore import QPoint, Qt
    from qtpy.QtWidgets import QApplication

    canvas = canvas_of(viewer).native
    point = QPoint(int(round(col)), int(round(row)))
    qtbot.mouseMove(canvas, point)
    QApplication.processEvents()
    qtbot.mouseClick(canvas, Qt.MouseButton.LeftButton, pos=point)
    QApplication.processEvents()


def brushed_attachment(widget, name):
    widget.attachment_name.value, widget.kind.value = name, "origin"
    widget.add_attachment_button.clicked()
    assert widget.status.value.startswith(f"attachment {name}:"), widget.status.value
    return widget.editor.model.attachment(name)


@pytest.mark.parametrize("angles", [(0.0, 0.0, 90.0), (-25.0, 30.0, 140.0)])
def test_a_click_in_3d_brushes_the_visible_surface_point(make_napari_viewer, qtbot, ball_path, angles):
    """Clicks at three pixels of the 3-D view (orthographic camera): each attachment's centroid
    is within 0.5 mm of where the pixel's view ray enters the analytic sphere; the pebble behind
    behind is never picked; the brushed triangles are highlighted; the brush layer stays active."""
    from qtpy.QtWidgets import QApplication

    from workbench_muscles.napari import BRUSHED_RGBA, BRUSH_LAYER

    viewer = make_napari_viewer(show=True)
    dock, widget = viewer.window.add_plugin_dock_widget("workbench-muscles", "Muscles")
    widget.path.value = ball_path
    viewer.dims.ndisplay = 3
    camera = camera_of(viewer)
    camera.perspective = 0.0
    camera.angles, camera.center, camera.zoom = angles, tuple(CENTRE[::-1]), 12.0  # 12 px per mm
    QApplication.processEvents()
    view = np.asarray(camera.view_direction, float)[::-1]  # (x, y, z)
    up = np.asarray(camera.up_direction, float)[::-1]
    right = np.cross(view[::-1], up[::-1])[::-1]  # napari's right: view x up in its (z, y, x) world
    for index, (dx, dy) in enumerate([(0.0, 0.0), (0.0, -60.0), (48.0, 30.0)]):  # canvas pixels from the centre
        QApplication.processEvents()
        height, width = np.asarray(canvas_of(viewer).size, float)  # the camera centre is the canvas centre
        dx, dy = dx + (np.round(width / 2 + dx) - (width / 2 + dx)), dy + (np.round(height / 2 + dy) - (height / 2 + dy))  # whole pixels
        click(qtbot, viewer, width / 2 + dx, height / 2 + dy)
        assert viewer.layers.selection.active.name == BRUSH_LAYER
        assert widget.bone.value == "ball", widget.status.value
        layer = viewer.layers["bone ball"]
        colours = np.asarray(layer.vertex_colors)
        brushed_vertices = np.unique(np.asarray(layer.data[1])[widget.brushed["ball"]])
        np.testing.assert_allclose(colours[brushed_vertices], np.tile(BRUSHED_RGBA, (len(brushed_vertices), 1)))
        assert len(brushed_vertices) < len(colours) / 10
        origin = CENTRE + (dx * right - dy * up) / camera.zoom
        truth = sphere_entry(origin, view)
        attachment = brushed_attachment(widget, f"site{index}")
        assert attachment.bone == "ball"
        assert np.linalg.norm(np.asarray(attachment.centroid) - truth) <= 0.5
        assert viewer.layers.selection.active.name == BRUSH_LAYER  # drawing the attachment did not move it
        assert len(viewer.layers[BRUSH_LAYER].data) == 0 and viewer.layers["bone ball"].vertex_colors is None
    dock.close()


def test_a_click_in_a_2d_slice_brushes_the_cut_point(make_napari_viewer, qtbot, ball_path):
    """On the axial slice 4 mm above the ball's centre, clicks on the circle where the slice cuts
    the sphere brush attachments centred within 0.5 mm of the clicked points."""
    from qtpy.QtWidgets import QApplication

    from workbench_muscles.napari import BRUSH_LAYER

    viewer = make_napari_viewer(show=True)
    dock, widget = viewer.window.add_plugin_dock_widget("workbench-muscles", "Muscles")
    widget.path.value = ball_path
    viewer.dims.ndisplay = 2
    viewer.dims.set_point(0, CENTRE[2] + 4.0)
    camera = camera_of(viewer)
    camera.center, camera.zoom = tuple(CENTRE[::-1][1:]), 12.0
    QApplication.processEvents()
    cut = np.sqrt(RADIUS**2 - 4.0**2)
    for index, angle in enumerate(np.radians([0.0, 115.0, 250.0])):
        QApplication.processEvents()
        size = np.asarray(canvas_of(viewer).size, float)  # (height, width)
        exact = CENTRE + [cut * np.cos(angle), cut * np.sin(angle), 4.0]
        row, col = np.round((exact[::-1][1:] - np.asarray(camera.center)[-2:]) * camera.zoom + size / 2)
        # the point the whole pixel shows: on the slice plane, within half a pixel (0.04 mm) of the cut
        y, x = (np.array([row, col]) - size / 2) / camera.zoom + np.asarray(camera.center)[-2:]
        truth = np.array([x, y, CENTRE[2] + 4.0])
        assert abs(np.linalg.norm(truth - [CENTRE[0], CENTRE[1], truth[2]]) - cut) < 0.5 / camera.zoom * np.sqrt(2)
        click(qtbot, viewer, col, row)
        assert viewer.layers.selection.active.name == BRUSH_LAYER and widget.bone.value == "ball"
        attachment = brushed_attachment(widget, f"cut{index}")
        assert np.linalg.norm(np.asarray(attachment.centroid) - truth) <= 0.5
    dock.close()


def test_a_drag_turns_the_camera_and_brushes_nothing(make_napari_viewer, qtbot, ball_path):
    from qtpy.QtCore import QPoint, Qt
    from qtpy.QtWidgets import QApplication

    from workbench_muscles.napari import BRUSH_LAYER

    viewer = make_napari_viewer(show=True)
    dock, widget = viewer.window.add_plugin_dock_widget("workbench-muscles", "Muscles")
    widget.path.value = ball_path
    viewer.dims.ndisplay = 3
    camera = camera_of(viewer)
    camera.center, camera.zoom = tuple(CENTRE[::-1]), 12.0
    QApplication.processEvents()
    before = tuple(camera.angles)
    canvas = canvas_of(viewer).native
    height, width = np.asarray(canvas_of(viewer).size, float)
    start, end = QPoint(int(width / 2), int(height / 2)), QPoint(int(width / 2) + 80, int(height / 2) + 20)
    qtbot.mousePress(canvas, Qt.MouseButton.LeftButton, pos=start)
    for step in range(1, 9):
        qtbot.mouseMove(canvas, start + (end - start) * step / 8)
        QApplication.processEvents()
    qtbot.mouseRelease(canvas, Qt.MouseButton.LeftButton, pos=end)
    QApplication.processEvents()
    assert len(viewer.layers[BRUSH_LAYER].data) == 0
    assert tuple(camera.angles) != before
    dock.close()


def test_an_attachment_brushed_by_a_click_is_saved_and_reopened(make_napari_viewer, qtbot, ball_path, tmp_path):
    """Brush by a click, type a 'save to' file, press *save* with the mouse: the model field (and
    the open model) stay as they were, and the file reopened in a new dock holds the attachment."""
    from qtpy.QtCore import Qt
    from qtpy.QtWidgets import QApplication, QLineEdit

    from workbench.model.entities import load_model

    viewer = make_napari_viewer(show=True)
    dock, widget = viewer.window.add_plugin_dock_widget("workbench-muscles", "Muscles")
    widget.path.value = ball_path
    viewer.dims.ndisplay = 3
    camera = camera_of(viewer)
    camera.angles, camera.center, camera.zoom = (0.0, 0.0, 90.0), tuple(CENTRE[::-1]), 12.0
    QApplication.processEvents()
    height, width = np.asarray(canvas_of(viewer).size, float)
    click(qtbot, viewer, width / 2, height / 2)
    attachment = brushed_attachment(widget, "site")
    target = tmp_path / "edited" / "model.json"
    field = widget.save_path.native.findChild(QLineEdit)
    field.setFocus()
    qtbot.keyClicks(field, str(target))
    qtbot.keyClick(field, Qt.Key.Key_Return)
    qtbot.mouseClick(widget.save_button.native, Qt.MouseButton.LeftButton)
    assert widget.status.value.startswith("saved"), widget.status.value
    assert widget.path.value == ball_path and "site" in {a.name for a in widget.editor.model.attachments}
    assert [a.name for a in load_model(ball_path).attachments] == []  # the source untouched
    close_with_the_cross(qtbot, dock)
    dock, reopened = viewer.window.add_plugin_dock_widget("workbench-muscles", "Muscles")
    reopened.path.value = target
    saved = reopened.editor.model.attachment("site")
    assert saved.triangles == attachment.triangles and saved.centroid == pytest.approx(attachment.centroid)
    assert reopened.bone.choices == ("ball", "pebble")
    close_with_the_cross(qtbot, dock)


# -- rigid bodies and skin (issue 17, item 4) -----------------------------------------------------
def type_into(qtbot, widget, text):
    """Replace the text of ``widget``'s line edit (a FileEdit's, a spin box's) by typing ``text`` and Return."""
    from qtpy.QtCore import Qt
    from qtpy.QtWidgets import QAbstractSpinBox, QLineEdit

    native = widget.native
    field = native.lineEdit() if isinstance(native, QAbstractSpinBox) else native.findChild(QLineEdit) or native
    field.setFocus()
    field.selectAll()
    qtbot.keyClicks(field, text)
    qtbot.keyClick(field, Qt.Key.Key_Return)


def choose_by_keys(qtbot, combo, value):
    from qtpy.QtCore import Qt

    combo.native.setFocus()
    for _ in range(len(combo.choices)):
        if combo.value == value:
            return
        qtbot.keyClick(combo.native, Qt.Key.Key_Down)
    assert combo.value == value


def press(qtbot, button):
    from qtpy.QtCore import Qt

    qtbot.mouseClick(button.native, Qt.MouseButton.LeftButton)


def test_the_rigid_body_dock_sets_a_cylinder_from_a_typed_density(make_napari_viewer, qtbot, template_path, tmp_path):
    """On the template: choose the humerus by keys, click *fit cylinder* (the green cylinder is
    the minimum enclosing cylinder of the humerus mesh), type 1100 kg/m^3, click *set rigid body*
    and *save* to a new file; reopened, the humerus' mass is 1100 x pi r^2 h and its inertia the
    cylinder's closed form, and its inertia ellipsoid has the closed-form semi-axes
    r sqrt(5)/2, r sqrt(5)/2, h sqrt(5/12) about its centre of mass."""
    import trimesh

    from workbench.model import kinematics as kin
    from workbench.model.entities import load_model
    from workbench_rigid_bodies import fit_cylinder

    viewer = make_napari_viewer(show=True)
    dock, widget = open_dock(viewer, "workbench-rigid-bodies", "Rigid bodies")
    widget.path.value = template_path
    assert {"inertia ellipsoids", "wrap surfaces", "attachments", "action lines"} <= {layer.name for layer in viewer.layers}
    choose_by_keys(qtbot, widget.bone, "clavicle")
    press(qtbot, widget.set_button)  # the clavicle has no rigid body and no cylinder: refused in the status line
    assert widget.status.value == "error: bone 'clavicle' has no cylinder yet: fit one first"
    choose_by_keys(qtbot, widget.bone, "humerus")
    press(qtbot, widget.fit_button)
    assert widget.status.value.startswith("fitted"), widget.status.value
    _, radius, height = fit_cylinder(trimesh.load(template_path.parent / "meshes" / "humerus.ply", force="mesh"))
    cylinder = np.asarray(viewer.layers["cylinder"].data[0])[:, ::-1]  # (x, y, z) mm in O0
    model = load_model(template_path)
    frame = model.bone("humerus").frame @ widget.editor.cylinder("humerus").frame
    local = (cylinder - frame[:3, 3]) @ np.asarray(frame)[:3, :3]
    assert np.abs(local[:, 2]).max() == pytest.approx(height / 2, rel=1e-9)
    assert np.hypot(local[:, 0], local[:, 1]).max() == pytest.approx(radius, rel=1e-9)
    assert widget.given.value.startswith("density")
    type_into(qtbot, widget.amount, "1100")
    assert widget.amount.value == 1100.0
    assert widget.preview.value.startswith(f"to set: mass {1100 * np.pi * radius**2 * height * 1e-9:.4g} kg"), widget.preview.value
    press(qtbot, widget.set_button)
    assert widget.status.value.startswith("humerus: mass"), widget.status.value
    target = tmp_path / "bodies" / "model.json"
    type_into(qtbot, widget.save_path, str(target))
    press(qtbot, widget.save_button)
    assert widget.status.value.startswith("saved"), widget.status.value
    close_with_the_cross(qtbot, dock)
    dock, reopened = open_dock(viewer, "workbench-rigid-bodies", "Rigid bodies")
    reopened.path.value = target
    body = reopened.editor.model.bone("humerus").rigid_body
    mass = 1100 * np.pi * radius**2 * height * 1e-9  # kg: kg/m^3 x mm^3 x 1e-9 m^3/mm^3
    assert body.mass_kg == pytest.approx(mass, rel=1e-12)
    assert (body.cylinder.radius_mm, body.cylinder.height_mm) == pytest.approx((radius, height), rel=1e-12)
    transverse = mass * (radius**2 / 4 + height**2 / 12)
    np.testing.assert_allclose(body.inertia_kg_mm2, np.diag([transverse, transverse, mass * radius**2 / 2]), rtol=1e-12)
    # the humerus' ellipsoid in the drawn layer: centred on the centre of mass, closed-form extents along the cylinder frame
    drawn = np.asarray(viewer.layers["inertia ellipsoids"].data[0])[:, ::-1]
    bodies = [b.name for b in reopened.editor.model.bones if b.rigid_body is not None]
    count = len(drawn) // len(bodies)
    index = bodies.index("humerus")
    inertial = kin.forward_kinematics(reopened.editor.model).bones["humerus"] @ np.asarray(body.inertial_frame)
    local = (drawn[index * count:(index + 1) * count] - inertial[:3, 3]) @ inertial[:3, :3]
    np.testing.assert_allclose(np.abs(local).max(axis=0), [radius * np.sqrt(5) / 2] * 2 + [height * np.sqrt(5 / 12)], rtol=1e-9)
    # give the mass instead: the entry converts through the chosen bone's cylinder volume
    choose_by_keys(qtbot, reopened.bone, "humerus")
    assert reopened.cylinder_info.value.startswith(f"cylinder r {radius:.2f} mm") and f"now: mass {mass:.4g} kg" in reopened.cylinder_info.value
    choose_by_keys(qtbot, reopened.given, "mass (kg)")
    assert reopened.amount.value == pytest.approx(mass, abs=1e-6)
    close_with_the_cross(qtbot, dock)


R_OUTER, R_INNER = 30.0, 26.0


@pytest.fixture(scope="module")
def sphere_files(tmp_path_factory):
    """Two concentric spheres (r 30 and 26 mm; different subdivisions, so no vertices line up)
    about a point beside the template's arm, as PLY files; and the inner mesh's largest dip
    inside its sphere (mm), the thickness map's only error."""
    import trimesh

    folder = tmp_path_factory.mktemp("skin")
    centre = np.array([300.0, 100.0, -600.0])
    outer, inner = trimesh.creation.icosphere(subdivisions=4, radius=R_OUTER), trimesh.creation.icosphere(subdivisions=3, radius=R_INNER)
    for mesh, name in ((outer, "outer.ply"), (inner, "inner.ply")):
        mesh.apply_translation(centre)
        mesh.export(folder / name)
    dip = R_INNER - float(np.min(np.einsum("ij,ij->i", inner.triangles_center - centre, inner.face_normals)))
    return folder / "outer.ply", folder / "inner.ply", dip


def test_the_skin_dock_attaches_two_spheres_and_shows_their_thickness(make_napari_viewer, qtbot, template_path, sphere_files, tmp_path):
    """On the template: type the outer and inner sphere files, click *attach*: the outer sphere
    is drawn coloured by thickness r_out - r_in = 4 mm (to the inner mesh's faceting), the status
    line gives min / median / max; saved and reopened, the same map is drawn from the file."""
    outer, inner, dip = sphere_files
    viewer = make_napari_viewer(show=True)
    dock, widget = open_dock(viewer, "workbench-skin", "Skin")
    widget.path.value = template_path
    assert widget.status.value.startswith("no skin yet"), widget.status.value
    press(qtbot, widget.attach_button)
    assert widget.status.value == "error: choose the outer surface file"
    type_into(qtbot, widget.outer, str(outer))
    type_into(qtbot, widget.inner, str(inner))
    press(qtbot, widget.attach_button)
    assert widget.status.value.startswith("skin skin: thickness min"), widget.status.value
    layer = viewer.layers["skin skin"]
    thickness = np.asarray(layer.data[2])
    assert len(thickness) == len(layer.data[0]) == 2562
    rounding = 2e-4  # mm: the PLY files hold float32 vertices, 6e-5 mm apart at 600 mm from the origin
    assert R_OUTER - R_INNER - rounding <= thickness.min() and thickness.max() <= R_OUTER - R_INNER + dip + rounding
    low, median, high = map(float, re.match(r"skin skin: thickness min ([\d.]+), median ([\d.]+), max ([\d.]+) mm", widget.status.value).groups())
    assert (low, median, high) == pytest.approx((thickness.min(), np.median(thickness), thickness.max()), abs=0.006)
    assert tuple(layer.contrast_limits) == pytest.approx((thickness.min(), thickness.max()))
    target = tmp_path / "skinned" / "model.json"
    type_into(qtbot, widget.save_path, str(target))
    press(qtbot, widget.save_button)
    assert widget.status.value.startswith("saved"), widget.status.value
    close_with_the_cross(qtbot, dock)
    viewer.layers.remove("skin skin")
    dock, reopened = open_dock(viewer, "workbench-skin", "Skin")
    reopened.path.value = target
    assert reopened.status.value.startswith("skin skin: thickness min"), reopened.status.value
    np.testing.assert_allclose(np.asarray(viewer.layers["skin skin"].data[2]), thickness, atol=1e-6)  # float32 in the PLY
    (skin,) = reopened.editor.model.skins
    assert skin.thickness_mm["max"] == pytest.approx(thickness.max(), abs=1e-6)
    close_with_the_cross(qtbot, dock)


def test_the_model_view_draws_every_part_and_redraws_only_what_moved(make_napari_viewer, template_path):
    """One 3-D scene of the template: bones, frames, cones, action lines, attachments, wrapping
    surfaces and inertia ellipsoids.  Moving the elbow gives the attachments their new places
    (those on the ulna and radius moved, the others not) and leaves the wrapping surfaces (on the
    humerus) and the shoulder's ellipsoids' layer data untouched."""
    from workbench.model import kinematics as kin
    from workbench.model.entities import load_model
    from workbench.napari.model_view import attachment_points, show_model

    model = load_model(template_path)
    viewer = make_napari_viewer(show=True)
    viewer.dims.ndisplay = 3
    show_model(viewer, model, template_path.parent, kin.forward_kinematics(model), inertia=True)
    names = {layer.name for layer in viewer.layers}
    assert {"reference frames", "relative frames", "cone GH", "action lines", "attachments", "wrap surfaces", "inertia ellipsoids"} <= names
    assert {f"bone {b.name}" for b in model.bones} <= names
    before = np.asarray(viewer.layers["attachments"].data).copy()
    assert {w.bone for w in model.wrap_surfaces} == {"humerus"}
    updates = {name: [] for name in ("wrap surfaces", "attachments", "bone humerus", "bone radius")}
    for name, seen in updates.items():
        viewer.layers[name].events.data.connect(seen.append)
    bent = kin.forward_kinematics(model, {"UH": {"theta_u": -120.0}})
    show_model(viewer, model, template_path.parent, bent)
    # nothing on the humerus moved: neither it nor its wrapping surfaces were given new data
    assert not updates["wrap surfaces"] and not updates["bone humerus"] and updates["attachments"] and updates["bone radius"]
    after = np.asarray(viewer.layers["attachments"].data)
    np.testing.assert_allclose(after, attachment_points(model, bent))
    moved = np.linalg.norm(after - before, axis=1) > 1e-9
    assert moved.tolist() == [a.bone in ("ulna", "radius") for a in model.attachments] and moved.any()
    radius_com = (bent.bones["radius"] @ np.asarray(model.bone("radius").rigid_body.inertial_frame))[:3, 3]
    drawn = np.asarray(viewer.layers["inertia ellipsoids"].data[0])[:, ::-1]  # the layer shown follows the pose
    bodies = [b.name for b in model.bones if b.rigid_body is not None]
    count = len(drawn) // len(bodies)
    np.testing.assert_allclose(drawn[bodies.index("radius") * count:(bodies.index("radius") + 1) * count].mean(axis=0), radius_com, atol=1e-6)
    show_model(viewer, model, template_path.parent, bent, inertia=False)
    assert "inertia ellipsoids" not in viewer.layers
