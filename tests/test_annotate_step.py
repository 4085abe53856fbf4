"""The ``annotate_forearm`` pipeline step: the assembled phantom forearm annotated into a
topological model through the plugin steps, checked against the phantom's own geometry."""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import REPO, run_files
from workbench.errors import WorkbenchError
from workbench.io import MANIFEST_NAME
from workbench.pipeline.run import load_recipe, plan, run_recipe

RECIPE = """
format = "workbench.recipe/1"
name = "annotate_small"

[[steps]]
id = "phantom"

[[steps]]
id = "reconstruct"
[steps.parameters]
modality = "ct"
source = "truth"

[[steps]]
id = "assemble"

[[steps]]
id = "annotate_forearm"
[steps.parameters]
hinge = {{ name = "UR", min_deg = -80, max_deg = 85 }}
pronator_pcsa_cm2 = 1.5
supinator_pcsa_cm2 = 3.0
pose_deg = {pose}
"""

EDIT_STEPS = ["joints.create"] + ["muscles.attachment"] * 5 + ["muscles.action_line"] * 2 + ["rigid_bodies.hand_forearm", "skin.attach"]


def _recipe(folder: Path, *, pose: float = 45.0) -> Path:
    path = folder / f"annotate_{pose:g}.toml"
    path.write_text(RECIPE.format(pose=pose))
    return path


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    base = tmp_path_factory.mktemp("annotate")
    return run_recipe(_recipe(base), base / "run1")


def _model_dir(result) -> Path:
    return result.out_dir / "annotate_forearm" / "annotated_model"


def _load(result):
    from workbench.model.entities import load_model

    return load_model(_model_dir(result) / "model.json")  # re-checks mesh files, triangles, centroids


def test_step_writes_the_annotated_forearm(run):
    model = _load(run)
    assert [b.name for b in model.bones] == ["ulna", "radius"]
    (joint,) = model.joints
    assert (joint.name, joint.type, joint.reference_bone, joint.moving_bone) == ("UR", "hinge", "ulna", "radius")
    theta = joint.rotation[0]
    assert (theta.name, theta.min, theta.max) == ("theta_r", -80.0, 85.0)
    assert theta.rest == pytest.approx(0.0, abs=1e-6)  # the surfaces are the assembly posture
    assert {m.name: m.action_lines for m in model.muscles} == {"pronator_quadratus": ["pronator"], "supinator": ["supinator"]}
    assert {line.name: (line.attachments, line.pcsa_cm2) for line in model.action_lines} == {
        "pronator": (["pronator.origin", "pronator.insertion"], 1.5),
        "supinator": (["supinator.origin", "supinator.guide", "supinator.insertion"], 3.0),
    }
    assert model.bone("radius").rigid_body.shared_with == ["ulna"]
    assert 0 < model.skins[0].thickness_mm["mean"] < 1.6 + 4.0 + 0.5  # skin + fat of the phantom spec
    assert [edit["step"] for edit in model.source["edits"]] == EDIT_STEPS  # every edit through a plugin step
    assert set(model.source["assembly"]["components"]) == {"ulna", "radius", "skin", "flexors", "extensors"}


def test_attachment_centroids_lie_on_the_assembled_bone_surfaces(run):
    from workbench.surfaces.mesh import point_distance, read_mesh

    model = _load(run)
    for attachment in model.attachments:
        bone = read_mesh(run.out_dir / "assemble" / "model" / "ct" / f"{attachment.bone}.ply")  # the step's input, not its copy
        point = np.asarray(model.bone(attachment.bone).frame) @ np.append(attachment.centroid, 1.0)
        # a 2.5 mm brush on a bone of radius ~6 mm: the area centroid sits < r^2 / 2R inside
        assert point_distance(bone, point[:3])[0] < 0.6, attachment.name
        assert len(attachment.triangles) > 10


def test_exports_frames_and_relative_paths(run):
    folder = _model_dir(run)
    frames = json.loads((folder / "frames.json").read_text())
    reference, relative = (np.asarray(frames["joints"]["UR"][k]) for k in ("reference", "relative"))
    turn = Rotation.from_matrix(reference[:3, :3].T @ relative[:3, :3]).as_rotvec(degrees=True)
    np.testing.assert_allclose(turn, [0, 0, 45.0], atol=1e-9)  # the pose angle, about the hinge's own Z
    root = ET.parse(folder / "arm.osim").getroot()
    assert len(list(root.iter("Thelen2003Muscle"))) == 2 and len(list(root.iter("CustomJoint"))) == 1
    assert {p.name for p in (folder / "arm_geometry").iterdir()} == {"ulna.stl", "radius.stl", MANIFEST_NAME}
    document = json.loads((folder / "model.json").read_text())
    named = [b["mesh"] for b in document["bones"]] + [document["skins"][0]["outer"], document["skins"][0]["inner"]]
    assert all(not Path(name).is_absolute() and (folder / name).is_file() for name in named)
    for path in folder.rglob("*"):
        if path.suffix in (".json", ".osim"):
            assert str(run.out_dir.parent) not in path.read_text() and "/tmp" not in path.read_text(), path


def test_evaluation_checks_the_annotation_against_the_phantom_anatomy(run):
    from workbench.pipeline.evaluation import run_metrics

    inputs = {"annotated_model": _model_dir(run), "phantom": run.out_dir / "phantom" / "phantom" / "phantom.json"}
    metrics = run_metrics(inputs, modalities=[])["annotation"]
    # the hinge was fitted to the reconstructed radius; the reference is the phantom's analytic
    # centre line of the radius (straight from z = 0 to z = length)
    assert metrics["hinge_to_true_axis"]["UR"]["angle_deg"] < 1.0
    assert metrics["hinge_to_true_axis"]["UR"]["midpoint_offset_mm"] < 0.3
    # the analytic bone field (~ signed distance) at the centroids: just inside the true surface
    distances = metrics["attachment_to_true_surface_mm"]
    assert set(distances) == {a.name for a in _load(run).attachments}
    assert all(-0.6 < d < 0.2 for d in distances.values()), distances


def test_hinge_check_measures_a_known_tilt_and_offset():
    from workbench.pipeline.evaluation import _hinge_against_axis

    frame = np.eye(4)
    frame[:3, :3] = Rotation.from_euler("x", 10, degrees=True).as_matrix()
    frame[:3, 3] = [3.0, 0.0, 20.0]
    row = _hinge_against_axis(frame, np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 40.0]))
    assert row == {"angle_deg": pytest.approx(10.0, abs=1e-4), "midpoint_offset_mm": pytest.approx(3.0, abs=1e-4)}


def test_same_recipe_gives_identical_files_and_a_rerun_skips_every_step(run, tmp_path):
    again = run_recipe(_recipe(tmp_path), tmp_path / "run2")
    assert run_files(again.out_dir) == run_files(run.out_dir)
    rerun = run_recipe(_recipe(tmp_path), run.out_dir)
    assert all(step.skipped for step in rerun.steps)


def test_a_changed_pose_reruns_only_the_annotation(run, tmp_path):
    import shutil

    copy = tmp_path / "copy"
    shutil.copytree(run.out_dir, copy)
    changed = run_recipe(_recipe(tmp_path, pose=-30.0), copy)
    assert [s.name for s in changed.steps if not s.skipped] == ["annotate_forearm"]
    before, after = run_files(_model_dir(run)), run_files(copy / "annotate_forearm" / "annotated_model")
    assert {name for name in before if before[name] != after[name]} == {"frames.json"}  # the model itself is unchanged


@pytest.mark.parametrize("parameters, needle", [
    ({"pose_deg": 120}, "pose_deg 120 is outside the range [-90, 90] of hinge 'UR'"),
    ({"hinge": {"min_deg": 30, "max_deg": 10}}, "hinge 'UR': min_deg 30 must be below max_deg 10"),
    ({"hinge": {"min_deg": 10, "max_deg": 30}, "pose_deg": 20}, "must contain the assembly posture"),
    ({"pronator_pcsa_cm2": 0}, "pronator_pcsa_cm2"),
    ({"fascia": []}, "fascia"),
    ({"colour": "red"}, "colour"),
    ({"hand_forearm": {"hand_mass_kg": -1}}, "step 'rigid_bodies.hand_forearm': hand_mass_kg"),
])
def test_bad_parameters_are_one_line_errors(parameters, needle):
    from workbench.plugins import get_step, validate_parameters

    with pytest.raises(WorkbenchError, match="annotate_forearm") as error:
        validate_parameters(get_step("annotate_forearm"), parameters)
    assert needle in str(error.value) and "\n" not in str(error.value)


def test_a_missing_component_names_it_and_writes_nothing(run, tmp_path):
    from workbench.plugins import RunContext, get_step, validate_parameters

    step = get_step("annotate_forearm")
    context = RunContext(out_dir=tmp_path, inputs={"assembly": run.out_dir / "assemble" / "model"})
    with pytest.raises(WorkbenchError, match="component 'dermis': not in the assembled model") as error:
        step.run(context, validate_parameters(step, {"skin": "dermis"}))
    assert "\n" not in str(error.value) and not any(tmp_path.iterdir())


def test_shipped_recipe_annotates_and_moves_the_forearm_before_evaluating():
    recipe, _ = load_recipe(REPO / "pipeline" / "phantom_arm.toml")
    planned = {p.spec.label: p for p in plan(recipe)}
    labels = list(planned)
    assert labels[-6:] == ["annotate_forearm", "dynamics.motion", "dynamics.moment_arms", "dynamics.inverse", "dynamics.simulate", "evaluate"]
    assert planned["annotate_forearm"].reads == ["assembly"] and planned["annotate_forearm"].writes == ["annotated_model", "topological_model"]


def test_the_step_and_its_plugins_import_no_gui():
    code = (
        "import sys\n"
        "import workbench_forearm, workbench.pipeline.steps, workbench.pipeline.evaluation, workbench.cli.model, workbench.model.export\n"
        "from workbench.plugins import get_step\n"
        "import workbench_joints\n"
        "for step in ('annotate_forearm', 'joints.create', 'muscles.attachment', 'muscles.action_line', 'rigid_bodies.hand_forearm', 'skin.attach'):\n"
        "    get_step(step)\n"
        "loaded = sorted(m for m in sys.modules if m.split('.')[0] in ('napari', 'PyQt6', 'PyQt5', 'PySide6', 'qtpy', 'magicgui', 'vispy'))\n"
        "assert not loaded, loaded\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
