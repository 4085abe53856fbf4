"""napari dock widget of the muscles plugin: brush attachments on bone surfaces, build action
lines from ordered attachments, group them into muscles, save.

Click points into the ``attachment brush`` Points layer on a bone surface (napari ``(z, y, x)``
mm), then *add attachment*: the triangles within the brush radius of the surface point nearest
the last point become the attachment.  Bones, joint frames and the action lines (polylines
through the attachment centroids) are drawn with :mod:`workbench.napari.model_view`; the logic is
:class:`workbench_muscles.editor.MuscleEditor`.  Registered through ``napari.yaml`` (npe2).
"""

from __future__ import annotations

import numpy as np
from magicgui.widgets import ComboBox, FloatSpinBox, LineEdit, PushButton

from workbench.errors import WorkbenchError
from workbench.model import kinematics as kin
from workbench.napari.model_view import show, show_model
from workbench.napari.model_dock import ModelDock
from workbench_muscles.editor import MuscleEditor

BRUSH_LAYER = "attachment brush"


def _names(text: str) -> list[str]:
    return [part.strip() for part in text.split(",") if part.strip()]


class MusclesWidget(ModelDock):
    """Muscle editing on ``napari_viewer``; ``model_path`` opens a model at once."""

    def __init__(self, napari_viewer, model_path=None):
        self.editor: MuscleEditor | None = None
        self.bone = ComboBox(label="bone", choices=[])
        self.kind = ComboBox(label="kind", choices=["origin", "guide", "insertion"])
        self.attachment_name = LineEdit(label="attachment")
        self.radius = FloatSpinBox(label="brush radius (mm)", value=2.0, min=0.1, max=50.0, step=0.5)
        self.add_attachment_button = PushButton(text="add attachment")
        self.line_name = LineEdit(label="action line")
        self.line_attachments = LineEdit(label="attachments (in order)")
        self.muscle_name = LineEdit(label="muscle")
        self.pcsa = FloatSpinBox(label="PCSA (cm^2)", value=1.0, min=0.01, max=100.0, step=0.1)
        self.add_line_button = PushButton(text="add action line")
        self.strength = FloatSpinBox(label="strength (MPa)", value=0.7, min=0.01, max=10.0, step=0.05)
        self.group_lines = LineEdit(label="muscle's action lines")
        self.add_muscle_button = PushButton(text="group into muscle")
        self.save_button = PushButton(text="save")
        self.add_attachment_button.changed.connect(lambda _=None: self.guard(self._add_attachment))
        self.add_line_button.changed.connect(lambda _=None: self.guard(self._add_line))
        self.add_muscle_button.changed.connect(lambda _=None: self.guard(self._add_muscle))
        self.save_button.changed.connect(lambda _=None: self.guard(self._save))
        controls = [self.bone, self.kind, self.attachment_name, self.radius, self.add_attachment_button, self.line_name,
                    self.line_attachments, self.muscle_name, self.pcsa, self.add_line_button, self.strength, self.group_lines,
                    self.add_muscle_button, self.save_button]
        super().__init__(napari_viewer, controls, model_path=model_path)

    def load(self, path):
        self.editor = MuscleEditor.open(path)
        self.bone.choices = [b.name for b in self.editor.model.bones if b.mesh is not None]
        self._draw()
        if BRUSH_LAYER not in self.viewer.layers:
            self.viewer.add_points(np.empty((0, 3)), name=BRUSH_LAYER, ndim=3, size=2, face_color="yellow")
        self.status.value = f"{len(self.editor.model.attachments)} attachments, {len(self.editor.model.action_lines)} action lines"

    def _add_attachment(self):
        points = np.asarray(self.viewer.layers[BRUSH_LAYER].data)
        if not len(points):
            raise WorkbenchError("click a point on the bone surface into the 'attachment brush' layer first")
        name = self.attachment_name.value.strip()
        if not name:
            raise WorkbenchError("name the attachment")
        self.editor.add_attachment(name=name, bone=self.bone.value, kind=self.kind.value, point_o0=points[-1][::-1], radius_mm=self.radius.value)
        attachment = self.editor.model.attachment(name)
        self.status.value = f"attachment {name}: {len(attachment.triangles)} triangles on {attachment.bone}"
        self._draw()

    def _add_line(self):
        self.editor.add_action_line(name=self.line_name.value.strip(), attachments=_names(self.line_attachments.value),
                                    muscle=self.muscle_name.value.strip() or None, pcsa_cm2=self.pcsa.value)
        self.status.value = f"action line {self.line_name.value.strip()}"
        self._draw()

    def _add_muscle(self):
        self.editor.add_muscle(name=self.muscle_name.value.strip(), action_lines=_names(self.group_lines.value),
                               material_strength_mpa=self.strength.value)
        self.status.value = f"muscle {self.muscle_name.value.strip()}"

    def _save(self):
        self.status.value = f"saved {self.editor.save(self.path.value)}"

    def _draw(self):
        show_model(self.viewer, self.editor.model, self.editor.model_dir, kin.forward_kinematics(self.editor.model))
        attachments = self.editor.model.attachments
        if attachments:
            posture = kin.forward_kinematics(self.editor.model)
            centroids = np.array([(posture.bones[a.bone] @ np.append(a.centroid, 1.0))[:3][::-1] for a in attachments])
            show(self.viewer, "points", "attachments", centroids, size=3, face_color="orange")
