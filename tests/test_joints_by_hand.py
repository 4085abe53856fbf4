"""Joints by hand (issue 17, item 3), headless: the joint editor's draft -- frames placed on
picked surface points, turned, permuted, aligned and centred on spheres and cylinders fitted to
brushed patches -- checked against closed forms on analytic meshes, and the joints it creates
valid, saved and reopened the same."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import trimesh

from workbench.errors import WorkbenchError
from workbench.model import kinematics as kin
from workbench.model.entities import Model, load_model, save_model

CENTRE = np.array([40.0, -20.0, 15.0])  # the ball's centre, (x, y, z) mm
RADIUS = 10.0
AXIS_POINT, AXIS = np.array([-30.0, 5.0, 2.0]), np.array([1.0, 2.0, 2.0]) / 3.0  # the shaft's axis
SHAFT_RADIUS = 6.0


def turned(degrees, axis, translation) -> np.ndarray:
    frame = trimesh.transformations.rotation_matrix(np.radians(degrees), axis)
    frame[:3, 3] = translation
    return frame


def shaft_mesh() -> trimesh.Trimesh:
    """A cylinder of radius 6 mm round AXIS (its vertices exactly on it), 60 mm long, centred on AXIS_POINT."""
    mesh = trimesh.creation.cylinder(radius=SHAFT_RADIUS, height=60.0, sections=64)
    mesh = trimesh.Trimesh(*trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=3.0))
    # subdivision puts new vertices on chords: project the side's back onto the cylinder
    side = np.abs(mesh.vertices[:, 2]) < 30.0 - 1e-9
    radial = np.linalg.norm(mesh.vertices[:, :2], axis=1)
    mesh.vertices[side, :2] *= (SHAFT_RADIUS / radial[side])[:, None]
    mesh.apply_transform(trimesh.geometry.align_vectors([0, 0, 1], AXIS))
    mesh.apply_translation(AXIS_POINT)
    return mesh


@pytest.fixture(scope="module")
def model_path(tmp_path_factory):
    """Three bones: a ball (icosphere, radius 10 mm, exactly on the sphere) stored in a bone
    frame turned and moved away from O0, a shaft (cylinder, radius 6 mm) and a pebble."""
    ball = trimesh.creation.icosphere(subdivisions=4, radius=RADIUS)
    ball.apply_translation(CENTRE)
    ball_frame = turned(35.0, [1, 2, 3], [5.0, -7.0, 11.0])
    local = ball.copy()
    local.apply_transform(np.linalg.inv(ball_frame))
    pebble = trimesh.creation.icosphere(subdivisions=2, radius=4.0)
    pebble.apply_translation([0.0, 60.0, 0.0])
    model = Model.model_validate({"bones": [
        {"name": "ball", "mesh": "ball.ply", "frame": ball_frame.tolist()},
        {"name": "shaft", "mesh": "shaft.ply"},
        {"name": "pebble", "mesh": "pebble.ply"}]})
    meshes = {"ball": local, "shaft": shaft_mesh(), "pebble": pebble}
    return save_model(model, tmp_path_factory.mktemp("byhand") / "model.json", meshes={f"{n}.ply": m for n, m in meshes.items()}), meshes


@pytest.fixture
def editor(model_path):
    """The model opened for editing, its meshes the exact float64 ones (PLY stores float32,
    1e-6 mm off the analytic surfaces)."""
    from workbench_joints.editor import JointEditor

    path, meshes = model_path
    editor = JointEditor.open(path)
    editor.meshes.update({name: mesh.copy() for name, mesh in meshes.items()})
    return editor


def assert_direct_orthonormal(frame):
    rotation = np.asarray(frame)[:3, :3]
    np.testing.assert_allclose(rotation.T @ rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0, abs=1e-12)


def test_a_pick_in_3d_is_the_entry_into_the_sphere_with_its_normal(editor):
    direction = np.array([0.3, -1.0, 0.2])
    direction /= np.linalg.norm(direction)
    through = CENTRE + np.array([2.0, 0.0, -1.5])  # a view ray past the centre
    offset = through - CENTRE
    b = direction @ offset
    entry = through + (-b - np.sqrt(b * b - (offset @ offset - RADIUS**2))) * direction
    pick = editor.pick(through + 500.0 * direction, direction)
    assert pick.bone == "ball"
    assert np.linalg.norm(pick.point - entry) < 1e-9 + 0.02  # on a facet of the icosphere: within its sagitta
    assert np.degrees(np.arccos(pick.normal @ (entry - CENTRE) / RADIUS)) < 3.0  # the facet's normal, not the radius
    frame = editor.place("reference", pick, along_normal=True)
    np.testing.assert_allclose(frame[:3, 3], pick.point)
    np.testing.assert_allclose(frame[:3, 2], pick.normal, atol=1e-12)
    assert_direct_orthonormal(frame)


def test_a_pick_at_a_pose_comes_back_at_the_assembly(editor):
    """With a joint moving the ball away, a click on the shown ball gives the point where the
    ball is in the assembly (frames are placed there)."""
    from workbench_joints import create_joint

    editor.model = create_joint(editor.model, name="J", type="ball_and_socket", reference_bone="shaft", moving_bone="ball",
                                reference_frame_o0=kin.homogeneous(np.eye(3), AXIS_POINT), limits={"theta": (-90, 90)})
    editor.move("J", "theta", 40.0)
    shown = editor.posture().bones["ball"] @ kin.inverse(editor.model.bone("ball").frame)  # assembly -> shown
    top = CENTRE + [0.0, 0.0, RADIUS]
    shown_top = shown[:3, :3] @ top + shown[:3, 3]
    pick = editor.pick(shown_top + 0.01 * shown[:3, 2], None)  # a 2-D click just off the shown top
    assert pick.bone == "ball" and np.linalg.norm(pick.point - top) < 0.05


def test_every_proper_permutation_keeps_a_right_handed_orthonormal_frame(editor):
    start = turned(20.0, [0, 1, 1], [1.0, 2.0, 3.0])
    editor.draft.frames["reference"] = start
    proper = 0
    for letters in itertools.permutations("xyz"):
        for signs in itertools.product(("", "-"), repeat=3):
            order = ",".join(s + a for s, a in zip(signs, letters))
            columns = [(-1 if s else 1) * start[:3, "xyz".index(a)] for s, a in zip(signs, letters)]
            if np.linalg.det(np.column_stack(columns)) < 0:
                with pytest.raises(WorkbenchError, match="left-handed"):
                    editor.permute("reference", order)
                continue
            editor.draft.frames["reference"] = start
            frame = editor.permute("reference", order)
            assert_direct_orthonormal(frame)
            np.testing.assert_allclose(frame[:3, :3], np.column_stack(columns), atol=1e-15)
            np.testing.assert_allclose(frame[:3, 3], start[:3, 3])
            proper += 1
    assert proper == 24  # the rotation group of the cube


def test_a_turn_about_an_own_axis_is_the_closed_form(editor):
    start = turned(-50.0, [1, 0, 2], [4.0, 0.0, -2.0])
    editor.draft.frames["reference"] = start
    frame = editor.rotate("reference", "x", 30.0)
    c, s = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
    np.testing.assert_allclose(frame[:3, :3], start[:3, :3] @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]]), atol=1e-14)
    np.testing.assert_allclose(frame[:3, 3], start[:3, 3])
    for axis in "yzy":
        frame = editor.rotate("reference", axis, 17.0)
    assert_direct_orthonormal(frame)
    with pytest.raises(WorkbenchError, match="x, y or z"):
        editor.rotate("reference", "w", 1.0)


def test_the_relative_frame_follows_the_reference_until_placed_and_aligns(editor):
    editor.draft.frames["reference"] = turned(10.0, [0, 0, 1], [1.0, 1.0, 1.0])
    np.testing.assert_array_equal(editor.frame("relative"), editor.frame("reference"))
    editor.move_origin("relative", [5.0, 6.0, 7.0])
    editor.rotate("relative", "y", 33.0)
    frame = editor.align("relative")
    np.testing.assert_allclose(frame[:3, :3], editor.frame("reference")[:3, :3])
    np.testing.assert_allclose(frame[:3, 3], [5.0, 6.0, 7.0])


def brush_around(editor, surface_points, radius_mm=4.0):
    """Brush by 2-D clicks at ``surface_points`` (mm, O0)."""
    for point in surface_points:
        editor.brush(editor.pick(point, None), radius_mm=radius_mm)


def test_a_sphere_fitted_to_a_brushed_patch_is_the_analytic_centre(editor):
    """A patch brushed on a cap of the analytic sphere (in a turned bone frame): the frame's
    origin moves to the sphere's centre to 1e-6 mm, its axes stay."""
    points = [CENTRE + RADIUS * np.array(d) / np.linalg.norm(d) for d in ([1, 0.2, 0.3], [1, -0.3, 0.1], [0.9, 0.1, -0.4])]
    brush_around(editor, points)
    assert editor.draft.patch_bone == "ball" and 20 < len(editor.draft.patch) < 1000
    vertices = editor.patch_points()
    assert np.all(np.linalg.norm(vertices - CENTRE, axis=1) > RADIUS - 1e-9)
    assert np.all(vertices @ [1, 0, 0] > CENTRE[0])  # a cap on the +x side only
    editor.draft.frames["reference"] = turned(12.0, [1, 1, 0], [0.0, 0.0, 0.0])
    radius, rms = editor.centre_on_sphere("reference")
    assert np.linalg.norm(editor.frame("reference")[:3, 3] - CENTRE) < 1e-6
    assert radius == pytest.approx(RADIUS, abs=1e-6) and rms < 1e-6
    np.testing.assert_allclose(editor.frame("reference")[:3, :3], turned(12.0, [1, 1, 0], [0, 0, 0])[:3, :3])


def test_a_cylinder_fitted_to_a_brushed_patch_is_the_analytic_axis(editor):
    """A patch brushed along one side of the analytic cylinder: z lies on its axis (1e-6),
    the origin on the axis, radius 6 mm."""
    normal = np.cross(AXIS, [0.0, 0.0, 1.0])
    normal /= np.linalg.norm(normal)
    points = [AXIS_POINT + t * AXIS + SHAFT_RADIUS * normal for t in (-15.0, -5.0, 5.0, 15.0)]
    brush_around(editor, points, radius_mm=5.0)
    assert editor.draft.patch_bone == "shaft"
    editor.draft.frames["reference"] = kin.homogeneous(np.eye(3), AXIS_POINT + [3.0, -2.0, 1.0])
    radius = editor.centre_on_cylinder("reference")
    frame = editor.frame("reference")
    assert radius == pytest.approx(SHAFT_RADIUS, abs=1e-6)
    assert np.degrees(np.arccos(min(1.0, abs(frame[:3, 2] @ AXIS)))) < 1e-6
    offset = frame[:3, 3] - AXIS_POINT
    assert np.linalg.norm(offset - (offset @ AXIS) * AXIS) < 1e-6  # on the axis
    assert_direct_orthonormal(frame)
    assert editor.draft.axis_chosen["reference"]


def test_a_fit_needs_a_round_patch(editor):
    editor.draft.frames["reference"] = np.eye(4)
    with pytest.raises(WorkbenchError, match="brush a patch"):
        editor.centre_on_sphere("reference")
    # the shaft's flat end cap: no sphere or cylinder to centre on, the frame stays
    end = AXIS_POINT + 30.0 * AXIS
    brush_around(editor, [end + 0.5 * np.cross(AXIS, [0, 0, 1]) / np.linalg.norm(np.cross(AXIS, [0, 0, 1]))], radius_mm=3.0)
    assert len(editor.patch_points()) >= 6
    for fit in (editor.centre_on_sphere, editor.centre_on_cylinder):
        with pytest.raises(WorkbenchError, match="too flat"):
            fit("reference")
        np.testing.assert_array_equal(editor.frame("reference"), np.eye(4))


def test_a_hinge_built_by_hand_is_valid_saved_and_reopened(editor, tmp_path):
    """Pick a point on the shaft, fit its axis, create a hinge shaft -> pebble: the model is
    valid, the rest posture is the assembly, theta sweeps the pebble about the fitted axis, and
    the saved model reopens with the same joint."""
    from workbench_joints.editor import JointEditor

    normal = np.cross(AXIS, [0.0, 0.0, 1.0])
    normal /= np.linalg.norm(normal)
    brush_around(editor, [AXIS_POINT + t * AXIS + SHAFT_RADIUS * normal for t in (-10.0, 0.0, 10.0)], radius_mm=5.0)
    editor.centre_on_cylinder("reference")
    editor.create(name="elbow", type="hinge", reference_bone="shaft", moving_bone="pebble", range_deg=(-30.0, 120.0))
    joint = editor.model.joint("elbow")
    assert [p.name for p in joint.parameters() if p.free] == ["theta"]
    assert (joint.rotation[0].min, joint.rotation[0].max, joint.rotation[0].rest) == (-30.0, 120.0, 0.0)
    rest = editor.posture()
    np.testing.assert_allclose(rest.bones["pebble"], editor.model.bone("pebble").frame, atol=1e-9)
    # the pebble turns about the fitted axis: a point on the axis stays, the angle is theta
    editor.move("elbow", "theta", 90.0)
    moved = editor.posture().bones["pebble"] @ kin.inverse(rest.bones["pebble"])
    np.testing.assert_allclose(moved[:3, :3] @ AXIS_POINT + moved[:3, 3], AXIS_POINT, atol=1e-6)
    axis = rest.reference["elbow"][:3, 2]
    assert abs(abs(axis @ AXIS) - 1.0) < 1e-9
    angle = np.degrees(np.arccos((np.trace(moved[:3, :3]) - 1) / 2))
    assert angle == pytest.approx(90.0, abs=1e-9)
    saved = JointEditor.open(editor.save(tmp_path / "out" / "model.json"))
    assert saved.model.joint("elbow") == joint
    assert load_model(tmp_path / "out" / "model.json").joint("elbow") == joint
    assert editor.draft.frames == {"reference": None, "relative": None}  # the draft is cleared


@pytest.mark.parametrize("kind", ["ball_and_socket", "ellipsoid"])
def test_ball_and_ellipsoid_joints_by_hand(editor, kind):
    brush_around(editor, [CENTRE + [RADIUS, 0.0, 0.0], CENTRE + [0.0, RADIUS, 0.0]])
    editor.centre_on_sphere("reference")
    editor.create(name="J", type=kind, reference_bone="shaft", moving_bone="ball", range_deg=(-45.0, 45.0),
                  ellipsoid_semi_axes_mm=[30.0, 20.0, 10.0] if kind == "ellipsoid" else None)
    joint = editor.model.joint("J")
    free = [p.name for p in joint.parameters() if p.free]
    assert free == (["theta", "phi", "psi"] if kind == "ball_and_socket" else ["longitude", "latitude"])
    np.testing.assert_allclose(kin.forward_kinematics(editor.model).reference["J"][:3, 3], CENTRE, atol=1e-6)


def test_bad_joints_are_one_line_errors_and_leave_the_model(editor):
    before = editor.model
    with pytest.raises(WorkbenchError, match="place the reference frame first"):
        editor.create(name="J", type="ball_and_socket", reference_bone="shaft", moving_bone="ball")
    editor.draft.frames["reference"] = kin.homogeneous(np.eye(3), AXIS_POINT)
    problems = {
        "same bone": (dict(name="J", type="ball_and_socket", reference_bone="ball", moving_bone="ball"), "both 'ball'"),
        "no name": (dict(name=" ", type="ball_and_socket", reference_bone="shaft", moving_bone="ball"), "name the joint"),
        "hinge without axis": (dict(name="J", type="hinge", reference_bone="shaft", moving_bone="ball"), "no axis to turn about"),
        "ellipsoid without semi-axes": (dict(name="J", type="ellipsoid", reference_bone="shaft", moving_bone="ball"), "semi_axes"),
    }
    for what, (arguments, message) in problems.items():
        with pytest.raises(WorkbenchError, match=message) as caught:
            editor.create(**arguments)
        assert "\n" not in str(caught.value), what
        assert editor.model is before, what
    editor.permute("reference", "yzx")  # the axis is chosen now, the range still empty
    with pytest.raises(WorkbenchError, match="range is empty"):
        editor.create(name="J", type="hinge", reference_bone="shaft", moving_bone="ball", range_deg=(10.0, 10.0))
    editor.create(name="J", type="ball_and_socket", reference_bone="shaft", moving_bone="ball")
    editor.draft.frames["reference"] = kin.homogeneous(np.eye(3), AXIS_POINT)
    with pytest.raises(WorkbenchError, match="exists already"):
        editor.create(name="J", type="ball_and_socket", reference_bone="shaft", moving_bone="pebble")
    with pytest.raises(WorkbenchError, match="already moved by joint 'J'"):  # a second mover of the ball: not a tree
        editor.create(name="K", type="ball_and_socket", reference_bone="pebble", moving_bone="ball")
