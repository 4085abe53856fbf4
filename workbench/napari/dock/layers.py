"""The *layers* part of the labelling dock: one Shapes layer per structure, kept equal to the
session, and what the user draws or edits there carried back into the session.

Session -> layers: whenever the session changes, each structure's layer is brought to the
structure's contours on the labelling axis, touching only the shapes that changed (a refit of
one polygon must not re-triangulate a thousand).  Layers -> session: a finished drawing, a
vertex drag or a deletion in a structure's layer becomes :meth:`Session.sync_drawn`, i.e. one
undoable edit.  The ``uid`` feature of each shape ties it to its session record.

Also here: the overlay layers the dock draws on top (weak stretches, snap preview), all placed
on the image's voxel grid.

Coordinates: layers hold the volume's ``(z, y, x)`` data coordinates (mm through
``scale``/``translate``); the session holds ``(row, col)`` px of slices along an axis
(:func:`~workbench.napari.labelling.slice_to_data` converts).
"""

from __future__ import annotations

import numpy as np

from workbench.napari import labelling
from workbench.napari.placement import layer_placement

WEAK_LAYER = "weak stretches"
SNAP_LAYER = "snap preview"
EDGE_WIDTH = 1.0  # data pixels
#: the data-event actions that report a finished change (napari also emits "adding",
#: "changing", "removing" before one, and "adding" when a drawing starts)
_DONE = ("added", "changed", "removed")


class ContourLayers:
    """The structures' Shapes layers and the overlays of the labelling dock ``dock``.

    ``dock`` is the :class:`~workbench.napari.widget.LabellingWidget`; this part reads its
    ``viewer``, ``session``, ``labeller``, ``image_layer``, ``axis``, ``current_slice()`` and
    ``guard()``, and nothing else of it.
    """

    def __init__(self, dock):
        self.dock = dock
        self.layers: dict = {}  # structure name -> its Shapes layer
        self._shown: dict[str, tuple] = {}  # structure -> (colour, {uid: record}) in its layer
        self._weak_shown: list | None = None  # the records whose weak stretches are shown
        self._unhook: dict[str, object] = {}  # structure -> disconnects its layer's data event
        self._quiet = False  # True while this part itself writes to a layer
        self._origin: str | None = None  # the layer whose edit is being synced to the session

    @property
    def viewer(self):
        return self.dock.viewer

    # -- lifetime ------------------------------------------------------------------------------
    def remove_all(self) -> None:
        """Take every structure layer out of the viewer (a new image, or the dock closing)."""
        for name in list(self.layers):
            self._drop(name)
        self._shown.clear()

    def release(self, *, keep_structures: bool = False) -> None:
        """Disconnect from every layer and remove the overlays; the structure layers too unless
        ``keep_structures`` (then they stay as plain Shapes layers, saveable as contours)."""
        for name in list(self.layers):
            if keep_structures:
                self._unhook.pop(name)()
                self.layers.pop(name)
            else:
                self._drop(name)
        self._shown.clear()
        for name in (WEAK_LAYER, SNAP_LAYER):
            if name in self.viewer.layers:
                self.viewer.layers.remove(name)
        self._weak_shown = None

    def _drop(self, name: str) -> None:
        self._unhook.pop(name)()
        self._shown.pop(name, None)
        layer = self.layers.pop(name)
        if layer in self.viewer.layers:
            self.viewer.layers.remove(layer)

    def forget_shown(self) -> None:
        """Rebuild every layer at the next :meth:`refresh` (the labelling axis changed)."""
        self._shown.clear()

    def activate(self, name) -> None:
        """Make the layer of structure ``name`` the active one (where the user draws)."""
        layer = self.layers.get(name)
        if layer is not None:
            self.viewer.layers.selection.active = layer

    # -- session -> layers -----------------------------------------------------------------
    def refresh(self) -> None:
        """Bring every structure layer to the session (remove those of deleted structures)."""
        names = {s.name for s in self.dock.session.state.structures}
        for name in list(self.layers):
            if name not in names:
                self._drop(name)
        for structure in self.dock.session.state.structures:
            self.show_structure(structure)
        self.update_weak_stretches()

    def show_structure(self, structure) -> None:
        """Make ``structure``'s layer show its contours on the labelling axis."""
        session, axis = self.dock.session, self.dock.axis
        records = tuple(session.contours(structure=structure.name, axis=axis))
        layer = self.layers.get(structure.name) or self._new_layer(structure)
        layer.metadata["workbench_axis"] = axis
        if layer.current_edge_color != structure.colour:
            layer.current_edge_color = structure.colour
        wanted = {r.uid: r for r in records}
        colour, shown = self._shown.get(structure.name, (None, None))
        self._shown[structure.name] = (structure.colour, wanted)
        if self._origin == structure.name:
            return  # the layer already shows what was drawn; _on_layer_edited numbers the shapes
        if shown is not None and colour == structure.colour:
            in_layer = [int(uid) for uid in layer.features["uid"]]
            stale = [i for i, uid in enumerate(in_layer) if uid not in wanted or wanted[uid] is not shown.get(uid)]
            fresh = [r for r in records if shown.get(r.uid) is not r]
            if not stale and not fresh:
                return
            if len(stale) + len(fresh) <= max(8, len(records) // 4):  # re-triangulate only what changed
                self._replace_shapes(layer, structure, stale, fresh)
                return
        self._replace_shapes(layer, structure, range(len(layer.data)), list(records))

    def _new_layer(self, structure):
        layer = self.viewer.add_shapes(
            name=structure.name, ndim=3, edge_color=structure.colour, face_color="transparent",
            edge_width=EDGE_WIDTH, metadata={"workbench_structure": structure.name}, **layer_placement(self.dock.image_layer),
            features={"uid": np.zeros(0, dtype=int)}, feature_defaults={"uid": -1},
        )
        layer.current_edge_color = structure.colour
        layer.current_face_color = "transparent"
        name = structure.name

        def on_data(event):
            self._on_layer_edited(name, event)

        layer.events.data.connect(on_data)
        self._unhook[name] = lambda: layer.events.data.disconnect(on_data)
        self.layers[name] = layer
        self._shown.pop(name, None)
        return layer

    def _replace_shapes(self, layer, structure, stale, fresh) -> None:
        """Remove the shapes at indices ``stale``, append the contours ``fresh`` and keep the
        selection on the same contours.

        A refit thus moves its shapes to the end of the layer: Shapes has no public call that
        gives one shape new vertices in place (the private ``ShapeList.edit`` does), and
        ``Shapes.remove`` + ``Shapes.add`` re-triangulate only these shapes too.
        """
        stale = set(stale)
        in_layer = [int(uid) for uid in layer.features["uid"]]
        kept = [uid for i, uid in enumerate(in_layer) if i not in stale]
        selected = {in_layer[i] for i in layer.selected_data if i < len(in_layer)}
        self._quiet = True
        try:
            if stale and len(stale) == len(layer.data):
                layer.data = []
            elif stale:
                layer.remove(sorted(stale))
            if fresh:
                layer.add(
                    [labelling.slice_to_data(r.axis, r.slice, r.points) for r in fresh],
                    shape_type="polygon", edge_color=structure.colour, face_color="transparent", edge_width=EDGE_WIDTH,
                )
            uids = kept + [r.uid for r in fresh]
            layer.features = {"uid": np.asarray(uids, dtype=int)}
            if selected:
                layer.selected_data = {i for i, uid in enumerate(uids) if uid in selected}
        finally:
            self._quiet = False

    # -- layers -> session -----------------------------------------------------------------
    def _on_layer_edited(self, name: str, event) -> None:
        action = str(getattr(event, "action", ""))
        layer = self.layers.get(name)
        # only finished changes: a drawing in progress is announced as "adding" and reported
        # "added" when napari finishes it, which is when it belongs in the session
        if self._quiet or layer is None or not action.endswith(_DONE):
            return
        axis = self.dock.axis
        column = layer.features["uid"].to_numpy() if "uid" in layer.features else np.full(len(layer.data), -1)
        shapes, drawn = [], set()
        for index, (vertices, shape_type, uid) in enumerate(zip(layer.data, layer.shape_type, column)):
            if shape_type in ("polygon", "rectangle") and len(vertices) >= 3:
                slice_index, points = labelling.data_to_slice(axis, vertices)
                shapes.append((int(uid) if uid >= 0 else None, slice_index, points))
                drawn.add(index)
        self._origin = name
        try:
            uids = self.dock.guard(self.dock.session.sync_drawn, name, axis=axis, shapes=shapes)
        finally:
            self._origin = None
        if uids is None:  # refused (e.g. a polygon off the image): show the session's state again
            self._shown.pop(name, None)
            self.show_structure(self.dock.session.state.structure(name))
            return
        numbered = iter(uids)
        column = [next(numbered) if index in drawn else -1 for index in range(len(layer.data))]
        self._quiet = True
        try:
            layer.features = {"uid": np.asarray(column, dtype=int)}
        finally:
            self._quiet = False

    def selected_uids(self, name: str) -> list[int]:
        """Session uids of the shapes selected in structure ``name``'s layer."""
        layer = self.layers.get(name)
        if layer is None or not layer.selected_data:
            return []
        column = layer.features["uid"].to_numpy()
        return [int(column[i]) for i in sorted(layer.selected_data) if column[i] in self.dock.session.state.contours]

    def uid_at(self, name: str, world_position) -> int:
        """Session uid of structure ``name``'s shape under ``world_position`` (world mm, napari
        order), or -1."""
        layer = self.layers.get(name)
        value = layer.get_value(world_position, world=True) if layer is not None else None
        index = value[0] if isinstance(value, tuple) else value
        return int(layer.features["uid"].iloc[index]) if index is not None and index < len(layer.features) else -1

    # -- overlays --------------------------------------------------------------------------
    def update_weak_stretches(self) -> None:
        """Show where the shown slice's contours found a weak edge, coloured by the fit's
        per-point confidence (red: no edge at all, through orange to yellow near the weak
        threshold; :func:`workbench.napari.labelling.confidence_stretches`)."""
        dock = self.dock
        if dock.labeller is None:
            return
        # the shown slice only: rebuilding every slice's paths would slow each change
        records = dock.session.contours(axis=dock.axis, slice=dock.current_slice())
        if WEAK_LAYER in self.viewer.layers and _same_records(self._weak_shown, records):
            return
        self._weak_shown = records
        pieces = [(r, run, c) for r in records for run, c in labelling.confidence_stretches(r.points, r.weak, r.confidence)]
        paths = [labelling.slice_to_data(r.axis, r.slice, run) for r, run, _ in pieces]
        colours = [labelling.confidence_colour(c) for _, _, c in pieces]
        layer = self.overlay(WEAK_LAYER, "shapes", edge_color="red", edge_width=2 * EDGE_WIDTH, face_color="transparent", ndim=3)
        if len(layer.data) or paths:
            layer.data = []
        if paths:
            layer.add(paths, shape_type="path", edge_color=colours, edge_width=2 * EDGE_WIDTH)

    def show_snap(self, points, record=None) -> None:
        """Draw (``points`` ``(row, col)`` of ``record``'s slice) or clear the snap preview."""
        if points is None:
            if SNAP_LAYER in self.viewer.layers:
                self.viewer.layers[SNAP_LAYER].data = []
            return
        layer = self.overlay(SNAP_LAYER, "shapes", edge_color="white", edge_width=EDGE_WIDTH, face_color="transparent", ndim=3, opacity=0.9)
        layer.data = []
        closed = np.vstack([points, points[:1]])
        layer.add([labelling.slice_to_data(record.axis, record.slice, closed)], shape_type="path", edge_color="white", edge_width=EDGE_WIDTH)

    def overlay(self, name: str, kind: str, **kwargs):
        """The overlay layer ``name``, added with ``viewer.add_<kind>`` on the image's grid if new."""
        if name in self.viewer.layers:
            return self.viewer.layers[name]
        layer = getattr(self.viewer, f"add_{kind}")(name=name, **layer_placement(self.dock.image_layer), **kwargs)
        # an overlay is never where the user draws: keep the structure's layer (or the image) active
        self.viewer.layers.selection.active = self.layers.get(self.dock.current_structure, self.dock.image_layer)
        return layer


def _same_records(shown, records) -> bool:
    """Whether ``shown`` are exactly the (immutable) ``records`` objects: nothing to redraw."""
    return shown is not None and len(shown) == len(records) and all(a is b for a, b in zip(shown, records))
