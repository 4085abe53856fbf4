"""napari dock widget of the muscles plugin: brush attachments on bone surfaces, build action
lines from ordered attachments, group them into muscles, save.

Select the ``attachment brush`` Points layer and click on a bone (napari ``(z, y, x)`` mm): in
the 3-D view the click is ray-cast onto the first bone surface under the cursor, in a 2-D slice
view it snaps to the nearest bone surface point; the bone box follows the bone clicked and the
triangles within the brush radius of the clicks are highlighted on the bone (vertex colours).
A drag still turns the camera.  *add attachment* makes the highlighted triangles of the chosen
bone the attachment (points put into the brush layer by other means are snapped to that bone)
and clears the brush; the brush layer stays the active layer.  *add wrap surface* places a cylinder (axis along a joint's
Z axis), a sphere or an ellipsoid (semi-axes along a joint's x, y, Z) centred at the last brush point, on the chosen bone,
for the listed lines.  Bones, joint frames and the action lines (polylines
through the attachment centroids) are drawn with :mod:`workbench.napari.model_view`; the logic is
:class:`workbench_muscles.editor.MuscleEditor`.  Registered through ``napari.yaml`` (npe2).
"""

from __future__ import annotations

import numpy as np
from magicgui.widgets import ComboBox, FileEdit, FloatSpinBox, LineEdit, PushButton

from workbench.errors import WorkbenchError
from workbench.model import kinematics as kin
from workbench.napari.model_view import show_model
from workbench.napari.model_dock import ModelDock
from workbench.napari.picking import CLICK_TOLERANCE_PX, click_callback, visible_bones  # noqa: F401  (the tolerance was defined here)
from workbench_muscles.editor import MuscleEditor

BRUSH_LAYER = "attachment brush"
#: RGBA of a bone's vertices outside and inside the brushed triangles
BONE_RGBA = (1.0, 1.0, 1.0, 1.0)
BRUSHED_RGBA = (1.0, 0.45, 0.0, 1.0)


def _names(text: str) -> list[str]:
    return [part.strip() for part in text.split(",") if part.strip()]


class MusclesWidget(ModelDock):
    """Muscle editing on ``napari_viewer``; ``model_path`` opens a model at once."""

    def __init__(self, napari_viewer, model_path=None):
        self.editor: MuscleEditor | None = None
        self.brushed: dict[str, np.ndarray] = {}  # bone -> highlighted triangles
        self._brush_bound = None
        self._on_press = click_callback(lambda position, direction: self.guard(self.pick_at, position, direction),
                                        enabled=lambda: self.editor is not None)
        # choices come from the open model, so napari's reset on layer changes keeps them
        self.bone = ComboBox(label="bone", choices=self.names(lambda: [b.name for b in self.editor.model.bones if b.mesh is not None]))
        self.kind = ComboBox(label="kind", choices=["origin", "guide", "insertion"])
        self.attachment_name = LineEdit(label="attachment")
        self.radius = FloatSpinBox(label="brush radius (mm)", value=2.0, min=0.1, max=50.0, step=0.5)
        self.add_attachment_button = PushButton(text="add attachment")
        self.line_name = LineEdit(label="action line")
        self.line_attachments = LineEdit(label="attachments (in order)")
        self.muscle_name = LineEdit(label="muscle")
        self.pcsa = FloatSpinBox(label="PCSA (cm^2)", value=1.0, min=0.01, max=100.0, step=0.1)
        # Zajac's architecture of the line (0: derived from the rest path, 60 % fibre / 40 % tendon)
        self.fibre_length = FloatSpinBox(label="optimal fibre length (mm; 0: from the path)", value=0.0, min=0.0, max=1000.0, step=1.0)
        self.tendon_slack = FloatSpinBox(label="tendon slack length (mm; 0: from the path)", value=0.0, min=0.0, max=1000.0, step=1.0)
        self.pennation = FloatSpinBox(label="pennation (deg)", value=0.0, min=0.0, max=59.0, step=1.0)
        self.add_line_button = PushButton(text="add action line")
        self.strength = FloatSpinBox(label="strength (MPa)", value=0.7, min=0.01, max=10.0, step=0.05)
        self.group_lines = LineEdit(label="muscle's action lines")
        self.add_muscle_button = PushButton(text="group into muscle")
        self.wrap_name = LineEdit(label="wrap surface")
        self.wrap_type = ComboBox(label="type", choices=["cylinder", "sphere", "ellipsoid"])
        self.wrap_axis = ComboBox(label="cylinder axis / ellipsoid z: Z of joint",
                                  choices=self.names(lambda: [j.name for j in self.editor.model.tree_joints()]))
        self.wrap_radius = FloatSpinBox(label="radius (mm)", value=10.0, min=0.1, max=200.0, step=0.5)
        self.wrap_length = FloatSpinBox(label="length (mm)", value=50.0, min=0.1, max=500.0, step=1.0)
        self.wrap_quadrant = ComboBox(label="quadrant", choices=["all", "+x", "-x", "+y", "-y"])
        self.wrap_semi_axes = LineEdit(label="ellipsoid semi-axes (mm: x y z)", value="10 10 20")
        self.wrap_lines = LineEdit(label="lines wrapping over it")
        self.add_wrap_button = PushButton(text="add wrap surface")
        self.save_path = FileEdit(label="save to (empty: the model)", mode="w", filter="*.json", nullable=True)
        self.save_button = PushButton(text="save")
        self.when_changed(self.add_attachment_button, self._add_attachment)
        self.when_changed(self.add_line_button, self._add_line)
        self.when_changed(self.add_muscle_button, self._add_muscle)
        self.when_changed(self.add_wrap_button, self._add_wrap)
        self.when_changed(self.save_button, self._save)
        controls = [self.bone, self.kind, self.attachment_name, self.radius, self.add_attachment_button, self.line_name,
                    self.line_attachments, self.muscle_name, self.pcsa, self.fibre_length, self.tendon_slack, self.pennation,
                    self.add_line_button, self.strength, self.group_lines,
                    self.add_muscle_button, self.wrap_name, self.wrap_type, self.wrap_axis, self.wrap_radius, self.wrap_length,
                    self.wrap_quadrant, self.wrap_semi_axes, self.wrap_lines, self.add_wrap_button, self.save_path, self.save_button]
        super().__init__(napari_viewer, controls, model_path=model_path)
        self.when_changed(self.radius, self.highlight)
        self.when_changed(self.bone, self.highlight)

    def load(self, path):
        self.editor = MuscleEditor.open(path)
        self.brushed = {}
        self._draw()
        if BRUSH_LAYER not in self.viewer.layers:
            self.viewer.add_points(np.empty((0, 3)), name=BRUSH_LAYER, ndim=3, size=2, face_color="yellow")
        brush = self.viewer.layers[BRUSH_LAYER]
        brush.mode = "pan_zoom"  # clicks are picked on the surface here, not dropped on the camera plane
        if self._brush_bound is not brush:  # one callback per brush layer, released on close
            self.bindings.append(brush.mouse_drag_callbacks, self._on_press)
            self._brush_bound = brush
        self.viewer.layers.selection.active = brush
        self.status.value = f"{len(self.editor.model.attachments)} attachments, {len(self.editor.model.action_lines)} action lines"

    # picking ----------------------------------------------------------------------------------
    def pick_at(self, position, view_direction=None) -> None:
        """Brush at the bone surface a click at napari world ``position`` (``(z, y, x)`` mm)
        shows: with ``view_direction`` (3-D view, ``(z, y, x)``) the first visible bone surface
        along the view ray, without it (2-D slice view) the nearest bone surface point."""
        visible = visible_bones(self.viewer, self.editor.model)
        direction = None if view_direction is None else np.asarray(view_direction, float)[::-1]
        picked = self.editor.pick(np.asarray(position, float)[::-1], direction, bones=visible)
        if picked is None:
            self.status.value = "no bone under the click"
            return
        bone, point = picked
        brush = self.viewer.layers[BRUSH_LAYER]
        if bone != self.bone.value:  # a stroke stays on one bone
            brush.data = np.empty((0, 3))
            self.bone.value = bone
        brush.add(point[::-1])
        self.highlight()
        self.status.value = f"brushed {len(self.brushed.get(bone, []))} triangles on {bone}"

    def brush_points(self) -> np.ndarray:
        """The brush layer's points as ``(x, y, z)`` mm in ``O0``."""
        return np.asarray(self.viewer.layers[BRUSH_LAYER].data, float).reshape(-1, 3)[:, ::-1] if BRUSH_LAYER in self.viewer.layers else np.empty((0, 3))

    def highlight(self) -> None:
        """Colour the triangles the brush points select on the chosen bone (vertex colours)."""
        if self.editor is None:
            return
        points, bone = self.brush_points(), self.bone.value
        self.brushed = {bone: self.editor.brush_all(bone, points, radius_mm=self.radius.value)} if len(points) and bone else {}
        for entry in self.editor.model.bones:
            name = f"bone {entry.name}"
            if name not in self.viewer.layers or entry.mesh is None:
                continue
            layer = self.viewer.layers[name]
            triangles = self.brushed.get(entry.name)
            if triangles is None or not len(triangles):
                if layer.vertex_colors is not None:
                    layer.vertex_colors = None
                continue
            colours = np.tile(np.asarray(BONE_RGBA, np.float32), (len(layer.data[0]), 1))
            colours[np.unique(np.asarray(layer.data[1])[triangles])] = BRUSHED_RGBA
            layer.vertex_colors = colours

    def _add_attachment(self):
        points = self.brush_points()
        if not len(points):
            raise WorkbenchError("select the 'attachment brush' layer and click on the bone surface first")
        name = self.attachment_name.value.strip()
        if not name:
            raise WorkbenchError("name the attachment")
        triangles = self.editor.brush_all(self.bone.value, points, radius_mm=self.radius.value)
        self.editor.add_attachment(name=name, bone=self.bone.value, kind=self.kind.value, triangles=triangles)
        attachment = self.editor.model.attachment(name)
        self.status.value = f"attachment {name}: {len(attachment.triangles)} triangles on {attachment.bone}"
        self.viewer.layers[BRUSH_LAYER].data = np.empty((0, 3))
        self._draw()
        self.highlight()

    def _add_line(self):
        architecture = {"optimal_fibre_length_mm": self.fibre_length.value or None, "tendon_slack_length_mm": self.tendon_slack.value or None,
                        "pennation_deg": self.pennation.value}
        self.editor.add_action_line(name=self.line_name.value.strip(), attachments=_names(self.line_attachments.value),
                                    muscle=self.muscle_name.value.strip() or None, pcsa_cm2=self.pcsa.value,
                                    musculotendon=architecture if any(architecture.values()) else None)
        self.status.value = f"action line {self.line_name.value.strip()}"
        self._draw()

    def _add_muscle(self):
        self.editor.add_muscle(name=self.muscle_name.value.strip(), action_lines=_names(self.group_lines.value),
                               material_strength_mpa=self.strength.value)
        self.status.value = f"muscle {self.muscle_name.value.strip()}"

    def _add_wrap(self):
        points = np.asarray(self.viewer.layers[BRUSH_LAYER].data)
        if not len(points):
            raise WorkbenchError("click the surface's centre into the 'attachment brush' layer first")
        name, kind = self.wrap_name.value.strip(), self.wrap_type.value
        cylinder, ellipsoid = kind == "cylinder", kind == "ellipsoid"
        semi_axes = None
        if ellipsoid:
            try:
                semi_axes = [float(v) for v in self.wrap_semi_axes.value.replace(",", " ").split()]
            except ValueError:
                raise WorkbenchError(f"wrap surface {name!r}: semi-axes {self.wrap_semi_axes.value!r} are not three numbers (mm)") from None
        self.editor.add_wrap_surface(name=name, bone=self.bone.value, point_o0=points[-1][::-1], type=kind,
                                     axis_joint=self.wrap_axis.value if cylinder or ellipsoid else None,
                                     radius_mm=None if ellipsoid else self.wrap_radius.value, semi_axes_mm=semi_axes,
                                     length_mm=self.wrap_length.value if cylinder else None,
                                     quadrant=self.wrap_quadrant.value if cylinder else "all", lines=tuple(_names(self.wrap_lines.value)))
        self.status.value = f"wrap surface {name} on {self.bone.value}: {', '.join(self.editor.model.lines_over(name)) or 'no line'}"
        self._draw()

    def _save(self):
        self.status.value = f"saved {self.editor.save(self.save_target())}"

    def _draw(self):
        """Bones, frames, action lines and attachment centroids; the active layer stays the one
        the user works in (drawing a new layer would make it the active one)."""
        active = self.viewer.layers.selection.active
        show_model(self.viewer, self.editor.model, self.editor.model_dir, kin.forward_kinematics(self.editor.model))
        if active is not None and active in self.viewer.layers:
            self.viewer.layers.selection.active = active
