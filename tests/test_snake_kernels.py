"""The snake's compiled kernels against independent references (scipy, OpenCV, numpy, closed forms)."""

import cv2
import numpy as np
import pytest
from scipy import ndimage

from workbench.segmentation import _snake_kernels as kernels
from workbench.contours import resample_closed, self_intersections, signed_area

RNG = np.random.default_rng(7)


def _circle(n, radius=20.0, centre=(40.0, 50.0)):
    theta = np.linspace(0, 2 * np.pi, n, endpoint=False)
    # (row, col) = centre + r (cos, sin): positive signed area in (row, col)
    return np.column_stack([centre[0] + radius * np.cos(theta), centre[1] + radius * np.sin(theta)])


def test_bilinear_sampling_matches_scipy_with_replicated_border():
    plane = RNG.normal(size=(23, 31)).astype(np.float32)
    points = np.column_stack([RNG.uniform(-3, 26, 500), RNG.uniform(-3, 34, 500)])
    expected = ndimage.map_coordinates(plane.astype(float), points.T, order=1, mode="nearest")
    np.testing.assert_allclose(kernels.sample_bilinear(plane, points), expected, atol=1e-5)


def test_bilinear_gradient_of_a_linear_ramp_is_its_slope():
    rows, cols = np.mgrid[:30, :40]
    plane = (0.5 * rows - 0.25 * cols).astype(np.float32)
    points = np.column_stack([RNG.uniform(2, 27, 50), RNG.uniform(2, 37, 50)])
    np.testing.assert_allclose(kernels.bilinear_gradient(plane, points), np.tile([0.5, -0.25], (50, 1)), atol=1e-5)


def test_outward_normals_of_a_circle_are_radial():
    points = _circle(64)
    assert signed_area(points) > 0
    radial = (points - [40.0, 50.0]) / 20.0
    np.testing.assert_allclose(kernels.outward_normals(points), radial, atol=1e-12)


@pytest.mark.parametrize("half", [1, 3, 6])
def test_cyclic_smoothing_matches_scipy_wrap_convolution(half):
    values = RNG.normal(size=(40, 5))
    weights = RNG.uniform(size=2 * half + 1)
    expected = ndimage.correlate1d(values, weights, axis=0, mode="wrap")
    np.testing.assert_allclose(kernels.smooth_cyclic(values, weights), expected, atol=1e-12)


def _resample_reference(points, count):
    closed = np.vstack([points, points[:1]])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    targets = np.linspace(0.0, arc[-1], count, endpoint=False)
    return np.column_stack([np.interp(targets, arc, closed[:, 0]), np.interp(targets, arc, closed[:, 1])])


def test_resampling_matches_numpy_interpolation_along_arc_length():
    polygon = np.column_stack([RNG.uniform(0, 50, 9), RNG.uniform(0, 50, 9)])
    np.testing.assert_allclose(resample_closed(polygon, count=137), _resample_reference(polygon, 137), atol=1e-9)
    square = np.array([[0.0, 0.0], [0.0, 10.0], [10.0, 10.0], [10.0, 0.0]])
    dense = resample_closed(square, spacing=0.5)
    assert len(dense) == 80
    gaps = np.linalg.norm(np.diff(np.vstack([dense, dense[:1]]), axis=0), axis=1)
    np.testing.assert_allclose(gaps, 0.5, atol=1e-9)


def test_resampling_skips_repeated_points():
    polygon = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 4.0], [4.0, 4.0], [4.0, 4.0], [4.0, 0.0]])
    np.testing.assert_allclose(resample_closed(polygon, count=8), resample_closed(polygon[[0, 2, 3, 5]], count=8))


def _crossings_brute_force(points):
    n = len(points)
    a, b = points, np.roll(points, -1, axis=0)

    def cross(u, v):
        return u[0] * v[1] - u[1] * v[0]

    found = []
    for i in range(n):
        for j in range(i + 2, n):
            if i == 0 and j == n - 1:
                continue
            d1, d2 = b[i] - a[i], b[j] - a[j]
            if cross(d1, a[j] - a[i]) * cross(d1, b[j] - a[i]) < 0 and cross(d2, a[i] - a[j]) * cross(d2, b[i] - a[j]) < 0:
                found.append((i, j))
    return np.array(found, dtype=int).reshape(-1, 2)


@pytest.mark.parametrize("seed", range(6))
def test_self_intersections_match_a_brute_force_search(seed):
    rng = np.random.default_rng(seed)
    theta = np.sort(rng.uniform(0, 2 * np.pi, 60))
    radius = 20 + rng.normal(0, 6, 60)  # a noisy star: a few loops
    points = np.column_stack([radius * np.sin(theta), radius * np.cos(theta)])
    if seed % 2:
        points = rng.uniform(0, 30, (25, 2))  # a random polygon: many crossings
    np.testing.assert_array_equal(self_intersections(points), _crossings_brute_force(points))


@pytest.mark.parametrize("seed", range(4))
def test_self_intersections_with_tied_rows_match_a_brute_force_search(seed):
    # whole-pixel vertices: many edges share their lowest row, which the edge order leaves open
    rng = np.random.default_rng(seed)
    points = np.round(rng.uniform(0, 12, (40, 2)))
    np.testing.assert_array_equal(self_intersections(points), _crossings_brute_force(points))


@pytest.mark.parametrize("values", [RNG.normal(size=300), np.round(RNG.normal(size=300) * 3), np.full(7, 2.5), np.array([1.0, np.nan, 0.0])])
def test_edge_order_sorts_ascending(values):
    from workbench.polygon_kernels import _ascending_order

    order = _ascending_order(values)
    np.testing.assert_array_equal(np.sort(order), np.arange(len(values)))
    if np.isfinite(values).all():
        np.testing.assert_array_equal(values[order], np.sort(values))


@pytest.mark.parametrize("kind", ["normal", "outliers", "ties", "constant", "short"])
def test_robust_level_is_numpy_median_and_mad(kind):
    values = RNG.normal(size=5001) * 7.0
    if kind == "outliers":
        values[::20] *= 100.0  # strong edges among the noise
    elif kind == "ties":
        values = np.round(values)
    elif kind == "constant":
        values[:] = 2.5
    elif kind == "short":
        values = values[:40]
    for sample in (values, values[:-1]):  # odd and even counts
        sample = sample.astype(np.float32)
        centre = np.median(sample.astype(float))
        spread = max(1.4826 * np.median(np.abs(sample.astype(float) - centre)), 1e-6)
        assert kernels.robust_level(sample) == (centre, spread)


@pytest.mark.parametrize("count", [2, 7, 20000])
def test_mean_and_covariance_are_numpy_s(count):
    # Lab-like colours, float32 as the colour bands are, far from zero (lightness ~70)
    values = (RNG.normal(size=(count, 3)) * [4.0, 9.0, 2.0] + [70.0, 12.0, -5.0]).astype(np.float32)
    mean, covariance = kernels.mean_and_covariance(values)
    np.testing.assert_allclose(mean, values.mean(axis=0, dtype=np.float64), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(covariance, np.cov(values.T.astype(np.float64)), rtol=1e-10, atol=1e-12)


def test_untangled_holds_back_the_points_around_a_new_crossing():
    points = _circle(40)
    moved = points.copy()
    moved[10], moved[20] = points[20] + 0.1, points[10] + 0.1  # two points swapped: the step crosses
    assert len(self_intersections(moved))
    untangled = kernels.untangled(moved, points)
    assert not len(self_intersections(untangled))
    np.testing.assert_array_equal(untangled[10], points[10])
    np.testing.assert_array_equal(untangled[[0, 30]], moved[[0, 30]])  # far from the crossings: moved
    assert kernels.untangled(moved, moved) is moved  # a start that crosses already: left to the loop cutting


def test_figure_eight_has_one_crossing_and_a_circle_none():
    t = np.linspace(0, 2 * np.pi, 80, endpoint=False)
    eight = np.column_stack([np.sin(2 * t), np.sin(t)]) * 10
    assert len(self_intersections(eight)) == 1
    assert len(self_intersections(_circle(80))) == 0


def test_unfold_moves_a_cusp_to_its_neighbours_midpoint():
    points = _circle(40)
    points[10] += 6.0 * (points[10] - [40.0, 50.0]) / 20.0  # a spike: the contour turns back at it
    unfolded = kernels.unfold(points)
    np.testing.assert_allclose(unfolded[10], 0.5 * (points[9] + points[11]))
    np.testing.assert_array_equal(np.delete(unfolded, 10, axis=0), np.delete(points, 10, axis=0))


def test_edge_channels_are_opencv_sobel_and_upsampled_distance():
    smoothed = RNG.normal(size=(37, 45)).astype(np.float32)
    coarse = RNG.uniform(0, 20, ((37 + 1) // 2 + 1, (45 + 1) // 2 + 1)).astype(np.float32)
    channels = kernels.edge_channels(cv2.copyMakeBorder(smoothed, 1, 1, 1, 1, cv2.BORDER_REPLICATE), coarse)
    sobel = [cv2.Sobel(smoothed, cv2.CV_32F, dx, dy, ksize=3, scale=0.125, borderType=cv2.BORDER_REPLICATE) for dx, dy in ((0, 1), (1, 0))]
    fine = 2 * cv2.resize(coarse, (2 * coarse.shape[1], 2 * coarse.shape[0]), interpolation=cv2.INTER_LINEAR)[:37, :45]
    for channel, expected in enumerate([*sobel, smoothed, fine]):
        np.testing.assert_allclose(channels[..., channel], expected, atol=1e-4)


def _step_profiles(edge_at, normals, offsets, polarity_sign=1.0):
    """Profiles across a blurred step edge at ``edge_at`` px along each normal: the gradient
    along the normal is a Gaussian bump there (negative for bright inside)."""
    bump = -polarity_sign * np.exp(-0.5 * ((offsets[None, :] - edge_at[:, None]) / 1.2) ** 2)
    samples = np.zeros((len(normals), len(offsets), 4), dtype=np.float32)
    samples[..., 0] = bump * normals[:, :1]
    samples[..., 1] = bump * normals[:, 1:]
    return samples


def _edges(samples, normals, offsets, *, polarity=0, reach=50.0):
    prior = np.ones_like(offsets)
    empty = np.zeros((0, 0), np.float32)
    return kernels.best_edges(samples, empty, normals, offsets, prior, polarity, reach, np.ones(1), 0.0, 1.0, 0.0, 1)


def test_best_edges_finds_a_sub_pixel_edge_with_its_polarity():
    normals = kernels.outward_normals(_circle(30))
    offsets = np.arange(-8.0, 9.0)
    edge_at = RNG.uniform(-5, 5, 30)
    offset, strength, here = _edges(_step_profiles(edge_at, normals, offsets), normals, offsets)
    # a parabola through three samples of a Gaussian peak: within a few hundredths of a pixel
    np.testing.assert_allclose(offset, edge_at, atol=0.08)
    assert (strength > 0.9).all()
    # the same edge with the other polarity is no candidate for a bright-inside snake
    offset, strength, _ = _edges(_step_profiles(edge_at, normals, offsets, -1.0), normals, offsets)
    assert (strength == 0).all() and (offset == 0).all()


def test_best_edges_ignores_candidates_beyond_the_leash():
    normals = kernels.outward_normals(_circle(30))
    offsets = np.arange(-8.0, 9.0)
    samples = _step_profiles(np.full(30, 4.0), normals, offsets)
    samples[..., 3] = np.abs(offsets)  # distance to the user's polygon grows along the normal
    offset, strength, _ = _edges(samples, normals, offsets, reach=2.0)
    assert (np.abs(offset) <= 2.5).all()


def test_step_targets_move_a_confident_point_onto_its_edge():
    points = _circle(20)
    normals = kernels.outward_normals(points)
    offset = np.full(20, 1.5)
    strength = np.ones(20)
    here = np.zeros((20, 4))
    target, weight = kernels.step_targets(points, normals, offset, strength, here, np.zeros((0, 2)), np.ones(20),
                                          1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 10.0, 8.0)
    np.testing.assert_allclose(weight, 1.0)
    np.testing.assert_allclose(target, points + 1.5 * normals)
    # at most capture_range / 2 per step
    target, _ = kernels.step_targets(points, normals, offset * 10, strength, here, np.zeros((0, 2)), np.ones(20),
                                     1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 10.0, 8.0)
    np.testing.assert_allclose(np.linalg.norm(target - points, axis=1), 4.0)


def test_settle_clamps_and_damps_reversing_points():
    points = np.array([[1.0, 1.0], [5.0, 5.0], [9.0, 9.0]])
    moved = points + [[0.5, 0.0], [-20.0, 0.0], [0.5, 0.0]]
    last_step = np.array([[-0.5, 0.0], [1.0, 0.0], [0.5, 0.0]])
    gain = np.array([1.0, 0.5, 0.5])
    step, largest = kernels.settle(moved, points, last_step, gain, 9.0, 9.0)
    np.testing.assert_allclose(moved[1], [0.0, 5.0])  # clamped into the slice
    np.testing.assert_allclose(gain, [0.5, 0.25, 0.625])  # reversed, reversed, steady
    np.testing.assert_allclose(step[2], [0.0, 0.0])  # clamped at the far border too
    assert largest == pytest.approx(0.5)


def test_srgb_to_lab_matches_skimage_for_every_input_type():
    from skimage.color import rgb2lab

    from workbench.segmentation import _snake_kernels as kernels

    rgb = np.random.default_rng(5).integers(0, 256, (40, 50, 3), dtype=np.uint8)
    rgb[0, :8] = [[0, 0, 0], [255, 255, 255], [255, 0, 0], [0, 255, 0], [0, 0, 255], [10, 10, 10], [250, 240, 200], [200, 180, 60]]
    expected = rgb2lab(rgb)
    for image in (rgb, rgb.astype(np.float32), rgb.astype(np.uint16) * 257):
        np.testing.assert_allclose(kernels.srgb_to_lab(image), expected, atol=0.01)


@pytest.mark.parametrize("count", [1, 7, 1300])
def test_nearest_centre_counts_match_numpy_argmin_and_bincount(count):
    rng = np.random.default_rng(count)
    colours = (rng.normal(size=(count, 3)) * 40).astype(np.float32)
    centres = (rng.normal(size=(4, 3)) * 40).astype(np.float32)
    centres[3] = centres[1]  # a tie goes to the first centre, as np.argmin
    nearest = np.argmin(((colours[:, None, :] - centres[None]) ** 2).sum(axis=-1), axis=1)
    assert np.array_equal(kernels.nearest_centre_counts(colours, centres), np.bincount(nearest, minlength=4))


@pytest.mark.parametrize("seed", range(3))
def test_uncovered_matches_scipy_nearest_neighbours(seed):
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0, 2 * np.pi, 300))
    polygon = np.column_stack([50 + 30 * np.sin(t), 50 + 30 * np.cos(t)])
    keep = np.sort(rng.uniform(0, 2 * np.pi, 120))
    keep = keep[(keep < 2.0) | (keep > 4.0)]  # a stretch of the outline without points
    points = np.column_stack([50 + (30 + rng.normal(0, 2, len(keep))) * np.sin(keep), 50 + 30 * np.cos(keep)])
    expected = cKDTree(points).query(polygon)[0] > 4.0
    assert expected.any() and not expected.all()
    assert np.array_equal(kernels.uncovered(polygon, points, 4.0), expected)
    assert kernels.uncovered(polygon, points[:0], 4.0).all()


def test_catmull_rom_matches_scipy_hermite_segments_with_centripetal_tangents():
    """Each segment of the centripetal Catmull-Rom curve is the cubic Hermite segment (scipy)
    whose end tangents are the non-uniform Catmull-Rom ones, in the knot parameter
    ``t_{k+1} = t_k + |P_{k+1} - P_k|^0.5``; the curve passes through every vertex."""
    from scipy.interpolate import CubicHermiteSpline

    rng = np.random.default_rng(3)
    angles = np.sort(rng.uniform(0, 2 * np.pi, 9))
    vertices = np.column_stack([60 + 40 * np.sin(angles), 60 + 25 * np.cos(angles)]) + rng.normal(0, 2, (9, 2))
    per_vertex = 6
    curve = kernels.catmull_rom_closed(vertices, per_vertex)
    n = len(vertices)
    for i in range(n):
        p0, p1, p2, p3 = (vertices[(i + k) % n] for k in (-1, 0, 1, 2))
        t1 = np.linalg.norm(p1 - p0) ** 0.5
        t2 = t1 + np.linalg.norm(p2 - p1) ** 0.5
        t3 = t2 + np.linalg.norm(p3 - p2) ** 0.5
        m1 = (p1 - p0) / t1 - (p2 - p0) / t2 + (p2 - p1) / (t2 - t1)
        m2 = (p2 - p1) / (t2 - t1) - (p3 - p1) / (t3 - t1) + (p3 - p2) / (t3 - t2)
        segment = CubicHermiteSpline([t1, t2], np.vstack([p1, p2]), np.vstack([m1, m2]))
        t = t1 + (t2 - t1) * np.arange(per_vertex) / per_vertex
        np.testing.assert_allclose(curve[i * per_vertex : (i + 1) * per_vertex], segment(t), atol=1e-9)
    np.testing.assert_allclose(curve[::per_vertex], vertices, atol=1e-12)


@pytest.mark.parametrize("same_band", [False, True])
def test_the_cortex_rule_takes_a_deeper_surface_only_of_another_band(same_band):
    """Along each normal (inside -> outside): a band | a gap of exterior | a band | the dark
    exterior, whose edge is the strongest.  A deeper surface facing the exterior replaces the
    strongest only if its band is another one (the bone under a bright skin); if both bands are
    one (a thin bone's two cortices, its marrow open to the exterior) the strongest stays."""
    points = _circle(30)
    normals = kernels.outward_normals(points)
    offsets = np.arange(-8.0, 9.0)
    grey = np.where(offsets <= -4, 1000.0, np.where(offsets <= 0, 60.0, np.where(offsets <= 3, 1000.0, -500.0)))
    along = np.gradient(grey)
    samples = np.zeros((30, len(offsets), 4), dtype=np.float32)
    samples[..., 0] = along[None, :] * normals[:, :1]
    samples[..., 1] = along[None, :] * normals[:, 1:]
    samples[..., 2] = grey[None, :]
    exterior = np.tile(((offsets > -4) & (offsets <= 0)) | (offsets > 3), (30, 1)).astype(np.float32)
    bands = np.tile(np.where(offsets <= -4, 1.0, np.where((offsets > 0) & (offsets <= 3), 1.0 if same_band else 2.0, 0.0)), (30, 1)).astype(np.float32)
    empty = np.zeros((0, 0), np.float32)
    offset, strength, _ = kernels.best_edges(samples, empty, normals, offsets, np.ones_like(offsets), 0, 50.0, np.ones(1), 0.0, 1.0, 0.0, 1,
                                             2, 1, 100.0, 0.0, 500.0, 0.3, exterior, bands)
    assert (strength > 0).all()
    expected = 3.5 if same_band else -3.5
    np.testing.assert_allclose(offset, expected, atol=0.5)


def _blurred_band(offsets, inner, outer, blur, levels):
    """The analytic profile of a band from ``inner`` to ``outer`` (px along the normal) between
    levels ``(inside, band, outside)``, blurred by a Gaussian of SD ``blur``: scipy's normal CDF."""
    from scipy.special import ndtr

    inside, band, outside = levels
    return inside + (band - inside) * ndtr((offsets - inner) / blur) + (outside - band) * ndtr((offsets - outer) / blur)


@pytest.mark.parametrize("width, blur, bias", [(1.5, 1.0, 0.35), (2.0, 1.3, 0.3), (3.0, 1.0, -0.2)])
def test_thin_band_offsets_find_the_surface_of_a_blurred_band(width, blur, bias):
    # the edge search left the point ``bias`` px from the true outer surface (the gradient
    # maximum of a thin band lies outside it); the model must say where the surface is
    offsets = np.arange(-9.5, 2.0001, 0.25)
    surface = -bias
    grey = np.stack([_blurred_band(offsets, surface - width, surface, blur, levels)
                     for levels in ((10.0, 1000.0, 55.0), (-30.0, 600.0, 40.0))])
    exact = kernels.thin_band_offsets(grey, offsets, np.zeros(2, dtype=bool), 3.5, 2.0)
    assert np.abs(exact - surface).max() < 1e-3, exact
    # one profile's fit is noisy (a thin band's height, width and blur trade off), which is why
    # the snake averages the offsets along the contour; noise of 0.2-0.3 % of the contrast:
    noisy = np.repeat(grey, 16, axis=0) + np.random.default_rng(0).normal(0, 2.0, (32, len(offsets)))
    found = kernels.thin_band_offsets(noisy, offsets, np.zeros(32, dtype=bool), 3.5, 2.0)
    assert abs(found.mean() - surface) < 0.08 and np.abs(found - surface).max() < 0.25, found
    # wider than the limit, skipped, or without an inner surface: left alone
    assert (kernels.thin_band_offsets(grey, offsets, np.zeros(2, dtype=bool), 0.5 * width, 2.0) == 0).all()
    assert (kernels.thin_band_offsets(grey, offsets, np.ones(2, dtype=bool), 3.5, 2.0) == 0).all()
    step = _blurred_band(offsets, -50.0, surface, blur, (1000.0, 1000.0, 55.0))[None]
    assert kernels.thin_band_offsets(step, offsets, np.zeros(1, dtype=bool), 3.5, 2.0)[0] == 0.0


def test_profiles_sampled_in_one_pass_are_opencv_remap_values():
    """remap_profiles against cv2.remap at the profiles' float32 coordinates (bilinear for the field and a
    plane, nearest for labels, border replicated), profiles reaching past every border."""
    rng = np.random.default_rng(11)
    channels = (rng.normal(size=(41, 53, 4)) * 300).astype(np.float32)
    plane = rng.normal(size=(41, 53)).astype(np.float32)
    labels = rng.integers(0, 5, size=(41, 53)).astype(np.float32)
    points = _circle(90, radius=22.0, centre=(20.0, 26.0)) + rng.normal(0, 0.3, (90, 2))
    offsets = np.arange(-9.0, 10.0)
    normals = kernels.outward_normals(points)
    rows = (points[:, :1] + offsets * normals[:, :1]).astype(np.float32)
    cols = (points[:, 1:] + offsets * normals[:, 1:]).astype(np.float32)
    remapped = [cv2.remap(image, cols, rows, interpolation=mode, borderMode=cv2.BORDER_REPLICATE)
                for image, mode in ((channels, cv2.INTER_LINEAR), (plane, cv2.INTER_LINEAR), (labels, cv2.INTER_NEAREST))]
    got_normals, samples, across, extra, labelled = kernels.remap_profiles(channels, plane, plane, labels, points, offsets)
    np.testing.assert_array_equal(got_normals, normals)
    np.testing.assert_allclose(samples, remapped[0], rtol=1e-6, atol=1e-4)
    np.testing.assert_allclose(across, remapped[1], rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(extra, across)
    # nearest: a coordinate within rounding of a half-pixel may go either way
    assert np.mean(labelled == remapped[2]) > 0.999
    empty = np.zeros((0, 0), np.float32)
    _, _, none, _, _ = kernels.remap_profiles(channels, empty, empty, empty, points, offsets)
    assert none.shape == (0, len(offsets))


def test_colour_bands_are_numpy_masks_in_row_major_order():
    rng = np.random.default_rng(4)
    lab = rng.normal(size=(30, 40, 3)).astype(np.float32)
    distance = rng.uniform(0, 20, (30, 40)).astype(np.float32)
    distance[0, :5] = np.float32(7.1)  # exactly the band: a float32 comparison, as numpy's
    inside = rng.uniform(size=(30, 40)) < 0.4
    near = distance <= 7.1
    inner, outer = kernels.colour_bands(lab, distance, inside, np.float32(7.1))
    np.testing.assert_array_equal(inner, lab[near & inside])
    np.testing.assert_array_equal(outer, lab[near & ~inside])


@pytest.mark.parametrize("count", [3, 40])
def test_row_smoothing_is_the_cyclic_smoothing_of_the_transpose(count):
    """_smooth_rows_cyclic (rows from a start on, in place) against scipy's wrap-around
    correlation, also with weights reaching more than once round a short contour."""
    values = RNG.normal(size=(6, count))
    weights = RNG.uniform(size=13)
    smoothed = values.copy()
    kernels._smooth_rows_cyclic(smoothed, 2, weights)
    expected = ndimage.correlate1d(np.tile(values, 5), weights, axis=1, mode="wrap")[:, 2 * count : 3 * count]
    np.testing.assert_array_equal(smoothed[:2], values[:2])
    np.testing.assert_allclose(smoothed[2:], expected[2:], atol=1e-12)
    np.testing.assert_array_equal(smoothed[2:], kernels.smooth_cyclic(np.ascontiguousarray(values[2:].T), weights).T)


def test_sampled_edges_are_best_edges_of_the_remapped_profiles():
    """The fused edge search against its two parts: remap_profiles, then best_edges on the
    profiles (region gate, smoothing along the contour and the cortex rule's planes on)."""
    rng = np.random.default_rng(12)
    rows, cols = np.mgrid[:60, :70]
    grey = np.where(np.hypot(rows - 30.0, cols - 35.0) < 18.0, 100.0, 20.0) + rng.normal(0, 3, (60, 70))
    grey = cv2.GaussianBlur(grey.astype(np.float32), (0, 0), 1.0)
    channels = np.ascontiguousarray(np.stack([*np.gradient(grey), grey, rng.uniform(0, 5, grey.shape).astype(np.float32)], -1), dtype=np.float32)
    exterior = (grey < 60).astype(np.float32)
    bands = (grey >= 60).astype(np.float32)
    origin = np.array([5.0, 7.0])
    points = _circle(80, radius=15.0, centre=(35.0, 42.0))
    offsets = np.arange(-10.0, 9.0)
    prior = np.clip(1.0 - 0.05 * np.abs(offsets), 0.0, None)
    prior[:2] = 0.0
    weights = np.array([0.25, 0.5, 0.25])
    empty = np.zeros((0, 0), np.float32)
    for rule, extra, labels, gate in ((0, empty, empty, 3.0), (2, exterior, bands, 0.0)):
        settings = (prior, 0, 4.5, weights, 100.0, 5.0, gate, 2, rule, 1, 1.0, 60.0, 60.0, 0.3)
        normals, offset, strength, here = kernels.sampled_edges(channels, empty, extra, labels, points, origin, offsets, *settings)
        expected_normals, samples, across, exterior_samples, band_samples = kernels.remap_profiles(channels, empty, extra, labels, points - origin, offsets)
        expected = kernels.best_edges(samples, across, expected_normals, offsets, *settings, exterior_samples, band_samples)
        np.testing.assert_array_equal(normals, expected_normals)
        for got, wanted in zip((offset, strength, here), expected):
            np.testing.assert_array_equal(got, wanted)
        assert (strength > 0).mean() > 0.5
