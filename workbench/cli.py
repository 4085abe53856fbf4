"""The ``workbench`` command line (headless: never imports Qt or napari).

Errors a user can cause print one line (``workbench: error: <file>: <problem>``) and exit with
status 2; ``--debug`` (anywhere on the line) shows the traceback instead.  Heavy libraries are
imported inside the commands so that ``workbench --help`` and ``workbench presets`` start fast.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional, Tuple

import typer

from workbench.errors import WorkbenchError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Anatomy workbench: segment image slices into contours, reconstruct, assemble models.",
)


def _spacing_option(values):
    if values is None:
        return None
    if len(values) != 3 or min(values) <= 0:
        raise WorkbenchError(f"--spacing needs three positive numbers DZ DY DX, got {values}")
    return tuple(values)


@app.command()
def segment(
    image: Path = typer.Argument(..., help="Volume file (NIfTI, MHA/MHD, NRRD, TIFF), DICOM folder or folder of slices."),
    contours: Path = typer.Option(..., "--contours", help="Rough polygons (workbench.contours/1 JSON)."),
    out: Path = typer.Option(..., "--out", help="Where to write the fitted contour document."),
    preset: Optional[str] = typer.Option(None, "--preset", help="Preset for contours without their own."),
    axis: Optional[str] = typer.Option(None, "--axis", help="axial | coronal | sagittal (default: the document's)."),
    spacing: Optional[Tuple[float, float, float]] = typer.Option(None, "--spacing", help="DZ DY DX in mm, overriding file and document.", show_default=False),
    no_neighbours: bool = typer.Option(False, "--no-neighbours", help="Fit each contour on its own."),
    quiet: bool = typer.Option(False, "--quiet", help="No progress output."),
):
    """Fit every contour of CONTOURS to the boundaries in IMAGE (discrete snakes)."""
    from workbench.contours import load_document, save_document
    from workbench.io import read_volume, volume_has_geometry
    from workbench.segment import orient_for, segment_document

    spacing_override = _spacing_option(spacing)
    document = load_document(contours)
    if axis is not None:
        document = document.model_copy(update={"axis": axis})
    volume = orient_for(read_volume(image), document)
    if spacing_override is not None:
        volume = volume.with_array(volume.array, spacing=spacing_override)
    elif not volume_has_geometry(image) and document.spacing is not None:
        volume = volume.with_array(volume.array, spacing=document.spacing)
    if preset is not None:
        from workbench.snake import resolve_parameters

        resolve_parameters(preset)
    progress = None if quiet or not sys.stderr.isatty() else _progress("fitting")
    try:
        fitted = segment_document(volume, document, preset=preset, neighbours=not no_neighbours, progress=progress)
    except WorkbenchError as exc:
        raise (exc if exc.source else WorkbenchError(str(exc), source=contours)) from None
    fitted = fitted.model_copy(update={"spacing": tuple(volume.spacing)})
    save_document(fitted, out)
    converged = sum(bool(c.model_extra.get("fit", {}).get("converged")) for c in fitted.contours)
    typer.echo(f"fitted {len(fitted.contours)} contours ({converged} converged) -> {out}", err=quiet)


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
    json_out: Optional[Path] = typer.Option(None, "--json", help="Also write the summary as JSON."),
):
    """Boundary distance (px) of fitted contours to ground truth, per label: median and p90."""
    from workbench.contours import load_document
    from workbench.io import write_json
    from workbench.metrics import accuracy_table, match_contours

    summary = accuracy_table(match_contours(load_document(fitted), load_document(truth), source=fitted))
    typer.echo(f"{'label':<12} {'contours':>8} {'median px':>10} {'p90 px':>8} {'max px':>8}")
    for label, row in summary.items():
        typer.echo(f"{label:<12} {row['contours']:>8} {row['median']:>10.3f} {row['p90']:>8.3f} {row['max']:>8.3f}")
    if json_out is not None:
        write_json(json_out, summary)


@app.command()
def presets():
    """List the snake presets and their parameters."""
    from workbench.snake import presets as table

    for name, params in table().items():
        values = {k: v for k, v in params.__dict__.items() if k != "description"}
        typer.echo(f"{name}: {params.description}")
        typer.echo("    " + ", ".join(f"{k}={v}" for k, v in values.items()))


@app.command()
def phantom(
    out_dir: Path = typer.Argument(..., help="Folder to write the phantom into."),
    seed: int = typer.Option(0, "--seed", help="Random seed: the same seed gives byte-identical files."),
):
    """Write the two-modality forearm phantom with its ground truth and rough polygons."""
    from workbench.phantom import make_phantom, write_phantom

    write_phantom(make_phantom(seed), out_dir)
    typer.echo(f"phantom (seed {seed}) -> {out_dir}")


@app.command()
def gui(
    image: Optional[Path] = typer.Argument(None, help="Volume file, DICOM folder or folder of slices to label."),
    sample: Optional[str] = typer.Option(None, "--sample", help="Open sample data instead: forearm (phantom CT) or forearm_cryo."),
    axis: str = typer.Option("axial", "--axis", help="Labelling axis: axial | coronal | sagittal."),
    contours: Optional[Path] = typer.Option(None, "--contours", help="Add the contours of a contour document to the session."),
    screenshot: Optional[Path] = typer.Option(None, "--screenshot", help="Render one frame to this PNG and exit."),
    view: str = typer.Option("slice", "--view", help="With --screenshot: slice | stack (3-D)."),
    slice_index: Optional[int] = typer.Option(None, "--slice", help="Slice to show first."),
):
    """Open the napari labelling application (needs the gui extra: napari, PyQt6)."""
    try:  # napari and Qt are imported only here, so headless commands stay Qt-free and fast
        from workbench.napari.app import run
    except ImportError as exc:
        raise WorkbenchError(f"the GUI needs napari and PyQt6 (pip install -e '.[gui]'): {exc}") from None
    run(image, sample=sample, axis=axis, contours=contours, screenshot_path=screenshot, view=view, slice_index=slice_index)


def main(argv: list[str] | None = None) -> int:
    """Console entry point: one-line errors, ``--debug`` for tracebacks."""
    from typer._click import exceptions as click_errors

    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    argv = [a for a in argv if a != "--debug"]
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
    except click_errors.ClickException as exc:
        exc.show()
        return exc.exit_code
    except typer.Abort:
        sys.stderr.write("workbench: aborted\n")
        return 130
    except MemoryError:
        if debug:
            raise
        sys.stderr.write("workbench: error: out of memory\n")
        return 2


if __name__ == "__main__":
    sys.exit(main())
