"""Recipe step ``fe.solve``: a finite-element case whose traction is an action line's force from
the muscle-force step (``muscle_forces``), written as a run folder (artefact ``fe_run``).
Imports only pydantic and the plugin API at load time."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from pydantic import BaseModel, ConfigDict, Field

from workbench.errors import WorkbenchError
from workbench.pipeline.artefacts import ArtefactKind
from workbench.plugins import FunctionStep, InputFile, RunContext


class SolveParameters(BaseModel):
    model_config = ConfigDict(extra="forbid")

    case: InputFile = Field(description="workbench.fe-case/1 file; its mesh path is relative to it")
    line: Optional[str] = Field(None, description="action line whose force (N) becomes the load; none: the case's own")
    time_s: Optional[float] = Field(None, ge=0, description="frame of the muscle forces (nearest); none: the peak")
    load: str = Field("load1", description="name of the case's force load to rescale")


def line_force(forces_csv: Path, line: str, time_s: float | None) -> float:
    """The force (N) of ``line`` in a FORCES.csv at the frame nearest ``time_s``, or its peak."""
    import numpy as np

    from workbench_dynamics.motion import read_table_csv

    header, values = read_table_csv(forces_csv)
    if line not in header:
        raise WorkbenchError(f"no action line {line!r} in the muscle forces", source=forces_csv)
    column = values[:, header.index(line)]
    if time_s is None:
        return float(column.max())
    return float(column[int(np.argmin(np.abs(values[:, header.index("time")] - time_s)))])


def _solve_step(context: RunContext, parameters: SolveParameters) -> dict[str, Path]:
    from workbench_fe.run import solve_case

    magnitudes = {}
    if parameters.line is not None:
        magnitudes[parameters.load] = line_force(context.input("muscle_forces"), parameters.line, parameters.time_s)
    out = context.out_dir / "fe_run"
    solve_case(context.path(parameters.case), out, load_magnitudes=magnitudes)
    return {"fe_run": out}


def _report(path):
    from workbench.io import read_json

    return read_json(Path(path) / "report.json")


KINDS = [ArtefactKind("fe_run", "folder", "finite-element run: step_NNN.vtu, report.json (workbench.fe-run/1)", _report)]

STEPS = [
    FunctionStep("fe.solve", _solve_step, SolveParameters, reads=("muscle_forces",), writes=("fe_run",), version="1",
                 summary="finite-element solve of a case, loaded by an action line's force"),
]
