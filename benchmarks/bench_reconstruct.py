"""Contour-to-surface reconstruction against the two usual routes, side by side in one run.

Routes, each from the same contour document to a raw triangle mesh in mm:

* ``workbench`` -- :func:`workbench.surfaces.reconstruct.reconstruct` (exact in-plane signed
  distance in a narrow band, PCHIP across z, marching cubes per slab; no remeshing);
* ``ITK + MC`` -- what a 3D Slicer user does: each slice's contours filled (even-odd) on the pixel
  grid, put on a fine z grid (step ``--itk-z-step``, default the pixel size: isotropic voxels;
  each contour slice on its nearest level), the empty levels filled by ITK's morphological
  contour interpolation ("Fill between slices", pip ``itk-morphologicalcontourinterpolation``,
  the ``bench`` extra), then scikit-image's marching cubes at 0.5; skipped with a note when the
  package is missing;
* ``masks + MC`` -- the masks stacked at their real positions, marching cubes at 0.5
  (:func:`workbench.synthetic.shapes.rasterised_marching_cubes`).

Accuracy (analytic shapes only): surface distance to the exact surface between the first and
last contour planes, 95th percentile of both directions (mesh -> shape, shape -> mesh), mm.

1. The analytic scenes of the reconstruction tests (:func:`workbench.synthetic.shapes.benchmark_scenes`:
   sphere, torus across and along the slices, Y-branch, two labels; 0.5 mm pixels, 1-2.5 mm
   uneven slices): accuracy, topology (Euler characteristic) and time of every route, plus the
   workbench surface remeshed to ``--edge-length``.
2. Three stack sizes, time of every route and the ratios: ``small`` (an ellipsoid on 160 x 160
   pixels x 12 slices), ``phantom`` (the forearm phantom's 5 truth labels on 256 x 256 x 24,
   0.375 mm pixels, 1.67 mm slices; no analytic truth, so time only) and ``ct`` (a real-CT-sized
   skin: a tilted 118 mm capsule on 512 x 512 pixels x 80 slices, 0.5 mm x 2.5 mm).  The
   ``grid`` column is the contours' extent in pixels.

Times are wall-clock seconds of one call after a warm-up (imports, first-touch pages); ITK's
first-use import time is printed on its own.  Target (issue 19): on every size the workbench no
slower than ITK + MC, p95 <= 0.10 mm on the analytic shapes.

    python benchmarks/bench_reconstruct.py [--sizes small phantom ct] [--edge-length MM] [--itk-z-step MM] [--workers N]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from workbench.synthetic.shapes import masks_to_mesh, rasterised_marching_cubes, slice_masks


# ----------------------------------------------------------------------------------------------
# the routes
# ----------------------------------------------------------------------------------------------
def itk_available() -> bool:
    try:
        import itk
    except ImportError:
        return False
    return hasattr(itk, "MorphologicalContourInterpolator")  # itk loads its modules lazily: this loads the filter


def itk_interpolated_marching_cubes(document, label, *, z_step: float | None = None):
    """ITK morphological contour interpolation on a fine z grid, then marching cubes at 0.5:
    a trimesh in physical ``(x, y, z)`` mm."""
    import itk

    masks, offsets, geometry = slice_masks(document, label)
    z_step = float(z_step or geometry.spacing[1])
    order = np.argsort(offsets)
    masks, offsets = masks[order], offsets[order]
    count = int(round((offsets[-1] - offsets[0]) / z_step)) + 1
    levels = np.round((offsets - offsets[0]) / z_step).astype(int) + 1  # one empty level beyond each end
    volume = np.zeros((count + 2,) + masks.shape[1:], dtype=np.uint8)
    volume[levels] = masks
    filled = itk.morphological_contour_interpolator(itk.image_from_array(volume), axis=2, label=1)  # ITK axis 2 = array axis 0
    positions = offsets[0] + z_step * (np.arange(count + 2) - 1)
    return masks_to_mesh(itk.array_from_image(filled), positions, geometry)


def workbench_meshes(document, *, workers=None) -> dict:
    from workbench.surfaces.reconstruct import reconstruct

    return {label: surface.mesh for label, surface in reconstruct(document, workers=workers).items()}


def route_functions(document, *, itk_z_step, workers, with_itk):
    """route -> function returning label -> mesh"""
    out = {"workbench": lambda: workbench_meshes(document, workers=workers)}
    if with_itk:
        out["ITK + MC"] = lambda: {label: itk_interpolated_marching_cubes(document, label, z_step=itk_z_step) for label in document.labels()}
    out["masks + MC"] = lambda: {label: rasterised_marching_cubes(document, label) for label in document.labels()}
    return out


def routes(document, **options):
    """route -> (label -> mesh, seconds)"""
    return {route: timed(function) for route, function in route_functions(document, **options).items()}


def timed(function, *args, **kwargs):
    start = time.perf_counter()
    result = function(*args, **kwargs)
    return result, time.perf_counter() - start


# ----------------------------------------------------------------------------------------------
# stacks
# ----------------------------------------------------------------------------------------------
def small_stack():
    """An ellipsoid on 160 x 160 pixels (0.5 mm) x 12 slices (2.4 mm)."""
    from workbench.synthetic.shapes import Ellipsoid, contour_stack

    shapes = {"body": Ellipsoid((0.0, 0.0, 0.0), (37.0, 30.0, 15.0))}
    return contour_stack(shapes, np.linspace(-13.2, 13.2, 12)), shapes


def phantom_stack():
    """The forearm phantom's truth contours (5 labels) on 256 x 256 pixels (0.375 mm) x 24 slices."""
    from workbench.contours import ContourDocument
    from workbench.synthetic.phantom import Anatomy, PhantomSpec, _truth_document

    spec = PhantomSpec(ct_shape=(24, 256, 256), ct_spacing=(40.0 / 24, 0.375, 0.375))
    origin = (-0.5 * 256 * 0.375, -0.5 * 256 * 0.375, 0.0)
    return ContourDocument.model_validate(_truth_document(Anatomy(0, spec), spec.ct_shape, spec.ct_spacing, origin, None)), None


def ct_stack():
    """A real-CT-sized skin: a 118 mm capsule on 512 x 512 pixels (0.5 mm) x 80 slices (2.5 mm), its
    axis tilted so that every slice's contour differs (identical slices would share one field)."""
    from workbench.synthetic.shapes import Capsules, contour_stack

    shapes = {"skin": Capsules((((0, 0, -20), (12, 8, 220)),), 118.0)}
    return contour_stack(shapes, np.arange(80) * 2.5), shapes


STACKS = {"small": small_stack, "phantom": phantom_stack, "ct": ct_stack}


# ----------------------------------------------------------------------------------------------
# measures
# ----------------------------------------------------------------------------------------------
def truth_samples(shape, z_range, *, count=20000):
    """Points spread uniformly by area on the exact surface of ``shape`` between the planes
    ``z_range`` (the sampling mesh's step scales with the shape, so a 250 mm skin costs what a
    25 mm sphere does; every sample is projected onto the exact surface)."""
    from workbench.synthetic.shapes import surface_samples

    low, high = shape.bounds()
    samples = surface_samples(shape, count, step=max(0.25, float(np.max(high - low)) / 160))
    return samples[(samples[:, 2] >= z_range[0]) & (samples[:, 2] <= z_range[1])]


def p95(mesh, shape, z_range, on_shape, *, count=20000) -> float:
    """The larger of the two directions' 95th-percentile surface distance (mm) between ``mesh``
    and the exact surface (``on_shape``: :func:`truth_samples`), between the planes ``z_range``."""
    import trimesh

    from workbench.surfaces.mesh import point_distance

    on_mesh, _ = trimesh.sample.sample_surface(mesh, count, seed=0)
    on_mesh = on_mesh[(on_mesh[:, 2] >= z_range[0]) & (on_mesh[:, 2] <= z_range[1])]
    return float(max(np.percentile(np.abs(shape.distance(on_mesh)), 95), np.percentile(point_distance(mesh, on_shape), 95)))


def z_range(document, label):
    from workbench.surfaces.reconstruct import stack_geometry

    geometry, _ = stack_geometry(document)
    slices = sorted({c.slice for c in document.contours if c.label == label})
    return tuple(geometry.positions[[slices[0], slices[-1]]])


def scene_table(args, with_itk):
    from workbench.surfaces.mesh import remesh
    from workbench.synthetic.shapes import benchmark_scenes, contour_stack

    header = f"{'scene':<13} {'label':<7} {'route':<22} {'p95 mm':>7} {'euler':>5} {'closed':>6} {'s':>6}"
    print(header)
    print("-" * len(header))
    worst, ratios = 0.0, {}
    for scene, (shapes, positions) in benchmark_scenes().items():
        document = contour_stack(shapes, positions)
        results = routes(document, itk_z_step=args.itk_z_step, workers=args.workers, with_itk=with_itk)
        for label, shape in shapes.items():
            span = z_range(document, label)
            ours = results["workbench"][0][label]
            remeshed, remesh_seconds = timed(remesh, ours, edge_length=args.edge_length)
            rows = [(route, meshes[label], seconds / len(shapes)) for route, (meshes, seconds) in results.items()]
            rows.insert(1, (f"workbench + remesh {args.edge_length:g}", remeshed, results["workbench"][1] / len(shapes) + remesh_seconds))
            accuracy = {}
            on_shape = truth_samples(shape, span)
            for route, mesh, seconds in rows:
                accuracy[route] = p95(mesh, shape, span, on_shape)
                closed = mesh.is_watertight and mesh.is_winding_consistent
                print(f"{scene:<13} {label:<7} {route:<22} {accuracy[route]:>7.3f} {mesh.euler_number:>5} {str(closed):>6} {seconds:>6.2f}")
            worst = max(worst, accuracy["workbench"])
            for route in accuracy:
                if route != "workbench" and not route.startswith("workbench"):
                    ratios.setdefault(route, []).append(accuracy[route] / accuracy["workbench"])
    print(f"\nworst p95 (workbench): {worst:.3f} mm (target <= 0.10)")
    for route, values in ratios.items():
        print(f"p95 {route} / workbench: {min(values):.1f}x - {max(values):.1f}x")


def size_table(args, with_itk):
    header = f"{'stack':<8} {'grid':<16} {'labels':>6} {'route':<11} {'s':>7} {'x workbench':>11} {'p95 mm':>7} {'faces':>9}"
    print(header)
    print("-" * len(header))
    for name in args.sizes:
        document, shapes = STACKS[name]()
        rows, cols = (int(np.ceil(np.concatenate([c.array() for c in document.contours]).max(axis=0)[k])) + 1 for k in range(2))
        grid = f"{rows} x {cols} x {len({c.slice for c in document.contours})}"
        samples = {label: truth_samples(shape, z_range(document, label)) for label, shape in (shapes or {}).items()}
        ours = None
        for route, function in route_functions(document, itk_z_step=args.itk_z_step, workers=args.workers, with_itk=with_itk).items():
            meshes, seconds = timed(function)  # the workbench first
            ours = ours or seconds
            accuracy = "-"
            if shapes is not None:
                accuracy = f"{max(p95(meshes[label], shape, z_range(document, label), samples[label]) for label, shape in shapes.items()):.3f}"
            faces = sum(len(mesh.faces) for mesh in meshes.values())
            print(f"{name:<8} {grid:<16} {len(meshes):>6} {route:<11} {seconds:>7.2f} {seconds / ours:>11.2f} {accuracy:>7} {faces:>9}", flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="*", default=list(STACKS), choices=list(STACKS))
    parser.add_argument("--edge-length", type=float, default=1.0)
    parser.add_argument("--itk-z-step", type=float, default=None, help="ITK route's z grid step in mm (default: the pixel size)")
    parser.add_argument("--workers", type=int, default=None, help="workbench threads (default 1)")
    parser.add_argument("--no-scenes", action="store_true", help="skip the analytic scenes' table")
    args = parser.parse_args()

    with_itk, seconds = timed(itk_available)
    if with_itk:
        print(f"ITK morphological contour interpolation: import {seconds:.2f} s, not counted below")
    else:
        print("note: itk-morphologicalcontourinterpolation is not installed (pip install '.[bench]'); the ITK route is skipped")
    document, _ = small_stack()
    _, seconds = timed(routes, document, itk_z_step=args.itk_z_step, workers=args.workers, with_itk=with_itk)  # warm-up: imports, first use
    print(f"warm-up (the small stack by every route, with imports and ITK's first-use set-up): {seconds:.2f} s", flush=True)
    if not args.no_scenes:
        scene_table(args, with_itk)
        print()
    size_table(args, with_itk)


if __name__ == "__main__":
    main()
