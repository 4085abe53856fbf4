"""Issue 11, item 5: presets in physical units.  The same phantom slice resampled 2x (spacing
halved) is fitted with the same presets and gives the same contour in mm; lengths convert with
the pixel size (finer: physical; coarser than the reference pixel: the reference pixel counts).

Conventions: images ``(row, col)``; a ``(row, col)`` point of the original slice is
``2 (row, col) + 0.5`` on the 2x slice (pixel centres at integers, ``cv2.resize`` alignment).
"""

import numpy as np
import pytest

from workbench.contours import boundary_distances, parse_document
from workbench.segmentation.metrics import match_contours
from workbench.segmentation.snake import LENGTH_KEYS, REFERENCE_PIXEL_MM, fit, resolve_parameters


def upsampled(image):
    import cv2

    return cv2.resize(np.ascontiguousarray(image, dtype=np.float32), None, fx=2, fy=2, interpolation=cv2.INTER_LINEAR)


def test_lengths_convert_with_the_pixel_size_and_keep_reference_pixels_on_coarser_images():
    params = resolve_parameters("skin")
    reference = params.in_pixels(None)
    assert reference.capture_range == params.capture_range / REFERENCE_PIXEL_MM
    finer = params.in_pixels(REFERENCE_PIXEL_MM / 2)
    for name in LENGTH_KEYS:
        assert getattr(finer, name) == pytest.approx(2 * getattr(reference, name))
    assert (finer.elasticity, finer.rigidity) == (reference.elasticity, reference.rigidity)  # per point: unchanged
    assert finer.scale == pytest.approx(2.0) and finer.leash_reach == pytest.approx(2 * reference.leash_reach)
    coarser = params.in_pixels(2 * REFERENCE_PIXEL_MM)
    assert coarser == reference  # no fewer pixels than at the reference pixel
    assert finer.in_pixels(0.1) is finer  # converted once


@pytest.mark.parametrize("label", ["skin", "radius", "ulna", "flexors"])
def test_a_slice_resampled_2x_gives_the_same_contour_in_mm_with_the_same_preset(phantom, label):
    rough = parse_document(phantom.rough["ct"])
    truth = parse_document(phantom.truth["ct"])
    pixel = phantom.ct.spacing[1]
    assert pixel == REFERENCE_PIXEL_MM  # the 2x slice is finer than the reference: lengths are physical there
    pairs = match_contours(rough, truth)
    checked = 0
    for contour, (name, polygon, gt) in zip(rough.contours, pairs):
        if name != label or contour.slice not in (4, 11):
            continue
        image = phantom.ct.array[contour.slice]
        original = fit(image, polygon, preset=contour.preset, spacing=pixel)
        fine = fit(upsampled(image), 2 * polygon + 0.5, preset=contour.preset, spacing=pixel / 2)
        back = (fine.points - 0.5) / 2
        # the same contour in mm (a muscle alone on a slice, without the septum filter of
        # workbench segment, is ill-posed where it meets the other group: there only its
        # accuracy is compared, below) ...
        apart = boundary_distances(back, original.points) * pixel
        assert np.median(apart) <= 0.05, (label, contour.slice, np.median(apart))
        if label != "flexors":
            assert np.percentile(apart, 90) <= 0.15, (label, contour.slice, np.percentile(apart, 90))
        # ... and as close to the ground truth (mm)
        d_original, d_fine = (boundary_distances(p, gt) * pixel for p in (original.points, back))
        assert np.median(d_fine) <= np.median(d_original) + 0.03, (np.median(d_fine), np.median(d_original))
        assert np.percentile(d_fine, 90) <= np.percentile(d_original, 90) + 0.1, (np.percentile(d_fine, 90), np.percentile(d_original, 90))
        assert fine.verdict == original.verdict == "fitted"
        # point spacing is a length too: as many points, twice as many pixels apart
        assert 0.9 < len(fine.points) / len(original.points) < 1.1
        checked += 1
    assert checked == 2
