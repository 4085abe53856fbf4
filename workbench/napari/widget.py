"""The labelling dock widget (magicgui on Qt): the hub that assembles the dock's parts.

The dock only wires napari to the pure model: a :class:`~workbench.napari.session.Session`
(the truth, with undo/redo and autosave) and a :class:`~workbench.napari.labelling.Labeller`
(the snakes).  Its parts, each in :mod:`workbench.napari.dock` (see ``docs/gui.md``):

* :class:`~workbench.napari.dock.layers.ContourLayers` -- one Shapes layer per structure,
  kept equal to the session; what the user draws there flows back into the session;
* :class:`~workbench.napari.dock.structures.StructurePanel` -- the structure list;
* :class:`~workbench.napari.dock.fitting.FittingPanel` -- fits (in background workers),
  quality, snap preview;
* :class:`~workbench.napari.dock.propagation.PropagationPanel` -- J/K and range fits;
* :class:`~workbench.napari.dock.parameters.ParameterPanel` -- the snake parameters;
* :class:`~workbench.napari.dock.views.ViewOptions` -- snake-input preview, stack view,
  reference views.

The hub itself holds what they share (viewer, image layer, session, labeller, axis and slice),
the status line, undo/redo, the key bindings and the dock's lifetime: every hook into the
viewer goes through a :class:`~workbench.napari.dock.bindings.Bindings` and is released when
the dock is closed (:meth:`LabellingWidget.close`).

Coordinates: layers hold the volume's ``(z, y, x)`` data coordinates, placed in physical mm by
``scale``/``translate``; the session stores ``(row, col)`` points of the slices along the
chosen axis (see :mod:`workbench.napari.labelling`).
"""

from __future__ import annotations

import threading

import numpy as np
from magicgui.widgets import ComboBox, Container, Label, PushButton
from napari.layers import Image
from superqt import QCollapsible

from workbench.errors import WorkbenchError
from workbench.napari import labelling
from workbench.napari.dock.bindings import Bindings, CloseWatch
from workbench.napari.dock.fitting import FittingPanel
from workbench.napari.dock.layers import SNAP_LAYER, WEAK_LAYER, ContourLayers
from workbench.napari.dock.parameters import ParameterPanel
from workbench.napari.dock.propagation import PropagationPanel
from workbench.napari.dock.structures import StructurePanel
from workbench.napari.dock.views import LABELS_LAYER, PREVIEW_LAYER, ViewOptions
from workbench.napari.placement import layer_volume
from workbench.napari.session import BackgroundSaver, Session
from workbench.volume import AXES, axis_index

__all__ = ["LabellingWidget", "SHORTCUTS", "WEAK_LAYER", "PREVIEW_LAYER", "SNAP_LAYER", "LABELS_LAYER"]

#: key -> (action, description); bound on the viewer while the dock is open, shown on the buttons
SHORTCUTS = {
    "g": ("fit_selected", "fit the selected polygons (or the structure's on this slice)"),
    "Shift-G": ("fit_slice", "fit every polygon on this slice"),
    "k": ("propagate_next", "propagate to the next slice and refit"),
    "j": ("propagate_previous", "propagate to the previous slice and refit"),
    "Control-Z": ("undo", "undo"),
    "Control-Shift-Z": ("redo", "redo"),
}
#: the viewer's layer-list events napari connects a docked widget's ``reset_choices`` to
_RESET_CHOICES_EVENTS = ("inserted", "removed", "reordered", "renamed")


class LabellingWidget(Container):
    """Dock widget driving a labelling session on one image layer of ``napari_viewer``.

    Parameters
    ----------
    napari_viewer : napari.Viewer
        The viewer (napari passes it when the widget is opened from the Plugins menu).
    sidecar : path, optional
        Autosave file overriding the image layer's own (``metadata["workbench_sidecar"]``).
    autosave : bool
        ``False`` keeps the session in memory only (used for screenshots).

    Notes
    -----
    Closing the dock (its title-bar ✕, ``viewer.window.remove_dock_widget`` or :meth:`close`)
    releases every key binding, mouse callback and event connection it made, flushes the
    autosave and removes the layers it added; a session kept in memory only leaves its
    structure layers behind, as plain Shapes layers, so the contours can still be saved.
    """

    def __init__(self, napari_viewer, *, sidecar=None, autosave: bool = True):
        super().__init__(labels=False)
        _warm_up_snake_in_background()
        self.viewer = napari_viewer
        self.session = Session()
        self.labeller: labelling.Labeller | None = None
        self.image_layer = None
        self.axis = "axial"
        self.closed = False
        self._sidecar = sidecar
        self._autosave = autosave
        self.bindings = Bindings()  # hooks into the viewer, for the dock's lifetime
        self._session_bindings = Bindings()  # hooks into the current session, per image
        # the shared state first: the parts read it as they are built
        self.image_choice = ComboBox(label="image", choices=self._image_names, nullable=True)
        self.axis_choice = ComboBox(label="axis", choices=list(AXES), value="axial")
        self.status = Label(value="open an image to start labelling")
        self.undo_button = PushButton(text="Undo", enabled=False)
        self.redo_button = PushButton(text="Redo", enabled=False)
        self.contour_layers = ContourLayers(self)
        self.structures = StructurePanel(self)
        self.parameters = ParameterPanel(self)
        self.fitting = FittingPanel(self)
        self.propagation = PropagationPanel(self)
        self.views = ViewOptions(self)
        self._alias_controls()
        self.extend([
            Container(widgets=[self.image_choice, self.axis_choice]),
            self.status,
            *self.structures.widgets(),
            self.fitting.buttons(),
            *self.propagation.widgets(),
            Container(widgets=[self.undo_button, self.redo_button], layout="horizontal", labels=False),
            self.fitting.quality,
            *self.views.widgets(),
            self.fitting.snap_check,
        ])
        collapsible = QCollapsible("Snake parameters")
        collapsible.addWidget(self.parameters.native)
        self.native.layout().addWidget(collapsible)
        self.image_choice.changed.connect(self._on_image_chosen)
        self.axis_choice.changed.connect(lambda axis: self.set_axis(axis))
        self.undo_button.changed.connect(self.undo)
        self.redo_button.changed.connect(self.redo)
        self._bind_viewer()
        self._refresh_image_choices()

    def _alias_controls(self) -> None:
        # the controls by the names scripts and tests have always used on the dock
        s, f, p, v = self.structures, self.fitting, self.propagation, self.views
        self.new_name, self.new_preset, self.add_button = s.new_name, s.new_preset, s.add_button
        self.structure_choice, self.name_edit, self.preset_choice, self.colour_edit = s.structure_choice, s.name_edit, s.preset_choice, s.colour_edit
        self.rename_button, self.delete_button = s.rename_button, s.delete_button
        self.fit_button, self.fit_slice_button, self.quality, self.snap_check = f.fit_button, f.fit_slice_button, f.quality, f.snap_check
        self.previous_button, self.next_button, self.progress = p.previous_button, p.next_button, p.progress
        self.range_start, self.range_stop, self.range_button, self.cancel_button = p.range_start, p.range_stop, p.range_button, p.cancel_button
        self.preview_check, self.stack_check, self.reference_check = v.preview_check, v.stack_check, v.reference_check

    # ------------------------------------------------------------------------------------------
    # lifetime: everything bound here is released in close()
    # ------------------------------------------------------------------------------------------
    def _bind_viewer(self) -> None:
        b, viewer = self.bindings, self.viewer
        for key, (action, _) in SHORTCUTS.items():
            method = getattr(self, action)
            b.bind_key(viewer, key, lambda viewer, method=method: self.guard(method))
        b.append(viewer.mouse_move_callbacks, self.fitting.on_mouse_move)
        b.connect(viewer.layers.events.inserted, self._refresh_image_choices)
        b.connect(viewer.layers.events.removed, self._refresh_image_choices)
        b.connect(viewer.dims.events.current_step, self._on_slice_changed)
        for name in _RESET_CHOICES_EVENTS:  # napari connects these when docking and never disconnects them
            b.adopt(getattr(viewer.layers.events, name), self.reset_choices)
        # napari gives a plugin's dock widget no close hook (napari/napari#8023, #8071): closing
        # its dock unparents the widget (``remove_dock_widget``), which Qt reports publicly
        self._close_watch = CloseWatch(self.close)
        self.native.installEventFilter(self._close_watch)
        b.on_release(lambda: self.native.removeEventFilter(self._close_watch))

    def close(self) -> None:
        """Release every binding into the viewer, stop listening to running fits, flush the
        autosave and remove the dock's layers (idempotent)."""
        if self.closed:
            return
        self.closed = True
        self.fitting.close()
        self.views.close()
        self.session.flush()
        self.contour_layers.release(keep_structures=self.session.sidecar is None)
        self._session_bindings.release()
        self.bindings.release()
        super().close()

    # ------------------------------------------------------------------------------------------
    # status and errors
    # ------------------------------------------------------------------------------------------
    def guard(self, action, *args, **kwargs):
        """Run a user action; a :class:`WorkbenchError` becomes the status line, not a crash."""
        try:
            return action(*args, **kwargs)
        except WorkbenchError as exc:
            self.show_status(str(exc))
            return None

    def show_status(self, text: str) -> None:
        self.status.value = text

    def require_image(self) -> None:
        if self.labeller is None:
            raise WorkbenchError("open an image first")

    # ------------------------------------------------------------------------------------------
    # the image and its session
    # ------------------------------------------------------------------------------------------
    def _image_names(self, widget=None) -> list[str]:
        return [layer.name for layer in self.viewer.layers if isinstance(layer, Image) and layer.name != PREVIEW_LAYER]

    def _refresh_image_choices(self, event=None) -> None:
        self.image_choice.reset_choices()
        names = self._image_names()
        if self.image_layer is None and names:
            self.image_choice.value = names[0]

    def _on_image_chosen(self, name) -> None:
        if name is None or (self.image_layer is not None and self.image_layer.name == name):
            return
        self.guard(self.open_image, self.viewer.layers[name])

    def open_image(self, layer) -> None:
        """Label ``layer``: restore its session from the sidecar (or start one)."""
        volume = layer_volume(layer)
        self.views.set_reference_views(False)  # they belong to the previous image's session
        self.contour_layers.remove_all()
        self._session_bindings.release()
        self.session.flush()
        self.image_layer = layer
        self.structures.forget()
        self.labeller = labelling.Labeller(volume)
        sidecar = self._sidecar or layer.metadata.get("workbench_sidecar")
        image = {"source": layer.metadata.get("workbench_source") or layer.name, "shape": list(volume.shape)}
        if self._autosave and sidecar:
            self.session = Session.open(sidecar, image=image, saver=BackgroundSaver())
            message = self.session.restore_message or f"autosaving to {self.session.sidecar.name}"
        else:
            self.session = Session(image=image)
            message = "session kept in memory (no autosave file)"
        # colour volumes are cryosections: each preset's cryosection variant (channel = auto ...)
        self.session.modality = "cryosection" if volume.is_colour else "ct"
        self._session_bindings.subscribe(self.session, self._on_session_changed)
        self.show_status(message if self.session.state.structures else f"{message}; add a structure to start")
        self.set_axis(self.axis_choice.value, force=True)

    def _on_session_changed(self, description: str) -> None:
        self.structures.refresh()
        self.contour_layers.refresh()
        self.fitting.update_quality()
        self.views.update_preview()
        self.undo_button.enabled = self.session.can_undo
        self.redo_button.enabled = self.session.can_redo
        if self.views.stack_check.value:
            self.views.update_label_volume()

    # ------------------------------------------------------------------------------------------
    # axis and slice
    # ------------------------------------------------------------------------------------------
    def set_axis(self, axis: str, *, force: bool = False) -> None:
        """Show and label the slices of ``axis`` (axial, coronal, sagittal) -- the volume is
        re-sliced by the view (``dims.order``), not reloaded."""
        axis = AXES[axis_index(axis)]
        if axis == self.axis and not force:
            return
        self.axis = axis
        if self.axis_choice.value != axis:
            self.axis_choice.value = axis
        self.viewer.dims.order = labelling.dims_order(axis)
        if self.labeller is None:
            return
        self.propagation.set_depth(self.labeller.depth(axis))
        self.contour_layers.forget_shown()
        self._on_session_changed("axis")
        if self.views.reference_views is not None:  # the references are the other two axes now
            self.views.set_reference_views(False)
            self.views.set_reference_views(True)

    def current_slice(self) -> int:
        """Index of the slice shown, along the labelling axis."""
        self.require_image()
        data = self.image_layer.world_to_data(self.viewer.dims.point)
        index = int(round(float(data[axis_index(self.axis)])))
        return int(np.clip(index, 0, self.labeller.depth(self.axis) - 1))

    def go_to_slice(self, slice_index: int) -> None:
        """Show slice ``slice_index`` of the labelling axis."""
        self.require_image()
        data = np.asarray(self.image_layer.world_to_data(self.viewer.dims.point), dtype=float)
        data[axis_index(self.axis)] = slice_index
        world = self.image_layer.data_to_world(data)
        self.viewer.dims.set_point(axis_index(self.axis), float(world[axis_index(self.axis)]))

    def _on_slice_changed(self, event=None) -> None:
        if self.labeller is not None:
            self.fitting.update_quality()
            self.contour_layers.update_weak_stretches()
            self.views.update_preview()

    # ------------------------------------------------------------------------------------------
    # the scripting interface (what tests, ``workbench gui`` and the Surfaces dock call)
    # ------------------------------------------------------------------------------------------
    @property
    def structure(self) -> str:
        """The structure being labelled (a :class:`WorkbenchError` when there is none)."""
        return self.structures.structure

    @property
    def current_structure(self) -> str | None:
        """The structure being labelled, ``None`` when there is none."""
        return self.structures.current

    @property
    def worker(self):
        """The fit running in the background, ``None`` when idle."""
        return self.fitting.worker

    @property
    def reference_views(self):
        return self.views.reference_views

    @property
    def _layers(self) -> dict:
        """Structure name -> its Shapes layer (read by the tests)."""
        return self.contour_layers.layers

    def add_structure(self, name: str | None = None, *, preset: str = "bone", colour: str | None = None) -> str:
        """Add a structure and make it the current one; returns its name."""
        return self.structures.add(name, preset=preset, colour=colour)

    def rename_structure(self, new: str) -> None:
        self.structures.rename(new)

    def delete_structure(self) -> None:
        self.structures.delete()

    def select_structure(self, name: str) -> None:
        self.structures.select(name)

    def fit_selected(self):
        """See :meth:`FittingPanel.fit_selected`."""
        return self.fitting.fit_selected()

    def fit_slice(self):
        """See :meth:`FittingPanel.fit_slice`."""
        return self.fitting.fit_slice()

    def propagate(self, step: int):
        """See :meth:`PropagationPanel.propagate`."""
        return self.propagation.propagate(step)

    def propagate_next(self):
        return self.propagation.propagate_next()

    def propagate_previous(self):
        return self.propagation.propagate_previous()

    def fit_range(self, start: int, stop: int):
        """See :meth:`PropagationPanel.fit_range`."""
        return self.propagation.fit_range(start, stop)

    def cancel(self) -> None:
        self.propagation.cancel()

    def undo(self) -> None:
        self.session.undo()

    def redo(self) -> None:
        self.session.redo()

    def hover(self, world_position):
        """See :meth:`FittingPanel.hover` (``world_position`` in world mm, napari order)."""
        return self.fitting.hover(world_position)

    def set_stack_view(self, on: bool) -> None:
        self.views.set_stack_view(on)

    def set_reference_views(self, on: bool) -> None:
        self.views.set_reference_views(on)

    def label_colours(self):
        return self.views.label_colours()


_snake_warmed = threading.Event()


def _warm_up_snake_in_background() -> None:
    """Load (or, first time after installation, compile) the snake's kernels on a daemon
    thread as the widget opens, once per process: the first fit is then instant."""
    if _snake_warmed.is_set():
        return
    _snake_warmed.set()

    def warm_up():
        from workbench.segmentation.snake import warm_up as load_kernels  # numba: loads or compiles the kernels

        load_kernels()

    threading.Thread(target=warm_up, name="snake-warm-up", daemon=True).start()
