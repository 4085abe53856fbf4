"""napari dock widget of the rigid-bodies plugin (*Rigid bodies*): choose a bone, fit its
homogeneous cylinder, give a density (kg/m^3) or a mass (kg), see the resulting mass and
inertia, set the rigid body, draw every body's inertia ellipsoid, save.

The chosen bone's cylinder (the one fitted last, else the stored one) is drawn translucent
green, the inertia ellipsoids translucent magenta, with bones, frames, attachments, action
lines and wrapping surfaces (:mod:`workbench.napari.model_view`, napari ``(z, y, x)`` mm, the
model at its rest posture).  All logic is in
:class:`workbench_rigid_bodies.editor.RigidBodyEditor`.  Registered through ``napari.yaml`` (npe2).
"""

from __future__ import annotations

import numpy as np
from magicgui.widgets import CheckBox, ComboBox, FileEdit, FloatSpinBox, Label, PushButton

from workbench.model import kinematics as kin
from workbench.model.geometry import cylinder_surface, equivalent_ellipsoid
from workbench.napari.model_dock import ModelDock
from workbench.napari.model_view import SEE_THROUGH, show, show_model, to_napari
from workbench_rigid_bodies import density_from_mass, mass_from_density
from workbench_rigid_bodies.editor import RigidBodyEditor

CYLINDER_LAYER = "cylinder"
CYLINDER_COLOURMAP = "green"
#: the two ways of giving the body's mass: (choice shown, editor keyword)
GIVEN = {"density (kg/m^3)": "density", "mass (kg)": "mass"}


def body_summary(mass_kg: float, inertia_kg_mm2) -> str:
    """One line: mass (kg), principal moments (kg mm^2) and inertia-ellipsoid semi-axes (mm)."""
    moments = np.linalg.eigvalsh(np.asarray(inertia_kg_mm2, float))
    semi, _ = equivalent_ellipsoid(mass_kg, inertia_kg_mm2)
    return (f"mass {mass_kg:.4g} kg; principal inertia {', '.join(f'{m:.4g}' for m in moments)} kg mm^2; "
            f"ellipsoid semi-axes {', '.join(f'{a:.3g}' for a in semi)} mm")


class RigidBodiesWidget(ModelDock):
    """Rigid-body editing on ``napari_viewer``; ``model_path`` opens a model at once."""

    def __init__(self, napari_viewer, model_path=None):
        self.editor: RigidBodyEditor | None = None
        # choices come from the open model, so napari's reset on layer changes keeps them
        self.bone = ComboBox(label="bone", choices=self.names(lambda: self.editor.bones()))
        self.fit_button = PushButton(text="fit cylinder")
        self.cylinder_info = Label(value="")
        self.cylinder_info.native.setWordWrap(True)
        self.given = ComboBox(label="give", choices=list(GIVEN))
        self.amount = FloatSpinBox(label="density or mass", value=1100.0, min=0.001, max=100000.0, step=10.0)
        self.amount.native.setDecimals(6)
        self.preview = Label(value="")
        self.preview.native.setWordWrap(True)
        self.set_button = PushButton(text="set rigid body")
        self.ellipsoids = CheckBox(text="show inertia ellipsoids", value=True)
        self.save_path = FileEdit(label="save to (empty: the model)", mode="w", filter="*.json", nullable=True)
        self.save_button = PushButton(text="save")
        self.when_changed(self.bone, self._chosen)
        self.when_changed(self.fit_button, self._fit)
        self.when_changed(self.given, self._given)
        self.when_changed(self.amount, self._preview)
        self.when_changed(self.set_button, self._set)
        self.when_changed(self.ellipsoids, self._draw)
        self.when_changed(self.save_button, self._save)
        controls = [self.bone, self.fit_button, self.cylinder_info, self.given, self.amount, self.preview, self.set_button,
                    self.ellipsoids, self.save_path, self.save_button]
        super().__init__(napari_viewer, controls, model_path=model_path)

    def load(self, path):
        self.editor = RigidBodyEditor.open(path)
        bodies = [b.name for b in self.editor.model.bones if b.rigid_body is not None]
        self.status.value = f"{len(bodies)} rigid bodies" + (f" ({', '.join(bodies)})" if bodies else "")

    def loaded(self):
        self._draw()
        self._chosen()

    # controls ---------------------------------------------------------------------------------
    def _chosen(self):
        """Show the chosen bone's cylinder and body, and preview the mass from the entry."""
        if not (self.editor and self.bone.value):
            return
        cylinder, body = self.editor.cylinder(self.bone.value), self.editor.model.bone(self.bone.value).rigid_body
        lines = ["no cylinder: fit one" if cylinder is None else
                 f"cylinder r {cylinder.radius_mm:.2f} mm, h {cylinder.height_mm:.2f} mm, {cylinder.volume_mm3 / 1e3:.4g} cm^3"]
        lines.append("now: no rigid body" if body is None else f"now: {body_summary(body.mass_kg, body.inertia_kg_mm2)}")
        self.cylinder_info.value = "\n".join(lines)
        self._draw_cylinder()
        self._preview()

    def _fit(self):
        self.editor.fit(self.bone.value)
        self._chosen()
        self.status.value = f"fitted the cylinder of {self.bone.value}: set the rigid body to keep it"

    def _given(self):
        """Switching between density and mass keeps the body: the entry converts (through the
        chosen bone's cylinder volume) when there is one."""
        cylinder = self.editor.cylinder(self.bone.value) if self.editor and self.bone.value else None
        if cylinder is not None:
            convert = mass_from_density if GIVEN[self.given.value] == "mass" else density_from_mass
            with self.amount.changed.blocked():
                self.amount.value = convert(self.amount.value, cylinder.volume_mm3)
        self._preview()

    def _preview(self):
        if not (self.editor and self.bone.value):
            return
        if self.editor.cylinder(self.bone.value) is None:
            self.preview.value = ""
            return
        body = self.editor.body(self.bone.value, self.amount.value, GIVEN[self.given.value])
        self.preview.value = f"to set: {body_summary(body.mass_kg, body.inertia_kg_mm2)}"

    def _set(self):
        body = self.editor.set(self.bone.value, self.amount.value, GIVEN[self.given.value])
        self.status.value = f"{self.bone.value}: {body_summary(body.mass_kg, body.inertia_kg_mm2)}"
        self._draw()
        self._chosen()

    def _save(self):
        self.status.value = f"saved {self.editor.save(self.save_target())}"

    # drawing ----------------------------------------------------------------------------------
    def _draw(self):
        if self.editor is not None:
            show_model(self.viewer, self.editor.model, self.editor.model_dir, kin.forward_kinematics(self.editor.model),
                       inertia=bool(self.ellipsoids.value))

    def _draw_cylinder(self):
        """The chosen bone's cylinder at the rest posture (none: the layer is hidden)."""
        cylinder = self.editor.cylinder(self.bone.value)
        if cylinder is None:
            if CYLINDER_LAYER in self.viewer.layers:
                self.viewer.layers[CYLINDER_LAYER].visible = False
            return
        frame = kin.forward_kinematics(self.editor.model).bones[self.bone.value] @ cylinder.frame
        vertices, faces = cylinder_surface(cylinder.radius_mm, cylinder.height_mm, frame)
        layer = show(self.viewer, "surface", CYLINDER_LAYER, (to_napari(vertices), faces, np.ones(len(vertices))), colormap=CYLINDER_COLOURMAP,
                     contrast_limits=(0.0, 1.0), opacity=0.3, blending=SEE_THROUGH)
        layer.visible = True

