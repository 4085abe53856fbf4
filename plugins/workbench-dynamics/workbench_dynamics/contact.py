"""The scapulo-thoracic (ST) contact: the scapula's contact point against the thorax ellipsoid.

The seed opens the shoulder loop at the ST joint (an ellipsoid joint of the model) and closes it
again in the dynamics, either by a penalty on the contact point's distance to the ellipsoid
(eq. 5.7) or by a holonomic constraint (eq. 5.6).  Both need the signed distance and its
Jacobian.  The distance used is the one along the ellipsoid's central projection (the same
projection :func:`workbench.model.kinematics.ellipsoid_contact` uses):

``d(p) = |p_T| (1 - 1 / |S^-1 p_T|)``, ``p_T`` the point in the ellipsoid frame, ``S`` the semi-axes;

positive outside, zero exactly on the surface, smooth away from the centre, and equal to the
Euclidean distance to first order on a sphere.  Hand-written: no library has this model's
contact, and it is a few lines of closed-form algebra.

Units: ``d`` in metres inside (Pinocchio SI), the Jacobian ``G = dd/dq`` in m per rad (1 x nv);
reported gaps are mm.
"""

from __future__ import annotations

import math

import numpy as np

from workbench.errors import WorkbenchError
from workbench.model.entities import Joint

from workbench_dynamics.multibody import MM, Multibody


class ThoraxContact:
    """An ellipsoid joint of the model as a contact: the moving bone's contact point (its
    relative frame's origin) against the ellipsoid of the reference bone, which must not move
    (the thorax).  Bound to a :class:`Multibody`: the contact point is a Pinocchio frame on the
    moving bone's joint, the ellipsoid's frame is constant in ``O0`` (m)."""

    def __init__(self, body: Multibody, joint: Joint):
        import pinocchio as pin

        self.joint, self.body = joint, body
        reference_id, reference_placement = body.bone_placements[joint.reference_bone]
        if reference_id != 0:
            raise WorkbenchError(f"joint {joint.name!r}: the dynamics needs the ellipsoid's bone {joint.reference_bone!r} fixed to the ground")
        moving_id, moving_placement = body.bone_placements[joint.moving_bone]
        if moving_id == 0:
            raise WorkbenchError(f"joint {joint.name!r}: bone {joint.moving_bone!r} does not move, so it cannot glide on the ellipsoid")
        self.ellipsoid = reference_placement @ _metres(joint.reference_frame)
        self.axes = np.asarray(joint.ellipsoid.semi_axes_mm, float) * MM
        self._rotation, self._centre, self._axes = self.ellipsoid[:3, :3].tolist(), self.ellipsoid[:3, 3].tolist(), self.axes.tolist()
        local = moving_placement @ _metres(joint.relative_frame)
        frame = pin.Frame(f"{joint.name}.contact", moving_id, pin.SE3(np.eye(3), local[:3, 3]), pin.FrameType.OP_FRAME)
        self.frame_id = body.pin_model.addFrame(frame)

    @property
    def name(self) -> str:
        return self.joint.name

    def distance(self, point) -> tuple[float, np.ndarray]:
        """Signed distance (m) of ``point`` (m, ``O0``) and its gradient (``O0`` axes)."""
        # plain floats: on 3-vectors numpy's call overhead is most of the cost, and this runs
        # at every integration stage
        rotation = self._rotation
        dx, dy, dz = point[0] - self._centre[0], point[1] - self._centre[1], point[2] - self._centre[2]
        x = rotation[0][0] * dx + rotation[1][0] * dy + rotation[2][0] * dz
        y = rotation[0][1] * dx + rotation[1][1] * dy + rotation[2][1] * dz
        z = rotation[0][2] * dx + rotation[1][2] * dy + rotation[2][2] * dz
        a, b, c = self._axes
        radius = math.sqrt(x * x + y * y + z * z)
        scaled = math.sqrt((x / a) ** 2 + (y / b) ** 2 + (z / c) ** 2)
        first, second = (1.0 - 1.0 / scaled) / radius, radius / scaled**3
        gradient = (x * first + x / (a * a) * second, y * first + y / (b * b) * second, z * first + z / (c * c) * second)
        return radius * (1.0 - 1.0 / scaled), self.ellipsoid[:3, :3] @ gradient

    def point(self) -> np.ndarray:
        """The contact point (m, ``O0``) after :meth:`Multibody.update_jacobians`."""
        import pinocchio as pin

        pin.updateFramePlacement(self.body.pin_model, self.body.data, self.frame_id)
        return self.body.data.oMf[self.frame_id].translation.copy()

    def jacobian(self) -> tuple[float, np.ndarray]:
        """Gap (m) and ``G = dd/dq`` (m per rad, 1 x nv) after :meth:`Multibody.update_jacobians`."""
        import pinocchio as pin

        body = self.body
        gap, gradient = self.distance(self.point())
        jacobian = pin.getFrameJacobian(body.pin_model, body.data, self.frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        jacobian = jacobian.reshape(6, body.pin_model.nv)[:3]
        return gap, gradient @ jacobian

    def drift(self, q, v) -> float:
        """``dG/dt v`` (m/s^2): the gap's acceleration at zero joint acceleration, from the
        point's classical acceleration (Pinocchio) and the distance's curvature (a central
        difference of the closed-form gradient along the point's velocity)."""
        import pinocchio as pin

        body = self.body
        pin.forwardKinematics(body.pin_model, body.data, q, v, np.zeros_like(v))
        point = self.point()
        velocity = pin.getFrameVelocity(body.pin_model, body.data, self.frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).linear
        acceleration = pin.getFrameClassicalAcceleration(body.pin_model, body.data, self.frame_id, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).linear
        _, gradient = self.distance(point)
        step = 1e-6
        curvature = (self.distance(point + step * velocity)[1] - self.distance(point - step * velocity)[1]) / (2 * step)
        return float(gradient @ acceleration + curvature @ velocity)


def _metres(frame) -> np.ndarray:
    frame = np.array(frame, dtype=float)
    frame[:3, 3] *= MM
    return frame


def thorax_contacts(body: Multibody) -> list[ThoraxContact]:
    """The model's loop-closing (ellipsoid) joints as contacts bound to ``body`` (adds their
    frames to its Pinocchio model once); a contact whose bone does not move (its joints
    locked) holds by itself and is left out."""
    if getattr(body, "_contacts", None) is None:
        moving = [j for j in body.source.joints if j.closes_loop and body.bone_placements[j.moving_bone][0] != 0]
        body._contacts = [ThoraxContact(body, j) for j in moving]
        body.data = body.pin_model.createData()
    return body._contacts
