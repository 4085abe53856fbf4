"""Annotate the phantom forearm into a topological model with the built-in plugins, end to end.

    .venv/bin/python examples/phantom_arm.py OUT_DIR [--screenshot PNG]   # PNG: xvfb-run, GUI extra
    .venv/bin/python examples/phantom_arm.py --render MODEL_DIR PNG      # e.g. a pipeline run's model

1. Reconstruct radius, ulna, skin and the two muscle compartments from the phantom's truth
   contours (seed 0), in mm in the phantom's CT frame (= ``O0`` here).
2. Annotate them with :func:`workbench_forearm.annotate_forearm` -- the same function as the
   main job's ``annotate_forearm`` pipeline step (which reads the assembled model instead): an
   ulno-radial hinge on the fitted radius axis, pronator- and supinator-like action lines over
   attachments brushed on the bone surfaces, the hand-forearm cylinder shared by ulna and radius,
   the skin over the deep fascia; every edit through the registered plugin steps.
3. ``OUT_DIR`` gets ``model.json`` + meshes, ``arm.osim`` + STL geometry and ``frames.json`` at 45
   degrees of UR.

``--render`` draws an existing annotated model folder (bones, joint frames, action lines) at the
pose of the ``frames.json`` beside it, e.g. ``runs/phantom_arm/annotate_forearm/annotated_model``
after ``scripts/demo``; that is how ``docs/phantom_arm.png`` is made.
"""

from __future__ import annotations

import sys
from pathlib import Path

LABELS = ["radius", "ulna", "skin", "flexors", "extensors"]


def build(out_dir: str | Path) -> Path:
    """Write the annotated phantom forearm into ``out_dir``; return its ``model.json``."""
    from workbench_forearm import annotate_forearm
    from workbench.contours import parse_document
    from workbench.synthetic.phantom import make_phantom
    from workbench.surfaces.reconstruct import reconstruct

    surfaces = reconstruct(parse_document(make_phantom(0).truth["ct"]), labels=LABELS)
    source = {"surfaces": "phantom seed 0, truth contours (ct), workbench.surfaces.reconstruct"}
    return annotate_forearm({name: s.mesh for name, s in surfaces.items()}, out_dir, source=source)


def frames_pose(model_dir: str | Path) -> dict | None:
    """The joint values of the ``frames.json`` beside a model (``None`` without one: rest)."""
    from workbench.io import read_json

    frames = Path(model_dir) / "frames.json"
    if not frames.is_file():
        return None
    return {name: joint["values"] for name, joint in read_json(frames)["joints"].items() if "values" in joint}


def screenshot(model_path: str | Path, png: str | Path, *, pose: dict | None = None) -> Path:
    """Render bones, joint frames (reference blue, relative pink) and action lines in 3-D with
    napari (needs the GUI extra and a display, e.g. ``xvfb-run``)."""
    import napari

    from workbench.model import kinematics as kin
    from workbench.model.display import show_model
    from workbench.model.entities import load_model

    model_path = Path(model_path)
    model = load_model(model_path)
    from qtpy.QtWidgets import QApplication

    viewer = napari.Viewer(show=True)  # an unshown canvas renders black
    viewer.window.resize(900, 1000)
    try:
        show_model(viewer, model, model_path.parent, kin.forward_kinematics(model, pose))
        for layer in viewer.layers:
            if layer.name.startswith("bone "):  # no depth test: remeshed triangles come in no sorted order
                layer.colormap, layer.opacity, layer.blending = "bone", 0.35, "translucent_no_depth"
            elif layer.name.endswith(" frames"):
                layer.edge_width = 2.5
        viewer.layers["action lines"].edge_width = 0.6
        viewer.dims.ndisplay = 3
        QApplication.processEvents()
        viewer.reset_view()
        camera = viewer.scene.camera if hasattr(viewer, "scene") else viewer.camera  # renamed in napari 0.9
        camera.angles = (-30.0, -30.0, 60.0)
        camera.zoom *= 0.6
        viewer.screenshot(str(png), canvas_only=True, flash=False)
    finally:
        viewer.close()
    return Path(png)


def main(argv: list[str]) -> None:
    if len(argv) == 3 and argv[0] == "--render":
        model_dir = Path(argv[1])
        print(f"3-D view -> {screenshot(model_dir / 'model.json', argv[2], pose=frames_pose(model_dir))}")
        return
    if len(argv) not in (1, 3) or (len(argv) == 3 and argv[1] != "--screenshot"):
        sys.exit("usage: phantom_arm.py OUT_DIR [--screenshot PNG] | phantom_arm.py --render MODEL_DIR PNG")
    path = build(argv[0])
    print(f"annotated phantom forearm -> {path}")
    if len(argv) == 3:
        print(f"3-D view -> {screenshot(path, argv[2], pose=frames_pose(path.parent))}")


if __name__ == "__main__":
    main(sys.argv[1:])
