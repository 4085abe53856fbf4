"""Real scanner data: Visible Human male CT, neck (../shared/real_ct; skipped when absent)."""

import numpy as np
import pytest
from skimage import measure

from workbench.contours import boundary_distances, self_intersections
from workbench.io import read_volume
from workbench.synthetic.phantom import rough_polygon
from workbench.segmentation.snake import fit


@pytest.fixture(scope="module")
def volume(real_ct_dir):
    return read_volume(real_ct_dir)


def test_slice_directory_loads(volume):
    assert volume.shape == (80, 512, 512) and volume.array.dtype == np.uint8
    assert volume.spacing == (1.0, 1.0, 1.0)


def iso_contour(image, level, pick):
    """Independent reference boundary: marching squares of the smoothed slice at ``level``."""
    from scipy.ndimage import gaussian_filter

    lines = [c for c in measure.find_contours(gaussian_filter(image.astype(float), 1.0), level) if np.allclose(c[0], c[-1])]
    return pick(lines)


def largest(lines):
    return max(lines, key=lambda c: abs(np.sum(c[:-1, 0] * np.roll(c[:-1, 1], -1) - c[:-1, 1] * np.roll(c[:-1, 0], -1))))


@pytest.mark.parametrize(
    "k",
    # slice 10 (shoulders on the table): p90 1.4 px, 1.9 before the skin rule required the
    # body behind an edge (the pads under the back, which the iso-30 reference partly follows)
    [10, 25, 40, 55, 70],
)
def test_snake_fits_skin(volume, k):
    image = volume.array[k]
    reference = iso_contour(image, 30.0, largest)[:-1]
    start = rough_polygon(reference, np.random.default_rng(k), max_offset=5.0)
    result = fit(image, start, preset="skin")
    d = boundary_distances(result.points, reference)
    before = boundary_distances(start, reference)
    assert len(self_intersections(result.points)) == 0 and result.converged, result.iterations
    assert np.median(d) < 0.6 and np.percentile(d, 90) < 1.5, (np.median(d), np.percentile(d, 90))
    assert np.median(d) < 0.3 * np.median(before)


def test_skin_meets_the_target_on_every_third_slice_from_the_neck_up(volume):
    """Slices 25-79, every third: polygons with a vertex every ~25 px of outline (an
    anatomist's clicks along a neck; the 8-16 vertices above cannot follow the shoulders), up
    to 5 px off.  The issue's target, skin <= 0.5 / 1.0 px, converged, on each slice.  Before
    the skin rule required the body behind an edge, 2 of these 19 fits missed it (slice 76,
    p90 1.14 px; 79, p90 1.61 px, unconverged: the head rest's cloth, a thin bright line beyond
    an air gap, taken as the skin)."""
    misses = []
    for k in range(25, 80, 3):
        image = volume.array[k]
        reference = iso_contour(image, 30.0, largest)[:-1]
        count = int(np.sum(np.linalg.norm(np.diff(reference, axis=0, append=reference[:1]), axis=1)) / 25.0)
        start = rough_polygon(reference, np.random.default_rng(k), max_offset=5.0, vertices=(int(0.8 * count), int(1.2 * count)))
        result = fit(image, start, preset="skin")
        d = boundary_distances(result.points, reference)
        if not (np.median(d) <= 0.5 and np.percentile(d, 90) <= 1.0 and result.converged):
            misses.append((k, round(float(np.median(d)), 2), round(float(np.percentile(d, 90)), 2), result.iterations))
    assert not misses, misses


def test_snake_fits_mandible(volume):
    image = volume.array[40]
    # the mandible is the largest closed bone iso-contour in the front (upper) half of this slice
    def front_bone(lines):
        front = [c for c in lines if c[:, 0].mean() < 256 and len(c) > 100]
        return largest(front)

    reference = iso_contour(image, 115.0, front_bone)[:-1]
    start = rough_polygon(reference, np.random.default_rng(1), max_offset=3.0, vertices=(14, 16))
    result = fit(image, start, preset="bone", capture_range=2.5)  # mm: 5 px at the 0.5 mm reference pixel
    d = boundary_distances(result.points, reference)
    before = boundary_distances(start, reference)
    assert np.median(d) < 0.8, np.median(d)
    # p90 0.96 px: a bone rule that takes the opposite cortex across the thin ramus loses it
    # (p90 19 px) with the median still 0.53
    assert np.percentile(d, 90) < 1.5, np.percentile(d, 90)
    assert np.median(d) < 0.5 * np.median(before)


def _fitted_skin_document(volume, slices):
    from workbench.contours import ContourDocument

    contours = []
    for k in slices:
        reference = iso_contour(volume.array[k], 30.0, largest)[:-1]
        start = rough_polygon(reference, np.random.default_rng(k), max_offset=5.0)
        contours.append({"label": "skin", "slice": k, "points": fit(volume.array[k], start, preset="skin").points.tolist()})
    return ContourDocument.model_validate({"spacing": list(volume.spacing), "contours": contours})


def test_skin_surface_from_fitted_real_contours(volume):
    """Fitted skin contours every 3 mm join into one closed, outward surface of sphere topology
    whose volume matches the trapezoid rule over the contours' own areas (an independent
    estimate)."""
    from workbench.contours import signed_area
    from workbench.surfaces.reconstruct import reconstruct_label

    slices = list(range(28, 56, 3))
    document = _fitted_skin_document(volume, slices)
    mesh = reconstruct_label(document, "skin", caps="flat").mesh
    assert mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
    assert len(mesh.split(only_watertight=False)) == 1 and mesh.euler_number == 2
    areas = [abs(signed_area(c.array())) for c in document.contours]
    trapezoid = float(np.trapezoid(areas, dx=3.0))
    assert abs(mesh.volume - trapezoid) / trapezoid < 0.02
    z = mesh.vertices[:, 2]
    assert z.min() == pytest.approx(slices[0], abs=0.05) and z.max() == pytest.approx(slices[-1], abs=0.05)
