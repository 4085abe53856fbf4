"""Render tests: real frames under Xvfb (``show=True``; hidden viewers render black) show the
image and the contours where the ground truth says they are."""

import subprocess
import sys

import numpy as np
import pytest
from support import gui_unavailable, phantom_contour

pytestmark = pytest.mark.skipif(gui_unavailable() is not None, reason=str(gui_unavailable()))

SLICE = 8


def _labelled_sample(make_napari_viewer, phantom, labels=("radius", "ulna")):
    from workbench.contours import parse_document
    from workbench.napari.labelling import import_document
    from workbench.napari.widget import LabellingWidget

    viewer = make_napari_viewer(show=True)
    viewer.window.resize(1200, 800)
    viewer.open_sample("anatomy-workbench", "forearm")
    widget = LabellingWidget(viewer, autosave=False)
    viewer.window.add_dock_widget(widget, name="Labelling")
    truth = parse_document(phantom.truth["ct"])
    import_document(widget.session, truth.model_copy(update={"contours": [c for c in truth.contours if c.label in labels]}))
    widget.go_to_slice(SLICE)
    viewer.reset_view()
    return viewer, widget


def _to_screen(viewer, layer, points_rc, frame_shape):
    """Canvas pixel (row, col) of slice points: data -> world -> camera."""
    from workbench.napari.labelling import slice_to_data

    world = np.array([layer.data_to_world(p) for p in slice_to_data("axial", SLICE, points_rc)])
    displayed = list(viewer.dims.displayed)
    camera = viewer.scene.camera if hasattr(viewer, "scene") else viewer.camera
    centre = np.asarray(camera.center)[-2:]
    size = np.asarray(viewer.canvas.size if hasattr(viewer, "canvas") else viewer._canvas_size, dtype=float)  # (h, w)
    ratio = frame_shape[0] / size[0]  # device pixels per logical pixel
    return ((world[:, displayed] - centre) * camera.zoom + size / 2) * ratio


def _nearest(a, b):
    from scipy.spatial import cKDTree

    return cKDTree(b).query(a)[0]


def test_slice_view_shows_image_and_contours_where_the_truth_is(make_napari_viewer, phantom):
    viewer, widget = _labelled_sample(make_napari_viewer, phantom)
    contour_layers = [widget._layers[name] for name in ("radius", "ulna")]
    for layer in contour_layers + [viewer.layers["weak stretches"]]:
        layer.visible = False
    plain = viewer.screenshot(canvas_only=True, flash=False)[..., :3].astype(int)
    for layer in contour_layers:
        layer.visible = True
    drawn = viewer.screenshot(canvas_only=True, flash=False)[..., :3].astype(int)
    assert plain.mean() > 15 and plain.std() > 15, "the image is not rendered"
    truth = phantom_contour(phantom, "truth", "radius", SLICE)
    on_bone = np.round(_to_screen(viewer, widget.image_layer, truth, plain.shape)).astype(int)
    centre = np.round(_to_screen(viewer, widget.image_layer, truth.mean(axis=0, keepdims=True), plain.shape)).astype(int)[0]
    # the cortex just inside the radius boundary is bright, the marrow at its centre is not
    inner = np.round(on_bone + (centre - on_bone) * 0.15).astype(int)
    assert np.median(plain[inner[:, 0], inner[:, 1]].mean(axis=1)) > 2 * plain[centre[0], centre[1]].mean()
    changed = np.argwhere(np.abs(drawn - plain).sum(axis=2) > 60)
    assert len(changed) > 200, "no contour pixels"
    radius_colour = np.array([int(widget.session.state.structure("radius").colour[i : i + 2], 16) for i in (1, 3, 5)])
    expected = np.vstack([_to_screen(viewer, widget.image_layer, phantom_contour(phantom, "truth", n, SLICE), plain.shape) for n in ("radius", "ulna")])
    assert np.percentile(_nearest(changed, expected), 95) < 4, "contour pixels away from the true boundaries"
    assert np.percentile(_nearest(expected, changed), 95) < 4, "parts of the boundaries not drawn"
    radius_pixels = changed[_nearest(changed, on_bone) < 2]
    colours = drawn[radius_pixels[:, 0], radius_pixels[:, 1]]
    assert np.median(np.abs(colours - radius_colour).max(axis=1)) < 60, "radius contour not in its colour"


def test_stack_view_renders_the_labels(make_napari_viewer, phantom):
    viewer, widget = _labelled_sample(make_napari_viewer, phantom, labels=("radius",))
    widget.set_stack_view(True)
    frame = viewer.screenshot(canvas_only=True, flash=False)[..., :3].astype(int)
    colour = np.array([int(widget.session.state.structure("radius").colour[i : i + 2], 16) for i in (1, 3, 5)])
    orange = np.abs(frame - colour).max(axis=2) < 70
    assert frame.mean() > 5 and orange.sum() > 500, (frame.mean(), orange.sum())


def test_cli_screenshot_of_the_sample(tmp_path):
    shot = tmp_path / "shot.png"
    result = subprocess.run(
        [sys.executable, "-m", "workbench.cli", "gui", "--sample", "forearm", "--screenshot", str(shot)],
        capture_output=True, text=True, timeout=300,
    )
    assert result.returncode == 0, result.stderr
    import imageio.v3 as iio

    frame = iio.imread(shot)
    assert frame.ndim == 3 and frame.shape[0] > 400 and frame[..., :3].std() > 10
    assert not list(tmp_path.glob(".*tmp"))
