"""napari dock widget of the joints plugin: open a model, pick a joint and a parameter, move it
through its range with a slider, set min / max / rest from the slider, save.

Bones, reference (blue) and relative (pink) joint frames and action lines are drawn in 3-D
(:mod:`workbench.napari.model_view`, napari ``(z, y, x)`` mm); all logic is in
:class:`workbench_joints.editor.JointEditor`.  Registered through ``napari.yaml`` (npe2).
"""

from __future__ import annotations

from magicgui.widgets import ComboBox, FileEdit, FloatSlider, PushButton

from workbench.napari.model_view import show_model
from workbench.napari.model_dock import ModelDock
from workbench_joints.editor import JointEditor


class JointsWidget(ModelDock):
    """Joint editing on ``napari_viewer``; ``model_path`` opens a model at once."""

    def __init__(self, napari_viewer, model_path=None):
        self.editor: JointEditor | None = None
        # choices come from the open model, so napari's reset on layer changes keeps them
        self.joint = ComboBox(label="joint", choices=self.names(lambda: [j.name for j in self.editor.model.tree_joints()]))
        self.parameter = ComboBox(label="parameter", choices=self.names(lambda: self.editor.parameters(self.joint.value)))
        self.slider = FloatSlider(label="value (deg / mm)", min=-180, max=180)
        self.limit_buttons = {which: PushButton(text=f"set {which}") for which in ("min", "max", "rest")}
        self.save_path = FileEdit(label="save to (empty: the model)", mode="w", filter="*.json", nullable=True)
        self.save_button = PushButton(text="save")
        self.joint.changed.connect(lambda _: self._parameters())
        self.parameter.changed.connect(lambda _: self._range())
        self.slider.changed.connect(lambda value: self.guard(self._move, value))
        for which, button in self.limit_buttons.items():
            button.changed.connect(lambda _=None, which=which: self.guard(self._set_limit, which))
        self.save_button.changed.connect(lambda _=None: self.guard(self._save))
        controls = [self.joint, self.parameter, self.slider, *self.limit_buttons.values(), self.save_path, self.save_button]
        super().__init__(napari_viewer, controls, model_path=model_path)

    def load(self, path):
        self.editor = JointEditor.open(path)
        self.status.value = f"{len(self.editor.model.joints)} joints"

    def loaded(self):
        self._parameters()
        self._draw()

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

    def _draw(self):
        show_model(self.viewer, self.editor.model, self.editor.model_dir, self.editor.posture())
