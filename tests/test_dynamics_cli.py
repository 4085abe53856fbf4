"""``workbench model moment-arms | inverse-dynamics | simulate``: outputs and bad input.

Every refusal is one line on stderr, exit 2, no traceback, and nothing written.
"""

from __future__ import annotations

import csv
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("pinocchio")

from workbench.model.entities import load_model  # noqa: E402
from workbench_dynamics.moment_arms import moment_arms  # noqa: E402
from workbench_dynamics.motion import minimum_jerk  # noqa: E402
from workbench_dynamics.multibody import build_multibody  # noqa: E402


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "workbench.cli", *map(str, args)], capture_output=True, text=True, encoding="utf-8", cwd=cwd)


def refused(result, *needles):
    assert result.returncode == 2, (result.returncode, result.stdout, result.stderr)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("workbench: error:") and "Traceback" not in result.stderr, result.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    folder = tmp_path_factory.mktemp("arm")
    assert cli("model", "template", "upper-limb", "--out", folder / "arm").returncode == 0
    return folder / "arm" / "model.json"


def write_motion(path, rows, header=("time", "UH.theta_u")):
    path.write_text(",".join(header) + "\n" + "".join(",".join(str(v) for v in row) + "\n" for row in rows))
    return path


def flexion_rows(count=21):
    time, values = minimum_jerk([-10.0], [-100.0], 1.0, rate_hz=(count - 1))
    return [(t, v) for t, v in zip(time, values[:, 0])]


def read_csv(path):
    rows = list(csv.reader(path.open()))
    return rows[0], rows[1:]


def test_moment_arms_file_is_the_library_result(template, tmp_path):
    pose = tmp_path / "pose.json"
    pose.write_text('{"joints": {"UH": {"theta_u": -100}, "GH": {"theta_h": 30}}}')
    result = cli("model", "moment-arms", template, "--pose", pose, "--out", tmp_path / "A.csv")
    assert result.returncode == 0, result.stderr
    header, rows = read_csv(tmp_path / "A.csv")
    body = build_multibody(load_model(template), kinematic_only=True)
    expected = moment_arms(body, body.q_from_values({"UH.theta_u": -100, "GH.theta_h": 30}))
    assert header == ["action_line", *body.names] and [r[0] for r in rows] == [l.name for l in body.source.action_lines]
    assert np.allclose(np.array([[float(v) for v in r[1:]] for r in rows]), expected, rtol=1e-9, atol=1e-9)


def test_inverse_dynamics_writes_torques_and_the_contact(template, tmp_path):
    motion = write_motion(tmp_path / "m.csv", flexion_rows())
    result = cli("model", "inverse-dynamics", template, "--motion", motion, "--density", 1100, "--load", "2@radius:490,117,-752",
                 "--out", tmp_path / "tau.csv")
    assert result.returncode == 0, result.stderr
    header, rows = read_csv(tmp_path / "tau.csv")
    assert header[0] == "time" and header[-2:] == ["ST.force_N", "ST.gap_mm"] and "UH.theta_u" in header and len(rows) == 21
    elbow = np.array([float(r[header.index("UH.theta_u")]) for r in rows])
    assert np.isfinite(elbow).all() and np.abs(elbow).max() > 1000  # N mm: a forearm and 2 kg far from the elbow


def test_simulate_writes_a_run_folder_byte_identical_when_repeated(template, tmp_path):
    motion = write_motion(tmp_path / "m.csv", flexion_rows())
    outputs = []
    for name in ("a", "b"):
        result = cli("model", "simulate", template, "--motion", motion, "--density", 1100, "--lock", "SC.psi_c", "--duration", 0.2,
                     "--controller", "computed-torque", "--out", tmp_path / name)
        assert result.returncode == 0, result.stderr
        outputs.append({p.name: p.read_bytes() for p in sorted((tmp_path / name).iterdir())})
    assert set(outputs[0]) >= {"trajectory.csv", "reference.csv", "torques.csv", "state.csv", "report.json", "tracking.png"}
    assert outputs[0] == outputs[1]
    header, rows = read_csv(tmp_path / "a" / "trajectory.csv")
    assert "SC.psi_c" not in header and len(rows) == 201


@pytest.mark.parametrize("rows, header, needles", [
    ([(0, -10), (0.1, -20), (0.2, -30), (0.3, -40)], ("time", "UH.theta_x"), ["m.csv", "column 'UH.theta_x' is no coordinate"]),
    ([(0, -10), (0.2, -20), (0.1, -30), (0.3, -40)], ("time", "UH.theta_u"), ["m.csv", "row 4: time 0.1 s does not increase"]),
    ([(0, -10), (0.1, -20), (0.2, -300), (0.3, -40)], ("time", "UH.theta_u"), ["m.csv", "frame 2: UH.theta_u = -300 deg outside its limits", "--clamp"]),
    ([(0, -10), (0.1, "nan"), (0.2, -30), (0.3, -40)], ("time", "UH.theta_u"), ["m.csv", "row 3, column 'UH.theta_u': nan is not finite"]),
    ([(0, -10), (0.1, "x"), (0.2, -30), (0.3, -40)], ("time", "UH.theta_u"), ["m.csv", "'x' is not a number"]),
    ([(0, -10), (0.1, -20), (0.2, -30)], ("time", "UH.theta_u"), ["m.csv", "3 frames; a motion needs at least 4"]),
    ([(-10, 0), (-20, 1)], ("UH.theta_u", "time"), ["first column must be 'time'"]),
])
def test_bad_motions_are_refused(template, tmp_path, rows, header, needles):
    motion = write_motion(tmp_path / "m.csv", rows, header)
    for command in ("inverse-dynamics", "simulate"):
        out = tmp_path / f"out-{command}"
        refused(cli("model", command, template, "--motion", motion, "--density", 1100, "--out", out), *needles)
        assert not out.exists()


def test_clamp_clamps_with_a_warning(template, tmp_path):
    motion = write_motion(tmp_path / "m.csv", [(0, -10), (0.1, -20), (0.2, -300), (0.3, -40)])
    result = cli("model", "inverse-dynamics", template, "--motion", motion, "--density", 1100, "--clamp", "--out", tmp_path / "tau.csv")
    assert result.returncode == 0 and "clamped to the joint limits: UH.theta_u" in result.stderr


@pytest.mark.parametrize("extra, needles", [
    ([], ["bone 'clavicle': moves but has no rigid body", "--density"]),
    (["--density", 1100, "--load", "2@femur:0,0,0"], ["--load: no bone 'femur'"]),
    (["--density", 1100, "--load", "2@thorax:0,0,0"], ["bone 'thorax' does not move"]),
    (["--density", 1100, "--load", "heavy"], ["--load 'heavy': expected KG@BONE:x,y,z"]),
    (["--density", -3], ["--density must be a density in kg/m^3 in (0, 100000], got -3"]),
    (["--density", 1100, "--lock", "XX"], ["--lock 'XX': no joint or free coordinate"]),
    (["--density", 1100, "--smoothing", -1], ["--smoothing must be a smoothing penalty in [0, 1e+12], got -1"]),
])
def test_bad_models_and_options_are_refused(template, tmp_path, extra, needles):
    motion = write_motion(tmp_path / "m.csv", flexion_rows())
    refused(cli("model", "inverse-dynamics", template, "--motion", motion, "--out", tmp_path / "tau.csv", *extra), *needles)
    assert not (tmp_path / "tau.csv").exists()


def test_simulate_options_are_checked_before_any_work(template, tmp_path):
    motion = write_motion(tmp_path / "m.csv", flexion_rows())
    for extra, needle in ((["--controller", "magic"], "--controller must be one of"), (["--st", "glue"], "--st must be one of"),
                          (["--dt", 0], "--dt must be a time step in s in (0, 0.05], got 0"), (["--controller", "open-loop"], "--torques TAU.csv goes with")):
        refused(cli("model", "simulate", template, "--motion", motion, "--density", 1100, "--out", tmp_path / "run", *extra), needle)
        assert not (tmp_path / "run").exists()


def test_moment_arms_pose_errors_name_the_pose_file(template, tmp_path):
    pose = tmp_path / "pose.json"
    pose.write_text('{"joints": {"UH": {"theta_u": -500}}}')
    refused(cli("model", "moment-arms", template, "--pose", pose, "--out", tmp_path / "A.csv"), "pose.json", "theta_u = -500")
    pose.write_text('{"joints": ["UH"]}')
    refused(cli("model", "moment-arms", template, "--pose", pose, "--out", tmp_path / "A.csv"), "pose.json", "map joint names")
    assert not (tmp_path / "A.csv").exists()
