"""``workbench model moment-arms | inverse-dynamics | simulate``: the dynamics on the command line.

Registered through the ``workbench.commands`` entry point (``COMMANDS``), so this module imports
only typer; the commands import Pinocchio and numpy when they run.  Errors are one-line
:class:`~workbench.errors.WorkbenchError` messages naming the file or entity (exit 2); every
output is written to a temporary file or folder and renamed once complete, after all input has
been validated.

Units: coordinates ``JOINT.parameter`` in degrees (rotations) or mm (translations); moment arms
mm; generalised forces N mm (rotations) or N (translations); time s; loads kg at (x, y, z) mm of
``O0`` at the rest posture; density kg/m^3.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from workbench import ranges
from workbench.cli.common import number_option
from workbench.ranges import Range

app = typer.Typer()

#: the dynamics' own numbers (the workbench's ranges take every option through one check)
TIME_STEP_S = Range("a time step in s", 0, 0.05, low_open=True)
DURATION_S = Range("a duration in s", 0, 3600, low_open=True)
FREQUENCY_HZ = Range("a frequency in Hz", 0, 1000, low_open=True)
DAMPING_RATIO = Range("a damping ratio", 0, 100)
STIFFNESS_N_PER_MM = Range("a stiffness in N/mm", 0, 1e6)
DAMPING_N_S_PER_MM = Range("a damping in N s/mm", 0, 1e4)
SMOOTHING = Range("a smoothing penalty", 0, 1e12)

DENSITY_OPTION = number_option(None, "--density", allowed=ranges.DENSITY_KG_M3,
                               help="Fill the mesh of a moving bone without a rigid body at this density (e.g. 1100)")
LOAD_OPTION = typer.Option(None, "--load", help="Point mass KG@BONE:x,y,z (kg; mm of O0 at rest), repeatable.", show_default=False)
CLAMP_OPTION = typer.Option(False, "--clamp", help="Clamp motion values outside the joint limits (with a warning) instead of refusing.")
LOCK_OPTION = typer.Option(None, "--lock", help="Hold a coordinate (JOINT.parameter) or a whole joint at rest, repeatable.", show_default=False)
SMOOTHING_OPTION = number_option(0.0, "--smoothing", allowed=SMOOTHING, help="0: interpolating quintic spline; > 0: smoothing-spline penalty (noisy data)")
FORCE_OPTION = typer.Option(False, "--force", help="Replace an existing RUN_DIR the workbench did not write.")


def load_body(model_file: Path, density: float | None, loads: list[str] | None, *, kinematic_only: bool = False, locked=None):
    """The validated model and its multibody system; errors name the model file."""
    from workbench.errors import WorkbenchError
    from workbench.model.entities import load_model
    from workbench.surfaces.mesh import read_mesh

    from workbench_dynamics.multibody import build_multibody, parse_load

    parsed = [parse_load(text) for text in loads or []]
    model = load_model(model_file, check_meshes=density is not None)
    meshes = {}
    if density is not None:
        meshes = {b.name: read_mesh(model_file.parent / b.mesh) for b in model.bones if b.rigid_body is None and b.mesh is not None}
    try:
        return build_multibody(model, density_kg_m3=density, loads=parsed, meshes=meshes, kinematic_only=kinematic_only,
                               locked=locked or ())
    except WorkbenchError as exc:
        raise (exc if exc.source else WorkbenchError(str(exc), source=model_file)) from None


def load_body_and_motion(model_file: Path, motion_file: Path, density: float | None, loads: list[str] | None, *, locked=None,
                         clamp: bool = False):
    """:func:`load_body` and the MOTION.csv read against it (limits checked; ``clamp`` clamps with a warning)."""
    from workbench_dynamics.motion import read_motion

    body = load_body(model_file, density, loads, locked=locked)
    return body, read_motion(motion_file, body, clamp=clamp, warn=_warn)


def _warn(message: str) -> None:
    typer.echo(f"workbench: warning: {message}", err=True)


def _refuse_folder(out: Path) -> None:
    from workbench.errors import WorkbenchError

    if out.is_dir():
        raise WorkbenchError("is a folder; give a file name", source=out)


@app.command("moment-arms")
def moment_arms_command(
    model_file: Path = typer.Argument(..., metavar="MODEL.json", help="Model document."),
    pose_file: Optional[Path] = typer.Option(None, "--pose", help='POSE.json {"joints": {"UH": {"theta_u": -90}}} (deg / mm; default rest).'),
    out: Path = typer.Option(..., "--out", help="A.csv: one row per action line, one column per coordinate (mm)."),
):
    """Moment arms -dl/dq of every action line about every coordinate (mm), at a pose."""
    import numpy as np

    from workbench.errors import WorkbenchError
    from workbench.model.kinematics import load_pose, resolve_pose

    from workbench_dynamics.moment_arms import moment_arms
    from workbench_dynamics.motion import write_rows_csv

    _refuse_folder(out)
    body = load_body(model_file, None, None, kinematic_only=True)
    pose = load_pose(pose_file) if pose_file is not None else {}
    try:
        resolve_pose(body.source, pose)
    except WorkbenchError as exc:
        raise WorkbenchError(str(exc), source=pose_file) from None
    values = {f"{joint}.{name}": value for joint, entries in pose.items() for name, value in entries.items() if f"{joint}.{name}" in body.names}
    arms = moment_arms(body, body.q_from_values(values))
    lines = [line.name for line in body.source.action_lines]
    write_rows_csv(out, ["action_line", *body.names], lines, arms)
    crossing = int((np.abs(arms) > 1e-9).any(axis=1).sum())
    typer.echo(f"{len(lines)} action lines x {len(body.names)} coordinates ({crossing} lines cross a free joint) -> {out}")


@app.command("inverse-dynamics")
def inverse_dynamics_command(
    model_file: Path = typer.Argument(..., metavar="MODEL.json", help="Model document."),
    motion_file: Path = typer.Option(..., "--motion", help="MOTION.csv: time (s), then JOINT.parameter columns (deg / mm)."),
    out: Path = typer.Option(..., "--out", help="TAU.csv: time, generalised forces per coordinate (N mm), ST contact force (N) and gap (mm)."),
    loads: Optional[list[str]] = LOAD_OPTION,
    density: Optional[float] = DENSITY_OPTION,
    lock: Optional[list[str]] = LOCK_OPTION,
    st: str = typer.Option("least-squares", "--st", help="ST contact force: least-squares (compressive, smallest torques) | none."),
    smoothing: float = SMOOTHING_OPTION,
    clamp: bool = CLAMP_OPTION,
):
    """Inverse dynamics (Pinocchio RNEA): the generalised forces that produce a motion."""
    from workbench_dynamics.inverse import inverse_dynamics
    from workbench_dynamics.motion import write_table_csv

    _refuse_folder(out)
    body, motion = load_body_and_motion(model_file, motion_file, density, loads, locked=lock, clamp=clamp)
    result = inverse_dynamics(body, motion, smoothing=smoothing, contact=st)
    header, rows = result.columns()
    write_table_csv(out, header, rows)
    peak = max(range(len(body.names)), key=lambda i: abs(result.tau[:, i]).max())
    typer.echo(f"{len(motion.time)} frames; largest |tau| {abs(result.tau[:, peak]).max():.4g} {body.coordinates[peak].force_unit} "
               f"on {body.names[peak]} -> {out}")


@app.command("simulate")
def simulate_command(
    model_file: Path = typer.Argument(..., metavar="MODEL.json", help="Model document."),
    motion_file: Path = typer.Option(..., "--motion", help="Target MOTION.csv (its first frame is the initial state)."),
    out: Path = typer.Option(..., "--out", help="RUN_DIR: trajectory.csv, torques.csv, state.csv, report.json, tracking.png."),
    controller: str = typer.Option("pd", "--controller", help="pd | pid | computed-torque | muscles | open-loop | none."),
    st: str = typer.Option("penalty", "--st", help="Scapulo-thoracic contact: penalty | constraint | none."),
    torques: Optional[Path] = typer.Option(None, "--torques", help="TAU.csv to replay (controller open-loop)."),
    dt: float = number_option(1e-3, "--dt", allowed=TIME_STEP_S, help="Integration step (RK4)"),
    duration: Optional[float] = number_option(None, "--duration", allowed=DURATION_S, help="Simulated time (default: the motion's)"),
    frequency: float = number_option(10.0, "--frequency", allowed=FREQUENCY_HZ, help="Controller natural frequency"),
    damping_ratio: float = number_option(1.0, "--damping-ratio", allowed=DAMPING_RATIO, help="Controller damping ratio"),
    stiffness: float = number_option(100.0, "--st-stiffness", allowed=STIFFNESS_N_PER_MM, help="Penalty stiffness"),
    contact_damping: float = number_option(0.3, "--st-damping", allowed=DAMPING_N_S_PER_MM, help="Penalty damping"),
    loads: Optional[list[str]] = LOAD_OPTION,
    density: Optional[float] = DENSITY_OPTION,
    lock: Optional[list[str]] = LOCK_OPTION,
    smoothing: float = SMOOTHING_OPTION,
    clamp: bool = CLAMP_OPTION,
    force: bool = FORCE_OPTION,
):
    """Forward dynamics under a controller (RK4), with the scapulo-thoracic loop closed."""
    from workbench.errors import WorkbenchError
    from workbench.io import atomic_folder, check_replaceable

    from workbench_dynamics.report import write_simulation
    from workbench_dynamics.simulate import SimulationOptions, simulate

    check_replaceable(out, force=force)
    options = SimulationOptions(controller=controller, contact=st, dt_s=dt, frequency_hz=frequency, damping_ratio=damping_ratio,
                                stiffness_n_per_mm=stiffness, contact_damping_n_s_per_mm=contact_damping, smoothing=smoothing,
                                duration_s=duration)
    if (torques is None) == (controller == "open-loop"):
        raise WorkbenchError("--torques TAU.csv goes with --controller open-loop, and only with it")
    body, target = load_body_and_motion(model_file, motion_file, density, loads, locked=lock, clamp=clamp)
    table = _read_torques(torques, body) if torques is not None else None
    result = simulate(body, target, options, torques=table, muscles=_force_sharing(body) if controller == "muscles" else None)
    with atomic_folder(out, force=force) as folder:
        write_simulation(result, folder, options=options, shown=_target_columns(motion_file))
    summary = result.summary
    worst = max(summary["tracking_rms"], key=summary["tracking_rms"].get)
    gaps = ", ".join(f"{name} gap <= {gap:.3g} mm" for name, gap in summary["contact_gap_max_mm"].items()) or "no contact"
    typer.echo(f"{summary['steps']} steps in {result.wall_s:.2f} s; worst RMS tracking {summary['tracking_rms'][worst]:.3g} on {worst}; "
               f"{gaps} -> {out}")


def _target_columns(path: Path) -> list[str]:
    from workbench_dynamics.motion import read_table_csv

    return read_table_csv(path)[0][1:]


@app.command("ik")
def ik_command(
    model_file: Path = typer.Argument(..., metavar="MODEL.json", help="Model document."),
    targets_file: Path = typer.Option(..., "--targets",
                                      help="TARGETS.csv: time (s), x, y, z (mm, O0) [, rx, ry, rz: the effector bone's rotation vector from rest, deg]."),
    effector: str = typer.Option(..., "--effector", help="BONE:x,y,z -- the point (mm of O0 at rest) to bring to the targets."),
    secondary: str = typer.Option("rest", "--secondary", help="Null-space task: rest | comfort (mid-range) | none."),
    out: Path = typer.Option(..., "--out", help="MOTION.csv: time, every coordinate (deg / mm)."),
    lock: Optional[list[str]] = LOCK_OPTION,
):
    """Inverse kinematics: postures bringing a point of a bone to the targets (limits and the ST contact kept)."""
    import numpy as np

    from workbench.errors import WorkbenchError

    from workbench_dynamics.ik import inverse_kinematics, parse_effector
    from workbench_dynamics.motion import read_table_csv, write_table_csv

    _refuse_folder(out)
    point = parse_effector(effector)
    header, table = read_table_csv(targets_file)
    if header not in (["time", "x", "y", "z"], ["time", "x", "y", "z", "rx", "ry", "rz"]):
        raise WorkbenchError(f"needs the columns time, x, y, z (mm, O0) and optionally rx, ry, rz (deg), got {', '.join(header)}",
                             source=targets_file)
    if len(table) == 0 or (np.diff(table[:, 0]) <= 0).any():
        raise WorkbenchError("needs at least one row and strictly increasing time", source=targets_file)
    body = load_body(model_file, None, None, kinematic_only=True, locked=lock)
    orientations = table[:, 4:7] if len(header) == 7 else None
    result = inverse_kinematics(body, point, table[:, 0], table[:, 1:4], secondary=secondary, warn=_warn, orientations=orientations)
    write_table_csv(out, ["time", *body.names], np.column_stack([result.time, result.values]))
    turned = "" if orientations is None else f", largest remaining angle {np.nanmax(result.angle_error_deg):.3g} deg"
    typer.echo(f"{len(result.time)} targets; largest remaining distance {result.distance_mm.max():.3g} mm{turned}, "
               f"largest ST gap {result.contact_gap_mm.max():.3g} mm -> {out}")


@app.command("motion")
def motion_command(
    commands_file: Path = typer.Argument(..., metavar="COMMANDS.toml", help="Motion commands: reach / set / hold with durations."),
    model_file: Path = typer.Option(..., "--model", help="Model document (model.json)."),
    out: Path = typer.Option(..., "--out", help="MOTION.csv: time, every coordinate (deg / mm)."),
    mot: Optional[Path] = typer.Option(None, "--mot", help="Also write the frames as an OpenSim .mot (coordinates named as in the .osim export).",
                                       show_default=False),
    lock: Optional[list[str]] = LOCK_OPTION,
):
    """Motion commands (reach here, set a coordinate, hold) -> a minimum-jerk motion, by inverse kinematics."""
    from workbench_dynamics.commands import load_commands, run_commands, write_mot
    from workbench_dynamics.motion import write_table_csv

    import numpy as np

    _refuse_folder(out)
    if mot is not None:
        _refuse_folder(mot)
    commands = load_commands(commands_file)
    body = load_body(model_file, None, None, kinematic_only=True, locked=lock)
    motion = run_commands(body, commands, warn=_warn)
    write_table_csv(out, ["time", *motion.names], np.column_stack([motion.time, motion.values]))
    if mot is not None:
        write_mot(mot, body, motion.time, motion.values, name=commands_file.stem)
    jump = float(np.abs(np.diff(motion.values, axis=0)).max()) if len(motion.time) > 1 else 0.0
    typer.echo(f"{len(commands.command)} commands, {len(motion.time)} frames at {commands.rate_hz:g} Hz; "
               f"largest change between frames {jump:.3g} deg/mm -> {out}" + (f" and {mot}" if mot else ""))


def _force_sharing(body):
    """The muscle-forces plugin's static optimisation as the muscles controller's force sharing."""
    from workbench.errors import WorkbenchError

    try:
        from workbench_muscle_forces.static import ForceSharing
    except ImportError:
        raise WorkbenchError("--controller muscles needs the workbench-muscle-forces plugin (pip install -e plugins/workbench-muscle-forces)") from None
    return ForceSharing(body)


def _read_torques(path: Path, body):
    """``(time, tau)`` from a TAU.csv (N mm / N per coordinate; other columns ignored)."""
    import numpy as np

    from workbench.errors import WorkbenchError

    from workbench_dynamics.motion import read_table_csv

    header, table = read_table_csv(path)
    missing = [name for name in body.names if name not in header]
    if not header or header[0] != "time" or missing:
        raise WorkbenchError(f"needs columns time and every coordinate (missing {', '.join(missing[:3]) or 'time'})", source=path)
    return table[:, 0], np.column_stack([table[:, header.index(name)] for name in body.names])


#: the entry point's value: these commands join ``workbench model``
COMMANDS = {"model": app}
