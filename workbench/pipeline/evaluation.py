"""Accuracy of a pipeline run against the phantom's ground truth.

Given the artefacts of a run (see :mod:`workbench.pipeline.steps`), whatever can be checked is:

* ``segmentation`` -- boundary distance (px) of fitted to true contours, per modality and label;
* ``surfaces`` -- two-way distance (mm) between each surface reconstructed from fitted
  contours and the surface reconstructed the same way from the true contours;
* ``matching`` -- target registration error (mm) of the estimated transform against the
  phantom's true one, at every vertex of the moving modality's surfaces, plus FRE / LOO;
* ``assembly`` -- for labels reconstructed in both modalities, the two-way distance (mm) between
  the matched moving-modality surface and the reference-modality surface;
* ``annotation`` -- the annotated model against the phantom's analytic anatomy: the distance of
  every attachment centroid on a phantom bone to that bone's true surface, and the angle and
  offset of every hinge moving a phantom bone from that bone's true centre line.

Points and meshes are physical ``(x, y, z)`` mm.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from workbench.geometry import apply_matrix


def _stats(values) -> dict:
    values = np.asarray(values, dtype=float)
    return {
        "mean": round(float(values.mean()), 4),
        "median": round(float(np.median(values)), 4),
        "p95": round(float(np.percentile(values, 95)), 4),
        "max": round(float(values.max()), 4),
    }


def mesh_distances(a, b, *, samples: int = 5000, seed: int = 0, z_range=None) -> dict:
    """Two-way surface distance (mm): points spread by area on each mesh, to the other mesh;
    only points with ``z_range[0] <= z <= z_range[1]`` count when a range is given."""
    import trimesh

    from workbench.surfaces.mesh import point_distance

    on_a, _ = trimesh.sample.sample_surface(a, samples, seed=seed)
    on_b, _ = trimesh.sample.sample_surface(b, samples, seed=seed + 1)
    if z_range is not None:
        on_a, on_b = (p[(p[:, 2] >= z_range[0]) & (p[:, 2] <= z_range[1])] for p in (on_a, on_b))
    return _stats(np.concatenate([point_distance(b, on_a), point_distance(a, on_b)]))


def run_metrics(inputs: dict[str, Path], *, modalities, samples: int = 5000) -> dict:
    """Every metric the artefacts in ``inputs`` (kind -> path) allow."""
    metrics: dict = {"format": "workbench.metrics/1"}
    segmentation = {m: _segmentation(inputs, m) for m in modalities if {f"contours/fitted/{m}", f"contours/truth/{m}"} <= set(inputs)}
    if segmentation:
        metrics["segmentation_px"] = segmentation
    surfaces = {m: _surfaces(inputs, m, samples) for m in modalities if {f"surfaces/{m}", f"contours/truth/{m}"} <= set(inputs)}
    if surfaces:
        metrics["surfaces_mm"] = surfaces
    for kind in sorted(k for k in inputs if k.startswith("transform/")):
        moving, fixed = kind.removeprefix("transform/").split("_to_")
        if "phantom" in inputs and f"surfaces/{moving}" in inputs:
            metrics.setdefault("matching_mm", {})[f"{moving}_to_{fixed}"] = _matching(inputs, kind, moving)
        if f"surfaces/{fixed}" in inputs and f"surfaces/{moving}" in inputs:
            metrics.setdefault("assembly_mm", {})[f"{moving}_to_{fixed}"] = _assembly(inputs, kind, moving, fixed, samples)
    if {"annotated_model", "phantom"} <= set(inputs):
        metrics["annotation"] = _annotation(inputs)
    return metrics


def _segmentation(inputs, modality) -> dict:
    from workbench.contours import load_document
    from workbench.segmentation.metrics import accuracy_table, match_contours

    fitted = load_document(inputs[f"contours/fitted/{modality}"])
    truth = load_document(inputs[f"contours/truth/{modality}"])
    table = accuracy_table(match_contours(fitted, truth))
    return {label: {k: round(float(v), 4) if isinstance(v, float) else v for k, v in row.items()} for label, row in table.items()}


def _surfaces(inputs, modality, samples) -> dict:
    from workbench.contours import load_document
    from workbench.surfaces.mesh import read_mesh
    from workbench.surfaces.reconstruct import read_surfaces, reconstruct

    files = read_surfaces(inputs[f"surfaces/{modality}"])
    truth = load_document(inputs[f"contours/truth/{modality}"])
    out = {}
    for label, surface in reconstruct(truth).items():
        if label in files:
            out[label] = mesh_distances(read_mesh(files[label]), surface.mesh, samples=samples)
    return out


def _matching(inputs, kind, moving) -> dict:
    from workbench.io import read_json
    from workbench.surfaces.mesh import read_mesh

    document = read_json(inputs[kind])
    estimated = np.asarray(document["matrix"], dtype=float)
    truth = np.asarray(read_json(inputs["phantom"])[f"{moving}_to_ct"], dtype=float)
    from workbench.surfaces.reconstruct import read_surfaces

    files = read_surfaces(inputs[f"surfaces/{moving}"])
    targets = np.concatenate([read_mesh(files[label]).vertices for label in sorted(files)])
    homogeneous = np.column_stack([targets, np.ones(len(targets))])
    error = np.linalg.norm(homogeneous @ (estimated - truth)[:3].T, axis=1)
    loo = (document.get("loo_tre_mm") or {}).get("rms")
    return {"tre_at_surface_vertices": _stats(error), "fre": document.get("fre_mm"), "loo_tre_rms": loo, "model": document.get("model"),
            "outliers": document.get("outliers")}


def _assembly(inputs, kind, moving, fixed, samples) -> dict:
    from workbench.io import read_json
    from workbench.surfaces.mesh import read_mesh

    matrix = np.asarray(read_json(inputs[kind])["matrix"], dtype=float)
    out = {}
    fixed_folder, moving_folder = inputs[f"surfaces/{fixed}"], inputs[f"surfaces/{moving}"]
    fixed_report, moving_report = (read_json(folder / "report.json")["labels"] for folder in (fixed_folder, moving_folder))
    for label in sorted(set(fixed_report) & set(moving_report)):
        mesh = read_mesh(moving_folder / f"{label}.ply")
        mesh.apply_transform(matrix)
        z_range = _common_z(fixed_report[label]["contour_bounds_mm"], moving_report[label]["contour_bounds_mm"], matrix)
        out[label] = mesh_distances(mesh, read_mesh(fixed_folder / f"{label}.ply"), samples=samples, z_range=z_range)
    return out


def _common_z(fixed_bounds, moving_bounds, matrix):
    """z interval (mm, fixed space) covered by the contours of both modalities: the caps
    beyond the last contour are guesses and differ between stacks of different extent."""
    corners = np.array(np.meshgrid(*zip(*moving_bounds), indexing="ij")).reshape(3, -1).T
    moved = apply_matrix(matrix, corners)
    return max(fixed_bounds[0][2], moved[:, 2].min()), min(fixed_bounds[1][2], moved[:, 2].max())


#: the bones of the phantom's analytic anatomy
PHANTOM_BONES = ("radius", "ulna")


def _annotation(inputs) -> dict:
    """The annotated model (``O0`` = the phantom's CT = world mm) against the analytic anatomy the
    phantom was drawn from: signed distance (mm, + outside) of each attachment centroid on a
    phantom bone to its true surface, and for each hinge moving a phantom bone the angle (deg)
    between its axis and the bone's true centre line and the distance (mm) of the centre line's
    midpoint from the axis."""
    from workbench.io import read_json
    from workbench.model.entities import load_model
    from workbench.model.kinematics import forward_kinematics
    from workbench.synthetic.phantom import anatomy_from_manifest

    anatomy = anatomy_from_manifest(read_json(inputs["phantom"]))
    model = load_model(Path(inputs["annotated_model"]) / "model.json")
    posture = forward_kinematics(model)
    distances = {}
    for attachment in model.attachments:
        if attachment.bone in PHANTOM_BONES:
            point = (posture.bones[attachment.bone] @ np.append(attachment.centroid, 1.0))[:3]
            distances[attachment.name] = round(-float(anatomy.bone_field(attachment.bone, point)[0]), 4)
    hinges = {joint.name: _hinge_against_axis(posture.reference[joint.name], *anatomy.bone_axis(joint.moving_bone))
              for joint in model.joints if joint.type == "hinge" and joint.moving_bone in PHANTOM_BONES}
    out = {"attachment_to_true_surface_mm": distances, "hinge_to_true_axis": hinges}
    if distances:
        out["attachment_to_true_surface_abs_mm"] = _stats(np.abs(list(distances.values())))
    return out


def _hinge_against_axis(frame, start, end) -> dict:
    """Angle (deg) between a hinge's axis (z of its 4 x 4 frame, ``O0``) and the line
    ``start``-``end`` (mm), and the distance (mm) of the line's midpoint from the axis."""
    axis = np.asarray(frame, float)[:3, 2]
    direction = (end - start) / np.linalg.norm(end - start)
    angle = np.degrees(np.arccos(min(1.0, abs(float(axis @ direction)))))
    offset = np.linalg.norm(np.cross(0.5 * (start + end) - np.asarray(frame, float)[:3, 3], axis))
    return {"angle_deg": round(float(angle), 4), "midpoint_offset_mm": round(float(offset), 4)}
