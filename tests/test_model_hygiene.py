"""Kinematic hygiene (issue 17, item 6): a parameter whose range is empty within tolerance is
fixed everywhere (model, docks' parameter lists, OpenSim export), and the scapulo-thoracic gap
is part of ``within_limits``.  Checked against analytic geometry: a hinge whose assembly carries
a rounding residue, and points scaled radially off a known ellipsoid."""

from __future__ import annotations

import numpy as np
import pytest

from workbench.model import kinematics as kin
from workbench.model.entities import FIXED_TOLERANCE, Model, Parameter, parse_model
from workbench.model.export import osim_document, tables
from workbench.model.template import upper_limb


def _hinge_model(residue_mm: float) -> Model:
    """Two bones at the origin of ``O0`` and a hinge ``UR`` of range [-90, 90] deg whose relative
    frame (on the radius) sits ``residue_mm`` along the reference frame's Z axis (on the ulna): a
    rounding residue of the assembly, read off as the rest value of the fixed translation ``z``."""
    from workbench_joints import create_joint

    relative = np.eye(4)
    relative[2, 3] = residue_mm
    model = Model.model_validate({"bones": [{"name": "ulna"}, {"name": "radius"}]})
    return create_joint(model, name="UR", type="hinge", reference_bone="ulna", moving_bone="radius", reference_frame_o0=np.eye(4),
                        relative_frame_o0=relative, limits={"theta_r": (-90.0, 90.0)}, parameter_names=["theta_r", "phi_r", "psi_r"])


def _coordinates(model: Model) -> list[str]:
    root = osim_document(model).getroot()
    return [c.get("name") for c in root.iter("Coordinate")]


def test_a_range_empty_within_tolerance_is_fixed():
    assert not Parameter(name="z", min=0.0, max=2.5e-17, rest=2.5e-17).free
    assert not Parameter(name="z", min=0.0, max=FIXED_TOLERANCE, rest=0.0).free
    assert Parameter(name="z", min=0.0, max=2 * FIXED_TOLERANCE, rest=0.0).free


@pytest.mark.parametrize("residue_mm", [2.5e-17, 1e-12])
def test_an_assembly_residue_leaves_the_hinge_one_coordinate(residue_mm):
    model = _hinge_model(residue_mm)
    joint = model.joint("UR")
    z = joint.translation[2]
    assert (z.min, z.max, z.rest) == (0.0, 0.0, 0.0)  # clamped: residue below 1e-9 mm
    assert [p.name for p in joint.parameters() if p.free] == ["theta_r"]
    assert _coordinates(model) == ["theta_r"]
    assert [row["parameter"] for row in tables(model)["joints"]] == ["theta_r"]


def test_a_stored_stray_range_is_fixed_in_the_export_and_the_editor(tmp_path):
    """A model written before the fix (z in [0, 2.5e-17]) reads as the one-coordinate hinge."""
    from workbench_joints.editor import JointEditor

    data = _hinge_model(0.0).to_json()
    stray = data["joints"][0]["translation"][2]
    stray.update(max=2.5e-17, rest=2.5e-17)
    model = parse_model(data)
    assert model.joint("UR").translation[2].max == 2.5e-17
    assert _coordinates(model) == ["theta_r"]
    editor = JointEditor(model, tmp_path)
    assert editor.parameters("UR") == ["theta_r"]
    # the fixed z stays at its rest value (2.5e-17 mm) when the hinge turns: the radius turns about Z
    turned = editor.move("UR", "theta_r", 30.0).bones["radius"]
    c, s = np.cos(np.radians(30)), np.sin(np.radians(30))
    np.testing.assert_allclose(turned[:3, :3], [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(turned[:3, 3], [0, 0, 0], atol=1e-15)


def test_a_larger_departure_widens_the_range_but_stays_fixed():
    model = _hinge_model(1e-6)
    z = model.joint("UR").translation[2]
    assert z.rest == pytest.approx(1e-6) and (z.min, z.max) == (0.0, pytest.approx(1e-6)) and not z.free
    assert _coordinates(model) == ["theta_r"]
    assert not kin.assembly_problems(model)


# -- the scapulo-thoracic contact -----------------------------------------------------------------
SEMI_AXES = (120.0, 80.0, 160.0)


def _contact_model(scale: float, theta: float = 40.0, phi: float = 20.0) -> Model:
    """A fixed thorax with the ellipsoid at its origin and a fixed scapula whose contact frame
    origin is the ellipsoid point at (theta, phi) scaled radially by ``scale``: the gap is
    ``(scale - 1) * |point|`` exactly (same ellipsoidal angles, central projection)."""
    point = scale * kin.ellipsoid_point(SEMI_AXES, theta, phi)
    scapula = np.eye(4)
    scapula[:3, 3] = point
    return Model.model_validate({
        "bones": [{"name": "thorax"}, {"name": "scapula", "frame": scapula.tolist()}],
        "joints": [{"name": "ST", "type": "ellipsoid", "reference_bone": "thorax", "moving_bone": "scapula",
                    "ellipsoid": {"semi_axes_mm": list(SEMI_AXES), "longitude": {"name": "theta_st", "min": -180, "max": 180},
                                  "latitude": {"name": "phi_st", "min": -90, "max": 90}}}],
    })


@pytest.mark.parametrize("gap_mm", [0.0, 0.5, 0.99, 1.01, 5.0, 18.4])
def test_the_contact_gap_is_part_of_within_limits(gap_mm):
    radius = float(np.linalg.norm(kin.ellipsoid_point(SEMI_AXES, 40.0, 20.0)))
    model = _contact_model(1.0 + gap_mm / radius)
    contact = kin.forward_kinematics(model).contacts["ST"]
    assert contact.gap_mm == pytest.approx(gap_mm, abs=1e-9)
    assert contact.angles_deg == pytest.approx((40.0, 20.0), abs=1e-9)
    np.testing.assert_allclose(contact.point, kin.ellipsoid_point(SEMI_AXES, 40.0, 20.0), atol=1e-9)
    assert contact.within_limits == (gap_mm <= kin.CONTACT_TOLERANCE_MM)


def test_a_contact_inside_the_ellipsoid_counts_too():
    radius = float(np.linalg.norm(kin.ellipsoid_point(SEMI_AXES, 40.0, 20.0)))
    contact = kin.forward_kinematics(_contact_model(1.0 - 3.0 / radius)).contacts["ST"]
    assert contact.gap_mm == pytest.approx(3.0, abs=1e-9) and not contact.within_limits


def test_the_template_scapula_off_the_thorax_is_outside_the_limits():
    model = upper_limb()[0]
    rest = kin.forward_kinematics(model).contacts["ST"]
    assert rest.within_limits and rest.gap_mm < kin.CONTACT_TOLERANCE_MM
    raised = kin.forward_kinematics(model, {"SC": {"theta_c": 30.0, "phi_c": 40.0}}).contacts["ST"]
    assert raised.gap_mm == pytest.approx(18.4, abs=0.05)  # issue 17
    # the angles are inside the ellipsoid's ranges: the gap alone puts it outside
    joint = model.joint("ST")
    assert joint.ellipsoid.longitude.min <= raised.angles_deg[0] <= joint.ellipsoid.longitude.max
    assert joint.ellipsoid.latitude.min <= raised.angles_deg[1] <= joint.ellipsoid.latitude.max
    assert not raised.within_limits
    document = kin.posture_document(model, {"SC": {"theta_c": 30.0, "phi_c": 40.0}})
    assert document["joints"]["ST"]["within_limits"] is False
