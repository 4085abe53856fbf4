"""Analytic shapes with exact distance functions, and the contour stacks an anatomist would draw
on them: the ground truth for surface reconstruction and skin-thickness tests and benchmarks.

Every shape is an implicit surface ``distance(points) = 0`` with points ``(x, y, z)`` in mm,
negative inside.  :func:`contour_stack` slices a set of labelled shapes along z at arbitrary
(uneven) positions and returns a ``workbench.contours/1`` document whose points are
``(row, col)`` pixel coordinates; :func:`surface_samples` draws points uniformly (by area) on
the exact surface, to measure a mesh against it.

Why by hand: these few closed forms (sphere, torus, capsules, the point-ellipsoid distance by
bisection on the Lagrange multiplier, Eberly 2013) are shorter than any dependency.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.contours import FORMAT, ContourDocument

_AXES = {"x": 0, "y": 1, "z": 2}


class Shape:
    """An implicit solid: ``distance`` is the signed Euclidean distance (mm) to its surface."""

    def distance(self, points: np.ndarray) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - interface
        raise NotImplementedError


@dataclass(frozen=True)
class Sphere(Shape):
    center: tuple[float, float, float]
    radius: float

    def distance(self, points):
        return np.linalg.norm(np.asarray(points) - self.center, axis=-1) - self.radius

    def bounds(self):
        c = np.asarray(self.center, dtype=float)
        return c - self.radius, c + self.radius


@dataclass(frozen=True)
class Torus(Shape):
    """Ring of tube radius ``minor`` around a circle of radius ``major`` about ``axis``."""

    center: tuple[float, float, float]
    major: float
    minor: float
    axis: str = "z"

    def distance(self, points):
        p = np.asarray(points, dtype=float) - self.center
        along = p[..., _AXES[self.axis]]
        radial = np.sqrt(np.maximum((p**2).sum(-1) - along**2, 0.0))
        return np.hypot(radial - self.major, along) - self.minor

    def bounds(self):
        extent = np.full(3, self.major + self.minor)
        extent[_AXES[self.axis]] = self.minor
        c = np.asarray(self.center, dtype=float)
        return c - extent, c + extent


@dataclass(frozen=True)
class Capsules(Shape):
    """Union of round-ended cylinders of one ``radius`` around the segments ``(a, b)``; a
    Y-shaped branch is three segments meeting at one point."""

    segments: tuple
    radius: float

    def _each(self, points):
        p = np.asarray(points, dtype=float)
        out = []
        for a, b in self.segments:
            a, b = np.asarray(a, float), np.asarray(b, float)
            ab = b - a
            t = np.clip(((p - a) @ ab) / (ab @ ab), 0.0, 1.0)
            out.append(np.linalg.norm(p - (a + t[..., None] * ab), axis=-1) - self.radius)
        return np.stack(out)

    def distance(self, points):
        # exact outside; inside, the deepest capsule's depth (a lower bound near creases)
        return self._each(points).min(axis=0)

    def bounds(self):
        ends = np.asarray([end for segment in self.segments for end in segment], dtype=float)
        return ends.min(axis=0) - self.radius, ends.max(axis=0) + self.radius


@dataclass(frozen=True)
class Ellipsoid(Shape):
    """Axis-aligned ellipsoid; ``distance`` solves the closest-point problem exactly."""

    center: tuple[float, float, float]
    semi_axes: tuple[float, float, float]

    def distance(self, points):
        p = np.abs(np.asarray(points, dtype=float) - self.center)
        closest = _closest_on_ellipsoid(p, np.asarray(self.semi_axes, dtype=float))
        inside = ((p / self.semi_axes) ** 2).sum(-1) < 1
        d = np.linalg.norm(p - closest, axis=-1)
        return np.where(inside, -d, d)

    def bounds(self):
        c = np.asarray(self.center, dtype=float)
        return c - self.semi_axes, c + self.semi_axes


def _closest_on_ellipsoid(p: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Closest surface point for points in the first octant: x_i = a_i^2 p_i / (t + a_i^2)
    where t solves sum (a_i p_i / (t + a_i^2))^2 = 1; the left side decreases in
    t > -min(a_i^2), so bisection on that bracket converges."""
    a2 = axes**2
    low = np.full(p.shape[:-1], -a2.min()) + 1e-12
    high = np.full(p.shape[:-1], np.linalg.norm(p * axes, axis=-1).max() + 1.0)
    for _ in range(200):
        t = 0.5 * (low + high)
        value = (((axes * p) / (t[..., None] + a2)) ** 2).sum(-1) - 1
        low = np.where(value > 0, t, low)
        high = np.where(value > 0, high, t)
    t = 0.5 * (low + high)
    return a2 * p / (t[..., None] + a2)


# ----------------------------------------------------------------------------------------------
# contour stacks and surface samples
# ----------------------------------------------------------------------------------------------
def uneven_positions(first: float, last: float, *, low=1.0, high=2.5, seed=0) -> np.ndarray:
    """Slice positions (mm) from ``first`` towards ``last`` with random steps in [low, high]."""
    rng = np.random.default_rng(seed)
    positions = [first]
    while positions[-1] < last:
        positions.append(positions[-1] + rng.uniform(low, high))
    return np.asarray(positions[:-1] if positions[-1] > last else positions)


def contour_stack(shapes: dict[str, Shape], positions, *, pixel=0.5, margin=3.0) -> ContourDocument:
    """Axial contour document of ``shapes`` cut at z = ``positions`` (mm).

    The pixel grid covers all shapes with ``margin`` mm around them; ``origin`` and
    ``slice_positions`` are set so that a pixel ``(slice, row, col)`` is at
    ``x = origin_x + col * pixel``, ``y = origin_y + row * pixel``, ``z = positions[slice]``.
    Contours come from marching squares on the exact distance sampled at every pixel.
    """
    from skimage.measure import find_contours

    lows, highs = zip(*(shape.bounds() for shape in shapes.values()))
    low = np.min(lows, axis=0) - margin
    high = np.max(highs, axis=0) + margin
    cols = np.arange(int(np.ceil((high[0] - low[0]) / pixel)) + 1)
    rows = np.arange(int(np.ceil((high[1] - low[1]) / pixel)) + 1)
    x = low[0] + cols * pixel
    y = low[1] + rows * pixel
    contours = []
    for label, shape in shapes.items():
        for index, z in enumerate(positions):
            grid = np.stack(np.meshgrid(x, y, indexing="xy"), axis=-1)
            points = np.concatenate([grid, np.full(grid.shape[:2] + (1,), z)], axis=-1)
            field = shape.distance(points)
            for curve in find_contours(field, 0.0):
                if len(curve) > 3:
                    contours.append({"label": label, "slice": index, "points": np.round(curve[:-1], 6).tolist()})
    data = {
        "format": FORMAT,
        "axis": "axial",
        "spacing": [float(np.median(np.diff(positions))) if len(positions) > 1 else 1.0, pixel, pixel],
        "origin": [float(low[0]), float(low[1]), 0.0],
        "slice_positions": [float(p) for p in positions],
        "contours": contours,
    }
    return ContourDocument.model_validate(data)


def surface_samples(shape: Shape, count: int, *, seed=0, step=0.25) -> np.ndarray:
    """``count`` points spread uniformly by area on the exact surface of ``shape`` (mm).

    A fine marching-cubes mesh of the distance field gives the area measure; each sample is
    then projected onto the exact surface by Newton steps along the distance gradient.
    """
    import trimesh
    from skimage.measure import marching_cubes

    low, high = shape.bounds()
    low, high = low - 2 * step, high + 2 * step
    axes = [np.arange(lo, hi + step, step) for lo, hi in zip(low, high)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
    vertices, faces, _, _ = marching_cubes(shape.distance(grid), 0.0, spacing=(step,) * 3)
    mesh = trimesh.Trimesh(vertices + low, faces, process=False)
    points, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    return project_to_surface(shape, points)


def project_to_surface(shape: Shape, points: np.ndarray, *, steps: int = 6) -> np.ndarray:
    """Newton-project points onto ``shape.distance == 0`` (central-difference gradient)."""
    points = np.asarray(points, dtype=float).copy()
    eps = 1e-4
    for _ in range(steps):
        d = shape.distance(points)
        gradient = np.stack(
            [(shape.distance(points + eps * e) - shape.distance(points - eps * e)) / (2 * eps) for e in np.eye(3)], axis=-1
        )
        points -= (d / np.maximum((gradient**2).sum(-1), 1e-12))[:, None] * gradient
    return points


def surface_distances(mesh, shape: Shape, *, z_range=None, count: int = 20000, seed: int = 0) -> dict:
    """Two-way distance (mm) between a mesh and the exact surface of ``shape``, optionally only
    where ``z_range[0] <= z <= z_range[1]`` (e.g. between the first and last contour planes).

    Returns ``{"mesh_to_shape": d1, "shape_to_mesh": d2}`` arrays of distances at points spread
    uniformly by area on each surface.
    """
    import trimesh

    from workbench.surfaces.mesh import point_distance

    on_mesh, _ = trimesh.sample.sample_surface(mesh, count, seed=seed)
    on_shape = surface_samples(shape, count, seed=seed)
    if z_range is not None:
        on_mesh = on_mesh[(on_mesh[:, 2] >= z_range[0]) & (on_mesh[:, 2] <= z_range[1])]
        on_shape = on_shape[(on_shape[:, 2] >= z_range[0]) & (on_shape[:, 2] <= z_range[1])]
    return {"mesh_to_shape": np.abs(shape.distance(on_mesh)), "shape_to_mesh": point_distance(mesh, on_shape)}


def benchmark_scenes(seed: int = 0) -> dict[str, tuple[dict[str, Shape], np.ndarray]]:
    """The analytic test scenes of the reconstruction issue: labelled shapes and uneven slice
    positions (1-2.5 mm steps; pixels are 0.5 mm in :func:`contour_stack`)."""
    y_branch = Capsules((((0, 0, -16), (0, 0, 0)), ((0, 0, 0), (9, 0, 14)), ((0, 0, 0), (-9, 0, 14))), 3.5)
    scenes = {
        "sphere": ({"ball": Sphere((0.0, 0.0, 0.0), 12.0)}, (-11.0, 11.0)),
        "torus_across": ({"ring": Torus((0.0, 0.0, 0.0), 10.0, 4.0, "z")}, (-3.6, 3.6)),
        "torus_along": ({"ring": Torus((0.0, 0.0, 0.0), 10.0, 4.0, "x")}, (-13.5, 13.5)),
        "y_branch": ({"vessel": y_branch}, (-18.5, 16.5)),
        "two_labels": (
            {"left": Sphere((-9.0, 0.0, 0.0), 6.0), "right": Ellipsoid((8.0, 1.0, 1.0), (5.0, 7.0, 9.0))},
            (-7.5, 9.5),
        ),
    }
    return {
        name: (labelled, uneven_positions(low, high, seed=seed + i))
        for i, (name, (labelled, (low, high))) in enumerate(scenes.items())
    }


def slice_masks(document, label):
    """Each contour slice of ``label`` filled (even-odd) on the pixel grid: ``(masks, offsets,
    geometry)`` with ``masks`` a ``(slices, rows, cols)`` bool stack in slice order, ``offsets``
    their positions along the stack axis (mm from the origin) and the document's
    :class:`~workbench.surfaces.reconstruct.StackGeometry`."""
    from skimage.draw import polygon2mask

    from workbench.surfaces.reconstruct import stack_geometry

    geometry, _ = stack_geometry(document)
    contours = [c for c in document.contours if c.label == label]
    slices = sorted({c.slice for c in contours})
    points = np.concatenate([c.array() for c in contours])
    shape = tuple(int(v) for v in np.ceil(points.max(axis=0)) + 3)
    masks = np.zeros((len(slices),) + shape, dtype=bool)
    for c in contours:
        k = slices.index(c.slice)
        masks[k] ^= polygon2mask(shape, c.array())
    return masks, geometry.slice_offset(slices), geometry


def masks_to_mesh(volume, positions, geometry):
    """Marching cubes at 0.5 on a ``(levels, rows, cols)`` stack of 0/1 masks whose levels lie at
    ``positions`` (mm along the stack axis): a trimesh in physical ``(x, y, z)`` mm, outwards."""
    import trimesh
    from skimage.measure import marching_cubes

    vertices, faces, _, _ = marching_cubes(np.asarray(volume, dtype=np.float32), 0.5)
    stack_mm = np.column_stack(
        [np.interp(vertices[:, 0], np.arange(len(positions)), positions), vertices[:, 1] * geometry.spacing[1], vertices[:, 2] * geometry.spacing[2]]
    )
    mesh = trimesh.Trimesh(geometry.to_physical(stack_mm), faces, process=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def rasterised_marching_cubes(document, label):
    """The naive reference a user would otherwise run: fill each slice's contours of ``label``
    (even-odd) on the pixel grid, stack the masks at their real positions (one empty slice
    beyond each end) and run scikit-image's marching cubes at 0.5.  Returns a trimesh in
    physical ``(x, y, z)`` mm."""
    masks, offsets, geometry = slice_masks(document, label)
    padded = np.concatenate([[2 * offsets[0] - offsets[1]], offsets, [2 * offsets[-1] - offsets[-2]]])
    empty = np.zeros((1,) + masks.shape[1:], dtype=bool)
    return masks_to_mesh(np.concatenate([empty, masks, empty]), padded, geometry)
