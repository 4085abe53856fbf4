"""Inverse dynamics against OpenSim's InverseDynamicsSolver on the exported model (issue 13).

OpenSim runs in its own interpreter (``WORKBENCH_OPENSIM_PYTHON``; ``scripts/setup`` makes one
in ``.venv-opensim``), driven by ``benchmarks/_opensim_inverse.py``; skipped without it."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pinocchio")
OPENSIM_PYTHON = os.environ.get("WORKBENCH_OPENSIM_PYTHON")
pytestmark = pytest.mark.skipif(not OPENSIM_PYTHON, reason="set WORKBENCH_OPENSIM_PYTHON to a python with the opensim wheel")

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.mark.parametrize("label", ["elbow flexion", "shoulder elevation + 2 kg"])
def test_inverse_dynamics_equals_opensim(tmp_path, label):
    sys.path.insert(0, str(BENCHMARKS))
    try:
        from bench_dynamics import WRIST, motions, opensim_inverse, template_model
    finally:
        sys.path.remove(str(BENCHMARKS))
    from workbench.model.export import osim_document
    from workbench_dynamics.inverse import inverse_dynamics
    from workbench_dynamics.multibody import build_multibody, merge_point_mass

    model, _ = template_model()
    motion, load_kg = motions(build_multibody(model))[label]
    loaded = merge_point_mass(model, "radius", WRIST, load_kg) if load_kg else model
    body = build_multibody(loaded)
    osim_document(loaded).write(tmp_path / "arm.osim")
    theirs, _, _ = opensim_inverse(OPENSIM_PYTHON, tmp_path / "arm.osim", body, motion, tmp_path)
    ours = inverse_dynamics(body, motion, contact="none").tau
    distal = [i for i, c in enumerate(body.coordinates) if c.joint in ("GH", "UH", "UR")]
    assert np.abs(ours[:, distal] - theirs[:, distal]).max() <= 0.005 * np.abs(theirs[:, distal]).max()
