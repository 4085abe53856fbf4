"""Muscle-forces plugin: which action lines pull, by static and dynamic optimisation (issue 14;
seed §3.2, eq. 3.7/3.29, §5.4.1, eq. 5.11-5.20).

* :mod:`.static` -- ``min sum (F_i / PCSA_i)^p`` subject to ``A(q)^T F + r = tau`` and ``0 <= F_i
  <= k PCSA_i``, per frame, with residual actuators ``r`` that only carry what the muscles
  cannot; p = 2 (Karlsson) as a convex QP through qpsolvers (Clarabel, or OSQP warm-started
  frame to frame) and polished on its active set, p = 3 (Crowninshield-Brand) by SLSQP from p = 2; an independent
  KKT check of every frame.
* :mod:`.musculotendon` -- Zajac's musculotendon unit (seed eq. 3.18-3.28, 5.13, 5.17): rigid
  and compliant tendon, force-length-velocity, pennation, activation dynamics; parameters from
  the action lines' ``musculotendon`` entries.
* :mod:`.dynamic` -- dynamic optimisation by direct collocation (CasADi + IPOPT; seed eq.
  5.15-5.20): excitations, activations and forces tracking a motion.
* :mod:`.cli` -- ``workbench model static-optimization`` and ``dynamic-optimization``;
  :mod:`.steps` -- the recipe steps ``muscles.static_optimization`` and ``muscles.dynamic_optimization``.

Builds on the dynamics plugin (moment arms, inverse dynamics).  Units: forces N, moments N mm,
stress MPa (= N/mm^2), PCSA cm^2, coordinates ``JOINT.parameter`` deg / mm.
"""

from workbench.lazy import attach

__version__ = "0.1.0"
# loaded on first use: the command entry point imports this package at every start-up
__getattr__, __dir__, __all__ = attach("workbench_muscle_forces", {"steps": ["STEPS"]})
