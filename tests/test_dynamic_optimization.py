"""Dynamic optimisation (issue 14, item 3) on the seed's 1-DOF three-line elbow: the exact
dynamics, tracking, the static optimisation at the same nodes, the closed form of the sharing,
and an independent integration of the activation dynamics."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import elbow_template_and_motion
from conftest import workbench_cli as cli

pytest.importorskip("pinocchio")
pytest.importorskip("casadi")

from workbench.errors import WorkbenchError  # noqa: E402
from workbench.model.template import upper_limb  # noqa: E402
from workbench_dynamics.moment_arms import moment_arms, path_lengths  # noqa: E402
from workbench_dynamics.motion import Motion, minimum_jerk  # noqa: E402
from workbench_dynamics.multibody import PointLoad, build_multibody  # noqa: E402
from workbench_muscle_forces import musculotendon as mt  # noqa: E402
from workbench_muscle_forces.dynamic import dynamic_optimization  # noqa: E402
from workbench_muscle_forces.static import static_optimization  # noqa: E402

THREE = ["biceps_long_head", "brachialis", "brachioradialis"]
WRIST = (490.0, 117.0, -752.0)
ELBOW = "UH.theta_u"


def _arm(kg):
    model, files = upper_limb()
    return build_multibody(model, density_kg_m3=1100, meshes={b.name: files[b.mesh] for b in model.bones}, loads=[PointLoad(kg, "radius", WRIST)])


def _flexion():
    """Elbow flexion 45 -> 135 deg (UH.theta_u -45 -> -135, flexion negative) in 1 s, minimum jerk."""
    time, values = minimum_jerk([-45.0], [-135.0], 1.0, rate_hz=100)
    return Motion(time, [ELBOW], values)


@pytest.fixture(scope="module")
def elbow():
    body = _arm(2.0)
    return body, dynamic_optimization(body, _flexion(), lines=THREE, nodes=21)


def _full(body, result, values):
    table = np.tile([c.rest for c in body.coordinates], (len(result.time), 1))
    table[:, body.names.index(ELBOW)] = values
    return table


def test_the_solution_satisfies_the_exact_dynamics(elbow):
    """Recomputed here: Pinocchio's RNEA at the solution equals the lines' torque plus the reserve,
    and the forces are the rigid-tendon units' at the exact path lengths and rates."""
    import pinocchio as pin

    body, result = elbow
    units = mt.line_parameters(body.source, THREE)
    column = body.names.index(ELBOW)
    q, qd, qdd = (_full(body, result, v) * body.scales for v in (result.values[:, 0], result.rates[:, 0], result.accelerations[:, 0]))
    qd[:, [j for j in range(len(body.names)) if j != column]] = 0
    qdd[:, [j for j in range(len(body.names)) if j != column]] = 0
    for k in range(len(result.time)):
        arms = moment_arms(body, q[k], lines=THREE)[:, column]
        lengths = path_lengths(body, q[k], lines=THREE)
        forces = [mt.rigid_tendon_force(u, result.activations[k, i], lengths[i], -arms[i] * qd[k, column]) for i, u in enumerate(units)]
        assert np.allclose(forces, result.forces[k], rtol=1e-9, atol=1e-9)
        tau = pin.rnea(body.pin_model, body.data, q[k], qd[k], qdd[k])[column] * 1000  # N mm
        assert tau == pytest.approx(arms @ result.forces[k] + result.reserves[k, 0], abs=1e-3)
    assert result.report["status"] == "Solve_Succeeded"


def test_tracks_to_a_degree_and_matches_the_static_forces(elbow):
    """The seed (§5.4.1, Fig. 5.19): dynamic and static optimisation give close forces."""
    body, result = elbow
    assert np.abs(result.tracking_error).max() <= 1.0
    assert np.abs(result.reserves).max() < 1.0  # N mm: the lines carry the motion
    motion = Motion(result.time, list(body.names), _full(body, result, result.reference[:, 0]))
    for force_length in (False, True):
        static = static_optimization(body, motion, lines=THREE, coordinates=[ELBOW], force_length=force_length).forces
        peak = static.max(axis=0)
        assert (np.abs(result.forces - static) <= 0.15 * peak).all()
    assert max(result.report["static_difference_percent_of_peak"].values()) <= 15


def test_the_stress_share_follows_pcsa_times_moment_arm(elbow):
    """min sum (F/PCSA)^2 subject to sum r F = tau: the stresses F_i / PCSA_i are in proportion to
    PCSA_i r_i (the seed's explanation of Fig. 5.19) -- to 3 % of their sum at the nodes away
    from the start (activation dynamics, force-velocity and the excitation term perturb it)."""
    body, result = elbow
    pcsa = np.array([body.source.action_line(n).pcsa_cm2 for n in THREE])
    column = body.names.index(ELBOW)
    q = _full(body, result, result.values[:, 0]) * body.scales
    for k in range(3, len(result.time)):
        arms = -moment_arms(body, q[k], lines=THREE)[:, column]
        stress = result.forces[k] / pcsa
        expected = pcsa * arms / np.sum(pcsa * arms) * stress.sum()
        assert np.abs(stress - expected).max() <= 0.03 * stress.sum()


def test_the_activations_follow_the_excitations(elbow):
    """scipy integrates da/dt from the solution's first activations under its excitations,
    linear between the nodes (as the seed reconstructed them): the collocation's activations agree."""
    from scipy.integrate import solve_ivp

    _, result = elbow

    def rate(t, a):
        u = np.array([np.interp(t, result.time, result.excitations[:, i]) for i in range(len(a))])
        return mt.activation_rate(u, a)

    solution = solve_ivp(rate, (result.time[0], result.time[-1]), result.activations[0], t_eval=result.time, rtol=1e-9, atol=1e-11,
                         max_step=0.005)
    assert np.abs(solution.y.T - result.activations).max() < 0.02


def test_a_forward_simulation_of_the_controls_follows_the_solution(elbow):
    """Independent of the collocation: scipy integrates the forward dynamics (Pinocchio's mass
    matrix and bias, the Zajac units on the exact paths, eq. 5.17) under the solution's
    excitations and reserves, linear between the nodes, from its first state; the elbow follows
    the collocated trajectory to 0.5 deg (trapezoidal error on 21 nodes; 0.05 deg on 41)."""
    import pinocchio as pin
    from scipy.integrate import solve_ivp

    body, result = elbow
    units = mt.line_parameters(body.source, THREE)
    column = body.names.index(ELBOW)
    rest = body.rest()

    def rate(t, y):
        q, qd = rest.copy(), np.zeros_like(rest)
        q[column], qd[column] = y[0], y[1]
        arms = moment_arms(body, q, lines=THREE)[:, column]
        lengths = path_lengths(body, q, lines=THREE)
        forces = [mt.rigid_tendon_force(u, y[2 + i], lengths[i], -arms[i] * y[1]) for i, u in enumerate(units)]
        tau = (arms @ forces + np.interp(t, result.time, result.reserves[:, 0])) / 1000  # N m
        mass = pin.crba(body.pin_model, body.data, q)[column, column]
        bias = pin.rnea(body.pin_model, body.data, q, qd, np.zeros_like(q))[column]
        excitation = np.array([np.interp(t, result.time, result.excitations[:, i]) for i in range(len(THREE))])
        return np.concatenate([[y[1], (tau - bias) / mass], mt.activation_rate(excitation, y[2:])])

    start = np.concatenate([np.radians([result.values[0, 0], result.rates[0, 0]]), result.activations[0]])
    simulated = solve_ivp(rate, (result.time[0], result.time[-1]), start, t_eval=result.time, rtol=1e-8, atol=1e-10, max_step=0.005)
    assert np.abs(np.degrees(simulated.y[0]) - result.values[:, 0]).max() < 0.5


def test_compliant_tendons_stretch_as_their_closed_form_and_barely_change_the_forces(elbow):
    """--tendon compliant: at every node the tendon equilibrium holds (musculotendon's numpy
    residual), each fibre is the path minus a tendon stretched by ``eps_0 F / F_max`` (linear
    tendon, no pennation: ``l_M = l_MT - l_0^T (1 + eps_0 F / F_max)``), and the forces stay within
    2 % of peak of the rigid tendons' (the tendons stretch by under a millimetre)."""
    body, rigid = elbow
    result = dynamic_optimization(body, _flexion(), lines=THREE, nodes=21, tendon="compliant")
    assert result.report["tendon_equilibrium_residual"] < 1e-8 and np.abs(result.tracking_error).max() <= 1.0
    units = mt.line_parameters(body.source, THREE)
    q = _full(body, result, result.values[:, 0]) * body.scales
    for k in range(len(result.time)):
        lengths = path_lengths(body, q[k], lines=THREE)
        for i, unit in enumerate(units):
            stretched = unit.tendon_slack_length_mm * (1 + unit.tendon_strain_at_max * result.forces[k, i] / unit.max_isometric_force_n)
            assert result.fibre_lengths[k, i] == pytest.approx(lengths[i] - stretched, abs=1e-6)
            assert abs(mt.tendon_equilibrium_residual(unit, result.activations[k, i], lengths[i], result.fibre_lengths[k, i],
                                                      np.gradient(result.fibre_lengths[:, i], result.time)[k])) < 0.05
    assert (np.abs(result.forces - rigid.forces) <= 0.02 * rigid.forces.max(axis=0)).all()


def _capacity_and_demand(kg):
    """Along the reference flexion (every 0.05 s): the flexing torque (N m) the three lines give
    at full activation -- rigid tendons, force-length-velocity and passive force on the exact
    wrapped paths (``musculotendon.rigid_tendon_force``) -- and the inverse-dynamics torque the
    motion needs (Pinocchio's RNEA; minimum-jerk rates and accelerations in closed form)."""
    import pinocchio as pin

    body = _arm(kg)
    units = mt.line_parameters(body.source, THREE)
    column = body.names.index(ELBOW)
    time, (angle, rate, acceleration) = np.linspace(0.0, 1.0, 21), ([], [], [])
    for t in time:  # theta(t) = -45 - 90 s(t), s = 10 t^3 - 15 t^4 + 6 t^5
        angle.append(np.radians(-45 - 90 * (10 * t**3 - 15 * t**4 + 6 * t**5)))
        rate.append(np.radians(-90 * (30 * t**2 - 60 * t**3 + 30 * t**4)))
        acceleration.append(np.radians(-90 * (60 * t - 180 * t**2 + 120 * t**3)))
    capacity, demand = [], []
    for q_u, qd_u, qdd_u in zip(angle, rate, acceleration):
        q, qd, qdd = body.rest(), np.zeros(len(body.names)), np.zeros(len(body.names))
        q[column], qd[column], qdd[column] = q_u, qd_u, qdd_u
        arms = moment_arms(body, q, lines=THREE)[:, column]  # mm, flexion negative
        lengths = path_lengths(body, q, lines=THREE)
        forces = [mt.rigid_tendon_force(u, 1.0, lengths[i], -arms[i] * qd_u) for i, u in enumerate(units)]
        capacity.append(-(arms @ forces) / 1000)
        demand.append(-pin.rnea(body.pin_model, body.data, q, qd, qdd)[column])
    return time, np.array(capacity), np.array(demand)


def test_ten_kilograms_exceed_what_the_three_lines_can_give():
    """Why the seed's 10 kg case is an expected failure here: at full activation the three
    lines' flexing torque is below what the motion needs from 0.15 s to the end (shortening
    fibres lose force, and beyond ~120 deg the fibres are short), so no optimiser can track it
    without reserves; with 2 kg the same lines have more than twice the torque needed."""
    time, capacity, demand = _capacity_and_demand(10.0)
    short = time >= 0.15
    assert (capacity[short] < demand[short]).all(), np.c_[time, capacity, demand]
    assert capacity[-1] < 0.6 * demand[-1]  # 135 deg: about half
    _, capacity, demand = _capacity_and_demand(2.0)
    assert (capacity > 1.7 * demand).all(), np.c_[time, capacity, demand]


@pytest.mark.xfail(strict=True, reason="with 10 kg the three lines at full activation give less torque than the motion needs from 0.15 s "
                                       "on (test_ten_kilograms_exceed_what_the_three_lines_can_give; docs/muscle_forces.md)")
def test_the_seeds_ten_kilogram_case():
    body = _arm(10.0)
    result = dynamic_optimization(body, _flexion(), lines=THREE, nodes=21)
    assert np.abs(result.tracking_error).max() <= 1.0 and max(result.report["static_difference_percent_of_peak"].values()) <= 15


@pytest.mark.parametrize("options, message", [
    ({"lines": ["nope"]}, "--lines: no action line 'nope'"),
    ({"coordinates": ["XX.y"]}, "--coordinates: no coordinate 'XX.y'"),
    ({"nodes": 2}, "--nodes must be an integer from 3 to 500"),
    ({"criterion": "stress9"}, "--criterion must be one of"),
    ({"tendon": "elastic"}, "--tendon must be one of rigid, compliant"),
    ({"coordinates": ["SC.theta_c"]}, "--coordinates: SC.theta_c moves the scapula, whose contact"),
])
def test_bad_options_are_refused(options, message):
    body = _arm(0.0)
    with pytest.raises(WorkbenchError, match=message):
        dynamic_optimization(body, _flexion(), **({"lines": THREE} | options))


def test_command_writes_the_run_folder(tmp_path):
    model, motion = elbow_template_and_motion(tmp_path, -45.0, -135.0, 50)
    run = cli("model", "dynamic-optimization", model, "--motion", motion, "--lines", ",".join(THREE), "--nodes", 11,
              "--load", f"2@radius:{','.join(map(str, WRIST))}", "--out", tmp_path / "run")
    assert run.returncode == 0, run.stderr
    names = {"forces.csv", "forces_normalised.csv", "activations.csv", "excitations.csv", "tracking.csv", "report.json",
             "forces.png", "activations.png", "tracking.png"}
    assert names <= {p.name for p in (tmp_path / "run").iterdir()}
    assert (tmp_path / "run" / "forces.csv").read_text().splitlines()[0] == "time," + ",".join(THREE) + ",reserve.UH.theta_u"
    report = json.loads((tmp_path / "run" / "report.json").read_text())
    assert report["status"] == "Solve_Succeeded" and report["tracking_error_max"]["UH.theta_u"] <= 1.0
    bad = cli("model", "dynamic-optimization", model, "--motion", motion, "--lines", "nope", "--out", tmp_path / "bad")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "nope" in bad.stderr and not (tmp_path / "bad").exists()


def test_recipe_step_writes_the_run_folder(tmp_path):
    from workbench.model.entities import save_model
    from workbench.plugins import RunContext, get_step, validate_parameters

    model, meshes = upper_limb()
    save_model(model, tmp_path / "model.json", meshes=meshes)
    time, values = minimum_jerk([-45.0], [-100.0], 1.0, rate_hz=50)
    (tmp_path / "m.csv").write_text("time,UH.theta_u\n" + "".join(f"{t},{v}\n" for t, v in zip(time, values[:, 0])))
    step = get_step("muscles.dynamic_optimization")
    parameters = validate_parameters(step, {"lines": THREE, "nodes": 7, "density_kg_m3": 1100})
    written = step.run(RunContext(out_dir=tmp_path / "out", inputs={"topological_model": tmp_path / "model.json", "motion": tmp_path / "m.csv"}),
                       parameters)
    assert (written["muscle_dynamics"] / "report.json").is_file() and (written["muscle_dynamics"] / "forces.csv").is_file()
