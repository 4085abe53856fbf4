"""The end-to-end example: the phantom forearm annotated through the plugin steps."""

from __future__ import annotations

import importlib.util
import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import REPO
from workbench.model.entities import load_model


@pytest.mark.slow
def test_phantom_forearm_is_annotated_end_to_end(tmp_path):
    spec = importlib.util.spec_from_file_location("phantom_arm", REPO / "examples" / "phantom_arm.py")
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    model = load_model(example.build(tmp_path))  # load_model re-checks meshes, triangles, centroids
    assert [b.name for b in model.bones] == ["ulna", "radius"]
    assert {m.name for m in model.muscles} == {"pronator_quadratus", "supinator"}
    # the phantom was reconstructed at the assembly posture, so the hinge rests at 0 degrees
    assert model.joint("UR").rotation[0].rest == pytest.approx(0.0, abs=1e-6)
    for attachment in model.attachments:
        assert len(attachment.triangles) > 10
    # the pronator sites face each other across the interosseous gap (x, y plane)
    ulna_centre, radius_centre = (_vertices(tmp_path, model, bone).mean(axis=0)[:2] for bone in ("ulna", "radius"))
    origin, insertion = (np.asarray(model.attachment(n).centroid)[:2] for n in ("pronator.origin", "pronator.insertion"))
    assert (origin - ulna_centre) @ (radius_centre - ulna_centre) > 0
    assert (insertion - radius_centre) @ (ulna_centre - radius_centre) > 0
    assert model.bone("ulna").rigid_body.shared_with == ["radius"]
    assert 0 < model.skins[0].thickness_mm["mean"] < 1.6 + 4.0 + 0.5  # skin + fat of the phantom spec
    frames = json.loads((tmp_path / "frames.json").read_text())
    reference = np.asarray(frames["joints"]["UR"]["reference"])
    relative = np.asarray(frames["joints"]["UR"]["relative"])
    turn = Rotation.from_matrix(reference[:3, :3].T @ relative[:3, :3]).as_rotvec(degrees=True)
    np.testing.assert_allclose(turn, [0, 0, 45.0], atol=1e-9)  # about the hinge's own Z
    root = ET.parse(tmp_path / "arm.osim").getroot()
    assert len(list(root.iter("Thelen2003Muscle"))) == 2 and len(list(root.iter("CustomJoint"))) == 1


def _vertices(folder, model, bone):
    import trimesh

    return trimesh.load(folder / model.bone(bone).mesh, force="mesh").vertices
