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
# wrapping over one cylinder (the cylinder's frame: axis z, centre at the origin, mm)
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


_QUADRANT_AXES = {"+x": (0, 1), "-x": (0, -1), "+y": (1, 1), "-y": (1, -1)}


def _side(value: float) -> int:
    """OpenSim's ``DSIGN``: +1 for zero and above, else -1."""
    return 1 if value >= 0 else -1


def _closest_to_axis(start, end) -> tuple[float, np.ndarray]:
    """Parameter ``t`` (0 at ``start``, 1 at ``end``) and point of the segment's line nearest the
    z axis; ``t = nan`` when the line is parallel to the axis."""
    span = end - start
    across = float(span[:2] @ span[:2])
    if across <= 1e-12 * max(1.0, float(span @ span)):
        return float("nan"), start
    t = -float(start[:2] @ span[:2]) / across
    return t, start + t * span


def _tangent_angles(point, radius: float) -> tuple[float, float]:
    """Polar angle of ``point`` about the axis and the half-angle ``acos(r / rho)`` (radians)
    between it and its two tangent points on the circle of ``radius``."""
    return float(np.arctan2(point[1], point[0])), float(np.arccos(radius / np.hypot(point[0], point[1])))


def _wrap_angle(sense: int, angles1, angles2) -> float:
    """Angle (radians, [0, 2 pi)) the path turns on the surface when it wraps with ``sense``
    (+1 anticlockwise about z) from the tangent point of the first end to that of the second."""
    (phi1, alpha1), (phi2, alpha2) = angles1, angles2
    return float(np.mod(sense * (phi2 - phi1) - alpha1 - alpha2, 2 * np.pi))


def _constrained_sense(axis: int, sign: int, angles1, angles2) -> int:
    """The wrapping sense OpenSim picks on a cylinder with an active quadrant: the first end's
    tangent point on the active side decides, else the second's (``WrapCylinder::wrapLine``)."""
    def active(angle):
        return _side((np.cos(angle), np.sin(angle))[axis]) == sign

    (phi1, alpha1), (phi2, alpha2) = angles1, angles2
    first_plus, first_minus = active(phi1 + alpha1), active(phi1 - alpha1)
    if first_plus != first_minus:
        return 1 if first_plus else -1
    if active(phi2 + alpha2):
        return -1
    if first_plus or active(phi2 - alpha2):
        return 1
    plus = np.cos((phi1 + alpha1) - (phi2 - alpha2))  # neither end has a tangent point on the active side
    minus = np.cos((phi1 - alpha1) - (phi2 + alpha2))
    return 1 if plus < minus else -1


def _wraps(start, end, radius: float, quadrant: str) -> bool | None:
    """OpenSim's decision for a segment with both ends outside the cylinder: ``True`` when the
    segment must wrap (it cuts the cylinder), ``False`` when it wraps without cutting (an active
    quadrant it would pass on the wrong side of), ``None`` when it does not wrap."""
    t, near = _closest_to_axis(start, end)
    cuts = bool(0 < t < 1 and near[:2] @ near[:2] < radius**2)
    if quadrant == "all":
        return True if cuts else None
    axis, sign = _QUADRANT_AXES[quadrant]
    ends = _side(start[axis]), _side(end[axis])
    if sign not in ends:
        return False  # both ends on the inactive side: the path goes round the active side
    if cuts:
        return True
    return False if ends[0] != ends[1] and _side(near[axis]) != sign else None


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
    start, end = np.asarray(start, float), np.asarray(end, float)
    if min(np.hypot(*start[:2]), np.hypot(*end[:2])) < radius_mm:
        return None
    mandatory = _wraps(start, end, radius_mm, quadrant)
    if mandatory is None:
        return None
    angles1, angles2 = _tangent_angles(start, radius_mm), _tangent_angles(end, radius_mm)
    if quadrant == "all":
        sense = min((1, -1), key=lambda s: _wrap_angle(s, angles1, angles2))
    else:
        sense = _constrained_sense(*_QUADRANT_AXES[quadrant], angles1, angles2)
    return _geodesic(start, end, radius_mm, length_mm, sense, angles1, angles2, mandatory)


def _geodesic(start, end, radius: float, length: float, sense: int, angles1, angles2, mandatory: bool) -> CylinderWrap | None:
    """Tangent points and helix of the wrap with ``sense``: unrolled, the path is one straight
    line over the horizontal run ``d1 + r theta + d2`` and the rise ``z2 - z1``."""
    (phi1, alpha1), (phi2, alpha2) = angles1, angles2
    theta = _wrap_angle(sense, angles1, angles2)
    runs = [np.sqrt(max(float(p[:2] @ p[:2]) - radius**2, 0.0)) for p in (start, end)]
    arc_run = radius * theta
    run = runs[0] + arc_run + runs[1]
    rise = end[2] - start[2]
    heights = (start[2] + rise * runs[0] / run, start[2] + rise * (runs[0] + arc_run) / run) if run > 0 else (start[2], end[2])
    if all(abs(h) > length / 2 for h in heights):
        return None
    angles = (phi1 + sense * alpha1, phi2 - sense * alpha2)
    tangents = tuple(np.array([radius * np.cos(a), radius * np.sin(a), h]) for a, h in zip(angles, heights))
    return CylinderWrap(tangents, float(np.hypot(arc_run, heights[1] - heights[0])), mandatory)


def sphere_wrap(start, end, radius_mm: float) -> CylinderWrap | None:
    """The wrap of ``start`` -> ``end`` (mm, the sphere's frame, centred at the origin) over a
    sphere of ``radius_mm``, or ``None`` where the segment does not cut it (OpenSim's
    ``WrapSphere`` with every side active): the great circle in the plane of the centre and the
    two ends, i.e. :func:`cylinder_wrap` in that plane's coordinates."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    normal = np.cross(start, end)
    if np.linalg.norm(normal) < 1e-12 * max(1.0, float(start @ start)):  # the line runs through the centre: any great circle
        normal = np.cross(start, [1.0, 0.0, 0.0] if abs(start[0]) < 0.9 * np.linalg.norm(start) else [0.0, 1.0, 0.0])
    x = start / np.linalg.norm(start)
    z = normal / np.linalg.norm(normal)
    basis = np.column_stack([x, np.cross(z, x), z])  # in-plane x, y; the plane's normal as the cylinder's axis
    wrap = cylinder_wrap(basis.T @ start, basis.T @ end, radius_mm, 4 * radius_mm, "all")
    if wrap is None:
        return None
    return CylinderWrap(tuple(basis @ t for t in wrap.tangents), wrap.arc_mm, wrap.mandatory)


def surface_wrap(surface: WrapSurface, start, end) -> CylinderWrap | None:
    """The wrap of a segment (mm, in ``surface``'s frame) over ``surface``, or ``None``."""
    if surface.type == "sphere":
        return sphere_wrap(start, end, surface.radius_mm)
    return cylinder_wrap(start, end, surface.radius_mm, surface.length_mm, surface.quadrant)


# ----------------------------------------------------------------------------------------------
# paths
# ----------------------------------------------------------------------------------------------
def _material_point(posture: Posture, bone: str, local, attachment: str | None = None, surface: str | None = None) -> PathPoint:
    local = np.asarray(local, dtype=float)
    return PathPoint(bone, local, (posture.bones[bone] @ np.append(local, 1.0))[:3], attachment, surface)


def _apply(frame, point) -> np.ndarray:
    return (frame @ np.append(point, 1.0))[:3]


def _wrap_over(surface: WrapSurface, posture: Posture, points: list[PathPoint], arcs: list) -> tuple[list, list]:
    """``points`` and ``arcs`` with the segment ``surface`` wraps (OpenSim's choice: the first
    it must wrap, else the least lengthening) replaced by tangent point, helix, tangent point."""
    to_surface = inverse(posture.bones[surface.bone] @ np.asarray(surface.frame, float))
    best, best_change = None, np.inf
    for index, (a, b, arc) in enumerate(zip(points, points[1:], arcs)):
        if arc is not None:
            continue
        start, end = _apply(to_surface, a.position), _apply(to_surface, b.position)
        wrap = surface_wrap(surface, start, end)
        if wrap is None:
            continue
        change = wrap.length_mm(start, end) - float(np.linalg.norm(end - start))
        if wrap.mandatory or change < best_change:
            best, best_change = (index, wrap), change
        if wrap.mandatory:
            break
    if best is None:
        return points, arcs
    index, wrap = best
    frame = np.asarray(surface.frame, float)
    tangents = [_material_point(posture, surface.bone, _apply(frame, t), surface=surface.name) for t in wrap.tangents]
    return points[:index + 1] + tangents + points[index + 1:], arcs[:index] + [None, wrap.arc_mm, None] + arcs[index + 1:]


def line_path(model: Model, posture: Posture, line_name: str) -> Path:
    """The path of action line ``line_name`` at ``posture`` (from
    :func:`workbench.model.kinematics.forward_kinematics`): straight segments through the
    attachment centroids (seed eq. 5.4), wrapped over the line's wrapping surfaces in order."""
    line = model.action_line(line_name)
    points = [_material_point(posture, a.bone, a.centroid, a.name) for a in map(model.attachment, line.attachments)]
    arcs: list[float | None] = [None] * (len(points) - 1)
    for name in line.wrap_surfaces:
        points, arcs = _wrap_over(model.wrap_surface(name), posture, points, arcs)
    return Path(line.name, points, arcs)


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
    start, end, before = (_apply(to_surface, p.position) for p in (a, b, previous))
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
        yield _apply(frame, point)


def line_lengths(model: Model, posture: Posture) -> dict[str, float]:
    """Every action line's path length (mm) at ``posture``."""
    return {line.name: line_path(model, posture, line.name).length_mm for line in model.action_lines}
