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

Wrapping (:func:`cylinder_wrap`, :func:`sphere_wrap`, :func:`ellipsoid_wrap`): an action line
names the wrapping surfaces it wraps over (``ActionLine.wrap_surfaces``, each a cylinder, a sphere
or an ellipsoid fixed to a bone, as OpenSim's ``WrapCylinder``, ``WrapSphere`` and
``WrapEllipsoid``).  For each, in that order, the segments of the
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
* Ellipsoid (every side active): a segment that cuts it wraps, as OpenSim's ``WrapEllipsoid``
  decides.  The path is the shortest one outside the ellipsoid -- straight to a tangent point, a
  geodesic of the surface, straight from a second tangent point -- which has no closed form.  It
  is found by shooting (:func:`_ellipsoid_shoot`): the first tangent point is one angle along the
  circle where the cone of tangents from the start touches the surface (a circle of the unit
  sphere in coordinates scaled by the semi-axes), the geodesic leaving it along the straight
  part is integrated (SciPy's DOP853, relative tolerance 1e-12) with its variational equation
  for its length ``s``, and Newton's method solves for (angle, ``s``) so that the line from its
  end to the segment's end is tangent there (residuals < 1e-12).  Tangent, geodesic, tangent
  joined smoothly is a critical point of the length, so the envelope-theorem moment arms hold to
  the shooting's convergence (measured ~1e-9 relative; ``tests/test_wrapping_ellipsoid.py``).
  Newton starts from the planar wraps of a fan of half-planes through the segment (each a
  feasible path: the ellipse the plane cuts, its 2-D tangents and arc), one start per local
  minimum -- a way round -- keeping the shortest geodesic that is no longer than its planar
  start (for a sphere the first is its great circle, which meets the lower bound of every path,
  the smallest semi-axis times the scaled sphere's wrap, and ends the search).  The arc is stored as its length like
  the others; :func:`path_polyline` re-integrates the geodesic from the first tangent point along
  the incoming straight part's direction.  Each wrapping segment is one shooting (about 20-60 ms),
  a loop over the wrapping rows inside the batched :func:`line_paths`.  OpenSim's own
  ``WrapEllipsoid`` is a planar curve of an approximate construction: its lengths differ from
  these by -0.002 to +0.05 mm on the test model.

What is hand-written and why: no Python library computes muscle wrapping over cylinders,
spheres or ellipsoids with OpenSim's semantics (OpenSim's own is C++ behind a whole-model API),
so the geometry below -- 2-D tangents, the side rules, the unrolled-cylinder geodesic, the
ellipsoid's geodesic equation, its variational equation and the shooting -- is written here;
SciPy integrates the ellipsoid's geodesics (``solve_ivp``) and nothing else is borrowed: geodesy's
Python libraries (GeographicLib's ``geographiclib``) solve geodesics between given points of an
ellipsoid of revolution, not a triaxial one's and not a wrap's tangency conditions.

Conventions: points are ``(x, y, z)`` millimetres; ``local`` in the geometric frame of ``bone``,
``position`` in ``O0`` at the posture; lengths mm.  A surface's own coordinates are those of its
``frame`` (cylinder axis z, centred at the origin; sphere and ellipsoid centred at the origin,
the ellipsoid's semi-axes along x, y, z).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.errors import WorkbenchError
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


# ----------------------------------------------------------------------------------------------
# wrapping over one ellipsoid (its frame: semi-axes along x, y, z, centred at the origin, mm)
# ----------------------------------------------------------------------------------------------
#: the shooting's convergence: residuals (sines of the angles by which the last straight part
#: misses tangency) below this are converged; the length is stationary to second order in them
ELLIPSOID_TOLERANCE = 1e-12
#: the geodesic integration's relative and absolute (in units of the largest semi-axis) tolerance
_GEODESIC_RTOL = 1e-12


def _geodesic_rate(_s, state, inverse_squares):
    """The geodesic equation on ``x^T A x = 1`` (``A = diag(inverse_squares)``) by arc length:
    ``x'' = -(x'^T A x') / |A x|^2 A x`` -- the surface's normal curvature along ``x'`` and nothing
    tangential."""
    x, v = state[:3], state[3:]
    normal = inverse_squares * x
    return np.concatenate([v, -(v @ (inverse_squares * v)) / (normal @ normal) * normal])


def ellipsoid_geodesic(point, direction, length_mm: float, semi_axes_mm, samples=None) -> tuple[np.ndarray, np.ndarray]:
    """The geodesic of an ellipsoid leaving ``point`` along ``direction`` for ``length_mm``.

    Parameters
    ----------
    point, direction : (3,) array_like
        A point on the ellipsoid and a tangent direction there (normalised here), in the
        ellipsoid's frame (mm; semi-axes along x, y, z, centred at the origin).
    length_mm : float
        Arc length to follow (mm, >= 0).
    semi_axes_mm : (3,) array_like
        The semi-axes (mm).
    samples : array_like of float, optional
        Arc lengths (mm, within ``[0, length_mm]``) at which to return points as well.

    Returns
    -------
    end : (6,) ndarray
        The end point (mm) and unit tangent there, both in the ellipsoid's frame.
    points : (len(samples), 3) ndarray
        The geodesic's points at ``samples`` (empty without them).

    Notes
    -----
    Integrated by SciPy's DOP853 to relative tolerance :data:`_GEODESIC_RTOL`; the end point is
    moved back onto the surface along its radius (a drift of that order).
    """
    from scipy.integrate import solve_ivp

    semi_axes = np.asarray(semi_axes_mm, float)
    inverse_squares = 1.0 / semi_axes**2
    direction = np.asarray(direction, float)
    state = np.concatenate([np.asarray(point, float), direction / np.linalg.norm(direction)])
    if length_mm <= 0:
        return state, np.repeat(state[None, :3], 0 if samples is None else len(samples), axis=0)
    evaluate = np.zeros(0) if samples is None else np.clip(np.asarray(samples, float), 0.0, length_mm)
    last = len(evaluate) and evaluate[-1] == length_mm  # t_eval must increase strictly
    solution = solve_ivp(_geodesic_rate, (0.0, length_mm), state, method="DOP853", rtol=_GEODESIC_RTOL,
                         atol=_GEODESIC_RTOL * semi_axes.max(), t_eval=evaluate if last else np.append(evaluate, length_mm),
                         args=(inverse_squares,))
    end = solution.y[:, -1].copy()
    end[:3] /= np.sqrt(end[:3] @ (inverse_squares * end[:3]))
    return end, solution.y[:3].T if last else solution.y[:3, :-1].T


def _geodesic_variation(_s, state, inverse_squares):
    """:func:`_geodesic_rate` with its linearisation: ``state`` the point, direction and one
    variation of both (12); the variation obeys the geodesic equation's Jacobian (Jacobi's
    equation written in the ambient coordinates).  Scalar arithmetic: at this size 4-5x faster
    than NumPy's small-array calls."""
    x0, x1, x2, v0, v1, v2, dx0, dx1, dx2, dv0, dv1, dv2 = state.tolist()
    a0, a1, a2 = inverse_squares
    n0, n1, n2 = a0 * x0, a1 * x1, a2 * x2
    c0, c1, c2 = a0 * v0, a1 * v1, a2 * v2
    squared = n0 * n0 + n1 * n1 + n2 * n2
    k = (v0 * c0 + v1 * c1 + v2 * c2) / squared
    # the acceleration -k A x and its derivatives in x and v
    dk = (2 * (c0 * dv0 + c1 * dv1 + c2 * dv2) - 2 * k * (n0 * a0 * dx0 + n1 * a1 * dx1 + n2 * a2 * dx2)) / squared
    return np.array([v0, v1, v2, -k * n0, -k * n1, -k * n2, dv0, dv1, dv2,
                     -k * a0 * dx0 - dk * n0, -k * a1 * dx1 - dk * n1, -k * a2 * dx2 - dk * n2])


def _ellipsoid_shoot(start, end, semi_axes, guess_first, guess_arc) -> tuple[np.ndarray, np.ndarray, float, float] | None:
    """The shortest path's tangent points and geodesic between them, by shooting.

    The path leaves ``start`` on a straight line that touches the ellipsoid at ``T1``; ``T1``
    lies on the circle where the cone of tangents from ``start`` touches it (in the scaled
    coordinates ``u = x / semi_axes`` the unit sphere's circle ``u . u_start = 1``), one angle
    ``phi`` along it.  The geodesic leaving ``T1`` along the straight line's direction, followed
    for ``s``, ends at ``T2``; the two unknowns ``(phi, s)`` solve the two conditions that the
    line from ``T2`` to ``end`` lies in the tangent plane at ``T2`` and along the geodesic's
    direction there.  Then the path -- straight, geodesic, straight, each joined tangentially --
    is a critical point of the length (the first variation of a geodesic with tangent ends
    vanishes), which is what the envelope-theorem moment arms need.  Newton's method, damped,
    with the Jacobian from the geodesic's variational equation integrated alongside (one
    integration per iteration), converged to residuals below :data:`ELLIPSOID_TOLERANCE`.
    Returns ``(T1, T2, s, worst residual)`` or ``None`` where it finds no forward solution."""
    from scipy.integrate import solve_ivp

    inverse_squares = 1.0 / semi_axes**2
    squares_tuple = tuple(inverse_squares.tolist())
    scale = float(semi_axes.max())
    scaled = start / semi_axes
    distance2 = scaled @ scaled
    centre, radius = scaled / distance2, np.sqrt(max(1.0 - 1.0 / distance2, 0.0))
    first_axis = guess_first / semi_axes - centre
    first_axis -= (first_axis @ scaled) / distance2 * scaled
    first_axis /= np.linalg.norm(first_axis)
    second_axis = np.cross(scaled, first_axis)
    second_axis /= np.linalg.norm(second_axis)

    e0, e1, e2 = end.tolist()
    a0, a1, a2 = squares_tuple

    def residual(state):
        """Sines of the angles by which ``end`` misses the tangent plane and the geodesic's
        heading at the state's point (scalar arithmetic: called 13 times an iteration)."""
        x0, x1, x2, h0, h1, h2 = state[:6].tolist()
        n0, n1, n2 = a0 * x0, a1 * x1, a2 * x2
        t0, t1, t2 = e0 - x0, e1 - x1, e2 - x2
        scale_ = 1.0 / (np.sqrt(n0 * n0 + n1 * n1 + n2 * n2) * np.sqrt(t0 * t0 + t1 * t1 + t2 * t2))
        return np.array([(t0 * n0 + t1 * n1 + t2 * n2) * scale_,
                         (t0 * (n1 * h2 - n2 * h1) + t1 * (n2 * h0 - n0 * h2) + t2 * (n0 * h1 - n1 * h0)) * scale_])

    def shoot(phi, arc, rtol):
        """The residual, its Jacobian in (phi, arc / scale), the tangent point and the end state."""
        turn = np.cos(phi) * first_axis + np.sin(phi) * second_axis
        first = semi_axes * (centre + radius * turn)
        d_first = semi_axes * radius * (np.cos(phi) * second_axis - np.sin(phi) * first_axis)
        line = first - start
        heading = line / np.linalg.norm(line)
        d_heading = (d_first - heading * (heading @ d_first)) / np.linalg.norm(line)
        state = np.concatenate([first, heading, d_first, d_heading])
        if arc != 0:
            solution = solve_ivp(_geodesic_variation, (0.0, arc), state, method="DOP853", rtol=rtol, atol=rtol * scale, args=(squares_tuple,))
            state = solution.y[:, -1]
        value = residual(state)
        # d residual / d state by central differences (a cheap function), then the chain rule
        step = 1e-7
        by_state = np.stack([(residual(state[:6] + step * e) - residual(state[:6] - step * e)) / (2 * step) for e in np.eye(6)], axis=1)
        rate = _geodesic_rate(0.0, state[:6], inverse_squares)
        jacobian = np.stack([by_state @ state[6:], scale * (by_state @ rate)], axis=1)
        return value, jacobian, first, state[:6]

    # integrated loosely until Newton is close, then to :data:`_GEODESIC_RTOL`
    phi, arc, rtol = 0.0, float(guess_arc), 1e-8
    value, jacobian, first, state = shoot(phi, arc, rtol)
    for _ in range(40):
        if rtol > _GEODESIC_RTOL and np.abs(value).max() < 1e-5:
            rtol = _GEODESIC_RTOL
            value, jacobian, first, state = shoot(phi, arc, rtol)
        if np.abs(value).max() < ELLIPSOID_TOLERANCE and rtol == _GEODESIC_RTOL:
            break
        try:
            step = np.linalg.solve(jacobian, -value)
        except np.linalg.LinAlgError:
            return None
        step *= min(1.0, 0.5 / max(np.abs(step).max(), 1e-300))  # at most half a radian / half the largest semi-axis
        for _ in range(30):  # halve the step until the residual drops
            trial = shoot(phi + step[0], arc + step[1] * scale, rtol)
            if np.abs(trial[0]).max() < np.abs(value).max() or np.abs(step).max() < 1e-14:
                break
            step /= 2
        phi, arc = phi + step[0], arc + step[1] * scale
        value, jacobian, first, state = trial
    point, heading = state[:3], state[3:]
    point = point / np.sqrt(point @ (inverse_squares * point))
    if arc < -1e-9 * scale or (end - point) @ heading <= 0 or np.abs(value).max() > 1e-9:
        return None
    return first, point, max(arc, 0.0), float(np.abs(value).max())


#: half-planes through a segment sampled for the planar wraps that start the shooting
_FAN = 48


def _planar_candidates(start, end, semi_axes) -> tuple[list[tuple[float, np.ndarray, float]], float]:
    """First guesses for the shooting: planar wraps in a fan of half-planes bounded by the
    segment's line.

    A plane through the segment cuts the ellipsoid in an ellipse (in coordinates scaled by the
    semi-axes, the unit sphere in a circle); the path round that ellipse on the half-plane's side
    -- 2-D tangents and the ellipse's arc -- lies in the plane and outside the ellipsoid, so it is
    a feasible path.  Its length over :data:`_FAN` half-planes has a local minimum per way round
    (two for a sphere, at its great circle; more where the segment passes near the centre of a
    flat ellipsoid, round its thin and its thick side).  Returns, per local minimum, shortest
    first, ``(length (mm), first tangent point (mm, the ellipsoid's frame), the arc's length
    (mm))``, and a lower bound of every path outside the ellipsoid (mm): the smallest semi-axis
    times the scaled length of the unit sphere's wrap (the shortest path outside it there)."""
    p, q = start / semi_axes, end / semi_axes
    along = (q - p) / np.linalg.norm(q - p)
    helper = np.eye(3)[np.argmin(np.abs(along))]
    f1 = np.cross(along, helper)
    f1 /= np.linalg.norm(f1)
    f2 = np.cross(along, f1)
    psi = np.linspace(0.0, 2 * np.pi, _FAN, endpoint=False)
    e2 = np.cos(psi)[:, None] * f1 + np.sin(psi)[:, None] * f2  # each half-plane's direction off the line
    # 2-D coordinates (u along the line from p, v into the half-plane) of the circle's centre
    cu, cv = -(p @ along), -(e2 @ p)
    radius = np.sqrt(np.maximum(1.0 - (p @ p - cu**2 - cv**2), 1e-300))
    span = np.linalg.norm(q - p)
    # going over the circle's part in v > 0 from p (u = 0) to q (u = span): clockwise
    phi1, phi2 = np.arctan2(-cv, -cu), np.arctan2(-cv, span - cu)
    alpha1 = np.arccos(np.minimum(radius / np.hypot(cu, cv), 1.0))
    alpha2 = np.arccos(np.minimum(radius / np.hypot(span - cu, cv), 1.0))
    first = phi1 - alpha1
    turn = np.mod(phi1 - phi2 - alpha1 - alpha2, 2 * np.pi)
    theta = first[:, None] - turn[:, None] * np.linspace(0.0, 1.0, 65)
    centre = p + cu * along + cv[:, None] * e2
    arc = (centre[:, None] + radius[:, None, None] * (np.cos(theta)[..., None] * along + np.sin(theta)[..., None] * e2[:, None])) * semi_axes
    # the arc's length: 64 chords, Richardson-extrapolated with 32 (error ~1e-7 relative)
    arc_mm = (4 * np.linalg.norm(np.diff(arc, axis=1), axis=2).sum(axis=1) - np.linalg.norm(np.diff(arc[:, ::2], axis=1), axis=2).sum(axis=1)) / 3
    lengths = np.linalg.norm(arc[:, 0] - start, axis=1) + arc_mm + np.linalg.norm(end - arc[:, -1], axis=1)
    # a path outside the ellipsoid, scaled, is outside the unit sphere and at most 1 / (smallest
    # semi-axis) times as long: at least the sphere's wrap, tangents plus the great circle's turn
    # gamma - alpha1 - alpha2 (gamma the angle between the ends seen from the centre)
    gamma = np.arccos(np.clip(p @ q / (np.linalg.norm(p) * np.linalg.norm(q)), -1.0, 1.0))
    sphere = np.sqrt(p @ p - 1) + np.sqrt(q @ q - 1) + gamma - np.arccos(1 / np.linalg.norm(p)) - np.arccos(1 / np.linalg.norm(q))
    minima = [i for i in range(_FAN) if lengths[i] <= lengths[i - 1] and lengths[i] <= lengths[(i + 1) % _FAN]]
    out = sorted(((float(lengths[i]), arc[i, 0], float(arc_mm[i])) for i in minima), key=lambda candidate: candidate[0])
    return out, float(semi_axes.min() * sphere)


def ellipsoid_wraps(starts, ends, semi_axes_mm) -> Wraps:
    """:func:`ellipsoid_wrap` of a batch of segments (``(n, 3)`` each): which wrap for all of
    them at once, then the shooting of each wrapping segment in a loop (about 0.02-0.2 s each)."""
    starts, ends = np.asarray(starts, float).reshape(-1, 3), np.asarray(ends, float).reshape(-1, 3)
    semi_axes = np.asarray(semi_axes_mm, float)
    # scaled by the semi-axes the ellipsoid is the unit sphere: a segment cuts one iff it cuts
    # the other and an end is inside one iff inside the other -- the sphere's decision
    decision = sphere_wraps(starts / semi_axes, ends / semi_axes, 1.0)
    tangents = np.zeros((len(starts), 2, 3))
    arcs = np.zeros(len(starts))
    for row in np.flatnonzero(decision.wraps):
        best = None
        candidates, bound = _planar_candidates(starts[row], ends[row], semi_axes)
        for planar, guess_first, guess_arc in candidates:
            if best is not None and best[0] <= bound * (1 + 1e-12):
                break  # no path can be shorter (a sphere: its great circle)
            found = _ellipsoid_shoot(starts[row], ends[row], semi_axes, guess_first, guess_arc)
            if found is None:
                continue
            length = np.linalg.norm(found[0] - starts[row]) + found[2] + np.linalg.norm(ends[row] - found[1])
            # a geodesic longer than the planar path it started from is not that side's shortest
            if length <= planar * (1 + 1e-6) and (best is None or length < best[0]):
                best = (length, found)
        if best is None:
            raise WorkbenchError(f"ellipsoid wrap (semi-axes {semi_axes.tolist()} mm) of the segment {starts[row].tolist()} -> "
                               f"{ends[row].tolist()} mm: the geodesic shooting did not converge")
        tangents[row, 0], tangents[row, 1], arcs[row], _ = best[1]
    return Wraps(decision.wraps, tangents, arcs, decision.mandatory)


def ellipsoid_wrap(start, end, semi_axes_mm) -> CylinderWrap | None:
    """The wrap of the straight segment ``start`` -> ``end`` (``(x, y, z)`` mm in the
    ellipsoid's frame) over the ellipsoid of semi-axes ``semi_axes_mm`` (mm, along the frame's x,
    y, z, centred at the origin), or ``None`` where it does not wrap.

    As OpenSim's ``WrapEllipsoid`` with every side active, a segment wraps when it cuts the
    ellipsoid (both ends outside).  The wrapped path is the shortest one outside the ellipsoid
    (for a sphere, :func:`sphere_wrap`'s great circle): straight to a tangent point, a geodesic
    of the surface, straight from the second tangent point.  It has no closed form and is
    computed by shooting geodesics (:func:`_ellipsoid_shoot`), started from each local minimum
    of the planar wraps over a fan of planes through the segment (:func:`_planar_candidates`, one
    per way round) and the shortest kept; ``arc_mm`` is the geodesic's length.  "Shortest" is
    over those ways round: a fan of :data:`_FAN` half-planes finds every way round that is not
    narrower than about 8 degrees of it.
    """
    return ellipsoid_wraps(start, end, semi_axes_mm).first()


def surface_wraps(surface: WrapSurface, starts, ends) -> Wraps:
    """The wraps of a batch of segments (``(n, 3)`` mm each, in ``surface``'s frame) over ``surface``."""
    if surface.type == "sphere":
        return sphere_wraps(starts, ends, surface.radius_mm)
    if surface.type == "ellipsoid":
        return ellipsoid_wraps(starts, ends, surface.semi_axes_mm)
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
    every ``step_mm`` on its surface (a helix on a cylinder, a great circle on a sphere, a geodesic
    on an ellipsoid, integrated again from its first tangent point) -- what a 3-D view draws."""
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
    count = max(int(arc / step_mm), 1)
    if surface.type == "ellipsoid":  # the geodesic leaving a along the path's direction there
        _, points = ellipsoid_geodesic(start, start - before, arc, surface.semi_axes_mm, samples=np.arange(1, count) / count * arc)
        yield from (_transform(frame, point) for point in points)
        return
    rise = end[2] - start[2] if surface.type == "cylinder" else 0.0
    if surface.type == "cylinder":
        axis = np.array([0.0, 0.0, 1.0]) * np.sign(np.cross(start, start - before)[2])
        base = start * [1.0, 1.0, 0.0]
    else:
        axis, base = np.cross(start, start - before), start
        axis = axis / np.linalg.norm(axis)
    turn = np.sqrt(max(arc**2 - rise**2, 0.0)) / surface.radius_mm
    for t in np.arange(1, count) / count:
        point = Rotation.from_rotvec(t * turn * axis).apply(base) + [0.0, 0.0, start[2] * (surface.type == "cylinder") + t * rise]
        yield _transform(frame, point)


def line_lengths(model: Model, posture: Posture) -> dict[str, float]:
    """Every action line's path length (mm) at ``posture``."""
    return {line.name: line_path(model, posture, line.name).length_mm for line in model.action_lines}
