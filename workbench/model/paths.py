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

Conventions: points are ``(x, y, z)`` millimetres; ``local`` in the geometric frame of ``bone``,
``position`` in ``O0`` at the posture; lengths mm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.model.entities import Model
from workbench.model.kinematics import Posture


@dataclass(frozen=True)
class PathPoint:
    """A material point of a path: its bone, position in the bone's frame and in ``O0`` (mm)."""

    bone: str
    local: np.ndarray
    position: np.ndarray
    #: the attachment's name, or ``None`` for a tangent point on a wrapping surface
    attachment: str | None = None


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


def _material_point(posture: Posture, bone: str, local, attachment: str | None = None) -> PathPoint:
    local = np.asarray(local, dtype=float)
    return PathPoint(bone, local, (posture.bones[bone] @ np.append(local, 1.0))[:3], attachment)


def line_path(model: Model, posture: Posture, line_name: str) -> Path:
    """The path of action line ``line_name`` at ``posture`` (from
    :func:`workbench.model.kinematics.forward_kinematics`): straight segments through the
    attachment centroids (seed eq. 5.4)."""
    line = model.action_line(line_name)
    points = [_material_point(posture, a.bone, a.centroid, a.name) for a in map(model.attachment, line.attachments)]
    return Path(line.name, points, [None] * (len(points) - 1))


def line_lengths(model: Model, posture: Posture) -> dict[str, float]:
    """Every action line's path length (mm) at ``posture``."""
    return {line.name: line_path(model, posture, line.name).length_mm for line in model.action_lines}
