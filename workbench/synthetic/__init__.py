"""Synthetic data with ground truth: the two-modality forearm phantom and analytic shapes.

* :mod:`.phantom` -- CT + colour cryosection phantom, labels, true contours, rough polygons, landmarks
* :mod:`.shapes` -- analytic shapes (sphere, torus, capsules, ellipsoid) as contour stacks, with exact
  surface distances (``(x, y, z)`` mm)

Imports the core, :mod:`workbench.segmentation` and :mod:`workbench.surfaces` only.
"""

from workbench.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "phantom": ["Phantom", "PhantomSpec", "make_phantom", "write_phantom", "load_manifest", "anatomy_from_manifest"],
    "shapes": ["Sphere", "Torus", "Capsules", "Ellipsoid", "contour_stack", "surface_distances", "benchmark_scenes"],
})
