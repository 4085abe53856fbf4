"""The *parameters* part of the labelling dock (magicgui): one editor per snake parameter of the
current structure's preset, overrides stored in the session, "reset to preset"."""

from __future__ import annotations

from dataclasses import fields

from magicgui.widgets import ComboBox, Container, FloatSpinBox, LineEdit, PushButton, SpinBox

from workbench.errors import WorkbenchError
from workbench.segmentation.preprocess import CHANNELS
from workbench.segmentation.septum import SEPTUM_POLARITIES
from workbench.segmentation.snake import LENGTH_KEYS, POLARITIES, POLYGON_CURVES, SnakeParameters


class ParameterPanel(Container):
    """Editable snake parameters of the current structure, with "reset to preset".

    ``owner`` is the :class:`~workbench.napari.widget.LabellingWidget`; the panel reads its
    ``session``, ``current_structure`` and ``show_status()``.
    """

    def __init__(self, owner):
        # channel "auto": the colour projection learnt from each rough polygon (cryosection presets)
        choices = {"polarity": POLARITIES, "channel": CHANNELS + ("auto",), "septum_polarity": SEPTUM_POLARITIES,
                   "polygon_curve": POLYGON_CURVES}

        super().__init__(label="parameters")
        self.owner = owner
        self.editors = {}
        for spec in fields(SnakeParameters):
            if spec.name == "description":
                continue
            if spec.name in choices:
                editor = ComboBox(label=spec.name, choices=list(choices[spec.name]))
            elif spec.name == "colour":
                editor = LineEdit(label="colour (R, G, B)")
            elif isinstance(spec.default, int):
                editor = SpinBox(label=spec.name, min=1, max=100000)
            else:
                label = f"{spec.name} (mm)" if spec.name in LENGTH_KEYS else spec.name  # lengths are mm
                editor = FloatSpinBox(label=label, min=-100.0 if spec.name == "balloon" else 0.0, max=1000.0, step=0.005)
            if isinstance(editor, LineEdit):  # applied once typed, not at every keystroke
                editor.native.editingFinished.connect(lambda editor=editor, name=spec.name: self._edited(name, editor.value))
            else:
                editor.changed.connect(lambda value, name=spec.name: self._edited(name, value))
            self.editors[spec.name] = editor
        self.reset_button = PushButton(text="Reset to preset")
        self.reset_button.changed.connect(self._reset)
        self.extend([*self.editors.values(), self.reset_button])
        self._loading = False

    def show(self, structure) -> None:
        """Load the parameters of ``structure`` (``None``: disable the panel)."""
        self.enabled = structure is not None
        if structure is None:
            return
        params = self.owner.session.parameters(structure.name)  # the image's modality's variant
        overridden = dict(structure.overrides)
        self._loading = True
        try:
            for name, editor in self.editors.items():
                value = getattr(params, name)
                editor.value = ", ".join(f"{c:g}" for c in value) if name == "colour" and value is not None else ("" if value is None else value)
                editor.native.setToolTip("overridden" if name in overridden else f"from preset {structure.preset}")
        finally:
            self._loading = False
        self.reset_button.enabled = bool(overridden)

    def _edited(self, name: str, value) -> None:
        if self._loading or self.owner.current_structure is None:
            return
        structure = self.owner.current_structure
        try:
            self.owner.session.set_parameter(structure, name, _parse_colour(value) if name == "colour" else value)
        except WorkbenchError as exc:
            self.owner.show_status(str(exc))
            self.show(self.owner.session.state.structure(structure))

    def _reset(self) -> None:
        if self.owner.current_structure is not None:
            self.owner.session.reset_parameters(self.owner.current_structure)


def _parse_colour(text: str):
    text = text.strip()
    if not text:
        return None
    try:
        values = tuple(float(v) for v in text.replace(",", " ").split())
    except ValueError:
        raise WorkbenchError(f"colour must be three numbers R G B (0-255), got {text!r}") from None
    if len(values) != 3:
        raise WorkbenchError(f"colour must be three numbers R G B (0-255), got {text!r}")
    return values
