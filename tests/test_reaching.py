"""Reaching (issue 16): joint sinus cones, motion commands and the OpenSim .mot export.

References: closed forms (a circular cone's margin is its half-angle minus the angle to its axis;
the minimum-jerk polynomial), brute force over the elliptic boundary, the seed's Table 7.1, the
workbench's own forward kinematics (no Pinocchio) and the .osim export's coordinate names.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

pytest.importorskip("pinocchio")
pytest.importorskip("daqp")

from workbench.errors import WorkbenchError  # noqa: E402
from workbench.model.cones import boundary_rays, cone_surface, direction_in_cone, excess, joint_margins, margin_deg  # noqa: E402
from workbench.model.entities import SinusCone, parse_model  # noqa: E402
from workbench.model.kinematics import forward_kinematics  # noqa: E402
from workbench.model.template import read_table, upper_limb  # noqa: E402
from workbench_dynamics.commands import CommandList, run_commands  # noqa: E402
from workbench_dynamics.contact import thorax_contacts  # noqa: E402
from workbench_dynamics.motion import minimum_jerk_profile as minimum_jerk  # noqa: E402
from workbench_dynamics.multibody import build_multibody  # noqa: E402

WRIST = "radius:490,117,-752"


def cli(*args):
    return subprocess.run([sys.executable, "-m", "workbench.cli", *map(str, args)], capture_output=True, text=True, encoding="utf-8")


@pytest.fixture(scope="module")
def template_folder(tmp_path_factory):
    folder = tmp_path_factory.mktemp("reaching") / "arm"
    assert cli("model", "template", "upper-limb", "--out", folder, "--density", 1100).returncode == 0
    return folder


@pytest.fixture(scope="module")
def template():
    return upper_limb()[0]


@pytest.fixture(scope="module")
def arm(template):
    return build_multibody(template, kinematic_only=True)


def unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


# -- cones --------------------------------------------------------------------------------------
def test_a_circular_cone_margin_is_the_half_angle_minus_the_angle_to_the_axis():
    cone = SinusCone(half_angles_deg=[30.0, 30.0])
    rng = np.random.default_rng(0)
    for u in rng.normal(size=(50, 3)):
        u = unit(u)
        expected = 30.0 - math.degrees(math.acos(u[2]))
        assert margin_deg(cone, u) == pytest.approx(expected, abs=1e-6)
        assert (excess(cone, u)[0] <= 0) == (expected >= 0)


def test_an_elliptic_cone_margin_matches_brute_force_and_its_boundary_is_zero():
    cone = SinusCone(half_angles_deg=[50.0, 20.0])
    rays = boundary_rays(cone, 200_000)
    rng = np.random.default_rng(1)
    for u in rng.normal(size=(30, 3)) * [0.5, 0.5, 1.0] + [0, 0, 0.8]:
        u = unit(u)
        brute = math.degrees(np.arccos(np.clip(rays @ u, -1, 1)).min())
        sign = 1.0 if excess(cone, u)[0] <= 0 else -1.0
        assert margin_deg(cone, u) == pytest.approx(sign * brute, abs=1e-3)
    for ray in boundary_rays(cone, 37):
        assert abs(margin_deg(cone, ray)) < 1e-4  # degrees
    # the long half-angle lies along x, the short one along y
    assert margin_deg(cone, [math.sin(math.radians(45)), 0, math.cos(math.radians(45))]) == pytest.approx(5.0, abs=1e-6)
    assert margin_deg(cone, [0, math.sin(math.radians(25)), math.cos(math.radians(25))]) < 0


def test_the_excess_gradient_is_the_derivative():
    cone = SinusCone(half_angles_deg=[40.0, 25.0])
    u = unit([0.3, -0.2, 0.9])
    value, gradient = excess(cone, u)
    for axis in range(3):
        tangent = np.eye(3)[axis] - u * u[axis]  # excess normalises u: compare along the sphere
        numeric = (excess(cone, u + 1e-7 * tangent)[0] - excess(cone, u - 1e-7 * tangent)[0]) / 2e-7
        assert numeric == pytest.approx(gradient @ tangent, abs=1e-5)


def test_the_template_carries_the_seeds_cones_with_rest_inside(template):
    rows = {row["joint"]: row for row in read_table("joint_sinus_cones.csv") if row["side"] == "left"}
    frames = forward_kinematics(template).bones
    for name in ("SC", "AC", "GH"):
        cone = template.joint(name).cone
        height = float(rows[name]["height_mm"])
        assert cone.half_angles_deg == pytest.approx([math.degrees(math.atan(float(rows[name][k]) / height))
                                                      for k in ("long_axis_mm", "short_axis_mm")])
        assert cone.basis_nodes == int(rows[name]["nbnodes"]) and cone.height_mm == height
        # the table's axis-angle tilts the cone axis from the bone's rest direction by its
        # rotation of e_z
        from scipy.spatial.transform import Rotation

        tilt = math.degrees(math.acos(Rotation.from_rotvec([float(rows[name][f"axis_angle_{c}"]) for c in "xyz"]).apply([0, 0, 1])[2]))
        rest = direction_in_cone(cone, frames[template.joint(name).reference_bone], frames[template.joint(name).moving_bone])
        assert math.degrees(math.acos(rest[2])) == pytest.approx(tilt, abs=1e-6)
    margins = joint_margins(template, frames)
    assert set(margins) == {"SC", "AC", "GH"} and min(margins.values()) > 0
    assert all(j.cone is None for j in template.joints if j.name not in ("SC", "AC", "GH"))


def test_the_cone_drawing_has_its_apex_at_the_joint_and_its_rim_on_the_boundary(template):
    joint = template.joint("GH")
    frames = forward_kinematics(template).bones
    vertices, faces = cone_surface(joint.cone, frames[joint.reference_bone])
    centre = (frames[joint.reference_bone] @ np.asarray(joint.reference_frame))[:3, 3]
    assert np.allclose(vertices[0], centre)
    assert faces.shape == (2 * joint.cone.basis_nodes, 3) and faces.max() == len(vertices) - 1
    axis_frame = frames[joint.reference_bone][:3, :3] @ np.asarray(joint.cone.frame)[:3, :3]
    for rim in vertices[1:-1]:
        assert abs(margin_deg(joint.cone, axis_frame.T @ (rim - centre))) < 1e-4


def test_cones_round_trip_through_model_json_and_bad_ones_are_named(template, tmp_path):
    document = json.loads(json.dumps(template.to_json()))
    again = parse_model(document)
    assert again.joint("GH").cone == template.joint("GH").cone
    document["joints"][[j["name"] for j in document["joints"]].index("GH")]["cone"]["half_angles_deg"] = [95.0, 40.0]
    with pytest.raises(WorkbenchError, match=r"GH.*half-angles must lie in \(0, 90\)") as caught:
        parse_model(document)
    assert "\n" not in str(caught.value)
    hinge = json.loads(json.dumps(template.to_json()))
    hinge["joints"][[j["name"] for j in hinge["joints"]].index("UH")]["cone"] = {"half_angles_deg": [30.0, 30.0]}
    with pytest.raises(WorkbenchError, match="only a ball-and-socket joint may have a sinus cone"):
        parse_model(hinge)
    # a model written before cones existed reads as before (no 'cone' keys written for None)
    assert all("cone" not in j for j in template.to_json()["joints"] if j["name"] in ("UH", "UR", "ST"))


# -- motion commands ------------------------------------------------------------------------------
def test_minimum_jerk_is_the_closed_form():
    tau = np.linspace(0, 1, 101)
    s = minimum_jerk(tau)
    assert s[0] == 0 and s[-1] == 1 and s[50] == pytest.approx(0.5)
    velocity = np.gradient(s, tau)
    assert abs(velocity[0]) < 1e-3 and abs(velocity[-1]) < 1e-3 and velocity.max() == pytest.approx(1.875, abs=1e-3)


def commands(**document):
    return CommandList.model_validate(document)


def wrist_of(arm, values):
    model = arm.source
    rest = forward_kinematics(model).bones["radius"]
    local = np.linalg.inv(rest) @ np.array([490.0, 117.0, -752.0, 1.0])
    return (forward_kinematics(model, arm.pose_of(values * arm.scales), check=False).bones["radius"] @ local)[:3]


def test_a_reach_is_a_straight_minimum_jerk_path_without_jumps(arm):
    target = np.array([420.0, 160.0, -600.0])
    motion = run_commands(arm, commands(effector=WRIST, command=[{"reach": target.tolist(), "duration": 2.0}]))
    assert len(motion.time) == 201 and motion.time[-1] == pytest.approx(2.0)
    assert np.abs(np.diff(motion.values, axis=0)).max() <= 1.0  # deg between frames at 100 Hz
    path = np.array([wrist_of(arm, v) for v in motion.values])  # by the workbench's own kinematics
    start = path[0]
    assert np.linalg.norm(path[-1] - target) <= 0.5
    progress = (path - start) @ unit(target - start) / np.linalg.norm(target - start)
    assert np.abs(progress - minimum_jerk(motion.time / 2.0)).max() < 0.5 / np.linalg.norm(target - start)
    off_line = np.linalg.norm((path - start) - np.outer(progress * np.linalg.norm(target - start), unit(target - start)), axis=1)
    assert off_line.max() <= 0.5
    body_frames = [arm.bone_frames(v * arm.scales) for v in motion.values[::10]]
    assert min(min(joint_margins(arm.source, f).values()) for f in body_frames) >= -0.01
    contact = thorax_contacts(arm)[0]
    for v in motion.values[::10]:
        arm.update_jacobians(v * arm.scales)
        assert abs(contact.jacobian()[0]) * 1000 <= 1.0


def test_set_drives_its_coordinates_on_the_profile_and_hold_holds(arm):
    motion = run_commands(arm, commands(command=[{"set": {"UH": {"theta_u": -90.0}, "GH.theta_h": 30.0}, "duration": 1.0},
                                                 {"hold": True, "duration": 0.5}]))
    elbow, shoulder = motion.names.index("UH.theta_u"), motion.names.index("GH.theta_h")
    rest = {c.name: c.rest for c in arm.coordinates}
    s = minimum_jerk(motion.time[:101] / 1.0)
    assert motion.values[:101, elbow] == pytest.approx(rest["UH.theta_u"] + s * (-90.0 - rest["UH.theta_u"]), abs=1e-9)
    assert motion.values[:101, shoulder] == pytest.approx(rest["GH.theta_h"] + s * (30.0 - rest["GH.theta_h"]), abs=1e-9)
    assert np.ptp(motion.values[100:], axis=0).max() == 0.0  # the hold
    radius = motion.names.index("UR.theta_r")
    assert np.ptp(motion.values[:, radius]) < 1e-9  # not named, not in the girdle: held


def test_the_command_writes_a_motion_and_a_mot_that_the_dynamics_and_opensim_names_accept(tmp_path, template_folder):
    (tmp_path / "reach.toml").write_text(f'rate_hz = 100\neffector = "{WRIST}"\n'
                                         "[[command]]\nreach = [420.0, 160.0, -600.0]\nduration = 1.0\n"
                                         "[[command]]\nset = { UH.theta_u = -90 }\nduration = 0.5\n"
                                         "[[command]]\nhold = true\nduration = 0.2\n")
    result = cli("model", "motion", tmp_path / "reach.toml", "--model", template_folder / "model.json", "--out", tmp_path / "motion.csv",
                 "--mot", tmp_path / "motion.mot")
    assert result.returncode == 0, result.stderr
    rows = (tmp_path / "motion.csv").read_text().splitlines()
    header = rows[0].split(",")
    values = np.array([[float(v) for v in row.split(",")] for row in rows[1:]])
    assert len(values) == 171 and values[-1, header.index("UH.theta_u")] == pytest.approx(-90.0)
    mot = (tmp_path / "motion.mot").read_text().splitlines()
    end = mot.index("endheader")
    assert "inDegrees=yes" in mot[:end] and f"nRows={len(values)}" in mot[:end] and f"nColumns={len(header)}" in mot[:end]
    columns = mot[end + 1].split("\t")
    assert cli("model", "export", template_folder / "model.json", "--out", tmp_path / "arm.osim").returncode == 0
    osim = {c.get("name") for c in ET.parse(tmp_path / "arm.osim").iter("Coordinate")}
    assert columns[0] == "time" and set(columns[1:]) <= osim
    mot_values = np.array([[float(v) for v in row.split("\t")] for row in mot[end + 2:]])
    assert mot_values == pytest.approx(values, abs=1e-6)  # every coordinate is a rotation here: degrees both
    again = cli("model", "inverse-dynamics", template_folder / "model.json", "--motion", tmp_path / "motion.csv", "--out", tmp_path / "tau.csv")
    assert again.returncode == 0, again.stderr


@pytest.mark.parametrize("text, message", [
    ("[[command]]\nset = { UH.theta_x = 3 }\nduration = 1\n", "command 1: no coordinate 'UH.theta_x'"),
    ("[[command]]\nset = { UH.theta_u = 30 }\nduration = 1\n", "command 1: UH.theta_u = 30 deg outside its limits"),
    ("[[command]]\nreach = [1, 2, 3]\nduration = 1\n", "a reach command needs 'effector"),
    (f'effector = "{WRIST}"\n[[command]]\nreach = [nan, 2, 3]\nduration = 1\n', "command 1 (reach): Value error, reach target must be finite"),
    ("[[command]]\nhold = true\nduration = -1\n", "command 1 (duration): Input should be greater than 0"),
    ("[[command]]\nwave = true\nduration = 1\n", "command 1"),
    ('effector = "femur:0,0,0"\n[[command]]\nreach = [1, 2, 3]\nduration = 1\n', "--effector: no bone 'femur'"),
    ("rate_hz = 100\n", "command: Field required"),
    ("[[command]\n", "not valid TOML"),
])
def test_bad_commands_are_one_line_errors_and_nothing_is_written(tmp_path, template_folder, text, message):
    (tmp_path / "bad.toml").write_text(text)
    result = cli("model", "motion", tmp_path / "bad.toml", "--model", template_folder / "model.json", "--out", tmp_path / "m.csv")
    assert result.returncode == 2 and message in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr
    assert not (tmp_path / "m.csv").exists()


def test_an_unreachable_reach_warns_with_the_distance_left(arm):
    warnings = []
    motion = run_commands(arm, commands(effector=WRIST, command=[{"reach": [2000.0, 0.0, 0.0], "duration": 0.5}]), warn=warnings.append)
    assert len(warnings) == 1 and "command 1 (reach (2000, 0, 0) mm): out of reach" in warnings[0]
    left = float(warnings[0].split("left ")[1].split(" mm")[0])
    assert left == pytest.approx(np.linalg.norm(wrist_of(arm, motion.values[-1]) - [2000.0, 0.0, 0.0]), abs=0.01)
    low = np.array([c.min for c in arm.coordinates]) - 1e-9
    high = np.array([c.max for c in arm.coordinates]) + 1e-9
    assert ((motion.values >= low) & (motion.values <= high)).all()


def test_the_recipe_step_makes_the_same_motion_as_the_command(tmp_path, arm):
    recipe = tmp_path / "reach.toml"
    recipe.write_text('name = "reach"\n[[steps]]\nid = "model.template"\n'
                      '[[steps]]\nid = "dynamics.motion_commands"\n[steps.parameters]\nrate_hz = 50\n'
                      f'effector = "{WRIST}"\n'
                      '[[steps.parameters.command]]\nreach = [420.0, 160.0, -600.0]\nduration = 0.4\n'
                      '[[steps.parameters.command]]\nhold = true\nduration = 0.1\n')
    result = cli("run", recipe, "--out", tmp_path / "run")
    assert result.returncode == 0, result.stderr
    written = next((tmp_path / "run").rglob("motion.csv")).read_text().splitlines()
    expected = run_commands(arm, commands(rate_hz=50, effector=WRIST, command=[{"reach": [420.0, 160.0, -600.0], "duration": 0.4},
                                                                               {"hold": True, "duration": 0.1}]))
    values = np.array([[float(v) for v in row.split(",")] for row in written[1:]])
    assert written[0].split(",") == ["time", *expected.names]
    np.testing.assert_allclose(values[:, 1:], expected.values, atol=1e-6)
