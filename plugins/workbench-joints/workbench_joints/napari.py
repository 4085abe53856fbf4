"""napari dock widget of the joints plugin: open a model, pick a joint and a parameter, move it
through its range with a slider, set min / max / rest from the slider, build new joints by hand,
save.

Building a joint: with the ``joint frame handles`` Points layer selected (pan-zoom mode), a click
on a bone either places the chosen frame (reference, blue, or relative, pink) at the surface
point under the cursor -- ray-cast onto the first visible bone in the 3-D view, the nearest
surface point in a 2-D slice view (:mod:`workbench.napari.picking`) -- or brushes the patch a
sphere or cylinder is fitted to.  The two handles (frame origins) can be dragged in the layer's
select mode (a 2-D slice view drags exactly in the slice plane) or typed as numbers; buttons
turn the frame about one of its axes by a step, permute its axes, align it with the other frame
and centre it on the fitted sphere or cylinder.  *create joint* adds it between the two chosen
bones.  While a joint is being built the model is shown at its assembly posture, where frames
are placed.

Bones, reference (blue) and relative (pink) joint frames and action lines are drawn in 3-D
(:mod:`workbench.napari.model_view`, napari ``(z, y, x)`` mm; the model's points are
``(x, y, z)``); all logic is in :class:`workbench_joints.editor.JointEditor`.  Registered through
``napari.yaml`` (npe2).
"""

from __future__ import annotations

import numpy as np
from magicgui.widgets import CheckBox, ComboBox, FileEdit, FloatSlider, FloatSpinBox, Label, LineEdit, PushButton

from workbench.errors import WorkbenchError
from workbench.napari.model_dock import ModelDock
from workbench.napari.model_view import REFERENCE_COLOUR, RELATIVE_COLOUR, frame_vectors, show, show_model, to_napari
from workbench.napari.picking import click_callback, visible_bones
from workbench_joints.editor import FRAMES, JointEditor

#: the Points layer whose clicks place frames / brush the patch and whose points are the handles
HANDLES_LAYER = "joint frame handles"
PATCH_LAYER = "joint patch"
DRAFT_LAYERS = {"reference": "new reference frame", "relative": "new relative frame"}
COLOURS = {"reference": REFERENCE_COLOUR, "relative": RELATIVE_COLOUR}
PLACE, BRUSH = "places the frame", "brushes the patch"


def _numbers(text: str, count: int, what: str) -> list[float]:
    parts = [part for part in text.replace(",", " ").split() if part]
    try:
        values = [float(part) for part in parts]
    except ValueError:
        values = []
    if len(values) != count:
        raise WorkbenchError(f"{what}: give {count} numbers (mm), e.g. {', '.join(['10'] * count)}; got {text!r}")
    return values


class JointsWidget(ModelDock):
    """Joint editing on ``napari_viewer``; ``model_path`` opens a model at once."""

    def __init__(self, napari_viewer, model_path=None):
        self.editor: JointEditor | None = None
        self._handles_bound = None
        self._syncing = False
        self._on_press = click_callback(lambda position, direction: self.guard(self.pick_at, position, direction),
                                        enabled=self._clicks_pick)
        # choices come from the open model, so napari's reset on layer changes keeps them
        self.joint = ComboBox(label="joint", choices=self.names(lambda: [j.name for j in self.editor.model.tree_joints()]))
        self.parameter = ComboBox(label="parameter", choices=self.names(lambda: self.editor.parameters(self.joint.value)))
        self.slider = FloatSlider(label="value (deg / mm)", min=-180, max=180)
        self.limit_buttons = {which: PushButton(text=f"set {which}") for which in ("min", "max", "rest")}
        controls = [self.joint, self.parameter, self.slider, *self.limit_buttons.values(), *self._build_controls()]
        self.save_path = FileEdit(label="save to (empty: the model)", mode="w", filter="*.json", nullable=True)
        self.save_button = PushButton(text="save")
        self.joint.changed.connect(lambda _: self._parameters())
        self.parameter.changed.connect(lambda _: self._range())
        self.when_changed(self.slider, self._move, with_value=True)
        for which, button in self.limit_buttons.items():
            button.changed.connect(lambda _=None, which=which: self.guard(self._set_limit, which))
        self.when_changed(self.save_button, self._save)
        super().__init__(napari_viewer, [*controls, self.save_path, self.save_button], model_path=model_path)

    def _build_controls(self) -> list:
        """The controls that build a joint by hand, wired to their editor actions."""
        bones = self.names(lambda: [b.name for b in self.editor.model.bones])
        self.new_name = LineEdit(label="new joint")
        self.new_type = ComboBox(label="type", choices=["ball_and_socket", "hinge", "ellipsoid"])
        self.reference_bone = ComboBox(label="reference bone (blue)", choices=bones)
        self.moving_bone = ComboBox(label="moving bone (pink)", choices=bones)
        self.side = ComboBox(label="side", choices=["left", "right"])
        self.range_min = FloatSpinBox(label="rotation min (deg)", value=-90.0, min=-360.0, max=360.0, step=5.0)
        self.range_max = FloatSpinBox(label="rotation max (deg)", value=90.0, min=-360.0, max=360.0, step=5.0)
        self.semi_axes = LineEdit(label="ellipsoid semi-axes (mm)")
        self.which = ComboBox(label="frame", choices=list(FRAMES))
        self.click_mode = ComboBox(label="a click", choices=[PLACE, BRUSH])
        self.along_normal = CheckBox(text="z along the surface normal", value=False)
        self.brush_radius = FloatSpinBox(label="brush radius (mm)", value=3.0, min=0.1, max=50.0, step=0.5)
        self.origin = LineEdit(label="origin x, y, z (mm)")
        self.turn_axis = ComboBox(label="turn about", choices=["x", "y", "z"])
        self.turn_step = FloatSpinBox(label="step (deg)", value=15.0, min=0.1, max=180.0, step=5.0)
        self.order = LineEdit(label="axis order", value="yzx")
        buttons = {
            "move_origin": ("move origin", lambda: self.editor.move_origin(self.which.value, _numbers(self.origin.value, 3, "origin"))),
            "turn_plus": ("turn +", lambda: self.editor.rotate(self.which.value, self.turn_axis.value, self.turn_step.value)),
            "turn_minus": ("turn -", lambda: self.editor.rotate(self.which.value, self.turn_axis.value, -self.turn_step.value)),
            "permute": ("permute axes", lambda: self.editor.permute(self.which.value, self.order.value)),
            "align": ("align with the other frame", lambda: self.editor.align(self.which.value)),
            "sphere": ("centre on sphere (patch)", self._centre_on_sphere),
            "cylinder": ("centre on cylinder (patch)", self._centre_on_cylinder),
            "clear_patch": ("clear patch", lambda: self.editor.clear_patch()),
            "create": ("create joint", self._create),
        }
        self.buttons = {key: PushButton(text=text) for key, (text, _) in buttons.items()}
        for key, (_, action) in buttons.items():
            self.buttons[key].changed.connect(lambda _=None, action=action: self.guard(self._draft_action, action))
        self.which.changed.connect(lambda _=None: self._show_origin())
        b = self.buttons
        return [Label(value="— build a joint by hand —"), self.new_name, self.new_type, self.reference_bone, self.moving_bone, self.side,
                self.range_min, self.range_max, self.semi_axes, self.which, self.click_mode, self.along_normal, self.brush_radius,
                self.origin, b["move_origin"], self.turn_axis, self.turn_step, b["turn_plus"], b["turn_minus"], self.order, b["permute"],
                b["align"], b["sphere"], b["cylinder"], b["clear_patch"], b["create"]]

    def load(self, path):
        self.editor = JointEditor.open(path)
        self.status.value = f"{len(self.editor.model.joints)} joints"

    def loaded(self):
        self._parameters()
        self._draw()
        if HANDLES_LAYER not in self.viewer.layers:
            self.viewer.add_points(np.empty((0, 3)), name=HANDLES_LAYER, ndim=3, size=4, face_color=REFERENCE_COLOUR, border_color="white")
        handles = self.viewer.layers[HANDLES_LAYER]
        handles.mode = "pan_zoom"  # clicks are picked on the surface here; select mode drags the handles
        if self._handles_bound is not handles:  # one set of callbacks per handles layer, released on close
            self.bindings.append(handles.mouse_drag_callbacks, self._on_press)
            self.bindings.connect(handles.events.data, self._handles_moved)
            self._handles_bound = handles
        self._draw_draft()
        self.viewer.layers.selection.active = handles

    # the slider --------------------------------------------------------------------------------
    def _parameters(self):
        if self.editor and self.joint.value:
            self.parameter.reset_choices()
            self._range()

    def _range(self):
        """Fit the slider to the chosen parameter's range.  Only free parameters are offered, but
        a range empty within tolerance (a fixed parameter) disables the slider instead of giving
        it a range it cannot hold."""
        if not (self.editor and self.joint.value and self.parameter.value):
            self.slider.enabled = False
            return
        spec = {p.name: p for p in self.editor.model.joint(self.joint.value).parameters()}[self.parameter.value]
        value = self.editor.value(self.joint.value, self.parameter.value)
        with self.slider.changed.blocked():
            if spec.free:
                self.slider.min, self.slider.max = spec.min, spec.max
                self.slider.value = min(max(value, spec.min), spec.max)
            else:
                self.slider.min, self.slider.max = spec.rest - 1.0, spec.rest + 1.0
                self.slider.value = spec.rest
            self.slider.enabled = spec.free

    def _move(self, value):
        if self.editor and self.joint.value and self.parameter.value:
            self.editor.move(self.joint.value, self.parameter.value, value)
            self._draw()

    def _set_limit(self, which):
        self.editor.set_limit(self.joint.value, self.parameter.value, which)
        spec = {p.name: p for p in self.editor.model.joint(self.joint.value).parameters()}[self.parameter.value]
        self.status.value = f"{self.joint.value}.{self.parameter.value}: min {spec.min:g}, max {spec.max:g}, rest {spec.rest:g}"
        self._draw()

    def _save(self):
        written = self.editor.save(self.save_target())
        self.status.value = f"saved {written}"

    # building a joint --------------------------------------------------------------------------
    def _clicks_pick(self) -> bool:
        return self.editor is not None and HANDLES_LAYER in self.viewer.layers and self.viewer.layers[HANDLES_LAYER].mode == "pan_zoom"

    def pick_at(self, position, view_direction=None) -> None:
        """A click at napari world ``position`` (``(z, y, x)`` mm; ``view_direction`` in a 3-D
        view, ``None`` in a 2-D slice view) on the first visible bone surface: places the chosen
        frame there or brushes the patch (see the module docstring)."""
        direction = None if view_direction is None else np.asarray(view_direction, float)[::-1]
        pick = self.editor.pick(np.asarray(position, float)[::-1], direction, bones=visible_bones(self.viewer, self.editor.model))
        if pick is None:
            self.status.value = "no bone under the click"
            return
        if self.click_mode.value == BRUSH:
            self._draft_action(lambda: self.editor.brush(pick, radius_mm=self.brush_radius.value))
            self.status.value = f"patch: {len(self.editor.draft.patch)} triangles on {pick.bone}"
            return
        which = self.which.value
        self._draft_action(lambda: self.editor.place(which, pick, along_normal=self.along_normal.value))
        (self.reference_bone if which == "reference" else self.moving_bone).value = pick.bone
        x, y, z = pick.point
        self.status.value = f"{which} frame at ({x:.2f}, {y:.2f}, {z:.2f}) mm on {pick.bone}"

    def _draft_action(self, action) -> None:
        """Run an edit of the draft, then show the model at its assembly posture (where frames are
        placed) with the draft's frames, handles and patch."""
        action()
        if self.editor.pose:
            self.editor.pose = {}
            self._range()
            self._draw()
        self._draw_draft()

    def _centre_on_sphere(self):
        radius, rms = self.editor.centre_on_sphere(self.which.value)
        self.status.value = f"{self.which.value} frame centred on the fitted sphere: radius {radius:.2f} mm, rms {rms:.3f} mm"

    def _centre_on_cylinder(self):
        radius = self.editor.centre_on_cylinder(self.which.value)
        self.status.value = f"{self.which.value} frame's z on the fitted cylinder's axis: radius {radius:.2f} mm"

    def _create(self):
        kind = self.new_type.value
        semi_axes = _numbers(self.semi_axes.value, 3, "ellipsoid semi-axes") if kind == "ellipsoid" else None
        name = self.new_name.value.strip()
        self.editor.create(name=name, type=kind, reference_bone=self.reference_bone.value, moving_bone=self.moving_bone.value,
                           side=self.side.value, range_deg=(self.range_min.value, self.range_max.value), ellipsoid_semi_axes_mm=semi_axes)
        self.joint.reset_choices()
        if name in self.joint.choices:  # a loop-closing ellipsoid joint has no slider
            self.joint.value = name
        self._parameters()
        self._draw()
        free = ", ".join(self.editor.parameters(name)) or "no free parameter"
        self.status.value = f"joint {name}: {kind} {self.reference_bone.value} -> {self.moving_bone.value} ({free})"

    def _handle_frames(self) -> list[str]:
        """The frames with a handle: the reference once placed, the relative once it is its own
        (until then it follows the reference, and one handle moves both)."""
        return [which for which in FRAMES if self.editor.draft.frames[which] is not None]

    def _handles_moved(self, event=None):
        """A handle dragged (select mode): move that frame's origin to it."""
        if self._syncing or self.editor is None or str(getattr(event, "action", "changed")) not in ("changed", "ActionType.CHANGED"):
            return
        points = to_napari(np.asarray(self.viewer.layers[HANDLES_LAYER].data, float).reshape(-1, 3))  # (z, y, x) -> (x, y, z)
        for which, point in zip(self._handle_frames(), points):
            if np.linalg.norm(point - self.editor.frame(which)[:3, 3]) > 1e-9:
                self.guard(self.editor.move_origin, which, point)
        self._draw_draft()

    def _show_origin(self):
        if self.editor is not None and self.editor.placed(self.which.value):
            self.origin.value = ", ".join(f"{c:.3f}" for c in self.editor.frame(self.which.value)[:3, 3])

    # drawing -----------------------------------------------------------------------------------
    def _draw(self):
        active = self.viewer.layers.selection.active
        show_model(self.viewer, self.editor.model, self.editor.model_dir, self.editor.posture())
        if active is not None and active in self.viewer.layers:
            self.viewer.layers.selection.active = active

    def _draw_draft(self):
        """The draft's frames (blue / pink, thick), its handles (frame origins) and the brushed
        patch's vertices, in napari ``(z, y, x)``; the active layer stays."""
        active = self.viewer.layers.selection.active
        placed = [which for which in FRAMES if self.editor.placed(which)]
        for which in FRAMES:
            vectors = frame_vectors([self.editor.frame(which)], length_mm=25.0) if which in placed else np.empty((0, 2, 3))
            show(self.viewer, "vectors", DRAFT_LAYERS[which], vectors, edge_color=COLOURS[which], edge_width=3.0)
        if PATCH_LAYER in self.viewer.layers or len(self.editor.draft.patch):
            show(self.viewer, "points", PATCH_LAYER, to_napari(self.editor.patch_points()).reshape(-1, 3), size=1.0, face_color="orange")
        if HANDLES_LAYER in self.viewer.layers:
            handles = self.viewer.layers[HANDLES_LAYER]
            owners = self._handle_frames()
            self._syncing = True
            try:
                handles.data = to_napari(np.array([self.editor.frame(which)[:3, 3] for which in owners]).reshape(-1, 3))
                if owners:
                    handles.face_color = [COLOURS[which] for which in owners]
            finally:
                self._syncing = False
        self._show_origin()
        if active is not None and active in self.viewer.layers:
            self.viewer.layers.selection.active = active
