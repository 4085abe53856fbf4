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

from workbench.model.paths import STRAIGHT, line_groups, line_paths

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
    return moment_arms_along(body, np.asarray(q, float)[None], lines=lines)[0]


def moment_arms_along(body: Multibody, qs, *, lines: list[str] | None = None) -> np.ndarray:
    """:func:`moment_arms` at every row of ``qs`` (``(frames, nq)``, rad / m) at once: ``(frames,
    lines, coordinates)``, mm -- each line's paths at all the frames in one pass
    (:func:`workbench.model.paths.line_paths`), Pinocchio called once per frame."""
    names, groups, jacobians, joint_of_bone = _paths_along(body, qs, lines)
    # every line's segments side by side (frames x segments), then all the rates at once
    starts, ends, start_joints, end_joints, straight, line_of = [], [], [], [], [], []
    for group, paths in groups:
        joints = joint_of_bone[paths.bone]
        for stack, rows in ((starts, paths.position[:, :-1]), (ends, paths.position[:, 1:]), (start_joints, joints[:, :-1]),
                            (end_joints, joints[:, 1:]), (straight, paths.kinds == STRAIGHT)):
            stack.append(_by_frame(rows, len(group)))
        line_of += [names.index(name) for name in group for _ in range(paths.kinds.shape[1])]
    starts, ends, straight = np.concatenate(starts, axis=1), np.concatenate(ends, axis=1), np.concatenate(straight, axis=1)
    spans = ends - starts
    lengths = np.linalg.norm(spans, axis=2)
    straight &= lengths > 0
    units = np.where(straight[..., None], spans / np.where(straight, lengths, 1.0)[..., None], 0.0)
    # d|p_end - p_start| / dq = u . (J(p_end) - J(p_start)); with the world Jacobian (linear part
    # at O0's origin) u . J(p) = (u . J_v + (p x u) . J_w) on the columns that move p's joint
    linear = units @ jacobians[:, :3]
    end_rates, start_rates = ((linear + np.cross(points * MM, units) @ jacobians[:, 3:]) * body.supports[np.concatenate(joints, axis=1)]
                              for points, joints in ((ends, end_joints), (starts, start_joints)))
    rates = end_rates - start_rates
    # each line's row: minus the sum of its segments' rates
    arms = -((np.arange(len(names))[:, None] == np.array(line_of)) @ rates)
    # the Jacobians are in m per rad (or m per m): convert the length change to mm
    return arms / MM * np.array([1.0 if c.rotational else MM for c in body.coordinates])


def _by_frame(rows: np.ndarray, lines: int) -> np.ndarray:
    """``(lines n, segments, ...)`` rows of :class:`~workbench.model.paths.LinePaths` as
    ``(n, lines segments, ...)``: each frame's segments of all the lines side by side."""
    grouped = rows.reshape(lines, -1, *rows.shape[1:])
    return np.moveaxis(grouped, 0, 1).reshape(grouped.shape[1], lines * rows.shape[1], *rows.shape[2:])


def _bones_of(model, lines: list[str]) -> list[str]:
    """The bones ``lines``' paths can touch: their attachments' and wrapping surfaces' bones."""
    bones = []
    for name in lines:
        line = model.action_line(name)
        bones += [model.attachment(a).bone for a in line.attachments] + [model.wrap_surface(w).bone for w in line.wrap_surfaces]
    return list(dict.fromkeys(bones))


def path_lengths(body: Multibody, q, *, lines: list[str] | None = None) -> np.ndarray:
    """Path length (mm) of each action line at ``q`` (rad / m)."""
    return path_lengths_along(body, np.asarray(q, float)[None], lines=lines)[0]


def path_lengths_along(body: Multibody, qs, *, lines: list[str] | None = None) -> np.ndarray:
    """:func:`path_lengths` at every row of ``qs`` at once: ``(frames, lines)``, mm."""
    names, groups, _, _ = _paths_along(body, qs, lines)
    lengths = np.zeros((len(np.atleast_2d(qs)), len(names)))
    for group, paths in groups:
        lengths[:, [names.index(name) for name in group]] = paths.lengths_mm().reshape(len(group), -1).T
    return lengths


def _paths_along(body: Multibody, qs, lines: list[str] | None):
    """What :func:`moment_arms_along` and :func:`path_lengths_along` share: the line names,
    ``(group, LinePaths)`` per group of structurally equal lines at every row of ``qs``, the world
    Jacobians (one Pinocchio pass per row) and the joint id of each bone the paths index."""
    model = body.source
    names = lines if lines is not None else [line.name for line in model.action_lines]
    used = _bones_of(model, names)
    frames, jacobians = body.kinematics_along(np.atleast_2d(np.asarray(qs, float)), bones=used)
    groups = [(group, line_paths(model, frames, group)) for group in line_groups(model, names)]
    # the paths index bones in the order of ``frames``, i.e. of ``used``
    return names, groups, jacobians, np.array([body.bone_placements[bone][0] for bone in used])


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
