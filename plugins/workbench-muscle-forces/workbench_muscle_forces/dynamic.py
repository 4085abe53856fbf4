"""Dynamic optimisation: excitations, activations and forces of the action lines along a motion,
by direct collocation with CasADi + IPOPT (the approach of OpenSim Moco; seed §5.4.1, eq. 5.15-5.20).

The optimal control problem, on ``nodes`` equally spaced times of the motion (trapezoidal
collocation, as Moco's ``trapezoidal`` transcription):

* **controls** -- the excitations ``u_i`` in ``[a_min, 1]`` (seed eq. 5.19) and one reserve
  actuator ``r_j`` (N m, or N) per optimised coordinate;
* **states** -- the optimised coordinates ``q`` (rad / m), their rates ``qd`` and the activations
  ``a_i`` in ``[a_min, 1]``; the accelerations ``qdd`` are variables too (implicit dynamics, as
  Moco's ``implicit`` mode): ``M(q) qdd + b(q, qd) = A(q)^T F^T + r`` at every node (seed eq.
  5.16), the other coordinates following the motion as prescribed;
* **musculotendon** -- Zajac's units (:mod:`.musculotendon`: force-length, force-velocity,
  pennation, passive force), by default with a *rigid tendon*: the tendon force is then an
  algebraic function of ``a``, ``l_MT``, ``v_MT`` (:func:`.musculotendon.rigid_tendon_force`) and
  eq. 5.15's tendon-force state is not needed.  ``tendon="compliant"`` makes the normalised fibre
  lengths states and their velocities controls, with the tendon equilibrium ``f_T(eps) = (a f_L
  f_V + f_PE) cos alpha`` imposed at every node (the implicit form of eq. 5.15, as Moco's);
* **activation dynamics** ``da/dt = (u - a)(u / tau_rise + (1 - u) / tau_fall)`` (seed eq. 5.17,
  :func:`.musculotendon.activation_rate`);
* **boundary conditions** -- ``q`` and ``qd`` of the first node are the motion's (eq. 5.18);
  the first activations are free;
* **objective** (seed eq. 5.20), integrated by the trapezoidal rule over the nodes:
  ``C1 sum_i (F_i / PCSA_i)^p + C2 |q - q_d|^2 + C3 |qd - qd_d|^2 + C_r |r|^2 + C_u |u|^2``
  with the weights of :class:`DynamicWeights`.  The stress term has the static criterion's
  exponent ``p`` (2 by default): eq. 5.20 as printed has ``p = 1``, which makes the sharing a
  linear programme (one line at a time, the one with the largest ``PCSA x moment arm``) and
  contradicts the seed's own finding that dynamic and static optimisation give close forces.

The multibody terms (Pinocchio's RNEA) and the path geometry (lengths and moment arms through
the wrapped paths, :mod:`workbench_dynamics.moment_arms`) are not CasADi expressions; they enter
as local models at every node, re-expanded at each solution until the exact dynamics hold
(:class:`_Problem`), so that each NLP is pure CasADi and IPOPT (shipped inside the casadi wheel,
MUMPS) has the exact Hessian.  The initial guess is the static optimisation with
``force_length`` at the nodes (activations from its forces, reserves from its residuals) and
the reference motion.

CasADi is imported only here (never together with OpenSim in one process).
"""

from __future__ import annotations

import time as clock
from dataclasses import asdict, dataclass, field

import numpy as np

from workbench.errors import WorkbenchError

from workbench_dynamics.moment_arms import moment_arms_along, path_lengths_along
from workbench_dynamics.motion import Motion, Trajectory
from workbench_dynamics.multibody import Multibody

from workbench_muscle_forces import musculotendon as mt
from workbench_muscle_forces.static import CRITERIA, chosen_names, static_optimization

TENDONS = ("rigid", "compliant")
#: IPOPT statuses accepted as a solution
SOLVED = ("Solve_Succeeded", "Solved_To_Acceptable_Level")
#: finite-difference step (rad / m) of the moment arms' derivatives
FD_STEP = 1e-6
#: largest exact dynamics defect accepted (N m / N) and the local models' expansions allowed
DEFECT_TOLERANCE = 1e-6
MAX_EXPANSIONS = 8
#: IPOPT's options (exact Hessian, MUMPS; ``sb`` silences its banner)
IPOPT_OPTIONS = {"print_level": 0, "sb": "yes", "tol": 1e-8, "acceptable_tol": 1e-6, "mu_strategy": "adaptive"}


@dataclass(frozen=True)
class DynamicWeights:
    """Weights of the objective (seed eq. 5.20), each per second of motion.

    Attributes
    ----------
    stress : float
        ``C1``, per MPa^p of ``sum (F / PCSA)^p``.
    tracking : float
        ``C2``, per rad^2 (or m^2) of ``|q - q_d|^2``: 1e4 makes a 1 deg error cost about
        what the stress of the whole elbow flexion with 10 kg does.
    tracking_rate : float
        ``C3``, per (rad/s)^2 of ``|qd - qd_d|^2``.
    reserve : float
        per (N m)^2 of the reserve actuators: large, so that they carry only what the lines cannot.
    excitation : float
        per unit excitation squared: a small regularisation, as Moco's control effort.
    excitation_rate : float
        per (1/s)^2 of the excitations' rate between nodes: suppresses the node-to-node zigzag of
        the controls that the trapezoidal rule cannot see (alternating excitations integrate to
        the same activation).
    """

    stress: float = 1.0
    tracking: float = 1e4
    tracking_rate: float = 10.0
    reserve: float = 1e3
    excitation: float = 1e-3
    excitation_rate: float = 1e-5


@dataclass
class DynamicResult:
    """The solved trajectory at the nodes.

    Attributes
    ----------
    time : ndarray
        Node times (s).
    lines, coordinates : list of str
        The action lines and the optimised coordinates (``JOINT.parameter``).
    forces : ndarray
        Tendon forces (N), nodes x lines.
    activations, excitations : ndarray
        ``a`` and ``u`` (dimensionless), nodes x lines.
    values, reference : ndarray
        Optimised and desired coordinates (deg / mm), nodes x coordinates.
    rates, accelerations : ndarray
        The optimised coordinates' first and second time derivatives (deg/s, deg/s^2 or mm/s,
        mm/s^2), nodes x coordinates.
    reserves : ndarray
        Reserve actuators (N mm / N), nodes x coordinates.
    max_forces : ndarray
        ``F_max`` (N) per line.
    static_forces : ndarray
        The static optimisation with ``force_length`` at the nodes (N), the initial guess.
    fibre_lengths : ndarray
        Fibre lengths ``l_M`` (mm), nodes x lines.
    report : dict
        Solver status, iterations, seconds, objective terms, weights.
    """

    time: np.ndarray
    lines: list[str]
    coordinates: list[str]
    forces: np.ndarray
    activations: np.ndarray
    excitations: np.ndarray
    values: np.ndarray
    reference: np.ndarray
    rates: np.ndarray
    accelerations: np.ndarray
    reserves: np.ndarray
    max_forces: np.ndarray
    static_forces: np.ndarray
    fibre_lengths: np.ndarray
    report: dict = field(default_factory=dict)

    @property
    def normalised(self) -> np.ndarray:
        """``F / F_max`` (dimensionless), nodes x lines."""
        return self.forces / self.max_forces

    @property
    def tracking_error(self) -> np.ndarray:
        """``q - q_d`` (deg / mm), nodes x coordinates."""
        return self.values - self.reference


def dynamic_optimization(body: Multibody, motion: Motion, *, lines: list[str] | None = None, coordinates: list[str] | None = None,
                         nodes: int = 21, criterion: str = "stress2", strength_mpa: float | None = None,
                         weights: DynamicWeights = DynamicWeights(), max_iterations: int = 1000, smoothing: float = 0.0,
                         tendon: str = "rigid") -> DynamicResult:
    """Solve the optimal control problem of the module docstring along ``motion``.

    Parameters
    ----------
    body : Multibody
        The model's multibody system (loads included).
    motion : Motion
        The desired motion (deg / mm per coordinate, time s); the coordinates not optimised
        follow it as prescribed.
    lines : list of str, optional
        The action lines (default: all of the model's).
    coordinates : list of str, optional
        The optimised coordinates (default: those the motion moves).  A coordinate that moves
        the scapula (whose thorax contact is not modelled here) is refused.
    nodes : int
        Collocation nodes over the motion's span (the seed used 21).
    criterion : {"stress2", "stress3"}
        The exponent ``p`` of the stress term.
    strength_mpa : float, optional
        Material strength ``k`` (MPa) of every line, instead of each muscle's own.
    weights : DynamicWeights
        The objective's weights.
    max_iterations : int
        IPOPT's iteration limit (per expansion of the local models).
    smoothing : float
        Spline smoothing of the motion (0: interpolating).
    tendon : {"rigid", "compliant"}
        Rigid tendons (the force an algebraic function of the states), or compliant ones: the
        normalised fibre lengths become states and their velocities controls, with the tendon
        equilibrium imposed at every node (implicit, as Moco's).

    Returns
    -------
    DynamicResult
        Forces (N), activations and excitations at the nodes, the solved coordinates (deg / mm)
        beside the desired ones, the reserves (N mm / N) and ``report``.
    """
    import casadi as ca

    if criterion not in CRITERIA:
        raise WorkbenchError(f"--criterion must be one of {', '.join(CRITERIA)}, got {criterion!r}")
    if tendon not in TENDONS:
        raise WorkbenchError(f"--tendon must be one of {', '.join(TENDONS)}, got {tendon!r}")
    if not (isinstance(nodes, int) and 3 <= nodes <= 500):
        raise WorkbenchError(f"--nodes must be an integer from 3 to 500, got {nodes!r}")
    model = body.source
    names = chosen_names(lines, [line.name for line in model.action_lines], "action line", "--lines")
    moving = [n for n, column in zip(motion.names, motion.values.T) if np.ptp(column) > 0]
    chosen = chosen_names(coordinates if coordinates is not None else (moving or None), list(body.names), "coordinate", "--coordinates")
    if coordinates is None and not moving:
        raise WorkbenchError("--coordinates: the motion moves no coordinate; name the ones to optimise")
    _refuse_contact_coordinates(body, chosen)
    units = mt.line_parameters(model, names, strength_mpa=strength_mpa)
    power = CRITERIA[criterion]
    columns = [body.names.index(n) for n in chosen]
    started = clock.perf_counter()

    # the reference at the nodes, in body units (rad / m) and in the motion's units (deg / mm)
    times = np.linspace(motion.time[0], motion.time[-1], nodes)
    step = times[1] - times[0]
    trajectory = Trajectory(motion, smoothing=smoothing)
    position, rate, acceleration = (_full(body, motion, trajectory(times, nu), nu) for nu in (0, 1, 2))
    q_ref, qd_ref, qdd_ref = (d * body.scales for d in (position, rate, acceleration))
    pcsa_mm2 = np.array([model.action_line(n).pcsa_cm2 * 100.0 for n in names])

    static = static_optimization(body, Motion(times, list(body.names), position), lines=names, coordinates=chosen,
                                 criterion=criterion, strength_mpa=strength_mpa, force_length=True, smoothing=smoothing)
    guess = np.clip(static.forces / np.maximum(static.bounds, 1e-9), mt.MINIMUM_ACTIVATION, 1.0)
    problem = _Problem(body, names, units, columns, q_ref, qd_ref, qdd_ref, step, power, pcsa_mm2, weights, tendon)
    iterate = {"q": q_ref[:, columns], "qd": qd_ref[:, columns], "qdd": qdd_ref[:, columns], "a": guess, "u": guess,
               "r": static.residuals[:, columns] / body.force_scales[columns]}
    if tendon == "compliant":
        iterate["lm"], iterate["vm"] = problem.rigid_fibres(iterate)
    history = []
    for outer in range(MAX_EXPANSIONS):
        solved, stats, objective = problem.solve(iterate, max_iterations)
        change = max(float(np.abs(solved[key] - iterate[key]).max()) for key in ("q", "qd", "qdd"))
        iterate = solved
        defect = problem.exact_defect(iterate)
        history.append({"iterations": int(stats["iter_count"]), "status": stats["return_status"], "expansion_change": change,
                        "dynamics_defect": defect})
        if stats["return_status"] not in SOLVED:
            raise WorkbenchError(f"dynamic optimisation: IPOPT stopped without a solution ({stats['return_status']}, "
                                 f"{stats['iter_count']} iterations); try more --nodes or fewer --lines")
        if defect <= DEFECT_TOLERANCE:
            break
    else:
        raise WorkbenchError(f"dynamic optimisation: the local models did not converge (dynamics defect {defect:.3g} N m "
                             f"after {MAX_EXPANSIONS} expansions)")
    forces = problem.exact_forces(iterate)
    fibres = iterate["lm"] if tendon == "compliant" else problem.rigid_fibres(iterate)[0]
    result = DynamicResult(
        time=times, lines=names, coordinates=chosen, forces=forces, activations=iterate["a"], excitations=iterate["u"],
        values=iterate["q"] / body.scales[columns], reference=position[:, columns], rates=iterate["qd"] / body.scales[columns],
        accelerations=iterate["qdd"] / body.scales[columns], reserves=iterate["r"] * body.force_scales[columns],
        max_forces=np.array([u.max_isometric_force_n for u in units]), static_forces=static.forces,
        fibre_lengths=fibres * np.array([u.optimal_fibre_length_mm for u in units]),
    )
    result.report = {
        "solver": f"ipopt (casadi {ca.__version__}), trapezoidal direct collocation, {tendon} tendon, exact Hessian of local models",
        "tendon": tendon, "tendon_equilibrium_residual": problem.equilibrium_residual(iterate),
        "status": history[-1]["status"], "iterations": sum(h["iterations"] for h in history), "expansions": history,
        "seconds": clock.perf_counter() - started, "nodes": nodes, "criterion": criterion, "weights": asdict(weights),
        "objective": objective, "dynamics_defect_n_m": history[-1]["dynamics_defect"],
        "tracking_error_max": {n: float(np.abs(result.tracking_error[:, i]).max()) for i, n in enumerate(chosen)},
        "reserve_max": {n: float(np.abs(result.reserves[:, i]).max()) for i, n in enumerate(chosen)},
        "static_difference_percent_of_peak": static_difference(result),
    }
    return result


def _refuse_contact_coordinates(body: Multibody, chosen: list[str]) -> None:
    """A coordinate that moves a bone of a loop-closing (scapulo-thoracic) contact is refused:
    the contact's force is not part of the optimisation's dynamics."""
    model = body.pin_model
    for joint in body.source.joints:
        placement = body.bone_placements.get(joint.moving_bone, (0,))[0] if joint.closes_loop else 0
        if placement == 0:
            continue
        supporting = {model.joints[j].idx_v for j in model.supports[placement] if j > 0}
        for name in chosen:
            if body.names.index(name) in supporting:
                raise WorkbenchError(f"--coordinates: {name} moves the {joint.moving_bone}, whose contact {joint.name} the dynamic "
                                     "optimisation does not model; optimise joints distal to it (GH, UH, UR)")


def static_difference(result: DynamicResult) -> dict[str, float]:
    """Per line, the largest ``|F_dynamic - F_static|`` over the nodes as a percentage of the
    static force's peak (the static optimisation with force-length, at the same nodes)."""
    peaks = np.maximum(result.static_forces.max(axis=0), 1e-12)
    difference = np.abs(result.forces - result.static_forces).max(axis=0) / peaks * 100
    return {name: float(d) for name, d in zip(result.lines, difference)}


def _full(body: Multibody, motion: Motion, table: np.ndarray, nu: int) -> np.ndarray:
    """Every coordinate's value (nu = 0) or derivative at the nodes, from the motion's columns
    (the coordinates the motion leaves out rest, still)."""
    table = np.atleast_2d(table).reshape(table.shape[0], -1)
    full = np.tile([c.rest if nu == 0 else 0.0 for c in body.coordinates], (table.shape[0], 1))
    for column, name in enumerate(motion.names):
        full[:, body.names.index(name)] = table[:, column]
    return full


class _Math:
    """CasADi's functions under numpy's names, for the curves of :mod:`.musculotendon`."""

    def __init__(self):
        import casadi as ca

        self.exp, self.log, self.sqrt, self.fmax, self.fmin = ca.exp, ca.log, ca.sqrt, ca.fmax, ca.fmin
        self.where = ca.if_else


class _Problem:
    """The collocation NLP on local models of the skeleton, re-expanded until exact.

    Per node ``k``, around the current iterate ``(q~, qd~, qdd~)`` of the optimised coordinates:

    * path lengths to second order, ``l(q) = l~ - A~ d + d^T H d / 2`` (``d = q - q~``; ``A~`` the
      exact moment arms, ``H = -dA/dq`` by central differences of them), and the moment arms as
      its exact derivative ``A(q) = A~ - H d`` -- so the lines do work consistently with their
      lengths (the polynomial path models of Falisse et al. 2019, here local);
    * the inverse dynamics to first order, ``tau~ + dtau/dq d + dtau/dqd d' + M d''`` (Pinocchio's
      analytical RNEA derivatives);
    * the prescribed coordinates' share of the path rates, to first order in ``d``.

    Each NLP is pure CasADi (IPOPT with the exact Hessian); after a solve the models are
    expanded again at the solution, until the exact dynamics (:meth:`exact_defect`, evaluated
    with Pinocchio and the wrapped paths) hold to :data:`DEFECT_TOLERANCE` at every node.
    """

    def __init__(self, body, names, units, columns, q_ref, qd_ref, qdd_ref, step, power, pcsa_mm2, weights, tendon="rigid"):
        self.body, self.names, self.units, self.columns, self.tendon = body, names, units, columns, tendon
        self.q_ref, self.qd_ref, self.qdd_ref = q_ref, qd_ref, qdd_ref
        self.step, self.power, self.pcsa_mm2, self.weights = step, power, pcsa_mm2, weights
        self.others = [j for j in range(len(body.names)) if j not in columns]
        self.length_units = np.array([1.0 if c.rotational else 1000.0 for c in body.coordinates])
        self.force_scales = body.force_scales[columns]

    def _full(self, k, iterate):
        """Full-model ``(q, qd, qdd)`` (rad / m) at node ``k``: the iterate's optimised coordinates."""
        state = [self.q_ref[k].copy(), self.qd_ref[k].copy(), self.qdd_ref[k].copy()]
        for full, key in zip(state, ("q", "qd", "qdd")):
            full[self.columns] = iterate[key][k]
        return state

    def _geometry(self, qs, nodes):
        """Exact ``(A over the optimised coordinates mm, l_MT mm, path rates mm/s the prescribed
        coordinates cause)`` at each row of ``qs`` (rad / m), row ``i`` at node ``nodes[i]``: one
        array over the rows each, all the rows' paths computed at once."""
        arms = moment_arms_along(self.body, qs, lines=self.names)
        rates = self.qd_ref[nodes][:, self.others] * self.length_units[self.others]
        prescribed = -np.einsum("rlo,ro->rl", arms[:, :, self.others], rates)
        return arms[:, :, self.columns], path_lengths_along(self.body, qs, lines=self.names), prescribed

    def _expansion(self, k, iterate):
        """The local models of node ``k`` around the iterate (numpy coefficients)."""
        import pinocchio as pin

        q, qd, qdd = self._full(k, iterate)
        count = len(self.columns)
        # rows: q, then q + delta and q - delta along each optimised coordinate
        steps = np.zeros((count, len(q)))
        steps[np.arange(count), self.columns] = FD_STEP
        postures = np.concatenate([q[None], (q + steps[:, None] * [[1.0], [-1.0]]).reshape(-1, len(q))])
        arms, lengths, prescribed = self._geometry(postures, np.full(len(postures), k))
        hessians = -(arms[1::2] - arms[2::2]).transpose(1, 2, 0) / (2 * FD_STEP)
        prescribed_slope = (prescribed[1::2] - prescribed[2::2]).T / (2 * FD_STEP)
        arms, lengths, prescribed = arms[0], lengths[0], prescribed[0]
        hessians = (hessians + hessians.transpose(0, 2, 1)) / 2
        dq, dv, da = pin.computeRNEADerivatives(self.body.pin_model, self.body.data, q, qd, qdd)
        mass = np.triu(da) + np.triu(da, 1).T
        tau = pin.rnea(self.body.pin_model, self.body.data, q, qd, qdd)
        c = self.columns
        return {"q": q[c], "qd": qd[c], "qdd": qdd[c], "arms": arms, "lengths": lengths, "hessians": hessians,
                "prescribed": prescribed, "prescribed_slope": prescribed_slope, "tau": tau[c], "dq": dq[np.ix_(c, c)],
                "dv": dv[np.ix_(c, c)], "mass": mass[np.ix_(c, c)]}

    def _force(self, xp, activation, lengths, velocities):
        import casadi as ca

        return ca.vertcat(*[mt.rigid_tendon_force(unit, activation[i], lengths[i], velocities[i], xp) for i, unit in enumerate(self.units)])

    def _compliant(self, opti, xp, activation, lengths, fibres, speeds):
        """Tendon forces (N) of the compliant units at one node, their equilibrium (tendon force =
        pennated fibre force) imposed: ``fibres`` the normalised fibre lengths ``l~`` (states),
        ``speeds`` the normalised fibre velocities ``v~`` (controls, implicit as Moco's)."""
        import casadi as ca

        forces = []
        for i, unit in enumerate(self.units):
            fibre = fibres[i] * unit.optimal_fibre_length_mm
            along = ca.sqrt(fibre**2 - unit.thickness_mm**2)
            cosine = along / fibre
            strain = (lengths[i] - along) / unit.tendon_slack_length_mm - 1.0
            tendon = mt.tendon_force_length(strain, unit.tendon_strain_at_max, xp)
            pulled = activation[i] * mt.active_force_length(fibres[i], xp) * mt.force_velocity(speeds[i], xp) + mt.passive_force_length(fibres[i], xp)
            opti.subject_to(tendon - pulled * cosine == 0)
            forces.append(unit.max_isometric_force_n * tendon)
        return ca.vertcat(*forces)

    def solve(self, iterate, max_iterations):
        """One NLP on the models expanded at ``iterate``; returns the solution (numpy, nodes first),
        IPOPT's statistics and the objective's terms."""
        import casadi as ca

        nodes, n_c, n_l = len(self.q_ref), len(self.columns), len(self.names)
        weights, step, xp = self.weights, self.step, _Math()
        opti = ca.Opti()
        Q, QD, QDD, R = (opti.variable(n_c, nodes) for _ in range(4))
        A, U = opti.variable(n_l, nodes), opti.variable(n_l, nodes)
        compliant = self.tendon == "compliant"
        if compliant:
            LM, VM = opti.variable(n_l, nodes), opti.variable(n_l, nodes)
        forces, rates = [], []
        for k in range(nodes):
            e = self._expansion(k, iterate)
            d = Q[:, k] - e["q"]
            arms = ca.DM(e["arms"]) - ca.horzcat(*[ca.mtimes(ca.DM(e["hessians"][:, :, j]), d) for j in range(n_c)]) if n_c > 1 else \
                ca.DM(e["arms"]) - ca.DM(e["hessians"][:, :, 0]) * d
            lengths = ca.vertcat(*[e["lengths"][i] - ca.dot(ca.DM(e["arms"][i]), d) + ca.bilin(ca.DM(e["hessians"][i]), d, d) / 2
                                   for i in range(n_l)])
            velocities = -ca.mtimes(arms, QD[:, k] * self.length_units[self.columns]) + e["prescribed"] + ca.mtimes(ca.DM(e["prescribed_slope"]), d)
            force = self._compliant(opti, xp, A[:, k], lengths, LM[:, k], VM[:, k]) if compliant else self._force(xp, A[:, k], lengths, velocities)
            forces.append(force)
            tau = e["tau"] + ca.mtimes(ca.DM(e["dq"]), d) + ca.mtimes(ca.DM(e["dv"]), QD[:, k] - e["qd"]) + ca.mtimes(ca.DM(e["mass"]), QDD[:, k] - e["qdd"])
            opti.subject_to(tau - ca.mtimes(arms.T, force) / self.force_scales - R[:, k] == 0)
            rates.append(mt.activation_rate(U[:, k], A[:, k]))
        for k in range(nodes - 1):
            opti.subject_to(Q[:, k + 1] - Q[:, k] == step / 2 * (QD[:, k] + QD[:, k + 1]))
            opti.subject_to(QD[:, k + 1] - QD[:, k] == step / 2 * (QDD[:, k] + QDD[:, k + 1]))
            opti.subject_to(A[:, k + 1] - A[:, k] == step / 2 * (rates[k] + rates[k + 1]))
            if compliant:
                opti.subject_to(LM[:, k + 1] - LM[:, k] == step / 2 * self.vmax * (VM[:, k] + VM[:, k + 1]))
        if compliant:
            opti.subject_to(opti.bounded(np.tile(self.shortest, nodes), ca.vec(LM), 1.8))
            opti.subject_to(opti.bounded(-1.0, ca.vec(VM), 1.0))
        opti.subject_to(Q[:, 0] == self.q_ref[0, self.columns])
        opti.subject_to(QD[:, 0] == self.qd_ref[0, self.columns])
        opti.subject_to(opti.bounded(mt.MINIMUM_ACTIVATION, ca.vec(A), 1.0))
        opti.subject_to(opti.bounded(mt.MINIMUM_ACTIVATION, ca.vec(U), 1.0))
        for row, j in enumerate(self.columns):
            c = self.body.coordinates[j]
            opti.subject_to(opti.bounded(c.min * c.scale, Q[row, :], c.max * c.scale))
        quadrature = np.full(nodes, step)
        quadrature[[0, -1]] = step / 2
        q_ref, qd_ref = self.q_ref[:, self.columns], self.qd_ref[:, self.columns]
        terms = {
            "stress": weights.stress * sum(quadrature[k] * ca.sum1((forces[k] / self.pcsa_mm2) ** self.power) for k in range(nodes)),
            "tracking": weights.tracking * sum(quadrature[k] * ca.sumsqr(Q[:, k] - q_ref[k]) for k in range(nodes)),
            "tracking_rate": weights.tracking_rate * sum(quadrature[k] * ca.sumsqr(QD[:, k] - qd_ref[k]) for k in range(nodes)),
            "reserve": weights.reserve * sum(quadrature[k] * ca.sumsqr(R[:, k]) for k in range(nodes)),
            "excitation": weights.excitation * sum(quadrature[k] * ca.sumsqr(U[:, k]) for k in range(nodes)),
            "excitation_rate": weights.excitation_rate * sum(step * ca.sumsqr((U[:, k + 1] - U[:, k]) / step) for k in range(nodes - 1)),
        }
        opti.minimize(sum(terms.values()))
        variables = [(Q, "q"), (QD, "qd"), (QDD, "qdd"), (A, "a"), (U, "u"), (R, "r")] + ([(LM, "lm"), (VM, "vm")] if compliant else [])
        for variable, key in variables:
            opti.set_initial(variable, np.asarray(iterate[key]).T)
        opti.solver("ipopt", {"print_time": False}, IPOPT_OPTIONS | {"max_iter": max_iterations})
        try:
            solution = opti.solve()
        except RuntimeError:
            stats = opti.stats()
            return iterate, {"return_status": stats.get("return_status", "unknown"), "iter_count": stats.get("iter_count", 0)}, {}
        value = solution.value

        def table(variable, rows):
            return np.asarray(value(variable)).reshape(rows, nodes).T

        solved = {key: table(variable, n_c if key in ("q", "qd", "qdd", "r") else n_l) for variable, key in variables}
        return solved, solution.stats(), {name: float(value(term)) for name, term in terms.items()}

    @property
    def vmax(self) -> np.ndarray:
        """``v_max`` per line (optimal lengths per second)."""
        return np.array([u.max_contraction_velocity for u in self.units])

    @property
    def shortest(self) -> np.ndarray:
        """The normalised fibre length's lower bound per line: 0.2, or just above the thickness."""
        return np.array([max(0.2, 1.001 * u.thickness_mm / u.optimal_fibre_length_mm) for u in self.units])

    def exact_paths(self, iterate) -> tuple[np.ndarray, np.ndarray]:
        """Path lengths (mm) and their rates (mm/s), nodes x lines, of the iterate on the exact geometry."""
        states = [self._full(k, iterate) for k in range(len(self.q_ref))]
        arms, lengths, prescribed = self._geometry(np.array([q for q, _, _ in states]), np.arange(len(states)))
        speeds = np.array([qd[self.columns] for _, qd, _ in states]) * self.length_units[self.columns]
        return lengths, -np.einsum("klc,kc->kl", arms, speeds) + prescribed

    def rigid_fibres(self, iterate) -> tuple[np.ndarray, np.ndarray]:
        """Normalised fibre lengths and velocities (nodes x lines) of rigid tendons along the
        iterate: the compliant problem's initial guess."""
        lengths, rates = self.exact_paths(iterate)
        along = lengths - np.array([u.tendon_slack_length_mm for u in self.units])
        fibre = np.hypot(along, [u.thickness_mm for u in self.units])
        optimal = np.array([u.optimal_fibre_length_mm for u in self.units])
        return fibre / optimal, rates * along / fibre / (self.vmax * optimal)

    def exact_forces(self, iterate) -> np.ndarray:
        """Tendon forces (N, nodes x lines) of the iterate on the exact path geometry."""
        lengths, rates = self.exact_paths(iterate)
        if self.tendon == "compliant":
            return np.array([[mt.compliant_tendon_force(unit, lengths[k, i], iterate["lm"][k, i] * unit.optimal_fibre_length_mm)
                              for i, unit in enumerate(self.units)] for k in range(len(lengths))])
        return np.array([[mt.rigid_tendon_force(unit, iterate["a"][k, i], lengths[k, i], rates[k, i]) for i, unit in enumerate(self.units)]
                         for k in range(len(lengths))])

    def equilibrium_residual(self, iterate) -> float:
        """Largest ``|tendon_equilibrium_residual|`` (x F_max) of the compliant units at the nodes, on
        the exact paths (numpy, :mod:`.musculotendon`); 0 for rigid tendons."""
        if self.tendon != "compliant":
            return 0.0
        lengths, _ = self.exact_paths(iterate)
        return float(max(abs(mt.tendon_equilibrium_residual(unit, iterate["a"][k, i], lengths[k, i], iterate["lm"][k, i] * unit.optimal_fibre_length_mm,
                                                            iterate["vm"][k, i] * unit.max_contraction_velocity * unit.optimal_fibre_length_mm))
                             for k in range(len(lengths)) for i, unit in enumerate(self.units)))

    def exact_defect(self, iterate) -> float:
        """Largest ``|tau(q, qd, qdd) - A^T F / 1000 - r|`` (N m / N) over the nodes, on the exact
        multibody (Pinocchio RNEA) and path geometry: zero when the local models are exact."""
        import pinocchio as pin

        forces = self.exact_forces(iterate)
        states = [self._full(k, iterate) for k in range(len(self.q_ref))]
        arms = self._geometry(np.array([q for q, _, _ in states]), np.arange(len(states)))[0]
        worst = 0.0
        for k, (q, qd, qdd) in enumerate(states):
            tau = pin.rnea(self.body.pin_model, self.body.data, q, qd, qdd)[self.columns]
            worst = max(worst, float(np.abs(tau - arms[k].T @ forces[k] / self.force_scales - iterate["r"][k]).max()))
        return worst
