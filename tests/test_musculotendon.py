"""Zajac's musculotendon model (issue 14, item 2) against closed forms and scipy's integrators."""

from __future__ import annotations

import math

import numpy as np
import pytest

from workbench.errors import WorkbenchError
from workbench_muscle_forces import musculotendon as mt
from workbench_muscle_forces.musculotendon import MusculotendonParameters

PENNATE = MusculotendonParameters("pennate", 500.0, 100.0, 200.0, pennation_deg=20.0)
PARALLEL = MusculotendonParameters("parallel", 300.0, 80.0, 120.0)


@pytest.mark.parametrize("parameters", [PENNATE, PARALLEL])
@pytest.mark.parametrize("activation", [0.01, 0.3, 1.0])
def test_isometric_force_at_optimal_length_is_f_max_times_activation(parameters, activation):
    alpha = math.radians(parameters.pennation_deg)
    at_optimal = parameters.tendon_slack_length_mm + parameters.optimal_fibre_length_mm * math.cos(alpha)
    force = mt.rigid_tendon_force(parameters, activation, at_optimal, 0.0)
    assert force == pytest.approx(parameters.max_isometric_force_n * activation * math.cos(alpha), rel=1e-12)


def test_the_curves_closed_forms():
    assert mt.force_velocity(0.0) == pytest.approx(1.0, abs=1e-15)
    assert mt.force_velocity(-1.0) == pytest.approx(0.0, abs=1e-15)
    assert mt.force_velocity(1e6) == pytest.approx(mt.LENGTHENING_ASYMPTOTE, rel=1e-5)
    step = 1e-7  # the slope is continuous at v = 0: 1 + 1/A on both sides
    left, right = (1 - mt.force_velocity(-step)) / step, (mt.force_velocity(step) - 1) / step
    assert left == pytest.approx(1 + 1 / mt.HILL_CURVATURE, rel=1e-5) and right == pytest.approx(left, rel=1e-5)
    assert mt.active_force_length(1.0) == 1.0
    half = math.exp(math.sqrt(math.log(2)) / mt.FORCE_LENGTH_SHAPE)
    assert mt.active_force_length(half) == pytest.approx(0.5) and mt.active_force_length(1 / half) == pytest.approx(0.5)
    assert mt.passive_force_length(np.array([0.5, 1.0])).tolist() == [0.0, 0.0]
    assert mt.passive_force_length(1 + mt.PASSIVE_STRAIN_AT_MAX) == pytest.approx(1.0)
    assert mt.tendon_force_length(0.033, 0.033) == pytest.approx(1.0) and mt.tendon_force_length(-0.01, 0.033) == 0.0


def test_force_velocity_inverts_in_closed_form():
    velocity = np.linspace(-0.99, 3.0, 301)
    assert np.allclose(mt.inverse_force_velocity(mt.force_velocity(velocity)), velocity, atol=1e-12)


def test_rigid_tendon_force_velocity_and_pennation():
    along = 90.0  # l_M cos alpha
    fibre = math.hypot(PENNATE.thickness_mm, along)
    cosine = along / fibre
    velocity = -150.0  # mm/s of the whole unit
    expected = PENNATE.max_isometric_force_n * 0.6 * mt.active_force_length(fibre / 100.0) * mt.force_velocity(
        velocity * cosine / (10.0 * 100.0)) * cosine
    assert mt.rigid_tendon_force(PENNATE, 0.6, 200.0 + along, velocity) == pytest.approx(expected, rel=1e-12)
    assert mt.rigid_tendon_capacity(PENNATE, 200.0 + along) == pytest.approx(mt.active_force_length(fibre / 100.0) * cosine)


@pytest.mark.parametrize("activation, length", [(0.05, 290.0), (0.5, 300.0), (1.0, 310.0), (0.3, 330.0)])
def test_compliant_tendon_equilibrium(activation, length):
    fibre = mt.equilibrium_fibre_length(PENNATE, activation, length)
    assert abs(mt.tendon_equilibrium_residual(PENNATE, activation, length, fibre)) < 1e-10
    along = math.sqrt(fibre**2 - PENNATE.thickness_mm**2)
    cosine = along / fibre
    fibres = PENNATE.max_isometric_force_n * (activation * mt.active_force_length(fibre / 100.0) + mt.passive_force_length(fibre / 100.0))
    assert mt.compliant_tendon_force(PENNATE, length, fibre) == pytest.approx(fibres * cosine, rel=1e-9)
    assert abs(mt.compliant_fibre_velocity(PENNATE, activation, length, fibre)) < 1e-6  # at rest in equilibrium


def test_a_stiff_tendon_is_the_rigid_tendon():
    stiff = MusculotendonParameters("stiff", 500.0, 100.0, 200.0, pennation_deg=20.0, tendon_strain_at_max=1e-7)
    for length in (280.0, 295.0, 320.0):
        fibre = mt.equilibrium_fibre_length(stiff, 0.7, length)
        assert mt.compliant_tendon_force(stiff, length, fibre) == pytest.approx(mt.rigid_tendon_force(stiff, 0.7, length, 0.0), rel=1e-5)


def test_activation_dynamics_has_its_closed_form():
    """Constant u: da/dt = (u - a) k(u), so a(t) = u + (a0 - u) exp(-k t), k = u/tau_r + (1-u)/tau_f."""
    from scipy.integrate import solve_ivp

    assert mt.activation_rate(1.0, 0.2) == pytest.approx((1 - 0.2) / mt.TAU_RISE_S)  # seed eq. 3.25
    assert mt.activation_rate(0.0, 0.2) == pytest.approx(-0.2 / mt.TAU_FALL_S)
    for u, a0 in ((0.8, 0.01), (0.01, 0.9), (0.4, 0.4)):
        rate = u / mt.TAU_RISE_S + (1 - u) / mt.TAU_FALL_S
        times = np.linspace(0, 0.2, 21)
        solution = solve_ivp(lambda t, a: mt.activation_rate(u, a), (0, 0.2), [a0], t_eval=times, rtol=1e-10, atol=1e-12)
        assert np.allclose(solution.y[0], u + (a0 - u) * np.exp(-rate * times), atol=1e-8)


def test_the_compliant_unit_settles_at_its_equilibrium():
    """Integrating dl_M/dt (the fibre velocity the tendon force implies) from a stretched fibre
    ends at the isometric equilibrium of equilibrium_fibre_length."""
    from scipy.integrate import solve_ivp

    length, activation = 305.0, 0.4
    settled = solve_ivp(lambda t, fibre: mt.compliant_fibre_velocity(PENNATE, activation, length, fibre), (0, 2.0), [104.5],
                        method="LSODA", rtol=1e-10, atol=1e-10).y[0, -1]
    assert settled == pytest.approx(mt.equilibrium_fibre_length(PENNATE, activation, length), abs=1e-5)


def test_parameters_are_stored_with_the_action_lines_and_default_to_the_rest_path():
    from workbench.model.entities import Musculotendon, parse_model
    from workbench.model.kinematics import forward_kinematics
    from workbench.model.paths import line_path
    from workbench.model.template import upper_limb

    model, _ = upper_limb()
    rest = line_path(model, forward_kinematics(model), "brachialis").length_mm
    default, = mt.line_parameters(model, ["brachialis"])
    assert default.optimal_fibre_length_mm == pytest.approx(0.6 * rest) and default.tendon_slack_length_mm == pytest.approx(0.4 * rest)
    assert default.max_isometric_force_n == pytest.approx(0.7 * 8.40 * 100)
    model.action_line("brachialis").musculotendon = Musculotendon(optimal_fibre_length_mm=90.0, tendon_slack_length_mm=20.0, pennation_deg=5.0)
    stored, = mt.line_parameters(model, ["brachialis"])
    assert (stored.optimal_fibre_length_mm, stored.tendon_slack_length_mm, stored.pennation_deg) == (90.0, 20.0, 5.0)
    document = model.to_json()
    assert document["action_lines"][[line["name"] for line in document["action_lines"]].index("brachialis")]["musculotendon"]["pennation_deg"] == 5.0
    assert "musculotendon" not in document["action_lines"][0]  # unset entries stay out of the document
    assert parse_model(document).action_line("brachialis").musculotendon.optimal_fibre_length_mm == 90.0
    document["action_lines"][0]["musculotendon"] = {"pennation_deg": 75}
    with pytest.raises(WorkbenchError, match="action line .anconeus.: musculotendon.pennation_deg") as error:
        parse_model(document)
    assert "\n" not in str(error.value)
    model.action_line("brachialis").musculotendon = Musculotendon(tendon_slack_length_mm=rest + 1)
    with pytest.raises(WorkbenchError, match="action line 'brachialis': tendon slack length"):
        mt.line_parameters(model, ["brachialis"])


def test_the_osim_export_writes_the_stored_architecture():
    from workbench.model.entities import Musculotendon
    from workbench.model.export import osim_document
    from workbench.model.template import upper_limb

    model, _ = upper_limb()
    model.action_line("brachialis").musculotendon = Musculotendon(optimal_fibre_length_mm=90.0, tendon_slack_length_mm=20.0, pennation_deg=5.0)
    muscle = next(m for m in osim_document(model).getroot().iter("Thelen2003Muscle") if m.get("name") == "brachialis")
    assert float(muscle.findtext("optimal_fiber_length")) == pytest.approx(0.09)
    assert float(muscle.findtext("tendon_slack_length")) == pytest.approx(0.02)
    assert float(muscle.findtext("pennation_angle_at_optimal")) == pytest.approx(math.radians(5.0))


def test_the_action_line_step_sets_the_architecture(tmp_path):
    from workbench.model.entities import load_model, save_model
    from workbench.model.template import upper_limb
    from workbench.plugins import RunContext, get_step, validate_parameters

    model, meshes = upper_limb()
    save_model(model, tmp_path / "model.json", meshes=meshes)
    line = model.action_line("brachialis")
    step = get_step("muscles.action_line")

    def run(architecture, out):
        parameters = validate_parameters(step, {"name": "brachialis", "attachments": line.attachments, "muscle": "brachialis",
                                                "pcsa_cm2": line.pcsa_cm2, "musculotendon": architecture})
        return step.run(RunContext(out_dir=tmp_path / out, inputs={"topological_model": tmp_path / "model.json"}), parameters)

    written = run({"optimal_fibre_length_mm": 95.0, "tendon_slack_length_mm": 30.0}, "good")
    stored = load_model(written["topological_model"]).action_line("brachialis").musculotendon
    assert (stored.optimal_fibre_length_mm, stored.tendon_slack_length_mm, stored.pennation_deg) == (95.0, 30.0, 0.0)
    with pytest.raises(WorkbenchError, match="action line 'brachialis': musculotendon.pennation_deg") as error:
        run({"pennation_deg": 80}, "bad")
    assert "\n" not in str(error.value)
