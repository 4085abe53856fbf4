"""Landmark-based matching of two modalities: moving (x, y, z) mm -> fixed (x, y, z) mm.

Every point in this module is a physical ``(x, y, z)`` position in millimetres in the
workbench's frame, which is ITK's (LPS, like SimpleITK); transforms are 4 x 4 row-major
homogeneous matrices applied as ``fixed = matrix @ [moving, 1]``.

What comes from libraries and what is written here, and why:

* the rotation of rigid and similarity fits is ``scipy.spatial.transform.Rotation.align_vectors``
  (Kabsch/Umeyama with the proper-rotation correction); the scale of a similarity follows in
  closed form (Umeyama 1991, eq. 42) from that rotation;
* affine fits are ``scipy.linalg.lstsq``; the decomposition uses ``scipy.linalg.polar`` and
  ``scipy.linalg.qr``; the landmark hull is ``scipy.spatial.Delaunay``;
* written here: the robust loop (LMedS hypothesis selection with a residual scale estimated
  from the data, then a leverage-aware test of each landmark's prediction error -- the 3-D
  externally studentised residual, F(3, dof) with Bonferroni's correction -- one landmark in or
  out at a time) -- ``skimage.measure.ransac`` needs a fixed threshold and a 3-D model class,
  no library estimates the threshold from the landmarks themselves, and a fixed residual
  limit condemns a good landmark far from the others, whose fits by the rest extrapolate;
  ``statsmodels``' ``OLSInfluence`` has the studentised residuals for one response only, not
  for a 3-D residual or the rigid/similarity models;
  leave-one-out model choice; and the predicted target error (Fitzpatrick, West & Maurer 1998,
  IEEE TMI 17:694 for rigid, plus a first-order scale term for similarity; the least-squares
  leverage formula for affine), which no Python library provides;
* the batched minimal-sample fits repeat the closed forms with numpy because the robust loop
  tries thousands of samples and scipy's ``align_vectors`` fits one at a time.
"""

from __future__ import annotations

import csv
import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from workbench import ranges
from workbench.errors import WorkbenchError
from workbench.geometry import apply_matrix  # noqa: F401  (public here too)

#: landmarks needed to determine each model, and its number of parameters
MODELS = {"rigid": (3, 6), "similarity": (3, 7), "affine": (4, 12)}
FORMAT = "workbench.transform/1"
FRAME = "moving -> fixed, physical (x, y, z) mm, ITK/LPS"
#: residual norms of inliers stay below this quantile of their chi distribution (3 dof)
_INLIER_QUANTILE = 0.999
#: relative size of the smallest landmark spread below which a configuration is degenerate
_DEGENERATE = 1e-3
#: spreads (RMS distance from the centroid along a principal axis) below this are nil
_COINCIDENT_MM = 1e-6
#: a landmark is never dropped if the rest would span less than this fraction of their widest
#: extent in a direction the model needs (the 3rd for affine, the 2nd for rigid/similarity):
#: the fit would then hang on the noise of that thin direction
_ILL_CONDITIONED = 0.05
#: least residual degrees of freedom of a leave-one-out fit for its outlier test to be run
_MIN_TEST_DOF = 3
#: a model whose leave-one-out error is within this factor of the best counts as equally good
_SIMPLER_WINS = 1.02


# ----------------------------------------------------------------------------------------------
# landmark sets and files
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Landmarks:
    """Named points in physical ``(x, y, z)`` mm (ITK/LPS frame).

    Parameters
    ----------
    labels : sequence of str
        Unique names; pairs between modalities are formed by label.
    points : (N, 3) array_like
        Physical ``(x, y, z)`` mm, one row per label.
    source : str, optional
        Where the landmarks came from (a file name), used in error messages.
    """

    labels: tuple[str, ...]
    points: np.ndarray
    source: str | None = None

    def __post_init__(self):
        labels = tuple(str(label) for label in self.labels)
        points = np.asarray(self.points, dtype=float).reshape(-1, 3) if len(labels) else np.zeros((0, 3))
        if len(points) != len(labels):
            raise WorkbenchError(f"{len(labels)} labels but {len(points)} points", source=self.source)
        if any(not label.strip() for label in labels):
            raise WorkbenchError("a landmark has an empty label", source=self.source)
        duplicates = sorted({label for label in labels if labels.count(label) > 1})
        if duplicates:
            raise WorkbenchError(f"duplicate landmark label(s) {', '.join(duplicates)}", source=self.source)
        bad = [label for label, point in zip(labels, points) if not np.isfinite(point).all()]
        if bad:
            raise WorkbenchError(f"non-finite coordinates for landmark(s) {', '.join(bad)}", source=self.source)
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "points", points)

    def __len__(self) -> int:
        return len(self.labels)

    def with_points(self, points) -> "Landmarks":
        """The same labels at new ``(x, y, z)`` mm positions."""
        return Landmarks(self.labels, points, self.source)


def read_landmarks(path: str | Path) -> Landmarks:
    """Read landmarks from a CSV file (header ``label,x,y,z``) or a 3D Slicer ``.mrk.json``.

    CSV coordinates are physical ``(x, y, z)`` mm in the workbench (ITK/LPS) frame.  Slicer
    markups are converted from their ``coordinateSystem`` (``LPS`` or ``RAS``; RAS negates x
    and y) and ``coordinateUnits`` (``mm`` or ``um``); undefined control points are skipped.

    Returns
    -------
    Landmarks
        Points in physical ``(x, y, z)`` mm, ITK/LPS.
    """
    path = Path(path)
    if not path.is_file():
        raise WorkbenchError("landmark file not found", source=path)
    if path.name.lower().endswith(".json"):
        return _read_markups(path)
    return _read_csv(path)


def _read_csv(path: Path) -> Landmarks:
    try:
        with path.open(newline="", encoding="utf-8-sig") as handle:
            rows = list(csv.DictReader(handle))
            header = [name.strip().lower() for name in (rows[0].keys() if rows else [])]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise WorkbenchError(f"cannot read landmark CSV ({exc})", source=path) from None
    if not rows:
        raise WorkbenchError("no landmarks (expected a header 'label,x,y,z' and one row per landmark)", source=path)
    missing = [name for name in ("label", "x", "y", "z") if name not in header]
    if missing:
        raise WorkbenchError(f"CSV header lacks column(s) {', '.join(missing)} (expected 'label,x,y,z')", source=path)
    labels, points = [], []
    for line, row in enumerate(rows, start=2):
        row = {key.strip().lower(): (value or "").strip() for key, value in row.items() if key is not None}
        try:
            points.append([float(row[axis]) for axis in "xyz"])
        except ValueError:
            raise WorkbenchError(f"line {line}: coordinates of {row['label']!r} are not numbers", source=path) from None
        labels.append(row["label"])
    return Landmarks(labels, points, str(path))


def _read_markups(path: Path) -> Landmarks:
    from workbench.io import read_json

    document = read_json(path)
    markups = document.get("markups")
    if not isinstance(markups, list) or not markups:
        raise WorkbenchError("not a Slicer markups file (no 'markups' list)", source=path)
    labels, points = [], []
    for markup in markups:
        to_lps = _markup_to_lps(markup, path)
        for index, control in enumerate(markup.get("controlPoints") or []):
            if control.get("positionStatus", "defined") == "undefined" or "position" not in control:
                continue
            position = np.asarray(control["position"], dtype=float)
            if position.shape != (3,):
                raise WorkbenchError(f"control point {index} has no 3-D position", source=path)
            labels.append(str(control.get("label") or control.get("id") or f"point-{index}"))
            points.append(position * to_lps)
    if not labels:
        raise WorkbenchError("no defined control points in the markups", source=path)
    return Landmarks(labels, points, str(path))


def _markup_to_lps(markup: dict, path: Path) -> np.ndarray:
    """Per-axis factors taking a markup's coordinates to LPS millimetres."""
    system = str(markup.get("coordinateSystem", "LPS")).upper()
    units = str(markup.get("coordinateUnits", "mm")).lower()
    if system not in ("LPS", "RAS"):
        raise WorkbenchError(f"unknown markups coordinateSystem {system!r} (expected LPS or RAS)", source=path)
    if units not in ("mm", "um"):
        raise WorkbenchError(f"unknown markups coordinateUnits {units!r} (expected mm or um)", source=path)
    flip = np.array([-1.0, -1.0, 1.0]) if system == "RAS" else np.ones(3)
    return flip * (1e-3 if units == "um" else 1.0)


def write_landmarks(landmarks: Landmarks, path: str | Path, *, coordinate_system: str = "LPS") -> Path:
    """Write landmarks atomically as CSV (``label,x,y,z`` mm, ITK/LPS) or, for a ``.json`` path,
    as a Slicer ``.mrk.json`` fiducial list in ``coordinate_system`` (``LPS`` or ``RAS``)."""
    from workbench.io import write_json, write_text

    path = Path(path)
    if not path.name.lower().endswith(".json"):
        lines = ["label,x,y,z"] + [f"{label},{x!r},{y!r},{z!r}" for label, (x, y, z) in zip(landmarks.labels, landmarks.points.tolist())]
        return write_text(path, "\n".join(lines) + "\n")
    system = coordinate_system.upper()
    flip = _markup_to_lps({"coordinateSystem": system}, path)
    controls = [
        {"id": str(i + 1), "label": label, "position": (point * flip).tolist(), "positionStatus": "defined"}
        for i, (label, point) in enumerate(zip(landmarks.labels, landmarks.points))
    ]
    document = {
        "@schema": "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/Resources/Schema/markups-schema-v1.0.3.json#",
        "markups": [{"type": "Fiducial", "coordinateSystem": system, "coordinateUnits": "mm", "controlPoints": controls}],
    }
    return write_json(path, document)


def markups_coordinate_system(path: str | Path) -> str:
    """The ``coordinateSystem`` of the first markup in a Slicer ``.mrk.json`` (``LPS`` default)."""
    from workbench.io import read_json

    markups = read_json(path).get("markups") or [{}]
    return str(markups[0].get("coordinateSystem", "LPS")).upper()


@dataclass(frozen=True)
class Pairs:
    """Landmarks present in both sets, in the fixed set's order (all ``(x, y, z)`` mm)."""

    labels: tuple[str, ...]
    fixed: np.ndarray
    moving: np.ndarray
    warnings: tuple[str, ...] = ()


def pair_landmarks(fixed: Landmarks, moving: Landmarks) -> Pairs:
    """Pair two landmark sets by label (never by row order); labels in only one set are
    reported in ``warnings``."""
    index = {label: i for i, label in enumerate(moving.labels)}
    common = [label for label in fixed.labels if label in index]
    warnings = []
    for name, only in (
        (fixed.source or "fixed", [label for label in fixed.labels if label not in index]),
        (moving.source or "moving", [label for label in moving.labels if label not in set(fixed.labels)]),
    ):
        if only:
            warnings.append(f"{name}: {len(only)} landmark(s) without a partner, ignored: {', '.join(only)}")
    fixed_points = fixed.points[[fixed.labels.index(label) for label in common]] if common else np.zeros((0, 3))
    moving_points = moving.points[[index[label] for label in common]] if common else np.zeros((0, 3))
    return Pairs(tuple(common), fixed_points, moving_points, tuple(warnings))


# ----------------------------------------------------------------------------------------------
# closed-form fits
# ----------------------------------------------------------------------------------------------
def configuration_rank(points, *, tolerance: float = _DEGENERATE) -> int:
    """Number of independent directions spanned by ``(N, 3)`` physical ``(x, y, z)`` mm points:
    0 (one point, or all coincident), 1 (collinear), 2 (coplanar) or 3; spreads below
    ``tolerance`` times the largest count as 0, and so does any spread below ``_COINCIDENT_MM``."""
    points = np.asarray(points, dtype=float)
    if len(points) < 2:
        return 0
    spread = np.linalg.svd(points - points.mean(axis=0), compute_uv=False) / math.sqrt(len(points))
    # an absolute floor too: points equal up to rounding have a "largest spread" of 1e-15 mm
    # whose ratios to the others are meaningless
    if spread[0] <= _COINCIDENT_MM:
        return 0
    return int(np.count_nonzero(spread > tolerance * spread[0]))


def configuration_name(points) -> str:
    """``"coincident"``, ``"collinear"``, ``"coplanar"`` or ``"spread in 3-D"`` for ``(N, 3)``
    physical ``(x, y, z)`` mm points (see :func:`configuration_rank`)."""
    return ("coincident", "collinear", "coplanar", "spread in 3-D")[configuration_rank(points)]


def _article(word: str) -> str:
    return f"{'an' if word[:1].lower() in 'aeiou' else 'a'} {word}"


def _is_degenerate(moving: np.ndarray, model: str) -> bool:
    needed = 3 if model == "affine" else 2
    return len(moving) < MODELS[model][0] or configuration_rank(moving) < needed


def _degenerate_reason(points: np.ndarray, model: str) -> str:
    """Why ``points`` do not determine ``model``: too few, or their actual shape."""
    if len(points) < MODELS[model][0]:
        return f"{len(points)} landmark(s) are too few for {_article(model)} fit (it needs {MODELS[model][0]})"
    return f"the {len(points)} landmarks are {configuration_name(points)}; {_article(model)} transform is undetermined"


def conditioning(points, model: str) -> float:
    """How well ``(N, 3)`` physical ``(x, y, z)`` mm points determine ``model``: the spread of
    the thinnest direction the model needs (the 3rd for affine, the 2nd for rigid and
    similarity) over that of the widest, 0 for a degenerate set, 1 for a perfectly even one."""
    points = np.asarray(points, dtype=float)
    if len(points) < MODELS[model][0]:
        return 0.0
    spread = np.linalg.svd(points - points.mean(axis=0), compute_uv=False) / math.sqrt(len(points))
    if spread[0] <= _COINCIDENT_MM or len(spread) < 3:
        return 0.0
    return float(spread[2 if model == "affine" else 1] / spread[0])


def fit_transform(moving, fixed, *, model: str = "affine") -> np.ndarray:
    """Least-squares transform mapping ``moving`` onto ``fixed`` points.

    Parameters
    ----------
    moving, fixed : (N, 3) array_like
        Corresponding physical ``(x, y, z)`` mm points, row ``i`` of one paired with row ``i``
        of the other.
    model : {"rigid", "similarity", "affine"}
        Rigid and similarity are Umeyama's closed form (always a proper rotation: a reflection
        is never fitted); affine is linear least squares (which can reflect).

    Returns
    -------
    (4, 4) ndarray
        Homogeneous matrix, ``fixed ≈ matrix @ [moving, 1]``.

    Raises
    ------
    WorkbenchError
        Too few points, or points too degenerate (collinear; coplanar for affine).
    """
    moving = np.asarray(moving, dtype=float)
    fixed = np.asarray(fixed, dtype=float)
    _check_model(model)
    if _is_degenerate(moving, model):
        raise WorkbenchError(_degenerate_reason(moving, model))
    if model == "affine":
        return _fit_affine(moving, fixed)
    return _fit_similarity(moving, fixed, scaling=model == "similarity")


def _check_model(model: str) -> None:
    if model not in MODELS:
        raise WorkbenchError(f"unknown model {model!r}; choose one of {', '.join(MODELS)} or auto")


def _fit_similarity(moving: np.ndarray, fixed: np.ndarray, *, scaling: bool) -> np.ndarray:
    import warnings

    from scipy.spatial.transform import Rotation

    moving_mean, fixed_mean = moving.mean(axis=0), fixed.mean(axis=0)
    moving_c, fixed_c = moving - moving_mean, fixed - fixed_mean
    with warnings.catch_warnings():  # three points define a rotation; scipy warns about fewer
        warnings.simplefilter("ignore", UserWarning)
        rotation = Rotation.align_vectors(fixed_c, moving_c)[0].as_matrix()
    scale = 1.0
    if scaling:
        # Umeyama eq. 42 given the optimal rotation: s = sum(y . R x) / sum(|x|^2)
        scale = float(np.sum(fixed_c * (moving_c @ rotation.T)) / np.sum(moving_c**2))
    matrix = np.eye(4)
    matrix[:3, :3] = scale * rotation
    matrix[:3, 3] = fixed_mean - scale * rotation @ moving_mean
    return matrix


def _fit_affine(moving: np.ndarray, fixed: np.ndarray) -> np.ndarray:
    from scipy.linalg import lstsq

    design = np.column_stack([moving, np.ones(len(moving))])
    solution = lstsq(design, fixed)[0]  # (4, 3): fixed = design @ solution
    matrix = np.eye(4)
    matrix[:3, :] = solution.T
    return matrix


def residuals(matrix, moving, fixed) -> np.ndarray:
    """Distances (mm) between ``matrix`` applied to ``moving`` and ``fixed`` (both ``(N, 3)``
    physical ``(x, y, z)`` mm)."""
    return np.linalg.norm(apply_matrix(matrix, moving) - np.asarray(fixed, dtype=float), axis=1)


# ----------------------------------------------------------------------------------------------
# robust fitting
# ----------------------------------------------------------------------------------------------
def _chi3(quantile: float) -> float:
    from scipy.stats import chi2

    return math.sqrt(chi2.ppf(quantile, 3))


def _minimal_samples(count: int, size: int, *, max_trials: int, rng) -> np.ndarray:
    if math.comb(count, size) <= max_trials:
        return np.array(list(itertools.combinations(range(count), size)))
    return np.sort(rng.random((max_trials, count)).argsort(axis=1)[:, :size], axis=1)


def minimal_fits(moving, fixed, samples, *, model: str) -> tuple[np.ndarray, np.ndarray]:
    """Fits to many minimal samples at once: ``(T, 4, 4)`` matrices and a ``(T,)`` mask of the
    samples that determine the model (others hold the identity).  Affine samples have
    exactly four points; rigid and similarity samples any number.

    The same closed forms as :func:`fit_transform` (Kabsch/Umeyama by a batched SVD, affine by
    batched solves), vectorised because robust fitting tries thousands of samples.  Points are
    ``(N, 3)`` physical ``(x, y, z)`` mm; ``samples`` is ``(T, k)`` row indices.
    """
    moving_s, fixed_s = np.asarray(moving, float)[samples], np.asarray(fixed, float)[samples]
    moving_c = moving_s - moving_s.mean(axis=1, keepdims=True)
    fixed_c = fixed_s - fixed_s.mean(axis=1, keepdims=True)
    spread = np.linalg.svd(moving_c, compute_uv=False)
    valid = spread[:, 2 if model == "affine" else 1] > _DEGENERATE * spread[:, 0]
    matrices = np.tile(np.eye(4), (len(samples), 1, 1))
    if model == "affine":
        design = np.concatenate([moving_s[valid], np.ones(moving_s[valid].shape[:2] + (1,))], axis=2)
        solution = np.linalg.solve(design, fixed_s[valid])  # four points: exactly determined
        matrices[valid, :3, :] = np.swapaxes(solution, 1, 2)
        return matrices, valid
    u, singular, vt = np.linalg.svd(np.einsum("tni,tnj->tij", moving_c, fixed_c))
    proper = np.sign(np.linalg.det(np.einsum("tji,tkj->tik", vt, u)))  # det(V U^T)
    correction = np.ones((len(samples), 3))
    correction[:, 2] = proper
    rotation = np.einsum("tji,tj,tkj->tik", vt, correction, u)  # V diag(1, 1, d) U^T
    scale = np.ones(len(samples))
    if model == "similarity":
        scale = np.sum(singular * correction, axis=1) / np.maximum(np.sum(moving_c**2, axis=(1, 2)), 1e-300)
    linear = scale[:, None, None] * rotation
    matrices[:, :3, :3] = linear
    matrices[:, :3, 3] = fixed_s.mean(axis=1) - np.einsum("tij,tj->ti", linear, moving_s.mean(axis=1))
    matrices[~valid] = np.eye(4)
    return matrices, valid


def _all_residuals(matrices: np.ndarray, moving: np.ndarray, fixed: np.ndarray) -> np.ndarray:
    mapped = np.einsum("tij,nj->tni", matrices[:, :3, :3], moving) + matrices[:, None, :3, 3]
    return np.linalg.norm(mapped - fixed, axis=2)


def robust_inliers(
    moving, fixed, *, model: str, threshold: float | None = None, max_trials: int = 2000, seed: int = 0, alpha: float = 0.01
) -> tuple[np.ndarray, float]:
    """Split paired points into inliers and outliers.

    Without ``threshold``: the least median of squares (LMedS) over minimal samples gives a
    first, robust split (when there are at least three landmarks more than the minimal
    sample; otherwise every landmark starts as an inlier), then :func:`leverage_inliers`
    settles each landmark by its leverage-aware prediction test at family-wise false-alarm
    level ``alpha``.  LMedS alone would wrongly reject a good landmark far from the others
    (its minimal-sample fits extrapolate to it); the test alone can be fooled by several
    gross outliers pulling the fit together.  With ``threshold`` (mm) the hypothesis with
    most inliers wins and fits are iterated with that fixed residual limit (RANSAC).

    Parameters
    ----------
    moving, fixed : (N, 3) array_like
        Paired physical ``(x, y, z)`` mm points.
    model : {"rigid", "similarity", "affine"}
    threshold : float, optional
        Largest inlier residual in mm.
    max_trials : int
        Minimal samples drawn (all combinations when there are fewer).
    seed : int
        Seed for the sample draws: the same input gives the same split.
    alpha : float
        Family-wise false-alarm level of the leverage-aware test (without ``threshold``).

    Returns
    -------
    inliers : (N,) bool ndarray
    threshold : float
        The threshold in mm that was used; when estimated, the prediction error that would
        fail the test for a landmark of no leverage.
    """
    inliers, limit, _, _ = _robust_split(moving, fixed, model=model, threshold=threshold, max_trials=max_trials, seed=seed, alpha=alpha)
    return inliers, limit


def _robust_split(moving, fixed, *, model, threshold, max_trials, seed, alpha):
    """:func:`robust_inliers` plus the final :class:`PredictionTest` (``None`` with a given
    threshold) and the indices of failing landmarks kept for conditioning."""
    from scipy.stats import f as f_distribution

    moving = np.asarray(moving, dtype=float)
    fixed = np.asarray(fixed, dtype=float)
    size, parameters = MODELS[model]
    floor = 1e-9 * float(np.sqrt(np.mean(np.sum((fixed - fixed.mean(axis=0)) ** 2, axis=1))))
    if threshold is None and len(moving) < size + 3:
        start = np.ones(len(moving), dtype=bool)
    else:
        start, limit = _minimal_sample_split(moving, fixed, model=model, threshold=threshold, max_trials=max_trials, seed=seed, floor=floor)
    if threshold is not None:
        return (*_refit_with_limit(moving, fixed, start, limit, model), None, [])
    everyone = np.ones(len(moving), dtype=bool)
    # LMedS may leave out a landmark the model cannot do without; the test then starts from all
    # and the conditioning guard decides
    limit_conditioning = min(_ILL_CONDITIONED, 0.5 * _set_conditioning(moving, fixed, everyone, model))
    if start.sum() < size + 1 or _set_conditioning(moving, fixed, start, model) < limit_conditioning:
        start = everyone
    inliers, test, kept = leverage_inliers(moving, fixed, model=model, alpha=alpha, start=start)
    dof = 3 * int(inliers.sum()) - parameters
    limit = float("nan")
    if dof >= 1 and not _is_degenerate(moving[inliers], model):
        error = residuals(fit_transform(moving[inliers], fixed[inliers], model=model), moving[inliers], fixed[inliers])
        sigma = max(math.sqrt(float(np.sum(error**2)) / dof), floor)
        limit = sigma * math.sqrt(3 * float(f_distribution.isf(alpha / len(moving), 3, dof)))
    return inliers, limit, test, kept


def _minimal_sample_split(moving, fixed, *, model, threshold, max_trials, seed, floor):
    """The inliers of the best minimal-sample hypothesis and the residual limit (mm) used."""
    size, _ = MODELS[model]
    samples = _minimal_samples(len(moving), size, max_trials=max_trials, rng=np.random.default_rng(seed))
    matrices, valid = minimal_fits(moving, fixed, samples, model=model)
    if not valid.any():
        raise WorkbenchError(f"every minimal sample of the landmarks is degenerate for {_article(model)} fit")
    samples, errors = samples[valid], _all_residuals(matrices[valid], moving, fixed)
    if threshold is None:
        outside_sample = errors.copy()
        np.put_along_axis(outside_sample, samples, np.nan, axis=1)
        scores = np.nanmedian(outside_sample**2, axis=1)
    else:
        inside = errors <= threshold
        scores = -inside.sum(axis=1) + np.sum(np.where(inside, errors, 0.0), axis=1) / (threshold * (errors.shape[1] + 1))
    best = int(np.argmin(scores))  # the first of equals: deterministic
    limit = threshold
    if threshold is None:
        # Rousseeuw & Leroy's small-sample correction of the LMedS scale
        sigma = math.sqrt(float(scores[best]) / _chi3(0.5) ** 2) * (1 + 5 / max(len(moving) - size, 1))
        limit = max(_chi3(_INLIER_QUANTILE) * sigma, floor)
    return errors[best] <= limit, float(limit)


def _refit_with_limit(moving, fixed, mask, limit, model):
    """Refit to the landmarks within ``limit`` mm until the split is stable (RANSAC's last step)."""
    size, _ = MODELS[model]
    for _ in range(20):
        if mask.sum() < size or _is_degenerate(moving[mask], model):
            break
        updated = residuals(fit_transform(moving[mask], fixed[mask], model=model), moving, fixed) <= limit
        if np.array_equal(updated, mask):
            break
        mask = updated
    return mask, float(limit)


def leave_one_out(moving, fixed, *, model: str) -> np.ndarray:
    """Leave-one-out error (mm) of each pair: the distance between point ``i`` mapped by the
    fit to all other pairs and its partner (``nan`` where the rest is degenerate).  It
    estimates the target error plus the landmark's own picking error.  Points are
    ``(N, 3)`` physical ``(x, y, z)`` mm."""
    moving = np.asarray(moving, dtype=float)
    fixed = np.asarray(fixed, dtype=float)
    errors = np.full(len(moving), np.nan)
    for i in range(len(moving)):
        rest = np.arange(len(moving)) != i
        if not _is_degenerate(moving[rest], model):
            matrix = fit_transform(moving[rest], fixed[rest], model=model)
            errors[i] = residuals(matrix, moving[i : i + 1], fixed[i : i + 1])[0]
    return errors


def _jacobians(matrix: np.ndarray, moving: np.ndarray, centre: np.ndarray, model: str) -> np.ndarray:
    """``(N, 3, p)`` derivatives of the mapped points ``matrix @ [moving, 1]`` with respect to
    the model's ``p`` parameters at ``matrix``: a small rotation ``w`` (``exp([w]x) L``) and,
    for similarity, the log of the scale; the 9 entries of the linear part for affine; then the
    translation.  Moving points are taken from ``centre`` (only the column space matters, and
    centring keeps ``J^T J`` well scaled)."""
    offsets = moving - centre
    count = len(moving)
    eye = np.broadcast_to(np.eye(3), (count, 3, 3))
    if model == "affine":
        linear = np.einsum("ik,nl->nikl", np.eye(3), offsets).reshape(count, 3, 9)
        return np.concatenate([linear, eye], axis=2)
    mapped = offsets @ np.asarray(matrix, dtype=float)[:3, :3].T
    x, y, z = mapped.T
    zero = np.zeros(count)
    # d(exp([w]x) q)/dw at w = 0 is -[q]x
    cross = -np.stack([np.stack([zero, -z, y], 1), np.stack([z, zero, -x], 1), np.stack([-y, x, zero], 1)], 1)
    parts = [cross, mapped[:, :, None]] if model == "similarity" else [cross]
    return np.concatenate(parts + [eye], axis=2)


@dataclass(frozen=True)
class PredictionTest:
    """Outcome of :func:`prediction_tests` for every landmark (arrays of length N).

    ``error`` is the 3-D prediction error (mm) of each landmark by the fit to the others of the
    tested set; ``statistic`` its leverage-adjusted F statistic with ``(3, dof)`` degrees of
    freedom; ``p_value`` the chance of an error at least this large for a good landmark;
    ``sigma`` the per-axis residual scale (mm) of the fit it was compared with.  Landmarks that
    cannot be tested (too few others, a degenerate rest) have ``nan`` statistic and p-value 1.
    """

    error: np.ndarray
    statistic: np.ndarray
    dof: np.ndarray
    p_value: np.ndarray
    sigma: np.ndarray


def prediction_tests(moving, fixed, subset, *, model: str, indices=None) -> PredictionTest:
    """Leverage-aware outlier statistic of every landmark against the landmarks in ``subset``.

    Each landmark ``i`` is predicted by the least-squares fit to ``subset`` without ``i``
    (for a landmark outside ``subset``, by the fit to all of ``subset``).  With isotropic
    Gaussian localisation error of per-axis scale ``sigma`` the prediction error ``d`` is
    Gaussian with covariance ``sigma^2 (I + P)``, ``P = J_i (J^T J)^-1 J_i^T`` the leverage of
    the landmark on that fit (``h / (1 - h) I`` for affine, with ``h`` the hat-matrix diagonal).
    A landmark far from the others has a large ``P``, so its large prediction error is
    expected, not suspicious.  Estimating ``sigma^2`` by ``s^2 = SSE / dof`` of that same fit,
    ``dof = 3 k - p`` for ``k`` landmarks and ``p`` parameters, and independent of ``d``,

        F = d^T (I + P)^-1 d / (3 s^2)  ~  F(3, dof)

    which is the squared externally studentised residual generalised to 3-D (a Hotelling-type
    statistic with known covariance shape).  It is exact for affine fits with error in the fixed
    points only, and first-order for rigid and similarity fits and for error on both sides.

    Parameters
    ----------
    moving, fixed : (N, 3) array_like
        Paired physical ``(x, y, z)`` mm points.
    subset : (N,) bool array_like
        The landmarks currently trusted.
    model : {"rigid", "similarity", "affine"}
    indices : sequence of int, optional
        Test only these landmarks (the others are reported untested).

    Returns
    -------
    PredictionTest
    """
    moving = np.asarray(moving, dtype=float)
    fixed = np.asarray(fixed, dtype=float)
    subset = np.asarray(subset, dtype=bool)
    wanted = np.zeros(len(moving), dtype=bool)
    wanted[np.arange(len(moving)) if indices is None else np.asarray(indices, dtype=int)] = True
    if model == "affine":
        return _with_p_values(*_affine_prediction_tests(moving, fixed, subset, wanted))
    return _with_p_values(*_generic_prediction_tests(moving, fixed, subset, wanted, model))


def _with_p_values(error, statistic, dof, sigma) -> PredictionTest:
    from scipy.special import fdtrc

    tested = np.isfinite(statistic)
    p_value = np.ones(len(statistic))
    p_value[tested] = fdtrc(3, dof[tested], statistic[tested])
    return PredictionTest(error, statistic, dof, p_value, sigma)


def _scale_floor(fixed: np.ndarray) -> float:
    # exact (synthetic) landmarks leave rounding-level residuals: never a scale below them
    return 1e-9 * float(np.sqrt(np.mean(np.sum((fixed - fixed.mean(axis=0)) ** 2, axis=1))))


def _affine_prediction_tests(moving, fixed, subset, wanted):
    """The affine case in closed form, all landmarks at once: the fit to ``subset`` and the
    hat-matrix diagonal give every leave-one-out fit (``d = e / (1 - h)``,
    ``SSE_(i) = SSE - |e|^2 / (1 - h)``, ``P = h / (1 - h)``), and landmarks outside
    ``subset`` are predicted by that one fit (``P = x G^-1 x^T``)."""
    count = len(moving)
    error = np.full((count, 3), np.nan)
    statistic, sigma = np.full(count, np.nan), np.full(count, np.nan)
    k = int(subset.sum())
    dof = np.where(subset, 3 * (k - 1) - 12, 3 * k - 12)
    if k < 4 or _is_degenerate(moving[subset], "affine"):
        return error, statistic, dof, sigma
    design = np.column_stack([moving - moving[subset].mean(axis=0), np.ones(count)])
    normal = design[subset].T @ design[subset]
    solution = np.linalg.solve(normal, design[subset].T @ fixed[subset])
    residual = fixed - design @ solution
    leverage = np.einsum("ij,ij->i", design, np.linalg.solve(normal, design.T).T)
    sse = float(np.sum(residual[subset] ** 2))
    squared = np.sum(residual**2, axis=1)
    # a landmark with h ~ 1 alone determines a direction: without it the rest is degenerate
    inside = subset & (leverage < 1 - 1e-9)
    prediction = np.where(inside[:, None], residual / np.where(inside, 1 - leverage, 1)[:, None], residual)
    rest_sse = np.where(inside, sse - squared / np.where(inside, 1 - leverage, 1), sse)
    factor = np.where(inside, 1 / np.where(inside, 1 - leverage, 1), 1 + leverage)  # I + P = factor I
    usable = wanted & (dof >= _MIN_TEST_DOF) & (inside | ~subset)
    sigma[usable] = np.maximum(np.sqrt(np.maximum(rest_sse[usable], 0) / dof[usable]), _scale_floor(fixed))
    error[usable] = prediction[usable]
    statistic[usable] = np.sum(prediction[usable] ** 2, axis=1) / factor[usable] / (3 * sigma[usable] ** 2)
    return error, statistic, dof, sigma


def _generic_prediction_tests(moving, fixed, subset, wanted, model):
    """One leave-one-out fit per landmark and the leverage from the model's Jacobian."""
    count, parameters = len(moving), MODELS[model][1]
    error = np.full((count, 3), np.nan)
    statistic, dof, sigma = np.full(count, np.nan), np.zeros(count, dtype=int), np.full(count, np.nan)
    floor = _scale_floor(fixed)
    for i in np.flatnonzero(wanted):
        rest = subset.copy()
        rest[i] = False
        dof[i] = 3 * int(rest.sum()) - parameters
        if dof[i] < _MIN_TEST_DOF or _is_degenerate(moving[rest], model):
            continue
        matrix = fit_transform(moving[rest], fixed[rest], model=model)
        centre = moving[rest].mean(axis=0)
        jacobian = _jacobians(matrix, moving[rest], centre, model)
        normal = np.einsum("nip,niq->pq", jacobian, jacobian)
        own = _jacobians(matrix, moving[i : i + 1], centre, model)[0]
        try:
            leverage = own @ np.linalg.solve(normal, own.T)
        except np.linalg.LinAlgError:
            continue
        sse = float(np.sum((apply_matrix(matrix, moving[rest]) - fixed[rest]) ** 2))
        sigma[i] = max(math.sqrt(sse / dof[i]), floor)
        error[i] = fixed[i] - apply_matrix(matrix, moving[i])
        statistic[i] = float(error[i] @ np.linalg.solve(np.eye(3) + leverage, error[i])) / (3 * sigma[i] ** 2)
    return error, statistic, dof, sigma


def leverage_inliers(moving, fixed, *, model: str, alpha: float = 0.01, start=None) -> tuple[np.ndarray, PredictionTest, list[int]]:
    """Split paired points into inliers and outliers by :func:`prediction_tests` at a
    family-wise false-alarm level ``alpha`` (Bonferroni: each landmark at ``alpha / N``).

    From ``start`` (e.g. the LMedS inliers; default all) one landmark changes side per step:
    first the most consistent outside landmark that passes the test is readmitted, else the
    least consistent inside landmark that fails it is dropped -- but never one without which
    the rest would be ill-conditioned for ``model`` (:func:`conditioning` below
    ``_ILL_CONDITIONED`` on either side, or halved for a set that is thin already); that one is
    kept and returned in ``kept``.  One change at a time keeps a gross outlier's pull on the
    fit from condemning good landmarks.

    Parameters
    ----------
    moving, fixed : (N, 3) array_like
        Paired physical ``(x, y, z)`` mm points.
    model : {"rigid", "similarity", "affine"}
    alpha : float
        Chance of flagging at least one good landmark of a set with no outlier.
    start : (N,) bool array_like, optional
        Initial inliers.

    Returns
    -------
    inliers : (N,) bool ndarray
    test : PredictionTest
        The final statistics against the inliers.
    kept : list of int
        Indices of inliers that fail the test but were kept because the fit needs them (or,
        rarely, because the search stopped at a cycle).
    """
    moving = np.asarray(moving, dtype=float)
    fixed = np.asarray(fixed, dtype=float)
    count = len(moving)
    level = alpha / count
    inliers = np.ones(count, dtype=bool) if start is None else np.asarray(start, dtype=bool).copy()
    seen = set()
    test = prediction_tests(moving, fixed, inliers, model=model)
    for _ in range(4 * count):
        key = inliers.tobytes()
        if key in seen:  # a cycle: stop at the set reached twice
            break
        seen.add(key)
        outside = np.flatnonzero(~inliers & (test.p_value >= level))
        if len(outside):
            inliers[outside[np.argmax(test.p_value[outside])]] = True
        else:
            # p-values of gross outliers underflow to 0 together: the statistic breaks the tie
            order = np.lexsort((-np.nan_to_num(test.statistic, nan=-np.inf), test.p_value))
            failing = [i for i in order if inliers[i] and test.p_value[i] < level]
            droppable = [i for i in failing if _well_conditioned(moving, fixed, inliers, i, model)]
            if not droppable:
                break
            inliers[droppable[0]] = False
        test = prediction_tests(moving, fixed, inliers, model=model)
    kept = [int(i) for i in np.flatnonzero(inliers & (test.p_value < level))]
    return inliers, test, kept


def _set_conditioning(moving: np.ndarray, fixed: np.ndarray, subset: np.ndarray, model: str) -> float:
    return min(conditioning(moving[subset], model), conditioning(fixed[subset], model))


def _well_conditioned(moving: np.ndarray, fixed: np.ndarray, inliers: np.ndarray, drop: int, model: str) -> bool:
    """Whether ``inliers`` without ``drop`` still determine ``model`` well: conditioning of at
    least ``_ILL_CONDITIONED``, or -- for a set that is thin already -- at least half of what it
    is with ``drop``, so that an in-plane outlier of a flat set can still go."""
    rest = inliers.copy()
    rest[drop] = False
    return _set_conditioning(moving, fixed, rest, model) >= min(_ILL_CONDITIONED, 0.5 * _set_conditioning(moving, fixed, inliers, model))


def _rms(values) -> float:
    values = np.asarray(values, dtype=float)
    values = values[np.isfinite(values)]
    return float(np.sqrt(np.mean(values**2))) if len(values) else float("nan")


# ----------------------------------------------------------------------------------------------
# error prediction and decomposition
# ----------------------------------------------------------------------------------------------
def fle_from_fre(fre: float, count: int, *, model: str) -> float:
    """Fiducial localisation error (RMS, mm) implied by an observed FRE of ``count`` pairs:
    ``<FRE^2> = (1 - p / 3N) <FLE^2>`` for a model with ``p`` parameters (Fitzpatrick et al.
    1998 for rigid, ``p = 6``; the same least-squares argument for the others)."""
    parameters = MODELS[model][1]
    if 3 * count <= parameters:
        return float("nan")
    return float(fre * math.sqrt(3 * count / (3 * count - parameters)))


def predicted_tre(fiducials, targets, *, fle: float, model: str = "rigid") -> np.ndarray:
    """Expected RMS target registration error (mm) at ``targets``.

    Rigid uses Fitzpatrick, West & Maurer (1998)::

        TRE^2(r) = FLE^2 / N * (1 + 1/3 * sum_k d_k^2 / f_k^2)

    with ``d_k`` the target's distance from principal axis ``k`` of the fiducials and ``f_k``
    the fiducials' RMS distance from it.  Similarity adds the first-order error of the scale,
    ``FLE^2 / 3 * |r - c|^2 / sum_i |f_i - c|^2`` (``c`` the fiducial centroid).  Affine uses
    the least-squares leverage
    ``TRE^2(r) = FLE^2 [r, 1] (X^T X)^-1 [r, 1]^T`` with ``X = [fiducials, 1]``.

    Parameters
    ----------
    fiducials : (N, 3) array_like
        The landmarks used by the fit, physical ``(x, y, z)`` mm.
    targets : (M, 3) array_like
        Target points in the same frame, ``(x, y, z)`` mm.
    fle : float
        RMS fiducial localisation error (3-D, mm), e.g. from :func:`fle_from_fre`.
    model : {"rigid", "similarity", "affine"}
    """
    fiducials = np.asarray(fiducials, dtype=float)
    targets = np.asarray(targets, dtype=float).reshape(-1, 3)
    if model == "affine":
        design = np.column_stack([fiducials, np.ones(len(fiducials))])
        homogeneous = np.column_stack([targets, np.ones(len(targets))])
        leverage = np.einsum("ij,jk,ik->i", homogeneous, np.linalg.pinv(design.T @ design), homogeneous)
        return fle * np.sqrt(leverage)
    centre = fiducials.mean(axis=0)
    _, axes = np.linalg.eigh((fiducials - centre).T @ (fiducials - centre))

    def squared_axis_distances(points):  # (P, 3): squared distance of each point from each axis
        offsets = points - centre
        return np.sum(offsets**2, axis=1, keepdims=True) - (offsets @ axes) ** 2

    f2 = squared_axis_distances(fiducials).mean(axis=0)
    d2 = squared_axis_distances(targets)
    tre2 = fle**2 * (1.0 + np.sum(d2 / f2, axis=1) / 3.0) / len(fiducials)
    if model == "similarity":
        # the least-squares scale has variance sigma^2 / sum|f - c|^2 (sigma^2 = FLE^2 / 3 per
        # axis) and moves a target by its distance from the centroid times that error
        tre2 += fle**2 / 3.0 * np.sum((targets - centre) ** 2, axis=1) / np.sum((fiducials - centre) ** 2)
    return np.sqrt(tre2)


def decompose(matrix) -> dict:
    """Rotation, scales and shear of a 4 x 4 transform (acting on ``(x, y, z)`` mm).

    ``principal_scales`` are the singular values (polar decomposition ``A = U P``); ``scales``
    and ``shear`` come from ``A = R @ diag(scales) @ (I + S)`` with ``S`` strictly upper
    triangular (QR).  ``rotation`` is the nearest rotation (the orthogonal polar factor, with
    its sign flipped when ``reflection`` is true).
    """
    from scipy.linalg import polar, qr
    from scipy.spatial.transform import Rotation

    linear = np.asarray(matrix, dtype=float)[:3, :3]
    orthogonal, _ = polar(linear)
    determinant = float(np.linalg.det(linear))
    rotation = orthogonal * np.sign(determinant) if determinant else orthogonal
    q, upper = qr(linear)
    upper = np.diag(np.sign(np.diag(upper))) @ upper
    scales = np.diag(upper)
    unit_upper = upper / scales[:, None]
    as_rotation = Rotation.from_matrix(rotation)
    return {
        "rotation": rotation.tolist(),
        "rotation_angle_deg": float(np.degrees(np.linalg.norm(as_rotation.as_rotvec()))),
        "rotation_euler_xyz_deg": as_rotation.as_euler("xyz", degrees=True).tolist(),
        "translation": np.asarray(matrix, dtype=float)[:3, 3].tolist(),
        "scales": scales.tolist(),
        "principal_scales": np.linalg.svd(linear, compute_uv=False).tolist(),
        "shear": {"xy": float(unit_upper[0, 1]), "xz": float(unit_upper[0, 2]), "yz": float(unit_upper[1, 2])},
        "determinant": determinant,
        "reflection": determinant < 0,
    }


def _plausibility_warnings(decomposition: dict, *, plausible_scale, max_shear) -> list[str]:
    warnings = []
    low, high = plausible_scale
    scales = decomposition["principal_scales"]
    if min(scales) < low or max(scales) > high:
        warnings.append(f"implausible scale: principal scales {', '.join(f'{s:.3f}' for s in scales)} outside [{low}, {high}]")
    shear = max(abs(value) for value in decomposition["shear"].values())
    if shear > max_shear:
        warnings.append(f"implausible shear: {shear:.3f} > {max_shear}")
    if decomposition["reflection"]:
        warnings.append("the transform is a reflection (determinant < 0): check the LPS/RAS convention of the landmark files")
    return warnings


def _mirrored_warning(moving: np.ndarray, fixed: np.ndarray, model: str) -> list[str]:
    """Rigid/similarity fits never reflect; say so when a mirror image would fit much better."""
    if model == "affine" or _is_degenerate(moving, model):
        return []
    mirror = np.diag([-1.0, 1.0, 1.0, 1.0])
    proper = np.sum(residuals(fit_transform(moving, fixed, model=model), moving, fixed) ** 2)
    mirrored = np.sum(residuals(fit_transform(moving @ mirror[:3, :3], fixed, model=model) @ mirror, moving, fixed) ** 2)
    if mirrored < 0.25 * proper:
        return ["a reflection fits the landmarks far better than any rotation: are the files in different LPS/RAS conventions?"]
    return []


def _outside_hull(fiducials: np.ndarray, targets: np.ndarray) -> np.ndarray:
    from scipy.spatial import Delaunay, QhullError

    try:
        return Delaunay(fiducials).find_simplex(targets) < 0
    except QhullError:  # a flat landmark set has no interior
        return np.ones(len(targets), dtype=bool)


# ----------------------------------------------------------------------------------------------
# the whole match
# ----------------------------------------------------------------------------------------------
@dataclass
class MatchResult:
    """Outcome of :func:`match_landmarks`; every point and distance is physical mm."""

    matrix: np.ndarray
    model: str
    labels: tuple[str, ...]
    inliers: tuple[str, ...]
    outliers: tuple[str, ...]
    residuals: dict
    fre: float
    loo: dict
    loo_rms: float
    decomposition: dict
    ransac: dict
    models: dict = field(default_factory=dict)
    targets: list = field(default_factory=list)
    warnings: list = field(default_factory=list)

    def to_json(self, **extra) -> dict:
        """The ``workbench.transform/1`` document (``matrix`` maps moving -> fixed)."""
        return _json_safe({
            "format": FORMAT,
            "frame": FRAME,
            **extra,
            "matrix": np.asarray(self.matrix).tolist(),
            "model": self.model,
            "landmarks": len(self.labels),
            "inliers": list(self.inliers),
            "outliers": list(self.outliers),
            "residuals_mm": self.residuals,
            "fre_mm": self.fre,
            "loo_tre_mm": {"rms": self.loo_rms, "per_landmark": self.loo},
            "models_loo_rms_mm": self.models,
            "ransac": self.ransac,
            "decomposition": self.decomposition,
            "targets": self.targets,
            "warnings": list(self.warnings),
        })


def _json_safe(value):
    """Plain JSON types, NaN as ``null`` (strict JSON has no NaN)."""
    if isinstance(value, dict):
        return {key: _json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(item) for item in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def match_landmarks(
    fixed: Landmarks,
    moving: Landmarks,
    *,
    model: str = "auto",
    ransac: bool = True,
    ransac_threshold: float | None = None,
    targets: Landmarks | None = None,
    plausible_scale: tuple[float, float] = (0.8, 1.25),
    max_shear: float = 0.1,
    seed: int = 0,
    outlier_alpha: float = 0.01,
) -> MatchResult:
    """Fit the transform taking ``moving`` landmarks onto ``fixed`` ones, with a full report.

    Parameters
    ----------
    fixed, moving : Landmarks
        Physical ``(x, y, z)`` mm (ITK/LPS) in each modality, paired by label.
    model : {"auto", "rigid", "similarity", "affine"}
        ``auto`` keeps the model with the least leave-one-out error (a simpler one wins
        within 2 %), computed on the inliers of the most general model the landmarks allow.
    ransac : bool
        Reject outliers (reported, never dropped silently): LMedS, then a leverage-aware test
        of each landmark's prediction error (see :func:`robust_inliers`).  The test needs
        enough landmarks that the fit without one keeps three residual degrees of freedom
        (affine 6, similarity 5, rigid 4); with fewer a warning says it was skipped.  A
        landmark is never dropped if the rest would be ill-conditioned for the model.
    ransac_threshold : float, optional
        Inlier residual limit in mm (plain RANSAC, needs three landmarks more than the
        model's minimum); by default the leverage-aware test decides.
    targets : Landmarks, optional
        Points of interest in the *moving* frame, ``(x, y, z)`` mm: their mapped positions and
        predicted target errors are reported, with a warning for those outside the landmark hull.
    plausible_scale, max_shear
        Principal scales and shear beyond these raise a warning.
    seed : int
        Seed of the robust sampling (results are deterministic).
    outlier_alpha : float
        Chance, in (0, 0.5], that the outlier test flags at least one landmark of a set
        without outliers (the family-wise false-alarm level).

    Returns
    -------
    MatchResult
        ``matrix`` (4 x 4, moving -> fixed) and the report.

    Raises
    ------
    WorkbenchError
        Too few common landmarks for the model, or a degenerate configuration.
    """
    if model != "auto":
        _check_model(model)
    check_outlier_alpha(outlier_alpha)
    pairs = pair_landmarks(fixed, moving)
    sources = (fixed.source or "fixed", moving.source or "moving")
    where = f"{sources[1]} -> {sources[0]}"
    warnings = list(pairs.warnings)
    candidates = _candidate_models(pairs, model, sources, warnings)
    robust_model = candidates[-1]  # the most general feasible model finds the outliers
    inliers, ransac_report = _split_outliers(pairs, robust_model, ransac, ransac_threshold, seed, warnings, outlier_alpha)
    if inliers.sum() < MODELS[candidates[0]][0]:
        raise WorkbenchError(f"only {int(inliers.sum())} landmarks agree with each other; too few for a fit", source=where)
    moving_in, fixed_in = pairs.moving[inliers], pairs.fixed[inliers]
    loo_by_model = {name: leave_one_out(moving_in, fixed_in, model=name) for name in candidates}
    models = {name: _rms(errors) for name, errors in loo_by_model.items()}
    chosen = _choose(models) if model == "auto" else model
    if model == "auto" and not np.isfinite(models[chosen]):
        warnings.append(f"too few landmarks to compare models by leave-one-out error; {chosen} chosen")
    try:
        matrix = fit_transform(moving_in, fixed_in, model=chosen)
    except WorkbenchError as exc:  # the inliers alone can be degenerate: say which files
        raise WorkbenchError(f"inlier landmarks: {exc}", source=where) from None
    error = residuals(matrix, pairs.moving, pairs.fixed)
    fre = _rms(error[inliers])
    decomposition = decompose(matrix)
    warnings += _plausibility_warnings(decomposition, plausible_scale=plausible_scale, max_shear=max_shear)
    warnings += _mirrored_warning(moving_in, fixed_in, chosen)
    thin = _set_conditioning(moving_in, fixed_in, np.ones(len(moving_in), dtype=bool), chosen)
    if thin < _ILL_CONDITIONED:
        shape = "coplanar" if chosen == "affine" else "collinear"
        warnings.append(
            f"the landmarks are nearly {shape} (thinnest spread {thin:.3f} of the widest): {_article(chosen)} fit is "
            "ill-conditioned and far less accurate away from that "
            f"{'plane' if chosen == 'affine' else 'line'}"
        )
    labels = np.asarray(pairs.labels, dtype=object)
    result = MatchResult(
        matrix=matrix,
        model=chosen,
        labels=pairs.labels,
        inliers=tuple(labels[inliers]),
        outliers=tuple(labels[~inliers]),
        residuals={label: float(e) for label, e in zip(pairs.labels, error)},
        fre=fre,
        loo={label: _finite_or_none(e) for label, e in zip(labels[inliers], loo_by_model[chosen])},
        loo_rms=models[chosen],
        decomposition=decomposition,
        ransac=ransac_report,
        models=models if model == "auto" else {},
        warnings=warnings,
    )
    if targets is not None and len(targets):
        result.targets = _target_report(result, moving_in, targets, warnings)
    return result


#: the range of the outlier test's false-alarm level
OUTLIER_ALPHA_RANGE = (ranges.OUTLIER_ALPHA.low, ranges.OUTLIER_ALPHA.high)


def check_outlier_alpha(alpha) -> float:
    """``alpha`` as a float if it is a false-alarm level in (0, 0.5], else a :class:`WorkbenchError`."""
    return ranges.OUTLIER_ALPHA.check(alpha, name="--outlier-alpha")


def with_matrix(result: MatchResult, matrix, fixed: Landmarks, moving: Landmarks) -> MatchResult:
    """The report of ``result`` for another moving -> fixed ``matrix`` (e.g. an intensity
    refinement): residuals, FRE, decomposition and mapped targets are recomputed; the
    leave-one-out errors and predicted target errors stay those of the landmark fit."""
    from dataclasses import replace

    pairs = pair_landmarks(fixed, moving)
    matrix = np.asarray(matrix, dtype=float)
    error = residuals(matrix, pairs.moving, pairs.fixed)
    inliers = np.isin(np.asarray(pairs.labels, dtype=object), list(result.inliers))
    targets = [target | {"fixed": apply_matrix(matrix, target["moving"]).tolist()} for target in result.targets]
    return replace(
        result,
        matrix=matrix,
        residuals={label: float(e) for label, e in zip(pairs.labels, error)},
        fre=_rms(error[inliers]),
        decomposition=decompose(matrix),
        targets=targets,
    )


def _finite_or_none(value: float):
    return float(value) if np.isfinite(value) else None


def _candidate_models(pairs: Pairs, model: str, sources: tuple[str, str], warnings: list) -> list[str]:
    """The models the common landmarks determine (simplest first); an error if none.  Both
    sets are checked: flat fixed landmarks would give a singular transform."""
    count = len(pairs.labels)
    names = list(MODELS) if model == "auto" else [model]
    where = f"{sources[1]} -> {sources[0]}"
    enough = [name for name in names if count >= MODELS[name][0]]
    if not enough:
        needed = min(MODELS[name][0] for name in names)
        raise WorkbenchError(
            f"only {count} common landmark(s) ({', '.join(pairs.labels) or 'none'}); the {'rigid' if model == 'auto' else model} model needs at least {needed}",
            source=where,
        )
    feasible = [name for name in enough if not (_is_degenerate(pairs.moving, name) or _is_degenerate(pairs.fixed, name))]
    if not feasible:
        flat_points, flat = (pairs.fixed, sources[0]) if _is_degenerate(pairs.fixed, enough[0]) else (pairs.moving, sources[1])
        models = " or ".join(enough)
        raise WorkbenchError(
            f"the {count} common landmarks are {configuration_name(flat_points)}; {_article(models)} transform is undetermined",
            source=flat,
        )
    if model == "auto" and "affine" not in feasible:
        warnings.append("affine not considered: fewer than 4 common landmarks or they are coplanar")
    # rank leave-one-out only where the rest still determines the model
    if model == "auto":
        feasible = [name for name in feasible if count - 1 >= MODELS[name][0]] or feasible[:1]
    return feasible


def _split_outliers(pairs: Pairs, model: str, ransac: bool, threshold, seed: int, warnings: list, alpha: float = 0.01):
    count = len(pairs.labels)
    everyone = np.ones(count, dtype=bool)
    if not ransac:
        return everyone, {"enabled": False}
    size, parameters = MODELS[model]
    # the test needs the fit without any one landmark to keep _MIN_TEST_DOF residual dof
    testable = next(n for n in itertools.count(size) if 3 * (n - 1) - parameters >= _MIN_TEST_DOF)
    needed = size + 3 if threshold is not None else testable
    if count < needed:
        warnings.append(f"outlier rejection skipped: {count} landmarks, {_article(model)} fit needs {needed} for it")
        return everyone, {"enabled": False, "reason": "too few landmarks"}
    if threshold is not None:
        ranges.DISTANCE_MM.check(threshold, name="--ransac-threshold")
    inliers, limit, test, kept = _robust_split(pairs.moving, pairs.fixed, model=model, threshold=threshold, max_trials=2000, seed=seed, alpha=alpha)
    labels = pairs.labels
    outliers = [label for label, keep in zip(labels, inliers) if not keep]
    report = {"enabled": True, "model": model, "threshold_mm": limit, "threshold": "given" if threshold is not None else "estimated"}
    if test is None:
        if outliers:
            warnings.append(f"{len(outliers)} outlier landmark(s) left out of the fit (residual > {limit:.2f} mm): {', '.join(outliers)}")
        return inliers, report
    level = f"{alpha:.3g}"
    if outliers:
        listed = ", ".join(f"{labels[i]} (p = {test.p_value[i]:.2g})" for i in np.flatnonzero(~inliers))
        warnings.append(
            f"{len(outliers)} outlier landmark(s) left out of the fit (leverage-adjusted prediction error, "
            f"false-alarm level {level} for the whole set): {listed}"
        )
    if kept:
        listed = ", ".join(f"{labels[i]} (p = {test.p_value[i]:.2g})" for i in kept)
        warnings.append(
            f"landmark(s) inconsistent with the others kept in the fit because without them the rest would be "
            f"ill-conditioned for {_article(model)} fit (nearly {'coplanar' if model == 'affine' else 'collinear'}): {listed}"
        )
    report |= {
        "test": "leverage-adjusted prediction error, F(3, dof), Bonferroni over the landmarks",
        "alpha": float(alpha),
        "p_values": {label: float(p) for label, p in zip(labels, test.p_value)},
        "kept_ill_conditioned": [labels[i] for i in kept],
    }
    return inliers, report


def _choose(models: dict) -> str:
    """The simplest model within ``_SIMPLER_WINS`` of the least leave-one-out error (the
    simplest of all when none could be left out)."""
    finite = {name: value for name, value in models.items() if np.isfinite(value)}
    if not finite:
        return next(iter(models))
    best = min(finite.values())
    return next(name for name, value in finite.items() if value <= best * _SIMPLER_WINS)


def _target_report(result: MatchResult, moving_in: np.ndarray, targets: Landmarks, warnings: list) -> list[dict]:
    fixed_fiducials = apply_matrix(result.matrix, moving_in)
    fixed_targets = apply_matrix(result.matrix, targets.points)
    fle = fle_from_fre(result.fre, len(moving_in), model=result.model)
    predicted = predicted_tre(fixed_fiducials, fixed_targets, fle=fle, model=result.model)
    outside = _outside_hull(moving_in, targets.points)
    if outside.any():
        names = [label for label, out in zip(targets.labels, outside) if out]
        warnings.append(f"{len(names)} target(s) outside the landmark hull (extrapolated, less reliable): {', '.join(names)}")
    return [
        {"label": label, "moving": m.tolist(), "fixed": f.tolist(), "predicted_tre_mm": _finite_or_none(p), "inside_hull": not out}
        for label, m, f, p, out in zip(targets.labels, targets.points, fixed_targets, predicted, outside)
    ]


# ----------------------------------------------------------------------------------------------
# transform documents
# ----------------------------------------------------------------------------------------------
def read_transform(path: str | Path) -> np.ndarray:
    """The 4 x 4 ``matrix`` (moving -> fixed, ``(x, y, z)`` mm) of a ``workbench.transform/1``
    document; any other ``format`` tag, or none, is refused (the matrix could mean anything)."""
    from workbench.io import read_json

    document = read_json(path)
    if not isinstance(document, dict):
        raise WorkbenchError(f"not a transform document (expected a JSON object with \"format\": \"{FORMAT}\")", source=path)
    if "format" not in document:
        raise WorkbenchError(f"no 'format' tag; a transform document has \"format\": \"{FORMAT}\"", source=path)
    if document["format"] != FORMAT:
        raise WorkbenchError(f"'format' is {_quoted(document['format'])}, expected {FORMAT!r}", source=path)
    try:
        matrix = np.asarray(document["matrix"], dtype=float)
    except KeyError:
        raise WorkbenchError("no 'matrix' in the transform document", source=path) from None
    except (TypeError, ValueError):
        raise WorkbenchError("'matrix' is not a 4 x 4 array of numbers", source=path) from None
    if matrix.shape != (4, 4) or not np.isfinite(matrix).all():
        raise WorkbenchError("'matrix' must be a finite 4 x 4 array", source=path)
    if not np.allclose(matrix[3], [0, 0, 0, 1]):
        found = " ".join(f"{v:g}" for v in matrix[3].tolist())
        raise WorkbenchError(f"'matrix' is not an affine transform: its last row is {found}, it must be 0 0 0 1", source=path)
    singular = np.linalg.svd(matrix[:3, :3], compute_uv=False)
    if singular[-1] <= 1e-12 * max(singular[0], 1e-300):
        raise WorkbenchError(
            f"'matrix' is singular (determinant {float(np.linalg.det(matrix[:3, :3])):.3g}): it collapses space onto a "
            "plane, line or point and cannot be applied or inverted",
            source=path,
        )
    return matrix


def _quoted(value) -> str:
    """A JSON value as a user would write it (no Python reprs in messages)."""
    import json

    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."
