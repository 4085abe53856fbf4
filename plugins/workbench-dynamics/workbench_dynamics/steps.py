"""Recipe steps of the dynamics plugin and the artefact kinds they hand each other.

* ``dynamics.motion`` -- a minimum-jerk MOTION.csv between two postures (writes ``motion``);
* ``dynamics.motion_commands`` -- a MOTION.csv of reach / set / hold commands by inverse
  kinematics (reads ``topological_model``, writes ``motion``; the parameters are the body of a
  COMMANDS.toml, :mod:`workbench_dynamics.commands`);
* ``dynamics.moment_arms`` -- A.csv at a pose (reads ``topological_model``, writes ``moment_arms``);
* ``dynamics.inverse`` -- TAU.csv of the motion (reads ``topological_model`` and ``motion``,
  writes ``generalised_forces``);
* ``dynamics.simulate`` -- a simulation run folder tracking the motion (reads
  ``topological_model`` and ``motion``, writes ``simulation``).

Kinds (entry point ``workbench.artefacts``): ``motion`` (file, MOTION.csv: time s, coordinates
deg / mm), ``moment_arms`` (file, A.csv, mm), ``generalised_forces`` (file, TAU.csv, N mm / N),
``simulation`` (folder: trajectory/reference/torques/state CSVs, report.json, tracking.png).
This module imports only pydantic and the workbench's plugin API; the work is imported when a
step runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from pydantic import BaseModel, ConfigDict, Field, field_validator

from workbench.model.editing import MODEL_ARTEFACT
from workbench.pipeline.artefacts import ArtefactKind
from workbench.plugins import FunctionStep, RunContext

from workbench_dynamics.commands import CommandList


class _Parameters(BaseModel):
    model_config = ConfigDict(extra="forbid")


class BodyParameters(_Parameters):
    """How the model becomes a multibody system."""

    density_kg_m3: Optional[float] = Field(None, gt=0, lt=1e5, description="fills the mesh of a moving bone without a rigid body")
    loads: list[str] = Field(default_factory=list, description="point masses KG@BONE:x,y,z (kg; mm of O0 at rest)")


class MotionParameters(_Parameters):
    """A minimum-jerk motion from ``start`` to ``end`` (``{"JOINT.parameter": deg or mm}``;
    unnamed coordinates at rest) in ``duration_s``, sampled at ``rate_hz``."""

    start: dict[str, float] = Field(default_factory=dict)
    end: dict[str, float]
    duration_s: float = Field(1.0, gt=0, le=600)
    rate_hz: float = Field(100.0, gt=0, le=10000)
    hold_s: float = Field(0.0, ge=0, le=600)

    @field_validator("end")
    @classmethod
    def _moves(cls, value):
        if not value:
            raise ValueError("name at least one coordinate to move")
        return value


class MomentArmParameters(_Parameters):
    pose: dict[str, dict[str, float]] = Field(default_factory=dict, description="{joint: {parameter: value}} (deg / mm)")


class InverseParameters(BodyParameters):
    st: str = Field("least-squares", pattern="^(least-squares|none)$")
    smoothing: float = Field(0.0, ge=0)


class SimulateParameters(BodyParameters):
    controller: str = Field("pd", pattern="^(pd|pid|computed-torque|none)$")
    st: str = Field("penalty", pattern="^(penalty|constraint|none)$")
    dt_s: float = Field(1e-3, gt=0, le=0.05)
    frequency_hz: float = Field(10.0, gt=0)
    damping_ratio: float = Field(1.0, ge=0)


def body_for_step(context: RunContext, parameters: BaseModel, *, kinematic_only: bool = False):
    from workbench.model.entities import load_model
    from workbench.surfaces.mesh import read_mesh

    from workbench_dynamics.multibody import build_multibody, parse_load

    path = context.input(MODEL_ARTEFACT)
    model = load_model(path)
    density = getattr(parameters, "density_kg_m3", None)
    meshes = {}
    if density is not None:
        meshes = {b.name: read_mesh(path.parent / b.mesh) for b in model.bones if b.rigid_body is None and b.mesh is not None}
    loads = [parse_load(text) for text in getattr(parameters, "loads", [])]
    return build_multibody(model, density_kg_m3=density, loads=loads, meshes=meshes, kinematic_only=kinematic_only)


def _motion_step(context: RunContext, parameters: MotionParameters) -> dict[str, Path]:
    import numpy as np

    from workbench.model.entities import load_model

    from workbench_dynamics.motion import minimum_jerk, write_table_csv

    model = load_model(context.input(MODEL_ARTEFACT), check_meshes=False)
    names = sorted(set(parameters.start) | set(parameters.end))
    coordinates = {f"{j.name}.{p.name}": p for j in model.tree_joints() for p in j.parameters() if p.free}
    unknown = [name for name in names if name not in coordinates]
    if unknown:
        from workbench.errors import WorkbenchError

        raise WorkbenchError(f"no coordinate {unknown[0]!r} in the model (has {', '.join(coordinates)})")
    start = [parameters.start.get(n, coordinates[n].rest) for n in names]
    end = [parameters.end.get(n, coordinates[n].rest) for n in names]
    time, values = minimum_jerk(start, end, parameters.duration_s, rate_hz=parameters.rate_hz, hold=parameters.hold_s)
    path = write_table_csv(context.out_dir / "motion.csv", ["time", *names], np.column_stack([time, values]))
    return {"motion": path}


def _commands_step(context: RunContext, parameters) -> dict[str, Path]:
    import warnings

    import numpy as np

    from workbench_dynamics.commands import run_commands
    from workbench_dynamics.motion import write_table_csv

    body = body_for_step(context, parameters, kinematic_only=True)
    motion = run_commands(body, parameters, warn=lambda message: warnings.warn(f"step dynamics.motion_commands: {message}", UserWarning))
    return {"motion": write_table_csv(context.out_dir / "motion.csv", ["time", *motion.names], np.column_stack([motion.time, motion.values]))}


def _moment_arm_step(context: RunContext, parameters: MomentArmParameters) -> dict[str, Path]:
    from workbench_dynamics.moment_arms import moment_arms
    from workbench_dynamics.motion import write_rows_csv

    body = body_for_step(context, parameters, kinematic_only=True)
    values = {f"{joint}.{name}": value for joint, entries in parameters.pose.items() for name, value in entries.items()}
    arms = moment_arms(body, body.q_from_values(values))
    path = write_rows_csv(context.out_dir / "moment_arms.csv", ["action_line", *body.names], [l.name for l in body.source.action_lines], arms)
    return {"moment_arms": path}


def _inverse_step(context: RunContext, parameters: InverseParameters) -> dict[str, Path]:
    from workbench_dynamics.inverse import inverse_dynamics
    from workbench_dynamics.motion import read_motion, write_table_csv

    body = body_for_step(context, parameters)
    motion = read_motion(context.input("motion"), body)
    header, rows = inverse_dynamics(body, motion, smoothing=parameters.smoothing, contact=parameters.st).columns()
    return {"generalised_forces": write_table_csv(context.out_dir / "tau.csv", header, rows)}


def _simulate_step(context: RunContext, parameters: SimulateParameters) -> dict[str, Path]:
    from workbench_dynamics.motion import read_motion, read_table_csv
    from workbench_dynamics.report import write_simulation
    from workbench_dynamics.simulate import SimulationOptions, simulate

    body = body_for_step(context, parameters)
    motion_file = context.input("motion")
    options = SimulationOptions(controller=parameters.controller, contact=parameters.st, dt_s=parameters.dt_s,
                                frequency_hz=parameters.frequency_hz, damping_ratio=parameters.damping_ratio)
    result = simulate(body, read_motion(motion_file, body), options)
    folder = context.out_dir / "simulation"
    folder.mkdir(parents=True, exist_ok=True)
    write_simulation(result, folder, options=options, shown=read_table_csv(motion_file)[0][1:])
    return {"simulation": folder}


def _csv(path):
    from workbench_dynamics.motion import read_table_csv

    return read_table_csv(path)


def _simulation(path):
    from workbench.io import read_json

    return read_json(Path(path) / "report.json")


KINDS = [
    ArtefactKind("motion", "file", "MOTION.csv: time (s), then JOINT.parameter columns (deg / mm)", _csv),
    ArtefactKind("moment_arms", "file", "A.csv: one row per action line, one column per coordinate, moment arms -dl/dq (mm)", _csv),
    ArtefactKind("generalised_forces", "file", "TAU.csv: time (s), generalised forces per coordinate (N mm / N), ST force (N) and gap (mm)", _csv),
    ArtefactKind("simulation", "folder", "a simulation run: trajectory/reference/torques/state CSVs, report.json, tracking.png", _simulation),
]

STEPS = [
    FunctionStep("dynamics.motion", _motion_step, MotionParameters, reads=(MODEL_ARTEFACT,), writes=("motion",), version="1",
                 summary="minimum-jerk MOTION.csv between two postures of the model"),
    FunctionStep("dynamics.motion_commands", _commands_step, CommandList, reads=(MODEL_ARTEFACT,), writes=("motion",), version="1",
                 summary="MOTION.csv of reach / set / hold commands on minimum-jerk profiles, by inverse kinematics (limits, cones, ST contact)"),
    FunctionStep("dynamics.moment_arms", _moment_arm_step, MomentArmParameters, reads=(MODEL_ARTEFACT,), writes=("moment_arms",), version="1",
                 summary="moment arms -dl/dq of every action line about every coordinate (mm) at a pose"),
    FunctionStep("dynamics.inverse", _inverse_step, InverseParameters, reads=(MODEL_ARTEFACT, "motion"), writes=("generalised_forces",),
                 version="1", summary="inverse dynamics (Pinocchio RNEA) of a motion, with the scapulo-thoracic contact force"),
    FunctionStep("dynamics.simulate", _simulate_step, SimulateParameters, reads=(MODEL_ARTEFACT, "motion"), writes=("simulation",),
                 version="1", summary="forward dynamics (RK4) tracking a motion under a PD/PID/computed-torque controller"),
]
