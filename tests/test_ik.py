"""Inverse kinematics (issue 16, item 2) against forward kinematics, the limits, the ST contact."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("pinocchio")
pytest.importorskip("qpsolvers")

from workbench.errors import WorkbenchError  # noqa: E402
from workbench.model.cones import in_cones, joint_margins  # noqa: E402
from workbench.model.kinematics import forward_kinematics  # noqa: E402
from workbench.model.template import upper_limb  # noqa: E402
from workbench_dynamics.contact import thorax_contacts  # noqa: E402
from workbench_dynamics.ik import Effector, InverseKinematics, inverse_kinematics  # noqa: E402
from workbench_dynamics.multibody import build_multibody  # noqa: E402

WRIST = Effector("radius", (490.0, 117.0, -752.0))


@pytest.fixture(scope="module")
def arm():
    return build_multibody(upper_limb()[0], kinematic_only=True)


def limits(body):
    return np.array([c.min for c in body.coordinates]) * body.scales, np.array([c.max for c in body.coordinates]) * body.scales


def wrist_at(body, q):
    """The wrist point in O0 at q, by the workbench's own kinematics (no Pinocchio)."""
    model = body.source
    rest = forward_kinematics(model).bones["radius"]
    local = np.linalg.inv(rest) @ np.append(WRIST.point, 1.0)
    return (forward_kinematics(model, body.pose_of(q), check=False).bones["radius"] @ local)[:3]


def poses_inside_limits_and_cones(body, count, seed=0):
    """Random postures (rad) inside the joint limits and every cone with the scapula on the
    thorax (uniform in the limits, put on the ellipsoid, then rejection sampling)."""
    low, high = limits(body)
    rng = np.random.default_rng(seed)
    onto_thorax = InverseKinematics(body, WRIST, cones=False).onto_constraints
    poses = []
    while len(poses) < count:
        q = onto_thorax(rng.uniform(low, high))
        body.update_jacobians(q)
        on_thorax = abs(thorax_contacts(body)[0].jacobian()[0]) < 1e-6
        if on_thorax and in_cones(body.source, body.bone_frames(q)):
            poses.append(q)
    return poses


def cone_margins(body, q):
    return joint_margins(body.source, body.bone_frames(q))


def test_reaches_targets_of_random_poses_inside_limits_and_cones(arm):
    solver = InverseKinematics(arm, WRIST)
    assert [c.joint.name for c in solver.cones] == ["SC", "AC", "GH"]
    low, high = limits(arm)
    for pose in poses_inside_limits_and_cones(arm, 10):
        target = wrist_at(arm, pose)
        q, distance = solver.solve(target, arm.rest())
        assert distance <= 0.5 and np.linalg.norm(wrist_at(arm, q) - target) <= 0.5
        assert ((q >= low - 1e-9) & (q <= high + 1e-9)).all()
        assert min(cone_margins(arm, q).values()) >= -0.01  # degrees: inside every cone
        arm.update_jacobians(q)
        assert abs(solver.contacts[0].jacobian()[0]) * 1000 <= 1.0  # the scapula on the thorax, mm


def test_a_cone_bounds_the_posture_where_the_limits_alone_would_not(arm):
    # a posture inside the limits but outside the GH cone: IK without cones reaches it, with
    # cones it stops on the cone's boundary (a constraint, not a clamp of the answer)
    low, high = limits(arm)
    rng = np.random.default_rng(3)
    while True:
        pose = rng.uniform(low, high)
        margins = cone_margins(arm, pose)
        if margins["GH"] < -10.0 and margins["SC"] > 0 and margins["AC"] > 0:
            break
    target = wrist_at(arm, pose)
    free_q, free_distance = InverseKinematics(arm, WRIST, cones=False).solve(target, arm.rest())
    assert free_distance <= 0.5 and cone_margins(arm, free_q)["GH"] < 0
    bound_q, bound_distance = InverseKinematics(arm, WRIST).solve(target, arm.rest())
    assert bound_distance > 1.0  # the cone keeps the wrist from the target
    assert min(cone_margins(arm, bound_q).values()) >= -0.01
    assert ((bound_q >= low - 1e-9) & (bound_q <= high + 1e-9)).all()


def test_an_unreachable_target_gets_the_closest_reach_within_the_limits(arm):
    warnings = []
    result = inverse_kinematics(arm, WRIST, [0.0, 0.1], [[490.0, 117.0, -752.0], [2000.0, 0.0, 0.0]], warn=warnings.append)
    low, high = limits(arm)
    q = result.values[1] * arm.scales
    assert ((q >= low - 1e-9) & (q <= high + 1e-9)).all() and result.contact_gap_mm.max() <= 1.0
    assert min(cone_margins(arm, q).values()) >= -0.01
    assert result.distance_mm[1] > 900 and "out of reach" in warnings[0] and f"{result.distance_mm[1]:.2f} mm" in warnings[0]
    # no posture within the limits and cones comes closer: sampled
    closest = min(np.linalg.norm(wrist_at(arm, q) - [2000.0, 0.0, 0.0]) for q in poses_inside_limits_and_cones(arm, 300, seed=1))
    assert result.distance_mm[1] <= closest + 1.0


def test_the_secondary_task_moves_the_elbow_not_the_hand(arm):
    target = wrist_at(arm, arm.q_from_values({"GH.theta_h": 30.0, "UH.theta_u": -90.0}))
    rest_q, _ = InverseKinematics(arm, WRIST, secondary="rest").solve(target, arm.rest())
    comfort_q, _ = InverseKinematics(arm, WRIST, secondary="comfort").solve(target, arm.rest())
    elbow = {name: forward_kinematics(arm.source, arm.pose_of(q), check=False).relative["UH"][:3, 3] for name, q in (("rest", rest_q), ("comfort", comfort_q))}
    assert np.linalg.norm(elbow["rest"] - elbow["comfort"]) > 5.0  # mm: the null space used
    assert np.linalg.norm(wrist_at(arm, rest_q) - target) <= 0.1 and np.linalg.norm(wrist_at(arm, comfort_q) - target) <= 0.1


def test_bad_effectors_and_secondaries_are_refused(arm):
    with pytest.raises(WorkbenchError, match="--effector: no bone 'femur'"):
        InverseKinematics(arm, Effector("femur", (0.0, 0.0, 0.0)))
    with pytest.raises(WorkbenchError, match="--effector: bone 'thorax' does not move"):
        InverseKinematics(arm, Effector("thorax", (0.0, 0.0, 0.0)))
    with pytest.raises(WorkbenchError, match="--secondary must be one of"):
        InverseKinematics(arm, WRIST, secondary="lazy")
    with pytest.raises(WorkbenchError, match="targets must be finite"):
        inverse_kinematics(arm, WRIST, [0.0], [[np.nan, 0.0, 0.0]])


def test_the_command_writes_a_motion_inverse_dynamics_accepts(tmp_path):
    def cli(*args):
        return subprocess.run([sys.executable, "-m", "workbench.cli", *map(str, args)], capture_output=True, text=True, encoding="utf-8")

    assert cli("model", "template", "upper-limb", "--out", tmp_path / "arm", "--density", 1100).returncode == 0
    time = np.linspace(0, 1, 11)
    path = np.column_stack([490 - 30 * time, 117 - 40 * time, -752 + 60 * time])
    (tmp_path / "targets.csv").write_text("time,x,y,z\n" + "".join(f"{t},{x},{y},{z}\n" for t, (x, y, z) in zip(time, path)))
    result = cli("model", "ik", tmp_path / "arm" / "model.json", "--targets", tmp_path / "targets.csv", "--effector", "radius:490,117,-752",
                 "--out", tmp_path / "motion.csv")
    assert result.returncode == 0, result.stderr
    rows = (tmp_path / "motion.csv").read_text().splitlines()
    assert rows[0].startswith("time,SC.theta_c") and len(rows) == 12
    values = np.array([[float(v) for v in row.split(",")[1:]] for row in rows[1:]])
    assert np.abs(np.diff(values, axis=0)).max() < 10.0  # degrees between frames: no jumps
    again = cli("model", "inverse-dynamics", tmp_path / "arm" / "model.json", "--motion", tmp_path / "motion.csv", "--out", tmp_path / "tau.csv")
    assert again.returncode == 0, again.stderr
    bad = cli("model", "ik", tmp_path / "arm" / "model.json", "--targets", tmp_path / "targets.csv", "--effector", "femur:0,0,0",
              "--out", tmp_path / "m2.csv")
    assert bad.returncode == 2 and "--effector: no bone 'femur'" in bad.stderr and not (tmp_path / "m2.csv").exists()


def test_orientation_targets_are_reached_with_the_position(arm):
    from scipy.spatial.transform import Rotation

    poses = poses_inside_limits_and_cones(arm, 4, seed=5)
    rest = forward_kinematics(arm.source).bones["radius"][:3, :3]
    targets, turns = [], []
    for pose in poses:
        targets.append(wrist_at(arm, pose))
        rotation = forward_kinematics(arm.source, arm.pose_of(pose), check=False).bones["radius"][:3, :3]
        turns.append(np.degrees(Rotation.from_matrix(rotation @ rest.T).as_rotvec()))  # R = Rot(r) R_rest
    result = inverse_kinematics(arm, WRIST, np.arange(4.0), targets, orientations=turns)
    assert result.distance_mm.max() <= 0.5 and result.angle_error_deg.max() <= 0.5
    for q, target, turn in zip(result.values * arm.scales, targets, turns):
        assert np.linalg.norm(wrist_at(arm, q) - target) <= 0.5
        rotation = forward_kinematics(arm.source, arm.pose_of(q), check=False).bones["radius"][:3, :3]
        wanted = Rotation.from_rotvec(np.radians(turn)).as_matrix() @ rest
        assert np.degrees(Rotation.from_matrix(rotation @ wanted.T).magnitude()) <= 0.5
        assert min(cone_margins(arm, q).values()) >= -0.01
