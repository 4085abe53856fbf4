"""Intensity refinement of a landmark transform: Mattes mutual information (SimpleITK).

The landmark fit is the start; SimpleITK's multi-resolution registration refines it on the
two volumes (colour is reduced to luminance), with the same model (rigid, similarity or
affine).  Landmarks held out of the fit judge the result: the refinement is accepted only if
their error does not grow by more than a tolerance.  All points are physical ``(x, y, z)`` mm;
matrices are 4 x 4 moving -> fixed, while SimpleITK's transforms map fixed -> moving, so the
two are inverses of each other.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from workbench import ranges
from workbench.errors import WorkbenchError
from workbench.registration.matching import MODELS, Landmarks, apply_matrix, fit_transform, match_landmarks, pair_landmarks, with_matrix
from workbench.registration.transforms import corner_points
from workbench.volume import Volume, check_not_constant


@dataclass
class Refinement:
    """Outcome of :func:`refine_mutual_information` (distances in mm, angles in degrees)."""

    matrix: np.ndarray  # the refined transform if accepted, else the initial one
    refined: np.ndarray
    accepted: bool
    reason: str
    metric_initial: float
    metric_final: float
    held_out_rms_initial: float
    held_out_rms_final: float
    tolerance_mm: float
    moved: dict = field(default_factory=dict)
    optimizer: str = ""

    def to_json(self) -> dict:
        return {
            "method": "mattes_mutual_information",
            "accepted": self.accepted,
            "reason": self.reason,
            "refined_matrix": np.asarray(self.refined).tolist(),
            "metric_initial": self.metric_initial,
            "metric_final": self.metric_final,
            "held_out_rms_mm": {"initial": self.held_out_rms_initial, "refined": self.held_out_rms_final},
            "tolerance_mm": self.tolerance_mm,
            "moved": self.moved,
            "optimizer": self.optimizer,
        }


def _grey_float(volume: Volume):
    from workbench.io import to_sitk
    from workbench.segmentation.preprocess import to_grey

    return to_sitk(to_grey(volume))


def _sitk_transform(matrix: np.ndarray, model: str, centre):
    """SimpleITK transform (fixed -> moving) equal to the inverse of ``matrix``, centred at
    ``centre`` (x, y, z mm) so that rotations and translations are well scaled."""
    import SimpleITK as sitk

    inverse = np.linalg.inv(matrix)
    linear, offset = inverse[:3, :3], inverse[:3, 3]
    transform = {"rigid": sitk.Euler3DTransform, "similarity": sitk.Similarity3DTransform}.get(model, lambda: sitk.AffineTransform(3))()
    transform.SetCenter([float(c) for c in centre])
    if model != "affine":
        # the landmark fit is an exact rotation (times a scale); re-orthonormalise the rounding
        u, s, vt = np.linalg.svd(linear)
        linear = (u @ vt) * (s.mean() if model == "similarity" else 1.0)
    transform.SetMatrix(linear.ravel().tolist())
    # y = L (x - c) + c + t  ==  L x + offset
    transform.SetTranslation((offset - np.asarray(centre) + linear @ np.asarray(centre)).tolist())
    return transform


def matrix_from_sitk(transform) -> np.ndarray:
    """4 x 4 moving -> fixed matrix of a (fixed -> moving) SimpleITK matrix-offset transform
    (Euler3D, Similarity3D, Affine, or a composite holding one)."""
    import SimpleITK as sitk

    if transform.GetName() == "CompositeTransform":
        transform = sitk.CompositeTransform(transform).GetNthTransform(0)
    transform = transform.Downcast()  # the concrete class has GetMatrix/GetCenter
    linear = np.asarray(transform.GetMatrix()).reshape(3, 3)
    centre = np.asarray(transform.GetCenter())
    inverse = np.eye(4)
    inverse[:3, :3] = linear
    inverse[:3, 3] = np.asarray(transform.GetTranslation()) + centre - linear @ centre
    return np.linalg.inv(inverse)


def describe_change(before, after, *, region) -> dict:
    """What moved between two moving -> fixed transforms, over ``region`` ((N, 3) physical
    (x, y, z) mm points, e.g. the fixed volume's corners): displacement of the moving points
    that ``before`` sends there, rotation angle and scale change."""
    from workbench.registration.matching import decompose

    region = np.asarray(region, dtype=float)
    sources = apply_matrix(np.linalg.inv(before), region)
    shift = np.linalg.norm(apply_matrix(after, sources) - region, axis=1)
    delta = after @ np.linalg.inv(before)
    change = decompose(delta)
    return {
        "max_displacement_mm": float(shift.max()),
        "mean_displacement_mm": float(shift.mean()),
        "centre_translation_mm": (apply_matrix(delta, region.mean(axis=0)) - region.mean(axis=0)).tolist(),
        "rotation_deg": change["rotation_angle_deg"],
        "principal_scale_change": [s - 1.0 for s in change["principal_scales"]],
    }


def _itk_call(function, *args):
    """``function(*args)`` with ITK's multi-line exception as one line (its last)."""
    try:
        return function(*args)
    except RuntimeError as exc:
        raise WorkbenchError(f"mutual-information registration failed ({str(exc).strip().splitlines()[-1]})") from None


def refine_mutual_information(
    fixed_image: Volume,
    moving_image: Volume,
    initial,
    *,
    model: str = "affine",
    held_out_fixed=None,
    held_out_moving=None,
    tolerance_mm: float = 0.5,
    shrink_factors=(4, 2, 1),
    smoothing_mm=(2.0, 1.0, 0.0),
    bins: int = 32,
    sampling: float = 0.2,
    iterations: int = 100,
    seed: int = 0,
) -> Refinement:
    """Refine ``initial`` (4 x 4, moving -> fixed ``(x, y, z)`` mm) by Mattes mutual information.

    Parameters
    ----------
    fixed_image, moving_image : Volume
        The two modalities with their physical geometry; colour is reduced to luminance.
    initial : (4, 4) array_like
        The landmark transform, moving -> fixed.
    model : {"rigid", "similarity", "affine"}
        Transform family optimised (as SimpleITK Euler3D, Similarity3D or Affine).
    held_out_fixed, held_out_moving : (K, 3) array_like, optional
        Landmark pairs *not* used for ``initial``, physical ``(x, y, z)`` mm.  Without them
        the refinement is never accepted (nothing independent can vouch for it).
    tolerance_mm : float
        Accept if the held-out RMS error grows by at most this much.
    shrink_factors, smoothing_mm
        The resolution pyramid: shrink factor and Gaussian sigma (mm) per level.
    bins, sampling, iterations, seed
        Histogram bins, fraction of fixed voxels sampled (random, seeded), gradient-descent
        iterations per level (conjugate gradients with line search).
    """
    import SimpleITK as sitk

    if model not in MODELS:
        raise WorkbenchError(f"unknown model {model!r} for refinement")
    initial = np.asarray(initial, dtype=float)
    fixed, moving = _grey_float(fixed_image), _grey_float(moving_image)
    centre = corner_points(fixed_image).mean(axis=0)
    method = sitk.ImageRegistrationMethod()
    method.SetMetricAsMattesMutualInformation(numberOfHistogramBins=bins)
    method.SetMetricSamplingStrategy(method.RANDOM)
    method.SetMetricSamplingPercentage(sampling, seed)
    method.SetInterpolator(sitk.sitkLinear)
    # conjugate gradients with a line search, steps capped at 0.5 mm (scales from physical
    # shift): on the phantom and on blob volumes this converged closest to the truth of the
    # v4 optimizers tried; plain regular-step descent wanders along the limb's weak z axis
    method.SetOptimizerAsConjugateGradientLineSearch(
        learningRate=1.0, numberOfIterations=iterations, convergenceMinimumValue=1e-6, convergenceWindowSize=10,
        lineSearchLowerLimit=0.0, lineSearchUpperLimit=2.0, lineSearchEpsilon=0.01, lineSearchMaximumIterations=20,
        estimateLearningRate=method.EachIteration, maximumStepSizeInPhysicalUnits=0.5,
    )
    method.SetOptimizerScalesFromPhysicalShift()
    method.SetShrinkFactorsPerLevel(list(shrink_factors))
    method.SetSmoothingSigmasPerLevel(list(smoothing_mm))
    method.SmoothingSigmasAreSpecifiedInPhysicalUnitsOn()
    method.SetInitialTransform(_sitk_transform(initial, model, centre), inPlace=False)
    metric_initial = _itk_call(method.MetricEvaluate, fixed, moving)
    refined = matrix_from_sitk(_itk_call(method.Execute, fixed, moving))
    method.SetInitialTransform(_sitk_transform(refined, model, centre), inPlace=False)
    metric_final = _itk_call(method.MetricEvaluate, fixed, moving)
    before, after = _held_out_rms(initial, held_out_fixed, held_out_moving), _held_out_rms(refined, held_out_fixed, held_out_moving)
    accepted, reason = _verdict(before, after, tolerance_mm, metric_initial, metric_final)
    return Refinement(
        matrix=refined if accepted else initial,
        refined=refined,
        accepted=accepted,
        reason=reason,
        metric_initial=float(metric_initial),
        metric_final=float(metric_final),
        held_out_rms_initial=before,
        held_out_rms_final=after,
        tolerance_mm=float(tolerance_mm),
        moved=describe_change(initial, refined, region=corner_points(fixed_image)),
        optimizer=method.GetOptimizerStopConditionDescription(),
    )


def _held_out_rms(matrix, fixed_points, moving_points) -> float:
    if fixed_points is None or len(fixed_points) == 0:
        return float("nan")
    error = apply_matrix(matrix, moving_points) - np.asarray(fixed_points, dtype=float)
    return float(np.sqrt(np.mean(np.sum(error**2, axis=1))))


def _verdict(before: float, after: float, tolerance: float, metric_before: float, metric_after: float):
    if not np.isfinite(before):
        return False, "no held-out landmarks to check the refinement against"
    if metric_after > metric_before:  # SimpleITK's Mattes metric is negated MI: lower is better
        return False, f"mutual information did not improve ({metric_before:.4f} -> {metric_after:.4f})"
    if after > before + tolerance:
        return False, f"held-out landmark error grew from {before:.3f} to {after:.3f} mm (tolerance {tolerance:.3f} mm)"
    return True, f"held-out landmark error {before:.3f} -> {after:.3f} mm (tolerance {tolerance:.3f} mm)"


def check_holdout(fraction) -> float:
    """``fraction`` as a float if it is a held-out fraction in [0, 1), else a :class:`WorkbenchError`."""
    return ranges.HOLDOUT.check(fraction, name="--holdout")


def split_holdout(labels, *, fraction: float, keep: int, seed: int = 0) -> tuple[list[str], list[str]]:
    """Split ``labels`` into (fit, held out): a seeded random ``fraction`` held out, at least
    one, while keeping at least ``keep`` for the fit (none held out if that is impossible)."""
    fraction = check_holdout(fraction)
    labels = list(labels)
    count = min(max(1, int(round(fraction * len(labels)))), len(labels) - keep)
    if count <= 0 or fraction <= 0:
        return labels, []
    order = np.random.default_rng(seed).permutation(len(labels))
    held = {labels[i] for i in order[:count]}
    return [label for label in labels if label not in held], [label for label in labels if label in held]


#: why a constant image is refused for intensity refinement
REFINING_NEEDS = "mutual information needs contrast to refine the match"


def match_and_refine(
    fixed: Landmarks,
    moving: Landmarks,
    fixed_image: Volume,
    moving_image: Volume,
    *,
    holdout: float = 0.25,
    tolerance_mm: float | None = None,
    **options,
):
    """Landmark match, then mutual-information refinement checked on held-out landmarks.

    The inliers of :func:`workbench.registration.matching.match_landmarks` are split: the fit set
    initialises the refinement, the held-out set judges it (tolerance: the landmark fit's
    leave-one-out RMS unless given).  If accepted the result's matrix is the refined one;
    otherwise the landmark fit on all inliers stands.  Points are physical ``(x, y, z)`` mm.

    Returns
    -------
    (MatchResult, Refinement)
    """
    check_holdout(holdout)
    for name, image in (("fixed image", fixed_image), ("moving image", moving_image)):
        check_not_constant(image, purpose=REFINING_NEEDS, source=name)
    result = match_landmarks(fixed, moving, **options)
    pairs = pair_landmarks(fixed, moving)
    index = {label: i for i, label in enumerate(pairs.labels)}
    fit, held = split_holdout(result.inliers, fraction=holdout, keep=MODELS[result.model][0] + 1, seed=options.get("seed", 0))
    fit_rows, held_rows = [index[label] for label in fit], [index[label] for label in held]
    try:
        start = fit_transform(pairs.moving[fit_rows], pairs.fixed[fit_rows], model=result.model)
    except WorkbenchError:  # the rest alone is degenerate: nothing can be held out
        start, held_rows = result.matrix, []
    if not held_rows:
        result.warnings.append("intensity refinement not checked: too few inlier landmarks to hold any out")
    tolerance = tolerance_mm if tolerance_mm is not None else max(float(np.nan_to_num(result.loo_rms, nan=0.5)), 0.1)
    refinement = refine_mutual_information(
        fixed_image, moving_image, start, model=result.model,
        held_out_fixed=pairs.fixed[held_rows], held_out_moving=pairs.moving[held_rows], tolerance_mm=tolerance,
        seed=options.get("seed", 0),
    )
    if refinement.accepted:
        result = with_matrix(result, refinement.matrix, fixed, moving)
    else:
        result.warnings.append(f"intensity refinement rejected: {refinement.reason}")
    return result, refinement
