"""Dynamics plugin: the moving arm -- moment arms, inverse and forward dynamics, controllers
(issue 13; seed §5.3, eq. 5.4-5.8, chapters 2-3).

A plugin package like any third party's: steps through the ``workbench.plugins`` entry point
(``workbench_dynamics:STEPS``), commands through ``workbench.commands``
(``workbench_dynamics.cli:COMMANDS``: ``workbench model moment-arms | inverse-dynamics |
simulate``).  Pinocchio (BSD) does every rigid-body algorithm.

* :mod:`.multibody` -- the Pinocchio model of a ``model.json`` (ST loop opened; coordinates
  ``JOINT.parameter``; masses from rigid bodies or mesh volume x density; point loads);
* :mod:`.moment_arms` -- the anatomy matrix ``A(q) = -dl/dq`` (mm);
* :mod:`.motion` -- MOTION.csv, its validation and spline derivatives;
* :mod:`.inverse` -- RNEA with the scapulo-thoracic contact force;
* :mod:`.contact` -- the scapulo-thoracic contact on the thorax ellipsoid;
* :mod:`.simulate` -- RK4 forward dynamics, penalty or Baumgarte constraint, PD/PID/computed
  torque/open-loop controllers; :mod:`.report` its run folder.

Units everywhere outside Pinocchio: mm, deg, kg, s, N, N mm; points (x, y, z) mm in ``O0``.
"""

from workbench.lazy import attach

__version__ = "0.1.0"
# loaded on first use: the command entry point imports this package at every start-up
__getattr__, __dir__, __all__ = attach("workbench_dynamics", {"steps": ["STEPS"]})
