"""The *views* part of the labelling dock: other ways of looking at the labelling -- the
preprocessed slice the snake sees, the 3-D stack with the label volume, and the two reference
views along the other axes (:mod:`workbench.napari.ortho`)."""

from __future__ import annotations

import numpy as np
from magicgui.widgets import CheckBox
from napari.utils.colormaps import DirectLabelColormap

from workbench.napari import labelling
from workbench.napari.ortho import ReferenceViews
from workbench.napari.placement import layer_placement, slab_placement
from workbench.volume import axis_index

PREVIEW_LAYER = "snake input"
LABELS_LAYER = "labels"


class ViewOptions:
    """Preview, stack-view and reference-view toggles of the labelling dock ``dock`` (a
    :class:`~workbench.napari.widget.LabellingWidget`)."""

    def __init__(self, dock):
        self.dock = dock
        self.reference_views: ReferenceViews | None = None
        self._reference_dock = None
        self.preview_check = CheckBox(text="preview snake input (preprocessed slice)")
        self.stack_check = CheckBox(text="stack view (3-D, label volume)")
        self.reference_check = CheckBox(text="reference views (the other axes through the cursor)")
        self.preview_check.changed.connect(lambda _: self.update_preview())
        self.stack_check.changed.connect(lambda on: dock.guard(self.set_stack_view, on))
        self.reference_check.changed.connect(lambda on: dock.guard(self.set_reference_views, on))

    def widgets(self) -> list:
        return [self.preview_check, self.stack_check, self.reference_check]

    @property
    def viewer(self):
        return self.dock.viewer

    # -- the snake's input -----------------------------------------------------------------
    def update_preview(self) -> None:
        """Show (or remove) the preprocessed shown slice under the contours."""
        dock, layers = self.dock, self.viewer.layers
        if not self.preview_check.value or dock.labeller is None or dock.current_structure is None:
            if PREVIEW_LAYER in layers and not self.preview_check.value:
                layers.remove(PREVIEW_LAYER)
            return
        k = dock.current_slice()
        params = dock.session.parameters(dock.structure)
        plane = np.expand_dims(dock.labeller.snake_input(dock.axis, params, k), axis_index(dock.axis))
        geometry = slab_placement(dock.image_layer, dock.axis, k)
        if PREVIEW_LAYER in layers:
            layer = layers[PREVIEW_LAYER]
            layer.data = plane
            layer.translate = geometry["translate"]
        else:
            layer = self.viewer.add_image(plane, name=PREVIEW_LAYER, colormap="gray", opacity=0.8, **geometry)
            layers.move(layers.index(layer), layers.index(dock.image_layer) + 1)
            dock.contour_layers.activate(dock.current_structure)
        layer.reset_contrast_limits()

    # -- stack view ------------------------------------------------------------------------
    def set_stack_view(self, on: bool) -> None:
        """3-D rendering of the volume with every contour and the label volume (or back to 2-D)."""
        if self.stack_check.value != on:
            self.stack_check.value = on  # re-enters through the checkbox
            return
        dock = self.dock
        dock.require_image()
        self.viewer.dims.ndisplay = 3 if on else 2
        if not dock.image_layer.rgb:  # see the labels inside the volume: translucent projection
            dock.image_layer.rendering = "attenuated_mip" if on else "mip"
            dock.image_layer.opacity = 0.6 if on else 1.0
        if on:
            self.update_label_volume()
        elif LABELS_LAYER in self.viewer.layers:
            self.viewer.layers[LABELS_LAYER].visible = False

    def update_label_volume(self) -> None:
        """Rasterise the session into the label volume layer (shown in the stack view)."""
        dock = self.dock
        if dock.labeller is None:
            return
        labels = labelling.label_volume(dock.session, dock.labeller.volume.shape)
        if LABELS_LAYER in self.viewer.layers:
            layer = self.viewer.layers[LABELS_LAYER]
            layer.data = labels
            layer.visible = True
        else:
            layer = self.viewer.add_labels(labels, name=LABELS_LAYER, opacity=0.6, **layer_placement(dock.image_layer))
        layer.colormap = self.label_colours()

    def label_colours(self) -> DirectLabelColormap:
        """Label ``i + 1`` of :func:`labelling.label_volume` in structure ``i``'s colour."""
        structures = self.dock.session.state.structures
        colours = {0: "transparent", None: "transparent"} | {i + 1: s.colour for i, s in enumerate(structures)}
        return DirectLabelColormap(color_dict=colours)

    # -- reference views ---------------------------------------------------------------------
    def set_reference_views(self, on: bool) -> None:
        """Dock (or remove) the two orthogonal reference views through the cursor."""
        if self.reference_check.value != on:
            self.reference_check.value = on  # re-enters through the checkbox
            return
        if self.reference_views is not None:
            self.reference_views.close_views()
            self.viewer.window.remove_dock_widget(self._reference_dock)
            self.reference_views = self._reference_dock = None
        if on:
            self.dock.require_image()
            self.reference_views = ReferenceViews(self.dock)
            self._reference_dock = self.viewer.window.add_dock_widget(self.reference_views, area="bottom", name="Reference views")

    def close(self) -> None:
        """Remove the reference views and the layers this part added."""
        if self.reference_views is not None:
            self.reference_check.value = False
        for name in (PREVIEW_LAYER, LABELS_LAYER):
            if name in self.viewer.layers:
                self.viewer.layers.remove(name)
