"""``workbench gui``: a napari viewer with the labelling widget on an image or a sample, or
with the topological modeler's docks on a model (``--model``), and one-frame screenshots for
the docs and tests."""

from __future__ import annotations

from pathlib import Path

from workbench.errors import WorkbenchError
from workbench.napari import _vispy_normals

VIEWS = ("slice", "stack")
WINDOW_SIZE = (1500, 950)
#: the docks ``workbench gui --model`` opens, as (npe2 plugin, widget display name): the same
#: contributions the Plugins menu lists
MODEL_DOCKS = (("workbench-joints", "Joints"), ("workbench-muscles", "Muscles"), ("workbench-rigid-bodies", "Rigid bodies"), ("workbench-skin", "Skin"))


def open_viewer(
    image: str | Path | None = None,
    *,
    sample: str | None = None,
    axis: str = "axial",
    contours: str | Path | None = None,
    show: bool = True,
    autosave: bool = True,
):
    """A napari viewer showing ``image`` (a file or folder :func:`workbench.io.read_volume`
    reads) or the sample ``sample`` with the labelling widget docked; returns
    ``(viewer, widget)``.  ``contours`` (a ``workbench.contours/1`` document in the slices of
    ``axis``) is imported into the session, each label becoming a structure with its preset."""
    import napari

    from workbench.napari.plugin import image_layer_data, read_volume_layers, sample_volume
    from workbench.napari.widget import LabellingWidget
    from workbench.volume import axis_index

    axis_index(axis)
    if (image is None) == (sample is None):
        raise WorkbenchError("give either an IMAGE or --sample NAME")
    if sample is not None:
        layer_data = [image_layer_data(sample_volume(sample), name=sample)]
    else:
        layer_data = read_volume_layers(image)
    document = _load_contours(contours) if contours is not None else None
    viewer = napari.Viewer(title="Anatomy workbench", show=show)
    _vispy_normals.install()
    viewer.window.resize(*WINDOW_SIZE)
    data, kwargs, _ = layer_data[0]
    viewer.add_image(data, **kwargs)
    widget = LabellingWidget(viewer, autosave=autosave)
    viewer.window.add_dock_widget(widget, name="Labelling", area="right")
    widget.surfaces_panel = surfaces_panel(viewer, widget)
    viewer.window.add_dock_widget(widget.surfaces_panel.widget, name="Surfaces", area="right", tabify=True)
    widget.set_axis(axis)
    if document is not None:
        from workbench.napari.labelling import import_document

        import_document(widget.session, document, axis=axis)
        widget.show_status(f"imported {len(document.contours)} contours of {len(document.labels())} structures from {Path(contours).name}")
    return viewer, widget


def open_model_viewer(model: str | Path, *, show: bool = True):
    """A napari viewer with the model docks on the ``model.json`` at ``model`` (see
    :func:`dock_model`); returns ``(viewer, {display name: dock widget})``."""
    import napari

    model = Path(model)
    if not model.is_file():
        raise WorkbenchError("no such model file", source=model)
    viewer = napari.Viewer(title="Anatomy workbench -- topological modeler", show=show)
    _vispy_normals.install()
    viewer.window.resize(*WINDOW_SIZE)
    try:
        docks = dock_model(viewer, model)
    except WorkbenchError:
        viewer.close()
        raise
    viewer.reset_view(layers=skeleton_layers(viewer))
    return viewer, docks


def skeleton_layers(viewer) -> list:
    """The layers the model view is framed on: bones, attachments and action lines -- not the
    skin, wrapping surfaces or inertia ellipsoids, which can be far larger than the bones (a
    segment's inertia from the seed's tables on a small phantom) and would shrink them to a dot."""
    framed = [layer for layer in viewer.layers if layer.name.startswith("bone ") or layer.name in ("attachments", "action lines")]
    return framed or None


def dock_model(viewer, model: str | Path) -> dict:
    """Open the model docks (:data:`MODEL_DOCKS`, through their npe2 manifests, as the Plugins
    menu opens them) on ``viewer``, each on the ``model.json`` at ``model``, in the 3-D view;
    returns ``{display name: dock widget}``.  The docks draw bones, joint frames, cones,
    attachments, action lines, wrapping surfaces, inertia ellipsoids and skins (napari
    ``(z, y, x)`` mm, :mod:`workbench.napari.model_view`)."""
    viewer.dims.ndisplay = 3
    widgets = {}
    for plugin, name in MODEL_DOCKS:
        try:
            _, widget = viewer.window.add_plugin_dock_widget(plugin, name, tabify=bool(widgets))
        except (KeyError, LookupError, ValueError) as exc:
            raise WorkbenchError(f"the {name} dock needs the {plugin} plugin (pip install -e plugins/{plugin}): {exc}") from None
        widget.path.value = Path(model)
        if widget.status.value.startswith("error"):
            raise WorkbenchError(widget.status.value.removeprefix("error: "))
        widgets[name] = widget
    return widgets


def surfaces_panel(viewer, widget):
    """The *Surfaces* dock: rebuilds each structure's surface from the session's contours of the
    current axis and shows them (Surface layers, mm) with their quality report."""
    from workbench.napari.labelling import contour_document
    from workbench.napari.surfaces import SurfacesPanel

    def document():
        if widget.labeller is None:
            return None
        return contour_document(widget.session, widget.labeller.volume, axis=widget.axis)

    return SurfacesPanel(viewer, document, colours=lambda: {s.name: s.colour for s in widget.session.state.structures})


def _build_surfaces_now(panel, *, timeout_s: float = 300.0) -> None:
    """Rebuild the surfaces and keep the event loop turning until they are shown."""
    import time

    from qtpy.QtWidgets import QApplication

    worker = panel.rebuild()
    deadline = time.monotonic() + timeout_s
    while worker is not None and not panel.button.enabled and time.monotonic() < deadline:
        QApplication.processEvents()
        time.sleep(0.02)


def require_display() -> None:
    """Fail with one line, not a Qt abort, when there is no screen to open a window on."""
    import os
    import sys

    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise WorkbenchError("no display to open the viewer on (DISPLAY is not set); on a headless machine run it under xvfb-run -a")


def _load_contours(path):
    from workbench.contours import load_document

    return load_document(path)


def screenshot(viewer, path: str | Path, *, view: str = "slice", slice_index: int | None = None, widget=None, canvas_only: bool = True,
               frame=None) -> Path:
    """Render one frame of ``viewer`` (the canvas, or the whole window) to a PNG, atomically;
    the camera fits ``frame`` (layers; default all of them)."""
    import imageio.v3 as iio

    from workbench.io import atomic_path

    if view not in VIEWS:
        raise WorkbenchError(f"unknown view {view!r}; choose one of {', '.join(VIEWS)}")
    if widget is not None:
        if slice_index is not None:
            widget.go_to_slice(slice_index)
        widget.set_stack_view(view == "stack")
    from qtpy.QtWidgets import QApplication

    QApplication.processEvents()  # lay out the docked widgets before the frame is grabbed
    viewer.reset_view(layers=frame)
    if view == "stack":
        camera = viewer.scene.camera if hasattr(viewer, "scene") else viewer.camera  # renamed in napari 0.9
        camera.angles = (-25.0, 30.0, 140.0)
        if frame is not None and hasattr(viewer, "fit_to_view"):  # the turned box's corners reach further out
            viewer.fit_to_view(layers=frame, margin=0.2)
    frame = viewer.screenshot(canvas_only=canvas_only, flash=False)
    with atomic_path(path) as tmp:
        iio.imwrite(tmp, frame, extension=".png")
    return Path(path)


def run(image=None, *, sample=None, axis="axial", contours=None, screenshot_path=None, view="slice", slice_index=None, surfaces=False,
        model=None) -> None:
    """What ``workbench gui`` does: open the viewer; with ``screenshot_path`` render one frame
    to it and exit, else run the Qt event loop until the window is closed.  ``surfaces``
    rebuilds the structures' surfaces first (as the *Rebuild surfaces* button does); ``model``
    (a ``model.json``) opens the topological modeler's docks on it instead of labelling."""
    import napari

    if view not in VIEWS:
        raise WorkbenchError(f"unknown view {view!r}; choose one of {', '.join(VIEWS)}")
    require_display()
    if model is not None:
        if image is not None or sample is not None:
            raise WorkbenchError("give either --model MODEL.json or an IMAGE / --sample NAME, not both")
        viewer, _ = open_model_viewer(model)
        if screenshot_path is None:
            napari.run()
            return
        try:
            screenshot(viewer, screenshot_path, view=view, canvas_only=False, frame=skeleton_layers(viewer))
        finally:
            viewer.close()
        return
    viewer, widget = open_viewer(image, sample=sample, axis=axis, contours=contours, autosave=screenshot_path is None)
    if surfaces:
        _build_surfaces_now(widget.surfaces_panel)
    if screenshot_path is None:
        if slice_index is not None:
            widget.go_to_slice(slice_index)
        napari.run()
        return
    try:
        screenshot(viewer, screenshot_path, view=view, slice_index=slice_index, widget=widget, canvas_only=False)
    finally:
        viewer.close()
