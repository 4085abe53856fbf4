"""Recipe steps ``muscles.static_optimization`` (reads ``topological_model`` and ``motion``,
writes ``muscle_forces``: FORCES.csv as ``workbench model static-optimization`` writes it) and
``muscles.dynamic_optimization`` (same inputs, writes ``muscle_dynamics``: the run folder of
``workbench model dynamic-optimization``), and the artefact kinds they add.  Imports only
pydantic and the plugin API at load time."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from pydantic import BaseModel, ConfigDict, Field

from workbench.model.editing import MODEL_ARTEFACT
from workbench.pipeline.artefacts import ArtefactKind
from workbench.plugins import FunctionStep, RunContext


class _ForceParameters(BaseModel):
    """What both optimisations take: criterion, strength (MPa), the lines and coordinates, and
    how the model becomes a multibody system."""

    model_config = ConfigDict(extra="forbid")

    criterion: str = Field("stress2", pattern="^(stress2|stress3)$")
    strength_mpa: Optional[float] = Field(None, gt=0, le=100)
    coordinates: Optional[list[str]] = None
    lines: Optional[list[str]] = None
    density_kg_m3: Optional[float] = Field(None, gt=0, lt=1e5)
    loads: list[str] = Field(default_factory=list, description="point masses KG@BONE:x,y,z (kg; mm of O0 at rest)")


class StaticParameters(_ForceParameters):
    force_length: bool = Field(False, description="bound each line by F_max f_L cos(alpha) at its current length (seed eq. 5.13)")


class DynamicParameters(_ForceParameters):
    nodes: int = Field(21, ge=3, le=500, description="collocation nodes (the seed used 21)")
    tendon: str = Field("rigid", pattern="^(rigid|compliant)$")


def _static_step(context: RunContext, parameters: StaticParameters) -> dict[str, Path]:
    import numpy as np

    from workbench_dynamics.motion import read_motion, write_table_csv
    from workbench_dynamics.steps import body_for_step
    from workbench_muscle_forces.static import static_optimization

    body = body_for_step(context, parameters)
    motion = read_motion(context.input("motion"), body)
    result = static_optimization(body, motion, criterion=parameters.criterion, strength_mpa=parameters.strength_mpa,
                                 lines=parameters.lines, coordinates=parameters.coordinates, force_length=parameters.force_length)
    header = ["time", *result.lines, *(f"residual.{n}" for n in result.coordinates)]
    path = write_table_csv(context.out_dir / "forces.csv", header, np.column_stack([result.time, result.forces, result.residuals]))
    write_table_csv(context.out_dir / "forces_normalised.csv", ["time", *result.lines], np.column_stack([result.time, result.normalised]))
    return {"muscle_forces": path}


def _dynamic_step(context: RunContext, parameters: DynamicParameters) -> dict[str, Path]:
    from workbench_dynamics.motion import read_motion
    from workbench_dynamics.steps import body_for_step
    from workbench_muscle_forces.cli import write_dynamic
    from workbench_muscle_forces.dynamic import dynamic_optimization

    body = body_for_step(context, parameters)
    motion = read_motion(context.input("motion"), body)
    result = dynamic_optimization(body, motion, lines=parameters.lines, coordinates=parameters.coordinates, nodes=parameters.nodes,
                                  criterion=parameters.criterion, strength_mpa=parameters.strength_mpa, tendon=parameters.tendon)
    folder = context.out_dir / "dynamic_optimization"
    folder.mkdir(parents=True, exist_ok=True)
    write_dynamic(result, folder)
    return {"muscle_dynamics": folder}


def _folder(path):
    from workbench.io import read_json

    return read_json(Path(path) / "report.json")


def _csv(path):
    from workbench_dynamics.motion import read_table_csv

    return read_table_csv(path)


KINDS = [ArtefactKind("muscle_forces", "file", "FORCES.csv: time (s), force per action line (N), residual.JOINT.param (N mm)", _csv),
         ArtefactKind("muscle_dynamics", "folder", "a dynamic optimisation run: forces/activations/excitations/tracking CSV + PNG, "
                      "report.json", _folder)]

STEPS = [
    FunctionStep("muscles.static_optimization", _static_step, StaticParameters, reads=(MODEL_ARTEFACT, "motion"), writes=("muscle_forces",),
                 version="2", summary="muscle forces by static optimisation (sum of stress^p, residual actuators) along a motion"),
    FunctionStep("muscles.dynamic_optimization", _dynamic_step, DynamicParameters, reads=(MODEL_ARTEFACT, "motion"),
                 writes=("muscle_dynamics",), version="1",
                 summary="excitations, activations and forces by direct collocation (CasADi + IPOPT, Zajac units) tracking a motion"),
]
