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


def gui_unavailable() -> str | None:
    """Why the GUI tests cannot run here (``None`` when they can): they need napari, PyQt6
    and a display (``scripts/test`` runs pytest under ``xvfb-run -a``)."""
    import importlib.util
    import os
    import sys

    missing = [name for name in ("napari", "PyQt6", "pytestqt") if importlib.util.find_spec(name) is None]
    if missing:
        return f"GUI tests need {', '.join(missing)} (pip install -e '.[test]')"
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "GUI tests need a display: run pytest under xvfb-run -a (as scripts/test does)"
    return None


def wait_idle(qtbot, widget, timeout=30000):
    """Wait until the widget's background fit has finished and been applied."""
    qtbot.waitUntil(lambda: widget.worker is None, timeout=timeout)
