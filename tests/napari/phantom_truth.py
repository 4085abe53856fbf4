"""Phantom ground truth shared by the labelling tests (no Qt)."""

import numpy as np

from workbench.contours import boundary_distances


def phantom_contour(phantom, kind: str, label: str, slice_index: int, *, modality: str = "ct") -> np.ndarray:
    """The (row, col) points of the phantom's ``kind`` ("rough" or "truth") contour."""
    document = getattr(phantom, kind)[modality]
    matches = [c for c in document["contours"] if c["label"] == label and c["slice"] == slice_index]
    assert len(matches) == 1, f"expected one {label} contour on slice {slice_index}, found {len(matches)}"
    return np.asarray(matches[0]["points"], dtype=float)


def distance_to_truth(phantom, points, label: str, slice_index: int, *, modality: str = "ct") -> tuple[float, float]:
    """(median, p90) symmetric boundary distance in px to the phantom's true contour."""
    d = boundary_distances(np.asarray(points), phantom_contour(phantom, "truth", label, slice_index, modality=modality))
    return float(np.median(d)), float(np.percentile(d, 90))
