"""Inverse kinematics: postures that put a point of a bone where a target says (seed eq. 5.8, ch. 6).

Per target, from the previous frame's posture, Gauss-Newton steps ``dq`` solve a small QP
(qpsolvers, Clarabel)::

    min |J dq - e|^2 + mu^2 |dq|^2 + w |dq - dz|^2
    s.t. q_min <= q + dq <= q_max,  |dq| <= step,  G dq = -d(q)   (the ST contact on the ellipsoid)

``e`` the effector's error (mm), ``J`` its Jacobian (mm per rad, Pinocchio), ``mu`` the damping
of damped least squares, ``dz`` the secondary task (``rest``: towards the rest posture;
``comfort``: towards the middle of every range) weighted by a small ``w`` -- the weighted form of
``dq = J+ e + (I - J+ J) dz`` once the limits are constraints, not clamps.  A last few steps with
``w = 0`` remove what the secondary weight leaves of the primary error.  A target out of reach
gets the closest posture the limits allow, its remaining distance reported.

Units: targets and effector points ``(x, y, z)`` mm in ``O0`` (the effector's point given at the
rest posture, as the loads), coordinates deg / mm in and out, time s.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from workbench.errors import WorkbenchError

from workbench_dynamics.contact import thorax_contacts
from workbench_dynamics.multibody import MM, Multibody

SECONDARY = ("rest", "comfort", "none")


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
    """Postures (frames x coordinates, deg / mm), the effector's remaining distance (mm) and
    the ST gap (mm) per frame."""

    time: np.ndarray
    names: list[str]
    values: np.ndarray
    distance_mm: np.ndarray
    contact_gap_mm: np.ndarray


class InverseKinematics:
    """IK of ``effector`` on ``body`` (see the module docstring)."""

    def __init__(self, body: Multibody, effector: Effector, *, secondary: str = "rest", damping: float = 1e-3,
                 weight: float = 1e-4, step_rad: float = 0.1):
        if secondary not in SECONDARY:
            raise WorkbenchError(f"--secondary must be one of {', '.join(SECONDARY)}, got {secondary!r}")
        if effector.bone not in body.bone_placements:
            raise WorkbenchError(f"--effector: no bone {effector.bone!r} in the model")
        joint_id, _ = body.bone_placements[effector.bone]
        if joint_id == 0:
            raise WorkbenchError(f"--effector: bone {effector.bone!r} does not move")
        self.body, self.joint_id = body, joint_id
        body.bone_frames(body.rest())
        carrier = body.data.oMi[joint_id].homogeneous
        self.local = (np.linalg.inv(carrier) @ np.append(np.asarray(effector.point, float) * MM, 1.0))[:3]  # in the joint frame, m
        self.contacts = thorax_contacts(body)
        self.low = np.array([c.min for c in body.coordinates]) * body.scales
        self.high = np.array([c.max for c in body.coordinates]) * body.scales
        goal = {"rest": body.rest(), "comfort": 0.5 * (self.low + self.high), "none": None}[secondary]
        self.goal, self.damping, self.weight, self.step = goal, damping, weight, step_rad

    def position(self, q) -> tuple[np.ndarray, np.ndarray]:
        """The effector (mm, ``O0``) and its Jacobian (mm per rad / per m) at ``q``."""
        body = self.body
        body.update_jacobians(q)
        placement = body.data.oMi[self.joint_id]
        point = placement.rotation @ self.local + placement.translation
        linear, angular, origins = body.joint_jacobians([self.joint_id])
        jacobian = linear[self.joint_id] - np.cross(point - origins[self.joint_id], angular[self.joint_id].T).T
        return point / MM, jacobian / MM

    def solve(self, target, start, *, iterations: int = 60, tolerance_mm: float = 1e-3) -> tuple[np.ndarray, float]:
        """The posture (rad / m) reaching ``target`` (mm, ``O0``) from ``start``, and the
        remaining distance (mm)."""
        q = np.clip(np.asarray(start, float), self.low, self.high)
        target = np.asarray(target, float)
        for iteration in range(iterations):
            point, jacobian = self.position(q)
            error = target - point
            polishing = iteration >= iterations - 10 or np.linalg.norm(error) < 10 * tolerance_mm
            step = self._step(q, error, jacobian, secondary=not polishing)
            q = self._onto_contacts(np.clip(q + step, self.low, self.high))
            if polishing and np.linalg.norm(step) < 1e-9:
                break
        point, _ = self.position(q)
        return q, float(np.linalg.norm(target - point))

    def _onto_contacts(self, q, *, tolerance_m: float = 1e-6) -> np.ndarray:
        """Back onto the ellipsoid after a step (the step's linearised contact drifts by the
        step's curvature): Gauss-Newton on the gaps, over the coordinates not at a limit."""
        for _ in range(10):
            if not self.contacts:
                return q
            self.body.update_jacobians(q)
            rows = [contact.jacobian() for contact in self.contacts]
            gaps = np.array([gap for gap, _ in rows])
            if np.abs(gaps).max() < tolerance_m:
                return q
            jacobian = np.array([g for _, g in rows])
            free = (q > self.low + 1e-9) & (q < self.high - 1e-9)
            jacobian[:, ~free] = 0.0
            if not jacobian.any():
                return q
            q = np.clip(q - np.linalg.pinv(jacobian) @ gaps, self.low, self.high)
        return q

    def _step(self, q, error, jacobian, *, secondary: bool) -> np.ndarray:
        import qpsolvers

        count = len(q)
        hessian = jacobian.T @ jacobian + self.damping**2 * np.eye(count)
        gradient = -jacobian.T @ error
        if secondary and self.goal is not None:
            scale = max(1.0, float(np.trace(jacobian.T @ jacobian)) / count)
            hessian = hessian + self.weight * scale * np.eye(count)
            gradient = gradient - self.weight * scale * (self.goal - q)
        equality = target = None
        if self.contacts:
            self.body.update_jacobians(q)
            rows = [contact.jacobian() for contact in self.contacts]
            equality = np.array([g for _, g in rows])
            target = -np.array([gap for gap, _ in rows])
        lower = np.maximum(self.low - q, -self.step)
        upper = np.minimum(self.high - q, self.step)
        with warnings.catch_warnings():  # an 'almost solved' step is good enough: the next one refines it
            warnings.simplefilter("ignore", UserWarning)
            step = qpsolvers.solve_qp(hessian, gradient, A=equality, b=target, lb=lower, ub=upper, solver="clarabel")
            if step is None and equality is not None:
                # the contact cannot be closed within this step's box: close it as far as the box
                # allows (bounded least squares), then reach under that
                from scipy.optimize import lsq_linear

                closest = lsq_linear(equality, target, bounds=(lower, upper), method="bvls").x
                step = qpsolvers.solve_qp(hessian, gradient, A=equality, b=equality @ closest, lb=lower, ub=upper, solver="clarabel")
        return np.zeros(count) if step is None else step


def inverse_kinematics(body: Multibody, effector: Effector, time, targets, *, secondary: str = "rest", warn=None) -> IKResult:
    """Postures along ``targets`` (frames x 3, mm in ``O0``) at ``time`` (s), each frame from the
    previous one (the first from rest); ``warn`` is told of every target left out of reach."""
    targets = np.asarray(targets, float)
    if targets.ndim != 2 or targets.shape[1] != 3 or not np.isfinite(targets).all():
        raise WorkbenchError("targets must be finite (x, y, z) mm rows")
    solver = InverseKinematics(body, effector, secondary=secondary)
    q = body.rest()
    values, distances, gaps = [], [], []
    for frame, target in enumerate(targets):
        q, distance = solver.solve(target, q)
        values.append(q / body.scales)
        distances.append(distance)
        body.update_jacobians(q)
        gaps.append(max((abs(c.jacobian()[0]) / MM for c in solver.contacts), default=0.0))
    distances = np.array(distances)
    far = np.flatnonzero(distances > 0.5)
    if far.size and warn is not None:
        worst = int(far[np.argmax(distances[far])])
        warn(f"{far.size} target(s) out of reach; the farthest, at t = {time[worst]:g} s, is left {distances[worst]:.2f} mm away")
    return IKResult(np.asarray(time, float), list(body.names), np.array(values), distances, np.array(gaps))
