"""Accuracy of fitted contours against ground truth (boundary distance in pixels)."""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from workbench.contours import ContourDocument, boundary_distances
from workbench.errors import WorkbenchError


def match_contours(fitted: ContourDocument, truth: ContourDocument, *, source=None):
    """Pair each fitted contour with the truth contour of the same label and slice whose
    centroid is nearest; yields ``(label, fitted_points, truth_points)``."""
    index = defaultdict(list)
    for contour in truth.contours:
        index[(contour.label, contour.slice)].append(contour.array())
    pairs = []
    for contour in fitted.contours:
        candidates = index.get((contour.label, contour.slice))
        if not candidates:
            raise WorkbenchError(f"no ground truth for {contour.label!r} on slice {contour.slice}", source=source)
        points = contour.array()
        centre = points.mean(axis=0)
        best = min(candidates, key=lambda c: np.linalg.norm(c.mean(axis=0) - centre))
        pairs.append((contour.label, points, best))
    return pairs


def accuracy_table(pairs) -> dict:
    """Per label: number of contours and median / p90 / max symmetric boundary distance (px)."""
    pooled = defaultdict(list)
    for label, points, truth in pairs:
        pooled[label].append(boundary_distances(points, truth))
    table = {}
    for label, chunks in pooled.items():
        d = np.concatenate(chunks)
        table[label] = {
            "contours": len(chunks),
            "median": round(float(np.median(d)), 4),
            "p90": round(float(np.percentile(d, 90)), 4),
            "max": round(float(d.max()), 4),
        }
    return table
