"""Fitting every contour of a document on a volume: the engine behind ``workbench segment``.

Each preset's grey conversion, smoothing and 3-D Sobel gradient is computed once for the slab
of slices the contours need; for presets with a ``septum_gain`` (muscle) the thin septa between
their structures are first found and drawn in (:mod:`workbench.segmentation.septum`), once per slab too.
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
from workbench.volume import Volume, axis_index, check_not_constant


def edge_volume(volume: Volume, params, slab, *, polygons=None, projection=None):
    """What the snake of preset ``params`` fits on, for the slices ``slab`` = ``(first, stop)``
    of ``volume`` (indices along axis 0): their grey level ``(S, Y, X)`` and the 3-D Sobel
    gradient ``(3, S, Y, X)`` of the smoothed grey slab (:func:`workbench.segmentation.gradient.sobel3d`).
    Only these slices are read from a lazy volume (they are checked for non-finite values).

    With the preset's ``septum_gain`` > 0 and its structures' rough ``polygons`` ({slice:
    [(N, 2) ``(row, col)`` arrays]}), the thin septa between structures of that tissue are
    drawn into the grey slices (:func:`workbench.segmentation.septum.slab_septa`, which learns the tissue
    over the polygons of the slab), after the smoothing: they are already denoised along
    their length.

    A colour volume becomes grey by the preset's ``channel``, or for ``channel = auto`` by
    ``projection`` (:class:`workbench.segmentation.snake.ColourProjection`, learnt from the structure's
    rough polygons)."""
    from workbench.segmentation.gradient import sobel3d
    from workbench.segmentation.preprocess import smooth_slices, to_grey

    first, stop = slab
    params = params.in_pixels(float(max(volume.spacing[1:])))  # lengths in mm -> px (no-op if already px)
    array = np.asarray(volume.array[first:stop])
    if volume.is_lazy and not np.isfinite(array).all():
        raise WorkbenchError(f"slices {first}-{stop - 1} contain NaN or infinite values")
    part = volume.with_array(array)
    if projection is not None and part.is_colour:
        grey = part.with_array(projection.apply(array))
    else:
        grey = to_grey(part, channel="luminance" if params.channel == "auto" else params.channel, colour=params.colour)
    smoothed = smooth_slices(grey, sigma_px=params.smoothing)
    if params.septum_gain > 0 and polygons:
        from workbench.segmentation.septum import slab_septa

        septa = slab_septa(volume, params, slab, polygons)
        grey = grey.with_array(grey.array + septa)
        smoothed = smoothed.with_array(smoothed.array + septa)
    return grey.array, sobel3d(smoothed)


#: why a constant image is refused for fitting
FITTING_NEEDS = "a snake needs edges to fit to"


def segment_document(
    volume: Volume,
    document: ContourDocument,
    *,
    preset: str | None = None,
    neighbours: bool = True,
    overrides: dict | None = None,
    progress=None,
    memory_budget: float = 2e9,
) -> ContourDocument:
    """Fit every contour of ``document`` on ``volume`` (already oriented along the document's
    axis, i.e. slice ``k`` is ``volume.array[k]``; a lazy volume is read slab by slab).

    A contour's own ``preset`` wins over ``preset`` (default ``"bone"``); its variant for the
    volume's modality is used (colour volumes are cryosections).  The grey level and 3-D
    gradient of the slices the contours need are computed in blocks of at most
    ``memory_budget`` bytes (one block, computed once, unless the volume is large); with
    ``channel = auto`` on a colour volume, per structure (label), from the projection of its
    colours learnt over all its rough polygons.  Bounds in mm are converted with the volume's
    in-plane spacing, and so are the preset's lengths (mm,
    :meth:`workbench.segmentation.snake.SnakeParameters.in_pixels`).  Returns a new document
    with fitted ``points``, per contour a ``fit``
    record (iterations, converged, energy, weak fraction, ``verdict``: ``fitted`` / ``partly
    weak`` / ``failed: kept the rough polygon``, ...) and ``confidence``, one value in [0, 1]
    per point (low along weak stretches).
    """
    from workbench.segmentation.snake import VERDICTS, colour_discriminant, fit, resolve_parameters, validate_polygon

    overrides = overrides or {}
    depth = volume.shape[0]
    contours = document.contours
    for index, contour in enumerate(contours):
        if contour.slice >= depth:
            raise WorkbenchError(f"contours[{index}] ({contour.label}): slice {contour.slice} is outside the volume's {depth} slices")
        validate_polygon(contour.points, volume.shape[1:], name=f"contours[{index}] ({contour.label}, slice {contour.slice})")
    check_not_constant(volume, purpose=FITTING_NEEDS, slices=[c.slice for c in contours])
    colour = bool(volume.is_colour)
    modality = "cryosection" if colour else "ct"
    by_preset = defaultdict(list)
    for index, contour in enumerate(contours):
        name = contour.preset or preset or "bone"
        params = resolve_parameters(name, modality, **overrides)
        # a learnt colour projection belongs to one structure
        by_preset[name, contour.label if colour and params.channel == "auto" else None].append(index)
    fitted: dict[int, np.ndarray] = {}
    records: dict[int, dict] = {}
    confidences: dict[int, np.ndarray] = {}
    total = len(contours) * (2 if neighbours else 1)
    done = 0
    spacing = tuple(volume.spacing[1:])
    pixel_mm = float(max(spacing))
    for (name, label), indices in by_preset.items():
        # lengths in mm -> pixels of these slices (the grey slab, septa and fits all use them)
        params = resolve_parameters(name, modality, **overrides).in_pixels(pixel_mm)
        polygons = defaultdict(list)
        for i in indices:
            polygons[contours[i].slice].append(contours[i].array())
        projection = None
        if label is not None:
            projection = colour_discriminant(volume.array, [contours[i].array() for i in indices], params, slices=[contours[i].slice for i in indices])
        edges = _EdgeBlocks(volume, params, polygons, memory_budget, projection)
        indices = sorted(indices, key=lambda i: contours[i].slice)  # block by block (same fits)
        passes = [False, True] if neighbours else [False]
        for use_neighbours in passes:
            first_pass = dict(fitted)
            failed = {i for i, record in records.items() if record["verdict"] == VERDICTS[2]}
            for i in indices:
                contour = contours[i]
                grey, gradient = edges.slice(contour.slice)
                nearby = _neighbours(contours, first_pass, i, failed) if use_neighbours else ()
                result = fit(grey, contour.points, preset=params, gradient=gradient, neighbours=nearby, spacing=spacing)
                fitted[i] = result.points
                confidences[i] = result.confidence
                records[i] = result.info() | {"neighbours": len(nearby), "preset": name, "modality": modality}
                if projection is not None:
                    records[i]["colour_weights_lab"] = [round(w, 6) for w in projection.weights]
                done += 1
                if progress is not None:
                    progress(done, total)
    new_contours = []
    for i, contour in enumerate(contours):
        data = contour.model_dump(mode="json", exclude_none=True)
        data["points"] = np.round(fitted[i], 4).tolist()
        data["fit"] = records[i]
        data["confidence"] = np.round(confidences[i], 3).tolist()
        new_contours.append(Contour.model_validate(data))
    return document.model_copy(update={"contours": new_contours})


class _EdgeBlocks:
    """The :func:`edge_volume` of the slices a preset's contours lie on (``polygons``: slice ->
    its rough polygons), computed in blocks of consecutive slices that fit ``memory_budget``
    bytes (with the one-slice margin the 3-D gradient needs, so every slice's gradient is the
    one of the whole volume; a septum preset learns its tissue per block).  The last two blocks
    are kept: the fits run block by block, twice with neighbour reinforcement."""

    _BYTES_PER_VOXEL = 24  # grey + smoothed + 3 gradient components (float32) + temporaries

    def __init__(self, volume: Volume, params, polygons: dict, memory_budget: float, projection=None):
        self.volume, self.params, self.polygons, self.projection = volume, params, polygons, projection
        slices = list(polygons)
        per_slice = self._BYTES_PER_VOXEL * volume.shape[1] * volume.shape[2]
        self.size = max(1, int(memory_budget // per_slice) - 2)
        wanted = sorted(set(slices))
        self.first = wanted[0]
        self.span = (wanted[-1] - wanted[0]) + 1
        self._cache: dict[int, tuple] = {}

    def slice(self, k: int):
        """``(grey (Y, X), gradient (3, Y, X))`` of slice ``k``."""
        block = (k - self.first) // self.size
        if block not in self._cache:
            start = self.first + block * self.size
            stop = min(start + self.size, self.first + self.span)
            slab = (max(start - 1, 0), min(stop + 1, self.volume.shape[0]))
            if len(self._cache) >= 2:
                self._cache.pop(next(iter(self._cache)))
            self._cache[block] = (slab[0], *edge_volume(self.volume, self.params, slab, polygons=self.polygons, projection=self.projection))
        offset, grey, gradient = self._cache[block]
        return grey[k - offset], gradient[:, k - offset]


def _neighbours(contours, fitted, index, failed=()):
    """The first-pass fits of the same label on the adjacent slices, but those that kept their
    rough polygon (``failed`` indices): a rough polygon pulling would undo the fit's evidence."""
    here = contours[index]
    return [
        fitted[j]
        for j, other in enumerate(contours)
        if j != index and j in fitted and j not in failed and other.label == here.label and abs(other.slice - here.slice) == 1
    ]


def orient_for(volume: Volume, document: ContourDocument, axis: str | None = None) -> Volume:
    """Reorient ``volume`` so that its slices are the document's (or ``axis``) slices."""
    from workbench.segmentation.preprocess import reorient

    return reorient(volume, axis_index(axis or document.axis))
