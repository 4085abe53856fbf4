"""Moment arms: the anatomy matrix ``A(q)`` of the action lines (seed eq. 5.4).

``A[k, j] = -d l_k / d q_j``: the moment arm of action line ``k`` about coordinate ``j`` is minus
the derivative of its path length (virtual work: a line pulling with force ``F_k`` >= 0 produces
the generalised force ``tau_j = A[k, j] F_k``).  For straight segments this is the seed's
``[(x_k - z_j) x l_k] . u_j`` summed over the segments, computed here from Pinocchio's joint
Jacobians: ``dl/dq = sum over straight segments of u . (J_end - J_start)`` with ``J`` the
Jacobians of the material points the segment joins (:mod:`workbench.model.paths` explains why
wrapped arcs contribute nothing).

Units: lengths mm; ``A`` in mm for rotational coordinates (mm of shortening per radian) and
dimensionless (mm per mm) for translational ones; positive = the line's tension drives the
coordinate in its positive direction.  Coordinates are named ``JOINT.parameter``.
"""

from __future__ import annotations

import numpy as np

from workbench.model.kinematics import Posture, forward_kinematics
from workbench.model.paths import line_path

from workbench_dynamics.multibody import MM, Multibody


def moment_arms(body: Multibody, q, *, lines: list[str] | None = None) -> np.ndarray:
    """The anatomy matrix at ``q`` (rad / m): one row per action line (``lines``, default all
    of the model's, in order), one column per coordinate (``body.coordinates``), mm (see the
    module docstring).

    Examples
    --------
    >>> from workbench.model.template import upper_limb
    >>> from workbench_dynamics.multibody import build_multibody
    >>> model, files = upper_limb()
    >>> body = build_multibody(model, density_kg_m3=1100, meshes={b.name: files[b.mesh] for b in model.bones})
    >>> arms = moment_arms(body, body.rest(), lines=["brachialis"])
    >>> column = body.names.index("UH.theta_u")
    >>> bool(abs(arms[0, column]) > 5)  # brachialis crosses the elbow
    True
    """
    model = body.source
    names = lines if lines is not None else [line.name for line in model.action_lines]
    posture = Posture(body.bone_frames(q), {}, {})  # the bones are all a path needs
    body.update_jacobians(q)
    rows, units, points, joints, signs = [], [], [], [], []
    for row, name in enumerate(names):
        for start, end, unit in line_path(model, posture, name).straight_segments():
            for point, sign in ((end, 1.0), (start, -1.0)):
                rows.append(row)
                units.append(unit)
                points.append(point.position)
                joints.append(body.bone_placements[point.bone][0])
                signs.append(sign)
    arms = np.zeros((len(names), len(body.coordinates)))
    if rows:
        # d|p_end - p_start| / dq = u . (J(p_end) - J(p_start)), J(p) = J_v - [p - o]x J_w for the
        # point's joint: u . J(p) = u . J_v + ((p - o) x u) . J_w, all segments at once
        linear, angular, origins = body.joint_jacobians(np.unique(joints))
        joints = np.asarray(joints)
        units = np.asarray(units) * np.asarray(signs)[:, None]
        lever = np.asarray(points) * MM - origins[joints]
        rates = np.einsum("si,sin->sn", units, linear[joints]) + np.einsum("si,sin->sn", np.cross(lever, units), angular[joints])
        np.add.at(arms, np.asarray(rows), -rates)
    # the Jacobians are in m per rad (or m per m): convert the length change to mm
    return arms / MM * np.array([1.0 if c.rotational else MM for c in body.coordinates])


def path_lengths(body: Multibody, q, *, lines: list[str] | None = None) -> np.ndarray:
    """Path length (mm) of each action line at ``q`` (rad / m)."""
    model = body.source
    names = lines if lines is not None else [line.name for line in model.action_lines]
    posture = forward_kinematics(model, body.pose_of(q), check=False)
    return np.array([line_path(model, posture, name).length_mm for name in names])


def moment_arms_by_differences(body: Multibody, q, *, lines: list[str] | None = None, step: float = 1e-6) -> np.ndarray:
    """``-dl/dq`` by central differences of :func:`path_lengths` (an independent check of
    :func:`moment_arms`; same units; ``step`` in rad / m)."""
    q = np.asarray(q, float)
    columns = []
    for j, coordinate in enumerate(body.coordinates):
        delta = np.zeros_like(q)
        delta[j] = step
        derivative = (path_lengths(body, q + delta, lines=lines) - path_lengths(body, q - delta, lines=lines)) / (2 * step)
        columns.append(-derivative * (1.0 if coordinate.rotational else MM))
    return np.stack(columns, axis=1)
