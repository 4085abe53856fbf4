"""Regenerate the labelled screenshots of the topological modeler's docks (``docs/gui.md``,
"Model docks"): each dock opened from its npe2 manifest (as the Plugins menu opens it) in a shown
viewer, on the upper-limb template, driven into a typical state, the whole window saved to
``docs/dock_<name>.png``.

    xvfb-run -a .venv/bin/python scripts/dock_screenshots.py [--out docs] [--only skin ...]

The template has no skin: the *Skin* shot attaches two synthetic surfaces round its forearm -- an
outer capsule of radius 40 mm about the ulna-radius cylinder's axis and an inner one of 33 mm
moved 4 mm sideways, so the thickness runs from 3 to 11 mm round the arm.  Coordinates: meshes
``(x, y, z)`` mm in ``O0``, napari ``(z, y, x)`` mm.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
WINDOW_SIZE = (1500, 950)


def _template(folder: Path) -> Path:
    from workbench.model.entities import save_model
    from workbench.model.template import upper_limb

    model, meshes = upper_limb()
    return save_model(model, folder / "arm" / "model.json", meshes=meshes)


def _centre(viewer, layer_name: str, zoom: float, angles=(0.0, -20.0, 80.0)) -> None:
    """Look at the middle of ``layer_name``'s vertices at ``zoom`` px per mm."""
    camera = viewer.scene.camera if hasattr(viewer, "scene") else viewer.camera  # renamed in napari 0.9
    vertices = np.asarray(viewer.layers[layer_name].data[0] if isinstance(viewer.layers[layer_name].data, tuple) else viewer.layers[layer_name].data)
    camera.angles, camera.center, camera.zoom = angles, tuple((vertices.min(axis=0) + vertices.max(axis=0)) / 2), zoom


def forearm_skin(model_path: Path, folder: Path) -> tuple[Path, Path]:
    """The synthetic outer and inner skin surfaces round the template's forearm (PLY, ``O0``)."""
    import trimesh

    from workbench.model import kinematics as kin
    from workbench.model.entities import load_model

    model = load_model(model_path)
    body = model.bone("radius").rigid_body
    frame = kin.forward_kinematics(model).bones["radius"] @ np.asarray(body.inertial_frame)
    length = body.cylinder.height_mm * 0.7
    paths = []
    for radius, shift, name in ((40.0, 0.0, "outer.ply"), (33.0, 4.0, "inner.ply")):
        capsule = trimesh.creation.capsule(height=length, radius=radius, count=[96, 96])
        capsule.apply_translation([shift, 0.0, 0.0])  # trimesh's capsule is centred at the origin, along z
        capsule.apply_transform(frame)
        paths.append(folder / name)
        capsule.export(paths[-1])
    return paths[0], paths[1]


# -- one function per dock: drive it into the state shown ---------------------------------------
def stage_joints(viewer, widget, folder):
    widget.joint.value = "UH"
    widget.parameter.value = "theta_u"
    widget.slider.value = -90.0
    _centre(viewer, "bone humerus", 1.6)


def stage_muscles(viewer, widget, folder):
    from workbench.model import kinematics as kin

    widget.bone.value = "humerus"
    model = widget.editor.model
    site = model.attachment(next(a.name for a in model.attachments if a.bone == "humerus"))
    point = (kin.forward_kinematics(model).bones["humerus"] @ np.append(site.centroid, 1.0))[:3]
    widget.radius.value = 8.0
    widget.pick_at(point[::-1])  # as a click in a slice view: snapped to the humerus surface
    widget.attachment_name.value = "my_origin"
    _centre(viewer, "bone humerus", 1.6)


def stage_rigid_bodies(viewer, widget, folder):
    widget.bone.value = "humerus"
    widget.fit_button.clicked()
    widget.amount.value = 1100.0
    _centre(viewer, "bone humerus", 1.3)


def stage_skin(viewer, widget, folder):
    outer, inner = forearm_skin(widget.path.value, folder)
    widget.outer.value, widget.inner.value = outer, inner
    widget.attach_button.clicked()
    _centre(viewer, "skin skin", 1.7, angles=(0.0, 30.0, 70.0))


def stage_dynamics(viewer, widget, folder):
    from workbench_dynamics.motion import minimum_jerk, write_table_csv

    time, values = minimum_jerk([-10.0], [-100.0], 1.0, rate_hz=20)
    widget.motion_file.value = write_table_csv(folder / "flexion.csv", ["time", "UH.theta_u"], np.column_stack([time, values]))
    widget.time.value = 12
    _centre(viewer, "bone humerus", 1.6)


def stage_reaching(viewer, widget, folder):
    widget.commands_file.value = REPO / "examples" / "reach.toml"
    widget.time.value = widget.time.max
    _centre(viewer, "bone humerus", 1.3)


#: shot name -> (npe2 plugin, widget display name, stage)
DOCKS = {
    "joints": ("workbench-joints", "Joints", stage_joints),
    "muscles": ("workbench-muscles", "Muscles", stage_muscles),
    "rigid_bodies": ("workbench-rigid-bodies", "Rigid bodies", stage_rigid_bodies),
    "skin": ("workbench-skin", "Skin", stage_skin),
    "dynamics": ("workbench-dynamics", "Dynamics", stage_dynamics),
    "reaching": ("workbench-dynamics", "Reaching", stage_reaching),
}


def shoot(name: str, model_path: Path, out: Path, folder: Path) -> Path:
    """Open dock ``name`` on the model, stage it, save the whole window to ``out/dock_<name>.png``."""
    import imageio.v3 as iio
    import napari
    from qtpy.QtWidgets import QApplication

    plugin, display, stage = DOCKS[name]
    viewer = napari.Viewer(title="Anatomy workbench -- topological modeler", show=True)
    try:
        viewer.window.resize(*WINDOW_SIZE)
        viewer.dims.ndisplay = 3
        _, widget = viewer.window.add_plugin_dock_widget(plugin, display)
        widget.path.value = model_path
        QApplication.processEvents()
        stage(viewer, widget, folder)
        for _ in range(5):
            QApplication.processEvents()
        if widget.status.value.startswith("error"):
            raise SystemExit(f"{display}: {widget.status.value}")
        target = out / f"dock_{name}.png"
        iio.imwrite(target, viewer.screenshot(canvas_only=False, flash=False))
        return target
    finally:
        viewer.close()


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=REPO / "docs")
    parser.add_argument("--only", nargs="*", choices=sorted(DOCKS), default=None)
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        model_path = _template(folder)
        for name in args.only or DOCKS:
            print(shoot(name, model_path, args.out, folder))


if __name__ == "__main__":
    main()
