"""Orthogonal reference views: the two other axes through the cursor, docked beside the main
canvas and kept in sync with it (Qt).

Each view is its own napari ``ViewerModel`` + ``QtViewer`` sharing the main image's array (no
copy) and geometry, plus the label volume of what has been labelled so far, which is where the
contours of the labelling axis show up across the other planes.  Moving the cursor in the main
view moves both reference planes through it; scrolling the main view moves the line marking
the current slice in the references.
"""

from __future__ import annotations

import numpy as np
from napari.components import ViewerModel
from napari.qt import QtViewer
from qtpy.QtCore import QTimer
from qtpy.QtWidgets import QSplitter

from workbench.napari import labelling
from workbench.napari.dock.bindings import Bindings
from workbench.napari.placement import layer_placement
from workbench.volume import AXES, axis_index

LABELS_DELAY_MS = 250  # rebuild the label volume once edits pause, not on every change


class ReferenceViews(QSplitter):
    """Two reference canvases for the labelling widget ``owner`` (see module docstring).

    ``owner`` is the :class:`~workbench.napari.widget.LabellingWidget`; the views read its
    ``viewer``, ``axis``, ``image_layer``, ``session``, ``labeller`` and ``label_colours()``.
    """

    def __init__(self, owner):
        super().__init__()
        self.owner = owner
        self.axes = [axis for axis in AXES if axis != owner.axis]
        self.models = [ViewerModel(title=f"{axis} reference") for axis in self.axes]
        self.qt_viewers = [QtViewer(model) for model in self.models]
        image = owner.image_layer
        for axis, model, qt_viewer in zip(self.axes, self.models, self.qt_viewers):
            model.add_image(image.data, name=image.name, rgb=image.rgb, contrast_limits=image.contrast_limits,
                            colormap=image.colormap, **layer_placement(image))
            model.dims.order = labelling.dims_order(axis)
            model.text_overlay.visible = True
            model.text_overlay.text = axis
            self.addWidget(qt_viewer)
        self._labels_timer = QTimer(singleShot=True, interval=LABELS_DELAY_MS)
        self._labels_timer.timeout.connect(self.update_labels)
        self._bindings = Bindings()  # hooks into the main viewer and the session, released by close_views
        self._bindings.connect(owner.viewer.cursor.events.position, self._follow_cursor)
        self._bindings.connect(owner.viewer.dims.events.point, self._follow_cursor)
        self._bindings.subscribe(owner.session, self._on_session_changed)
        self.update_labels()
        self._follow_cursor()
        self.setMinimumHeight(260)

    def showEvent(self, event) -> None:  # noqa: N802 (Qt's name)
        super().showEvent(event)
        QTimer.singleShot(0, self.reset_views)  # once the canvases have their size

    def reset_views(self) -> None:
        for model in self.models:
            model.reset_view()

    def _follow_cursor(self, event=None) -> None:
        """Put each reference plane through the cursor (else the current point)."""
        viewer = self.owner.viewer
        position = np.asarray(viewer.cursor.position if len(viewer.cursor.position) == 3 else viewer.dims.point, dtype=float)
        if len(position) != 3:
            return
        position[axis_index(self.owner.axis)] = viewer.dims.point[axis_index(self.owner.axis)]
        for axis, model in zip(self.axes, self.models):
            model.dims.set_point(axis_index(axis), float(position[axis_index(axis)]))
            if "current slice" in model.layers:
                model.layers["current slice"].data = [self._slice_line(model, axis, position)]

    def _slice_line(self, model, axis: str, position) -> np.ndarray:
        """A line across the reference plane at the main view's current slice (world mm)."""
        image = model.layers[0]
        low, high = np.asarray(image.extent.world)
        line = np.array([position, position], dtype=float)
        across = [a for a in range(3) if a not in (axis_index(axis), axis_index(self.owner.axis))][0]
        line[:, across] = (low[across], high[across])
        return line

    def _on_session_changed(self, description: str) -> None:
        if self.owner.labeller is not None:
            self._labels_timer.start()

    def update_labels(self) -> None:
        """Show the label volume of the session in both references."""
        if self.owner.labeller is None:
            return
        labels = labelling.label_volume(self.owner.session, self.owner.labeller.volume.shape)
        colours = self.owner.label_colours()
        for axis, model in zip(self.axes, self.models):
            if "labels" in model.layers:
                model.layers["labels"].data = labels
            else:
                layer = model.add_labels(labels, name="labels", opacity=0.35, **layer_placement(model.layers[0]))
                layer.colormap = colours
                model.add_shapes(ndim=3, name="current slice", shape_type="line", edge_color="yellow", edge_width=0.5,
                                 units=tuple(model.layers[0].units))
            model.layers["labels"].colormap = colours

    def close_views(self) -> None:
        """Disconnect from the main viewer and release the canvases."""
        self._bindings.release()
        self._labels_timer.stop()
        for qt_viewer in self.qt_viewers:
            qt_viewer.close()
        self.qt_viewers.clear()
        self.models.clear()

