"""Static optimisation: muscle forces that balance the joint torques at each frame.

Per frame (seed eq. 3.7 / 5.11-5.12), in two stages:

1. **residuals** -- the smallest generalised forces the muscles cannot supply:
   ``r* = tau - A^T F*`` with ``F*`` minimising ``|tau - A^T F|`` over ``0 <= F <= F_max``
   (bounded-variable least squares); ``r* = 0`` whenever the muscles can balance the torques;
2. **the criterion** -- ``min sum_i (F_i / PCSA_i)^p`` subject to ``A^T F = tau - r*`` and
   ``0 <= F_i <= k_i PCSA_i``.

``A`` the moment arms (mm, :func:`workbench_dynamics.moment_arms.moment_arms`), ``tau`` the
inverse-dynamics generalised forces (N mm), ``k_i`` the line's material strength (MPa; 0.7 by
default, ``strength`` overrides).  The residual actuators of OpenSim's static optimisation are a
weighted penalty; here they are lexicographic -- exactly as small as possible, then the muscles
share what they can carry -- so no weight has to be tuned and the second stage is always
feasible and well conditioned.  Coordinates left out of ``coordinates`` are not balanced: their
whole torque is reported as residual.  ``p = 2`` (Karlsson) is a convex QP in ``x = F / F_max``;
``p = 3`` (Crowninshield-Brand) is convex on ``F >= 0`` and solved by scipy's SLSQP from the
``p = 2`` solution.  Two ways to the ``p = 2`` stages (``solver``):

* ``"daqp"`` (default): DAQP, a dual active-set solver for small dense QPs, called directly and
  warm-started from the previous frame's solution -- first the criterion stage with ``r* = 0``;
  only when DAQP finds that infeasible the least squares of stage 1 (its Hessian ``A A^T`` is
  singular, so DAQP's proximal iterations) and then the criterion stage.  An active-set solution
  is exact on its active set, so nothing is polished;
* ``"clarabel"`` / ``"osqp"`` (the reference): stage 1 by scipy's ``lsq_linear`` (BVLS), the
  criterion by Clarabel (interior point) or OSQP (warm-started) through qpsolvers, polished on
  its active set.

``force_length`` (``--force-length``, the seed's eq. 5.13: static optimisation "by considering
the force-length property only") lowers each line's upper bound to ``F_max f_L(l~) cos alpha``,
the fully active isometric force of its rigid-tendon Zajac unit at the frame's path length
(:func:`workbench_muscle_forces.musculotendon.rigid_tendon_capacity`; the passive force is left
out, as the seed's static problem did).

:func:`kkt_violation` (:func:`kkt_violations` for all frames at once) checks a frame's
solution against the Karush-Kuhn-Tucker conditions itself, independently of the solver that
produced it: the solver's multipliers are only a candidate, and where they do not certify the
frame the multipliers are recovered by a non-negative least squares.

The moment arms of all frames are computed at once
(:func:`workbench_dynamics.moment_arms.moment_arms_along`) before the per-frame solves.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from workbench.errors import WorkbenchError
from workbench.model.export import max_isometric_force

from workbench_dynamics.inverse import inverse_dynamics
from workbench_dynamics.moment_arms import moment_arms, moment_arms_along, path_lengths, path_lengths_along
from workbench_dynamics.motion import Motion, derivatives
from workbench_dynamics.multibody import Multibody

from workbench_muscle_forces.musculotendon import line_parameters, rigid_tendon_capacity

CRITERIA = {"stress2": 2, "stress3": 3}
SOLVERS = ("daqp", "clarabel", "osqp")
#: largest KKT violation (normalised units) accepted for a frame
KKT_TOLERANCE = 1e-6
#: tight tolerances: forces must hold the KKT conditions to 1e-6 in normalised units
SOLVER_OPTIONS = {
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10, "tol_ktratio": 1e-8, "max_iter": 200},
    "osqp": {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 200000, "polish": True},
}
#: DAQP: feasibility to 1e-10 (N m); stage 1's singular Hessian needs proximal iterations, run
#: until the iterates move less than 1e-12 (a looser eta leaves ~5e-7 N m in the target)
DAQP_OPTIONS = {"primal_tol": 1e-10}
DAQP_LEAST_SQUARES_OPTIONS = DAQP_OPTIONS | {"eps_prox": 1e-6, "eta_prox": 1e-12}
#: DAQP's constraint types and exit flag
DAQP_INEQUALITY, DAQP_EQUALITY, DAQP_OPTIMAL = 0, 5, 1


@dataclass
class StaticResult:
    """Forces (N, frames x lines), residuals (N mm, frames x coordinates), the lines' maximal
    forces (N), each frame's KKT violation (normalised units), the forces' upper bounds (N,
    frames x lines: ``F_max``, or ``F_max f_L cos alpha`` with ``force_length``) and the wall
    time of each phase (s: ``"inverse dynamics"``, ``"moment arms"`` -- with the path lengths
    when ``force_length`` --, ``"solve"`` -- the two stages and the KKT check of every frame)."""

    time: np.ndarray
    lines: list[str]
    coordinates: list[str]
    forces: np.ndarray
    residuals: np.ndarray
    max_forces: np.ndarray
    criterion: str
    kkt: np.ndarray
    balanced: list[str]
    bounds: np.ndarray | None = None
    seconds: dict[str, float] = field(default_factory=dict)

    @property
    def normalised(self) -> np.ndarray:
        return self.forces / self.max_forces

    def largest_residual(self) -> tuple[str, float, float]:
        """``(coordinate, largest |residual| N mm, time s)`` over the balanced coordinates (the
        others' torques are residual by request)."""
        columns = [self.coordinates.index(n) for n in self.balanced]
        block = np.abs(self.residuals[:, columns])
        frame, column = np.unravel_index(np.argmax(block), block.shape)
        return self.balanced[column], float(block[frame, column]), float(self.time[frame])


@dataclass(frozen=True)
class _Frame:
    """One frame's criterion stage in normalised variables ``x = F / F_max`` in [0, 1]:
    ``moments @ x = target`` (N m), stress ``strength * x`` (MPa), ``x <= upper``."""

    strength: np.ndarray
    moments: np.ndarray
    target: np.ndarray
    power: int
    upper: np.ndarray

    def gradient(self, x) -> np.ndarray:
        return self.power * self.strength**self.power * np.abs(x) ** (self.power - 1)

    def objective(self, x) -> float:
        return float(np.sum((self.strength * np.abs(x)) ** self.power))


@dataclass(frozen=True)
class _Solved:
    """One frame's solution before its KKT check: the criterion stage's problem and solution
    (normalised), the solver's candidate equality multipliers (or ``None``), the forces (N) and
    the residuals (N mm)."""

    problem: _Frame
    solution: np.ndarray
    multipliers: np.ndarray | None
    forces: np.ndarray
    residuals: np.ndarray


def static_optimization(body: Multibody, motion: Motion, *, criterion: str = "stress2", strength_mpa: float | None = None,
                        lines: list[str] | None = None, coordinates: list[str] | None = None, solver: str = "daqp",
                        smoothing: float = 0.0, contact: str = "least-squares", force_length: bool = False) -> StaticResult:
    """Muscle forces along ``motion`` (see the module docstring).

    Parameters
    ----------
    body : Multibody
        The model's multibody system (loads included).
    motion : Motion
        The motion (deg / mm per coordinate, time s).
    criterion : {"stress2", "stress3"}
        ``p`` = 2 or 3 in ``sum (F / PCSA)^p``.
    strength_mpa : float, optional
        Material strength ``k`` of every line (MPa), instead of each muscle's own.
    lines, coordinates : list of str, optional
        Restrict the problem to these action lines and balanced coordinates (default: all).
    solver : {"daqp", "clarabel", "osqp"}
        The QP solver (the p = 2 problem, and the warm start of p = 3): DAQP directly, or the
        reference -- BVLS then Clarabel or OSQP through qpsolvers.
    force_length : bool
        Bound each line by ``F_max f_L(l~) cos alpha`` at the frame's path length (seed eq. 5.13).

    Examples
    --------
    >>> from workbench.model.template import upper_limb
    >>> from workbench_dynamics.multibody import build_multibody
    >>> from workbench_dynamics.motion import minimum_jerk
    >>> model, files = upper_limb()
    >>> body = build_multibody(model, density_kg_m3=1100, meshes={b.name: files[b.mesh] for b in model.bones})
    >>> time, angles = minimum_jerk([-10], [-100], 1.0, rate_hz=10)
    >>> rest = np.tile([c.rest for c in body.coordinates], (len(time), 1))
    >>> rest[:, body.names.index("UH.theta_u")] = angles[:, 0]
    >>> result = static_optimization(body, Motion(time, body.names, rest), coordinates=["UH.theta_u"],
    ...                              lines=["biceps_long_head", "brachialis", "brachioradialis", "triceps_long_head"])
    >>> bool((result.forces >= 0).all() and (result.kkt < 1e-6).all())
    True
    """
    sharing = ForceSharing(body, criterion=criterion, strength_mpa=strength_mpa, lines=lines, coordinates=coordinates, solver=solver,
                           force_length=force_length)
    began = time.perf_counter()
    torques = inverse_dynamics(body, motion, smoothing=smoothing, contact=contact).tau
    postures = derivatives(motion, smoothing=smoothing)[0] * body.scales
    seconds = {"inverse dynamics": time.perf_counter() - began}
    began = time.perf_counter()
    arms = moment_arms_along(body, postures, lines=sharing.lines)
    lengths = path_lengths_along(body, postures, lines=sharing.lines) if force_length else [None] * len(postures)
    seconds["moment arms"] = time.perf_counter() - began
    began = time.perf_counter()
    forces = np.zeros((len(motion.time), len(sharing.lines)))
    residuals = np.zeros((len(motion.time), len(body.names)))
    bounds = np.zeros_like(forces)
    solved = []
    for frame in range(len(motion.time)):
        solved.append(sharing.solve(arms[frame], torques[frame], lengths=lengths[frame]))
        forces[frame], residuals[frame], bounds[frame] = solved[-1].forces, solved[-1].residuals, sharing.bounds
    kkt = kkt_violations([s.problem for s in solved], np.array([s.solution for s in solved]), [s.multipliers for s in solved])
    seconds["solve"] = time.perf_counter() - began
    return StaticResult(motion.time, sharing.lines, list(body.names), forces, residuals, sharing.max_forces, criterion, kkt,
                        sharing.balanced, bounds, seconds)


class ForceSharing:
    """The per-frame problem of :func:`static_optimization`, kept between calls (the options
    checked once, OSQP warm-started from the previous frame): calling it with a posture ``q``
    (rad / m) and generalised forces ``tau`` (N mm / N) gives the lines' forces (N), the
    residuals (N mm, every coordinate) and the frame's KKT violation; ``bounds`` then holds the
    frame's upper bounds (N).  Also what the dynamics plugin's muscle-driven controller calls at
    every control step."""

    def __init__(self, body: Multibody, *, criterion: str = "stress2", strength_mpa: float | None = None,
                 lines: list[str] | None = None, coordinates: list[str] | None = None, solver: str = "daqp",
                 force_length: bool = False):
        if criterion not in CRITERIA:
            raise WorkbenchError(f"--criterion must be one of {', '.join(CRITERIA)}, got {criterion!r}")
        if solver not in SOLVERS:
            raise WorkbenchError(f"--solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
        if strength_mpa is not None and not (math.isfinite(strength_mpa) and strength_mpa > 0):
            raise WorkbenchError(f"--strength must be a positive number of MPa, got {strength_mpa:g}")
        model = body.source
        self.body, self.power, self.solver = body, CRITERIA[criterion], solver
        self.lines = chosen_names(lines, [line.name for line in model.action_lines], "action line", "--lines")
        self.balanced = chosen_names(coordinates, body.names, "coordinate", "--coordinates")
        self.columns = np.array([body.names.index(n) for n in self.balanced])
        self.max_forces, self.strengths = _capacities(model, self.lines, strength_mpa)
        self.units = line_parameters(model, self.lines, strength_mpa=strength_mpa) if force_length else None
        self.previous = None
        self.bounds = self.max_forces
        self.active_set = _ActiveSetStages(self.strengths, reference=self._reference_stages)
        # every frame's bounds without force-length, and the factor from the moment arms (mm) to
        # the normalised problem's N m per unit x
        self.full_capacity, self.newton_metres = np.ones(len(self.lines)), self.max_forces / 1000.0

    def __call__(self, q, tau) -> tuple[np.ndarray, np.ndarray, float]:
        lengths = path_lengths(self.body, q, lines=self.lines) if self.units is not None else None
        return self.share(moment_arms(self.body, q, lines=self.lines), tau, lengths=lengths)

    def share(self, arms, tau, *, lengths=None) -> tuple[np.ndarray, np.ndarray, float]:
        """:meth:`__call__` from the frame's moment arms ``arms`` (mm, lines x every coordinate)
        and, with ``force_length``, the lines' path ``lengths`` (mm)."""
        solved = self.solve(arms, tau, lengths=lengths)
        return solved.forces, solved.residuals, kkt_violation(solved.problem, solved.solution, multipliers=solved.multipliers)

    def solve(self, arms, tau, *, lengths=None) -> _Solved:
        """:meth:`share` without the KKT check -- what :func:`static_optimization` calls at each
        frame before checking all of them at once."""
        upper = self.full_capacity
        if self.units is not None:
            upper = np.array([rigid_tendon_capacity(unit, length) for unit, length in zip(self.units, lengths)])
        self.bounds = upper * self.max_forces
        tau = np.asarray(tau, float)
        moments = arms[:, self.columns].T * self.newton_metres
        torques = tau[self.columns] / 1000.0
        witness = None
        if not moments.any():
            problem, solution = _Frame(self.strengths, moments, np.zeros_like(torques), self.power, upper), np.zeros(len(upper))
        elif self.solver == "daqp":
            self.active_set.multipliers = None
            problem, solution = self.active_set(_Frame(self.strengths, moments, torques, self.power, upper))
            witness = self.active_set.multipliers if self.power == 2 else None
        else:
            problem = _Frame(self.strengths, moments, _reachable(moments, torques, upper), self.power, upper)
            solution = _solve_qp(problem, self.solver, self.previous)
        self.previous = solution
        if self.power != 2:
            solution = _solve_power(problem, solution)
        forces = solution * self.max_forces
        return _Solved(problem, solution, witness, forces, tau - forces @ arms)

    def _reference_stages(self, problem: _Frame) -> tuple[_Frame, np.ndarray]:
        """The reference stages (BVLS, then Clarabel), for a frame DAQP fails on."""
        problem = _Frame(problem.strength, problem.moments, _reachable(problem.moments, problem.target, problem.upper), problem.power,
                         problem.upper)
        return problem, _solve_qp(problem, "clarabel", None)


class _ActiveSetStages:
    """The ``p = 2`` stages of one frame by DAQP (see the module docstring), each warm-started
    from the previous frame's; ``reference`` takes a frame DAQP fails on."""

    def __init__(self, strengths: np.ndarray, *, reference):
        self.count, self.reference = len(strengths), reference
        self.hessian = np.diag(2 * strengths**2)
        # the arrays every frame's DAQP calls share
        self.zeros, self.no_rows = np.zeros(self.count), np.zeros((0, self.count))
        self.bounds_only = np.full(self.count, DAQP_INEQUALITY, np.int32)
        self.senses: dict[int, np.ndarray] = {}
        self.previous_criterion = self.previous_residual = None
        #: whether the previous frame had residuals: then its neighbour most likely has too, and
        #: trying the criterion stage on the whole torque first would only find it infeasible
        self.had_residuals = False
        #: the last criterion stage's equality multipliers (N m per unit stress^2; 0 on empty rows)
        self.multipliers = None

    def __call__(self, problem: _Frame) -> tuple[_Frame, np.ndarray]:
        """The frame's problem with its reachable target (stage 1) and the criterion's solution."""
        # a coordinate no line acts on is an empty row: kept out of DAQP's equalities (its target
        # is reachable only when zero)
        acting = problem.moments.any(axis=1)
        if not self.had_residuals and not problem.target[~acting].any():
            solution = self._criterion(problem, acting)
            if solution is not None:
                return problem, solution
        best = self._least_squares(problem)
        if best is None:
            return self.reference(problem)
        reachable = _Frame(problem.strength, problem.moments, problem.moments @ best, problem.power, problem.upper)
        self.had_residuals = bool(np.abs(reachable.target - problem.target).max() > DAQP_OPTIONS["primal_tol"])
        solution = self._criterion(reachable, acting)
        return (reachable, solution) if solution is not None else self.reference(problem)

    def _criterion(self, problem: _Frame, acting: np.ndarray) -> np.ndarray | None:
        """``min sum (k x)^2`` subject to ``moments x = target`` and the bounds, ``None`` when
        DAQP finds no solution (infeasible: the residual stage is needed)."""
        import daqp

        rows = int(acting.sum())
        if rows not in self.senses:
            self.senses[rows] = np.concatenate([self.bounds_only, np.full(rows, DAQP_EQUALITY, np.int32)])
        every = rows == len(acting)
        target = problem.target if every else problem.target[acting]
        solution, _, status, info = daqp.solve(self.hessian, self.zeros, np.ascontiguousarray(problem.moments if every else problem.moments[acting]),
                                               np.concatenate([problem.upper, target]), np.concatenate([self.zeros, target]), self.senses[rows],
                                               **self._start_criterion(rows), **DAQP_OPTIONS)
        if status != DAQP_OPTIMAL:
            return None
        self.previous_criterion = info["lam"]
        if every:
            self.multipliers = info["lam"][self.count:]
        else:
            self.multipliers = np.zeros(len(acting))
            self.multipliers[acting] = info["lam"][self.count:]
        return np.clip(solution, 0.0, problem.upper)

    def _least_squares(self, problem: _Frame) -> np.ndarray | None:
        """Stage 1: ``min |moments x - target|`` over the bounds, ``None`` if DAQP fails."""
        import daqp

        moments = problem.moments
        best, _, status, _ = daqp.solve(moments.T @ moments, -moments.T @ problem.target, self.no_rows, problem.upper, self.zeros, self.bounds_only,
                                        **({} if self.previous_residual is None else {"primal_start": self.previous_residual}),
                                        **DAQP_LEAST_SQUARES_OPTIONS)
        if status != DAQP_OPTIMAL:
            return None
        self.previous_residual = best = np.clip(best, 0.0, problem.upper)
        return best

    def _start_criterion(self, rows: int) -> dict:
        """The previous frame's multipliers as the criterion stage's start (its active set):
        measured ~2x faster than its solution as a primal start."""
        previous = self.previous_criterion
        return {"dual_start": previous} if previous is not None and len(previous) == self.count + rows else {}


def chosen_names(names, available: list[str], what: str, option: str) -> list[str]:
    """``names`` (all of ``available`` when ``None``), checked against ``available`` and
    deduplicated; an unknown or empty choice is a one-line error naming ``option``."""
    if names is None:
        return list(available)
    unknown = [n for n in names if n not in available]
    if unknown:
        raise WorkbenchError(f"{option}: no {what} {unknown[0]!r} in the model")
    if not names:
        raise WorkbenchError(f"{option}: name at least one {what}")
    return list(dict.fromkeys(names))


def _capacities(model, lines: list[str], strength_mpa: float | None) -> tuple[np.ndarray, np.ndarray]:
    """``F_max = k PCSA`` (N) and ``k`` (MPa) per line; a line without PCSA is an error."""
    forces, strengths = [], []
    for name in lines:
        line = model.action_line(name)
        if line.pcsa_cm2 is None:
            raise WorkbenchError(f"action line {name!r}: has no PCSA, so no maximal force (set pcsa_cm2)")
        strength = strength_mpa if strength_mpa is not None else model.muscle_of(name).strength_mpa
        forces.append(max_isometric_force(model, name) * strength / model.muscle_of(name).strength_mpa)
        strengths.append(strength)
    return np.array(forces), np.array(strengths)


def _reachable(moments: np.ndarray, target: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Stage 1 by BVLS (scipy's ``lsq_linear``): the generalised forces (N m) nearest ``target``
    that ``moments @ x`` reaches over ``0 <= x <= upper``."""
    from scipy.optimize import lsq_linear

    # bvls needs lower < upper: a line with no capacity left is held at 0
    free = upper > 1e-12
    best = np.zeros(len(upper))
    if free.any():
        best[free] = lsq_linear(moments[:, free], target, bounds=(0.0, upper[free]), method="bvls", tol=1e-13).x
    return moments @ np.clip(best, 0.0, upper)


def _solve_power(problem: _Frame, start: np.ndarray) -> np.ndarray:
    """The p > 2 criterion by SLSQP from the p = 2 solution, the equality rows no line can act
    on dropped; judged by the KKT check, not by SLSQP's own line-search verdict (which gives up
    near an optimum it has already reached)."""
    from scipy.optimize import minimize

    count = len(problem.strength)
    rows = np.abs(problem.moments).max(axis=1) > 0
    moments, target = problem.moments[rows], problem.target[rows]
    result = minimize(problem.objective, start, jac=problem.gradient, method="SLSQP", bounds=list(zip(np.zeros(count), problem.upper)),
                      constraints=[{"type": "eq", "fun": lambda x: moments @ x - target, "jac": lambda x: moments}],
                      options={"ftol": 1e-14, "maxiter": 1000})
    solution = np.clip(result.x, 0.0, problem.upper)
    if kkt_violation(problem, solution) > KKT_TOLERANCE:
        raise WorkbenchError(f"the p = {problem.power} criterion did not converge ({result.message})")
    return solution


def _solve_qp(problem: _Frame, solver: str, start) -> np.ndarray:
    """``min sum (k x)^2`` subject to ``moments x = target``, ``0 <= x <= upper`` by ``solver``
    through qpsolvers, polished."""
    import qpsolvers
    from scipy import sparse

    weights = problem.strength**2
    count = len(weights)
    lower, upper = np.zeros(count), problem.upper
    solution = qpsolvers.solve_qp(sparse.diags(2 * weights).tocsc(), np.zeros(count), A=sparse.csc_matrix(problem.moments),
                                  b=problem.target, lb=lower, ub=upper, solver=solver,
                                  initvals=start if solver == "osqp" else None, **SOLVER_OPTIONS[solver])
    if solution is None:
        raise WorkbenchError(f"the {solver} solver found no solution (a badly scaled frame)")
    return _polish(weights, problem, np.clip(solution, lower, upper))


def _polish(weights: np.ndarray, problem: _Frame, x: np.ndarray, *, active: float = 1e-6) -> np.ndarray:
    """Solve the equality-constrained QP exactly on the solver's active set (the bounds it
    reached held fixed), as OSQP's polishing does; keep the solver's answer if that leaves the box."""
    fixed = (x <= active) | (x >= problem.upper - active)
    held = np.where(x >= problem.upper - active, problem.upper, 0.0) * fixed
    free = ~fixed
    if not free.any():
        return held
    matrix = problem.moments[:, free]
    remainder = problem.target - problem.moments[:, fixed] @ held[fixed]
    inverse = 1.0 / (2 * weights[free])
    polished = held.copy()
    polished[free] = inverse * (matrix.T @ (np.linalg.pinv((matrix * inverse) @ matrix.T) @ remainder))
    inside = (polished[free] >= -1e-12).all() and (polished[free] <= problem.upper[free] + 1e-12).all()
    before = np.abs(problem.moments @ x - problem.target).max(initial=0.0)
    if inside and np.abs(problem.moments @ np.clip(polished, 0, problem.upper) - problem.target).max(initial=0.0) <= max(before, 1e-12):
        return np.clip(polished, 0.0, problem.upper)
    return x


def kkt_violation(problem: _Frame, x: np.ndarray, *, multipliers: np.ndarray | None = None) -> float:
    """Largest violation of the KKT conditions of the criterion stage at ``x`` (normalised
    units): primal feasibility (equality, bounds) and stationarity ``g + M^T nu - mu_low +
    mu_high = 0`` with ``mu >= 0`` only on the active bounds.  The conditions are evaluated here,
    whatever produced ``x``: ``multipliers`` is only a candidate ``nu`` (the solver's; by least
    squares on the free variables when ``None``), the bounds' ``mu`` follow from it, and when it
    does not certify the point the multipliers are recovered by a non-negative least squares
    over all of them (scipy's ``nnls``), so a bad candidate cannot hide a violation -- it can
    only cost the nnls."""
    return float(kkt_violations([problem], np.asarray(x)[None], [multipliers])[0])


def kkt_violations(problems: list[_Frame], solutions: np.ndarray, multipliers: list, *, active: float = 1e-6) -> np.ndarray:
    """:func:`kkt_violation` of many frames of one problem (same lines, coordinates and
    criterion) at once: ``solutions`` one row per frame, ``multipliers`` a candidate (or
    ``None``) per frame."""
    moments = np.stack([p.moments for p in problems])
    targets = np.stack([p.target for p in problems])
    uppers = np.stack([p.upper for p in problems])
    gradients = problems[0].gradient(solutions)
    at_lower, at_upper = solutions <= active, solutions >= uppers - active
    free = ~(at_lower | at_upper)
    candidates = np.stack([np.linalg.lstsq(p.moments[:, f].T, -g[f], rcond=None)[0] if nu is None else nu
                           for p, f, g, nu in zip(problems, free, gradients, multipliers)])
    scales = np.maximum(1.0, np.abs(gradients).max(axis=1))
    feasibility = np.maximum.reduce([np.abs(np.einsum("fmn,fn->fm", moments, solutions) - targets).max(axis=1, initial=0.0),
                                     np.clip(-solutions, 0, None).max(axis=1), np.clip(solutions - uppers, 0, None).max(axis=1)])
    # what the bounds' multipliers must absorb: mu_low = stationary on the lower bounds, -mu_high on the upper ones
    stationary = gradients + np.einsum("fmn,fm->fn", moments, candidates)
    unbalanced = np.where(at_lower, np.clip(-stationary, 0, None), np.where(at_upper, np.clip(stationary, 0, None), np.abs(stationary)))
    unbalanced[at_lower & at_upper] = 0.0  # a line with no capacity: either sign of mu
    stationarity = unbalanced.max(axis=1) / scales
    for frame in np.flatnonzero(stationarity > KKT_TOLERANCE):
        fitted = _nnls_stationarity(problems[frame], gradients[frame], np.flatnonzero(at_lower[frame]), np.flatnonzero(at_upper[frame]))
        stationarity[frame] = min(stationarity[frame], fitted / scales[frame])
    return np.maximum(feasibility, stationarity)


def _nnls_stationarity(problem: _Frame, gradient: np.ndarray, at_lower: np.ndarray, at_upper: np.ndarray) -> float:
    """The smallest stationarity residual over every admissible set of multipliers."""
    from scipy.optimize import nnls

    count = len(gradient)
    # nu = nu_plus - nu_minus, both >= 0, so that the whole fit is a non-negative least squares
    system = np.hstack([problem.moments.T, -problem.moments.T, -np.eye(count)[:, at_lower], np.eye(count)[:, at_upper]])
    multipliers, _ = nnls(system, -gradient, maxiter=50 * system.shape[1])
    return float(np.abs(system @ multipliers + gradient).max())
