"""Inverse dynamics: the generalised forces that produce a motion (Pinocchio's RNEA).

``tau = M(q) qdd + C(q, qd) qd + g(q) - G(q)^T lambda``: RNEA of the open-loop tree gives the
first three terms; ``lambda`` >= 0 is the normal force (N) the thorax exerts on the scapula at
the scapulo-thoracic contact, ``G`` its Jacobian (:mod:`workbench_dynamics.contact`).  The
contact force is not determined by the motion (the shoulder girdle is redundantly supported),
so it is chosen as the compressive force that leaves the smallest generalised forces (least
squares, ``lambda = max(0, G tau_tree / G G^T)``); ``contact="none"`` leaves it out (the open
tree, as the OpenSim export, which has no ST joint, computes it).

Units: coordinates deg / mm, generalised forces N mm (rotations) / N (translations), time s,
contact force N; the point loads (kg) ride on their bones (:class:`~workbench_dynamics.multibody.PointLoad`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from workbench.errors import WorkbenchError

from workbench_dynamics.contact import thorax_contacts
from workbench_dynamics.motion import Motion, derivatives
from workbench_dynamics.multibody import Multibody

CONTACT_MODES = ("least-squares", "none")


@dataclass
class InverseResult:
    """Generalised forces per frame (N mm / N, ``names`` order) and each contact's normal
    force (N) and gap (mm)."""

    time: np.ndarray
    names: list[str]
    tau: np.ndarray
    contact_force: dict[str, np.ndarray]
    contact_gap_mm: dict[str, np.ndarray]

    def columns(self) -> tuple[list[str], np.ndarray]:
        header = ["time", *self.names]
        data = [self.time, *self.tau.T]
        for name in self.contact_force:
            header += [f"{name}.force_N", f"{name}.gap_mm"]
            data += [self.contact_force[name], self.contact_gap_mm[name]]
        return header, np.column_stack(data)


def inverse_dynamics(body: Multibody, motion: Motion, *, smoothing: float = 0.0, contact: str = "least-squares") -> InverseResult:
    """Generalised forces along ``motion`` (see the module docstring).

    Examples
    --------
    >>> import numpy as np
    >>> from workbench.model.template import upper_limb
    >>> from workbench_dynamics.multibody import build_multibody
    >>> model, files = upper_limb()
    >>> body = build_multibody(model, density_kg_m3=1100, meshes={b.name: files[b.mesh] for b in model.bones})
    >>> time = np.linspace(0, 1, 11)
    >>> still = Motion(time, body.names, np.tile([c.rest for c in body.coordinates], (11, 1)))
    >>> result = inverse_dynamics(body, still, contact="none")
    >>> elbow = result.tau[:, body.names.index("UH.theta_u")]
    >>> bool(np.allclose(elbow, elbow[0]))  # holding still: gravity only
    True
    """
    import pinocchio as pin

    if contact not in CONTACT_MODES:
        raise WorkbenchError(f"--st must be one of {', '.join(CONTACT_MODES)}, got {contact!r}")
    values, rates, accelerations = derivatives(motion, smoothing=smoothing)
    scales = body.scales
    q_all, v_all, a_all = values * scales, rates * scales, accelerations * scales
    contacts = thorax_contacts(body) if contact != "none" else []
    tau = np.empty_like(q_all)
    rnea, model, data = pin.rnea, body.pin_model, body.data
    for frame in range(len(q_all)):
        tau[frame] = rnea(model, data, q_all[frame], v_all[frame], a_all[frame])
    forces = {c.name: np.zeros(len(q_all)) for c in contacts}
    gaps = {c.name: np.zeros(len(q_all)) for c in contacts}
    for frame in range(len(q_all)) if contacts else ():
        body.update_jacobians(q_all[frame])
        for item in contacts:
            gap, jacobian = item.jacobian()
            force = max(0.0, float(jacobian @ tau[frame]) / float(jacobian @ jacobian)) if jacobian.any() else 0.0
            tau[frame] -= jacobian * force
            forces[item.name][frame], gaps[item.name][frame] = force, gap * 1e3
    return InverseResult(motion.time, list(body.names), tau * body.force_scales, forces, gaps)
