"""Contour stacks to closed surfaces: one watertight triangle mesh per label, in millimetres.

Method (shape-based interpolation of signed distance, after Raya & Udupa 1990 and Herman et
al. 1992, with an exact in-plane distance and a shape-aware through-plane interpolant):

1. On every slice that has contours of the label, a 2-D signed distance field is computed on a
   regular grid: the *exact* Euclidean distance to the drawn polylines within a narrow band
   (:data:`EXACT_BAND` grid steps), the distance transform of the contour beyond it, negative
   inside.  The sign follows the even-odd rule over all contours of the label on that slice
   (exact, by scan lines), so several components and holes need no special case.
2. The fields of consecutive contour slices are interpolated along the stack axis at their real
   positions (uneven spacing is native) by a cubic Hermite interpolant, not of the distance
   ``d`` itself but of ``d (2 r + d)`` with ``r`` the radius of a disc of the slice's area
   (:func:`_radial_field`): for round sections that is ``rho^2 - r^2``, which near a pole (and
   near an elliptic one, up to a factor constant across slices) is a low-order polynomial in
   ``z`` where ``d`` goes like a square root -- the distance interpolated directly (PCHIP)
   lagged the surface by up to 0.25 mm at the poles of a 6 mm sphere cut every 2 mm.  The
   slopes are the three-point parabola's, limited to stay monotone where the data are, free at
   a data extremum (:func:`_hermite_slopes`), so the bulge of a torus between two slices is
   followed.  The transform keeps every node's sign, so each plane's contour is unchanged, and
   branching and merging (1 -> 2, N : M), holes that open or close, and slices without contours
   inside a structure's range (interpolated across) come out of the interpolation without any
   correspondence search.
3. Marching cubes (scikit-image) extracts the zero level set on levels that include every
   contour plane, so the mesh's section at an input plane is the marching-squares contour of
   the exact distance -- the drawn contour to within a few micrometres.  Steps 2 and 3 run slab
   by slab (between two contour planes), in threads, on the columns near the surface only; the
   others provably stay on one side and are clamped (see the notes above :func:`_slab_levels`).
   A :class:`SurfaceCache` keeps fields and slab meshes for the rebuild after an edit.
4. Beyond the first and last contour the surface is closed by a cap (see :data:`CAPS`).

Why by hand: no maintained Python library joins planar contours into a surface.  VTK's ruled
surface filter leaves holes and cannot branch; SlicerRT's planar-contour converter lives only
inside 3D Slicer.  The heavy lifting is still done by libraries: scipy (k-d tree, cubic Hermite,
distance transform, connected components), scikit-image (masked marching cubes), trimesh.
Performance: docs/surfaces.md.

Coordinates: contour points are ``(row, col)`` in the slice's own array coordinates.  A stack
point ``(slice, row, col)`` maps to the original volume index by undoing the reorientation of
the document's ``axis`` (see :func:`workbench.segmentation.preprocess.reorient`), then to physical
``(x, y, z)`` mm as in SimpleITK: ``origin + direction @ (spacing * index)`` in ITK axis order.
Along the stack axis ``slice_positions`` (mm, measured like the origin's own coordinate on that
axis) replace ``slice * spacing`` when given.  Meshes are ``(x, y, z)`` in millimetres.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from workbench.contours import ContourDocument, signed_area
from workbench import ranges
from workbench.errors import WorkbenchError
from workbench.filenames import safe_filename, unique_filenames  # noqa: F401  (safe_filename: old import path)
from workbench.volume import axis_index

#: End caps beyond the first and last contour of a structure:
#: ``flat`` closes the surface in the end contour's own plane; ``half`` extrudes the end
#: contour by half the local slice spacing, then closes flat (the unbiased guess of where a
#: structure ends between two slices); ``rounded`` does the same with a quarter-circle fillet
#: of radius half the spacing, so the end is a dome rather than a prism.
CAPS = ("flat", "half", "rounded")

#: Stack axes (slice, row, col) -> original array axes (z, y, x), per reconstruction axis.
#: ``_STACK_TO_ARRAY[a][k]`` is the original array axis of stack axis ``k``.
_STACK_TO_ARRAY = {0: (0, 1, 2), 1: (1, 0, 2), 2: (2, 0, 1)}

#: half-width, in grid steps, of the band around the contours where the in-plane distance is
#: computed exactly (elsewhere: the distance transform of the contour's nodes, within 0.96 steps)
EXACT_BAND = 5.0
#: a column whose distance is at least this many grid steps from zero, on the same side, on both
#: planes of a slab is not interpolated (its interior levels are clamped); see _slab_volume.
#: More than one step plus twice the far field's error (2.92 steps)
ACTIVE_BAND = 3.5


# ----------------------------------------------------------------------------------------------
# geometry of a contour stack
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class StackGeometry:
    """Where the slices of a contour document lie in physical space.

    Parameters
    ----------
    axis : int
        Reconstruction axis of the stack (0 axial, 1 coronal, 2 sagittal).
    spacing : (3,) tuple
        ``(d_slice, d_row, d_col)`` in mm, in stack order (what ``workbench segment`` writes).
    origin : (3,) tuple
        Physical ``(x, y, z)`` mm of voxel ``(0, 0, 0)`` of the original volume.
    direction : (3, 3) array
        ITK direction matrix of the original volume (columns: x, y, z index axes).
    positions : (S,) array or None
        Slice positions along the stack axis in mm (``slice_positions``), else ``None``.
    """

    axis: int
    spacing: tuple[float, float, float]
    origin: tuple[float, float, float]
    direction: np.ndarray
    positions: np.ndarray | None = None

    def slice_offset(self, slices) -> np.ndarray:
        """Offset (mm) of each slice along the stack axis from the origin."""
        slices = np.asarray(slices)
        if self.positions is None:
            return slices * self.spacing[0]
        origin_on_axis = self.origin[2 - _STACK_TO_ARRAY[self.axis][0]]
        return self.positions[slices] - origin_on_axis

    def to_physical(self, stack_mm: np.ndarray) -> np.ndarray:
        """Map ``(..., 3)`` stack offsets ``(t, u, v)`` mm -- along the slice axis, down the
        rows, along the columns -- to physical ``(x, y, z)`` mm."""
        stack_mm = np.asarray(stack_mm, dtype=float)
        array_mm = np.empty_like(stack_mm)
        for k, array_axis in enumerate(_STACK_TO_ARRAY[self.axis]):
            array_mm[..., array_axis] = stack_mm[..., k]
        itk_mm = array_mm[..., ::-1]
        return itk_mm @ self.direction.T + np.asarray(self.origin)

    @property
    def handedness(self) -> float:
        """+1 if stack ``(t, u, v)`` -> physical keeps orientation, -1 if it mirrors it."""
        return float(np.sign(np.linalg.det(self.to_physical(np.eye(3)) - self.to_physical(np.zeros(3)))))


def stack_geometry(document: ContourDocument) -> tuple[StackGeometry, list[str]]:
    """Geometry of ``document``'s stack, plus warnings (e.g. no spacing given: 1 mm assumed)."""
    warnings = []
    spacing = document.spacing
    if spacing is None:
        warnings.append("the document gives no spacing; 1 mm assumed")
        spacing = (1.0, 1.0, 1.0)
    direction = np.asarray(document.direction if document.direction is not None else np.eye(3), dtype=float)
    if direction.shape != (3, 3) or not np.allclose(direction.T @ direction, np.eye(3), atol=1e-4):
        raise WorkbenchError("direction must be an orthonormal 3 x 3 matrix")
    positions = None
    if document.slice_positions is not None:
        positions = np.asarray(document.slice_positions, dtype=float)
        if not np.isfinite(positions).all():
            raise WorkbenchError("slice_positions contain NaN or infinity")
        steps = np.diff(positions)
        if len(steps) and not ((steps > 0).all() or (steps < 0).all()):
            bad = int(np.flatnonzero(steps * np.sign(steps.sum() or 1) <= 0)[0])
            raise WorkbenchError(
                f"slice_positions must be strictly monotonic; slices {bad} and {bad + 1} are at {positions[bad]:g} and {positions[bad + 1]:g} mm"
            )
    geometry = StackGeometry(
        axis=axis_index(document.axis),
        spacing=tuple(float(s) for s in spacing),
        origin=tuple(float(o) for o in (document.origin or (0.0, 0.0, 0.0))),
        direction=direction,
        positions=positions,
    )
    return geometry, warnings


# ----------------------------------------------------------------------------------------------
# results
# ----------------------------------------------------------------------------------------------
@dataclass
class Surface:
    """A reconstructed structure.

    Attributes
    ----------
    label : str
    mesh : trimesh.Trimesh
        Closed, outward-oriented triangle surface; vertices ``(x, y, z)`` in mm.
    contour_points : (P, 3) ndarray
        The input contour points that were used, as physical ``(x, y, z)`` mm (for fidelity).
    slices : list of int
        Slices that had contours of the label.
    resolution : float
        In-plane grid step (mm) the surface was extracted at.
    warnings : list of str
        What was dropped, interpolated or assumed.
    """

    label: str
    mesh: object
    contour_points: np.ndarray
    slices: list[int]
    resolution: float
    warnings: list[str] = field(default_factory=list)


# ----------------------------------------------------------------------------------------------
# public entry points
# ----------------------------------------------------------------------------------------------
def reconstruct(
    document: ContourDocument,
    *,
    labels=None,
    caps: str = "rounded",
    resolution: float | None = None,
    z_step: float | None = None,
    min_area: float = 1.0,
    workers: int | None = None,
    cache: SurfaceCache | None = None,
) -> dict[str, Surface]:
    """Reconstruct one closed surface per label of a contour document.

    Parameters
    ----------
    document : ContourDocument
        Contours with ``(row, col)`` points per slice (see :mod:`workbench.contours`).
    labels : iterable of str, optional
        Labels to reconstruct (default: all, in order of appearance).
    caps : {"flat", "half", "rounded"}
        How structures are closed beyond their first and last contour (:data:`CAPS`).
    resolution : float, optional
        In-plane grid step in mm for the distance fields (default: the finer pixel spacing).
    z_step : float, optional
        Largest step in mm between interpolated levels along the stack axis (default: twice
        ``resolution``).
    min_area : float
        Contours enclosing less than this many square pixels are dropped with a warning.
    workers : int, optional
        Threads for a label's slices and slabs (default 1: everything in the calling thread).
        The result does not depend on it.  Off by default: with 2 workers, runs of the
        benchmark aborted at exit with heap corruption (``malloc_consolidate``) one time in
        two or three, a cause not yet isolated (see :func:`_run`).
    cache : SurfaceCache, optional
        Keeps the slice fields and slab meshes of this call for the next one: reconstructing
        an edited document with the same cache recomputes only the slices and slabs the edits
        touch (the GUI's "Rebuild surfaces").  The result does not depend on it.

    Returns
    -------
    dict of str -> Surface
        Meshes in physical ``(x, y, z)`` millimetres.
    """
    wanted = list(labels) if labels is not None else document.labels()
    known = set(document.labels())
    for label in wanted:
        if label not in known:
            raise WorkbenchError(f"label {label!r}: no contours (labels present: {', '.join(sorted(known)) or 'none'})")
    # labels one after the other, each with all the threads: meshes built by trimesh in worker
    # threads and remeshed afterwards corrupted the heap (see _run)
    surfaces = {
        label: reconstruct_label(document, label, caps=caps, resolution=resolution, z_step=z_step, min_area=min_area, workers=workers, cache=cache)
        for label in wanted
    }
    if cache is not None:
        cache.sweep()
    return surfaces


def reconstruct_label(
    document: ContourDocument,
    label: str,
    *,
    caps: str = "rounded",
    resolution: float | None = None,
    z_step: float | None = None,
    min_area: float = 1.0,
    workers: int | None = None,
    cache: SurfaceCache | None = None,
) -> Surface:
    """Reconstruct the closed surface of one label; see :func:`reconstruct` for parameters
    (``cache`` is not swept here: :meth:`SurfaceCache.sweep` after the last label).

    With a ``cache``, a label whose contours (slice and points, exactly) and stack geometry are
    those of an earlier call returns that call's surface without converting a single contour:
    a GUI rebuild after one edit leaves the other labels' ~10 ms each of set-up undone."""
    if caps not in CAPS:
        raise WorkbenchError(f"unknown cap kind {caps!r}; choose one of {', '.join(CAPS)}")
    options = dict(caps=caps, resolution=resolution, z_step=z_step, min_area=min_area, workers=workers)
    if cache is None:
        return _reconstruct_label(document, label, cache=SurfaceCache(), **options)
    contours = tuple((c.slice, tuple(map(tuple, c.points))) for c in document.contours if c.label == label)
    stack = _frozen((document.axis, document.spacing, document.origin, document.direction, document.slice_positions))
    sample = tuple((slice_, len(points), points[:1], points[len(points) // 2:][:1]) for slice_, points in contours)
    key = _ExactKey(("surface", label, caps, resolution, z_step, min_area, stack, contours), sample=(label, stack, sample))
    return cache.get(key, lambda: _reconstruct_label(document, label, cache=cache, **options))


class _ExactKey:
    """A cache key compared exactly (no digest to collide), hashed once and from ``sample``, a
    part of it: hashing every point of a label's contours costs more than comparing them, which
    a lookup does only when the samples' hashes match (equal keys have equal samples)."""

    __slots__ = ("value", "_hash")

    def __init__(self, value, *, sample):
        self.value = value
        self._hash = hash(sample)

    def __hash__(self) -> int:
        return self._hash

    def __eq__(self, other) -> bool:
        return isinstance(other, _ExactKey) and self._hash == other._hash and self.value == other.value


def _frozen(value):
    """Nested lists and tuples as nested tuples (a cache key)."""
    return tuple(_frozen(v) for v in value) if isinstance(value, (list, tuple)) else value


def _reconstruct_label(document, label, *, caps, resolution, z_step, min_area, workers, cache) -> Surface:
    geometry, warnings = stack_geometry(document)
    sections, dropped = _label_sections(document, label, geometry, min_area=min_area)
    warnings += dropped
    slices = sorted(sections)
    if len(slices) < 2:
        where = f"only slice {slices[0]} has contours" if slices else "no usable contours"
        first = dropped[0].removeprefix(f"label {label!r}, ").removesuffix("; dropped as degenerate") if dropped else ""
        why = f" ({first}{f'; {len(dropped) - 1} more dropped' if len(dropped) > 1 else ''})" if dropped else ""
        raise WorkbenchError(f"label {label!r}: {where}{why}; a surface needs contours on at least two slices")
    missing = sorted(set(range(slices[0], slices[-1] + 1)) - set(slices))
    if missing:
        warnings.append(f"label {label!r}: no contour on slice(s) {_ranges(missing)} inside its range; interpolated across")
    h = float(resolution or min(geometry.spacing[1:]))
    hz = float(z_step or 2.0 * h)
    if h <= 0 or hz <= 0:
        raise WorkbenchError("resolution and z_step must be positive")
    offsets = geometry.slice_offset(slices)
    order = np.argsort(offsets)
    offsets = offsets[order]
    ordered = [sections[slices[i]] for i in order]
    if np.any(np.diff(offsets) <= 0):
        raise WorkbenchError(f"label {label!r}: two contour slices lie at the same position")
    grid = _Grid.around(ordered, step=h, margin=_cap_reach(offsets, caps) + 3 * h)
    _check_grid_size(label, grid, offsets, hz, resolution=h)
    keys = [("field", grid, _polylines_key(polylines)) for polylines in ordered]

    def field(polylines):
        values = grid.signed_distance(polylines)
        return values, _close_subgrid_features(values, tiny=1e-3 * h)

    computed = _run([lambda k=k, p=p: cache.get(k, lambda: field(p)) for k, p in zip(keys, ordered)], workers)
    fields = np.stack([values for values, _ in computed])
    for k, (_, closed) in enumerate(computed):
        if closed:
            slice_ = slices[order[k]]
            warnings.append(
                f"label {label!r}, slice {slice_}: {closed} inlet(s) or spike(s) thinner than the {h:g} mm grid smoothed over "
                f"(a contour that nearly touches itself; a finer --resolution keeps them)"
            )

    def surface():
        mesh, connected = _stack_surface(offsets, fields, grid, geometry, caps=caps, z_step=hz, workers=workers, cache=cache, keys=keys)
        return (mesh, 0) if connected else _drop_specks(mesh, cell_volume=h * h * hz)

    # the whole label's mesh is reused when none of its fields and levels changed
    mesh, specks = cache.get(("label", grid, caps, hz, tuple(offsets), tuple(keys), geometry.axis, geometry.origin, geometry.direction.tobytes()), surface)
    if specks:
        warnings.append(f"label {label!r}: dropped {specks} speck(s) smaller than the grid can resolve (features thinner than {h:g} mm)")
    points = np.concatenate([np.column_stack([np.full(len(p), offsets[k]), p]) for k, polylines in enumerate(ordered) for p in polylines])
    return Surface(label, mesh, geometry.to_physical(points), slices, h, warnings)


#: the most memory one label's interpolation grid may take (bytes); beyond it the request is
#: refused with the estimate instead of swapping the machine to a halt
GRID_MEMORY_LIMIT = 4 * 1024**3


def _check_grid_size(label: str, grid, offsets, z_step: float, *, resolution: float) -> None:
    """Estimate the float32 volume (the slice fields, the interpolated levels and marching
    cubes' working copies, about 4 copies) before allocating it."""
    levels = len(offsets) + int(np.ceil((offsets[-1] - offsets[0]) / z_step)) + 8
    estimate = 4 * 4 * grid.shape[0] * grid.shape[1] * levels
    if estimate > GRID_MEMORY_LIMIT:
        raise WorkbenchError(
            f"label {label!r}: a {resolution:g} mm grid would be {grid.shape[0]} x {grid.shape[1]} x {levels} nodes, about "
            f"{estimate / 1024**3:.1f} GB (limit {GRID_MEMORY_LIMIT / 1024**3:.0f} GB); choose a coarser --resolution"
        )


# ----------------------------------------------------------------------------------------------
# contours of one label
# ----------------------------------------------------------------------------------------------
def _label_sections(document, label, geometry, *, min_area):
    """Per slice, the label's polylines as ``(N, 2)`` arrays of ``(u, v)`` = (row, col) mm."""
    scale = np.asarray(geometry.spacing[1:])
    sections: dict[int, list[np.ndarray]] = defaultdict(list)
    warnings = []
    for index, contour in enumerate(document.contours):
        if contour.label != label:
            continue
        points = contour.array()
        if geometry.positions is not None and contour.slice >= len(geometry.positions):
            raise WorkbenchError(f"label {label!r}, slice {contour.slice}: no entry in slice_positions")
        area = abs(signed_area(points))
        if area < min_area or not area > 0:  # a non-zero area needs three distinct points
            warnings.append(f"label {label!r}, slice {contour.slice}: contours[{index}] {_degenerate(points, area)}; dropped as degenerate")
            continue
        sections[contour.slice].append(points * scale)
    return dict(sections), warnings


def _degenerate(points: np.ndarray, area: float) -> str:
    """Why a contour encloses (almost) nothing: it crosses itself (its lobes cancel) or is flat."""
    from workbench.contours import self_intersections

    crossings = self_intersections(points) if len(points) >= 4 else ()
    if len(crossings):
        i, j = crossings[0]
        return f"crosses itself (edges {int(i)} and {int(j)}), its lobes cancelling to {area:.2g} px^2"
    return f"encloses {area:.2g} px^2"


def _ranges(values) -> str:
    """``[1, 2, 3, 7]`` -> ``"1-3, 7"``."""
    runs = []
    start = previous = values[0]
    for value in values[1:]:
        if value != previous + 1:
            runs.append((start, previous))
            start = value
        previous = value
    runs.append((start, previous))
    return ", ".join(str(a) if a == b else f"{a}-{b}" for a, b in runs)


# ----------------------------------------------------------------------------------------------
# in-plane signed distance
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Grid:
    """A regular in-plane grid: node ``(i, j)`` is at ``(u0 + i h, v0 + j h)`` mm."""

    u0: float
    v0: float
    step: float
    shape: tuple[int, int]

    @classmethod
    def around(cls, sections, *, step, margin):
        stacked = np.concatenate([p for polylines in sections for p in polylines])
        low = stacked.min(axis=0) - margin
        high = stacked.max(axis=0) + margin
        shape = tuple(int(n) for n in np.ceil((high - low) / step).astype(int) + 1)
        return cls(float(low[0]), float(low[1]), float(step), shape)

    def nodes(self, flat=None) -> np.ndarray:
        """``(N, 2)`` mm ``(u, v)`` of the nodes with flat (row-major) indices ``flat`` (default: all)."""
        if flat is None:
            flat = np.arange(self.shape[0] * self.shape[1])
        i, j = np.divmod(np.asarray(flat), self.shape[1])
        return np.column_stack([self.u0 + self.step * i, self.v0 + self.step * j])

    def signed_distance(self, polylines) -> np.ndarray:
        """Distance (mm) from every node to the closed ``polylines``, negative inside under the
        even-odd rule: exact within :data:`EXACT_BAND` grid steps of a contour, elsewhere the
        Euclidean distance transform of the contour's nodes (within 0.96 of a step of the exact
        distance: the polylines, resampled to half a step, each vertex on its nearest node).

        Only nodes near the surface decide where marching cubes puts vertices, and there the
        distance is exact; the far field only needs the right sign and a distance good to a
        fraction of a step (it steers the through-plane interpolation where a contour moves
        far between slices: a hole opening, a branch appearing).  scipy only: OpenCV's
        rasterisation and distance transform, called from worker threads, corrupted the heap.
        """
        from scipy import ndimage

        far = np.ones(self.shape, dtype=bool)
        for polyline in polylines:
            node = np.rint((_densify(polyline, fine=self.step / 2) - (self.u0, self.v0)) / self.step).astype(np.int64)
            node = node[(node >= 0).all(axis=1) & (node[:, 0] < self.shape[0]) & (node[:, 1] < self.shape[1])]
            far[node[:, 0], node[:, 1]] = False
        distance = ndimage.distance_transform_edt(far).astype(np.float32).reshape(-1)
        band = np.flatnonzero(distance < EXACT_BAND)
        distance *= np.float32(self.step)
        distance[band] = _distance_to_polylines(self.nodes(band), polylines, fine=self.step / 2)
        inside = self.inside(polylines).reshape(-1)
        return np.where(inside, -distance, distance).reshape(self.shape).astype(np.float32)

    def inside(self, polylines) -> np.ndarray:
        """Exact even-odd inside test of every node, ``(rows, cols)`` bool.

        Scan lines: each grid row meets the polygon edges at sorted crossings, and a node is
        inside when an odd number of them lie beyond it along the row (an edge counts for a
        row when exactly one of its ends is at or above it, so a vertex on the row counts once).
        """
        rows, cols = self.shape
        a = np.concatenate(polylines)
        b = np.concatenate([np.roll(p, -1, axis=0) for p in polylines])
        low = np.minimum(a[:, 0], b[:, 0])
        high = np.maximum(a[:, 0], b[:, 0])
        first = np.clip(np.floor((low - self.u0) / self.step).astype(int), 0, rows)
        last = np.clip(np.ceil((high - self.u0) / self.step).astype(int) + 1, 0, rows)
        count = np.maximum(last - first, 0)
        edge = np.repeat(np.arange(len(a)), count)
        row = first[edge] + np.arange(len(edge)) - np.repeat(np.cumsum(count) - count, count)
        u = self.u0 + self.step * row
        crosses = (a[edge, 0] <= u) != (b[edge, 0] <= u)
        edge, row, u = edge[crosses], row[crosses], u[crosses]
        t = (u - a[edge, 0]) / (b[edge, 0] - a[edge, 0])
        column = (a[edge, 1] + t * (b[edge, 1] - a[edge, 1]) - self.v0) / self.step  # crossing, in columns
        # the last node before each crossing: node c is passed by the crossings with bin >= c
        last_before = np.minimum(np.ceil(column) - 1, cols - 1).astype(np.int64)
        counted = last_before >= 0
        passed = np.bincount(row[counted] * cols + last_before[counted], minlength=rows * cols).reshape(rows, cols)
        beyond = np.cumsum(passed[:, ::-1], axis=1)[:, ::-1]
        return beyond % 2 == 1


def _distance_to_polylines(points: np.ndarray, polylines, *, fine: float) -> np.ndarray:
    """Exact distance from ``points`` to a set of closed polylines (same 2-D units).

    The polylines are resampled to segments no longer than ``fine``; the nearest vertex (k-d
    tree) then always belongs to the segment holding the nearest point, so only its two
    adjacent segments are measured exactly.
    """
    from scipy.spatial import cKDTree

    starts, ends_index = [], []
    offset = 0
    for polyline in polylines:
        dense = _densify(polyline, fine=fine)
        n = len(dense)
        starts.append(dense)
        ends_index.append(offset + (np.arange(n) + 1) % n)
        offset += n
    vertices = np.concatenate(starts)
    following = np.concatenate(ends_index)
    preceding = np.empty_like(following)
    preceding[following] = np.arange(len(following))
    _, nearest = cKDTree(vertices).query(points)  # one thread: the slices run in parallel
    here = vertices[nearest]
    return np.minimum(
        _segment_distance(points, here, vertices[following[nearest]]),
        _segment_distance(points, vertices[preceding[nearest]], here),
    )


def _densify(polyline: np.ndarray, *, fine: float) -> np.ndarray:
    """Keep every drawn vertex and subdivide edges longer than ``fine``."""
    closed = np.vstack([polyline, polyline[:1]])
    edges = np.diff(closed, axis=0)
    pieces = np.maximum(1, np.ceil(np.linalg.norm(edges, axis=1) / fine).astype(int))
    owners = np.repeat(np.arange(len(polyline)), pieces)
    fractions = (np.arange(len(owners)) - np.repeat(np.cumsum(pieces) - pieces, pieces)) / pieces[owners]
    dense = polyline[owners] + fractions[:, None] * edges[owners]
    keep = np.concatenate([[True], np.linalg.norm(np.diff(dense, axis=0), axis=1) > 1e-9])
    return dense[keep]


def _segment_distance(p, a, b):
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0.0, 1.0)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=1)


def _close_subgrid_features(field: np.ndarray, *, tiny: float, largest: int = 2) -> int:
    """Flip, in place, enclosed groups of at most ``largest`` nodes whose sign differs from
    all around them, and return how many there were.

    Such a group is a hairline inlet or spike of a contour that comes back within a grid step
    of itself: sampled, it is an isolated node, which marching cubes turns into a pin-hole at
    the plane and, between planes, a tunnel -- a spurious handle.  Genuine holes and islands
    (nested contours) span more nodes than that and are kept; the background (outside, touching
    the border) is never flipped.
    """
    from scipy import ndimage

    flipped = 0
    for inside in (True, False):
        mask = field < 0 if inside else field >= 0
        labels, count = ndimage.label(mask)
        if count <= 1:
            continue
        sizes = np.bincount(labels.ravel(), minlength=count + 1)
        border = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
        small = np.flatnonzero(sizes <= largest)
        small = small[(small > 0) & ~np.isin(small, border)]
        if len(small):
            field[np.isin(labels, small)] = tiny if inside else -tiny
            flipped += len(small)
    return flipped


# ----------------------------------------------------------------------------------------------
# through-plane interpolation, caps and iso-surface, slab by slab
# ----------------------------------------------------------------------------------------------
# The stack is meshed one slab at a time -- the levels between two consecutive contour planes,
# both planes included, and one slab per cap.  A slab's interpolated levels depend only on the
# fields of its two planes and their neighbours (the Hermite slopes), so slabs are independent
# tasks (threads, opt-in: see _run) and a slab
# whose four fields did not change can be reused as it is.  Vertices on a plane are computed
# from the plane's field alone, identically by the slab below and the slab above, and merged.
#
# Narrow band: a column (grid node across the levels) of a slab whose distance has the same
# sign on both planes, is at least ACTIVE_BAND steps from zero on both, and whose Hermite piece
# cannot leave its chord by as much as its smaller end value (_hermite_excursion: then it
# cannot cross zero) stays on that side everywhere in between, and so do its in-plane
# neighbours (the distance changes by at most one step plus twice the far field's error, less
# than ACTIVE_BAND steps, from node to node).  No cube touching such a column crosses the
# surface, so the column is not interpolated: its interior levels hold the clamped value
# +-ACTIVE_BAND steps and marching cubes skips it (``mask``).  Only columns within one node
# of an active column are interpolated and meshed; the result is the one of the full grid
# (tests/test_reconstruct.py checks it vertex for vertex).

def _slab_levels(offsets, *, z_step) -> list[np.ndarray]:
    """Per slab between consecutive contour planes, its levels along the stack axis (both
    planes included, evenly spread levels between them no further apart than ``z_step``)."""
    slabs = []
    for low, high in zip(offsets[:-1], offsets[1:]):
        pieces = max(1, math.ceil((high - low) / z_step - 1e-9))
        levels = low + (high - low) * np.arange(pieces + 1) / pieces
        levels[0], levels[-1] = low, high  # the planes exactly, shared with the neighbours
        slabs.append(levels)
    return slabs


def _slab_volume(offsets, fields, radii, j, levels, *, step):
    """The float32 volume of slab ``j`` (``levels`` x grid) and marching cubes' mask
    (``None``: every cube), interpolated (:func:`_radial_field`, :func:`_hermite_slopes`) in
    the active columns only; ``radii`` are the planes' :func:`_section_radius`."""
    from scipy.interpolate import CubicHermiteSpline

    from workbench.surfaces._slab_kernels import columns_that_stay

    low, high = fields[j], fields[j + 1]
    volume = np.empty((len(levels),) + low.shape, dtype=np.float32)
    volume[0], volume[-1] = low, high
    if len(levels) == 2:
        return volume, None
    first, last = max(0, j - 1), min(len(fields), j + 3)  # the nodes the slopes at j, j + 1 use
    nodes = offsets[first:last]
    radii = np.asarray(radii[first:last], dtype=float)
    reach = np.float32(ACTIVE_BAND * step)
    planes = fields[first:last].reshape(len(nodes), -1)
    stays = columns_that_stay(np.asarray(nodes, dtype=float), planes, radii, j - first, float(reach)).reshape(low.shape)
    active = _dilate(~stays)
    volume[1:-1] = np.where(low < 0, -reach, reach)
    values = _radial_field(fields[first:last][:, active], radii[:, None])
    interpolated = CubicHermiteSpline(nodes, values, _hermite_slopes(nodes, values), axis=0)(levels[1:-1])
    radius = np.interp(levels[1:-1], nodes, radii)[:, None]
    volume[1:-1, active] = _distance_from_radial(interpolated, radius)
    return volume, np.broadcast_to(active, volume.shape).copy()


def warm_up() -> None:
    """Compile the slab kernel (:mod:`workbench.surfaces._slab_kernels`) on its first use since
    installation (a few seconds), else load it from numba's cache; ``scripts/setup`` runs it."""
    from workbench.surfaces._slab_kernels import columns_that_stay

    columns_that_stay(np.arange(4.0), np.ones((4, 3), dtype=np.float32), np.ones(4), 1, 0.5)


def _section_radius(field: np.ndarray, step: float) -> float:
    """The radius (mm) of the disc with a slice's inside area (its nodes, exact even-odd sign)
    plus one grid step: never less than the deepest inside distance (an inscribed disc of
    radius ``r`` holds at least ``pi (r - step / sqrt 2)^2 / step^2`` nodes), so
    :func:`_radial_field` keeps every node's side.  From the sign alone, so the far field's
    approximation does not move it."""
    return math.sqrt(np.count_nonzero(field < 0) / math.pi) * step + step


def _radial_field(distance, radius):
    """``d (2 r + d)``: for a circle of radius ``r`` about a node's column at in-plane distance
    ``d`` this is ``rho^2 - r^2``, which near a pole, or across a tube, varies with ``z`` as a
    low-order polynomial where ``d`` itself goes like a square root.  It keeps the sign of
    ``d`` (inside, ``-d <= r``) and its zero set, so every plane's contour is unchanged."""
    distance = np.asarray(distance, dtype=float)
    return distance * (2.0 * radius + distance)


def _distance_from_radial(value, radius):
    """Inverse of :func:`_radial_field` (float32), deep inside where ``r^2 + value < 0``."""
    return (value / (radius + np.sqrt(np.maximum(radius * radius + value, 0.0)))).astype(np.float32)


def _hermite_slopes(nodes, values):
    """Derivatives along the stack axis for a cubic Hermite interpolant through ``values``
    (``(nodes, ...)``): the three-point parabola's slope (one-sided at the ends), limited to
    the Fritsch-Carlson monotonicity region (same sign as the secants, at most three times the
    smaller one) where the data are monotone; at a data extremum the parabola's slope is kept,
    so a bulge between two slices (a torus's equator) is followed rather than flattened, as
    PCHIP would."""
    h = np.diff(nodes).reshape((-1,) + (1,) * (values.ndim - 1))
    secants = np.diff(values, axis=0) / h
    if len(nodes) == 2:
        return np.concatenate([secants, secants])
    slopes = np.empty_like(values)
    slopes[1:-1] = (h[1:] * secants[:-1] + h[:-1] * secants[1:]) / (h[:-1] + h[1:])
    slopes[0] = ((2 * h[0] + h[1]) * secants[0] - h[0] * secants[1]) / (h[0] + h[1])
    slopes[-1] = ((2 * h[-1] + h[-2]) * secants[-1] - h[-1] * secants[-2]) / (h[-1] + h[-2])
    left = np.concatenate([secants[:1], secants])
    right = np.concatenate([secants, secants[-1:]])
    monotone = left * right > 0
    limited = np.sign(left) * np.minimum(np.abs(slopes) * (np.sign(slopes) == np.sign(left)), 3 * np.minimum(np.abs(left), np.abs(right)))
    return np.where(monotone, limited, slopes)


def _hermite_excursion(h, a, b, slope_a, slope_b):
    """A bound on how far the cubic Hermite piece from ``a`` to ``b`` (slopes ``slope_a``,
    ``slope_b``, length ``h``) leaves its chord: the piece minus the chord is
    ``h t (1 - t) [(slope_a - s)(1 - t) - (slope_b - s) t]`` with ``s`` the secant, at most
    ``4/27 h (|slope_a - s| + |slope_b - s|)``."""
    secant = (b - a) / h
    return (4.0 / 27.0) * h * (np.abs(slope_a - secant) + np.abs(slope_b - secant))


def _dilate(mask: np.ndarray) -> np.ndarray:
    """``mask`` grown by one node in all eight directions (a 3 x 3 dilation)."""
    rows = mask.copy()
    rows[1:] |= mask[:-1]
    rows[:-1] |= mask[1:]
    grown = rows.copy()
    grown[:, 1:] |= rows[:, :-1]
    grown[:, :-1] |= rows[:, 1:]
    return grown


def _cap_reach(offsets, caps) -> float:
    if caps == "flat":
        return 0.0
    return 0.5 * float(max(offsets[1] - offsets[0], offsets[-1] - offsets[-2]))


def _cap_slabs(offsets, fields, *, caps, z_step):
    """The two cap slabs ``(levels, volume)`` that close the surface beyond the end planes,
    each ordered along the stack axis and ending (starting) with the end plane's field."""
    # far beyond any distance of the end plane (from that plane alone, so a cap depends on it only)
    before = _cap(fields[0], offsets[1] - offsets[0], caps=caps, z_step=z_step, outside=np.float32(1e4 * max(float(np.abs(fields[0]).max()), 1.0)))
    after = _cap(fields[-1], offsets[-1] - offsets[-2], caps=caps, z_step=z_step, outside=np.float32(1e4 * max(float(np.abs(fields[-1]).max()), 1.0)))
    return (
        (np.concatenate([offsets[0] - before[0][::-1], offsets[:1]]), np.concatenate([before[1][::-1], fields[:1]])),
        (np.concatenate([offsets[-1:], offsets[-1] + after[0]]), np.concatenate([fields[-1:], after[1]])),
    )


def _cap(end_field, spacing, *, caps, z_step, outside):
    """(distances beyond the end plane, fields there) for one end, ordered outwards."""
    sliver = 0.05 * min(z_step, spacing)
    if caps == "flat":
        return np.array([sliver]), np.full((1,) + end_field.shape, outside, dtype=np.float32)
    radius = 0.5 * spacing
    if caps == "half":
        distances = np.array([radius, radius + sliver])
        fields = [end_field, np.full_like(end_field, outside)]
    else:
        # even steps in angle, so the quarter circle is as well resolved where it turns vertical
        steps = max(8, math.ceil(0.5 * math.pi * radius / z_step))
        angles = 0.5 * math.pi * np.arange(1, steps + 1) / steps
        distances = radius * np.sin(angles)
        fields = [end_field + radius * (1 - np.cos(a)) for a in angles]
        distances = np.append(distances, radius + sliver)
        fields.append(np.full_like(end_field, outside))
    return distances, np.stack(fields).astype(np.float32)


def _slab_surface(volume, mask=None):
    """Marching cubes on the zero level of one slab: ``(vertices, faces)``, vertices as float32
    ``(level, row, col)`` indices of the slab's volume."""
    from skimage.measure import marching_cubes

    # a node exactly on the level makes marching cubes emit degenerate, non-manifold pieces
    volume[volume == 0] = np.float32(1e-6)
    vertices, faces, _, _ = marching_cubes(volume, level=0.0, allow_degenerate=False, method="lewiner", mask=mask)
    return vertices, faces


def _stack_surface(offsets, fields, grid: _Grid, geometry: StackGeometry, *, caps, z_step, workers=None, cache=None, keys=None):
    """The closed zero level set of the interpolated stack, mapped to physical mm and
    oriented outwards: both caps and every slab meshed (in threads; from ``cache`` when their
    levels and the fields they depend on, named by ``keys``, are unchanged), then joined;
    with whether it is known to be connected (:func:`_join`)."""
    cache = cache if cache is not None else SurfaceCache()
    keys = keys if keys is not None else [("field", id(f)) for f in fields]
    slabs = _slab_levels(offsets, z_step=z_step)
    ends = [None]

    def cap(end):
        if ends[0] is None:
            ends[0] = _cap_slabs(offsets, fields, caps=caps, z_step=z_step)
        levels, volume = ends[0][end]
        return _piece(_slab_surface(volume), levels, grid, below=end == 1, above=end == 0)

    radii = []

    def section_radii():
        # each plane's radius once for all the slabs that use it, and only if a slab is computed
        if not radii:
            radii.append(np.array([_section_radius(f, grid.step) for f in fields]))
        return radii[0]

    def between(j):
        volume, mask = _slab_volume(offsets, fields, section_radii(), j, slabs[j], step=grid.step)
        return _piece(_slab_surface(volume, mask), slabs[j], grid, below=True, above=True)

    first, last = [max(0, j - 1) for j in range(len(slabs))], [min(len(fields), j + 3) for j in range(len(slabs))]
    tasks = [lambda: cache.get(("cap", "before", grid, caps, z_step, tuple(offsets[:2]), keys[0]), lambda: cap(0))]
    tasks += [
        lambda j=j: cache.get(("slab", grid, z_step, j - first[j], tuple(offsets[first[j]:last[j]]), tuple(keys[first[j]:last[j]])), lambda: between(j))
        for j in range(len(slabs))
    ]
    tasks += [lambda: cache.get(("cap", "after", grid, caps, z_step, tuple(offsets[-2:]), keys[-1]), lambda: cap(1))]
    return _join(_run(tasks, workers), geometry)


class SurfaceCache:
    """What reconstructions computed, for the next reconstruction of an edited document.

    Per label, the slice fields (named by the grid and the slice's polylines) and the meshes of
    the slabs and caps (named by the grid, the levels and the fields they depend on: a slab's
    two planes and their neighbours).  After editing one contour, a reconstruction with the
    same cache recomputes that slice's field and the up to four slabs whose interpolation uses
    it, reuses everything else and joins; if the edit moves the label's bounding box (its
    grid), the label is recomputed.  :meth:`sweep` (called by :func:`reconstruct`) forgets
    what the last reconstruction did not use, so the cache holds one reconstruction's worth.
    Safe to share between the threads of one reconstruction.
    """

    def __init__(self):
        import threading

        self._items: dict = {}
        self._used: set = set()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key, compute):
        """The value stored under ``key``, else ``compute()`` stored there."""
        with self._lock:
            if key in self._items:
                self._used.add(key)
                self.hits += 1
                return self._items[key]
        value = compute()
        with self._lock:
            self._items[key] = value
            self._used.add(key)
            self.misses += 1
        return value

    def sweep(self) -> None:
        """Forget every entry not used since the last sweep."""
        with self._lock:
            self._items = {key: value for key, value in self._items.items() if key in self._used}
            self._used = set()

    def __len__(self) -> int:
        return len(self._items)


def _polylines_key(polylines) -> str:
    """A digest of one slice's polylines (shapes and exact values)."""
    import hashlib

    digest = hashlib.blake2b(digest_size=16)
    for polyline in polylines:
        array = np.ascontiguousarray(polyline, dtype=float)
        digest.update(np.asarray(array.shape, dtype=np.int64).tobytes())
        digest.update(array.tobytes())
    return digest.hexdigest()


class _Piece(NamedTuple):
    """One slab's or cap's marching-cubes mesh, ready to join (cached with its slab): vertex
    positions in stack mm ``(t, u, v)``, which of them lie on a plane shared with a neighbouring
    piece (``shared``; for those, in order, their in-plane grid position as one sortable
    ``uint64``, the bits of the float32 ``(u, v)`` marching cubes gave, and whether they lie on
    the piece's last level), faces, the signed volume the faces span with the stack origin (the pieces' sum
    is the joined surface's, so orienting it needs no pass over the whole mesh), and whether
    the piece is one connected component (if every piece is and each is joined to the next,
    so is the surface: no search for specks)."""

    positions: np.ndarray
    shared: np.ndarray
    keys: np.ndarray
    above: np.ndarray
    faces: np.ndarray
    volume: float
    connected: bool


def _piece(mesh, levels, grid: _Grid, *, below: bool, above: bool) -> _Piece:
    """``mesh`` (from :func:`_slab_surface`, over ``levels``) as a :class:`_Piece`; ``below`` /
    ``above``: whether a piece follows across its first / last level."""
    local, faces = mesh
    shared = np.zeros(len(local), dtype=bool)
    if below:
        shared |= local[:, 0] == 0
    if above:
        shared |= local[:, 0] == len(levels) - 1
    along = np.interp(local[:, 0], np.arange(len(levels)), levels)  # exactly the plane's offset on a plane
    positions = np.column_stack([along, grid.u0 + grid.step * local[:, 1], grid.v0 + grid.step * local[:, 2]])
    # grid positions are >= 0, where float32 bit patterns (with -0.0 made 0.0) sort as the values do
    in_plane = (np.asarray(local[shared, 1:], dtype=np.float32) + np.float32(0.0)).view(np.uint32).astype(np.uint64)
    keys = (in_plane[:, 0] << np.uint64(32)) | in_plane[:, 1]
    on_last_level = local[shared, 0] != 0
    return _Piece(positions, shared, keys, on_last_level, faces, float(_signed_volumes(positions, faces).sum()), _components(faces, len(local))[0] == 1)


def _join(pieces, geometry: StackGeometry):
    """One outward-oriented trimesh in physical mm from consecutive :class:`_Piece` s (the
    vertices on the plane between two pieces, computed identically by both from the plane's
    field, so at bit-equal positions, are merged), and whether it is known to be connected."""
    import trimesh

    starts = np.cumsum([0] + [len(piece.positions) for piece in pieces[:-1]])
    positions = np.concatenate([piece.positions for piece in pieces])
    shared = np.concatenate([piece.shared for piece in pieces])
    faces = np.concatenate([piece.faces + start for piece, start in zip(pieces, starts)])
    own = int((~shared).sum())
    on_plane = positions[shared]
    plane = np.concatenate([p - 1 + piece.above for p, piece in enumerate(pieces)])  # the plane between pieces k and k + 1 is k
    keys = np.concatenate([piece.keys for piece in pieces])
    order = np.argsort(keys, kind="stable")
    order = order[np.argsort(plane[order], kind="stable")]
    plane, keys = plane[order], keys[order]
    new = np.concatenate([[True], (plane[1:] != plane[:-1]) | (keys[1:] != keys[:-1])])
    group = np.empty(len(order), dtype=np.int64)
    group[order] = np.cumsum(new) - 1
    index = np.empty(len(positions), dtype=np.int64)
    index[~shared] = np.arange(own)
    index[shared] = own + group
    vertices = np.concatenate([positions[~shared], on_plane[order[new]]])
    faces = index[faces]
    first, second, third = faces.T
    proper = (first != second) & (second != third) & (first != third)
    everything_proper = bool(proper.all())
    connected = everything_proper and all(piece.connected for piece in pieces) and _consecutive_joined(pieces, shared, order, new)
    if not everything_proper:
        faces = faces[proper]
    if geometry.handedness * sum(piece.volume for piece in pieces) < 0:
        faces = faces[:, ::-1]
    return trimesh.Trimesh(geometry.to_physical(vertices), np.ascontiguousarray(faces), process=False), connected


def _consecutive_joined(pieces, shared, order, new) -> bool:
    """Whether every piece shares a merged vertex with the next (``shared``, ``order``, ``new``:
    the shared vertices, their sorted order and its group starts, as :func:`_join` has them)."""
    if len(pieces) < 2:
        return True
    starts = np.flatnonzero(new)
    if not len(starts):
        return False
    piece_of = np.repeat(np.arange(len(pieces)), [len(piece.positions) for piece in pieces])[shared][order]
    low, high = np.minimum.reduceat(piece_of, starts), np.maximum.reduceat(piece_of, starts)
    return bool(np.isin(np.arange(len(pieces) - 1), low[high == low + 1]).all())


def _signed_volumes(vertices, faces) -> np.ndarray:
    """Per face, the signed volume of the tetrahedron it spans with the origin (sum: the
    enclosed volume of a closed surface, positive when it is oriented outwards)."""
    x, y, z = (np.ascontiguousarray(coordinate)[faces] for coordinate in np.asarray(vertices).T)  # each (F, 3): by corner
    return (x[:, 0] * (y[:, 1] * z[:, 2] - y[:, 2] * z[:, 1]) + x[:, 1] * (y[:, 2] * z[:, 0] - y[:, 0] * z[:, 2])
            + x[:, 2] * (y[:, 0] * z[:, 1] - y[:, 1] * z[:, 0])) / 6.0


def _run(tasks, workers=None) -> list:
    """Results of the argument-less callables ``tasks``, in order; in ``workers`` threads
    (default 1: in the calling thread).

    Only numerical work runs here (scipy, numpy, scikit-image); trimesh meshes are built in the
    calling thread.  Heap corruption seen with threads: OpenCV 5.1 (opencv-contrib-python-headless
    5.1.0.95) called from worker threads corrupts the heap -- reconstruct_label run by the
    pipeline's per-label threads, then remeshed, aborted on the 5-label phantom before this
    module stopped using OpenCV; without OpenCV, 2 workers here still abort at interpreter exit
    in about one benchmark run in three, so threads are opt-in.
    """
    from concurrent.futures import ThreadPoolExecutor

    workers = workers or 1
    if workers == 1 or len(tasks) == 1:
        return [task() for task in tasks]
    with ThreadPoolExecutor(max_workers=min(workers, len(tasks))) as pool:
        return list(pool.map(lambda task: task(), tasks))


def _components(faces, count: int) -> tuple[int, np.ndarray]:
    """Connected components of the ``count`` vertices joined by ``faces``: their number and
    each vertex's component."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    edges = np.concatenate([faces[:, :2], faces[:, 1:]])
    return connected_components(coo_matrix((np.ones(len(edges), dtype=np.int8), (edges[:, 0], edges[:, 1])), shape=(count, count)), directed=False)


def _drop_specks(mesh, *, cell_volume: float):
    """Remove closed pieces smaller than a few grid cells: marching cubes turns a feature
    thinner than the grid (a spike of a contour on an end plane) into isolated blobs."""
    import trimesh

    faces = mesh.faces
    count, component = _components(faces, len(mesh.vertices))
    if count <= 1:
        return mesh, 0
    of_face = component[faces[:, 0]]
    volumes = np.abs(np.bincount(of_face, weights=_signed_volumes(mesh.vertices, faces), minlength=count))
    used = np.bincount(component, minlength=count) > 0
    keep = used & (volumes >= 8 * cell_volume)
    if not keep.any():
        keep = volumes == volumes[used].max()
    dropped = int(used.sum() - keep.sum())
    if not dropped:
        return mesh, 0
    kept = trimesh.Trimesh(mesh.vertices, faces[keep[of_face]], process=False)
    kept.remove_unreferenced_vertices()
    return kept, dropped


# ----------------------------------------------------------------------------------------------
# finishing and export
# ----------------------------------------------------------------------------------------------
#: the most triangles a remeshed surface may have before the request is refused with the estimate
MAX_TRIANGLES = 20_000_000


def _check_edge_length(label: str, mesh, edge_length: float) -> None:
    """Refuse an edge length that cannot describe the structure (longer than half its smallest
    extent) or that would make more triangles than :data:`MAX_TRIANGLES`."""
    ranges.EDGE_LENGTH_MM.check(edge_length, name=f"label {label!r}: edge length")
    smallest = float(np.min(mesh.extents))
    if edge_length > smallest / 2:
        raise WorkbenchError(f"label {label!r}: edge length {edge_length:g} mm is more than half the structure's smallest extent "
                             f"({smallest:.3g} mm); the surface would collapse")
    triangles = 4.0 * float(mesh.area) / (math.sqrt(3.0) * edge_length**2)
    if triangles > MAX_TRIANGLES:
        raise WorkbenchError(f"label {label!r}: edge length {edge_length:g} mm would make about {triangles:.3g} triangles "
                             f"(limit {MAX_TRIANGLES:.0e}); choose a longer --edge-length")


def finish(surface: Surface, *, edge_length: float | None = None, smooth_iterations: int = 0) -> Surface:
    """FE-ready triangles: optional Taubin smoothing, then isotropic remeshing to
    ``edge_length`` mm (``None`` = twice the surface's grid step; 0 = keep the raw marching
    cubes mesh).  Repair runs only if the result is not a closed 2-manifold, with a warning."""
    from workbench.surfaces import mesh as meshes

    mesh = surface.mesh
    if smooth_iterations:
        mesh = meshes.smooth(mesh, iterations=smooth_iterations)
    if edge_length is None:
        edge_length = 2.0 * surface.resolution
    if edge_length:
        _check_edge_length(surface.label, mesh, edge_length)
        mesh = meshes.remesh(mesh, edge_length=edge_length)
    warnings = list(surface.warnings)
    if not (mesh.is_watertight and mesh.is_winding_consistent):
        warnings.append(f"label {surface.label!r}: post-processing opened the surface; repaired")
        mesh = meshes.repair(mesh)
    return Surface(surface.label, mesh, surface.contour_points, surface.slices, surface.resolution, warnings)


def export_surfaces(
    surfaces: dict[str, Surface],
    out,
    *,
    thickness: tuple[str, str] | None = None,
    parameters: dict | None = None,
    force: bool = False,
) -> dict:
    """Write the surfaces and return the report.

    ``out`` is a mesh file (``.ply``/``.stl``/``.obj``/``.off``) for exactly one surface, else
    a folder that receives ``<label>.ply`` per label and ``report.json`` -- written atomically
    as a whole; an existing folder is replaced only if the workbench wrote it (unless
    ``force``).  ``thickness = (outer, inner)`` stores the skin thickness of the ``outer``
    surface over the ``inner`` one as the PLY vertex attribute ``thickness`` (mm).
    """
    from pathlib import Path

    from workbench.surfaces import mesh as meshes
    from workbench.io import atomic_folder, write_json

    out = Path(out)
    meshes_out = {label: s.mesh for label, s in surfaces.items()}
    report = {"format": "workbench.surfaces/1", "parameters": parameters or {}, "labels": {}}
    if thickness is not None:
        outer, inner = thickness
        for name in thickness:
            if name not in surfaces:
                raise WorkbenchError(f"skin thickness needs label {name!r}, which was not reconstructed")
        meshes_out[outer] = meshes.with_thickness(surfaces[outer].mesh, surfaces[inner].mesh)
        values = meshes_out[outer].vertex_attributes["thickness"]
        report["skin_thickness_mm"] = {"outer": outer, "inner": inner} | _summary(values)
    for label, surface in surfaces.items():
        report["labels"][label] = {
            "slices": [min(surface.slices), max(surface.slices)],
            "contours_on_slices": len(surface.slices),
            "contour_bounds_mm": [np.round(surface.contour_points.min(axis=0), 4).tolist(), np.round(surface.contour_points.max(axis=0), 4).tolist()],
            "warnings": surface.warnings,
            "quality": meshes.quality_report(surface.mesh, contour_points=surface.contour_points),
        }
    if out.suffix.lower() in meshes.MESH_SUFFIXES:
        if len(surfaces) != 1:
            raise WorkbenchError(f"{len(surfaces)} labels reconstructed; give a folder, or one --label, for a mesh file", source=out)
        meshes.write_mesh(next(iter(meshes_out.values())), out)
        return report
    files = unique_filenames(meshes_out)
    for label, stem in files.items():
        report["labels"][label]["file"] = f"{stem}.ply"
    with atomic_folder(out, force=force) as folder:
        for label, mesh in meshes_out.items():
            meshes.write_mesh(mesh, folder / f"{files[label]}.ply")
        write_json(folder / "report.json", report)
    return report


def _summary(values) -> dict:
    return {
        "mean": float(np.mean(values)),
        "min": float(np.min(values)),
        "p5": float(np.percentile(values, 5)),
        "p95": float(np.percentile(values, 95)),
        "max": float(np.max(values)),
    }


def read_surfaces(folder) -> dict:
    """``label -> mesh file`` of a surfaces folder: the one reader of that format.

    A folder written by :func:`export_surfaces` names each label's file in ``report.json``
    (labels may hold spaces, accents or slashes; their files are safe names); a plain folder of
    meshes (``.ply/.stl/.obj/.off``, e.g. exported by another tool) is read by file stem.
    Meshes are ``(x, y, z)`` mm.  Every file stays inside ``folder``.
    """
    from pathlib import Path

    from workbench.io import read_json
    from workbench.surfaces.mesh import MESH_SUFFIXES

    folder = Path(folder)
    if not folder.is_dir():
        raise WorkbenchError("not a surfaces folder (no such folder)", source=folder)
    report = folder / "report.json"
    if not report.is_file():
        files = {p.stem: p for p in sorted(folder.iterdir()) if p.is_file() and p.suffix.lower() in MESH_SUFFIXES}
        if not files:
            raise WorkbenchError(f"no report.json and no meshes ({', '.join(MESH_SUFFIXES)}) in this folder", source=folder)
        return files
    labels = read_json(report).get("labels", {})
    if not isinstance(labels, dict):
        raise WorkbenchError("report.json: 'labels' must be an object", source=folder)
    files = {}
    for label, entry in labels.items():
        name = entry.get("file") if isinstance(entry, dict) else None
        name = name or f"{safe_filename(label)}.ply"  # folders written before report.json named files
        path = (folder / name).resolve()
        if not path.is_relative_to(folder.resolve()) or not path.is_file():
            raise WorkbenchError(f"label {label!r}: its mesh {name!r} is missing from the folder", source=folder)
        files[label] = folder / name
    return files
