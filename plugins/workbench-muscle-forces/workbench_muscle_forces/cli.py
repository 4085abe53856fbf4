"""``workbench model static-optimization``: muscle forces on the command line.

Registered through the ``workbench.commands`` entry point (``COMMANDS``); imports only typer at
start-up.  FORCES.csv: ``time`` (s), one column per action line (N), one ``residual.JOINT.param``
column per coordinate (N mm: what the muscles could not balance), ``criterion`` (the objective
``sum (F / PCSA)^p``, MPa^p); ``FORCES_normalised.csv`` beside it: ``F / F_max`` per line; ``FORCES.png``: ``F / F_max`` of
the six leading lines over time.
Residuals above 1 N mm are warned about, naming the coordinate and the time.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from workbench.cli.common import number_option
from workbench.ranges import Range
from workbench_dynamics.cli import CLAMP_OPTION, DENSITY_OPTION, LOAD_OPTION, LOCK_OPTION, SMOOTHING_OPTION

STRENGTH_MPA = Range("a strength in MPa", 0, 100, low_open=True)

app = typer.Typer()
#: residuals above this are warned about (N mm)
RESIDUAL_WARNING_N_MM = 1.0


def _names(text: str | None) -> list[str] | None:
    return None if text is None else [name.strip() for name in text.split(",") if name.strip()]


@app.command("static-optimization")
def static_optimization_command(
    model_file: Path = typer.Argument(..., metavar="MODEL.json", help="Model document."),
    motion_file: Path = typer.Option(..., "--motion", help="MOTION.csv: time (s), then JOINT.parameter columns (deg / mm)."),
    out: Path = typer.Option(..., "--out", help="FORCES.csv (FORCES_normalised.csv and FORCES.png beside it)."),
    criterion: str = typer.Option("stress2", "--criterion", help="stress2 (sum (F/PCSA)^2, Karlsson) | stress3 (Crowninshield-Brand)."),
    strength: Optional[float] = number_option(None, "--strength", allowed=STRENGTH_MPA, help="Material strength k of every line (default: each muscle's, 0.7)"),
    coordinates: Optional[str] = typer.Option(None, "--coordinates", help="Balance only these coordinates (comma-separated); the rest go to residuals."),
    lines: Optional[str] = typer.Option(None, "--lines", help="Use only these action lines (comma-separated)."),
    solver: str = typer.Option("clarabel", "--solver", help="QP solver: clarabel | osqp."),
    loads: Optional[list[str]] = LOAD_OPTION,
    density: Optional[float] = DENSITY_OPTION,
    lock: Optional[list[str]] = LOCK_OPTION,
    smoothing: float = SMOOTHING_OPTION,
    clamp: bool = CLAMP_OPTION,
):
    """Static optimisation: action-line forces that balance the inverse-dynamics torques."""
    import numpy as np

    from workbench.errors import WorkbenchError

    from workbench_dynamics.cli import load_body
    from workbench_dynamics.motion import read_motion, write_table_csv
    from workbench_muscle_forces.static import static_optimization

    if out.is_dir():
        raise WorkbenchError("is a folder; give a file name", source=out)
    body = load_body(model_file, density, loads, locked=lock)
    motion = read_motion(motion_file, body, clamp=clamp, warn=_warn)
    result = static_optimization(body, motion, criterion=criterion, strength_mpa=strength, lines=_names(lines),
                                 coordinates=_names(coordinates), solver=solver, smoothing=smoothing)
    stress = result.forces / (np.array([body.source.action_line(n).pcsa_cm2 for n in result.lines]) * 100.0)
    objective = np.sum(stress ** {"stress2": 2, "stress3": 3}[criterion], axis=1)
    header = ["time", *result.lines, *(f"residual.{n}" for n in result.coordinates), "criterion"]
    normalised = out.with_name(f"{out.stem}_normalised{out.suffix or '.csv'}")
    write_table_csv(normalised, ["time", *result.lines], np.column_stack([result.time, result.normalised]))
    write_table_csv(out, header, np.column_stack([result.time, result.forces, result.residuals, objective]))
    plot_forces(result, out.with_suffix(".png"))
    _warn_residuals(result, motion)
    mean = result.forces.mean(axis=0)
    leading = ", ".join(f"{result.lines[i]} {mean[i]:.0f} N" for i in np.argsort(-mean)[:3])
    typer.echo(f"{len(result.time)} frames, {len(result.lines)} lines; largest mean forces: {leading}; KKT <= {result.kkt.max():.1e} -> {out}")


def plot_forces(result, path: Path, *, leading: int = 6) -> Path:
    """``F / F_max`` over time of the ``leading`` lines with the largest mean force (as the
    seed's Fig. 5.17-5.19), written atomically as PNG (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from workbench.io import atomic_path

    order = np.argsort(-result.forces.mean(axis=0))[:leading]
    figure, axis = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for index in order:
        axis.plot(result.time, result.normalised[:, index], label=result.lines[index])
    axis.set_xlabel("time (s)")
    axis.set_ylabel("F / F_max")
    axis.set_title(f"static optimisation ({result.criterion}): the {len(order)} leading action lines")
    axis.grid(alpha=0.3)
    axis.legend(fontsize="small")
    with atomic_path(path) as tmp:
        figure.savefig(tmp, format="png", dpi=100)
    plt.close(figure)
    return path


def _warn_residuals(result, motion) -> None:
    name, largest, when = result.largest_residual()
    if largest > RESIDUAL_WARNING_N_MM:
        _warn(f"residual actuators carry up to {largest:.4g} N mm on {name} (t = {when:g} s): "
              "the lines cannot balance that torque; see the residual.* columns")


def _warn(message: str) -> None:
    typer.echo(f"workbench: warning: {message}", err=True)


#: the entry point's value: these commands join ``workbench model``
COMMANDS = {"model": app}
