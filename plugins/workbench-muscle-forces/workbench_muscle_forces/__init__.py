"""Muscle-forces plugin: which action lines pull, by static optimisation (issue 14; seed §3.2,
eq. 3.7/3.29, §5.4.1, eq. 5.11-5.14).

* :mod:`.static` -- ``min sum (F_i / PCSA_i)^p`` subject to ``A(q)^T F + r = tau`` and ``0 <= F_i
  <= k PCSA_i``, per frame, with residual actuators ``r`` that only carry what the muscles
  cannot; p = 2 (Karlsson) as a convex QP through qpsolvers (Clarabel, or OSQP warm-started
  frame to frame) and polished on its active set, p = 3 (Crowninshield-Brand) by SLSQP from p = 2; an independent
  KKT check of every frame.
* :mod:`.cli` -- ``workbench model static-optimization``; :mod:`.steps` -- the recipe step
  ``muscles.static_optimization``.

Builds on the dynamics plugin (moment arms, inverse dynamics).  Units: forces N, moments N mm,
stress MPa (= N/mm^2), PCSA cm^2, coordinates ``JOINT.parameter`` deg / mm.
"""

from workbench.lazy import attach

__version__ = "0.1.0"
# loaded on first use: the command entry point imports this package at every start-up
__getattr__, __dir__, __all__ = attach("workbench_muscle_forces", {"steps": ["STEPS"]})
