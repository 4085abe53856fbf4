"""The ``workbench`` command line (headless: never imports Qt or napari).

Errors a user can cause print one line (``workbench: error: <file>: <problem>``) and exit with
status 2; ``--debug`` (anywhere on the line) shows the traceback instead.  Heavy libraries are
imported inside the commands so that ``workbench --help`` and ``workbench presets`` start fast.
"""

from __future__ import annotations

import errno
import sys
from pathlib import Path
from typing import Optional, Tuple

import typer
import typer.main

from workbench import ranges
from workbench.cli.common import FORCE_OPTION, number_option, output_file_option
from workbench.cli.extensions import COMMAND_ERRORS, plugin_command_group, plugin_commands, register_command_groups
from workbench.errors import WorkbenchError, naming

app = typer.Typer(
    cls=plugin_command_group(""),
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Anatomy workbench: segment image slices into contours, reconstruct surfaces, match modalities, assemble and annotate models, run pipelines.",
)


@app.command()
def segment(
    image: Path = typer.Argument(..., help="Volume file (NIfTI, MHA/MHD, NRRD, TIFF), DICOM folder or folder of slices."),
    contours: Path = typer.Option(..., "--contours", help="Rough polygons (workbench.contours/1 JSON)."),
    out: Path = output_file_option(..., "--out", help="Where to write the fitted contour document."),
    preset: Optional[str] = typer.Option(None, "--preset", help="Preset for contours without their own."),
    axis: Optional[str] = typer.Option(None, "--axis", help="axial | coronal | sagittal (default: the document's)."),
    spacing: Optional[Tuple[float, float, float]] = number_option(
        None, "--spacing", allowed=ranges.VOXEL_MM, help="DZ DY DX in mm, overriding file and document", show_default=False
    ),
    no_neighbours: bool = typer.Option(False, "--no-neighbours", help="Fit each contour on its own."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress output."),
):
    """Fit every contour of CONTOURS to the boundaries in IMAGE (discrete snakes)."""
    from workbench.contours import load_document, save_document
    from workbench.io import read_volume, volume_has_geometry
    from workbench.segmentation.segment import FITTING_NEEDS, orient_for, segment_document
    from workbench.volume import check_not_constant

    document = load_document(contours)
    if axis is not None:
        document = document.model_copy(update={"axis": axis})
    source = read_volume(image)
    volume = orient_for(source, document)
    check_not_constant(volume, purpose=FITTING_NEEDS, slices=[c.slice for c in document.contours if c.slice < volume.shape[0]], source=image)
    has_geometry = volume_has_geometry(image)
    geometry = {"origin": tuple(source.origin), "direction": tuple(map(tuple, source.direction))} if has_geometry else {}
    if spacing is not None:
        volume = volume.with_array(volume.array, spacing=spacing)
    elif not has_geometry and document.spacing is not None:
        volume = volume.with_array(volume.array, spacing=document.spacing)
    if preset is not None:
        from workbench.segmentation.snake import resolve_parameters

        resolve_parameters(preset)
    progress = None if quiet or not sys.stderr.isatty() else _progress("fitting")
    with naming(contours):
        fitted = segment_document(volume, document, preset=preset, neighbours=not no_neighbours, progress=progress)
    fitted = fitted.model_copy(update=geometry | {"spacing": tuple(volume.spacing)})
    save_document(fitted, out)
    converged = sum(bool(c.model_extra.get("fit", {}).get("converged")) for c in fitted.contours)
    from workbench.segmentation.snake import VERDICTS

    verdicts = [c.model_extra.get("fit", {}).get("verdict", VERDICTS[0]) for c in fitted.contours]
    counts = ", ".join(f"{verdicts.count(v)} {v}" for v in VERDICTS)
    typer.echo(f"fitted {len(fitted.contours)} contours ({converged} converged; {counts}) -> {out}", err=quiet)


def _progress(what: str):
    def report(done: int, total: int) -> None:
        end = "\n" if done == total else ""
        sys.stderr.write(f"\r{what}: {done}/{total}{end}")
        sys.stderr.flush()

    return report


@app.command()
def evaluate(
    fitted: Path = typer.Argument(..., help="Fitted contour document."),
    truth: Path = typer.Option(..., "--truth", help="Ground-truth contour document (e.g. a phantom's truth_ct.json)."),
    json_out: Optional[Path] = output_file_option(None, "--json", help="Also write the summary as JSON."),
):
    """Boundary distance (px) of fitted contours to ground truth, per label: median and p90."""
    from workbench.contours import load_document
    from workbench.io import write_json
    from workbench.segmentation.metrics import accuracy_table, match_contours

    summary = accuracy_table(match_contours(load_document(fitted), load_document(truth), source=fitted))
    typer.echo(f"{'label':<12} {'contours':>8} {'median px':>10} {'p90 px':>8} {'max px':>8}")
    for label, row in summary.items():
        typer.echo(f"{label:<12} {row['contours']:>8} {row['median']:>10.3f} {row['p90']:>8.3f} {row['max']:>8.3f}")
    if json_out is not None:
        write_json(json_out, summary)


@app.command()
def presets():
    """List the snake presets and their parameters per modality (CT; cryosection: colour volumes)."""
    from workbench.segmentation.snake import LENGTH_KEYS, MODALITIES, modality_presets, presets as table

    variants = modality_presets()
    typer.echo(f"lengths in mm ({', '.join(LENGTH_KEYS)}), converted with each slice's pixel size")
    for name in table():
        base = variants[name, MODALITIES[0]]
        typer.echo(f"{name}: {base.description}")
        values = {k: v for k, v in base.__dict__.items() if k != "description"} | {"edge_rule": base.edge_rule_name}
        typer.echo(f"    {MODALITIES[0]}: " + ", ".join(f"{k}={v}" for k, v in values.items()))
        for modality in MODALITIES[1:]:
            params = variants[name, modality]
            changed = {k: v for k, v in params.__dict__.items() if k != "description" and v != getattr(base, k)}
            if "edge_rule" in changed:
                changed["edge_rule"] = params.edge_rule_name
            note = ", ".join(f"{k}={v}" for k, v in changed.items()) or "as on CT"
            typer.echo(f"    {modality}: {note}" + (f"  ({params.description})" if params.description != base.description else ""))


@app.command()
def phantom(
    out_dir: Path = typer.Argument(..., help="Folder to write the phantom into (replaced only if the workbench wrote it)."),
    seed: int = number_option(0, "--seed", allowed=ranges.SEED, help="Random seed: the same seed gives byte-identical files"),
    force: bool = FORCE_OPTION,
):
    """Write the two-modality forearm phantom with its ground truth and rough polygons."""
    from workbench.io import check_replaceable
    from workbench.synthetic.phantom import make_phantom, write_phantom

    check_replaceable(out_dir, force=force)
    write_phantom(make_phantom(seed), out_dir, force=force)
    typer.echo(f"phantom (seed {seed}) -> {out_dir}")


@app.command()
def reconstruct(
    contours: Path = typer.Argument(..., help="Contour document (workbench.contours/1 JSON), e.g. from `workbench segment`."),
    out: Path = typer.Option(..., "--out", help="Mesh file (.ply/.stl/.obj) for one label, else a folder for <label>.ply + report.json."),
    label: Optional[list[str]] = typer.Option(None, "--label", help="Label to reconstruct (repeatable; default: all)."),
    edge_length: Optional[float] = number_option(
        None, "--edge-length", allowed=ranges.EDGE_LENGTH_MM, help="Remesh to this edge length (default: twice the pixel size; 0: raw)"
    ),
    caps: str = typer.Option("rounded", "--caps", help="End caps: flat | half | rounded."),
    smooth: int = number_option(0, "--smooth", allowed=ranges.SMOOTH_ITERATIONS, help="Taubin smoothing iterations before remeshing"),
    resolution: Optional[float] = number_option(
        None, "--resolution", allowed=ranges.VOXEL_MM, help="In-plane grid step (default: the pixel size)"
    ),
    skin: Optional[str] = typer.Option(None, "--skin-thickness", help="OUTER:INNER labels: store the skin thickness on OUTER's vertices."),
    force: bool = FORCE_OPTION,
):
    """Join the contours of every label into a closed, outward-oriented surface in mm."""
    from workbench.contours import load_document
    from workbench.io import check_replaceable
    from workbench.surfaces.reconstruct import export_surfaces, finish
    from workbench.surfaces.reconstruct import reconstruct as build

    from workbench.surfaces.mesh import MESH_SUFFIXES

    document = load_document(contours)
    thickness = _label_pair(skin)
    wanted = list(label) if label else None
    if thickness and wanted:
        wanted += [name for name in thickness if name not in wanted]
    count = len(wanted or document.labels())
    if out.suffix.lower() in MESH_SUFFIXES and count != 1:
        raise WorkbenchError(f"{count} labels to reconstruct; give a folder, or one --label, for a mesh file", source=out)
    if out.suffix.lower() in MESH_SUFFIXES:
        if out.is_dir():
            raise WorkbenchError("is a folder; give a mesh file name", source=out)
    else:
        check_replaceable(out, force=force)  # before the work, not after it
    with naming(contours):
        surfaces = build(document, labels=wanted, caps=caps, resolution=resolution)
        surfaces = {name: finish(s, edge_length=edge_length, smooth_iterations=smooth) for name, s in surfaces.items()}
    for surface in surfaces.values():
        for warning in surface.warnings:
            sys.stderr.write(f"workbench: warning: {contours}: {warning}\n")
    parameters = {"caps": caps, "edge_length_mm": edge_length, "smooth": smooth, "resolution_mm": resolution, "source": str(contours)}
    report = export_surfaces(surfaces, out, thickness=thickness, parameters=parameters, force=force)
    for name, entry in report["labels"].items():
        quality = entry["quality"]
        typer.echo(
            f"{name}: {quality['faces']} triangles, closed={quality['watertight']}, euler={quality['euler_characteristic']}, "
            f"volume={quality['volume_mm3'] or 0:.1f} mm^3, fidelity={quality['contour_fidelity_mm']['mean']:.3f} mm"
        )
    typer.echo(f"-> {out}")


def _label_pair(text: Optional[str]):
    if text is None:
        return None
    parts = text.split(":")
    if len(parts) != 2 or not all(parts):
        raise WorkbenchError(f"--skin-thickness needs OUTER:INNER labels, got {text!r}")
    return tuple(parts)


@app.command()
def plugins():
    """List the registered steps (built-in and third-party plugins) and any that failed to load."""
    from workbench.plugins import discover

    found = discover()
    for step_id, step in sorted(found.steps.items()):
        parameters = ", ".join(step.Parameters.model_fields) or "-"
        typer.echo(f"{step_id} {step.version}: {step.summary}")
        typer.echo(f"    reads {', '.join(step.reads) or '-'}; writes {', '.join(step.writes) or '-'}; parameters {parameters}")
    for name, problem in sorted(found.errors.items()):
        typer.echo(f"{name}: failed to load ({problem})", err=True)
    plugin_commands()
    for name, problem in sorted(COMMAND_ERRORS.items()):
        typer.echo(f"{name}: commands left out ({problem})", err=True)


@app.command()
def run(
    recipe: Path = typer.Argument(..., help="Pipeline recipe (TOML or YAML), e.g. pipeline/phantom_arm.toml."),
    out: Path = typer.Option(..., "--out", help="Run folder: one sub-folder per step, metrics.json, provenance.json."),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="dask.distributed scheduler address (default: local threads)."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress output."),
    allow_outside: Optional[list[Path]] = typer.Option(
        None, "--allow-outside", help="Folder outside the recipe's own from which the recipe may read input files (repeatable).", show_default=False
    ),
    force: bool = typer.Option(False, "--force", help="Write into (and replace step folders of) a folder the workbench did not write."),
):
    """Run a recipe; unchanged steps are skipped by hash and outputs are byte-identical."""
    from workbench.pipeline.run import run_recipe

    progress = None if quiet else _line_progress()
    result = run_recipe(recipe, out, scheduler=scheduler, progress=progress, force=force, allow_outside=allow_outside or ())
    if progress:
        sys.stderr.write("\n")
    ran = sum(not s.skipped for s in result.steps)
    typer.echo(f"{len(result.steps)} steps ({ran} ran, {len(result.steps) - ran} unchanged) -> {out}")
    if result.metrics and not quiet:
        for line in _metrics_lines(result.metrics):
            typer.echo(line)


def _metrics_lines(metrics: dict):
    """A short table of a run's metrics.json."""
    for modality, table in metrics.get("segmentation_px", {}).items():
        cells = ", ".join(f"{label} {row['median']:.2f}/{row['p90']:.2f}" for label, row in table.items())
        yield f"boundary distance {modality} (median/p90 px): {cells}"
    for modality, table in metrics.get("surfaces_mm", {}).items():
        cells = ", ".join(f"{label} {row['median']:.2f}/{row['p95']:.2f}" for label, row in table.items())
        yield f"surface distance {modality} (median/p95 mm): {cells}"
    for pair, row in metrics.get("matching_mm", {}).items():
        tre = row["tre_at_surface_vertices"]
        yield f"{pair} transform ({row.get('model')}): error at surface vertices mean {tre['mean']:.2f} mm, max {tre['max']:.2f} mm"
    for pair, table in metrics.get("assembly_mm", {}).items():
        cells = ", ".join(f"{label} {row['mean']:.2f}/{row['p95']:.2f}" for label, row in table.items())
        yield f"matched {pair} components vs reference (mean/p95 mm): {cells}"
    annotation = metrics.get("annotation", {})
    for joint, row in annotation.get("hinge_to_true_axis", {}).items():
        yield f"annotated model: hinge {joint} axis {row['angle_deg']:.2f} deg, {row['midpoint_offset_mm']:.2f} mm off the true bone axis"
    if "attachment_to_true_surface_abs_mm" in annotation:
        row = annotation["attachment_to_true_surface_abs_mm"]
        yield f"annotated model: attachment centroids {row['mean']:.2f} mm (max {row['max']:.2f}) from the true bone surfaces"


def _line_progress():
    interactive = sys.stderr.isatty()

    def report(text: str) -> None:
        sys.stderr.write(("\r\033[K" if interactive else "") + text + ("" if interactive else "\n"))
        sys.stderr.flush()

    return report


from workbench.cli.matching import apply, assemble, match  # noqa: E402  (matching and assembly, issue 5)

app.command()(match)
app.command()(apply)
app.command()(assemble)

from workbench.cli.model import app as _model_app  # noqa: E402  (the `workbench model ...` commands)

app.add_typer(_model_app, name="model")

register_command_groups({"": app, "model": _model_app})


@app.command()
def gui(
    image: Optional[Path] = typer.Argument(None, help="Volume file, DICOM folder or folder of slices to label."),
    sample: Optional[str] = typer.Option(None, "--sample", help="Open sample data instead: forearm (phantom CT) or forearm_cryo."),
    axis: str = typer.Option("axial", "--axis", help="Labelling axis: axial | coronal | sagittal."),
    contours: Optional[Path] = typer.Option(None, "--contours", help="Add the contours of a contour document to the session."),
    screenshot: Optional[Path] = typer.Option(None, "--screenshot", help="Render one frame to this PNG and exit."),
    view: str = typer.Option("slice", "--view", help="With --screenshot: slice | stack (3-D)."),
    slice_index: Optional[int] = number_option(None, "--slice", allowed=ranges.SLICE_INDEX, help="Slice to show first"),
    surfaces: bool = typer.Option(False, "--surfaces", help="Rebuild the structures' surfaces before showing (stack view)."),
    model: Optional[Path] = typer.Option(None, "--model", help="Open this model.json in the Joints, Muscles, Rigid bodies and Skin docks (3-D view)."),
):
    """Open the napari labelling application, or with --model the topological modeler (needs
    the gui extra: napari, PyQt6)."""
    try:  # napari and Qt are imported only here, so headless commands stay Qt-free and fast
        from workbench.napari.app import run
    except ImportError as exc:
        raise WorkbenchError(f"the GUI needs napari and PyQt6 (pip install -e '.[gui]'): {exc}") from None
    run(image, sample=sample, axis=axis, contours=contours, screenshot_path=screenshot, view=view, slice_index=slice_index, surfaces=surfaces,
        model=model)


def _out_of_memory(argv: list[str], exc: MemoryError) -> str:
    """The one line for a MemoryError: the command and the files it was given, what could not
    be allocated (numpy says how much) and how much memory was available."""
    from workbench.io import available_memory

    files = [a for a in argv[1:] if not a.startswith("-") and Path(a).exists()]
    what = " ".join([argv[0] if argv else "workbench", *files[:2]])
    detail = " ".join(str(exc).split())
    return f"{what}: out of memory{f' ({detail})' if detail else ''}; {available_memory() / 1e9:.1f} GB available"


def main(argv: list[str] | None = None) -> int:
    """Console entry point: one-line errors, ``--debug`` for tracebacks.

    Called without ``argv`` -- as the ``workbench`` program or ``python -m workbench.cli`` --
    it ends the process itself, through :func:`end_process`; with ``argv`` it returns the exit
    status (tests call it in-process)."""
    status = _run(list(sys.argv[1:] if argv is None else argv))
    if argv is None:
        end_process(status)
    return status


def end_process(status: int) -> None:
    """End the process now with ``status`` if MeshLab was loaded, without the native libraries'
    C++ static destructors (else return, for a normal exit).

    pymeshlab's teardown at exit frees memory twice: after every step of a ``--scheduler`` run
    had finished and been written, glibc aborted in ``pmeshlab``/``libmeshlab-common``'s
    static destructors (``malloc_consolidate(): unaligned fastbin chunk detected``, or with
    ``MALLOC_CHECK_=3`` ``corrupted double-linked list``; exit 134), and whether it does depends
    only on the heap's layout by then.  Python's ``atexit`` handlers still run and the standard
    streams are flushed; only the native teardown, which holds nothing to save, is skipped."""
    if "pymeshlab" not in sys.modules:
        return
    import atexit
    import os

    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        stream.flush()
    os._exit(status)


def _help_page(argv: list[str]) -> str | None:
    """The ``--help`` page of the command ``argv`` names, or None (not a help request, or a
    command name that does not exist: the parser then says so).

    typer 0.29 coerces options through pydantic TypeAdapters while parsing, and its first
    one imports pydantic: 0.17 s of a 0.6 s ``workbench reconstruct --help``.  A help page
    needs no option parsed, so it is formatted from the command tree directly, as click's
    own help option does (``ctx.get_help()``)."""
    if "--help" not in argv:
        return None
    command = typer.main.get_command(app)
    context = command.context_class(command, info_name="workbench")
    for token in argv[: argv.index("--help")]:
        if not hasattr(command, "list_commands"):
            break  # a leaf command's own arguments and options: help is shown whatever they are
        subcommand = command.get_command(context, token)
        if subcommand is None:
            return None
        command, context = subcommand, subcommand.context_class(subcommand, info_name=token, parent=context)
    return context.get_help()


def _run(argv: list[str]) -> int:
    """Run the command line ``argv``; a user's error is one line and status 2."""
    from typer._click import exceptions as click_errors

    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
    page = _help_page(argv)
    if page is not None:
        typer.echo(page)
        return 0
    try:
        result = app(args=argv, prog_name="workbench", standalone_mode=False)
        return int(result or 0) if isinstance(result, int) else 0
    except WorkbenchError as exc:
        if debug:
            raise
        sys.stderr.write(f"workbench: error: {exc}\n")
        return 2
    except typer.Exit as exc:
        return exc.exit_code
    except click_errors.UsageError as exc:  # a bad option value: one line, with where to look
        command = exc.ctx.command_path if exc.ctx is not None else "workbench"
        sys.stderr.write(f"workbench: error: {exc.format_message()} (see {command} --help)\n")
        return exc.exit_code
    except click_errors.ClickException as exc:
        exc.show()
        return exc.exit_code
    except (typer.Abort, KeyboardInterrupt):
        if debug:
            raise
        # every output is renamed into place only once complete, so what finished is whole
        sys.stderr.write("workbench: interrupted; finished steps and files are kept, nothing partial was written\n")
        return 130
    except MemoryError as exc:
        if debug:
            raise
        sys.stderr.write(f"workbench: error: {_out_of_memory(argv, exc)}\n")
        return 2
    except OSError as exc:
        if debug or exc.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        where = f"{exc.filename}: " if exc.filename else ""
        sys.stderr.write(f"workbench: error: {where}no space left on the device\n")
        return 2


if __name__ == "__main__":
    sys.exit(main())
