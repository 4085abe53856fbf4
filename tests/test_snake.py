import numpy as np
import pytest

from conftest import circle, disk_image
from workbench.contours import boundary_distances, self_intersections, signed_area
from workbench.errors import WorkbenchError
from workbench.segmentation.snake import CyclicPentadiagonalSolver, cyclic_matrix, fit, fit_contour, outward_normals, presets


@pytest.mark.parametrize("n,alpha,beta,tau", [(5, 0.1, 0.0, 1.0), (17, 0.05, 0.02, 1.0), (300, 0.3, 0.2, 0.5)])
def test_cyclic_solver_matches_dense_system(n, alpha, beta, tau):
    rhs = np.random.default_rng(n).normal(size=(n, 2))
    expected = np.linalg.solve(cyclic_matrix(n, alpha, beta, tau), rhs)
    np.testing.assert_allclose(CyclicPentadiagonalSolver(n, alpha, beta, tau).solve(rhs), expected, atol=1e-10)


def rough_circle(centre, radius, vertices=12, offset=5.0, seed=0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 2 * np.pi, vertices, endpoint=False)
    r = radius + rng.uniform(-offset, offset, vertices)
    return np.column_stack([centre[0] + r * np.sin(t), centre[1] + r * np.cos(t)])


@pytest.mark.parametrize("seed", range(4))
def test_fits_analytic_disk_to_subpixel_accuracy(seed):
    centre, radius = (80.3, 77.6), 35.2
    image = disk_image(centre=centre, radius=radius, seed=seed)
    result = fit(image, rough_circle(centre, radius, seed=seed), preset="bone")
    d = boundary_distances(result.points, circle(centre, radius))
    assert result.converged
    assert np.median(d) < 0.15 and np.percentile(d, 90) < 0.3
    assert abs(np.hypot(*(result.points - centre).T).mean() - radius) < 0.1


def test_polarity_selects_the_right_edge():
    # bright ring between radius 25 and 35: a bright_inside snake started near r=30 from
    # outside must land on r=35; a dark_inside one on r=25
    centre = (80.0, 80.0)
    outer = disk_image(centre=centre, radius=35.0, noise=0.5)
    inner = disk_image(centre=centre, radius=25.0, noise=0.5, seed=1)
    ring = outer - inner
    start = rough_circle(centre, 30.0, vertices=12, offset=1.0)
    bright = fit_contour(ring, start, preset="bone", polarity="bright_inside", capture_range=4.0)
    dark = fit_contour(ring, start, preset="bone", polarity="dark_inside", capture_range=4.0)
    assert np.median(np.hypot(*(bright - centre).T)) == pytest.approx(35.0, abs=0.2)
    assert np.median(np.hypot(*(dark - centre).T)) == pytest.approx(25.0, abs=0.2)


def test_result_is_a_simple_closed_contour_with_outward_normals():
    image = disk_image()
    points = fit_contour(image, rough_circle((80.3, 77.6), 35.2), preset="skin")
    assert len(self_intersections(points)) == 0
    normals = outward_normals(points if signed_area(points) > 0 else points[::-1])
    centre = points.mean(axis=0)
    assert np.mean(np.einsum("ij,ij->i", normals, (points if signed_area(points) > 0 else points[::-1]) - centre) > 0) > 0.99


def test_neighbours_pull_where_the_edge_is_missing():
    # the disk's edge is erased on one side; neighbour contours at the true radius hold it
    centre, radius = (80.0, 80.0), 30.0
    image = disk_image(centre=centre, radius=radius, noise=1.0)
    image[:, 95:] = image[80, 79]
    start = rough_circle(centre, radius, offset=4.0, seed=3)
    truth = circle(centre, radius)
    alone = fit_contour(image, start, preset="muscle", neighbour_weight=0.8)
    helped = fit_contour(image, start, preset="muscle", neighbour_weight=0.8, neighbours=[truth, truth])
    assert np.percentile(boundary_distances(helped, truth), 90) < 0.5 * np.percentile(boundary_distances(alone, truth), 90)


def test_gradient_argument_matches_internal_gradient():
    from workbench.segmentation.gradient import sobel3d
    import cv2

    image = disk_image()
    smoothed = cv2.GaussianBlur(image, (0, 0), presets()["bone"].in_pixels().smoothing, borderType=cv2.BORDER_REPLICATE)
    start = rough_circle((80.3, 77.6), 35.2)
    a = fit_contour(image, start, preset="bone")
    b = fit_contour(image, start, preset="bone", gradient=sobel3d(smoothed[None])[:, 0])
    np.testing.assert_allclose(a, b, atol=1e-3)


def test_colour_image_uses_the_preset_channel():
    grey = disk_image(noise=0.5)
    rgb = np.zeros(grey.shape + (3,), np.float32)
    rgb[..., 1] = grey  # structure only visible in green
    start = rough_circle((80.3, 77.6), 35.2)
    green = fit_contour(rgb, start, preset="bone", channel="green")
    assert np.median(boundary_distances(green, circle((80.3, 77.6), 35.2))) < 0.2


@pytest.mark.parametrize(
    "polygon,message",
    [
        ([[10, 10], [20, 20]], "at least 3"),
        ([[10, 10], [10, 40], [40, 10], [40, 40]], "crosses itself"),
        ([[10, 10], [10, 400], [40, 10]], "outside"),
        ([[10, 10], [np.nan, 20], [40, 10]], "NaN"),
        ([[10, 10], [20, 20], [30, 30]], "zero area"),
    ],
)
def test_bad_polygons_are_rejected(polygon, message):
    with pytest.raises(WorkbenchError, match=message):
        fit_contour(np.zeros((100, 100), np.float32), polygon)


def test_unknown_preset_and_parameter():
    image = disk_image()
    start = rough_circle((80.3, 77.6), 35.2)
    with pytest.raises(WorkbenchError, match="unknown preset"):
        fit_contour(image, start, preset="cartilage")
    with pytest.raises(WorkbenchError, match="unknown parameter"):
        fit_contour(image, start, stiffness=3)
    with pytest.raises(WorkbenchError, match="polarity"):
        fit_contour(image, start, polarity="sideways")


def test_presets_are_data_and_complete():
    table = presets()
    assert {"skin", "bone", "muscle", "fascia"} <= set(table)


def two_compartments(divider, *, shape=(160, 160), centre=(80.0, 80.0), radius=45.0, noise=2.0, seed=0):
    """A disk of tissue (grey 100) on background 0, whose part right of column 80 is
    ``divider(columns)`` -- partial volume (8 x 8 supersampled), blurred, noisy."""
    from scipy.ndimage import gaussian_filter

    s = 8
    r, c = np.meshgrid((np.arange(shape[0] * s) + 0.5) / s - 0.5, (np.arange(shape[1] * s) + 0.5) / s - 0.5, indexing="ij")
    inside = (r - centre[0]) ** 2 + (c - centre[1]) ** 2 < radius**2
    fine = np.where(inside, divider(c), 0.0)
    image = fine.reshape(shape[0], s, shape[1], s).mean((1, 3))
    return (gaussian_filter(image, 1.0) + np.random.default_rng(seed).normal(0, noise, shape)).astype(np.float32)


def left_compartment(right_col, *, centre=(80.0, 80.0), radius=45.0, vertices=11):
    """Polygon of the disk's part left of ``right_col``: an arc of ``vertices`` points, closed
    by the chord along ``right_col``."""
    half = np.arcsin(np.clip((right_col - centre[1]) / radius, -1, 1))
    t = np.linspace(np.pi / 2 + half, 3 * np.pi / 2 - half, vertices)
    return np.column_stack([centre[0] - radius * np.sin(t), centre[1] + radius * np.cos(t)])


def right_side(points, col=70.0):
    return points[(points[:, 1] > col) & (np.abs(points[:, 0] - 80.0) < 25)]


def test_muscle_snake_reaches_a_very_bright_neighbour():
    # muscle (100) against bone (1500): the blur of the bone's edge must not make the muscle's
    # own grey level test reject the very edge the muscle ends at
    image = two_compartments(lambda c: np.where(c < 80.0, 100.0, 1500.0))
    start = left_compartment(84.0)
    fitted = fit_contour(image, start, preset="muscle")
    assert np.median(np.abs(right_side(fitted)[:, 1] - 80.0)) < 0.3


def test_muscle_snake_stops_at_the_near_flank_of_a_thin_septum():
    # two compartments of the same tissue separated by a bright 1.2 px septum at column 80;
    # started across the septum, the left compartment's snake must come back to the septum's
    # near (left) flank, not stay on its far one
    septum = lambda c: np.where(np.abs(c - 80.0) < 0.6, 160.0, 100.0)  # noqa: E731
    image = two_compartments(septum)
    start = left_compartment(84.0)
    side = right_side(fit_contour(image, start, preset="muscle"))[:, 1]
    assert len(side) > 20
    assert np.median(side) < 80.0 and np.median(np.abs(side - 79.4)) < 1.0


def test_muscle_snake_fits_a_noise_free_structure():
    # no noise: the tissue's robust spread is zero, and the region gate must still accept the
    # structure's own (exact) grey level
    image = np.zeros((64, 64), np.float32)
    image[16:48, 16:48] = 95.0
    square = np.array([[15.5, 15.5], [15.5, 47.5], [47.5, 47.5], [47.5, 15.5]])
    result = fit(image, [[12, 12], [12, 52], [52, 52], [52, 12]], preset="muscle")
    distances = boundary_distances(result.points, square)
    assert np.median(distances) < 0.1 and np.percentile(distances, 90) < 0.5, (np.median(distances), np.percentile(distances, 90))


def test_a_skin_outline_of_few_clicks_is_the_curve_through_them():
    """Eight clicks 3 px inside a disc of radius 80 px: the chords between them cut up to
    3 + 80 (1 - cos 22.5 deg) = 9.1 px into it, beyond the 6 px leash.  The skin preset joins
    the clicks by a closed spline (deviation from the circle under 0.2 px) and finds the edge
    all round; joined by chords, the middles of the chords cannot reach it."""
    centre, radius = (100.3, 99.6), 80.0
    image = disk_image(shape=(200, 200), centre=centre, radius=radius)
    clicks = circle(centre, radius - 3.0, n=8)
    truth = circle(centre, radius)
    spline = boundary_distances(fit(image, clicks, preset="skin").points, truth)
    chords = boundary_distances(fit(image, clicks, preset="skin", polygon_curve="straight").points, truth)
    assert np.median(spline) < 0.15 and np.percentile(spline, 90) < 0.3
    assert np.percentile(chords, 90) > 1.0


def test_a_loop_is_cut_off_by_area_not_by_point_count():
    """A disc of 100 points with a thin fold of 400 points hanging from it across a crossing:
    the repair keeps the disc (the larger area), though the fold has more points."""
    from workbench.segmentation.snake import _repair

    disc = circle((50.0, 50.0), 20.0, n=100)
    start = disc[0] + np.array([0.0, 0.0])
    out = np.linspace(0, 30, 200)[1:]
    # from the disc's first point a needle runs out to the right and back, crossing the disc's
    # first edge: a loop of tiny area
    needle = np.vstack([start + np.column_stack([0.3 + 0.01 * out, out]), start + np.column_stack([-0.3 - 0.01 * out[::-1], out[::-1]])])
    contour = np.vstack([disc[:1], needle, disc[1:]])
    assert len(self_intersections(contour))
    kept = _repair(contour)
    assert not len(self_intersections(kept))
    assert abs(signed_area(kept)) == pytest.approx(abs(signed_area(disc)), rel=0.05)


def test_a_fit_that_lost_most_of_the_outline_is_not_called_fitted():
    """_uncovered: where no fitted point is within the leash of the polygon, that stretch
    of the polygon is uncovered -- a fragment covers little of the polygon."""
    from workbench.segmentation.snake import _uncovered

    polygon = circle((50.0, 50.0), 30.0, n=400)
    assert not _uncovered(polygon, circle((50.0, 50.0), 33.0, n=300), 6.0).any()
    fragment = circle((50.0, 80.0), 3.0, n=30)
    assert _uncovered(polygon, fragment, 6.0).mean() > 0.8  # the arc within 6 + 1 + 3 px of it is covered


def test_an_unknown_polygon_curve_is_refused_in_one_line():
    image = disk_image()
    with pytest.raises(WorkbenchError, match=r"^polygon_curve must be one of straight, spline, got 'bezier'$"):
        fit(image, rough_circle((80.3, 77.6), 35.2), preset="skin", polygon_curve="bezier")
