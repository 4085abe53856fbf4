"""Issue 11 in the GUI, driven as a user does it (Xvfb; skipped without a display or napari):
the dock opened from the Plugins menu resolves the cryosection presets on a colour image
(``channel = auto``, which the parameter panel offers), single-slice fits of muscles use the
septum filter where the neighbouring slices are drawn, and weak stretches are coloured by
the fit's per-point confidence.  Contours are checked against the phantoms' ground truth
(``(row, col)`` of axial slices of ``(z, y, x)`` volumes)."""

import numpy as np
import pytest
from support import distance_to_truth, gui_unavailable, phantom_contour, wait_idle

pytestmark = pytest.mark.skipif(gui_unavailable() is not None, reason=str(gui_unavailable()))


def open_with_dock(make_napari_viewer, path):
    viewer = make_napari_viewer(show=True)
    viewer.open(path, plugin="anatomy-workbench")
    dock, widget = viewer.window.add_plugin_dock_widget("anatomy-workbench", "Labelling")  # Plugins > Labelling
    assert type(widget).__name__ == "LabellingWidget"
    return viewer, widget


def add_structure_by_hand(widget, name, preset):
    widget.new_name.value = name
    widget.new_preset.value = preset
    widget.add_button.native.click()
    assert widget.structure_choice.value == name


def draw_and_fit_with_g(viewer, qtbot, widget, structure, slice_index, points):
    from qtpy.QtCore import Qt

    from workbench.napari.labelling import slice_to_data

    widget.go_to_slice(slice_index)
    widget.structure_choice.value = structure
    layer = widget._layers[structure]
    layer.add_polygons([slice_to_data(widget.axis, slice_index, points)])
    layer.selected_data = {len(layer.data) - 1}
    qtbot.keyClick(viewer.window._qt_viewer.canvas.native, Qt.Key.Key_G)  # fit the selection
    wait_idle(qtbot, widget)
    (record,) = [c for c in widget.session.contours(structure=structure, slice=slice_index) if c.fit is not None]
    return record


@pytest.fixture(scope="module")
def variant():
    from workbench.synthetic.phantom import make_phantom

    return make_phantom(0, make="variant")


def test_colour_image_gets_the_cryosection_presets_and_channel_auto(make_napari_viewer, qtbot, variant, tmp_path):
    from workbench.io import write_volume

    folder = write_volume(variant.cryo, tmp_path / "cryo")
    viewer, widget = open_with_dock(make_napari_viewer, folder)
    assert widget.image_layer.rgb and widget.session.modality == "cryosection"
    add_structure_by_hand(widget, "radius", "bone")
    channel = widget.parameters.editors["channel"]
    assert "auto" in channel.choices and channel.value == "auto"  # the cryosection variant, shown
    assert widget.parameters.editors["capture_range"].label.endswith("(mm)")
    for k in (4, 9):
        record = draw_and_fit_with_g(viewer, qtbot, widget, "radius", k, phantom_contour(variant, "rough", "radius", k, modality="cryo"))
        median, p90 = distance_to_truth(variant, record.points, "radius", k, modality="cryo")
        assert median <= 0.6 and p90 <= 1.2, (k, median, p90)  # the cryosection target
        rough = distance_to_truth(variant, record.rough, "radius", k, modality="cryo")
        assert median < rough[0]
    # the user picks another channel in the panel: a session override the fit uses
    channel.value = "luminance"
    assert widget.session.parameters("radius").channel == "luminance"
    channel.value = "auto"
    assert widget.session.parameters("radius").channel == "auto"


def test_single_slice_muscle_fits_use_the_septum_filter_where_neighbours_are_drawn(make_napari_viewer, qtbot, phantom, tmp_path):
    from workbench.io import write_volume

    path = write_volume(phantom.ct, tmp_path / "forearm.nii.gz")
    viewer, widget = open_with_dock(make_napari_viewer, path)
    for name in ("flexors", "extensors"):
        add_structure_by_hand(widget, name, "muscle")
    for k in (6, 8):  # the neighbouring slices, drawn but not fitted
        for name in ("flexors", "extensors"):
            widget.session.add_contour(name, axis="axial", slice=k, points=phantom_contour(phantom, "rough", name, k))
    with_septa = {}
    for name in ("flexors", "extensors"):
        record = draw_and_fit_with_g(viewer, qtbot, widget, name, 7, phantom_contour(phantom, "rough", name, 7))
        with_septa[name] = distance_to_truth(phantom, record.points, name, 7)
    # the same fits with the septum filter switched off in the parameter panel
    without = {}
    for name in ("flexors", "extensors"):
        widget.structure_choice.value = name
        widget.parameters.editors["septum_gain"].value = 0.0
        assert widget.session.parameters(name).septum_gain == 0.0
        widget.session.remove_contours([c.uid for c in widget.session.contours(structure=name, slice=7)])
        record = draw_and_fit_with_g(viewer, qtbot, widget, name, 7, phantom_contour(phantom, "rough", name, 7))
        without[name] = distance_to_truth(phantom, record.points, name, 7)
    for name in ("flexors", "extensors"):
        assert with_septa[name][1] < 0.8 * without[name][1], (name, with_septa[name], without[name])
        assert with_septa[name][0] <= 0.5, (name, with_septa[name])
    assert with_septa["flexors"][1] <= 1.2, with_septa


def test_weak_stretches_are_coloured_by_confidence(make_napari_viewer, qtbot, phantom, tmp_path):
    from workbench.io import write_volume
    from workbench.napari.labelling import WEAK_CONFIDENCE

    path = write_volume(phantom.ct, tmp_path / "forearm.nii.gz")
    viewer, widget = open_with_dock(make_napari_viewer, path)
    add_structure_by_hand(widget, "radius", "bone")
    # a polygon drawn half on the bone and half through soft tissue: weak where no bone edge is
    rough = phantom_contour(phantom, "rough", "radius", 8)
    centre = rough.mean(axis=0)
    record = draw_and_fit_with_g(viewer, qtbot, widget, "radius", 8, centre + (rough - centre) * np.array([1.0, 2.2]))
    assert record.confidence is not None and len(record.confidence) == len(record.points)
    assert record.weak.any() and (record.confidence[record.weak] < WEAK_CONFIDENCE).all()
    layer = viewer.layers["weak stretches"]
    assert len(layer.data) >= 1
    colours = np.asarray(layer.edge_color)
    assert np.allclose(colours[:, 0], 1.0) and np.allclose(colours[:, 2], 0.0)  # red .. yellow
    # each piece's colour follows the confidence of the points under it (green = confidence / threshold)
    from workbench.napari.labelling import data_to_slice

    truth_points = record.points
    for vertices, colour in zip(layer.data, colours):
        _, piece = data_to_slice("axial", vertices)
        nearest = np.argmin(np.linalg.norm(truth_points[None] - piece[:, None], axis=-1), axis=1)
        expected = np.clip(record.confidence[nearest].mean() / WEAK_CONFIDENCE, 0, 1)
        assert abs(colour[1] - expected) < 0.2, (colour, expected)
