"""The topological model: the upper-limb template against the seed's tables, rest-pose frame
chaining, the thorax ellipsoid, hierarchical <-> non-hierarchical conversion, Euler angles."""

from __future__ import annotations

import csv
import io

import numpy as np
import pytest

from conftest import REPO
from workbench.errors import WorkbenchError
from workbench.model import kinematics as kin
from workbench.model.entities import Model, parse_model
from workbench.model.template import upper_limb

TABLES = REPO / "workbench" / "data" / "upper_limb"
SHARED = REPO.parent / "shared" / "data" / "upper_limb"


def table(name):
    text = (TABLES / name).read_text()
    return list(csv.DictReader(io.StringIO("".join(l for l in text.splitlines(True) if not l.startswith("#")))))


def matrix_rows():
    out = {}
    for row in table("joint_frames.csv"):
        m = np.eye(4)
        m[:3] = np.array([float(row[f"m{i}{j}"]) for i in range(1, 4) for j in range(1, 5)]).reshape(3, 4)
        out[row["frame"]] = m
    return out


def polar(m):
    """Nearest rotation by SVD (independent of scipy's quaternion fit used by the template)."""
    u, _, vt = np.linalg.svd(m[:3, :3])
    out = m.copy()
    out[:3, :3] = u @ vt
    return out


def rz(t):
    c, s = np.cos(np.radians(t)), np.sin(np.radians(t))
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])


def rx(t):
    c, s = np.cos(np.radians(t)), np.sin(np.radians(t))
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1]])


def ry(t):
    c, s = np.cos(np.radians(t)), np.sin(np.radians(t))
    return np.array([[c, 0, s, 0], [0, 1, 0, 0], [-s, 0, c, 0], [0, 0, 0, 1]])


@pytest.fixture(scope="module")
def template():
    return upper_limb()


@pytest.fixture(scope="module")
def model(template):
    return template[0]


# -- the template against the tables ------------------------------------------------------------
def test_packaged_tables_are_the_shared_ones():
    if not SHARED.is_dir():
        pytest.skip("shared data not present")
    for path in SHARED.glob("*.csv"):
        assert (TABLES / path.name).read_text() == path.read_text()


def test_template_has_the_22_muscles_and_34_action_lines_of_the_seed(model):
    rows = table("action_lines.csv")
    assert len(model.muscles) == 22 and len(model.action_lines) == 34
    assert {m.name for m in model.muscles} == {r["muscle"] for r in rows}
    per_muscle = {m.name: len(m.action_lines) for m in model.muscles}
    # seed §5.2.3: two lines for these four, three for these four, one for the others
    for name in ("biceps_brachii", "serratus_anterior", "rhomboids", "pectoralis_major"):
        assert per_muscle[name] == 2
    for name in ("deltoideus", "triceps_brachii", "trapezius", "latissimus_dorsi"):
        assert per_muscle[name] == 3
    assert sum(n == 1 for n in per_muscle.values()) == 14


def test_template_action_lines_follow_the_table_points_in_order(model):
    posture = kin.forward_kinematics(model)
    rows = sorted(table("action_lines.csv"), key=lambda r: (r["action_line"], int(r["order"])))
    for name in {r["action_line"] for r in rows}:
        expected = [r for r in rows if r["action_line"] == name]
        line = model.action_line(name)
        assert line.pcsa_cm2 == float(expected[0]["pcsa_cm2"])
        assert len(line.attachments) == len(expected)
        for attachment_name, row in zip(line.attachments, expected):
            attachment = model.attachment(attachment_name)
            assert attachment.bone == row["bone"]
            assert attachment.kind == {"O": "origin", "I": "insertion", "G": "guide"}[row["kind"]]
            point = posture.bones[attachment.bone] @ np.append(attachment.centroid, 1)
            np.testing.assert_allclose(point[:3], [float(row["x_mm"]), float(row["y_mm"]), float(row["z_mm"])], atol=1e-6)
    # shared insertions are one attachment: the biceps heads insert on the same radial site
    assert model.action_line("biceps_long_head").attachments[-1] == model.action_line("biceps_short_head").attachments[-1]


def test_template_joints_and_limits_are_the_table(model):
    rows = table("joint_limits.csv")
    assert {j.name for j in model.joints} == {r["joint"] for r in rows}
    for row in rows:
        joint = model.joint(row["joint"])
        assert joint.type == row["type"] and joint.side == "left"
        parameter = {p.name: p for p in joint.parameters()}[row["parameter"]]
        assert (parameter.min, parameter.max, parameter.rest) == (float(row["min_deg"]), float(row["max_deg"]), float(row["rest_deg"]))
        if joint.type != "ellipsoid":
            axis = "ZXY"[[p.name for p in joint.rotation].index(row["parameter"])]
            assert axis == row["axis"]
    free = sum(p.free for j in model.joints for p in j.parameters())
    assert free == 13  # seed §2.3.2: 6 joints, 13 parameters
    axes = {r["parameter"]: float(r["value_mm"]) for r in table("thorax_ellipsoid.csv")}
    assert model.joint("ST").ellipsoid.semi_axes_mm == [axes["a"], axes["b"], axes["c"]]


def test_template_rigid_bodies_are_the_table_cylinders(model):
    rows = {r["attached_bone"]: r for r in table("rigid_bodies.csv") if r["attached_bone"]}
    for bone, row in rows.items():
        rigid = model.bone(bone).rigid_body
        inertia = np.diag(rigid.inertia_kg_mm2) / 100  # kg mm^2 -> kg cm^2
        assert rigid.mass_kg == float(row["mass_kg"])
        # the table's inertia values are rounded to 0.1-0.001 kg cm^2
        np.testing.assert_allclose(inertia, [float(row["inertia_y_kgcm2"])] * 2 + [float(row["inertia_z_kgcm2"])], rtol=2e-3)
    assert model.bone("ulna").rigid_body.shared_with == ["radius"]


def test_hand_forearm_equivalent_cylinder_matches_table():
    """Seed eq. 2.7-2.9 on the forearm and hand rows give the forearm+hand row."""
    from workbench_rigid_bodies import hand_forearm_cylinder

    rows = {r["segment"]: r for r in table("rigid_bodies.csv")}
    forearm, hand, both = (rows[k] for k in ("forearm", "hand", "forearm_plus_hand"))
    mass, length, radius = hand_forearm_cylinder(
        forearm_mass_kg=float(forearm["mass_kg"]), forearm_length_mm=float(forearm["height_cm"]) * 10, forearm_radius_mm=float(forearm["radius_cm"]) * 10,
        hand_mass_kg=float(hand["mass_kg"]), hand_length_mm=float(hand["height_cm"]) * 10, hand_radius_mm=float(hand["radius_cm"]) * 10,
    )
    assert mass == pytest.approx(float(both["mass_kg"]))
    assert length == pytest.approx(float(both["height_cm"]) * 10, rel=1e-3)
    assert radius == pytest.approx(float(both["radius_cm"]) * 10, rel=2e-3)


# -- rest pose chaining (joint_frames.csv header) ------------------------------------------------
def test_rest_pose_chains_the_table_frames(model):
    m = {k: polar(v) for k, v in matrix_rows().items()}
    rest = {p["joint"] + p["parameter"]: float(p["rest_deg"]) for p in table("joint_limits.csv")}

    def rot(joint, t, p, s):
        return rz(rest[joint + t]) @ rx(rest[joint + p]) @ ry(rest[joint + s])

    clavicle = m["SC"] @ rot("SC", "theta_c", "phi_c", "psi_c")
    scapula = clavicle @ m["AC"] @ rot("AC", "theta_s", "phi_s", "psi_s")
    humerus = scapula @ m["GH"] @ rot("GH", "theta_h", "phi_h", "psi_h")
    ulna = humerus @ m["UH"] @ rz(rest["UHtheta_u"])
    radius = ulna @ m["UR"] @ rz(rest["URtheta_r"])
    posture = kin.forward_kinematics(model)
    for bone, expected in dict(clavicle=clavicle, scapula=scapula, humerus=humerus, ulna=ulna, radius=radius).items():
        np.testing.assert_allclose(posture.bones[bone], expected, atol=1e-9)
    np.testing.assert_allclose(posture.reference["AC"], clavicle @ m["AC"], atol=1e-9)
    np.testing.assert_allclose(posture.relative["GH"], humerus, atol=1e-9)
    np.testing.assert_allclose(posture.relative["ST"], scapula @ m["ST"], atol=1e-9)
    np.testing.assert_allclose(posture.reference["ST"], m["T"], atol=1e-9)


def test_rest_pose_puts_the_scapulothoracic_point_on_the_thorax_ellipsoid(model):
    posture = kin.forward_kinematics(model)
    contact = posture.contacts["ST"]
    a, b, c = model.joint("ST").ellipsoid.semi_axes_mm
    local = np.linalg.inv(posture.reference["ST"]) @ np.append(contact.point, 1)
    assert (local[0] / a) ** 2 + (local[1] / b) ** 2 + (local[2] / c) ** 2 == pytest.approx(1.0, abs=1e-12)
    # the scapula's own ST point lies (nearly) on the ellipsoid, at the table's rest angles
    scapula_point = np.linalg.inv(posture.reference["ST"]) @ posture.relative["ST"][:, 3]
    assert abs(np.sqrt((scapula_point[0] / a) ** 2 + (scapula_point[1] / b) ** 2 + (scapula_point[2] / c) ** 2) - 1) < 0.005
    assert contact.gap_mm < 1.0 and contact.within_limits
    assert contact.angles_deg == pytest.approx((130.0, 29.0), abs=0.5)
    # and the contact is x = a cos(phi) cos(theta), y = b cos(phi) sin(theta), z = c sin(phi)
    t, p = np.radians(contact.angles_deg)
    np.testing.assert_allclose(local[:3], [a * np.cos(p) * np.cos(t), b * np.cos(p) * np.sin(t), c * np.sin(p)], atol=1e-9)


def test_pose_moves_the_elbow_and_checks_limits(model):
    flexed = kin.forward_kinematics(model, {"UH": {"theta_u": -100}})
    rest = kin.forward_kinematics(model)
    # the hinge turns the ulna about the UH Z axis by -43 degrees relative to rest
    relative = np.linalg.inv(rest.relative["UH"]) @ flexed.relative["UH"]
    np.testing.assert_allclose(relative, rz(-43), atol=1e-9)
    np.testing.assert_allclose(flexed.bones["humerus"], rest.bones["humerus"])
    with pytest.raises(WorkbenchError, match="joint 'UH': theta_u = 10 outside its limits"):
        kin.forward_kinematics(model, {"UH": {"theta_u": 10}})
    with pytest.raises(WorkbenchError, match="no parameter 'psi'"):
        kin.forward_kinematics(model, {"UH": {"psi": 1}})


# -- hierarchical <-> non-hierarchical ----------------------------------------------------------
def test_template_hierarchy_is_the_table(model):
    m = {k: polar(v) for k, v in matrix_rows().items()}
    h = kin.to_hierarchical(model)
    for joint in ("SC", "AC", "GH", "UH", "UR"):
        np.testing.assert_allclose(h.joints[joint], m[joint], atol=1e-9)
    np.testing.assert_allclose(h.contacts["ST"][0], m["T"], atol=1e-9)
    np.testing.assert_allclose(h.contacts["ST"][1], m["ST"], atol=1e-9)


def _regauged(model: Model, seed=3) -> Model:
    """The same skeleton with every bone's geometric frame moved by a random rigid offset G:
    bone frames M G, joint frames G^-1 F, attachment centroids G^-1 p (eq. 5.1-5.3 must not care)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    offsets = {b.name: kin.homogeneous(Rotation.random(random_state=rng.integers(1 << 30)).as_matrix(), rng.normal(0, 50, 3)) for b in model.bones}
    data = model.to_json()
    for bone in data["bones"]:
        bone["frame"] = (np.asarray(bone["frame"]) @ offsets[bone["name"]]).tolist()
        if bone["rigid_body"]:
            bone["rigid_body"]["inertial_frame"] = (kin.inverse(offsets[bone["name"]]) @ np.asarray(bone["rigid_body"]["inertial_frame"])).tolist()
    for joint in data["joints"]:
        joint["reference_frame"] = (kin.inverse(offsets[joint["reference_bone"]]) @ np.asarray(joint["reference_frame"])).tolist()
        joint["relative_frame"] = (kin.inverse(offsets[joint["moving_bone"]]) @ np.asarray(joint["relative_frame"])).tolist()
    for attachment in data["attachments"]:
        attachment["centroid"] = (kin.inverse(offsets[attachment["bone"]]) @ np.append(attachment["centroid"], 1))[:3].tolist()
    return parse_model(data)


def _hierarchical_forward(model, hierarchy, pose):
    """FK straight through the hierarchy: father(moving) = father(reference) N_joint J(q)."""
    father = {b.name: np.eye(4) for b in model.bones}
    for joint in model.tree_joints():
        father[joint.moving_bone] = father[joint.reference_bone] @ hierarchy.joints[joint.name] @ kin.joint_transform(joint, pose.get(joint.name))
    return {name: father[name] @ hierarchy.bones[name] for name in father}


def _random_pose(model, rng):
    return {j.name: {p.name: rng.uniform(p.min, p.max) for p in j.parameters() if p.free} for j in model.tree_joints()}


@pytest.mark.parametrize("gauge", [None, 3])
def test_hierarchical_and_non_hierarchical_round_trip(model, gauge):
    source = model if gauge is None else _regauged(model, gauge)
    hierarchy = kin.to_hierarchical(source)
    back = kin.from_hierarchical(hierarchy, source)
    for before, after in zip(source.bones, back.bones):
        np.testing.assert_allclose(after.frame, before.frame, atol=1e-9)
    for before, after in zip(source.joints, back.joints):
        np.testing.assert_allclose(after.reference_frame, before.reference_frame, atol=1e-9)
        np.testing.assert_allclose(after.relative_frame, before.relative_frame, atol=1e-9)
    again = kin.to_hierarchical(back)
    for name in hierarchy.joints:
        np.testing.assert_allclose(again.joints[name], hierarchy.joints[name], atol=1e-9)
    for name in hierarchy.bones:
        np.testing.assert_allclose(again.bones[name], hierarchy.bones[name], atol=1e-9)
    # and both forms give the same bones at random poses
    rng = np.random.default_rng(1)
    for _ in range(5):
        pose = _random_pose(source, rng)
        expected = _hierarchical_forward(source, hierarchy, pose)
        got = kin.forward_kinematics(source, pose).bones
        for name in expected:
            np.testing.assert_allclose(got[name], expected[name], atol=1e-8)


def test_regauged_model_keeps_the_anatomy(model):
    regauged = _regauged(model)
    rng = np.random.default_rng(2)
    pose = _random_pose(model, rng)
    a, b = kin.forward_kinematics(model, pose), kin.forward_kinematics(regauged, pose)
    for name in a.relative:
        np.testing.assert_allclose(a.relative[name], b.relative[name], atol=1e-8)
    np.testing.assert_allclose(a.contacts["ST"].point, b.contacts["ST"].point, atol=1e-8)


# -- Euler angles ---------------------------------------------------------------------------------
def test_left_sequence_is_rz_rx_ry_and_right_is_its_mirror():
    rng = np.random.default_rng(0)
    d = np.diag([-1.0, 1, 1])
    for theta, phi, psi in rng.uniform(-170, 170, (20, 3)):
        left = kin.euler_to_matrix(theta, phi, psi, side="left")
        np.testing.assert_allclose(left, (rz(theta) @ rx(phi) @ ry(psi))[:3, :3], atol=1e-12)
        right = kin.euler_to_matrix(theta, phi, psi, side="right")
        np.testing.assert_allclose(right, d @ left @ d, atol=1e-12)
        assert np.linalg.det(right) == pytest.approx(1.0)


@pytest.mark.parametrize("side", ["left", "right"])
def test_euler_round_trips_within_the_limits(model, side):
    rng = np.random.default_rng(5)
    checked = 0
    for joint in model.tree_joints():
        limits = [(p.min, p.max) for p in joint.rotation]
        for _ in range(200):
            angles = np.array([rng.uniform(lo, hi) if hi > lo else lo for lo, hi in limits])
            if abs(abs(angles[1]) - 90) < 1:  # gimbal lock: angles not unique there
                continue
            matrix = kin.euler_to_matrix(*angles, side=side)
            back = kin.matrix_to_euler(matrix, side=side, limits=limits)
            np.testing.assert_allclose(back, angles, atol=1e-7)
            checked += 1
    assert checked > 900


def test_euler_beyond_ninety_degrees_picks_the_triple_inside_the_limits(model):
    gh = model.joint("GH")
    limits = [(p.min, p.max) for p in gh.rotation]
    angles = np.array([20.0, -95.0, 10.0])  # phi_h reaches -100 in the table
    matrix = kin.euler_to_matrix(*angles, side="left")
    np.testing.assert_allclose(kin.matrix_to_euler(matrix, side="left", limits=limits), angles, atol=1e-7)
    unconstrained = kin.matrix_to_euler(matrix, side="left")
    assert -90 <= unconstrained[1] <= 90
    np.testing.assert_allclose(kin.euler_to_matrix(*unconstrained, side="left"), matrix, atol=1e-12)


def test_rest_from_assembly_recovers_the_rest_values(model):
    for joint in model.tree_joints():
        stripped = Model.model_validate(model.to_json()).joint(joint.name)
        data = stripped.model_dump()
        for p in data["rotation"]:
            p.update(rest=p["min"])
        guessed = kin.rest_from_assembly(model, type(joint).model_validate(data))
        assert [p.rest for p in guessed.rotation] == pytest.approx([p.rest for p in joint.rotation], abs=1e-7)
