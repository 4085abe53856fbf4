"""The labelling dock widget driven like a user would, on the phantom (Xvfb; skipped without
a display or napari).  Contours are checked against the phantom's ground truth."""

import json

import numpy as np
import pytest
from support import distance_to_truth, gui_unavailable, phantom_contour, wait_idle

pytestmark = pytest.mark.skipif(gui_unavailable() is not None, reason=str(gui_unavailable()))


@pytest.fixture(scope="module")
def ct_file(phantom, tmp_path_factory):
    from workbench.io import write_volume

    return write_volume(phantom.ct, tmp_path_factory.mktemp("ct") / "forearm.nii.gz")


@pytest.fixture
def ct_copy(ct_file, tmp_path):
    """A private copy of the CT file, so each test has its own session sidecar."""
    target = tmp_path / ct_file.name
    target.write_bytes(ct_file.read_bytes())
    return target


def open_labelling(make_napari_viewer, path, **widget_options):
    from workbench.napari.widget import LabellingWidget

    viewer = make_napari_viewer()
    (image,) = viewer.open(path, plugin="anatomy-workbench")
    widget = LabellingWidget(viewer, **widget_options)
    viewer.window.add_dock_widget(widget, name="Labelling")
    assert widget.image_layer is image
    return viewer, widget


def draw(widget, structure, slice_index, points):
    """What the polygon tool does: add a polygon to the structure's layer on the shown slice."""
    from workbench.napari.labelling import slice_to_data

    widget.go_to_slice(slice_index)
    layer = widget._layers[structure]
    layer.add_polygons([slice_to_data(widget.axis, slice_index, points)])
    return layer


def drawn_contours(layer, axis="axial"):
    from workbench.napari.labelling import data_to_slice

    return [data_to_slice(axis, vertices) for vertices in layer.data]


def add_structure_by_hand(widget, name, preset):
    widget.new_name.value = name
    widget.new_preset.value = preset
    widget.add_button.native.click()
    assert widget.structure_choice.value == name and widget.preset_choice.value == preset


def test_draw_fit_propagate_undo_save_reopen(make_napari_viewer, qtbot, phantom, ct_copy, tmp_path):
    viewer, widget = open_labelling(make_napari_viewer, ct_copy)
    image = widget.image_layer
    assert np.allclose(image.scale, phantom.ct.spacing) and np.allclose(image.translate, phantom.ct.origin[::-1])
    add_structure_by_hand(widget, "radius", "bone")
    layer = draw(widget, "radius", 8, phantom_contour(phantom, "rough", "radius", 8))
    assert [c.slice for c in widget.session.contours()] == [8]  # the drawing reached the session
    layer.selected_data = {0}
    widget.fit_button.native.click()
    wait_idle(qtbot, widget)
    (fitted,) = drawn_contours(layer)
    assert fitted[0] == 8
    median, p90 = distance_to_truth(phantom, fitted[1], "radius", 8)
    assert median < 0.15 and p90 < 0.4, (median, p90)
    assert "converged" in widget.quality.value and "radius, slice 8" in widget.quality.value

    widget.next_button.native.click()
    wait_idle(qtbot, widget)
    assert widget.current_slice() == 9
    by_slice = dict(drawn_contours(layer))
    assert sorted(by_slice) == [8, 9]
    assert distance_to_truth(phantom, by_slice[9], "radius", 9)[0] < 0.15

    widget.undo_button.native.click()
    assert [s for s, _ in drawn_contours(layer)] == [8]
    widget.redo_button.native.click()
    assert sorted(s for s, _ in drawn_contours(layer)) == [8, 9]

    out = tmp_path / "radius.json"
    viewer.layers.selection = {layer}
    viewer.layers.save(str(out), selected=True, plugin="anatomy-workbench")  # File > Save Selected Layers
    from workbench.contours import load_document

    saved = load_document(out)
    assert saved.spacing == tuple(phantom.ct.spacing) and {c.slice for c in saved.contours} == {8, 9}
    assert all(distance_to_truth(phantom, c.array(), "radius", c.slice)[0] < 0.15 for c in saved.contours)

    sidecar = ct_copy.parent / (ct_copy.name + ".workbench-session.json")
    widget.session.flush()  # autosaves are written on a background thread
    assert json.loads(sidecar.read_text())["format"] == "workbench.session/1"
    viewer.close()
    viewer, reopened = open_labelling(make_napari_viewer, ct_copy)
    assert "restored 1 structure(s) and 2 contour(s)" in reopened.status.value
    restored = dict(drawn_contours(reopened._layers["radius"]))
    assert sorted(restored) == [8, 9] and np.allclose(restored[9], by_slice[9], atol=1e-3)


def test_keyboard_shortcuts_fit_and_undo(make_napari_viewer, qtbot, phantom, ct_copy):
    viewer, widget = open_labelling(make_napari_viewer, ct_copy, autosave=False)
    widget.add_structure("ulna", preset="bone")
    layer = draw(widget, "ulna", 5, phantom_contour(phantom, "rough", "ulna", 5))
    from qtpy.QtCore import Qt

    from workbench.napari.widget import SHORTCUTS

    assert SHORTCUTS["g"][0] == "fit_selected" and SHORTCUTS["Control-Z"][0] == "undo"
    canvas = viewer.window._qt_viewer.canvas.native  # real key presses, as napari receives them
    qtbot.keyClick(canvas, Qt.Key.Key_G)
    wait_idle(qtbot, widget)
    assert distance_to_truth(phantom, drawn_contours(layer)[0][1], "ulna", 5)[0] < 0.15
    qtbot.keyClick(canvas, Qt.Key.Key_K)
    wait_idle(qtbot, widget)
    assert sorted(s for s, _ in drawn_contours(layer)) == [5, 6] and widget.current_slice() == 6
    qtbot.keyClick(canvas, Qt.Key.Key_Z, Qt.KeyboardModifier.ControlModifier)
    assert [s for s, _ in drawn_contours(layer)] == [5]


def test_fit_range_in_background_with_progress_and_cancel(make_napari_viewer, qtbot, phantom, ct_copy, monkeypatch):
    import time

    from workbench.napari.labelling import Labeller

    viewer, widget = open_labelling(make_napari_viewer, ct_copy, autosave=False)
    widget.add_structure("ulna", preset="bone")
    layer = draw(widget, "ulna", 2, phantom_contour(phantom, "rough", "ulna", 2))
    # a bone fit takes well under a millisecond: slowed down, the whole range cannot finish
    # before the main thread handles the progress signal and cancels
    fast = Labeller.fit
    monkeypatch.setattr(Labeller, "fit", lambda self, *args, **kwargs: (time.sleep(0.05), fast(self, *args, **kwargs))[1])
    worker = widget.fit_range(2, 13)
    worker.yielded.connect(lambda progress: progress[0] == 3 and widget.cancel())
    wait_idle(qtbot, widget)
    monkeypatch.undo()
    cancelled = sorted(s for s, _ in drawn_contours(layer))
    assert cancelled[0] == 2 and 3 <= len(cancelled) < 12  # stopped early, kept what was fitted
    widget.range_start.value, widget.range_stop.value = 2, 13
    widget.range_button.native.click()
    wait_idle(qtbot, widget)
    assert widget.progress.value == widget.progress.max == 12
    contours = dict(drawn_contours(layer))
    assert sorted(contours) == list(range(2, 14))
    for k, points in contours.items():
        assert distance_to_truth(phantom, points, "ulna", k)[0] < 0.15, k
    widget.undo()  # the whole range is one step
    assert sorted(s for s, _ in drawn_contours(layer)) == cancelled


def test_axis_switch_reorients_without_reloading(make_napari_viewer, qtbot, phantom, ct_copy):
    viewer, widget = open_labelling(make_napari_viewer, ct_copy, autosave=False)
    widget.add_structure("skin", preset="skin")
    draw(widget, "skin", 8, phantom_contour(phantom, "rough", "skin", 8))
    image, data = widget.image_layer, widget.image_layer.data
    widget.axis_choice.value = "coronal"
    assert tuple(viewer.dims.order) == (1, 0, 2) and viewer.layers[image.name] is image and image.data is data
    assert len(widget._layers["skin"].data) == 0  # axial contours are not shown on coronal slices
    assert widget.range_stop.max == phantom.ct.shape[1] - 1
    # a coronal polygon: rows are z, columns are x
    box = np.array([[2.0, 40.0], [2.0, 150.0], [13.0, 150.0], [13.0, 40.0]])
    draw(widget, "skin", 96, box)
    assert [(c.axis, c.slice) for c in widget.session.contours(axis="coronal")] == [("coronal", 96)]
    vertices = widget._layers["skin"].data[0]
    assert np.allclose(vertices[:, 1], 96) and np.allclose(vertices[:, [0, 2]], box)
    widget.set_axis("axial")
    assert tuple(viewer.dims.order) == (0, 1, 2) and [s for s, _ in drawn_contours(widget._layers["skin"])] == [8]


def test_parameter_panel_edits_and_resets(make_napari_viewer, phantom, ct_copy):
    viewer, widget = open_labelling(make_napari_viewer, ct_copy, autosave=False)
    widget.add_structure("flexors", preset="muscle")
    editor = widget.parameters.editors["capture_range"]
    assert editor.value == 3.5 and editor.label.endswith("(mm)")  # lengths in mm (7 px at 0.5 mm)
    editor.value = 4.5
    assert widget.session.state.structure("flexors").parameters().capture_range == 4.5
    widget.parameters.editors["polarity"].value = "dark_inside"
    assert dict(widget.session.state.structure("flexors").overrides) == {"capture_range": 4.5, "polarity": "dark_inside"}
    widget.parameters.editors["channel"].value = "colour_distance"
    colour = widget.parameters.editors["colour"]
    colour.value = "142, 40"
    colour.native.editingFinished.emit()
    assert "three numbers" in widget.status.value and colour.value == ""  # refused, panel shows the session again
    colour.value = "142, 40, 42"
    colour.native.editingFinished.emit()
    params = widget.session.state.structure("flexors").parameters()
    assert params.channel == "colour_distance" and params.colour == (142.0, 40.0, 42.0)
    widget.parameters.reset_button.native.click()
    assert widget.session.state.structure("flexors").overrides == () and editor.value == 3.5
    widget.undo()
    assert editor.value == 4.5 and colour.value == "142, 40, 42"


def test_preprocessing_preview_shows_the_snake_input(make_napari_viewer, phantom, ct_copy):
    viewer, widget = open_labelling(make_napari_viewer, ct_copy, autosave=False)
    widget.add_structure("radius", preset="bone")
    widget.go_to_slice(6)
    widget.preview_check.value = True
    preview = viewer.layers["snake input"]
    params = widget.session.state.structure("radius").parameters()
    assert np.allclose(preview.data[0], widget.labeller.snake_input("axial", params, 6))
    assert np.isclose(preview.translate[0], widget.image_layer.translate[0] + 6 * phantom.ct.spacing[0])
    widget.parameters.editors["smoothing"].value = 3.0  # heavier smoothing, blurrier preview
    widget.go_to_slice(7)
    assert np.allclose(viewer.layers["snake input"].data[0], widget.labeller.snake_input("axial", params.__class__(**{**params.__dict__, "smoothing": 3.0}), 7))
    widget.preview_check.value = False
    assert "snake input" not in viewer.layers


def test_corrupt_sidecar_is_reported_and_backed_up(make_napari_viewer, ct_copy):
    sidecar = ct_copy.parent / (ct_copy.name + ".workbench-session.json")
    sidecar.write_text('{"format": "workbench.session/1", "structures": [')
    viewer, widget = open_labelling(make_napari_viewer, ct_copy)
    assert "not valid JSON" in widget.status.value and "kept it as" in widget.status.value
    backups = list(ct_copy.parent.glob("*.corrupt-*"))
    assert len(backups) == 1 and backups[0].read_text().endswith("[")
    widget.add_structure("skin", preset="skin")
    widget.session.flush()
    assert json.loads(sidecar.read_text())["structures"][0]["name"] == "skin"
    assert backups[0].read_text().endswith("[")


def test_weak_stretches_layer_and_label_volume(make_napari_viewer, qtbot, phantom, ct_copy):
    viewer, widget = open_labelling(make_napari_viewer, ct_copy, autosave=False)
    widget.add_structure("radius", preset="bone")
    from workbench.napari.labelling import import_document
    from workbench.contours import parse_document

    truth = parse_document(phantom.truth["ct"])
    truth = truth.model_copy(update={"contours": [c for c in truth.contours if c.label == "radius"]})
    import_document(widget.session, truth)
    widget.set_stack_view(True)
    assert viewer.dims.ndisplay == 3
    labels = viewer.layers["labels"].data
    ours, true = labels == 1, np.isin(phantom.ct_labels.array, [6, 7])
    assert (ours & true).sum() / (ours | true).sum() > 0.95
    widget.set_stack_view(False)
    # a polygon drawn half on the bone and half through soft tissue has weak stretches
    widget.go_to_slice(8)
    rough = phantom_contour(phantom, "rough", "radius", 8)
    widget.session.remove_contours([c.uid for c in widget.session.contours(slice=8)])
    centre = rough.mean(axis=0)
    squashed = centre + (rough - centre) * np.array([1.0, 2.2])
    draw(widget, "radius", 8, squashed)
    widget.fit_selected()
    wait_idle(qtbot, widget)
    (record,) = widget.session.contours(slice=8)
    assert record.weak.any()
    assert len(viewer.layers["weak stretches"].data) >= 1


def test_reference_views_follow_the_cursor_and_show_the_labels(make_napari_viewer, qtbot, phantom, ct_copy):
    viewer, widget = open_labelling(make_napari_viewer, ct_copy, autosave=False)
    widget.add_structure("radius", preset="bone")
    draw(widget, "radius", 8, phantom_contour(phantom, "truth", "radius", 8))
    widget.reference_check.value = True
    views = widget.reference_views
    coronal, sagittal = views.models
    assert views.axes == ["coronal", "sagittal"] and tuple(coronal.dims.order) == (1, 0, 2) and tuple(sagittal.dims.order) == (2, 0, 1)
    assert coronal.layers[0].data is widget.image_layer.data  # shared, not copied
    centre = phantom_contour(phantom, "truth", "radius", 8).mean(axis=0)
    viewer.cursor.position = tuple(widget.image_layer.data_to_world((8, *centre)))
    for model, axis in ((coronal, 1), (sagittal, 2)):
        index = model.layers[0].world_to_data(model.dims.point)[axis]
        assert abs(index - centre[axis - 1]) < 0.5
    qtbot.waitUntil(lambda: (coronal.layers["labels"].data == 1).any(), timeout=5000)
    row = int(round(centre[0]))
    across = coronal.layers["labels"].data[:, row, :]  # the coronal plane through the radius
    assert set(np.flatnonzero(across.any(axis=1))) == {8}  # labelled on slice 8 only
    widget.set_axis("coronal")
    assert widget.reference_views.axes == ["axial", "sagittal"]
    widget.reference_check.value = False
    assert widget.reference_views is None and "Reference views" not in viewer.window.dock_widgets


def test_snap_preview_on_hover_does_not_commit(make_napari_viewer, qtbot, phantom, ct_copy):
    viewer, widget = open_labelling(make_napari_viewer, ct_copy, autosave=False)
    widget.add_structure("radius", preset="bone")
    rough = phantom_contour(phantom, "rough", "radius", 8)
    layer = draw(widget, "radius", 8, rough)
    widget.snap_check.value = True
    undo_depth = len(widget.session._undo)
    from workbench.napari.labelling import slice_to_data

    vertex = layer.data_to_world(slice_to_data("axial", 8, rough[:1])[0])
    worker = widget.hover(vertex)
    assert worker is not None
    qtbot.waitUntil(lambda: "snap preview" in viewer.layers and len(viewer.layers["snap preview"].data) == 1, timeout=10000)
    preview = viewer.layers["snap preview"].data[0]
    assert np.allclose(preview[:, 0], 8)
    assert distance_to_truth(phantom, preview[:, 1:], "radius", 8)[0] < 0.15  # where G would put it
    (record,) = widget.session.contours()
    assert record.fit is None and len(widget.session._undo) == undo_depth  # nothing committed
    assert widget.hover(vertex) is None  # same contour: no second fit
    widget.hover(layer.data_to_world((8.0, 1.0, 1.0)))  # off every contour: preview cleared
    assert len(viewer.layers["snap preview"].data) == 0


def test_structure_list_add_rename_recolour_delete(make_napari_viewer, ct_copy):
    viewer, widget = open_labelling(make_napari_viewer, ct_copy, autosave=False)
    add_structure_by_hand(widget, "radius", "bone")
    add_structure_by_hand(widget, "skin", "skin")
    assert list(widget.structure_choice.choices) == [None, "radius", "skin"] and "skin" in viewer.layers
    widget.new_name.value = "skin"
    widget.add_button.native.click()
    assert "already exists" in widget.status.value and widget.session.state.structure("radius").preset == "bone"
    widget.structure_choice.value = "radius"
    widget.name_edit.value = "Radius"
    widget.rename_button.native.click()
    assert "Radius" in viewer.layers and "radius" not in viewer.layers and widget.structure_choice.value == "Radius"
    widget.colour_edit.value = "#ff0000"
    widget.colour_edit.native.editingFinished.emit()
    assert widget.session.state.structure("Radius").colour == "#ff0000"
    from napari.utils.colormaps.standardize_color import transform_color

    assert np.allclose(transform_color(viewer.layers["Radius"].current_edge_color)[0], [1, 0, 0, 1])
    widget.preset_choice.value = "muscle"
    assert widget.session.state.structure("Radius").preset == "muscle"
    widget.delete_button.native.click()
    assert "Radius" not in viewer.layers and list(widget.structure_choice.choices) == [None, "skin"]
    widget.undo_button.native.click()
    assert "Radius" in viewer.layers and widget.session.state.structure("Radius").preset == "muscle"


def test_deleting_and_dragging_shapes_are_undoable_edits(make_napari_viewer, qtbot, phantom, ct_copy):
    viewer, widget = open_labelling(make_napari_viewer, ct_copy, autosave=False)
    widget.add_structure("ulna", preset="bone")
    layer = draw(widget, "ulna", 4, phantom_contour(phantom, "rough", "ulna", 4))
    draw(widget, "ulna", 5, phantom_contour(phantom, "rough", "ulna", 5))
    widget.go_to_slice(4)
    widget.fit_selected()
    wait_idle(qtbot, widget)
    (fitted,) = widget.session.contours(slice=4)
    assert fitted.fit is not None
    # drag one vertex the way napari's direct-select mode does it
    index = int(np.flatnonzero(layer.features["uid"].to_numpy() == fitted.uid)[0])
    vertices = layer.data[index].copy()
    vertices[0, 1:] += (3.0, -2.0)
    layer._data_view.edit(index, vertices)
    layer.events.data(value=layer.data, action="changed", data_indices=(index,), vertex_indices=((0,),))
    edited = widget.session.contour(fitted.uid)
    assert edited.fit is None and np.allclose(edited.points[0], fitted.points[0] + (3.0, -2.0))
    assert np.allclose(edited.rough, edited.points)  # the next fit starts from the edit
    # delete the slice-5 polygon with the layer's own delete
    other = int(np.flatnonzero(layer.features["uid"].to_numpy() != fitted.uid)[0])
    layer.selected_data = {other}
    layer.remove_selected()
    assert [c.slice for c in widget.session.contours()] == [4]
    widget.undo()
    assert sorted(c.slice for c in widget.session.contours()) == [4, 5] and len(layer.data) == 2
    widget.undo()
    assert widget.session.contour(fitted.uid).fit is not None
    restored = dict(drawn_contours(layer))
    assert np.allclose(restored[4], fitted.points)


def test_plain_napari_finds_the_plugin_widget_and_samples(make_napari_viewer, phantom):
    viewer = make_napari_viewer()
    viewer.open_sample("anatomy-workbench", "forearm_cryo")
    dock, widget = viewer.window.add_plugin_dock_widget("anatomy-workbench", "Labelling")
    assert type(widget).__name__ == "LabellingWidget" and widget.image_layer.rgb
    assert widget.labeller.volume.shape == phantom.cryo.shape and np.allclose(widget.image_layer.scale, phantom.cryo.spacing)
