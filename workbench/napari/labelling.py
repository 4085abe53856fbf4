"""The labelling actions behind the napari widgets: fit, fit a slice, propagate, fit a range --
pure Python (no Qt), so the same code runs in a ``thread_worker`` and in the unit tests.

Conventions: volumes are ``(z, y, x)``; the slices of ``axis`` are those of
:func:`workbench.segmentation.preprocess.reorient` (axial: z, coronal: y, sagittal: x) and contour points are
``(row, col)`` of such a slice.  In napari the volume is shown unreoriented, with
``viewer.dims.order = dims_order(axis)``; :func:`slice_to_data` / :func:`data_to_slice` convert
between ``(slice, row, col)`` and the layer's ``(z, y, x)`` data coordinates.

An action is split in three steps so that only the middle one leaves the Qt main thread:
build :class:`FitJob` s from the session (cheap), :func:`run_job` (the snake, any thread),
:func:`apply_outcomes` (back on the main thread; one undo step).
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from workbench.errors import WorkbenchError
from workbench.napari.session import ContourRecord, Session
from workbench.volume import AXES, Volume, axis_index


# ----------------------------------------------------------------------------------------------
# geometry between slices and napari layers
# ----------------------------------------------------------------------------------------------
def dims_order(axis: str) -> tuple[int, int, int]:
    """``viewer.dims.order`` showing the slices of ``axis``: the slice axis first, then the
    ``(row, col)`` axes in the order :func:`workbench.segmentation.preprocess.reorient` gives them."""
    index = axis_index(axis)
    return (index, *(a for a in range(3) if a != index))


def slice_to_data(axis: str, slice_index: int, points) -> np.ndarray:
    """``(N, 2)`` ``(row, col)`` points of slice ``slice_index`` along ``axis`` -> ``(N, 3)``
    ``(z, y, x)`` data coordinates of the unreoriented volume."""
    points = np.asarray(points, dtype=float)
    order = dims_order(axis)
    data = np.empty((len(points), 3))
    data[:, order[0]] = slice_index
    data[:, order[1]] = points[:, 0]
    data[:, order[2]] = points[:, 1]
    return data


def data_to_slice(axis: str, vertices) -> tuple[int, np.ndarray]:
    """Inverse of :func:`slice_to_data`: ``(N, 3)`` ``(z, y, x)`` vertices drawn on one slice ->
    (slice index, ``(N, 2)`` ``(row, col)`` points)."""
    vertices = np.asarray(vertices, dtype=float)
    order = dims_order(axis)
    slice_index = int(round(float(np.median(vertices[:, order[0]]))))
    return slice_index, vertices[:, list(order[1:])].copy()


def layer_geometry(volume: Volume) -> dict:
    """napari layer keywords placing ``volume``'s ``(z, y, x)`` data in physical mm: ``scale``
    and ``translate`` (world axes ``(z, y, x)``), or a full ``affine`` when the direction matrix
    is not the identity."""
    if np.allclose(volume.direction, np.eye(3)):
        return {"scale": tuple(volume.spacing), "translate": tuple(volume.origin[::-1]), "units": ("mm",) * 3}
    world_zyx = volume.affine[[2, 1, 0, 3]]
    return {"affine": world_zyx, "units": ("mm",) * 3}


# ----------------------------------------------------------------------------------------------
# fitting on one volume
# ----------------------------------------------------------------------------------------------
class Labeller:
    """Fits contours on ``volume`` along any axis, caching each slice's edge field.

    Parameters
    ----------
    volume : Volume
        ``(z, y, x)`` or ``(z, y, x, c)``, as loaded (not reoriented).
    cache_slices : int
        Edge fields kept (most recently used first); one is ``4 Y X`` float32.
    """

    def __init__(self, volume: Volume, *, cache_slices: int = 48):
        self.volume = volume
        self._oriented: dict[str, Volume] = {}
        self._edges: OrderedDict = OrderedDict()
        self._cache_slices = cache_slices
        self._lock = threading.Lock()

    def oriented(self, axis: str) -> Volume:
        """The volume re-sliced along ``axis`` (computed once per axis)."""
        from workbench.segmentation.preprocess import reorient

        axis = AXES[axis_index(axis)]
        with self._lock:
            if axis not in self._oriented:
                self._oriented[axis] = reorient(self.volume, axis)
            return self._oriented[axis]

    def depth(self, axis: str) -> int:
        """Number of slices along ``axis``."""
        return self.volume.shape[axis_index(axis)]

    def check_slice(self, axis: str, slice_index: int) -> int:
        depth = self.depth(axis)
        if not 0 <= slice_index < depth:
            raise WorkbenchError(f"slice {slice_index} is outside the {depth} {axis} slices")
        return int(slice_index)

    def pixel_mm(self, axis: str) -> float:
        """The in-plane pixel size (mm; the larger of the two) of the slices along ``axis``."""
        return float(max(self.oriented(axis).spacing[1:]))

    def in_pixels(self, axis: str, params):
        """``params`` (lengths in mm) for the slices along ``axis``
        (:meth:`workbench.segmentation.snake.SnakeParameters.in_pixels`)."""
        return params.in_pixels(self.pixel_mm(axis))

    def edge_slice(self, axis: str, params, slice_index: int, septum_polygons=None, *, projection=None) -> tuple[np.ndarray, np.ndarray]:
        """(grey ``(Y, X)``, 3-D Sobel gradient ``(3, Y, X)``) of one slice for ``params``' grey
        conversion and smoothing -- what ``workbench segment`` computes for the same slice.

        With ``septum_polygons`` ({slice: [(N, 2) ``(row, col)`` rough polygons of the preset's
        structures]} on this slice and its neighbours) and a preset with ``septum_gain`` > 0,
        the thin septa between those structures are drawn in first, as ``workbench segment``
        does (:func:`workbench.segmentation.septum.slab_septa`; the filter averages through the
        neighbouring slices of the volume).  ``projection`` (a
        :class:`workbench.segmentation.snake.ColourProjection`) turns colour into grey for
        ``channel = auto``."""
        from workbench.segmentation.segment import edge_volume

        slice_index = self.check_slice(axis, slice_index)
        params = self.in_pixels(axis, params)
        septa = septum_polygons if params.septum_gain > 0 and septum_polygons else None
        key = (AXES[axis_index(axis)], params.channel, params.colour, params.smoothing, slice_index, _polygons_key(septa, params),
               None if projection is None else projection.weights)
        with self._lock:
            if key in self._edges:
                self._edges.move_to_end(key)
                return self._edges[key]
        volume = self.oriented(axis)
        first = max(slice_index - 1, 0)
        grey, gradient = edge_volume(volume, params, (first, min(slice_index + 2, volume.shape[0])), polygons=septa, projection=projection)
        entry = (grey[slice_index - first], np.ascontiguousarray(gradient[:, slice_index - first]))
        with self._lock:
            self._edges[key] = entry
            while len(self._edges) > self._cache_slices:
                self._edges.popitem(last=False)
        return entry

    def snake_input(self, axis: str, params, slice_index: int) -> np.ndarray:
        """The smoothed grey slice the snake's gradient is computed from (preprocessing preview)."""
        import cv2

        grey, _ = self.edge_slice(axis, params, slice_index)
        params = self.in_pixels(axis, params)
        if params.smoothing <= 0:
            return grey
        return cv2.GaussianBlur(np.ascontiguousarray(grey, dtype=np.float32), (0, 0), params.smoothing, borderType=cv2.BORDER_REPLICATE)

    def fit(self, axis: str, params, slice_index: int, polygon, *, neighbours=(), septum_polygons=None, colour_polygons=None):
        """:func:`workbench.segmentation.snake.fit` of a ``(row, col)`` polygon on one slice
        (lengths of ``params`` in mm, converted with the slices' pixel size), on
        :meth:`edge_slice` (with the septum filter for ``septum_polygons``).  On a colour volume
        a preset with ``channel = auto`` (the cryosection presets) first learns the structure's
        colour projection (:func:`workbench.segmentation.snake.colour_discriminant`) from
        ``polygon`` and ``colour_polygons`` ({slice: [rough polygons of the structure]}, its
        neighbouring slices'), as ``workbench segment`` learns it from all of them."""
        from workbench.segmentation.snake import colour_discriminant, fit

        pixel_mm = self.pixel_mm(axis)
        params = params.in_pixels(pixel_mm)
        projection = None
        if self.volume.is_colour and params.channel == "auto":
            slice_index = self.check_slice(axis, slice_index)
            pairs = [(slice_index, np.asarray(polygon, dtype=float))]
            pairs += [(k, np.asarray(p, dtype=float)) for k, shapes in sorted((colour_polygons or {}).items()) for p in shapes]
            stack = self.oriented(axis).array
            projection = colour_discriminant(stack, [p for _, p in pairs], params, slices=[k for k, _ in pairs])
        grey, gradient = self.edge_slice(axis, params, slice_index, septum_polygons, projection=projection)
        return fit(grey, polygon, preset=params, gradient=gradient, neighbours=neighbours, spacing=pixel_mm)


def _polygons_key(polygons, params) -> tuple:
    """A cache key for the septum polygons an edge slice was computed with (and the septum
    settings that use them)."""
    if not polygons:
        return ()
    import hashlib

    digest = hashlib.sha1()
    for k in sorted(polygons):
        digest.update(str(k).encode())
        for polygon in polygons[k]:
            digest.update(np.ascontiguousarray(polygon, dtype=float).tobytes())
    settings = tuple(getattr(params, name) for name in params.__dataclass_fields__ if name.startswith("septum_")) + (params.region_inset,)
    return (digest.hexdigest(), settings)


# ----------------------------------------------------------------------------------------------
# jobs: what to fit, from the session
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class FitJob:
    """Fit ``polygon`` (``(row, col)``) of ``structure`` on slice ``slice`` along ``axis``;
    the result updates contour ``uid`` or, when ``uid`` is ``None``, becomes a new contour
    replacing the contours ``replaces``."""

    structure: str
    axis: str
    slice: int
    polygon: np.ndarray
    params: object
    uid: int | None = None
    neighbours: tuple = ()
    replaces: tuple[int, ...] = ()
    #: {slice: [(row, col) rough polygons]} of the preset's structures around ``slice`` for the
    #: septum filter (``None``: the preset has none)
    septum_polygons: dict | None = None
    #: {slice: [(row, col) rough polygons]} of the structure on the neighbouring slices, from
    #: which a colour projection (``channel = auto``) is learnt with ``polygon``
    colour_polygons: dict | None = None


@dataclass(frozen=True, eq=False)
class FitOutcome:
    job: FitJob
    result: object  # workbench.segmentation.snake.SnakeFit
    error: str | None = None


def _fitted_neighbours(session: Session, structure: str, axis: str, slice_index: int, *, exclude=()) -> tuple:
    """Fitted contours of ``structure`` on the slices next to ``slice_index``."""
    return tuple(
        c.points
        for offset in (-1, 1)
        for c in session.contours(structure=structure, axis=axis, slice=slice_index + offset)
        if c.fit is not None and c.uid not in exclude
    )


def septum_polygons(session: Session, structure: str, axis: str, slice_index: int, *, extra=()) -> dict | None:
    """The rough polygons (the drawn ones; the fitted points where none is kept) of every
    structure with ``structure``'s preset on ``slice_index`` and its neighbouring slices, for
    the septum filter of presets with ``septum_gain`` > 0 (``None`` otherwise) -- what
    ``workbench segment`` learns the tissue from and filters around; ``extra`` are
    ``(slice, polygon)`` pairs not yet in the session (a propagated contour)."""
    params = session.parameters(structure)
    if params.septum_gain <= 0:
        return None
    preset = session.state.structure(structure).preset
    names = {s.name for s in session.state.structures if s.preset == preset}
    polygons: dict[int, list] = {}
    for k in (slice_index - 1, slice_index, slice_index + 1):
        for c in session.contours(axis=axis, slice=k):
            if c.structure in names:
                polygons.setdefault(k, []).append(np.asarray(c.rough if c.rough is not None else c.points, dtype=float))
    for k, polygon in extra:
        polygons.setdefault(int(k), []).append(np.asarray(polygon, dtype=float))
    return polygons or None


def _structure_polygons(session: Session, structure: str, axis: str, slice_index: int) -> dict:
    """The rough polygons (else the points) of ``structure`` on the slices next to ``slice_index``."""
    polygons: dict[int, list] = {}
    for k in (slice_index - 1, slice_index + 1):
        for c in session.contours(structure=structure, axis=axis, slice=k):
            polygons.setdefault(k, []).append(np.asarray(c.rough if c.rough is not None else c.points, dtype=float))
    return polygons


def refit_jobs(session: Session, uids) -> list[FitJob]:
    """Refit contours from their rough polygons with their structure's parameters (for the
    image's modality), neighbour reinforcement from the fitted contours on the adjacent slices
    and, for presets with a septum filter, the septa between the preset's structures."""
    jobs = []
    for uid in uids:
        record = session.contour(uid)
        params = session.parameters(record.structure)
        polygon = record.rough if record.rough is not None else record.points
        neighbours = _fitted_neighbours(session, record.structure, record.axis, record.slice)
        septa = septum_polygons(session, record.structure, record.axis, record.slice)
        colours = _structure_polygons(session, record.structure, record.axis, record.slice)
        jobs.append(FitJob(record.structure, record.axis, record.slice, polygon, params, uid=uid, neighbours=neighbours, septum_polygons=septa,
                           colour_polygons=colours))
    return jobs


def slice_jobs(session: Session, *, axis: str, slice_index: int) -> list[FitJob]:
    """Refit every contour (all structures) on one slice."""
    return refit_jobs(session, [c.uid for c in session.contours(axis=axis, slice=slice_index)])


def propagate_jobs(session: Session, labeller: Labeller, structure: str, *, axis: str, slice_index: int, step: int) -> list[FitJob]:
    """Carry the structure's contours of ``slice_index`` to ``slice_index + step`` and refit them
    there, the source contours acting as neighbours; they replace what the structure had there."""
    sources = session.contours(structure=structure, axis=axis, slice=slice_index)
    if not sources:
        raise WorkbenchError(f"no {structure} contour on {axis} slice {slice_index} to propagate")
    target = labeller.check_slice(axis, slice_index + step)
    return _carry(session, sources, target, replaces=tuple(c.uid for c in session.contours(structure=structure, axis=axis, slice=target)))


def _carry(session: Session, sources: list[ContourRecord], target: int, *, replaces=()) -> list[FitJob]:
    structure, axis = sources[0].structure, sources[0].axis
    params = session.parameters(structure)
    beyond = tuple(
        c.points for c in session.contours(structure=structure, axis=axis, slice=target + int(np.sign(target - sources[0].slice)))
        if c.fit is not None
    )
    neighbours = tuple(s.points for s in sources) + beyond
    septa = septum_polygons(session, structure, axis, target, extra=[(target, s.points) for s in sources])
    return [
        FitJob(structure, axis, target, source.points, params, neighbours=neighbours, replaces=replaces if i == 0 else (), septum_polygons=septa)
        for i, source in enumerate(sources)
    ]


def run_job(labeller: Labeller, job: FitJob) -> FitOutcome:
    """Fit one job (safe in a worker thread); a polygon the snake rejects becomes an error
    message instead of an exception, so one bad polygon does not stop a batch."""
    try:
        result = labeller.fit(job.axis, job.params, job.slice, job.polygon, neighbours=job.neighbours, septum_polygons=job.septum_polygons,
                              colour_polygons=job.colour_polygons)
    except WorkbenchError as exc:
        return FitOutcome(job, None, f"{job.structure} on slice {job.slice}: {exc}")
    return FitOutcome(job, result)


def apply_outcomes(session: Session, outcomes, *, description: str, merge_key=None) -> list[int]:
    """Store fitted contours in the session as one undo step; returns the ids written."""
    uids = []
    with session.change(description, merge_key=merge_key):
        for outcome in outcomes:
            if outcome.result is None:
                continue
            job, result = outcome.job, outcome.result
            record = dict(points=result.points, rough=job.polygon, fit=result.info(), weak=result.weak, confidence=result.confidence)
            if job.uid is not None and session.has_contour(job.uid):
                session.update_contour(job.uid, **record)
                uids.append(job.uid)
            else:
                session.remove_contours(job.replaces)
                uids.append(session.add_contour(job.structure, axis=job.axis, slice=job.slice, **record))
    return uids


def fit_range(session: Session, labeller: Labeller, structure: str, *, axis: str, start: int, stop: int) -> Iterator[tuple[int, int, list[FitOutcome]]]:
    """Fit ``structure`` on slices ``start`` .. ``stop`` (inclusive, either direction), one slice
    at a time: a slice with contours of its own is refitted from its polygons, an empty one
    receives the previous slice's contours (propagation).  Yields ``(done, total, outcomes)``
    after each slice, so a worker can report progress and stop between slices.
    """
    start, stop = labeller.check_slice(axis, start), labeller.check_slice(axis, stop)
    step = 1 if stop >= start else -1
    slices = list(range(start, stop + step, step))
    previous: list[ContourRecord] = []
    for done, k in enumerate(slices, start=1):
        own = session.contours(structure=structure, axis=axis, slice=k)
        if own:
            jobs = refit_jobs(session, [c.uid for c in own])
            if previous:
                jobs = [_with_neighbours(job, previous) for job in jobs]
        elif previous:
            jobs = _carry(session, previous, k)
        else:
            raise WorkbenchError(f"no {structure} contour on {axis} slice {k} to start the range from")
        outcomes = [run_job(labeller, job) for job in jobs]
        previous = [_as_record(o) for o in outcomes if o.result is not None] or previous
        yield done, len(slices), outcomes


def _with_neighbours(job: FitJob, previous: list[ContourRecord]) -> FitJob:
    extra = tuple(p.points for p in previous)
    return FitJob(job.structure, job.axis, job.slice, job.polygon, job.params, uid=job.uid, neighbours=extra + job.neighbours,
                  septum_polygons=job.septum_polygons, colour_polygons=job.colour_polygons)


def _as_record(outcome: FitOutcome) -> ContourRecord:
    job = outcome.job
    return ContourRecord(-1, job.structure, job.axis, job.slice, outcome.result.points, fit=outcome.result.info())


# ----------------------------------------------------------------------------------------------
# what the views show
# ----------------------------------------------------------------------------------------------
def weak_stretches(points, weak, *, min_points: int = 3) -> list[np.ndarray]:
    """Runs of at least ``min_points`` consecutive weak points of a closed ``(row, col)``
    contour (wrapping around), as open polylines."""
    if weak is None:
        return []
    points = np.asarray(points, dtype=float)
    weak = np.asarray(weak, dtype=bool)
    if not weak.any() or len(weak) != len(points):
        return []
    if weak.all():
        return [np.vstack([points, points[:1]])]
    start = int(np.argmin(weak))  # begin the scan on a strong point so no run wraps
    order = np.roll(np.arange(len(points)), -start)
    runs, current = [], []
    for index in order:
        if weak[index]:
            current.append(index)
        elif current:
            runs.append(current)
            current = []
    if current:
        runs.append(current)
    return [points[run] for run in runs if len(run) >= min_points]


#: confidence below which a point is weak (:class:`workbench.segmentation.snake.SnakeFit`)
WEAK_CONFIDENCE = 0.3
_CONFIDENCE_BINS = (0.1, 0.2)


def confidence_stretches(points, weak, confidence, *, min_points: int = 3) -> list[tuple[np.ndarray, float]]:
    """The :func:`weak_stretches` of a closed ``(row, col)`` contour cut where the per-point
    ``confidence`` changes band (below 0.1, 0.1-0.2, 0.2-0.3), each with its mean confidence:
    ``[(polyline (K, 2), confidence)]``, consecutive pieces sharing their end point.  Without
    ``confidence`` (contours fitted before it was kept) each stretch has confidence 0."""
    stretches = weak_stretches(points, weak, min_points=min_points)
    if confidence is None or len(confidence) != len(points):
        return [(run, 0.0) for run in stretches]
    points = np.asarray(points, dtype=float)
    confidence = np.asarray(confidence, dtype=float)
    index = {tuple(p): i for i, p in enumerate(points)}
    pieces = []
    for run in stretches:
        values = np.array([confidence[index[tuple(p)]] for p in run])
        band = np.digitize(values, _CONFIDENCE_BINS)
        start = 0
        for k in range(1, len(run) + 1):
            if k == len(run) or band[k] != band[start]:
                stop = min(k + 1, len(run))  # share the next piece's first point: no gap
                if stop - start >= 2:
                    pieces.append((run[start:stop], float(values[start:k].mean())))
                start = k
    return pieces


def confidence_colour(confidence: float) -> tuple[float, float, float, float]:
    """RGBA of a weak stretch: red where no edge supports it at all (confidence 0), through
    orange to yellow at the weak threshold (:data:`WEAK_CONFIDENCE`)."""
    share = float(np.clip(confidence / WEAK_CONFIDENCE, 0.0, 1.0))
    return (1.0, share, 0.0, 1.0)


def quality_text(record: ContourRecord) -> str:
    """One line on how a contour's fit went (or that it is not fitted)."""
    if record.fit is None:
        return f"{record.structure}, slice {record.slice}: not fitted"
    fit = record.fit
    state = "converged" if fit.get("converged") else "NOT converged"
    return (
        f"{record.structure}, slice {record.slice}: {state} in {fit.get('iterations')} it, "
        f"edge {fit.get('mean_edge_strength', 0):.1f}, weak {100 * fit.get('weak_fraction', 0):.0f}%"
    )


def label_volume(session: Session, shape, *, axis: str | None = None) -> np.ndarray:
    """Rasterise the contours into a ``(z, y, x)`` uint16 label volume of ``shape`` (the volume as
    loaded): structure ``i`` of the session's list gets label ``i + 1``; contours of every axis
    (or only ``axis``) are filled on their slices, later structures painting over earlier ones."""
    from skimage.draw import polygon as fill_polygon

    shape = tuple(int(n) for n in shape[:3])
    labels = np.zeros(shape, dtype=np.uint16)
    value = {s.name: i + 1 for i, s in enumerate(session.state.structures)}
    for record in sorted(session.contours(axis=axis), key=lambda c: value[c.structure]):
        order = dims_order(record.axis)
        plane = np.moveaxis(labels, order, (0, 1, 2))[record.slice]  # a view into labels
        rows, cols = fill_polygon(record.points[:, 0], record.points[:, 1], shape=plane.shape)
        plane[rows, cols] = value[record.structure]
    return labels


def contour_document(session: Session, volume: Volume, *, axis: str):
    """The session's contours of ``axis`` as a ``workbench.contours/1`` document carrying the
    volume's geometry (stack spacing, origin, direction), e.g. for reconstruction."""
    from workbench.contours import ContourDocument
    from workbench.segmentation.preprocess import oriented_spacing

    presets = {s.name: s.preset for s in session.state.structures}
    contours = [
        {"label": r.structure, "slice": r.slice, "points": np.asarray(r.points).tolist(), "preset": presets.get(r.structure)}
        for r in session.contours(axis=axis)
    ]
    return ContourDocument.model_validate(
        {
            "axis": axis,
            "spacing": list(oriented_spacing(volume.spacing, axis)),
            "origin": list(volume.origin),
            "direction": np.asarray(volume.direction).tolist(),
            "contours": contours,
        }
    )


def import_document(session: Session, document, *, axis: str | None = None) -> list[int]:
    """Add the contours of a ``workbench.contours/1`` document (``(row, col)`` points of the
    slices of its axis, or ``axis``) to the session as one undo step: each new label becomes a
    structure with the preset of its first contour; a contour's ``fit`` record is kept.

    Importing is idempotent: a contour the session already has (same structure, axis and
    slice, same points to 1e-4 px, the precision of the files) is not added again -- opening
    the same contours on a session restored from its autosave does not duplicate them.
    Returns the ids of the document's contours in the session, in document order."""
    axis = AXES[axis_index(axis or document.axis)]
    uids = []
    with session.change(f"import {len(document.contours)} contours"):
        existing = {s.name for s in session.state.structures}
        for contour in document.contours:
            if contour.label not in existing:
                session.add_structure(contour.label, preset=contour.preset or "bone")
                existing.add(contour.label)
            points = contour.array()
            same = _same_contour(session, contour.label, axis, contour.slice, points)
            if same is not None:
                uids.append(same)
                continue
            fit = (contour.model_extra or {}).get("fit")
            uids.append(session.add_contour(contour.label, axis=axis, slice=contour.slice, points=points, rough=points, fit=fit))
    return uids


def _same_contour(session: Session, structure: str, axis: str, slice_index: int, points: np.ndarray) -> int | None:
    """The id of a contour of the session identical to ``points`` on that slice, if any."""
    for record in session.contours(structure=structure, axis=axis, slice=slice_index):
        if record.points.shape == points.shape and np.allclose(record.points, points, rtol=0.0, atol=1e-4):
            return record.uid
    return None
