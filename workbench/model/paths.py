"""Muscle paths: where an action line runs at a posture, and its length.

An action line is an ordered list of attachments (origin, guides, insertion, seed §5.2.3).  Its
*path* at a posture is a polyline of :class:`PathPoint` -- each a material point fixed to one
bone (an attachment centroid, or a point where the path leaves or meets a wrapping surface) --
joined by straight segments or, between the two tangent points of a wrapping surface, by an arc
that moves rigidly with that surface's bone.

Why this shape: the virtual-work moment arm of a path is ``-dl/dq = -sum over straight segments
of u . (v_end - v_start)`` (``u`` the unit direction, ``v`` the velocities of the material points
the segment joins).  Arcs on a surface fixed to one bone contribute nothing, and by the envelope
theorem (the wrapped length is stationary in the tangent points' positions) treating tangent
points as fixed to the surface's bone is exact.  So a consumer -- the dynamics plugin with
Pinocchio's point Jacobians -- needs only the points' bones, their local positions and which
segments are straight.

Wrapping (:func:`cylinder_wrap`, :func:`sphere_wrap`): an action line names the wrapping surfaces
it wraps over (``ActionLine.wrap_surfaces``, each a cylinder or a sphere fixed to a bone, as
OpenSim's ``WrapCylinder`` and ``WrapSphere``).  For each, in that order, the segments of the
current path are tried as OpenSim's ``GeometryPath::applyWrapObjects`` does: the first segment the
surface *must* wrap (the straight segment cuts it) wins, else the one whose wrap lengthens the path
least; that segment becomes straight segment -- arc -- straight segment, the two tangent points
material points of the surface's bone.  Several surfaces on one line are applied once each, in
order (OpenSim iterates up to 8 passes when a path has more than one).

* Cylinder: when a segment wraps, and on which side, is OpenSim's ``WrapCylinder::wrapLine``
  (quadrant rules, both ends outside, not both tangent points beyond the ends).  The wrapped path
  is the exact geodesic, a helix (straight once the cylinder is unrolled); OpenSim places its
  tangent heights by a plane construction, refined only on paths with several wrap objects, so
  its length exceeds the geodesic to second order in that residual -- measured by the OpenSim
  cross-check in ``tests/test_wrapping.py``.
* Sphere (every side active): a segment that cuts it wraps along the great circle in the plane of
  the centre and the segment's ends, as OpenSim's ``WrapSphere`` (exact there too); in that
  plane's coordinates it is a cylinder's cross-section with no rise.
* Ellipsoids (OpenSim's ``WrapEllipsoid``, iterative) are not implemented.

What is hand-written and why: no Python library computes muscle wrapping over cylinders or
spheres with OpenSim's semantics (OpenSim's own is C++ behind a whole-model API), so the geometry
below -- 2-D tangents, the side rules and the unrolled-cylinder geodesic -- is written here.

Conventions: points are ``(x, y, z)`` millimetres; ``local`` in the geometric frame of ``bone``,
``position`` in ``O0`` at the posture; lengths mm.  A surface's own coordinates are those of its
``frame`` (cylinder axis z, centred at the origin; sphere centred at the origin).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.model.entities import Model, WrapSurface
from workbench.model.kinematics import Posture, inverse


@dataclass(frozen=True)
class PathPoint:
    """A material point of a path: its bone, position in the bone's frame and in ``O0`` (mm)."""

    bone: str
    local: np.ndarray
    position: np.ndarray
    #: the attachment's name, or ``None`` for a tangent point on a wrapping surface
    attachment: str | None = None
    #: the wrapping surface's name for a tangent point, else ``None``
    surface: str | None = None


@dataclass(frozen=True)
class Path:
    """The path of one action line: its points and, per segment between consecutive points,
    ``arcs[i]`` -- ``None`` for a straight segment, else the arc's length (mm) on a wrapping
    surface fixed to the bone of both its end points."""

    line: str
    points: list[PathPoint]
    arcs: list[float | None]

    @property
    def length_mm(self) -> float:
        return float(sum(self.segment_lengths()))

    def segment_lengths(self) -> list[float]:
        return [arc if arc is not None else float(np.linalg.norm(b.position - a.position))
                for a, b, arc in zip(self.points, self.points[1:], self.arcs)]

    def straight_segments(self):
        """``(start, end, unit direction)`` of every straight segment of non-zero length."""
        for a, b, arc in zip(self.points, self.points[1:], self.arcs):
            if arc is not None:
                continue
            span = b.position - a.position
            length = float(np.linalg.norm(span))
            if length > 0:
                yield a, b, span / length


# ----------------------------------------------------------------------------------------------
# wrapping over one cylinder (the cylinder's frame: axis z, centre at the origin, mm); every
# function takes a batch of segments (leading axis) so that a line's path at all the frames of
# a motion is one pass of array operations -- the single-segment functions are batches of one
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CylinderWrap:
    """How a straight segment wraps over a cylinder, in the cylinder's frame (mm): the tangent
    points where the path meets and leaves the surface, the helix's length between them, and
    whether the straight segment cut the cylinder (OpenSim's ``mandatoryWrap``)."""

    tangents: tuple[np.ndarray, np.ndarray]
    arc_mm: float
    mandatory: bool

    def length_mm(self, start, end) -> float:
        """The wrapped segment's length from ``start`` to ``end`` (mm, cylinder frame)."""
        first, last = self.tangents
        return float(np.linalg.norm(first - np.asarray(start)) + self.arc_mm + np.linalg.norm(np.asarray(end) - last))


@dataclass(frozen=True)
class Wraps:
    """How each of a batch of ``n`` straight segments wraps over one surface (its frame, mm):
    ``wraps`` whether it does (``(n,)``), the tangent points (``(n, 2, 3)``), the arcs' lengths
    (``(n,)``) and ``mandatory`` (``(n,)``, the segment cut the surface); meaningless where
    ``wraps`` is false."""

    wraps: np.ndarray
    tangents: np.ndarray
    arc_mm: np.ndarray
    mandatory: np.ndarray

    def lengths_mm(self, starts, ends) -> np.ndarray:
        """The wrapped segments' lengths from ``starts`` to ``ends`` (mm, ``(n,)``)."""
        return _norm(self.tangents[:, 0] - starts) + self.arc_mm + _norm(ends - self.tangents[:, 1])

    def first(self) -> CylinderWrap | None:
        """The first segment's wrap, ``None`` where it does not wrap."""
        if not self.wraps[0]:
            return None
        return CylinderWrap((self.tangents[0, 0], self.tangents[0, 1]), float(self.arc_mm[0]), bool(self.mandatory[0]))


_QUADRANT_AXES = {"+x": (0, 1), "-x": (0, -1), "+y": (1, 1), "-y": (1, -1)}
#: :func:`_wraps`'s verdicts: the segment must wrap (it cuts), may wrap (an active quadrant), does not
_MUST, _MAY, _NOT = 1, 0, -1


def _side(value) -> np.ndarray:
    """OpenSim's ``DSIGN``: +1 for zero and above, else -1."""
    return np.where(value >= 0, 1, -1)


# row-wise products of (n, 3) arrays: np.linalg.norm and np.cross cost 3-4x more at these sizes
def _dot(a, b) -> np.ndarray:
    return np.einsum("ni,ni->n", a, b)


def _norm(a) -> np.ndarray:
    return np.sqrt(_dot(a, a))


def _cross(a, b) -> np.ndarray:
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2], a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def _closest_to_axis(start, end) -> tuple[np.ndarray, np.ndarray]:
    """Parameter ``t`` (0 at ``start``, 1 at ``end``) and point of each segment's line nearest
    the z axis; ``t = nan`` where the line is parallel to the axis."""
    span = end - start
    across = _dot(span[:, :2], span[:, :2])
    parallel = across <= 1e-12 * np.maximum(1.0, _dot(span, span))
    t = np.where(parallel, np.nan, -_dot(start[:, :2], span[:, :2]) / np.where(parallel, 1.0, across))
    return t, np.where(parallel[:, None], start, start + t[:, None] * span)


def _tangent_angles(point, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Polar angle of each point about the axis and the half-angle ``acos(r / rho)`` (radians)
    between it and its two tangent points on the circle of ``radius`` (0 for a point inside)."""
    with np.errstate(divide="ignore"):
        ratio = radius / np.hypot(point[:, 0], point[:, 1])
    return np.arctan2(point[:, 1], point[:, 0]), np.arccos(np.minimum(ratio, 1.0))


def _wrap_angle(sense, angles1, angles2) -> np.ndarray:
    """Angle (radians, [0, 2 pi)) the path turns on the surface when it wraps with ``sense``
    (+1 anticlockwise about z) from the tangent point of the first end to that of the second."""
    (phi1, alpha1), (phi2, alpha2) = angles1, angles2
    return np.mod(sense * (phi2 - phi1) - alpha1 - alpha2, 2 * np.pi)


def _constrained_sense(axis: int, sign: int, angles1, angles2) -> np.ndarray:
    """The wrapping sense OpenSim picks on a cylinder with an active quadrant: the first end's
    tangent point on the active side decides, else the second's (``WrapCylinder::wrapLine``)."""
    def active(angle):
        return _side(np.cos(angle) if axis == 0 else np.sin(angle)) == sign

    (phi1, alpha1), (phi2, alpha2) = angles1, angles2
    first_plus, first_minus = active(phi1 + alpha1), active(phi1 - alpha1)
    # neither end has a tangent point on the active side: the shorter way round
    neither = np.where(np.cos((phi1 + alpha1) - (phi2 - alpha2)) < np.cos((phi1 - alpha1) - (phi2 + alpha2)), 1, -1)
    second = np.where(active(phi2 + alpha2), -1, np.where(first_plus | active(phi2 - alpha2), 1, neither))
    return np.where(first_plus != first_minus, np.where(first_plus, 1, -1), second)


def _wraps(start, end, radius: float, quadrant: str) -> np.ndarray:
    """OpenSim's decision for segments with both ends outside the cylinder: ``_MUST`` where the
    segment must wrap (it cuts the cylinder), ``_MAY`` where it wraps without cutting (an active
    quadrant it would pass on the wrong side of), ``_NOT`` where it does not wrap."""
    t, near = _closest_to_axis(start, end)
    with np.errstate(invalid="ignore"):
        cuts = (t > 0) & (t < 1) & (_dot(near[:, :2], near[:, :2]) < radius**2)
    if quadrant == "all":
        return np.where(cuts, _MUST, _NOT)
    axis, sign = _QUADRANT_AXES[quadrant]
    first, second = _side(start[:, axis]), _side(end[:, axis])
    crosses = (first != second) & (_side(near[:, axis]) != sign)
    # both ends on the inactive side: the path goes round the active side
    return np.where((first != sign) & (second != sign), _MAY, np.where(cuts, _MUST, np.where(crosses, _MAY, _NOT)))


def cylinder_wraps(starts, ends, radius_mm: float, length_mm: float, quadrant: str = "all") -> Wraps:
    """:func:`cylinder_wrap` of a batch of segments (``(n, 3)`` each)."""
    starts, ends = np.asarray(starts, float).reshape(-1, 3), np.asarray(ends, float).reshape(-1, 3)
    outside = np.minimum(np.hypot(starts[:, 0], starts[:, 1]), np.hypot(ends[:, 0], ends[:, 1])) >= radius_mm
    verdict = _wraps(starts, ends, radius_mm, quadrant)
    angles1, angles2 = _tangent_angles(starts, radius_mm), _tangent_angles(ends, radius_mm)
    if quadrant == "all":
        sense = np.where(_wrap_angle(1, angles1, angles2) <= _wrap_angle(-1, angles1, angles2), 1, -1)
    else:
        sense = _constrained_sense(*_QUADRANT_AXES[quadrant], angles1, angles2)
    return _geodesic(starts, ends, radius_mm, length_mm, sense, angles1, angles2, outside & (verdict != _NOT), verdict == _MUST)


def cylinder_wrap(start, end, radius_mm: float, length_mm: float, quadrant: str = "all") -> CylinderWrap | None:
    """The wrap of the straight segment ``start`` -> ``end`` (``(x, y, z)`` mm in the cylinder's
    frame) over a cylinder of ``radius_mm`` about the z axis, ``length_mm`` long and centred at
    the origin, or ``None`` where it does not wrap.

    When it wraps follows OpenSim's ``WrapCylinder``: never when an end lies inside the
    cylinder; with ``quadrant="all"`` when the segment cuts it; with an active quadrant (``"+x"``
    ... the side of the frame's x or y axis the path must stay on) also when the segment would
    pass the cylinder on the inactive side with its ends on both sides, and always when both ends
    lie on the inactive side; never when both tangent points lie beyond the cylinder's ends.
    The wrapped path is the geodesic: tangent points at the 2-D tangents of the circle, their
    heights where the straight line of the unrolled path crosses them, a helix between.
    """
    return cylinder_wraps(start, end, radius_mm, length_mm, quadrant).first()


def _geodesic(start, end, radius: float, length: float, sense, angles1, angles2, wraps, mandatory) -> Wraps:
    """Tangent points and helix of the wrap with ``sense``: unrolled, the path is one straight
    line over the horizontal run ``d1 + r theta + d2`` and the rise ``z2 - z1``; a wrap whose two
    tangent points both lie beyond the cylinder's ends is dropped."""
    (phi1, alpha1), (phi2, alpha2) = angles1, angles2
    theta = _wrap_angle(sense, angles1, angles2)
    first_run, last_run = (np.sqrt(np.maximum(_dot(p[:, :2], p[:, :2]) - radius**2, 0.0)) for p in (start, end))
    arc_run = radius * theta
    run = first_run + arc_run + last_run
    rise = end[:, 2] - start[:, 2]
    along = np.where(run > 0, run, 1.0)
    heights = (np.where(run > 0, start[:, 2] + rise * first_run / along, start[:, 2]),
               np.where(run > 0, start[:, 2] + rise * (first_run + arc_run) / along, end[:, 2]))
    within = (np.abs(heights[0]) <= length / 2) | (np.abs(heights[1]) <= length / 2)
    angles = (phi1 + sense * alpha1, phi2 - sense * alpha2)
    tangents = np.stack([np.stack([radius * np.cos(a), radius * np.sin(a), h], axis=1) for a, h in zip(angles, heights)], axis=1)
    return Wraps(wraps & within, tangents, np.hypot(arc_run, heights[1] - heights[0]), mandatory)


def sphere_wraps(starts, ends, radius_mm: float) -> Wraps:
    """:func:`sphere_wrap` of a batch of segments (``(n, 3)`` each)."""
    starts, ends = np.asarray(starts, float).reshape(-1, 3), np.asarray(ends, float).reshape(-1, 3)
    normal = _cross(starts, ends)
    # a line through the centre: any great circle
    through = _norm(normal) < 1e-12 * np.maximum(1.0, _dot(starts, starts))
    helper = np.where((np.abs(starts[:, 0]) < 0.9 * _norm(starts))[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    normal = np.where(through[:, None], _cross(starts, helper), normal)
    x = starts / _norm(starts)[:, None]
    z = normal / _norm(normal)[:, None]
    basis = np.stack([x, _cross(z, x), z], axis=2)  # columns: in-plane x, y; the plane's normal as the cylinder's axis
    wraps = cylinder_wraps(np.einsum("nij,ni->nj", basis, starts), np.einsum("nij,ni->nj", basis, ends), radius_mm, 4 * radius_mm, "all")
    return Wraps(wraps.wraps, np.einsum("nij,nkj->nki", basis, wraps.tangents), wraps.arc_mm, wraps.mandatory)


def sphere_wrap(start, end, radius_mm: float) -> CylinderWrap | None:
    """The wrap of ``start`` -> ``end`` (mm, the sphere's frame, centred at the origin) over a
    sphere of ``radius_mm``, or ``None`` where the segment does not cut it (OpenSim's
    ``WrapSphere`` with every side active): the great circle in the plane of the centre and the
    two ends, i.e. :func:`cylinder_wrap` in that plane's coordinates."""
    return sphere_wraps(start, end, radius_mm).first()


def surface_wraps(surface: WrapSurface, starts, ends) -> Wraps:
    """The wraps of a batch of segments (``(n, 3)`` mm each, in ``surface``'s frame) over ``surface``."""
    if surface.type == "sphere":
        return sphere_wraps(starts, ends, surface.radius_mm)
    return cylinder_wraps(starts, ends, surface.radius_mm, surface.length_mm, surface.quadrant)


def surface_wrap(surface: WrapSurface, start, end) -> CylinderWrap | None:
    """The wrap of a segment (mm, in ``surface``'s frame) over ``surface``, or ``None``."""
    return surface_wraps(surface, start, end).first()


# ----------------------------------------------------------------------------------------------
# paths
# ----------------------------------------------------------------------------------------------
#: kinds of a :class:`LinePaths` segment: a straight segment, an arc on a wrapping surface, or
#: one collapsed to a point (a slot for tangent points where that frame's path does not wrap)
STRAIGHT, ARC, COLLAPSED = 0, 1, 2


def _transform(frames, points) -> np.ndarray:
    """``(n, 3)`` points moved by ``(n, 4, 4)`` frames (or one frame)."""
    frames = np.asarray(frames, float)
    return (frames[..., :3, :3] @ np.asarray(points, float)[..., None])[..., 0] + frames[..., :3, 3]


@dataclass(frozen=True)
class LinePaths:
    """The paths of ``k`` action lines of one structure (:func:`line_groups`) at ``n`` postures:
    ``k n`` rows, line by line (row ``i n + j``: line ``i`` at posture ``j``), on one layout of
    ``m`` point slots.  Per row and slot the point's bone (an index into ``bones``), its position
    in the bone's frame and in ``O0`` (mm); ``labels[i]`` line ``i``'s slots' attachment and
    surface names; per row and segment between consecutive slots its kind (:data:`STRAIGHT`,
    :data:`ARC`, :data:`COLLAPSED`) and arc length (mm, 0 unless an arc).  Where a posture's path
    does not wrap over a surface, its two tangent slots are copies of the segment's first point
    joined by collapsed segments, so the path keeps its shape without them."""

    lines: list[str]
    bones: list[str]
    bone: np.ndarray
    local: np.ndarray
    position: np.ndarray
    labels: list[list[tuple[str | None, str | None]]]
    kinds: np.ndarray
    arcs: np.ndarray

    def lengths_mm(self) -> np.ndarray:
        """The path length of each row (mm, ``(k n,)``)."""
        spans = np.linalg.norm(np.diff(self.position, axis=1), axis=2)
        return np.where(self.kinds == STRAIGHT, spans, 0.0).sum(axis=1) + self.arcs.sum(axis=1)

    def path(self, posture: int, line: int = 0) -> Path:
        """Line ``line``'s path at posture ``posture``, without the collapsed slots."""
        row = line * (len(self.kinds) // len(self.lines)) + posture

        def point(slot):
            attachment, surface = self.labels[line][slot]
            return PathPoint(self.bones[self.bone[row, slot]], self.local[row, slot], self.position[row, slot], attachment, surface)

        points, arcs = [point(0)], []
        for segment, kind in enumerate(self.kinds[row]):
            if kind != COLLAPSED:
                points.append(point(segment + 1))
                arcs.append(float(self.arcs[row, segment]) if kind == ARC else None)
        return Path(self.lines[line], points, arcs)


def _wrap_over(surface: WrapSurface, frames: dict[str, np.ndarray], paths: LinePaths) -> LinePaths:
    """``paths`` with, in each row, the segment ``surface`` wraps (OpenSim's choice: the first
    it must wrap, else the least lengthening) replaced by tangent point, helix, tangent point."""
    surface_frame = np.asarray(surface.frame, float)
    bone_frames = np.tile(frames[surface.bone], (len(paths.lines), 1, 1))
    to_surface = inverse(bone_frames @ surface_frame)
    count, segments = paths.kinds.shape
    chosen, best_change, settled = np.full(count, -1), np.full(count, np.inf), np.zeros(count, bool)
    # every segment's wrap in one call (segment-major rows), then OpenSim's choice segment by segment
    ends = np.swapaxes(_transform(to_surface[:, None], paths.position), 0, 1)
    starts, ends = ends[:-1].reshape(-1, 3), ends[1:].reshape(-1, 3)
    every = surface_wraps(surface, starts, ends)
    wraps = {}
    for index in range(segments):
        candidate = paths.kinds[:, index] == STRAIGHT
        if not candidate.any():
            continue
        rows = slice(index * count, (index + 1) * count)
        start, end = starts[rows], ends[rows]
        wraps[index] = wrap = Wraps(every.wraps[rows], every.tangents[rows], every.arc_mm[rows], every.mandatory[rows])
        change = wrap.lengths_mm(start, end) - _norm(end - start)
        wrapping = candidate & wrap.wraps & ~settled
        better = wrapping & (wrap.mandatory | (change < best_change))
        chosen[better], best_change[better] = index, change[better]
        settled |= wrapping & wrap.mandatory
    if (chosen < 0).all():
        return paths
    # every segment i becomes i -> tangent -> tangent -> i + 1: slot 3 i is the old point i
    bone, local, position = (np.concatenate([np.repeat(a[:, :-1], 3, axis=1), a[:, -1:]], axis=1)
                             for a in (paths.bone, paths.local, paths.position))
    kinds = np.repeat(paths.kinds, 3, axis=1)
    kinds[:, 0::3] = kinds[:, 1::3] = COLLAPSED
    arcs = np.zeros_like(kinds, dtype=float)
    arcs[:, 2::3] = paths.arcs
    surface_bone = paths.bones.index(surface.bone)
    for index, wrap in wraps.items():
        rows = np.flatnonzero(chosen == index)
        if not rows.size:
            continue
        for offset in (1, 2):
            local[rows, 3 * index + offset] = _transform(surface_frame, wrap.tangents[rows, offset - 1])
            position[rows, 3 * index + offset] = _transform(bone_frames[rows], local[rows, 3 * index + offset])
            bone[rows, 3 * index + offset] = surface_bone
        kinds[rows, 3 * index:3 * index + 3] = (STRAIGHT, ARC, STRAIGHT)
        arcs[rows, 3 * index + 1], arcs[rows, 3 * index + 2] = wrap.arc_mm[rows], 0.0
    tangent_labels = [(None, surface.name)] * 2
    labels = [[label for slot in line[:-1] for label in (slot, *tangent_labels)] + line[-1:] for line in paths.labels]
    return LinePaths(paths.lines, paths.bones, bone, local, position, labels, kinds, arcs)


def line_groups(model: Model, names: list[str]) -> list[list[str]]:
    """``names`` grouped by structure -- the number of attachments and the wrapping surfaces in
    order -- each group one call of :func:`line_paths`."""
    groups: dict[tuple, list[str]] = {}
    for name in names:
        line = model.action_line(name)
        groups.setdefault((len(line.attachments), tuple(line.wrap_surfaces)), []).append(name)
    return list(groups.values())


def line_paths(model: Model, frames: dict[str, np.ndarray], names: list[str]) -> LinePaths:
    """The paths of the action lines ``names`` (one structure, :func:`line_groups`) at ``n``
    postures at once: ``frames`` every bone's geometric frames in ``O0`` (``(n, 4, 4)``, mm);
    straight segments through the attachment centroids (seed eq. 5.4), wrapped over the lines'
    wrapping surfaces in order."""
    lines = [model.action_line(name) for name in names]
    if len({(len(line.attachments), tuple(line.wrap_surfaces)) for line in lines}) != 1:
        raise ValueError(f"line_paths: {', '.join(names)} differ in attachments or wrapping surfaces")
    attachments = [[model.attachment(name) for name in line.attachments] for line in lines]
    bones = list(frames)
    count = len(next(iter(frames.values())))
    centroids = np.array([[a.centroid for a in line] for line in attachments], float)
    local = np.repeat(centroids, count, axis=0)
    # every line's every attachment at every posture in one product: (lines, slots, n, 3)
    placed = _transform(np.stack([[frames[a.bone] for a in line] for line in attachments]), centroids[:, :, None])
    position = np.swapaxes(placed, 1, 2).reshape(len(lines) * count, -1, 3)
    bone = np.repeat([[bones.index(a.bone) for a in line] for line in attachments], count, axis=0)
    segments = (len(position), local.shape[1] - 1)
    paths = LinePaths([line.name for line in lines], bones, bone, local, position, [[(a.name, None) for a in line] for line in attachments],
                      np.full(segments, STRAIGHT), np.zeros(segments))
    for name in lines[0].wrap_surfaces:
        paths = _wrap_over(model.wrap_surface(name), frames, paths)
    return paths


def line_path(model: Model, posture: Posture, line_name: str) -> Path:
    """The path of action line ``line_name`` at ``posture`` (from
    :func:`workbench.model.kinematics.forward_kinematics`): :func:`line_paths` at one posture."""
    return line_paths(model, {bone: frame[None] for bone, frame in posture.bones.items()}, [line_name]).path(0)


def path_polyline(model: Model, posture: Posture, path: Path, *, step_mm: float = 2.0) -> np.ndarray:
    """``(N, 3)`` points (mm, ``O0``) along ``path``: its points, with every arc sampled about
    every ``step_mm`` on its surface (a helix on a cylinder, a great circle on a sphere) -- what a
    3-D view draws."""
    out = [path.points[0].position]
    for previous, a, b, arc in zip([None, *path.points], path.points, path.points[1:], path.arcs):
        if arc is not None:
            out.extend(_arc_points(model.wrap_surface(a.surface), posture, previous, a, b, arc, step_mm))
        out.append(b.position)
    return np.asarray(out)


def _arc_points(surface: WrapSurface, posture: Posture, previous: PathPoint, a: PathPoint, b: PathPoint, arc: float, step_mm: float):
    """Points strictly between the tangent points ``a`` and ``b``, turning the way the path
    arrives at ``a`` from ``previous``."""
    from scipy.spatial.transform import Rotation

    frame = posture.bones[surface.bone] @ np.asarray(surface.frame, float)
    to_surface = inverse(frame)
    start, end, before = (_transform(to_surface, p.position) for p in (a, b, previous))
    rise = end[2] - start[2] if surface.type == "cylinder" else 0.0
    if surface.type == "cylinder":
        axis = np.array([0.0, 0.0, 1.0]) * np.sign(np.cross(start, start - before)[2])
        base = start * [1.0, 1.0, 0.0]
    else:
        axis, base = np.cross(start, start - before), start
        axis = axis / np.linalg.norm(axis)
    turn = np.sqrt(max(arc**2 - rise**2, 0.0)) / surface.radius_mm
    count = max(int(arc / step_mm), 1)
    for t in np.arange(1, count) / count:
        point = Rotation.from_rotvec(t * turn * axis).apply(base) + [0.0, 0.0, start[2] * (surface.type == "cylinder") + t * rise]
        yield _transform(frame, point)


def line_lengths(model: Model, posture: Posture) -> dict[str, float]:
    """Every action line's path length (mm) at ``posture``."""
    return {line.name: line_path(model, posture, line.name).length_mm for line in model.action_lines}
