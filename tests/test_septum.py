"""The septum line filter (workbench.segmentation.septum) against analytic shapes."""

import numpy as np
import pytest
from scipy.ndimage import gaussian_filter, map_coordinates

from workbench.contours import ContourDocument
from workbench.errors import WorkbenchError
from workbench.segmentation.segment import segment_document
from workbench.segmentation.septum import SeptumFilter, line_strength, render_septa
from workbench.segmentation.snake import resolve_parameters
from workbench.volume import Volume

SHAPE = (120, 120)
CENTRE = (np.array(SHAPE) - 1) / 2.0
TISSUE = (100.0, 10.0)  # grey level and noise SD of the synthetic tissue


def supersampled(level, shape=SHAPE, s=8):
    """Partial-volume image (``s`` x ``s`` supersampled) of ``level(rows, cols)``."""
    rows = (np.arange(shape[0] * s) + 0.5) / s - 0.5
    cols = (np.arange(shape[1] * s) + 0.5) / s - 0.5
    r, c = np.meshgrid(rows, cols, indexing="ij")
    return level(r, c).reshape(shape[0], s, shape[1], s).mean((1, 3))


def across(r, c, angle):
    """Signed distance (px) to the line through the image centre at ``angle`` (radians from
    the column axis, rows down)."""
    return (r - CENTRE[0]) * np.cos(angle) - (c - CENTRE[1]) * np.sin(angle)


def noisy_slices(image, *, slices=7, noise=TISSUE[1], blur=0.7, seed=0):
    """``slices`` copies of ``image``, blurred, each with its own noise."""
    rng = np.random.default_rng(seed)
    blurred = gaussian_filter(image, blur)
    return np.stack([blurred + rng.normal(0.0, noise, image.shape) for _ in range(slices)]).astype(np.float32)


def interior():
    rows, cols = np.mgrid[: SHAPE[0], : SHAPE[1]]
    return (rows > 15) & (rows < SHAPE[0] - 15) & (cols > 15) & (cols < SHAPE[1] - 15)


ANGLE = np.deg2rad(20.0)
# a 1.2 px line 20 above the tissue: after the blur its centre pixel is 12 above, about the
# noise SD -- a CT septum
LINE = noisy_slices(supersampled(lambda r, c: TISSUE[0] + 20.0 * (np.abs(across(r, c, ANGLE)) < 0.6)))


def test_line_strength_peaks_on_a_faint_line_under_noise():
    _, significance = line_strength(LINE, TISSUE, SeptumFilter())
    middle = significance[len(LINE) // 2]
    along = np.array([np.sin(ANGLE), np.cos(ANGLE)])
    normal = np.array([np.cos(ANGLE), -np.sin(ANGLE)])
    offsets = np.arange(-3.0, 3.01, 0.25)
    peaks, heights = [], []
    for t in np.arange(-40.0, 40.1, 4.0):
        points = CENTRE + t * along + offsets[:, None] * normal
        profile = map_coordinates(middle, points.T, order=1)
        peaks.append(offsets[np.argmax(profile)])
        heights.append(profile.max())
    assert np.max(np.abs(peaks)) <= 0.5, peaks
    assert np.median(heights) > SeptumFilter().saturation, heights


def test_faint_line_is_drawn_and_noise_is_not():
    septum = SeptumFilter()
    drawn = render_septa(LINE, TISSUE, septum)[len(LINE) // 2]
    rows, cols = np.mgrid[: SHAPE[0], : SHAPE[1]]
    distance = np.abs(across(rows, cols, ANGLE))
    full = septum.gain * TISSUE[1]
    on_line = interior() & (distance < 0.6)
    away = interior() & (distance > 8)
    assert np.mean(drawn[on_line] > 0.5 * full) > 0.8
    assert np.mean(drawn[away] > 0.5 * full) < 0.002
    assert drawn.min() >= 0.0 and drawn.max() <= full * 1.0001


def test_no_septum_at_a_step_edge_or_around_bone():
    septum = SeptumFilter()
    rows, cols = np.mgrid[: SHAPE[0], : SHAPE[1]]
    # a step of the line's contrast (within the tissue's tolerance): brighter on one side only
    step = noisy_slices(supersampled(lambda r, c: TISSUE[0] + 20.0 * (across(r, c, ANGLE) > 0)), seed=1)
    drawn = render_septa(step, TISSUE, septum)[3]
    assert np.mean(drawn[interior() & (np.abs(across(rows, cols, ANGLE)) < 2)] > 0.5 * septum.gain * TISSUE[1]) < 0.002
    # cortical bone, 1400 above the tissue: neither its rim nor streaks from it are septa
    bone = noisy_slices(supersampled(lambda r, c: TISSUE[0] + 1400.0 * (np.hypot(r - 60, c - 60) < 15)), seed=2)
    drawn = render_septa(bone, TISSUE, septum)[3]
    assert np.mean(drawn[interior()] > 0.5 * septum.gain * TISSUE[1]) < 0.002


def test_dark_septa_are_drawn_dark():
    dark = 2 * TISSUE[0] - LINE  # the same line, darker than the tissue
    drawn = render_septa(dark, TISSUE, SeptumFilter(polarity="dark"))[len(LINE) // 2]
    rows, cols = np.mgrid[: SHAPE[0], : SHAPE[1]]
    on_line = interior() & (np.abs(across(rows, cols, ANGLE)) < 0.6)
    assert np.mean(drawn[on_line] < -0.5 * SeptumFilter().gain * TISSUE[1]) > 0.8
    assert drawn.max() <= 0.0


def two_compartments(*, slices=7, seed=0):
    """A disk of tissue (100) on a dark background (0), split at column 80 by a vertical
    1.2 px septum 20 above the tissue, blurred, noise SD 10 per slice: a CT septum."""
    def level(r, c):
        inside = (r - 80.0) ** 2 + (c - 80.0) ** 2 < 45.0**2
        return np.where(inside, TISSUE[0] + 20.0 * (np.abs(c - 80.0) < 0.6), 0.0)

    return noisy_slices(supersampled(level, shape=(160, 160)), slices=slices, seed=seed)


def left_compartment(right_col, *, vertices=11):
    """Polygon of the disk's part left of ``right_col``."""
    half = np.arcsin(np.clip((right_col - 80.0) / 45.0, -1, 1))
    t = np.linspace(np.pi / 2 + half, 3 * np.pi / 2 - half, vertices)
    return np.column_stack([80.0 - 45.0 * np.sin(t), 80.0 + 45.0 * np.cos(t)])


def right_side_error(document):
    """Distance (px) of the fitted contours' points near the septum from its near (left) edge."""
    errors = []
    for contour in document.contours:
        points = contour.array()
        side = points[(points[:, 1] > 70.0) & (np.abs(points[:, 0] - 80.0) < 25)]
        errors.append(np.abs(side[:, 1] - 79.4))
    return np.concatenate(errors)


def test_segment_stops_at_the_near_flank_of_a_septum_below_the_noise():
    # started 4 px across the septum on every slice, the left compartment's contours must come
    # back to the septum's near flank; without the septum filter the septum is too faint
    volume = Volume(two_compartments(), spacing=(2.5, 0.5, 0.5))
    rough = [{"label": "left", "slice": k, "preset": "muscle", "points": left_compartment(84.0).tolist()} for k in range(len(volume.array))]
    document = ContourDocument.model_validate({"spacing": [2.5, 0.5, 0.5], "contours": rough})
    with_filter = right_side_error(segment_document(volume, document))
    without = right_side_error(segment_document(volume, document, overrides={"septum_gain": 0.0}))
    assert np.median(with_filter) < 0.5 and np.percentile(with_filter, 90) < 1.0, (np.median(with_filter), np.percentile(with_filter, 90))
    assert np.percentile(with_filter, 90) < np.percentile(without, 90)


@pytest.mark.parametrize("seed", [0, 1])
def test_twice_the_ct_noise_draws_no_false_septa_along_the_muscles_rims(seed):
    # the variant phantom at 30 HU of CT noise (its own is 15): the septum between the muscle
    # groups is then hardly visible, but the filter must not draw false septa along the muscles'
    # rims (with the side tolerance in raw spreads: extensors p90 6.24 px on seed 0, against the
    # rough polygons' 4.29)
    from workbench.contours import parse_document
    from workbench.segmentation.metrics import accuracy_table, match_contours
    from workbench.synthetic.phantom import make_phantom, variant_spec

    phantom = make_phantom(seed, variant_spec(ct_noise_hu=30.0))
    rough, truth = parse_document(phantom.rough["ct"]), parse_document(phantom.truth["ct"])
    fitted = accuracy_table(match_contours(segment_document(phantom.ct, rough), truth))
    drawn = accuracy_table(match_contours(rough, truth))
    for muscle in ("flexors", "extensors"):
        assert fitted[muscle]["median"] < 0.3, (muscle, fitted[muscle])
        assert fitted[muscle]["p90"] < 0.75 * drawn[muscle]["p90"], (muscle, fitted[muscle], drawn[muscle])


def test_septum_parameters_are_checked():
    assert resolve_parameters("muscle").septum_gain > 0
    assert resolve_parameters("bone").septum_gain == 0
    with pytest.raises(WorkbenchError, match="septum_saturation"):
        resolve_parameters("muscle", septum_threshold=5.0, septum_saturation=4.0)
    with pytest.raises(WorkbenchError, match="septum_polarity"):
        resolve_parameters("muscle", septum_polarity="grey")
    with pytest.raises(WorkbenchError, match="septum_gain"):
        resolve_parameters("muscle", septum_gain=-1.0)
