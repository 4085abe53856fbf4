"""The labelling dock widget (magicgui on Qt): structures, fitting actions, parameters, quality.

The widget only wires napari to the pure model: a :class:`~workbench.napari.session.Session`
(the truth, with undo/redo and autosave) and a :class:`~workbench.napari.labelling.Labeller`
(the snakes).  Each structure is drawn in its own Shapes layer, rebuilt from the session
whenever its contours change; what the user draws or edits there flows back through
:meth:`Session.sync_drawn`.  Fits run in ``thread_worker`` s and are applied when they return,
so the UI never waits for a snake.

Coordinates: layers hold the volume's ``(z, y, x)`` data coordinates, placed in physical mm by
``scale``/``translate``; the session stores ``(row, col)`` points of the slices along the
chosen axis (see :mod:`workbench.napari.labelling`).
"""

from __future__ import annotations

import threading

import numpy as np
from magicgui.widgets import CheckBox, ComboBox, Container, Label, LineEdit, ProgressBar, PushButton, SpinBox

from workbench.errors import WorkbenchError
from workbench.napari import labelling
from workbench.napari.parameters import ParameterPanel
from workbench.napari.session import BackgroundSaver, Session
from workbench.volume import AXES, Volume, axis_index

#: key -> (action, description); bound on the viewer, shown on the buttons
SHORTCUTS = {
    "g": ("fit_selected", "fit the selected polygons (or the structure's on this slice)"),
    "Shift-G": ("fit_slice", "fit every polygon on this slice"),
    "k": ("propagate_next", "propagate to the next slice and refit"),
    "j": ("propagate_previous", "propagate to the previous slice and refit"),
    "Control-Z": ("undo", "undo"),
    "Control-Shift-Z": ("redo", "redo"),
}
WEAK_LAYER = "weak stretches"
PREVIEW_LAYER = "snake input"
SNAP_LAYER = "snap preview"
LABELS_LAYER = "labels"
_EDGE_WIDTH = 1.0  # data pixels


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
    """

    def __init__(self, napari_viewer, *, sidecar=None, autosave: bool = True):
        super().__init__(labels=False)
        _warm_up_snake_in_background()
        self.viewer = napari_viewer
        self.session = Session()
        self.labeller: labelling.Labeller | None = None
        self.image_layer = None
        self.axis = "axial"
        self.worker = None
        self._sidecar = sidecar
        self._autosave = autosave
        self._layers: dict = {}
        self._shown: dict[str, tuple] = {}  # structure -> (colour, {uid: record}) in its layer
        self._weak_shown: list | None = None  # the records whose weak stretches are shown
        self.reference_views = None
        self._reference_dock = None
        self._panel_structure = None  # the Structure whose fields the dock shows
        self._hover = None  # (uid, record) under the cursor, or None
        self._hover_worker = None
        self._quiet = False  # True while the widget itself writes to layers or widgets
        self._origin_layer: str | None = None
        self._build()
        self._bind_keys()
        self.viewer.layers.events.inserted.connect(self._refresh_image_choices)
        self.viewer.layers.events.removed.connect(self._refresh_image_choices)
        self.viewer.dims.events.current_step.connect(self._on_slice_changed)
        self._refresh_image_choices()

    # ------------------------------------------------------------------------------------------
    # construction
    # ------------------------------------------------------------------------------------------
    def _build(self) -> None:
        from workbench.snake import presets

        # choices are callables because napari resets a dock widget's choices on layer events
        self.image_choice = ComboBox(label="image", choices=self._image_names, nullable=True)
        self.axis_choice = ComboBox(label="axis", choices=list(AXES), value="axial")
        self.status = Label(value="open an image to start labelling")
        self.new_name = LineEdit(label="new structure")
        self.new_preset = ComboBox(label="with preset", choices=list(presets()))
        self.structure_choice = ComboBox(label="structure", choices=self._structure_names, nullable=True)
        self.name_edit = LineEdit(label="name")
        self.preset_choice = ComboBox(label="preset", choices=list(presets()))
        self.colour_edit = LineEdit(label="colour")
        self.add_button = PushButton(text="Add structure")
        self.rename_button = PushButton(text="Rename")
        self.delete_button = PushButton(text="Delete")
        self.fit_button = PushButton(text="Fit selected [G]")
        self.fit_slice_button = PushButton(text="Fit slice [Shift-G]")
        self.previous_button = PushButton(text="◀ Propagate [J]")
        self.next_button = PushButton(text="Propagate ▶ [K]")
        self.range_start = SpinBox(label="from", min=0, max=0)
        self.range_stop = SpinBox(label="to", min=0, max=0)
        self.range_button = PushButton(text="Fit range")
        self.cancel_button = PushButton(text="Cancel", enabled=False)
        self.progress = ProgressBar(label="progress", min=0, max=1, value=0)
        self.undo_button = PushButton(text="Undo", enabled=False)
        self.redo_button = PushButton(text="Redo", enabled=False)
        self.preview_check = CheckBox(text="preview snake input (preprocessed slice)")
        self.stack_check = CheckBox(text="stack view (3-D, label volume)")
        self.reference_check = CheckBox(text="reference views (the other axes through the cursor)")
        self.snap_check = CheckBox(text="snap preview on hover (G commits)")
        self.quality = Label(value="")
        self.parameters = ParameterPanel(self)
        row = lambda *widgets: Container(widgets=widgets, layout="horizontal", labels=False)  # noqa: E731
        self.extend([
            Container(widgets=[self.image_choice, self.axis_choice]),
            self.status,
            Container(widgets=[self.new_name, self.new_preset]),
            self.add_button,
            Container(widgets=[self.structure_choice, self.name_edit, self.preset_choice, self.colour_edit]),
            row(self.rename_button, self.delete_button),
            row(self.fit_button, self.fit_slice_button),
            row(self.previous_button, self.next_button),
            row(self.range_start, self.range_stop, self.range_button, self.cancel_button),
            self.progress,
            row(self.undo_button, self.redo_button),
            self.quality,
            self.preview_check,
            self.stack_check,
            self.reference_check,
            self.snap_check,
        ])
        self.native.layout().addWidget(_collapsible("Snake parameters", self.parameters.native))
        self.image_choice.changed.connect(self._on_image_chosen)
        self.axis_choice.changed.connect(lambda axis: self.set_axis(axis))
        self.structure_choice.changed.connect(self._on_structure_chosen)
        self.preset_choice.changed.connect(self._on_preset_edited)
        # a colour applies when typed to the end (Enter / focus out), not at every keystroke
        self.colour_edit.native.editingFinished.connect(lambda: self._on_colour_edited(self.colour_edit.value))
        self.add_button.changed.connect(lambda: self._guard(self._add_typed_structure))
        self.rename_button.changed.connect(lambda: self._guard(self.rename_structure, self.name_edit.value))
        self.delete_button.changed.connect(lambda: self._guard(self.delete_structure))
        self.fit_button.changed.connect(lambda: self._guard(self.fit_selected))
        self.fit_slice_button.changed.connect(lambda: self._guard(self.fit_slice))
        self.previous_button.changed.connect(lambda: self._guard(self.propagate, -1))
        self.next_button.changed.connect(lambda: self._guard(self.propagate, 1))
        self.range_button.changed.connect(lambda: self._guard(self.fit_range, self.range_start.value, self.range_stop.value))
        self.cancel_button.changed.connect(self.cancel)
        self.undo_button.changed.connect(self.undo)
        self.redo_button.changed.connect(self.redo)
        self.preview_check.changed.connect(lambda _: self._update_preview())
        self.stack_check.changed.connect(lambda on: self._guard(self.set_stack_view, on))
        self.reference_check.changed.connect(lambda on: self._guard(self.set_reference_views, on))
        self.snap_check.changed.connect(lambda on: None if on else self._show_snap(None))
        self.viewer.mouse_move_callbacks.append(self._on_mouse_move)

    def _bind_keys(self) -> None:
        for key, (action, _) in SHORTCUTS.items():
            method = getattr(self, action)
            self.viewer.bind_key(key, lambda viewer, method=method: self._guard(method), overwrite=True)

    def _guard(self, action, *args, **kwargs):
        """Run a user action; a :class:`WorkbenchError` becomes the status line, not a crash."""
        try:
            return action(*args, **kwargs)
        except WorkbenchError as exc:
            self.show_status(str(exc))
            return None

    def show_status(self, text: str) -> None:
        self.status.value = text

    # ------------------------------------------------------------------------------------------
    # the image and its session
    # ------------------------------------------------------------------------------------------
    def _image_names(self, widget=None) -> list[str]:
        from napari.layers import Image

        return [layer.name for layer in self.viewer.layers if isinstance(layer, Image) and layer.name != PREVIEW_LAYER]

    def _structure_names(self, widget=None) -> list[str]:
        return [s.name for s in self.session.state.structures]

    def _refresh_image_choices(self, event=None) -> None:
        self.image_choice.reset_choices()
        names = self._image_names()
        if self.image_layer is None and names:
            self.image_choice.value = names[0]

    def _on_image_chosen(self, name) -> None:
        if name is None or (self.image_layer is not None and self.image_layer.name == name):
            return
        self._guard(self.open_image, self.viewer.layers[name])

    def open_image(self, layer) -> None:
        """Label ``layer``: restore its session from the sidecar (or start one)."""
        volume = _layer_volume(layer)
        self.set_reference_views(False)  # they belong to the previous image's session
        for old in list(self._layers.values()):
            self.viewer.layers.remove(old)
        self._layers.clear()
        self._shown.clear()
        self.image_layer = layer
        self._panel_structure = None
        self.labeller = labelling.Labeller(volume)
        sidecar = self._sidecar or layer.metadata.get("workbench_sidecar")
        image = {"source": layer.metadata.get("workbench_source") or layer.name, "shape": list(volume.shape)}
        if self._autosave and sidecar:
            self.session = Session.open(sidecar, image=image, saver=BackgroundSaver())
            message = self.session.restore_message or f"autosaving to {self.session.sidecar.name}"
        else:
            self.session = Session(image=image)
            message = "session kept in memory (no autosave file)"
        self.session.subscribe(self._on_session_changed)
        self.show_status(message if self.session.state.structures else f"{message}; add a structure to start")
        self.set_axis(self.axis_choice.value, force=True)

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
        last = self.labeller.depth(axis) - 1
        for spin in (self.range_start, self.range_stop):
            spin.max = last
        self.range_stop.value = last
        self._shown.clear()
        self._on_session_changed("axis")
        if self.reference_views is not None:  # the references are the other two axes now
            self.set_reference_views(False)
            self.set_reference_views(True)

    def current_slice(self) -> int:
        """Index of the slice shown, along the labelling axis."""
        self._require_image()
        data = self.image_layer.world_to_data(self.viewer.dims.point)
        index = int(round(float(data[axis_index(self.axis)])))
        return int(np.clip(index, 0, self.labeller.depth(self.axis) - 1))

    def go_to_slice(self, slice_index: int) -> None:
        """Show slice ``slice_index`` of the labelling axis."""
        self._require_image()
        data = np.asarray(self.image_layer.world_to_data(self.viewer.dims.point), dtype=float)
        data[axis_index(self.axis)] = slice_index
        world = self.image_layer.data_to_world(data)
        self.viewer.dims.set_point(axis_index(self.axis), float(world[axis_index(self.axis)]))

    def _on_slice_changed(self, event=None) -> None:
        if self.labeller is not None:
            self._update_quality()
            self._update_weak_layer()
            self._update_preview()

    def _require_image(self) -> None:
        if self.labeller is None:
            raise WorkbenchError("open an image first")

    # ------------------------------------------------------------------------------------------
    # structures
    # ------------------------------------------------------------------------------------------
    @property
    def structure(self) -> str:
        """The structure being labelled."""
        name = self.structure_choice.value
        if name is None:
            raise WorkbenchError("add a structure first")
        return name

    def add_structure(self, name: str | None = None, *, preset: str = "bone", colour: str | None = None) -> str:
        """Add a structure and make it the current one."""
        self._require_image()
        name = name or f"structure {len(self.session.state.structures) + 1}"
        self.session.add_structure(name, preset=preset, colour=colour)
        self.select_structure(name)
        return name

    def _add_typed_structure(self) -> None:
        self.add_structure(self.new_name.value.strip() or None, preset=self.new_preset.value)
        self.new_name.value = ""

    def rename_structure(self, new: str) -> None:
        self.session.rename_structure(self.structure, new)
        self.select_structure(" ".join(new.split()))

    def delete_structure(self) -> None:
        self.session.remove_structure(self.structure)

    def select_structure(self, name: str) -> None:
        self.structure_choice.value = name
        layer = self._layers.get(name)
        if layer is not None:
            self.viewer.layers.selection.active = layer

    def _on_structure_chosen(self, name) -> None:
        structure = self.session.state.structure(name) if name is not None else None
        if structure is self._panel_structure and structure is not None:
            return  # unchanged (structures are immutable): refilling the fields would cost each change
        self._panel_structure = structure
        if structure is None:
            self.parameters.show(None)
            return
        self._quiet = True
        try:
            self.name_edit.value = structure.name
            self.preset_choice.value = structure.preset
            self.colour_edit.value = structure.colour
        finally:
            self._quiet = False
        self.parameters.show(structure)
        layer = self._layers.get(name)
        if layer is not None:
            self.viewer.layers.selection.active = layer
        self._update_quality()
        self._update_preview()

    def _on_preset_edited(self, preset) -> None:
        if not self._quiet and self.structure_choice.value is not None:
            self._guard(self.session.update_structure, self.structure, preset=preset)

    def _on_colour_edited(self, colour) -> None:
        if not self._quiet and self.structure_choice.value is not None:
            self._guard(self.session.update_structure, self.structure, colour=colour)

    # ------------------------------------------------------------------------------------------
    # actions
    # ------------------------------------------------------------------------------------------
    def fit_selected(self):
        """Fit the polygons selected in the current structure's layer (all of the structure's
        polygons on this slice when none is selected); returns the worker."""
        layer = self._layers.get(self.structure)
        uids = []
        if layer is not None and layer.selected_data:
            column = layer.features["uid"].to_numpy()
            uids = [int(column[i]) for i in sorted(layer.selected_data) if column[i] in self.session.state.contours]
        if not uids:
            uids = [c.uid for c in self.session.contours(structure=self.structure, axis=self.axis, slice=self.current_slice())]
        if not uids:
            raise WorkbenchError(f"draw a {self.structure} polygon on this slice first (Shapes polygon tool, P)")
        return self._run(labelling.refit_jobs(self.session, uids), f"fit {self.structure}")

    def fit_slice(self):
        """Fit every polygon, of every structure, on the current slice."""
        self._require_image()
        jobs = labelling.slice_jobs(self.session, axis=self.axis, slice_index=self.current_slice())
        if not jobs:
            raise WorkbenchError(f"no polygon on {self.axis} slice {self.current_slice()}")
        return self._run(jobs, "fit slice")

    def propagate(self, step: int):
        """Carry the structure's contours to the slice ``step`` away, refit there and go there."""
        self._require_image()
        jobs = labelling.propagate_jobs(self.session, self.labeller, self.structure, axis=self.axis, slice_index=self.current_slice(), step=step)
        target = jobs[0].slice
        return self._run(jobs, f"propagate {self.structure}", then=lambda: self.go_to_slice(target))

    def propagate_next(self):
        return self.propagate(1)

    def propagate_previous(self):
        return self.propagate(-1)

    def fit_range(self, start: int, stop: int):
        """Fit the structure on slices ``start`` .. ``stop`` in the background, slice by slice
        (live updates, progress, cancel; one undo step)."""
        from napari.qt.threading import create_worker

        self._require_idle()
        structure = self.structure
        if not self.session.contours(structure=structure, axis=self.axis, slice=self.labeller.check_slice(self.axis, start)):
            raise WorkbenchError(f"draw a {structure} polygon on {self.axis} slice {start} to start the range from")
        steps = labelling.fit_range(self.session, self.labeller, structure, axis=self.axis, start=start, stop=stop)
        merge_key = object()

        def on_yield(progress):
            done, total, outcomes = progress
            self.progress.max, self.progress.value = total, done
            self._apply(outcomes, f"fit {structure} slices {start}-{stop}", merge_key=merge_key)

        self.progress.value = 0
        self.cancel_button.enabled = True
        return self._start(create_worker(_generator(steps), _start_thread=False, _ignore_errors=True), yielded=on_yield)

    def cancel(self) -> None:
        """Stop a background range fit after the slice being fitted."""
        if self.worker is not None:
            self.worker.quit()
            self.show_status("cancelling...")

    def undo(self) -> None:
        self.session.undo()

    def redo(self) -> None:
        self.session.redo()

    # -- workers -----------------------------------------------------------------------------
    def _require_idle(self) -> None:
        self._require_image()
        if self.worker is not None:
            raise WorkbenchError("a fit is still running; wait for it or cancel it")

    def _run(self, jobs, description: str, *, then=None):
        from napari.qt.threading import create_worker

        self._require_idle()
        labeller = self.labeller

        def fit_all():
            return [labelling.run_job(labeller, job) for job in jobs]

        def on_return(outcomes):
            self._apply(outcomes, description)
            if then is not None:
                then()

        return self._start(create_worker(fit_all, _start_thread=False, _ignore_errors=True), returned=on_return)

    def _start(self, worker, **signals):
        self.worker = worker
        for name, slot in signals.items():
            getattr(worker, name).connect(slot)
        worker.errored.connect(lambda exc: self.show_status(f"fit failed: {exc}"))
        worker.finished.connect(self._on_worker_finished)
        worker.start()
        return worker

    def _on_worker_finished(self) -> None:
        self.worker = None
        self.cancel_button.enabled = False

    def _apply(self, outcomes, description: str, *, merge_key=None) -> None:
        labelling.apply_outcomes(self.session, outcomes, description=description, merge_key=merge_key)
        errors = [o.error for o in outcomes if o.error]
        fitted = [o for o in outcomes if o.result is not None]
        if errors:
            self.show_status(errors[0])
        elif fitted:
            converged = sum(bool(o.result.converged) for o in fitted)
            self.show_status(f"{description}: {len(fitted)} contour(s), {converged} converged")

    # ------------------------------------------------------------------------------------------
    # session -> layers
    # ------------------------------------------------------------------------------------------
    def _on_session_changed(self, description: str) -> None:
        names = self._structure_names()
        current = self.structure_choice.value
        self._quiet = True
        try:
            self.structure_choice.reset_choices()
            self.structure_choice.value = current if current in names else (names[-1] if names else None)
        finally:
            self._quiet = False
        self._on_structure_chosen(self.structure_choice.value)
        for name in list(self._layers):
            if name not in names:
                self._shown.pop(name, None)
                self.viewer.layers.remove(self._layers.pop(name))
        for structure in self.session.state.structures:
            self._show_structure(structure)
        self._update_weak_layer()
        self._update_quality()
        self._update_preview()
        self.undo_button.enabled = self.session.can_undo
        self.redo_button.enabled = self.session.can_redo
        if self.stack_check.value:
            self._update_label_volume()

    def _show_structure(self, structure) -> None:
        records = tuple(self.session.contours(structure=structure.name, axis=self.axis))
        layer = self._layers.get(structure.name)
        if layer is None:
            layer = self.viewer.add_shapes(
                name=structure.name, ndim=3, edge_color=structure.colour, face_color="transparent",
                edge_width=_EDGE_WIDTH, metadata={"workbench_structure": structure.name}, **layer_placement(self.image_layer),
                features={"uid": np.zeros(0, dtype=int)}, feature_defaults={"uid": -1},
            )
            layer.current_edge_color = structure.colour
            layer.current_face_color = "transparent"
            layer.events.data.connect(lambda event, name=structure.name: self._on_layer_edited(name, event))
            self._layers[structure.name] = layer
            self._shown.pop(structure.name, None)
        layer.metadata["workbench_axis"] = self.axis
        if layer.current_edge_color != structure.colour:
            layer.current_edge_color = structure.colour
        wanted = {r.uid: r for r in records}
        colour, shown = self._shown.get(structure.name, (None, None))
        self._shown[structure.name] = (structure.colour, wanted)
        if self._origin_layer == structure.name:
            return  # the layer already shows what was drawn; _on_layer_edited numbers the shapes
        if shown is not None and colour == structure.colour:
            in_layer = [int(uid) for uid in layer.features["uid"]]
            edited = {i: wanted[uid] for i, uid in enumerate(in_layer) if uid in shown and uid in wanted and wanted[uid] is not shown[uid]}
            if edited and len(edited) <= 8:  # refits: new vertices for the same shapes
                self._edit_shapes(layer, edited)
                shown = shown | {r.uid: r for r in edited.values()}
            stale = [i for i, uid in enumerate(in_layer) if wanted.get(uid) is not shown.get(uid) or uid not in wanted]
            fresh = [r for r in records if shown.get(r.uid) is not r]
            if not stale and not fresh:
                return
            if len(stale) + len(fresh) <= max(8, len(records) // 4):  # re-triangulate only what changed
                self._replace_shapes(layer, structure, stale, fresh, [uid for i, uid in enumerate(in_layer) if i not in set(stale)])
                return
        self._replace_shapes(layer, structure, range(len(layer.data)), list(records), [])

    def _edit_shapes(self, layer, edited: dict) -> None:
        """Give the shapes at the keys of ``edited`` their records' points in place: only they
        are re-triangulated and the layer's extent is not recomputed (napari's own vertex
        editing goes through the same ``ShapeList.edit``; Shapes has no public equivalent)."""
        self._quiet = True
        try:
            with layer.events.set_data.blocker():
                for index, record in edited.items():
                    layer._data_view.edit(index, labelling.slice_to_data(record.axis, record.slice, record.points), new_type="polygon")
            layer.events.data(value=layer.data, action="changed", data_indices=tuple(edited), vertex_indices=((),) * len(edited))
            layer.refresh()
        finally:
            self._quiet = False

    def _replace_shapes(self, layer, structure, stale, fresh, kept_uids) -> None:
        """Remove the shapes at indices ``stale`` and append the contours ``fresh``."""
        self._quiet = True
        try:
            stale = set(stale)
            if stale and len(stale) == len(layer.data):
                layer.data = []
            elif stale:
                layer.selected_data = stale
                layer.remove_selected()
            if fresh:
                layer.add(
                    [labelling.slice_to_data(r.axis, r.slice, r.points) for r in fresh],
                    shape_type="polygon", edge_color=structure.colour, face_color="transparent", edge_width=_EDGE_WIDTH,
                )
            layer.features = {"uid": np.asarray(list(kept_uids) + [r.uid for r in fresh], dtype=int)}
        finally:
            self._quiet = False

    def _on_layer_edited(self, name: str, event) -> None:
        action = str(getattr(event, "action", ""))
        layer = self._layers.get(name)
        if self._quiet or layer is None or layer._is_creating or not action.endswith(("added", "changed", "removed")):
            return
        column = layer.features["uid"].to_numpy() if "uid" in layer.features else np.full(len(layer.data), -1)
        shapes, drawn = [], set()
        for index, (vertices, shape_type, uid) in enumerate(zip(layer.data, layer.shape_type, column)):
            if shape_type in ("polygon", "rectangle") and len(vertices) >= 3:
                slice_index, points = labelling.data_to_slice(self.axis, vertices)
                shapes.append((int(uid) if uid >= 0 else None, slice_index, points))
                drawn.add(index)
        self._origin_layer = name
        try:
            uids = self._guard(self.session.sync_drawn, name, axis=self.axis, shapes=shapes)
        finally:
            self._origin_layer = None
        if uids is None:  # refused (e.g. a polygon off the image): show the session's state again
            self._shown.pop(name, None)
            self._show_structure(self.session.state.structure(name))
            return
        numbered = iter(uids)
        column = [next(numbered) if index in drawn else -1 for index in range(len(layer.data))]
        self._quiet = True
        try:
            layer.features = {"uid": np.asarray(column, dtype=int)}
        finally:
            self._quiet = False

    # -- what is shown besides the contours -------------------------------------------------
    def _update_weak_layer(self) -> None:
        if self.labeller is None:
            return
        paths = [  # the shown slice only: rebuilding every slice's paths would slow each change
            labelling.slice_to_data(record.axis, record.slice, run)
            for record in self.session.contours(axis=self.axis, slice=self.current_slice())
            for run in labelling.weak_stretches(record.points, record.weak)
        ]
        records = self.session.contours(axis=self.axis, slice=self.current_slice())
        if WEAK_LAYER in self.viewer.layers and _same_records(self._weak_shown, records):
            return
        self._weak_shown = records
        layer = self._overlay(WEAK_LAYER, "shapes", edge_color="magenta", edge_width=2 * _EDGE_WIDTH, face_color="transparent", ndim=3)
        if len(layer.data) or paths:
            layer.data = []
        if paths:
            layer.add(paths, shape_type="path", edge_color="magenta", edge_width=2 * _EDGE_WIDTH)

    def _overlay(self, name: str, kind: str, **kwargs):
        if name in self.viewer.layers:
            return self.viewer.layers[name]
        layer = getattr(self.viewer, f"add_{kind}")(name=name, **layer_placement(self.image_layer), **kwargs)
        # an overlay is never where the user draws: keep the structure's layer (or the image) active
        self.viewer.layers.selection.active = self._layers.get(self.structure_choice.value, self.image_layer)
        return layer

    def _update_quality(self) -> None:
        if self.labeller is None:
            return
        records = self.session.contours(axis=self.axis, slice=self.current_slice())
        self.quality.value = "\n".join(labelling.quality_text(r) for r in records) or "no contour on this slice"

    def _update_preview(self) -> None:
        if not self.preview_check.value or self.labeller is None or self.structure_choice.value is None:
            if PREVIEW_LAYER in self.viewer.layers and not self.preview_check.value:
                self.viewer.layers.remove(PREVIEW_LAYER)
            return
        k = self.current_slice()
        params = self.session.state.structure(self.structure).parameters()
        plane = np.expand_dims(self.labeller.snake_input(self.axis, params, k), axis_index(self.axis))
        geometry = _slablayer_placement(self.image_layer, self.axis, k)
        if PREVIEW_LAYER in self.viewer.layers:
            layer = self.viewer.layers[PREVIEW_LAYER]
            layer.data = plane
            layer.translate = geometry["translate"]
        else:
            layer = self.viewer.add_image(plane, name=PREVIEW_LAYER, colormap="gray", opacity=0.8, **geometry)
            self.viewer.layers.move(self.viewer.layers.index(layer), self.viewer.layers.index(self.image_layer) + 1)
            if self.structure_choice.value in self._layers:
                self.viewer.layers.selection.active = self._layers[self.structure_choice.value]
        layer.reset_contrast_limits()

    def set_stack_view(self, on: bool) -> None:
        """3-D rendering of the volume with every contour and the label volume (or back to 2-D)."""
        if self.stack_check.value != on:
            self.stack_check.value = on
            return
        self._require_image()
        self.viewer.dims.ndisplay = 3 if on else 2
        if not self.image_layer.rgb:  # see the labels inside the volume: translucent projection
            self.image_layer.rendering = "attenuated_mip" if on else "mip"
            self.image_layer.opacity = 0.6 if on else 1.0
        if on:
            self._update_label_volume()
        elif LABELS_LAYER in self.viewer.layers:
            self.viewer.layers[LABELS_LAYER].visible = False

    def _update_label_volume(self) -> None:
        if self.labeller is None:
            return
        labels = labelling.label_volume(self.session, self.labeller.volume.shape)
        if LABELS_LAYER in self.viewer.layers:
            layer = self.viewer.layers[LABELS_LAYER]
            layer.data = labels
            layer.visible = True
        else:
            layer = self.viewer.add_labels(labels, name=LABELS_LAYER, opacity=0.6, **layer_placement(self.image_layer))
        layer.colormap = self.label_colours()

    def label_colours(self):
        """Label ``i + 1`` of :func:`labelling.label_volume` in structure ``i``'s colour."""
        from napari.utils.colormaps import DirectLabelColormap

        colours = {0: "transparent", None: "transparent"} | {i + 1: s.colour for i, s in enumerate(self.session.state.structures)}
        return DirectLabelColormap(color_dict=colours)

    # -- snap on hover ---------------------------------------------------------------------
    def _on_mouse_move(self, viewer, event) -> None:
        if self.snap_check.value and self.labeller is not None and self.structure_choice.value is not None:
            self.hover(event.position)

    def hover(self, world_position):
        """Preview, without committing, where the contour under ``world_position`` (world mm,
        napari order) would snap; returns the worker fitting it (``None`` if nothing to do)."""
        from napari.qt.threading import create_worker

        layer = self._layers.get(self.structure)
        value = layer.get_value(world_position, world=True) if layer is not None else None
        index = value[0] if isinstance(value, tuple) else value
        uid = int(layer.features["uid"].iloc[index]) if index is not None and index < len(layer.features) else -1
        if uid < 0 or not self.session.has_contour(uid):
            self._hover = None
            self._show_snap(None)
            return None
        record = self.session.contour(uid)
        if self._hover is not None and self._hover[1] is record:
            return None  # already previewed (or being fitted)
        self._hover = (uid, record)
        if self._hover_worker is not None:
            self._hover_worker.quit()
        (job,) = labelling.refit_jobs(self.session, [uid])
        labeller = self.labeller
        worker = create_worker(lambda: labelling.run_job(labeller, job), _start_thread=False, _ignore_errors=True)
        worker.returned.connect(lambda outcome, record=record: self._on_snap(record, outcome))
        worker.finished.connect(lambda: setattr(self, "_hover_worker", None))
        self._hover_worker = worker
        worker.start()
        return worker

    def _on_snap(self, record, outcome) -> None:
        still_there = self._hover is not None and self._hover[1] is record
        self._show_snap(outcome.result.points if still_there and outcome.result is not None else None, record)

    def _show_snap(self, points, record=None) -> None:
        """Draw (``points`` ``(row, col)`` of ``record``'s slice) or clear the snap preview."""
        if points is None:
            if SNAP_LAYER in self.viewer.layers:
                self.viewer.layers[SNAP_LAYER].data = []
            return
        layer = self._overlay(SNAP_LAYER, "shapes", edge_color="white", edge_width=_EDGE_WIDTH, face_color="transparent", ndim=3, opacity=0.9)
        layer.data = []
        closed = np.vstack([points, points[:1]])
        layer.add([labelling.slice_to_data(record.axis, record.slice, closed)], shape_type="path", edge_color="white", edge_width=_EDGE_WIDTH)

    # -- reference views ---------------------------------------------------------------------
    def set_reference_views(self, on: bool) -> None:
        """Dock (or remove) the two orthogonal reference views through the cursor."""
        from workbench.napari.ortho import ReferenceViews

        if self.reference_check.value != on:
            self.reference_check.value = on  # re-enters through the checkbox
            return
        if self.reference_views is not None:
            self.reference_views.close_views()
            self.viewer.window.remove_dock_widget(self._reference_dock)
            self.reference_views = self._reference_dock = None
        if on:
            self._require_image()
            self.reference_views = ReferenceViews(self)
            self._reference_dock = self.viewer.window.add_dock_widget(self.reference_views, area="bottom", name="Reference views")


def _same_records(shown, records) -> bool:
    """Whether ``shown`` are exactly the (immutable) ``records`` objects: nothing to redraw."""
    return shown is not None and len(shown) == len(records) and all(a is b for a, b in zip(shown, records))


def _collapsible(title: str, content):
    from superqt import QCollapsible

    collapsible = QCollapsible(title)
    collapsible.addWidget(content)
    return collapsible


def _generator(steps):
    def run():
        yield from steps

    return run


def _layer_volume(layer) -> Volume:
    """The :class:`Volume` of an Image layer: the reader's own, else its data with the layer's
    scale (mm per voxel) and translate as geometry."""
    volume = layer.metadata.get("workbench_volume")
    if isinstance(volume, Volume):
        return volume
    data = np.asarray(layer.data)
    spatial = data.ndim - (1 if layer.rgb else 0)
    if spatial != 3:
        raise WorkbenchError(f"layer {layer.name!r}: labelling needs a 3-D (z, y, x) image, got {spatial}-D")
    return Volume(data, spacing=tuple(layer.scale[-3:]), origin=tuple(layer.translate[-3:][::-1]))


def layer_placement(image_layer) -> dict:
    """Layer keywords putting another layer on ``image_layer``'s voxel grid (same mm placement)."""
    return {
        "scale": tuple(image_layer.scale),
        "translate": tuple(image_layer.translate),
        "affine": image_layer.affine.affine_matrix,
        "units": tuple(image_layer.units),
    }


def _slablayer_placement(image_layer, axis: str, slice_index: int) -> dict:
    """:func:`_geometry` for a one-slice-thick layer holding slice ``slice_index`` of ``axis``."""
    geometry = layer_placement(image_layer)
    translate = np.asarray(geometry["translate"], dtype=float)
    translate[axis_index(axis)] += slice_index * geometry["scale"][axis_index(axis)]
    geometry["translate"] = tuple(translate)
    return geometry


_snake_warmed = threading.Event()


def _warm_up_snake_in_background() -> None:
    """Load (or, first time after installation, compile) the snake's kernels on a daemon
    thread as the widget opens, once per process: the first fit is then instant."""
    if _snake_warmed.is_set():
        return
    _snake_warmed.set()

    def warm_up():
        from workbench.snake import warm_up as load_kernels

        load_kernels()

    threading.Thread(target=warm_up, name="snake-warm-up", daemon=True).start()
