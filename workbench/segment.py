"""Fitting every contour of a document on a volume: the engine behind ``workbench segment``.

Each preset's grey conversion, smoothing and 3-D Sobel gradient is computed once for the slab
of slices the contours need; for presets with a ``septum_gain`` (muscle) the thin septa between
their structures are first found and drawn in (:mod:`workbench.septum`), once per slab too.
With neighbour reinforcement, a first pass fits every polygon on its own; a second pass refits
each from its rough polygon with the first-pass contours of the same label on the adjacent
slices pulling where the image edge is weak -- symmetric in both directions and independent
of the order of the contours in the file.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from workbench.contours import Contour, ContourDocument
from workbench.errors import WorkbenchError
from workbench.volume import Volume, axis_index


def _edge_volume(volume: Volume, params, slab, *, polygons=None):
    """(grey slices, gradient) of ``slab`` = (first, stop) slices, for one preset.

    With the preset's ``septum_gain`` > 0 and its structures' rough ``polygons`` ({slice:
    [(N, 2) arrays]}), the thin septa between structures of that tissue are drawn into the
    grey slices (:func:`workbench.septum.slab_septa`), after the smoothing: they are already
    denoised along their length."""
    from workbench.gradient import sobel3d
    from workbench.preprocess import smooth_slices, to_grey

    first, stop = slab
    part = volume.with_array(volume.array[first:stop])
    grey = to_grey(part, channel=params.channel, colour=params.colour)
    smoothed = smooth_slices(grey, sigma_px=params.smoothing)
    if params.septum_gain > 0 and polygons:
        from workbench.septum import slab_septa

        septa = slab_septa(volume, params, slab, polygons)
        grey = grey.with_array(grey.array + septa)
        smoothed = smoothed.with_array(smoothed.array + septa)
    return grey.array, sobel3d(smoothed)


def segment_document(
    volume: Volume,
    document: ContourDocument,
    *,
    preset: str | None = None,
    neighbours: bool = True,
    overrides: dict | None = None,
    progress=None,
) -> ContourDocument:
    """Fit every contour of ``document`` on ``volume`` (already oriented along the document's
    axis, i.e. slice ``k`` is ``volume.array[k]``).

    A contour's own ``preset`` wins over ``preset`` (default ``"bone"``).  Returns a new document
    with fitted ``points`` and a ``fit`` record per contour (iterations, converged, energy, ...).
    """
    from workbench.snake import fit, resolve_parameters, validate_polygon

    overrides = overrides or {}
    depth = volume.shape[0]
    contours = document.contours
    for index, contour in enumerate(contours):
        if contour.slice >= depth:
            raise WorkbenchError(f"contours[{index}] ({contour.label}): slice {contour.slice} is outside the volume's {depth} slices")
        validate_polygon(contour.points, volume.shape[1:], name=f"contours[{index}] ({contour.label}, slice {contour.slice})")
    by_preset = defaultdict(list)
    for index, contour in enumerate(contours):
        by_preset[contour.preset or preset or "bone"].append(index)
    fitted: dict[int, np.ndarray] = {}
    records: dict[int, dict] = {}
    total = len(contours) * (2 if neighbours else 1)
    done = 0
    for name, indices in by_preset.items():
        params = resolve_parameters(name, **overrides)
        slices = sorted({contours[i].slice for i in indices})
        slab = (max(slices[0] - 1, 0), min(slices[-1] + 2, depth))
        polygons = defaultdict(list)
        for i in indices:
            polygons[contours[i].slice].append(contours[i].array())
        grey, gradient = _edge_volume(volume, params, slab, polygons=polygons)
        passes = [False, True] if neighbours else [False]
        for use_neighbours in passes:
            first_pass = dict(fitted)
            for i in indices:
                contour = contours[i]
                k = contour.slice - slab[0]
                nearby = _neighbours(contours, first_pass, i) if use_neighbours else ()
                result = fit(grey[k], contour.points, preset=params, gradient=gradient[:, k], neighbours=nearby)
                fitted[i] = result.points
                records[i] = result.info() | {"neighbours": len(nearby), "preset": name}
                done += 1
                if progress is not None:
                    progress(done, total)
    new_contours = []
    for i, contour in enumerate(contours):
        data = contour.model_dump(mode="json", exclude_none=True)
        data["points"] = np.round(fitted[i], 4).tolist()
        data["fit"] = records[i]
        new_contours.append(Contour.model_validate(data))
    return document.model_copy(update={"contours": new_contours})


def _neighbours(contours, fitted, index):
    here = contours[index]
    return [
        fitted[j]
        for j, other in enumerate(contours)
        if j != index and j in fitted and other.label == here.label and abs(other.slice - here.slice) == 1
    ]


def orient_for(volume: Volume, document: ContourDocument, axis: str | None = None) -> Volume:
    """Reorient ``volume`` so that its slices are the document's (or ``axis``) slices."""
    from workbench.preprocess import reorient

    return reorient(volume, axis_index(axis or document.axis))
