"""Static optimisation against OpenSim's (issue 14): same criterion, same maximal forces, the
elbow balanced alone; OpenSim in its own interpreter (``WORKBENCH_OPENSIM_PYTHON``), skipped
without it."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

pytest.importorskip("pinocchio")
pytest.importorskip("qpsolvers")
OPENSIM_PYTHON = os.environ.get("WORKBENCH_OPENSIM_PYTHON")
pytestmark = pytest.mark.skipif(not OPENSIM_PYTHON, reason="set WORKBENCH_OPENSIM_PYTHON to a python with the opensim wheel")
BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def test_forces_equal_opensims_static_optimisation(tmp_path):
    sys.path.insert(0, str(BENCHMARKS))
    try:
        from bench_muscle_forces import difference_percent, loaded_flexion, opensim_static
    finally:
        sys.path.remove(str(BENCHMARKS))
    from workbench_muscle_forces.static import static_optimization

    model, body, motion = loaded_flexion()
    ours = static_optimization(body, motion, coordinates=["UH.theta_u"])
    theirs = opensim_static(OPENSIM_PYTHON, model, body, motion, "theta_u", tmp_path)
    assert difference_percent(ours, theirs) <= 2.0
