"""napari dock widget of the skin plugin (*Skin*): choose the outer and inner surface files
(``(x, y, z)`` mm in ``O0``, PLY/STL/OBJ/OFF), attach them as a skin of the model, see the
outer surface coloured by its thickness (mm) with a colour bar and min / median / max, save.

Each skin of the model is a Surface layer ``skin <name>`` (napari ``(z, y, x)`` mm) whose
vertex values are the thickness, with the bones and the rest of the model drawn by
:mod:`workbench.napari.model_view`.  All logic is in :class:`workbench_skin.editor.SkinEditor`.
Registered through ``napari.yaml`` (npe2).
"""

from __future__ import annotations

import numpy as np
from magicgui.widgets import FileEdit, Label, LineEdit, PushButton

from workbench.model import kinematics as kin
from workbench.napari.model_dock import ModelDock
from workbench.napari.model_view import SEE_THROUGH, show, show_model, to_napari
from workbench_skin.editor import SkinEditor, thickness_summary

THICKNESS_COLOURMAP = "viridis"
SURFACE_FILTER = "*.ply *.stl *.obj *.off"


#: the skin layer's opacity: the model inside shows through
SKIN_OPACITY = 0.35


def thickness_text(name: str, summary: dict) -> str:
    """The status line of a skin's thickness map (mm)."""
    return f"skin {name}: thickness min {summary['min']:.2f}, median {summary['median']:.2f}, max {summary['max']:.2f} mm"


def contrast_limits(summary: dict) -> tuple[float, float]:
    """The colour range of a thickness map: min to max, widened to 0.1 mm when it is flat
    (napari needs a range)."""
    low, high = summary["min"], summary["max"]
    return (low, high) if high - low > 1e-6 else (low - 0.05, low + 0.05)


def colour_bar_text(name: str, low: float, high: float) -> str:
    """The colour bar's rich text: the low end's value at the left, the high end's at the right."""
    return (f'<table width="100%"><tr><td align="left">{low:.2f} mm</td><td align="center">thickness of {name}</td>'
            f'<td align="right"><span style="color: black">{high:.2f} mm</span></td></tr></table>')  # black on the bright end


def colour_bar_style(colours) -> str:
    """A Qt style sheet painting a horizontal gradient through ``colours`` (RGB(A) in 0-1)."""
    stops = ", ".join(f"stop:{i / (len(colours) - 1):.3f} rgb({int(255 * c[0])}, {int(255 * c[1])}, {int(255 * c[2])})"
                      for i, c in enumerate(colours))
    return f"QLabel {{ background: qlineargradient(x1:0, y1:0, x2:1, y2:0, {stops}); color: white; padding: 2px; }}"


class SkinWidget(ModelDock):
    """Skin editing on ``napari_viewer``; ``model_path`` opens a model at once."""

    def __init__(self, napari_viewer, model_path=None):
        from napari.utils.colormaps import ensure_colormap

        self.editor: SkinEditor | None = None
        self.outer = FileEdit(label="outer surface (skin)", filter=SURFACE_FILTER)
        self.inner = FileEdit(label="inner surface (fascia)", filter=SURFACE_FILTER)
        self.skin_name = LineEdit(label="skin name", value="skin")
        self.attach_button = PushButton(text="attach")
        self.colour_bar = Label(value="thickness (mm)")
        self.colour_bar.native.setStyleSheet(colour_bar_style(ensure_colormap(THICKNESS_COLOURMAP).map(np.linspace(0.0, 1.0, 9))))
        self.save_path = FileEdit(label="save to (empty: the model)", mode="w", filter="*.json", nullable=True)
        self.save_button = PushButton(text="save")
        self.when_changed(self.attach_button, self._attach)
        self.when_changed(self.save_button, self._save)
        controls = [self.outer, self.inner, self.skin_name, self.attach_button, self.colour_bar, self.save_path, self.save_button]
        super().__init__(napari_viewer, controls, model_path=model_path)

    def load(self, path):
        self.editor = SkinEditor.open(path)
        show_model(self.viewer, self.editor.model, self.editor.model_dir, kin.forward_kinematics(self.editor.model))
        lines = [self._show(skin.name) for skin in self.editor.model.skins]
        self.status.value = "; ".join(lines) if lines else "no skin yet: choose the outer and inner surfaces and attach"

    def _attach(self):
        name = self.skin_name.value.strip()
        for field in (self.outer, self.inner):
            if field.value is None or str(field.value) in ("", ".") or not field.value.is_file():
                raise ValueError(f"choose the {field.label.split(' (')[0]} file")
        self.editor.attach(self.outer.value, self.inner.value, name=name)
        self.status.value = self._show(name) + " (attached; save to keep it)"

    def _show(self, name: str) -> str:
        """Draw skin ``name``'s outer surface coloured by thickness; returns the status text."""
        vertices, faces, thickness = self.editor.thickness_map(name)
        summary = thickness_summary(thickness)
        # see-through, so the bones, frames and action lines inside stay visible
        layer = show(self.viewer, "surface", f"skin {name}", (to_napari(vertices), faces, thickness), colormap=THICKNESS_COLOURMAP,
                     opacity=SKIN_OPACITY, blending=SEE_THROUGH)
        layer.contrast_limits = contrast_limits(summary)
        self.colour_bar.value = colour_bar_text(name, *layer.contrast_limits)
        return thickness_text(name, summary)

    def _save(self):
        self.status.value = f"saved {self.editor.save(self.save_target())}"
