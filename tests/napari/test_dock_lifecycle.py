"""The labelling dock's lifetime and its parts driven by real mouse and key events (Xvfb;
skipped without a display or napari): opened and closed as a user does it, from the Plugins
menu and the dock's ✕, it leaves no key binding, mouse callback or event connection behind,
and a second dock never answers twice."""

import numpy as np
import pytest
from support import distance_to_truth, gui_unavailable, phantom_contour, wait_idle

pytestmark = pytest.mark.skipif(gui_unavailable() is not None, reason=str(gui_unavailable()))

CYCLES = 20


@pytest.fixture
def ct_copy(phantom, tmp_path):
    from workbench.io import write_volume

    return write_volume(phantom.ct, tmp_path / "forearm.nii.gz")


def hooks(viewer) -> dict:
    """Every callback napari holds on the viewer and its layers, counted per emitter and per
    callback list, with the keymap's bindings themselves (compared by identity)."""
    counts = {}
    groups = {"viewer": viewer.events, "layers": viewer.layers.events, "selection": viewer.layers.selection.events,
              "dims": viewer.dims.events, "cursor": viewer.cursor.events}
    groups |= {f"layer {layer.name!r}": layer.events for layer in viewer.layers}
    for owner, group in groups.items():
        counts[f"{owner} (group)"] = len(group.callbacks)
        for name, emitter in group.emitters.items():
            counts[f"{owner}.{name}"] = len(emitter.callbacks)
    for owner, callbacks in {"viewer": viewer, **{f"layer {layer.name!r}": layer for layer in viewer.layers}}.items():
        for kind in ("mouse_move_callbacks", "mouse_drag_callbacks", "mouse_double_click_callbacks", "mouse_wheel_callbacks"):
            counts[f"{owner}.{kind}"] = len(getattr(callbacks, kind))
    counts["keymap"] = sorted(str(key) for key in viewer.keymap)  # each dock binds its own functions
    return counts


def differences(before: dict, after: dict) -> dict:
    return {key: (before.get(key), after.get(key)) for key in before.keys() | after.keys() if before.get(key) != after.get(key)}


def canvas_of(viewer):
    # the vispy canvas's Qt widget, where napari receives mouse and key events; napari has no
    # public handle on it
    return viewer.window._qt_viewer.canvas


def to_canvas(viewer, layer, data_point):
    """The canvas pixel (a QPoint, logical pixels) showing ``data_point`` ``(z, y, x)`` of
    ``layer`` on the 2-D slice view."""
    from qtpy.QtCore import QPoint

    world = np.asarray(layer.data_to_world(data_point), dtype=float)
    camera = viewer.scene.camera if hasattr(viewer, "scene") else viewer.camera  # renamed in napari 0.9
    size = np.asarray(canvas_of(viewer).size, dtype=float)  # (height, width)
    row, col = (world[list(viewer.dims.displayed)] - np.asarray(camera.center)[-2:]) * camera.zoom + size / 2
    return QPoint(int(round(col)), int(round(row)))


def from_canvas(viewer, layer, point, slice_index):
    """Inverse of :func:`to_canvas` on slice ``slice_index``: the ``(row, col)`` px under ``point``."""
    camera = viewer.scene.camera if hasattr(viewer, "scene") else viewer.camera
    size = np.asarray(canvas_of(viewer).size, dtype=float)
    world = np.asarray(viewer.dims.point, dtype=float)
    world[list(viewer.dims.displayed)] = (np.array([point.y(), point.x()], dtype=float) - size / 2) / camera.zoom + np.asarray(camera.center)[-2:]
    data = np.asarray(layer.world_to_data(world))
    assert abs(data[0] - slice_index) < 1e-6
    return data[1:]


def settle(viewer):
    """Let Qt lay out the window (the dock changes the canvas size) and frame the image."""
    from qtpy.QtWidgets import QApplication

    QApplication.processEvents()
    viewer.reset_view()
    QApplication.processEvents()


def click(qtbot, canvas, point):
    """One click at ``point``, never part of a double click (which finishes a polygon)."""
    from qtpy.QtCore import Qt
    from qtpy.QtWidgets import QApplication

    qtbot.mouseMove(canvas, point)  # the polygon's next vertex follows the cursor...
    QApplication.processEvents()
    qtbot.mouseClick(canvas, Qt.MouseButton.LeftButton, pos=point)  # ...and a click drops it
    qtbot.wait(QApplication.doubleClickInterval() + 50)


def open_from_plugins_menu(viewer):
    dock, widget = viewer.window.add_plugin_dock_widget("anatomy-workbench", "Labelling")
    assert type(widget).__name__ == "LabellingWidget"
    return dock, widget


def close_with_the_cross(qtbot, dock):
    from qtpy.QtCore import Qt

    qtbot.mouseClick(dock.titleBarWidget().close_button, Qt.MouseButton.LeftButton)


def test_opening_and_closing_the_dock_twenty_times_leaves_no_handler(make_napari_viewer, qtbot, phantom, ct_copy):
    from qtpy.QtCore import Qt

    viewer = make_napari_viewer(show=True)
    (image,) = viewer.open(ct_copy, plugin="anatomy-workbench")
    baseline, baseline_layers, baseline_keys = hooks(viewer), [layer.name for layer in viewer.layers], dict(viewer.keymap)
    dock, widget = open_from_plugins_menu(viewer)
    widget.add_structure("radius", preset="bone")
    widget.go_to_slice(8)
    widget._layers["radius"].add_polygons([np.column_stack([np.full(len(p := phantom_contour(phantom, "rough", "radius", 8)), 8.0), p])])
    # the hook-heavy options once: preview layer, snap on hover, reference views (own viewers)
    widget.preview_check.value = widget.snap_check.value = widget.reference_check.value = True
    assert widget.reference_views is not None
    widget.preview_check.value = widget.snap_check.value = widget.reference_check.value = False
    opened = hooks(viewer)
    assert set(opened["keymap"]) > set(baseline["keymap"]) and opened["viewer.mouse_move_callbacks"] == baseline["viewer.mouse_move_callbacks"] + 1
    widget.session.flush()
    docks = [widget]
    for cycle in range(CYCLES):
        if cycle % 2:
            viewer.window.remove_dock_widget(dock)  # Window > Remove Dock Widget
        else:
            close_with_the_cross(qtbot, dock)
        assert widget.closed
        assert differences(baseline, hooks(viewer)) == {}, f"cycle {cycle}: left behind"
        assert dict(viewer.keymap) == baseline_keys  # the very functions bound before
        assert [layer.name for layer in viewer.layers] == baseline_layers
        dock, widget = open_from_plugins_menu(viewer)
        docks.append(widget)
        # napari hands plugin docks a public-only proxy of the viewer: layers compare by name
        assert widget.image_layer.name == image.name and [s.name for s in widget.session.state.structures] == ["radius"]  # restored
        assert differences(opened, hooks(viewer)) == {}, f"cycle {cycle}: duplicated"
    assert len({id(w) for w in docks}) == CYCLES + 1 and all(w.closed for w in docks[:-1])
    # the keys reach the open dock once, and only it: one fit, one undo step
    canvas = canvas_of(viewer).native
    steps = len(widget.session._undo)
    qtbot.keyClick(canvas, Qt.Key.Key_G)
    wait_idle(qtbot, widget)
    assert len(widget.session._undo) == steps + 1 and widget.status.value.startswith("fit radius: 1 contour(s)")
    assert all(w.worker is None and w.status.value != widget.status.value for w in docks[:-1])
    close_with_the_cross(qtbot, dock)
    assert differences(baseline, hooks(viewer)) == {}
    qtbot.keyClick(canvas, Qt.Key.Key_G)  # unbound again: nothing runs, nothing raises
    assert widget.worker is None and len(widget.session._undo) == steps + 1


def test_closing_an_in_memory_session_keeps_its_contours_as_plain_layers(make_napari_viewer, qtbot, phantom):
    viewer = make_napari_viewer(show=True)
    viewer.add_image(phantom.ct.array, scale=phantom.ct.spacing, name="ct")  # no file: no autosave
    baseline = hooks(viewer)
    dock, widget = open_from_plugins_menu(viewer)
    widget.add_structure("ulna", preset="bone")
    layer = widget._layers["ulna"]
    layer.add_polygons([np.column_stack([np.full(len(p := phantom_contour(phantom, "rough", "ulna", 5)), 5.0), p])])
    assert widget.session.sidecar is None and len(widget.session.contours()) == 1
    close_with_the_cross(qtbot, dock)
    assert "ulna" in viewer.layers and len(viewer.layers["ulna"].data) == 1  # the work stays saveable
    left = differences(baseline, hooks(viewer))
    assert set(left) <= {key for key in left if key.startswith("layer 'ulna'")}, left  # only the new layer's own
    assert all(before is None for before, _ in left.values())
    layer.add_polygons([layer.data[0] + [0.0, 1.0, 1.0]])
    assert len(widget.session.contours()) == 1  # the closed dock no longer listens


def test_polygon_drawn_with_the_mouse_is_fitted_by_the_g_key(make_napari_viewer, qtbot, phantom, ct_copy):
    from qtpy.QtCore import Qt

    viewer = make_napari_viewer(show=True)
    viewer.open(ct_copy, plugin="anatomy-workbench")
    dock, widget = open_from_plugins_menu(viewer)
    widget.structures.new_name.value = "radius"
    qtbot.mouseClick(widget.structures.add_button.native, Qt.MouseButton.LeftButton)
    widget.go_to_slice(8)
    layer = widget.contour_layers.layers["radius"]
    assert viewer.layers.selection.active.name == "radius"
    layer.mode = "add_polygon"
    canvas = canvas_of(viewer).native
    settle(viewer)
    rough = phantom_contour(phantom, "rough", "radius", 8)
    for row, col in rough:  # click the vertices, Escape finishes the polygon
        click(qtbot, canvas, to_canvas(viewer, layer, (8.0, row, col)))
    qtbot.keyClick(canvas, Qt.Key.Key_Escape)
    (drawn,) = widget.session.contours()  # reached the session as one undoable edit
    from scipy.spatial import cKDTree

    from workbench.napari.labelling import data_to_slice

    assert drawn.slice == 8 and drawn.fit is None
    assert np.allclose(drawn.points, data_to_slice("axial", layer.data[0])[1])  # what napari drew
    assert cKDTree(rough).query(drawn.points)[0].max() < 1.0  # every vertex at a click, to a screen pixel
    assert len(drawn.points) >= len(rough) - 2  # napari may merge a click into the previous vertex
    layer.mode = "pan_zoom"
    qtbot.keyClick(canvas, Qt.Key.Key_G)
    wait_idle(qtbot, widget)
    (fitted,) = widget.session.contours()
    median, p90 = distance_to_truth(phantom, fitted.points, "radius", 8)
    assert fitted.fit is not None and median < 0.15 and p90 < 0.4, (median, p90)
    assert "radius, slice 8" in widget.fitting.quality.value


def test_vertex_dragged_with_the_mouse_is_an_undoable_edit(make_napari_viewer, qtbot, phantom, ct_copy):
    from qtpy.QtCore import QPoint, Qt

    viewer = make_napari_viewer(show=True)
    viewer.open(ct_copy, plugin="anatomy-workbench")
    dock, widget = open_from_plugins_menu(viewer)
    widget.add_structure("ulna", preset="bone")
    widget.go_to_slice(4)
    layer = widget.contour_layers.layers["ulna"]
    layer.add_polygons([np.column_stack([np.full(len(p := phantom_contour(phantom, "rough", "ulna", 4)), 4.0), p])])
    qtbot.mouseClick(widget.fitting.fit_button.native, Qt.MouseButton.LeftButton)
    wait_idle(qtbot, widget)
    (fitted,) = widget.session.contours()
    assert fitted.fit is not None
    layer.selected_data = {0}
    layer.mode = "direct"
    canvas = canvas_of(viewer).native
    settle(viewer)
    start = to_canvas(viewer, layer, (4.0, *fitted.points[0]))
    end = start + QPoint(25, -15)
    from qtpy.QtWidgets import QApplication

    qtbot.mouseMove(canvas, start)  # hovering picks the vertex the press then grabs
    QApplication.processEvents()
    qtbot.mousePress(canvas, Qt.MouseButton.LeftButton, pos=start)
    for step in range(1, 6):
        qtbot.mouseMove(canvas, start + (end - start) * (step / 5))
        QApplication.processEvents()
    qtbot.mouseRelease(canvas, Qt.MouseButton.LeftButton, pos=end)
    QApplication.processEvents()
    edited = widget.session.contour(fitted.uid)
    (moved,) = np.flatnonzero(np.linalg.norm(edited.points - fitted.points, axis=1) > 1e-4)  # one vertex
    assert edited.fit is None and np.linalg.norm(fitted.points[moved] - fitted.points[0]) < 1.0  # the one grabbed
    assert np.abs(edited.points[moved] - from_canvas(viewer, layer, end, 4)).max() < 0.5  # where the mouse let go
    assert np.linalg.norm(edited.points[moved] - fitted.points[moved]) > 3.0
    qtbot.mouseClick(widget.undo_button.native, Qt.MouseButton.LeftButton)
    assert np.allclose(widget.session.contour(fitted.uid).points, fitted.points)
    assert widget.session.contour(fitted.uid).fit is not None


def test_parts_are_driven_by_their_own_controls(make_napari_viewer, qtbot, phantom, ct_copy):
    """Structures -> parameters -> propagation, each through its part's buttons."""
    from qtpy.QtCore import Qt

    viewer = make_napari_viewer(show=True)
    viewer.open(ct_copy, plugin="anatomy-workbench")
    dock, widget = open_from_plugins_menu(viewer)
    click = lambda button: qtbot.mouseClick(button.native, Qt.MouseButton.LeftButton)  # noqa: E731
    widget.structures.new_name.value = "ulna"
    click(widget.structures.add_button)
    assert widget.parameters.editors["capture_range"].enabled and widget.current_structure == "ulna"
    widget.go_to_slice(2)
    widget.contour_layers.layers["ulna"].add_polygons([np.column_stack([np.full(len(p := phantom_contour(phantom, "rough", "ulna", 2)), 2.0), p])])
    click(widget.propagation.next_button)
    wait_idle(qtbot, widget)
    assert widget.current_slice() == 3 and sorted(c.slice for c in widget.session.contours()) == [2, 3]
    assert distance_to_truth(phantom, widget.session.contours(slice=3)[0].points, "ulna", 3)[0] < 0.15
    widget.propagation.range_start.value, widget.propagation.range_stop.value = 3, 6
    click(widget.propagation.range_button)
    wait_idle(qtbot, widget)
    assert sorted(c.slice for c in widget.session.contours()) == [2, 3, 4, 5, 6]
    assert widget.propagation.progress.value == widget.propagation.progress.max == 4 and not widget.propagation.cancel_button.enabled
    click(widget.structures.delete_button)
    assert "ulna" not in viewer.layers and widget.session.contours() == [] and not widget.parameters.enabled
