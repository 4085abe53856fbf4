"""Annotate the phantom forearm into a topological model with the built-in plugins, end to end.

    .venv/bin/python examples/phantom_arm.py OUT_DIR [--screenshot PNG]   # PNG: xvfb-run, GUI extra

1. Reconstruct radius, ulna, skin and the two muscle compartments from the phantom's truth
   contours (seed 0), in mm in the phantom's CT frame (= ``O0`` here).
2. Bones radius and ulna; an ulno-radial hinge (UR) along the fitted axis of the radius
   (joints plugin: ``centre_on_axis``), rest read off the assembly, range -90..90 degrees.
3. Attachments brushed on the bone surfaces (muscles plugin): a pronator-like line from the
   distal ulna to the radius, a supinator-like line from the proximal ulna round a guide on the
   radius; their muscles with PCSA (cm^2).
4. The hand-forearm equivalent cylinder (seed eq. 2.7-2.9) shared by ulna and radius.
5. Skin: outer = the skin surface, inner = the muscle compartments (the deep fascia), so the
   thickness map is skin + subcutaneous fat.
6. ``model.json`` + meshes, ``arm.osim`` + STL geometry, and ``frames.json`` at 45 degrees of UR.

Every edit runs through the registered plugin steps (``workbench.plugins.get_step``), as a
pipeline would.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def _run(step_id: str, model_path: Path, out_dir: Path, parameters: dict, **inputs) -> Path:
    from workbench.plugins import RunContext, get_step, validate_parameters

    step = get_step(step_id)
    folder = out_dir / "steps" / f"{len(list((out_dir / 'steps').glob('*'))):02d}_{step_id}"
    folder.mkdir(parents=True)
    context = RunContext(out_dir=folder, inputs={"model": model_path, **inputs})
    return step.run(context, validate_parameters(step, parameters))["model"]


def build(out_dir: str | Path) -> Path:
    """Write the annotated phantom forearm under ``out_dir``; return the final model path."""
    import trimesh

    from workbench.contours import parse_document
    from workbench.mesh import write_mesh
    from workbench.model.entities import Model, load_model, save_model
    from workbench.model.export import export_osim
    from workbench.model.cli import posture_document
    from workbench.io import write_json
    from workbench.phantom import make_phantom
    from workbench.reconstruct import reconstruct
    from workbench_joints import centre_on_axis

    out_dir = Path(out_dir)
    (out_dir / "steps").mkdir(parents=True, exist_ok=True)
    surfaces = reconstruct(parse_document(make_phantom(0).truth["ct"]), labels=["radius", "ulna", "skin", "flexors", "extensors"])
    meshes = {name: s.mesh for name, s in surfaces.items()}
    recon = out_dir / "surfaces"
    recon.mkdir(exist_ok=True)
    write_mesh(meshes["skin"], recon / "skin.ply")
    write_mesh(trimesh.util.concatenate([meshes["flexors"], meshes["extensors"]]), recon / "fascia.ply")

    skeleton = Model.model_validate({"name": "phantom-forearm", "bones": [
        {"name": "ulna", "mesh": "meshes/ulna.ply"}, {"name": "radius", "mesh": "meshes/radius.ply"}]})
    start = out_dir / "steps" / "00_bones" / "model.json"
    save_model(skeleton, start, meshes={"meshes/ulna.ply": meshes["ulna"], "meshes/radius.ply": meshes["radius"]})

    radius, ulna = meshes["radius"], meshes["ulna"]
    axis_frame, _ = centre_on_axis(np.eye(4), radius.vertices)
    model_path = _run("joints.create", start, out_dir, {
        "name": "UR", "type": "hinge", "reference_bone": "ulna", "moving_bone": "radius",
        "reference_frame_o0": axis_frame.tolist(), "limits": {"theta_r": [-90, 90]},
        "parameter_names": ["theta_r", "phi_r", "psi_r"]})

    def lateral(mesh, z_fraction, side):
        """A surface point at a height fraction of the bone, on the side facing the other bone."""
        low, high = mesh.bounds[:, 2]
        z = low + z_fraction * (high - low)
        ring = mesh.vertices[np.abs(mesh.vertices[:, 2] - z) < 1.0]
        return ring[np.argmax(ring @ side)].tolist()

    towards_radius = radius.centroid - ulna.centroid
    sites = [
        ("pronator.origin", "ulna", "origin", lateral(ulna, 0.2, towards_radius)),
        ("pronator.insertion", "radius", "insertion", lateral(radius, 0.3, -towards_radius)),
        ("supinator.origin", "ulna", "origin", lateral(ulna, 0.85, towards_radius)),
        ("supinator.guide", "radius", "guide", lateral(radius, 0.75, np.cross([0, 0, 1], towards_radius))),
        ("supinator.insertion", "radius", "insertion", lateral(radius, 0.6, -towards_radius)),
    ]
    for name, bone, kind, centre in sites:
        model_path = _run("muscles.attachment", model_path, out_dir,
                          {"name": name, "bone": bone, "kind": kind, "centre_mm": centre, "radius_mm": 2.5})
    model_path = _run("muscles.action_line", model_path, out_dir, {
        "name": "pronator", "attachments": ["pronator.origin", "pronator.insertion"], "muscle": "pronator_quadratus", "pcsa_cm2": 1.5})
    model_path = _run("muscles.action_line", model_path, out_dir, {
        "name": "supinator", "attachments": ["supinator.origin", "supinator.guide", "supinator.insertion"], "muscle": "supinator", "pcsa_cm2": 3.0})
    model_path = _run("rigid_bodies.hand_forearm", model_path, out_dir, {})
    model_path = _run("skin.attach", model_path, out_dir, {"outer": "skin", "inner": "fascia"}, surfaces=recon)

    final = out_dir / "model" / "model.json"
    save_model(load_model(model_path), final, copy_from=Path(model_path).parent)
    model = load_model(final)
    export_osim(model, out_dir / "arm.osim", model_dir=final.parent)
    write_json(out_dir / "frames.json", posture_document(model, {"UR": {"theta_r": 45.0}}))
    return final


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
            if layer.name.startswith("bone "):
                layer.colormap, layer.opacity = "bone", 0.35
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


if __name__ == "__main__":
    if len(sys.argv) not in (2, 4) or (len(sys.argv) == 4 and sys.argv[2] != "--screenshot"):
        sys.exit("usage: phantom_arm.py OUT_DIR [--screenshot PNG]")
    path = build(sys.argv[1])
    print(f"annotated phantom forearm -> {path}")
    if len(sys.argv) == 4:
        print(f"3-D view -> {screenshot(path, sys.argv[3], pose={'UR': {'theta_r': 45.0}})}")
