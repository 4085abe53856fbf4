"""``workbench model static-optimization`` and ``dynamic-optimization``: muscle forces on the
command line.

Registered through the ``workbench.commands`` entry point (``COMMANDS``); imports only typer at
start-up.  FORCES.csv: ``time`` (s), one column per action line (N), one ``residual.JOINT.param``
column per coordinate (N mm: what the muscles could not balance), ``criterion`` (the objective
``sum (F / PCSA)^p``, MPa^p); ``FORCES_normalised.csv`` beside it: ``F / F_max`` per line; ``FORCES.png``: ``F / F_max`` of
the six leading lines over time.
Residuals above 1 N mm are warned about, naming the coordinate and the time.  ``--force-length``
bounds each line by ``F_max f_L cos alpha`` at the frame's path length (seed eq. 5.13).

``dynamic-optimization`` writes RUN_DIR (atomically, as a whole; see :func:`write_dynamic`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from workbench.cli.common import number_option
from workbench.ranges import Range
from workbench_dynamics.cli import CLAMP_OPTION, DENSITY_OPTION, FORCE_OPTION, LOAD_OPTION, LOCK_OPTION, SMOOTHING_OPTION

STRENGTH_MPA = Range("a strength in MPa", 0, 100, low_open=True)

app = typer.Typer()
#: residuals above this are warned about (N mm)
RESIDUAL_WARNING_N_MM = 1.0
#: dynamic optimisation: tracking errors above this are warned about (deg / mm)
TRACKING_WARNING = 1.0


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
    solver: str = typer.Option("daqp", "--solver", help="QP solver: daqp (active set, direct) | clarabel | osqp (the reference, through qpsolvers)."),
    force_length: bool = typer.Option(False, "--force-length", help="Bound each line by F_max f_L(l_M) cos(alpha) at its current length (seed eq. 5.13)."),
    loads: Optional[list[str]] = LOAD_OPTION,
    density: Optional[float] = DENSITY_OPTION,
    lock: Optional[list[str]] = LOCK_OPTION,
    smoothing: float = SMOOTHING_OPTION,
    clamp: bool = CLAMP_OPTION,
):
    """Static optimisation: action-line forces that balance the inverse-dynamics torques."""
    import numpy as np

    from workbench.errors import WorkbenchError

    from workbench_dynamics.cli import load_body_and_motion
    from workbench_dynamics.motion import write_table_csv
    from workbench_muscle_forces.static import static_optimization

    if out.is_dir():
        raise WorkbenchError("is a folder; give a file name", source=out)
    body, motion = load_body_and_motion(model_file, motion_file, density, loads, locked=lock, clamp=clamp)
    result = static_optimization(body, motion, criterion=criterion, strength_mpa=strength, lines=_names(lines),
                                 coordinates=_names(coordinates), solver=solver, smoothing=smoothing, force_length=force_length)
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


def plot_forces(result, path: Path, *, leading: int = 6, title: str | None = None) -> Path:
    """``F / F_max`` over time of the ``leading`` lines with the largest mean force (as the
    seed's Fig. 5.17-5.19), written atomically as PNG (matplotlib, Agg)."""
    import numpy as np

    order = np.argsort(-result.forces.mean(axis=0))[:leading]
    return _plot_series(path, result.time, {result.lines[i]: result.normalised[:, i] for i in order}, "F / F_max",
                        title or f"static optimisation ({result.criterion}): the {len(order)} leading action lines")


@app.command("dynamic-optimization")
def dynamic_optimization_command(
    model_file: Path = typer.Argument(..., metavar="MODEL.json", help="Model document."),
    motion_file: Path = typer.Option(..., "--motion", help="MOTION.csv to track: time (s), then JOINT.parameter columns (deg / mm)."),
    out: Path = typer.Option(..., "--out", help="RUN_DIR: forces/activations/excitations/tracking CSV + PNG, report.json."),
    lines: Optional[str] = typer.Option(None, "--lines", help="Use only these action lines (comma-separated)."),
    coordinates: Optional[str] = typer.Option(None, "--coordinates", help="Optimise these coordinates (default: those the motion moves)."),
    nodes: int = typer.Option(21, "--nodes", help="Collocation nodes, 3 to 500 (the seed used 21)."),
    criterion: str = typer.Option("stress2", "--criterion", help="stress2 | stress3: the exponent of the stress term."),
    tendon: str = typer.Option("rigid", "--tendon", help="rigid | compliant (fibre lengths as states, tendon equilibrium imposed)."),
    strength: Optional[float] = number_option(None, "--strength", allowed=STRENGTH_MPA, help="Material strength k of every line (default: each muscle's, 0.7)"),
    loads: Optional[list[str]] = LOAD_OPTION,
    density: Optional[float] = DENSITY_OPTION,
    lock: Optional[list[str]] = LOCK_OPTION,
    smoothing: float = SMOOTHING_OPTION,
    clamp: bool = CLAMP_OPTION,
    force: bool = FORCE_OPTION,
):
    """Dynamic optimisation (direct collocation, CasADi + IPOPT): excitations, activations and forces tracking the motion."""
    from workbench.io import atomic_folder, check_replaceable

    from workbench_dynamics.cli import load_body_and_motion
    from workbench_muscle_forces.dynamic import dynamic_optimization

    check_replaceable(out, force=force)
    body, motion = load_body_and_motion(model_file, motion_file, density, loads, locked=lock, clamp=clamp)
    result = dynamic_optimization(body, motion, lines=_names(lines), coordinates=_names(coordinates), nodes=nodes,
                                  criterion=criterion, strength_mpa=strength, smoothing=smoothing, tendon=tendon)
    with atomic_folder(out, force=force) as folder:
        write_dynamic(result, folder)
    report = result.report
    worst = max(report["tracking_error_max"], key=report["tracking_error_max"].get)
    reserve = max(report["reserve_max"].values())
    if reserve > RESIDUAL_WARNING_N_MM:
        _warn(f"reserve actuators carry up to {reserve:.4g} N mm: the lines cannot produce the motion alone; see forces.csv")
    if report["tracking_error_max"][worst] > TRACKING_WARNING:
        _warn(f"the solution lags the motion by up to {report['tracking_error_max'][worst]:.3g} deg / mm on {worst}: "
              "the lines cannot produce it; see tracking.csv")
    typer.echo(f"{report['status']} in {report['iterations']} iterations ({report['seconds']:.1f} s); largest tracking error "
               f"{report['tracking_error_max'][worst]:.3g} on {worst} -> {out}")


def write_dynamic(result, folder: Path) -> None:
    """Write a dynamic optimisation's run folder: ``forces.csv`` (``time`` s, one column per line N,
    ``reserve.JOINT.param`` N mm / N), ``forces_normalised.csv`` (``F / F_max``),
    ``activations.csv`` and ``excitations.csv`` (per line, dimensionless), ``fibre_lengths.csv``
    (per line, mm), ``tracking.csv`` (per
    coordinate: ``JOINT.param`` the solution, ``JOINT.param.desired``, ``JOINT.param.error``; deg /
    mm), ``forces.png``, ``activations.png``, ``tracking.png`` and ``report.json``."""
    import numpy as np

    from workbench.io import write_json
    from workbench_dynamics.motion import write_table_csv

    folder = Path(folder)
    time = result.time
    write_table_csv(folder / "forces.csv", ["time", *result.lines, *(f"reserve.{n}" for n in result.coordinates)],
                    np.column_stack([time, result.forces, result.reserves]))
    write_table_csv(folder / "forces_normalised.csv", ["time", *result.lines], np.column_stack([time, result.normalised]))
    write_table_csv(folder / "activations.csv", ["time", *result.lines], np.column_stack([time, result.activations]))
    write_table_csv(folder / "excitations.csv", ["time", *result.lines], np.column_stack([time, result.excitations]))
    write_table_csv(folder / "fibre_lengths.csv", ["time", *result.lines], np.column_stack([time, result.fibre_lengths]))
    header = ["time"] + [f"{n}{suffix}" for n in result.coordinates for suffix in ("", ".desired", ".error")]
    table = [time] + [column for i in range(len(result.coordinates))
                      for column in (result.values[:, i], result.reference[:, i], result.tracking_error[:, i])]
    write_table_csv(folder / "tracking.csv", header, np.column_stack(table))
    write_json(folder / "report.json", {"format": "workbench.dynamic-optimization/1", **result.report,
                                        "lines": result.lines, "coordinates": result.coordinates,
                                        "units": {"time": "s", "angle": "deg", "length": "mm", "force": "N", "reserve": "N mm",
                                                  "tracking_error": "deg", "stress": "MPa"}})
    plot_forces(result, folder / "forces.png", title=f"dynamic optimisation: the {min(6, len(result.lines))} leading action lines")
    _plot_series(folder / "activations.png", time, {f"a {n}": result.activations[:, i] for i, n in enumerate(result.lines)}
                 | {f"u {n}": result.excitations[:, i] for i, n in enumerate(result.lines)}, "activation / excitation")
    _plot_series(folder / "tracking.png", time, {n: result.tracking_error[:, i] for i, n in enumerate(result.coordinates)},
                 "tracking error (deg or mm)")


def _plot_series(path: Path, time, series: dict, label: str, title: str | None = None) -> Path:
    """A PNG of ``series`` (name -> values; names starting ``u `` dashed) over ``time`` (s),
    written atomically (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from workbench.io import atomic_path

    figure, axis = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for name, values in list(series.items())[:12]:
        axis.plot(time, values, "--" if name.startswith("u ") else "-", label=name)
    axis.set_xlabel("time (s)")
    axis.set_ylabel(label)
    if title:
        axis.set_title(title)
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
