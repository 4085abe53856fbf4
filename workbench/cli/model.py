"""``workbench model ...``: the topological model on the command line (headless).

Added to the main app with ``app.add_typer(model.cli.app, name="model")``.  Errors are
:class:`~workbench.errors.WorkbenchError` one-liners (printed by ``workbench.cli.main``); every
output is written to a temporary file or folder and renamed, after all validation.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from workbench import ranges
from workbench.cli.common import FORCE_OPTION, number_option, output_file_option
from workbench.cli.extensions import plugin_command_group
from workbench.errors import WorkbenchError, naming

app = typer.Typer(cls=plugin_command_group("model"), no_args_is_help=True, help="Topological model: template, check, pose, export.")

TEMPLATES = ("upper-limb",)


@app.command()
def template(
    name: str = typer.Argument(..., help="Template name: upper-limb."),
    out: Path = typer.Option(..., "--out", help="Folder for model.json and meshes/ (created; replaced only if the workbench wrote it)."),
    meshes: Optional[Path] = typer.Option(None, "--meshes", help="Folder of reconstructed <bone>.ply surfaces (mm, O0) to bind."),
    patch_radius: float = number_option(2.0, "--patch-radius", allowed=ranges.DISTANCE_MM, help="Attachment patch radius on bound meshes"),
    max_snap: float = number_option(
        5.0, "--max-snap-mm", allowed=ranges.DISTANCE_MM,
        help="Refuse (exit 2, nothing written) when an attachment lands farther than this from its bound surface after registration"),
    register: bool = typer.Option(True, "--register/--no-register",
                                  help="Register each template bone to its surface (ICP similarity) and re-fit GH, UH, UR; "
                                       "--no-register takes the surfaces as already in the template's place."),
    density: Optional[float] = number_option(
        None, "--density", allowed=ranges.DENSITY_KG_M3,
        help="Give every moving bone without a rigid body (clavicle, scapula) its mesh's mass and inertia at this density"),
    force: bool = FORCE_OPTION,
):
    """Write a template model (placeholder bone geometry unless --meshes binds reconstructions)."""
    from workbench.io import check_replaceable
    from workbench.model import template as templates

    if name not in TEMPLATES:
        raise WorkbenchError(f"unknown template {name!r}; known: {', '.join(TEMPLATES)}")
    check_replaceable(out, force=force)
    model, files = templates.upper_limb()
    report = None
    if meshes is not None:
        surfaces = templates.read_bone_meshes(meshes)
        placeholders = {bone.name: files[bone.mesh] for bone in model.bones if bone.mesh in files}
        model, bound, report = templates.bind_meshes(model, surfaces, patch_radius_mm=patch_radius, register=register,
                                                     refit=register, template_meshes=placeholders)
        files |= bound
        ignored = sorted(set(surfaces) - {b.name for b in model.bones})
        if ignored:
            typer.echo(f"not bones, left out: {', '.join(ignored)}", err=True)
        for bone, entry in report["bones"].items():
            typer.echo(templates.bone_summary(bone, entry, report))
        report["max_snap_mm"] = max_snap
        templates.check_snaps(report, max_snap, option="--max-snap-mm")
        snapped = {name: entry["snap_mm"] for name, entry in report["attachments"].items()}
        if snapped:
            far = max(snapped, key=snapped.get)
            typer.echo(f"bound {len(bound)} bone surface(s); {len(snapped)} attachments snapped, farthest {far} by {snapped[far]:.2f} mm")
    if density is not None:
        model = _fill_rigid_bodies(model, files, density)
    _write_model_folder(model, files, out, force=force, report=report)
    typer.echo(f"{name}: {len(model.bones)} bones, {len(model.joints)} joints, {len(model.muscles)} muscles, "
               f"{len(model.action_lines)} action lines, {len(model.attachments)} attachments -> {out / 'model.json'}")


def _fill_rigid_bodies(model, files: dict, density: float):
    from workbench.model.editing import fill_rigid_bodies

    meshes = {bone.name: files[bone.mesh] for bone in model.bones if bone.mesh in files}
    model, masses = fill_rigid_bodies(model, meshes, density)
    if masses:
        typer.echo("rigid bodies from the meshes at {:g} kg/m^3: {}".format(density, ", ".join(f"{b} {m:.3g} kg" for b, m in masses.items())))
    return model


def _check_export_target(out: Path, *, folder: bool, force: bool) -> None:
    """Refuse, before any work, to replace a folder with a file, or a folder the workbench did not write."""
    from workbench.io import check_replaceable

    if not folder and out.is_dir():
        raise WorkbenchError("is a folder; give a file name", source=out)
    if folder:
        check_replaceable(out, force=force)


def _write_model_folder(model, files: dict, out: Path, *, force: bool, report: dict | None = None) -> None:
    from workbench.io import atomic_folder, write_json
    from workbench.model.entities import save_model

    with atomic_folder(out, force=force) as folder:
        save_model(model, folder / "model.json", meshes=files)
        if report is not None:
            write_json(folder / "registration.json", report)


@app.command()
def check(model_file: Path = typer.Argument(..., metavar="MODEL.json", help="Model document.")):
    """Validate a model (entities, references, joint tree, mesh files) and summarise it."""
    from workbench.model.entities import load_model

    model = load_model(model_file)
    typer.echo(f"{model_file}: valid {model.format}: {len(model.bones)} bones, {len(model.joints)} joints, "
               f"{len(model.attachments)} attachments, {len(model.action_lines)} action lines, {len(model.muscles)} muscles, "
               f"{len(model.skins)} skins")


@app.command()
def pose(
    model_file: Path = typer.Argument(..., metavar="MODEL.json", help="Model document."),
    pose_file: Optional[Path] = typer.Option(None, "--pose", help='JSON {"joints": {"GH": {"theta_h": 30}}} (deg / mm; default rest).'),
    out: Path = output_file_option(..., "--out", help="Where to write the frames (JSON)."),
):
    """Forward kinematics: every joint's reference and relative frame in O0 (4x4, mm, row-major)
    and the scapulo-thoracic contact point."""
    from workbench.io import read_json, write_json
    from workbench.model.entities import load_model
    from workbench.model.kinematics import posture_document

    model = load_model(model_file, check_meshes=False)
    values = None
    if pose_file is not None:
        document = read_json(pose_file)
        values = document.get("joints", document)
    with naming(pose_file or model_file):
        result = posture_document(model, values)
    write_json(out, result)
    typer.echo(f"{len(result['joints'])} joints posed -> {out}")


@app.command()
def export(
    model_file: Path = typer.Argument(..., metavar="MODEL.json", help="Model document."),
    format: str = typer.Option("osim", "--format", help="osim | json | csv."),
    out: Path = typer.Option(..., "--out", help="Output .osim / .json file, or folder for csv."),
    force: bool = FORCE_OPTION,
):
    """Export to OpenSim (.osim + STL geometry) or plain tables (JSON file / CSV folder)."""
    from workbench.model import export as exports
    from workbench.model.entities import load_model

    if format not in ("osim", "json", "csv"):
        raise WorkbenchError(f"unknown export format {format!r}; use osim, json or csv")
    _check_export_target(out, folder=format == "csv", force=force)
    model = load_model(model_file)
    with naming(model_file):
        if format == "osim":
            exports.export_osim(model, out, model_dir=model_file.parent, force=force)
        else:
            exports.export_tables(model, out, format=format, force=force)
    typer.echo(f"{format}: {len(model.bones)} bodies, {len(model.tree_joints())} joints, {len(model.action_lines)} muscle paths -> {out}")
