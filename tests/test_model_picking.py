"""Picking on bone surfaces (issue 17, item 2), headless: the muscle editor turns a click (a
view ray in 3-D, a slice-plane point in 2-D) into the bone surface point it shows, checked
against analytic spheres; the ray query itself against the analytic entry point."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from workbench.model.entities import Model, save_model
from workbench.model.geometry import attachment_centroid, ray_hit

CENTRE = np.array([40.0, -20.0, 15.0])
RADIUS = 10.0


def entry(origin, direction, centre=CENTRE, radius=RADIUS):
    direction = np.asarray(direction, float) / np.linalg.norm(direction)
    offset = np.asarray(origin, float) - centre
    b = direction @ offset
    return origin + (-b - np.sqrt(b * b - (offset @ offset - radius**2))) * direction


@pytest.fixture(scope="module")
def editor(tmp_path_factory):
    from workbench_muscles.editor import MuscleEditor

    ball = trimesh.creation.icosphere(subdivisions=5, radius=RADIUS)
    ball.apply_translation(CENTRE)
    pebble = trimesh.creation.icosphere(subdivisions=3, radius=4.0)
    pebble.apply_translation(CENTRE + [0.0, 40.0, 0.0])
    # the ball is stored in a bone frame turned and moved away from O0: picks come back in O0
    frame = np.eye(4)
    frame[:3, :3] = trimesh.transformations.rotation_matrix(np.radians(35), [1, 2, 3])[:3, :3]
    frame[:3, 3] = [5.0, -7.0, 11.0]
    local = ball.copy()
    local.apply_transform(np.linalg.inv(frame))
    model = Model.model_validate({"bones": [{"name": "ball", "mesh": "ball.ply", "frame": frame.tolist()}, {"name": "pebble", "mesh": "pebble.ply"}]})
    path = save_model(model, tmp_path_factory.mktemp("pick") / "model.json", meshes={"ball.ply": local, "pebble.ply": pebble})
    return MuscleEditor.open(path)


def test_ray_hit_is_the_entry_into_the_sphere():
    ball = trimesh.creation.icosphere(subdivisions=5, radius=RADIUS)
    ball.apply_translation(CENTRE)
    rng = np.random.default_rng(0)
    for _ in range(20):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        origin = CENTRE - 50 * direction + np.cross(direction, rng.normal(size=3)) * 0.5
        point, face, t = ray_hit(ball, origin, direction)
        assert np.linalg.norm(point - entry(origin, direction)) < 0.01  # the icosphere's facets are within 0.01 mm of the sphere
        assert t == pytest.approx(np.linalg.norm(point - origin))
        assert face in ball.ray.intersects_first(origin[None], direction[None])
    assert ray_hit(ball, CENTRE + [0, 0, 50], [0, 0, 1]) is None  # pointing away
    assert ray_hit(ball, CENTRE + [30, 0, 0], [0, 0, 1]) is None  # passing by


@pytest.mark.parametrize("direction", [(0, 1, 0), (1, 1, -0.3), (-1, 0.2, 0.5)])
def test_a_3d_pick_is_the_first_surface_along_the_whole_view_line(editor, direction):
    """The click's point may lie anywhere on the view line (napari gives the point on the camera's
    focal plane): the pick is the surface nearest the camera, the pebble never where the ball is
    in front of it."""
    direction = np.asarray(direction, float)
    for shift in (-100.0, 0.0, 100.0):  # where along the line napari's position lies does not matter
        offset = np.array([2.0, 0.0, -3.0])
        offset -= offset @ direction / (direction @ direction) * direction
        point = CENTRE + offset + shift * direction
        bone, picked = editor.pick(point, direction)
        front = entry(CENTRE + offset - 100 * direction, direction)
        assert bone == "ball" and np.linalg.norm(picked - front) < 0.01


def test_a_3d_pick_meets_the_pebble_in_front_and_misses_empty_space(editor):
    bone, picked = editor.pick(CENTRE + [0.0, 40.0, 0.0], (0, -1, 0))  # from +y: the pebble hides the ball
    assert bone == "pebble" and np.linalg.norm(picked - (CENTRE + [0.0, 44.0, 0.0])) < 0.05
    assert editor.pick(CENTRE, (0, -1, 0), bones=["ball"])[0] == "ball"  # the pebble hidden (not pickable)
    assert editor.pick(CENTRE + [0, 0, 30.0], (0, 1, 0)) is None


def test_a_2d_pick_on_the_cut_is_exact_and_a_brushed_patch_is_centred_there(editor):
    cut = np.sqrt(RADIUS**2 - 4.0**2)
    for angle in np.radians([0.0, 115.0, 250.0]):
        on_cut = CENTRE + [cut * np.cos(angle), cut * np.sin(angle), 4.0]
        bone, picked = editor.pick(on_cut)
        assert bone == "ball" and np.linalg.norm(picked - on_cut) < 0.01
        triangles = editor.brush_all("ball", [picked], radius_mm=2.0)
        frame = np.asarray(editor.model.bone("ball").frame)
        centroid = frame[:3, :3] @ attachment_centroid(editor.mesh("ball"), triangles) + frame[:3, 3]
        # a 2 mm cap of a 10 mm sphere: its centroid lies (R - sqrt(R^2 - r^2)) / 2 = 0.10 mm inside
        assert np.linalg.norm(centroid - picked) == pytest.approx((RADIUS - np.sqrt(RADIUS**2 - 4.0)) / 2, abs=0.05)
    bone, picked = editor.pick(CENTRE + [0.0, 0.0, 9.0])  # inside the ball: the nearest surface point
    assert bone == "ball" and np.linalg.norm(picked - (CENTRE + [0.0, 0.0, RADIUS])) < 0.05
