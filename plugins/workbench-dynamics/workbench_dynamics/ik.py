"""Inverse kinematics: postures that put a point of a bone where a target says (seed eq. 5.8, ch. 6-7).

Per target, from the previous frame's posture, Gauss-Newton steps ``dq`` solve a small QP by
DAQP (a dual active-set solver for small dense QPs, MIT; ~20 us here against ~2 ms for a
general conic solver through qpsolvers)::

    min |J dq - e|^2 + mu^2 s |dq|^2 + w s |dq - dz|^2
    s.t. q_min <= q + dq <= q_max,  |dq| <= step
         G dq = -d(q)                    (the ST contact on the thorax ellipsoid)
         f_c + F_c dq <= -margin         (each active joint sinus cone, linearised)

``e`` the effector's error, ``J`` its Jacobian (Pinocchio), ``s`` the mean of ``J^T J``'s
diagonal (so ``mu`` and ``w`` are unit-free), ``mu`` the damping of damped least squares, ``dz``
the secondary task (``rest``: towards the rest posture; ``comfort``: towards the middle of every
range) weighted by a small ``w`` -- the weighted form of ``dq = J+ e + (I - J+ J) dz`` once the
limits are constraints, not clamps.  Once the weighted steps stop moving, steps with ``w = 0``
remove what the weight leaves of the primary error.  The cones are second-order cones
(:mod:`workbench.model.cones`), so their linearisation is conservative on the convex side.  A
target out of reach gets the closest posture the limits and cones allow, its remaining distance
reported.

Units: targets and effector points ``(x, y, z)`` mm in ``O0`` (the effector's point given at the
rest posture, as the loads), coordinates deg / mm in and out, time s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from workbench.errors import WorkbenchError

from workbench_dynamics.contact import thorax_contacts
from workbench_dynamics.multibody import MM, Multibody

SECONDARY = ("rest", "comfort", "none")
_EQUALITY, _SOFT = 5, 8  # DAQP constraint senses
#: the distance (mm) at which a tracked frame counts as reached (the issue asks <= 0.5 mm)
TRACKING_TOLERANCE_MM = 0.01


@dataclass(frozen=True)
class Effector:
    """A material point of ``bone``: ``point`` (x, y, z) mm of ``O0`` at the rest posture."""

    bone: str
    point: tuple[float, float, float]


def parse_effector(text: str) -> Effector:
    """``BONE:x,y,z`` (mm of ``O0`` at rest) -> :class:`Effector`."""
    try:
        bone, point = text.split(":", 1)
        values = tuple(float(v) for v in point.split(","))
    except ValueError:
        raise WorkbenchError(f"--effector {text!r}: expected BONE:x,y,z (e.g. radius:490,117,-752)") from None
    if len(values) != 3 or not np.isfinite(values).all():
        raise WorkbenchError(f"--effector {text!r}: needs three finite coordinates (mm)")
    return Effector(bone.strip(), values)


@dataclass
class IKResult:
    """Postures (frames x coordinates, deg / mm), the effector's remaining distance (mm), the
    ST gap (mm) and, with orientation targets, the remaining angle (deg) per frame."""

    time: np.ndarray
    names: list[str]
    values: np.ndarray
    distance_mm: np.ndarray
    contact_gap_mm: np.ndarray
    angle_error_deg: np.ndarray | None = None


class _ConeRow:
    """A sinus cone of the model bound to a :class:`Multibody`: the linearised constraint
    ``f(u(q)) + df/dq dq <= -margin`` (see :mod:`workbench.model.cones`) on a posture."""

    def __init__(self, body: Multibody, joint):
        from workbench.model.cones import tangents

        self.joint, self.cone = joint, joint.cone
        self.reference_id, reference_placement = body.bone_placements[joint.reference_bone]
        self.moving_id, moving_placement = body.bone_placements[joint.moving_bone]
        self.cone_in_joint = reference_placement[:3, :3] @ np.asarray(self.cone.frame, float)[:3, :3]
        self.axis_in_joint = moving_placement[:3, :3] @ np.asarray(self.cone.bone_axis, float)
        self.tangents = tangents(self.cone)

    def row(self, data, angular) -> tuple[float, np.ndarray]:
        """``f`` (<= 0 inside) and ``df/dq`` (1 x nv, per rad / m) after the Jacobians' update;
        ``angular[joint id]`` the world-aligned angular Jacobians (3 x nv; joint 0 absent)."""
        # workbench.model.cones.excess written out on plain floats: this runs for every cone at
        # every Gauss-Newton step, where numpy's per-call overhead on 3-vectors is most of the cost
        reference = data.oMi[self.reference_id].rotation @ self.cone_in_joint if self.reference_id else self.cone_in_joint
        axis = data.oMi[self.moving_id].rotation @ self.axis_in_joint
        u = reference.T @ axis
        u /= math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
        ta, tb = self.tangents
        sx, sy = u[0] / ta, u[1] / tb
        radius = math.hypot(sx, sy)
        if radius < 1e-12:
            return -u[2], np.zeros(angular[self.moving_id].shape[1])
        relative = angular[self.moving_id] - angular[self.reference_id] if self.reference_id else angular[self.moving_id]
        # d(axis)/dq = omega x axis; then into the cone frame and through f's gradient
        gradient = reference @ np.array([sx / (ta * radius), sy / (tb * radius), -1.0])
        a, g = axis, gradient
        return radius - u[2], np.array([a[1] * g[2] - a[2] * g[1], a[2] * g[0] - a[0] * g[2], a[0] * g[1] - a[1] * g[0]]) @ relative


class InverseKinematics:
    """IK of ``effector`` on ``body`` (see the module docstring)."""

    #: how many mm of position error one radian of orientation error weighs as
    ORIENTATION_LENGTH_MM = 100.0
    #: the largest pull of the secondary task on a coordinate per step while tracking (rad)
    TRACKING_PULL_RAD = 0.002
    #: how far inside its cone a step aims (f units: ~tan of the angle, so 1e-4 ~ 0.006 deg)
    CONE_MARGIN = 1e-4

    def __init__(self, body: Multibody, effector: Effector | None, *, secondary: str = "rest", damping: float = 1e-3,
                 weight: float = 1e-4, step_rad: float = 0.1, cones: bool = True):
        if secondary not in SECONDARY:
            raise WorkbenchError(f"--secondary must be one of {', '.join(SECONDARY)}, got {secondary!r}")
        self.body, self.joint_id, self.local = body, None, None
        if effector is not None:  # without one, only the constraints (onto_constraints)
            if effector.bone not in body.bone_placements:
                raise WorkbenchError(f"--effector: no bone {effector.bone!r} in the model")
            self.joint_id, _ = body.bone_placements[effector.bone]
            if self.joint_id == 0:
                raise WorkbenchError(f"--effector: bone {effector.bone!r} does not move")
            frames = body.bone_frames(body.rest())
            carrier = body.data.oMi[self.joint_id].homogeneous
            self.local = (np.linalg.inv(carrier) @ np.append(np.asarray(effector.point, float) * MM, 1.0))[:3]  # in the joint frame, m
            self.bone_in_joint = body.bone_placements[effector.bone][1][:3, :3]
            self.rest_rotation = frames[effector.bone][:3, :3]
        self.contacts = thorax_contacts(body)
        self.cones = [_ConeRow(body, j) for j in body.source.joints
                      if cones and j.cone is not None and j.cone.active and body.bone_placements[j.moving_bone][0] != 0]
        self.joint_ids = sorted({*([self.joint_id] if self.joint_id else []), *(c.moving_id for c in self.cones),
                                 *(c.reference_id for c in self.cones)} - {0})
        self.low = np.array([c.min for c in body.coordinates]) * body.scales
        self.high = np.array([c.max for c in body.coordinates]) * body.scales
        goal = {"rest": body.rest(), "comfort": 0.5 * (self.low + self.high), "none": None}[secondary]
        self.goal, self.damping, self.weight, self.step = goal, damping, weight, step_rad

    def position(self, q) -> tuple[np.ndarray, np.ndarray]:
        """The effector (mm, ``O0``) and its Jacobian (mm per rad / per m) at ``q``."""
        self.body.update_jacobians(q)
        point, jacobian, _ = self._effector()
        return point / MM, jacobian / MM

    def _effector(self):
        """Effector (m), its Jacobian (m per rad / m) and the angular Jacobians the cones need
        (``{joint id: 3 x nv}``), after :meth:`Multibody.update_jacobians`."""
        import pinocchio as pin

        model, data = self.body.pin_model, self.body.data
        point = angular = jacobian = None
        if self.joint_id is not None:
            placement = data.oMi[self.joint_id]
            point = placement.rotation @ self.local + placement.translation
        angular = {}
        for joint_id in self.joint_ids:
            full = pin.getJointJacobian(model, data, joint_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            angular[joint_id] = full[3:]
            if joint_id == self.joint_id:
                # the point's velocity: v_origin + omega x (p - origin) = v_origin - [p - origin]x omega
                arm = point - placement.translation
                skew = np.array([[0.0, -arm[2], arm[1]], [arm[2], 0.0, -arm[0]], [-arm[1], arm[0], 0.0]])
                jacobian = full[:3] - skew @ full[3:]
        return point, jacobian, angular

    def _constraints(self, angular) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Rows, upper and lower bounds and DAQP senses of the contact equalities (the gap
        closed) and the cone inequalities at the current posture."""
        rows, upper, lower = [], [], []
        for contact in self.contacts:
            gap, gradient = contact.jacobian()
            rows.append(gradient)
            upper.append(-gap)
            lower.append(-gap)
        for cone in self.cones:
            value, gradient = cone.row(self.body.data, angular)
            rows.append(gradient)
            upper.append(-value - self.CONE_MARGIN)
            lower.append(-1e30)
        senses = np.array([_EQUALITY] * len(self.contacts) + [0] * len(self.cones), dtype=np.int32)
        count = self.body.pin_model.nv
        return np.array(rows, float).reshape(-1, count), np.array(upper), np.array(lower), senses

    def solve(self, target, start, *, iterations: int = 60, tolerance_mm: float = 1e-3, restarts: int = 8,
              tracking: bool = False, orientation=None) -> tuple[np.ndarray, float]:
        """The posture (rad / m) reaching ``target`` (mm, ``O0``) from ``start``, and the
        remaining distance (mm).

        Steps with the secondary task run until they stop moving (the weighted optimum), then
        steps without it remove the bias it leaves on the primary error (a minimum-norm
        correction that keeps the null-space motion) until the error is below ``tolerance_mm``
        or the steps stop.  Gauss-Newton under bounds can stop in a local minimum (the arm
        wound the wrong way round a limit); when ``start`` does not reach the target, up to
        ``restarts`` other starts (the middle of the ranges, then seeded random postures) are
        tried and the closest reach kept.  With ``tracking`` (a motion followed frame to frame
        from the previous frame's posture) only two weighted steps are taken per frame, each
        moving a coordinate by at most ``TRACKING_PULL_RAD`` towards the secondary goal: the
        null-space motion accumulates over the frames instead of jumping in one.

        ``orientation`` (3 x 3, optional) is a target rotation of the effector's bone in ``O0``:
        its error joins the primary task as a rotation vector times ``ORIENTATION_LENGTH_MM`` (so
        1 deg weighs as ~1.7 mm) and the returned distance is then that of the combined error.
        """
        weighted, pull = (2, self.TRACKING_PULL_RAD) if tracking else (iterations // 2, self.step)
        q, distance = self._descend(target, start, iterations, tolerance_mm, weighted, pull, orientation)
        if distance <= 10 * tolerance_mm:
            return q, distance
        rng = np.random.default_rng(0)
        starts = [0.5 * (self.low + self.high)] + [rng.uniform(self.low, self.high) for _ in range(restarts - 1)]
        for other in starts[:restarts]:
            candidate, reach = self._descend(target, other, iterations, tolerance_mm, iterations // 2, self.step, orientation)
            if reach < distance - 1e-9:
                q, distance = candidate, reach
            if distance <= 10 * tolerance_mm:
                break
        return q, distance

    def _descend(self, target, start, iterations: int, tolerance_mm: float, weighted: int, pull: float,
                 orientation=None) -> tuple[np.ndarray, float]:
        """One Gauss-Newton descent from ``start`` (see :meth:`solve`)."""
        q = np.clip(np.asarray(start, float), self.low, self.high)
        target = np.asarray(target, float) * MM
        secondary, stalled = self.goal is not None and weighted > 0, False
        radius, merit = self.step, np.inf
        for iteration in range(iterations + 1):
            error, jacobian, rows, upper, lower, senses = self._linearise(q, target, orientation)
            distance = math.sqrt(float(error @ error)) / MM
            gaps = upper[: len(self.contacts)]
            gap = float(np.abs(gaps).max()) if len(gaps) else 0.0
            if iteration == iterations or stalled or (not secondary and distance < tolerance_mm and gap < 1e-6):
                break
            # a trust radius: steps that make the error and gap worse (the linearisation
            # overshooting) halve it, good ones let it grow back
            current = float(error @ error + gaps @ gaps)
            radius = max(radius * 0.5, 1e-6) if current > merit else min(radius * 1.5, self.step)
            merit = current
            step = self._step(q, error, jacobian, rows, upper, lower, senses, secondary=secondary, radius=radius, pull=pull)
            q = np.clip(q + step, self.low, self.high)
            size = float(np.abs(step).max())
            if secondary and (size < 1e-4 or iteration + 1 >= weighted):
                secondary, radius, merit = False, self.step, np.inf
            elif not secondary and size < 1e-9:
                stalled = True
        outside = len(self.cones) and (upper[len(self.contacts):] + self.CONE_MARGIN).min() < -1e-7
        if gap >= 1e-6 or outside:
            q = self.onto_constraints(q)
            error = self._linearise(q, target, orientation)[0]
            distance = float(np.linalg.norm(error)) / MM
        return q, distance

    def _linearise(self, q, target, orientation):
        """At ``q``: the primary error (m; with the orientation's rows when given) and its
        Jacobian, and the constraint rows of :meth:`_constraints`."""
        self.body.update_jacobians(q)
        point, jacobian, angular = self._effector()
        error = target - point
        if orientation is not None:
            error, jacobian = self._with_orientation(error, jacobian, angular, orientation)
        return (error, jacobian, *self._constraints(angular))

    def rotation(self, q) -> np.ndarray:
        """The effector bone's rotation (3 x 3) in ``O0`` at ``q``."""
        self.body.update_jacobians(q)
        return self.body.data.oMi[self.joint_id].rotation @ self.bone_in_joint

    def _with_orientation(self, error, jacobian, angular, orientation):
        """The position error and Jacobian with the orientation's rows appended (m-equivalent)."""
        from scipy.spatial.transform import Rotation

        current = self.body.data.oMi[self.joint_id].rotation @ self.bone_in_joint
        turn = Rotation.from_matrix(np.asarray(orientation) @ current.T).as_rotvec()  # world frame, rad
        length = self.ORIENTATION_LENGTH_MM * MM
        return np.concatenate([error, length * turn]), np.vstack([jacobian, length * angular[self.joint_id]])

    def onto_constraints(self, q, *, fixed=None, tolerance_m: float = 1e-6, iterations: int = 20) -> np.ndarray:
        """The nearest posture to ``q`` (rad / m) on the thorax ellipsoid and inside the limits
        and every active cone: Gauss-Newton on the constraints alone (each step the smallest
        ``dq`` meeting their linearisation), as after a step whose curvature left the contact or
        a cone (the linearisation drifts by the step's square).  ``fixed`` (a boolean mask over
        the coordinates) keeps those coordinates where ``q`` has them."""
        import daqp

        count = len(q)
        q = np.clip(np.asarray(q, float), self.low, self.high)
        low, high = self.low.copy(), self.high.copy()
        if fixed is not None:
            low[fixed], high[fixed] = q[fixed], q[fixed]
        for _ in range(iterations):
            if not self.contacts and not self.cones:
                return q
            self.body.update_jacobians(q)
            _, _, angular = self._effector()
            rows, upper, lower, senses = self._constraints(angular)
            contacts = len(self.contacts)
            gap = float(np.abs(upper[:contacts]).max()) if contacts else 0.0
            outside = float(max(0.0, -(upper[contacts:] + self.CONE_MARGIN).min())) if len(self.cones) else 0.0
            if gap < tolerance_m and outside < 1e-7:
                return q
            upper_all = np.concatenate([high - q, upper])
            lower_all = np.concatenate([low - q, lower])
            all_senses = np.concatenate([np.zeros(count, np.int32), senses])
            step, _, flag, _ = daqp.solve(np.eye(count), np.zeros(count), rows, upper_all, lower_all, all_senses)
            if flag < 0:
                all_senses[count:] = _SOFT
                step, _, flag, _ = daqp.solve(np.eye(count), np.zeros(count), rows, upper_all, lower_all, all_senses)
            if flag < 0:
                return q
            q = np.clip(q + step, low, high)
        return q

    def _step(self, q, error, jacobian, rows, upper, lower, senses, *, secondary: bool, radius: float, pull: float) -> np.ndarray:
        """One Gauss-Newton step: the QP of the module docstring, by DAQP (dual active set; the
        contact and cones made soft when the step's box cannot hold them)."""
        import daqp

        count = len(q)
        scale = max(1e-12, float(np.einsum("ij,ij->", jacobian, jacobian)) / count)
        hessian = jacobian.T @ jacobian + (self.damping**2 * scale) * np.eye(count)
        gradient = -jacobian.T @ error
        if secondary and self.goal is not None:
            limit = min(radius, pull)
            hessian[np.diag_indices(count)] += self.weight * scale
            gradient -= self.weight * scale * np.clip(self.goal - q, -limit, limit)
        bound_low = np.maximum(self.low - q, -radius)
        bound_high = np.minimum(self.high - q, radius)
        upper_all, lower_all = np.concatenate([bound_high, upper]), np.concatenate([bound_low, lower])
        all_senses = np.concatenate([np.zeros(count, np.int32), senses])
        step, _, flag, _ = daqp.solve(hessian, gradient, rows, upper_all, lower_all, all_senses)
        if flag < 0 and len(senses):  # the contact or a cone cannot be met within this step's box
            all_senses[count:] = _SOFT
            step, _, flag, _ = daqp.solve(hessian, gradient, rows, upper_all, lower_all, all_senses)
        return np.zeros(count) if flag < 0 else np.clip(step, bound_low, bound_high)


def inverse_kinematics(body: Multibody, effector: Effector, time, targets, *, secondary: str = "rest", warn=None,
                       orientations=None) -> IKResult:
    """Postures along ``targets`` (frames x 3, mm in ``O0``) at ``time`` (s), each frame from the
    previous one (the first from rest); ``warn`` is told of every target left out of reach.

    ``orientations`` (frames x 3, optional): rotation vectors (degrees, ``O0``) of the effector's
    bone from its rest orientation, ``R_target = Rot(r) @ R_rest``; the result then reports the
    remaining angle per frame (``angle_error_deg``).
    """
    from scipy.spatial.transform import Rotation

    targets = np.asarray(targets, float)
    if targets.ndim != 2 or targets.shape[1] != 3 or not np.isfinite(targets).all():
        raise WorkbenchError("targets must be finite (x, y, z) mm rows")
    solver = InverseKinematics(body, effector, secondary=secondary)
    rotations = [None] * len(targets)
    if orientations is not None:
        orientations = np.asarray(orientations, float)
        if orientations.shape != targets.shape or not np.isfinite(orientations).all():
            raise WorkbenchError("orientations must be finite (rx, ry, rz) degree rows, one per target")
        rotations = [Rotation.from_rotvec(np.radians(r)).as_matrix() @ solver.rest_rotation for r in orientations]
    q = body.rest()
    values, distances, angles, gaps = [], [], [], []
    for frame, (target, rotation) in enumerate(zip(targets, rotations)):
        q, _ = solver.solve(target, q, tracking=frame > 0, tolerance_mm=TRACKING_TOLERANCE_MM, orientation=rotation)
        values.append(q / body.scales)
        point, _ = solver.position(q)
        distances.append(float(np.linalg.norm(point - target)))
        angles.append(np.nan if rotation is None else
                      float(np.degrees(np.linalg.norm(Rotation.from_matrix(rotation @ solver.rotation(q).T).as_rotvec()))))
        body.update_jacobians(q)
        gaps.append(max((abs(c.jacobian()[0]) / MM for c in solver.contacts), default=0.0))
    distances, angles = np.array(distances), np.array(angles)
    far = np.flatnonzero((distances > 0.5) | (np.nan_to_num(angles) > 0.5))
    if far.size and warn is not None:
        worst = int(far[np.argmax(distances[far] + np.nan_to_num(angles[far]))])
        turned = "" if np.isnan(angles[worst]) else f" and {angles[worst]:.2f} deg"
        warn(f"{far.size} target(s) out of reach; the farthest, at t = {time[worst]:g} s, is left {distances[worst]:.2f} mm{turned} away")
    return IKResult(np.asarray(time, float), list(body.names), np.array(values), distances, np.array(gaps), angles)
