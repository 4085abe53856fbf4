"""The ``workbench match``, ``apply`` and ``assemble`` commands (registered in :mod:`workbench.cli.main`).

Heavy libraries are imported inside the commands so that ``workbench --help`` stays fast.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import List, Optional

import typer

from workbench import ranges
from workbench.cli.common import FORCE_OPTION, number_option, output_file_option
from workbench.errors import WorkbenchError


def _warn(lines) -> None:
    for line in lines:
        sys.stderr.write(f"workbench: warning: {line}\n")


def match(
    fixed: Path = typer.Option(..., "--fixed", help="Landmarks in the fixed space (CSV label,x,y,z mm or Slicer .mrk.json)."),
    moving: Path = typer.Option(..., "--moving", help="Landmarks in the moving space, paired with the fixed ones by label."),
    out: Path = output_file_option(..., "--out", help="Transform JSON to write (matrix maps moving -> fixed)."),
    model: str = typer.Option("auto", "--model", help="rigid | similarity | affine | auto (least leave-one-out error)."),
    ransac_threshold: Optional[float] = number_option(
        None, "--ransac-threshold", allowed=ranges.DISTANCE_MM, help="Inlier residual limit (default: estimated from the data)", show_default=False
    ),
    no_ransac: bool = typer.Option(False, "--no-ransac", help="Use every common landmark (no outlier rejection)."),
    targets: Optional[Path] = typer.Option(None, "--targets", help="Target points (moving space) to predict the error at.", show_default=False),
    fixed_image: Optional[Path] = typer.Option(None, "--fixed-image", help="Refine with Mattes mutual information between this volume ...", show_default=False),
    moving_image: Optional[Path] = typer.Option(None, "--moving-image", help="... and this one (both needed).", show_default=False),
    holdout: float = number_option(0.25, "--holdout", allowed=ranges.HOLDOUT, help="With refinement: the inlier landmarks held out to check it"),
    outlier_alpha: float = number_option(
        0.01, "--outlier-alpha", allowed=ranges.OUTLIER_ALPHA,
        help="False-alarm level of the outlier test for the whole landmark set: the chance of flagging a good landmark when there is no outlier",
    ),
    seed: int = number_option(0, "--seed", allowed=ranges.SEED, help="Seed of the outlier search and image sampling"),
):
    """Fit the transform taking MOVING landmarks onto FIXED ones and write it with its error report."""
    from workbench.io import write_json
    from workbench.registration.matching import read_landmarks

    if (fixed_image is None) != (moving_image is None):
        raise WorkbenchError("intensity refinement needs both --fixed-image and --moving-image")
    fixed_landmarks, moving_landmarks = read_landmarks(fixed), read_landmarks(moving)
    target_landmarks = read_landmarks(targets) if targets is not None else None
    options = dict(model=model, ransac=not no_ransac, ransac_threshold=ransac_threshold, targets=target_landmarks, seed=seed, outlier_alpha=outlier_alpha)
    extra = {"fixed": str(fixed), "moving": str(moving)}
    if fixed_image is None:
        from workbench.registration.matching import match_landmarks

        result = match_landmarks(fixed_landmarks, moving_landmarks, **options)
    else:
        from workbench.registration.refine import REFINING_NEEDS, match_and_refine
        from workbench.registration.transforms import read_physical_volume
        from workbench.volume import check_not_constant

        images = read_physical_volume(fixed_image), read_physical_volume(moving_image)
        for path, image in zip((fixed_image, moving_image), images):
            check_not_constant(image, purpose=REFINING_NEEDS, source=path)
        result, refinement = match_and_refine(fixed_landmarks, moving_landmarks, *images, holdout=holdout, **options)
        extra["refinement"] = refinement.to_json() | {"fixed_image": str(fixed_image), "moving_image": str(moving_image)}
    write_json(out, result.to_json(**extra))
    _warn(result.warnings)
    loo = f"{result.loo_rms:.3f}" if result.loo_rms == result.loo_rms else "n/a"
    typer.echo(
        f"{result.model}: {len(result.inliers)} inliers, {len(result.outliers)} outliers, "
        f"FRE {result.fre:.3f} mm, leave-one-out {loo} mm -> {out}"
    )


def apply(
    transform: Path = typer.Argument(..., help="Transform JSON (as written by `workbench match`)."),
    inputs: List[Path] = typer.Argument(..., help="Meshes (.ply/.stl/.obj/.off/.glb), landmark files (.csv/.mrk.json) or volumes."),
    out: Path = typer.Option(..., "--out", help="Output folder, or the output file of a single input (a name with a suffix)."),
    labels: Optional[bool] = typer.Option(
        None, "--labels/--image", help="Resample volumes nearest (labels) or linear (images); default: by dtype and name.", show_default=False
    ),
    reference: Optional[Path] = typer.Option(None, "--reference", help="Resample volumes onto this volume's grid.", show_default=False),
    inverse: bool = typer.Option(False, "--inverse", help="Apply the inverse (fixed -> moving)."),
    allow_reflection: bool = typer.Option(False, "--allow-reflection", help="Apply a transform that mirrors."),
):
    """Map INPUTS from the moving space of TRANSFORM into its fixed space (physical mm)."""
    import numpy as np

    from workbench.registration.matching import read_transform
    from workbench.registration.transforms import apply_to_files, read_physical_volume

    matrix = read_transform(transform)
    if inverse:
        matrix = np.linalg.inv(matrix)
    grid = read_physical_volume(reference) if reference is not None else None
    written = apply_to_files(matrix, inputs, out, labels=labels, reference=grid, allow_reflection=allow_reflection, source=transform)
    typer.echo(f"transformed {len(written)} file(s) -> {out}")


def _pairs(values, separator: str, option: str) -> list[tuple[str, str]]:
    pairs = []
    for value in values or []:
        key, found, rest = value.partition(separator)
        if not found or not key or not rest:
            raise WorkbenchError(f"{option} needs MODALITY{separator}PATH, got {value!r}")
        pairs.append((key, rest))
    return pairs


def assemble(
    out: Path = typer.Option(..., "--out", help="Model folder to write (atomically; replaced only if the workbench wrote it)."),
    mesh: List[str] = typer.Option(..., "--mesh", help="MODALITY:PATH of a mesh or a folder of meshes (repeatable)."),
    transform: Optional[List[str]] = typer.Option(None, "--transform", help="MODALITY=T.json into the model space (repeatable).", show_default=False),
    space: str = typer.Option("ct", "--space", help="The modality whose physical frame is the model space."),
    allow_reflection: bool = typer.Option(False, "--allow-reflection", help="Accept transforms that mirror."),
    force: bool = FORCE_OPTION,
):
    """Gather the surfaces of all modalities into one model folder in one space (mm), with provenance."""
    from workbench.registration.assemble import assemble_model, components_from

    transforms = dict(_pairs(transform, "=", "--transform"))
    components = [
        component
        for modality, path in _pairs(mesh, ":", "--mesh")
        for component in components_from(modality, path, transform=transforms.get(modality))
    ]
    manifest = assemble_model(components, out, space=space, allow_reflection=allow_reflection, force=force)
    typer.echo(f"assembled {len(manifest['components'])} components in the {space} space -> {out}")
