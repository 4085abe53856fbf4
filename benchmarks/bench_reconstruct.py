"""Contour-to-surface reconstruction against marching cubes on the stacked rasterised masks.

Scenes (workbench.synthetic.shapes.benchmark_scenes): a sphere, a torus with its axis across the slices
(holes), a torus with its axis along the slices (1 -> 2 -> 1 branching), a Y-shaped branch and
two labels in one file; uneven slice spacing 1-2.5 mm, 0.5 mm pixels.  For each scene and
method: surface distance to the analytic surface between the first and last contour planes
(95th percentile, both ways), contour fidelity, watertightness, Euler characteristic, triangle
radius ratio (5th percentile) and time.  The baseline is what a user would otherwise do: fill
each slice's contours (even-odd), stack the masks at their real z positions and run
scikit-image's marching cubes at 0.5.  Then a 40-slice, 3-label stack for speed.

    python benchmarks/bench_reconstruct.py [--edge-length MM]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from workbench.synthetic.shapes import rasterised_marching_cubes


def measure(mesh, shape, z_range, contour_points):
    from workbench.surfaces.mesh import point_distance, radius_ratio
    from workbench.synthetic.shapes import surface_distances

    distances = surface_distances(mesh, shape, z_range=z_range, count=30000)
    return {
        "p95_mesh": float(np.percentile(distances["mesh_to_shape"], 95)),
        "p95_shape": float(np.percentile(distances["shape_to_mesh"], 95)),
        "fidelity": float(point_distance(mesh, contour_points).mean()),
        "watertight": bool(mesh.is_watertight and mesh.is_winding_consistent),
        "euler": int(mesh.euler_number),
        "rr_p5": float(np.percentile(radius_ratio(mesh), 5)),
    }


def timed(function, *args, **kwargs):
    start = time.perf_counter()
    result = function(*args, **kwargs)
    return result, time.perf_counter() - start


def scene_rows(edge_length):
    from workbench.surfaces.mesh import remesh
    from workbench.surfaces.reconstruct import reconstruct
    from workbench.synthetic.shapes import benchmark_scenes, contour_stack

    rows = []
    for scene, (shapes, positions) in benchmark_scenes().items():
        document = contour_stack(shapes, positions)
        surfaces, seconds = timed(reconstruct, document)
        for label, shape in shapes.items():
            surface = surfaces[label]
            z_range = (positions[min(surface.slices)], positions[max(surface.slices)])
            baseline, baseline_seconds = timed(rasterised_marching_cubes, document, label)
            remeshed, remesh_seconds = timed(remesh, surface.mesh, edge_length=edge_length)
            for method, mesh, spent in (
                ("workbench", surface.mesh, seconds / len(shapes)),
                (f"workbench + remesh {edge_length:g} mm", remeshed, seconds / len(shapes) + remesh_seconds),
                ("marching cubes on masks", baseline, baseline_seconds),
            ):
                rows.append({"scene": scene, "label": label, "method": method, "seconds": spent} | measure(mesh, shape, z_range, surface.contour_points))
    return rows


def speed_stack():
    """A 40-slice, 3-label stack: limb-like capsules of different radii along z."""
    from workbench.synthetic.shapes import Capsules, Sphere, contour_stack

    positions = np.arange(40) * 2.0
    shapes = {
        "outer": Capsules((((0, 0, -5), (0, 0, 85)),), 20.0),
        "bone": Capsules((((-6, 0, -10), (-4, 2, 90)),), 5.0),
        "muscle": Sphere((8.0, 4.0, 40.0), 9.0),
    }
    return contour_stack(shapes, positions)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--edge-length", type=float, default=1.0)
    args = parser.parse_args()
    from workbench.surfaces.reconstruct import reconstruct

    reconstruct(speed_stack(), labels=["muscle"])  # warm-up: imports, first-touch pages
    rows = scene_rows(args.edge_length)
    header = f"{'scene':<13} {'label':<7} {'method':<28} {'p95 mesh->true':>14} {'p95 true->mesh':>14} {'fidelity':>9} {'closed':>6} {'euler':>5} {'rr p5':>6} {'s':>6}"
    print(header)
    print("-" * len(header))
    for r in rows:
        print(
            f"{r['scene']:<13} {r['label']:<7} {r['method']:<28} {r['p95_mesh']:>14.3f} {r['p95_shape']:>14.3f} "
            f"{r['fidelity']:>9.3f} {str(r['watertight']):>6} {r['euler']:>5} {r['rr_p5']:>6.2f} {r['seconds']:>6.2f}"
        )
    ours = [r for r in rows if r["method"] == "workbench"]
    base = [r for r in rows if r["method"].startswith("marching")]
    worst = max(max(r["p95_mesh"], r["p95_shape"]) for r in ours)
    gain = min(max(b["p95_mesh"], b["p95_shape"]) / max(o["p95_mesh"], o["p95_shape"]) for o, b in zip(ours, base))
    print(f"\nworst p95 (workbench): {worst:.3f} mm; smallest accuracy ratio baseline/workbench: {gain:.1f}x")

    document = speed_stack()
    _, seconds = timed(reconstruct, document)
    from skimage.measure import marching_cubes  # noqa: F401  (imported before timing the baseline)

    baseline_seconds = sum(timed(rasterised_marching_cubes, document, label)[1] for label in document.labels())
    print(
        f"40 slices x 3 labels ({len(document.contours)} contours): workbench {seconds:.2f} s, "
        f"marching cubes on masks {baseline_seconds:.2f} s (ratio {seconds / baseline_seconds:.2f})"
    )


if __name__ == "__main__":
    main()
