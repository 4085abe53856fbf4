"""``workbench fe mesh | solve | export``: finite elements of the soft tissues on the command line.

Registered through the ``workbench.commands`` entry point (``COMMANDS``), so this module imports
only typer at start-up; the commands import their libraries when they run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from workbench.cli.common import number_option
from workbench.ranges import Range

EDGE_LENGTH_MM = Range("an edge length in mm", 0, 1000, low_open=True)
PATCH_RADIUS_MM = Range("a radius in mm", 0, 1000, low_open=True)

fe_app = typer.Typer(help="Finite elements of the soft tissues: tetrahedral meshes, hyperelastic solves, exports.",
                     no_args_is_help=True)
app = typer.Typer()
app.add_typer(fe_app, name="fe")


def _point(text: str, option: str):
    from workbench.errors import WorkbenchError

    name, _, coordinates = text.partition("=")
    try:
        values = [float(v) for v in coordinates.split(",")]
    except ValueError:
        values = []
    if not name or len(values) != 3:
        raise WorkbenchError(f"{option} {text!r} must be NAME=x,y,z (mm)")
    return name.strip(), values


@fe_app.command("mesh")
def mesh_command(
    surface: Path = typer.Argument(..., metavar="SURFACE.ply", help="Closed surface (from workbench reconstruct), (x, y, z) mm."),
    out: Path = typer.Option(..., "--out", help="MESH.vtu (a quality report MESH.json beside it)."),
    edge_length: float = number_option(None, "--edge-length", allowed=EDGE_LENGTH_MM,
                                       help="Target edge length in mm (default: 1/20 of the bounding-box diagonal)"),
    patches: Optional[list[str]] = typer.Option(
        None, "--patch", help="Node set NAME=x,y,z: boundary nodes within --patch-radius of the point (mm). Repeatable."),
    patch_radius: float = number_option(5.0, "--patch-radius", allowed=PATCH_RADIUS_MM, help="Radius of every --patch, mm"),
    model_file: Optional[Path] = typer.Option(None, "--model", help="MODEL.json whose action line --line gives the 'origin' and 'insertion' patches at rest."),
    line: Optional[str] = typer.Option(None, "--line", help="Action line of --model."),
    fibres: str = typer.Option(
        "auto", "--fibres",
        help="auto (Laplace between 'origin' and 'insertion' if both exist, else the principal axis) | laplace | axis | none."),
):
    """Tetrahedral mesh of a closed surface (fTetWild), with node sets and fibre directions."""
    import numpy as np

    from workbench.errors import WorkbenchError
    from workbench.io import write_json
    from workbench.surfaces.mesh import read_mesh

    from workbench_fe.meshing import (attachment_patch, axis_fibres, check_surface, laplace_fibres, mesh_quality,
                                      tetrahedralize)
    from workbench_fe.volume_mesh import write_tet_mesh

    if fibres not in ("auto", "laplace", "axis", "none"):
        raise WorkbenchError(f"--fibres must be auto, laplace, axis or none, got {fibres!r}")
    if (model_file is None) != (line is None):
        raise WorkbenchError("--model and --line go together")
    if out.is_dir():
        raise WorkbenchError("is a folder; give a file name", source=out)
    named = [_point(text, "--patch") for text in patches or []]
    if model_file is not None:
        named += _line_patches(model_file, line)
    triangles = read_mesh(surface)
    check_surface(triangles, source=surface)
    size = edge_length or float(np.linalg.norm(triangles.extents)) / 20.0
    mesh = tetrahedralize(triangles.vertices, triangles.faces, edge_length_mm=size)
    for name, point in named:
        mesh.node_sets[name] = attachment_patch(mesh, point, patch_radius)
    have_ends = {"origin", "insertion"} <= set(mesh.node_sets)
    if fibres == "laplace" and not have_ends:
        raise WorkbenchError("--fibres laplace needs node sets 'origin' and 'insertion' (--patch or --model/--line)")
    if fibres == "laplace" or (fibres == "auto" and have_ends):
        mesh.fibres = laplace_fibres(mesh, mesh.node_sets["origin"], mesh.node_sets["insertion"])
    elif fibres in ("axis", "auto"):
        mesh.fibres = axis_fibres(mesh)
    report = mesh_quality(mesh, float(triangles.volume))
    report["edge_length_mm"] = size
    report["node_sets"] = {name: int(len(nodes)) for name, nodes in mesh.node_sets.items()}
    write_tet_mesh(mesh, out)
    write_json(out.with_suffix(".json"), report)
    typer.echo(f"{report['tetrahedra']} tetrahedra, {report['nodes']} nodes; min dihedral "
               f"{report['min_dihedral_deg']:.1f} deg, radius ratio p1 {report['radius_ratio']['p1']:.2f}; "
               f"volume {report['volume_error_percent']:+.2f} % of the surface's -> {out}")


def _line_patches(model_file: Path, line: str):
    from workbench.errors import naming
    from workbench.model.entities import load_model
    from workbench.model.kinematics import forward_kinematics
    from workbench.model.paths import line_path

    model = load_model(model_file, check_meshes=False)
    with naming(model_file):
        path = line_path(model, forward_kinematics(model), line)
    return [("origin", path.points[0].position.tolist()), ("insertion", path.points[-1].position.tolist())]


@fe_app.command("solve")
def solve_command(
    case: Path = typer.Argument(..., metavar="CASE.toml", help="Case (workbench.fe-case/1); paths relative to it."),
    out: Path = typer.Option(..., "--out", help="Run folder: step_NNN.vtu, report.json, force_elongation.png."),
    force: bool = typer.Option(False, "--force", help="Replace an output folder that holds files the workbench did not write."),
):
    """Solve a case: total-Lagrangian Newton with load steps."""
    from workbench_fe.run import solve_case

    report = solve_case(case, out, force=force)
    last = report["steps"][-1]
    typer.echo(f"{len(report['steps'])} steps, {report['newton_iterations']} Newton iterations in "
               f"{report['solve_seconds']:.2f} s; last step: load {last['load_N']:.4g} N, elongation "
               f"{last['elongation_mm']:.4g} mm -> {out}")


@fe_app.command("export")
def export_command(
    case: Path = typer.Argument(..., metavar="CASE.toml", help="Case (workbench.fe-case/1)."),
    out: Path = typer.Option(..., "--out", help="CASE.feb (FEBio) or CASE.inp (Abaqus), by suffix."),
):
    """Write the case for FEBio (.feb) or Abaqus (.inp): mesh, node sets, materials, loads."""
    from workbench.errors import WorkbenchError

    from workbench_fe.export import export_case

    if out.suffix.lower() not in (".feb", ".inp"):
        raise WorkbenchError("give a .feb (FEBio) or .inp (Abaqus) file name", source=out)
    notes = export_case(case, out)
    for note in notes:
        typer.echo(f"workbench: note: {note}", err=True)
    typer.echo(f"-> {out}")


#: the entry point's value: ``workbench fe …``
COMMANDS = {"": app}
