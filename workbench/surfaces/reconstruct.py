"""Contour stacks to closed surfaces: one watertight triangle mesh per label, in millimetres.

Method (shape-based interpolation of signed distance, after Raya & Udupa 1990 and Herman et
al. 1992, with an exact in-plane distance and a monotone through-plane interpolant):

1. On every slice that has contours of the label, a 2-D signed distance field is computed on a
   regular grid: the *exact* Euclidean distance to the drawn polylines, negative inside.  The
   sign follows the even-odd rule over all contours of the label on that slice, so several
   components and holes need no special case.
2. The fields of consecutive contour slices are interpolated along the stack axis at their real
   positions (uneven spacing is native) with PCHIP, a piecewise cubic that is monotone on every
   interval: a grid column that is inside on both slices stays inside between them, and one
   that changes side crosses zero exactly once.  Branching and merging (1 -> 2, N : M), holes
   that open or close, and slices without contours inside a structure's range (interpolated
   across) therefore come out of the interpolation without any correspondence search.
3. Marching cubes (scikit-image) extracts the zero level set on levels that include every
   contour plane, so the mesh's section at an input plane is the marching-squares contour of
   the exact distance -- the drawn contour to within a few micrometres.
4. Beyond the first and last contour the surface is closed by a cap (see :data:`CAPS`).

Why by hand: no maintained Python library joins planar contours into a surface.  VTK's ruled
surface filter leaves holes and cannot branch; SlicerRT's planar-contour converter lives only
inside 3D Slicer.  The heavy lifting is still done by libraries: scipy (k-d tree, PCHIP),
OpenCV (polygon rasterisation), scikit-image (point-in-polygon, marching cubes), trimesh.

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
    return {
        label: reconstruct_label(document, label, caps=caps, resolution=resolution, z_step=z_step, min_area=min_area)
        for label in wanted
    }


def reconstruct_label(
    document: ContourDocument,
    label: str,
    *,
    caps: str = "rounded",
    resolution: float | None = None,
    z_step: float | None = None,
    min_area: float = 1.0,
) -> Surface:
    """Reconstruct the closed surface of one label; see :func:`reconstruct` for parameters."""
    if caps not in CAPS:
        raise WorkbenchError(f"unknown cap kind {caps!r}; choose one of {', '.join(CAPS)}")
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
    fields = np.stack([grid.signed_distance(polylines) for polylines in ordered])
    for k, field in enumerate(fields):
        closed = _close_subgrid_features(field, tiny=1e-3 * h)
        if closed:
            slice_ = slices[order[k]]
            warnings.append(
                f"label {label!r}, slice {slice_}: {closed} inlet(s) or spike(s) thinner than the {h:g} mm grid smoothed over "
                f"(a contour that nearly touches itself; a finer --resolution keeps them)"
            )
    levels, volume = _interpolate_levels(offsets, fields, z_step=hz)
    levels, volume = _add_caps(levels, volume, offsets, caps=caps, z_step=hz)
    mesh = _extract_surface(volume, levels, grid, geometry)
    mesh, specks = _drop_specks(mesh, cell_volume=h * h * hz)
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
        if area < min_area or len(np.unique(points, axis=0)) < 3:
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

    def nodes(self) -> np.ndarray:
        u = self.u0 + self.step * np.arange(self.shape[0])
        v = self.v0 + self.step * np.arange(self.shape[1])
        return np.stack(np.meshgrid(u, v, indexing="ij"), axis=-1).reshape(-1, 2)

    def signed_distance(self, polylines) -> np.ndarray:
        """Exact distance (mm) from every node to the closed ``polylines``; negative inside
        under the even-odd rule."""
        nodes = self.nodes()
        distance = _distance_to_polylines(nodes, polylines, fine=self.step / 2)
        inside = self._even_odd(polylines, nodes, distance)
        return np.where(inside, -distance, distance).reshape(self.shape).astype(np.float32)

    def _even_odd(self, polylines, nodes, distance):
        """Inside test: OpenCV rasterisation (fast, may err within a node of an edge), redone
        exactly with point-in-polygon where a node is that close to a contour."""
        import cv2
        from skimage.measure import points_in_poly

        shift = 8
        parity = np.zeros(self.shape, dtype=np.uint8)  # rows u, columns v
        for polyline in polylines:
            nodes_xy = ((polyline[:, ::-1] - (self.v0, self.u0)) / self.step * (1 << shift)).round().astype(np.int32)
            mask = np.zeros_like(parity)
            cv2.fillPoly(mask, [nodes_xy], 1, lineType=cv2.LINE_8, shift=shift)
            parity ^= mask
        inside = parity.reshape(-1).astype(bool)
        near = np.flatnonzero(distance < 1.5 * self.step)
        exact = np.zeros(len(near), dtype=bool)
        for polyline in polylines:
            exact ^= points_in_poly(nodes[near], polyline)
        inside[near] = exact
        return inside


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
        length = float(np.linalg.norm(np.diff(np.vstack([polyline, polyline[:1]]), axis=0), axis=1).sum())
        dense = _densify(polyline, fine=fine, count=max(len(polyline), math.ceil(length / fine)))
        n = len(dense)
        starts.append(dense)
        ends_index.append(offset + (np.arange(n) + 1) % n)
        offset += n
    vertices = np.concatenate(starts)
    following = np.concatenate(ends_index)
    preceding = np.empty_like(following)
    preceding[following] = np.arange(len(following))
    _, nearest = cKDTree(vertices).query(points, workers=-1)
    here = vertices[nearest]
    return np.minimum(
        _segment_distance(points, here, vertices[following[nearest]]),
        _segment_distance(points, vertices[preceding[nearest]], here),
    )


def _densify(polyline: np.ndarray, *, fine: float, count: int) -> np.ndarray:
    """Keep every drawn vertex and subdivide edges longer than ``fine``."""
    closed = np.vstack([polyline, polyline[:1]])
    edges = np.diff(closed, axis=0)
    pieces = np.maximum(1, np.ceil(np.linalg.norm(edges, axis=1) / fine).astype(int))
    fractions = np.concatenate([np.arange(n) / n for n in pieces])
    owners = np.repeat(np.arange(len(polyline)), pieces)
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
# through-plane interpolation and caps
# ----------------------------------------------------------------------------------------------
def _interpolate_levels(offsets, fields, *, z_step):
    """Levels along the stack axis (every contour plane plus evenly spread levels between
    them, no further apart than ``z_step``) and the PCHIP-interpolated fields there."""
    from scipy.interpolate import PchipInterpolator

    levels = [offsets[:1]]
    for low, high in zip(offsets[:-1], offsets[1:]):
        pieces = max(1, math.ceil((high - low) / z_step - 1e-9))
        levels.append(low + (high - low) * np.arange(1, pieces + 1) / pieces)
    levels = np.concatenate(levels)
    volume = PchipInterpolator(offsets, fields, axis=0)(levels).astype(np.float32)
    at_nodes = np.searchsorted(levels, offsets)
    volume[at_nodes] = fields  # exact at the contour planes
    return levels, volume


def _cap_reach(offsets, caps) -> float:
    if caps == "flat":
        return 0.0
    return 0.5 * float(max(offsets[1] - offsets[0], offsets[-1] - offsets[-2]))


def _add_caps(levels, volume, offsets, *, caps, z_step):
    """Append the levels that close the surface beyond both end planes."""
    outside = np.float32(1e4 * max(float(np.abs(volume).max()), 1.0))
    before = _cap(volume[0], offsets[1] - offsets[0], caps=caps, z_step=z_step, outside=outside)
    after = _cap(volume[-1], offsets[-1] - offsets[-2], caps=caps, z_step=z_step, outside=outside)
    levels = np.concatenate([levels[0] - before[0][::-1], levels, levels[-1] + after[0]])
    volume = np.concatenate([before[1][::-1], volume, after[1]])
    return levels, volume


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


# ----------------------------------------------------------------------------------------------
# iso-surface
# ----------------------------------------------------------------------------------------------
def _extract_surface(volume, levels, grid: _Grid, geometry: StackGeometry):
    """Marching cubes on the zero level, mapped to physical mm and oriented outwards."""
    import trimesh
    from skimage.measure import marching_cubes

    # a node exactly on the level makes marching cubes emit degenerate, non-manifold pieces
    volume = np.where(volume == 0, np.float32(1e-6 * grid.step), volume)
    vertices, faces, _, _ = marching_cubes(volume, level=0.0, allow_degenerate=False, method="lewiner")
    stack_mm = np.column_stack(
        [
            np.interp(vertices[:, 0], np.arange(len(levels)), levels),
            grid.u0 + grid.step * vertices[:, 1],
            grid.v0 + grid.step * vertices[:, 2],
        ]
    )
    mesh = trimesh.Trimesh(geometry.to_physical(stack_mm), faces, process=True, validate=True)
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def _drop_specks(mesh, *, cell_volume: float):
    """Remove closed pieces smaller than a few grid cells: marching cubes turns a feature
    thinner than the grid (a spike of a contour on an end plane) into isolated blobs."""
    import trimesh

    parts = mesh.split(only_watertight=False)
    if len(parts) <= 1:
        return mesh, 0
    keep = [part for part in parts if abs(part.volume) >= 8 * cell_volume]
    if not keep:
        keep = [max(parts, key=lambda part: abs(part.volume))]
    return (trimesh.util.concatenate(keep) if len(keep) < len(parts) else mesh), len(parts) - len(keep)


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
