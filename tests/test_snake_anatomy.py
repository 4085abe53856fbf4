"""Issue 11: edges chosen by anatomy, colour cryosections, never worse than the rough polygon.

Both phantoms (the project's and the ``variant`` make: other grey levels and colours, a cortex
2-5 px thick, rotated anatomy, polygons with vertices inside the cortex and up to 6 px
outside), both modalities, every class, against their exact ground truth, the rough polygons
and skimage's ``active_contour`` started from the same polygons; and synthetic slices whose
answer is known by construction.
"""

import numpy as np
import pytest

from workbench.contours import boundary_distances, parse_document, point_to_polyline_distance, resample_closed, self_intersections
from workbench.segmentation.metrics import accuracy_table, match_contours
from workbench.segmentation.segment import segment_document
from workbench.segmentation.snake import VERDICTS, fit, modality_presets, resolve_parameters

from conftest import circle

BONE_SKIN_CT, MUSCLE_CT, CRYO = (0.4, 0.8), (0.5, 1.0), (0.6, 1.2)
LABELS = ("skin", "flexors", "extensors", "radius", "ulna")
CASES = [(make, modality) for make in ("standard", "variant") for modality in ("ct", "cryo")]
# (make, modality, label) -> measured numbers of targets not met yet (strict expected failures)
NOT_YET_MET: dict[tuple[str, str, str], str] = {
}


def target(modality, label):
    if modality == "cryo":
        return CRYO
    return MUSCLE_CT if label in ("flexors", "extensors") else BONE_SKIN_CT


def skimage_fit(image, polygon):
    """skimage's documented settings on the min-max normalised, smoothed luminance slice, the
    polygon resampled to 1 px (as benchmarks/bench_snake.py)."""
    from skimage.filters import gaussian
    from skimage.segmentation import active_contour

    from workbench.segmentation.preprocess import grey_image

    grey = grey_image(image) if image.ndim == 3 else image.astype(np.float32)
    grey = (grey - grey.min()) / max(float(np.ptp(grey)), 1e-9)
    init = resample_closed(np.asarray(polygon, float), spacing=1.0)
    return active_contour(gaussian(grey, sigma=1.0), init, alpha=0.015, beta=10, gamma=0.001, boundary_condition="periodic")


@pytest.fixture(scope="module")
def results(phantom, variant_phantom):
    out = {}
    for make, source in (("standard", phantom), ("variant", variant_phantom)):
        for modality, volume in (("ct", source.ct), ("cryo", source.cryo)):
            rough = parse_document(source.rough[modality])
            truth = parse_document(source.truth[modality])
            fitted = segment_document(volume, rough)
            sk = {label: [] for label in LABELS}
            for contour, (label, polygon, gt) in zip(rough.contours, match_contours(rough, truth)):
                if contour.slice % 2 == 0:  # half the slices: skimage is slow
                    sk[label].append(boundary_distances(skimage_fit(volume.array[contour.slice], polygon), gt))
            out[make, modality] = {
                "fitted": accuracy_table(match_contours(fitted, truth)),
                "rough": accuracy_table(match_contours(rough, truth)),
                "skimage": {label: float(np.median(np.concatenate(d))) for label, d in sk.items()},
                "document": fitted,
            }
    return out


def _case(make, modality, label):
    key = (make, modality, label)
    marks = [pytest.mark.xfail(strict=True, reason=f"not yet met: {NOT_YET_MET[key]}")] if key in NOT_YET_MET else []
    return pytest.param(make, modality, label, marks=marks, id=f"{make}-{modality}-{label}")


@pytest.mark.parametrize("make, modality, label", [_case(m, mod, label) for m, mod in CASES for label in LABELS])
def test_every_class_meets_its_target(results, make, modality, label):
    row = results[make, modality]["fitted"][label]
    median, p90 = target(modality, label)
    assert row["median"] <= median and row["p90"] <= p90, row


@pytest.mark.parametrize("make, modality", CASES)
def test_no_class_ends_worse_than_its_polygon_or_skimage(results, make, modality):
    case = results[make, modality]
    for label in LABELS:
        fitted = case["fitted"][label]["median"]
        assert fitted < case["rough"][label]["median"], (label, case["fitted"][label], case["rough"][label])
        assert fitted < case["skimage"][label], (label, fitted, case["skimage"][label])


@pytest.mark.parametrize("make, modality", CASES)
def test_segment_records_verdicts_and_per_point_confidence(results, make, modality):
    for contour in results[make, modality]["document"].contours:
        record = contour.model_extra["fit"]
        assert record["verdict"] in VERDICTS
        assert record["modality"] == ("cryosection" if modality == "cryo" else "ct")
        confidence = np.asarray(contour.model_extra["confidence"])
        assert confidence.shape == (len(contour.points),) and (confidence >= 0).all() and (confidence <= 1).all()


# ----------------------------------------------------------------------------------------------
# slices whose answer is known by construction
# ----------------------------------------------------------------------------------------------
def ring_image(shape=(96, 96), centre=(48.3, 47.6), outer=20.0, inner=17.0, values=(1000.0, 60.0, 10.0), noise=8.0, seed=1):
    """A bone-like cross-section: marrow (``values[2]``) inside a cortex (``values[0]``) of
    ``outer - inner`` px in soft tissue (``values[1]``), partial volume, blur, noise."""
    return disc_image(shape, [(centre, outer, values[0]), (centre, inner, values[2])], values[1], noise=noise, seed=seed)


def disc_image(shape, discs, background, *, noise=8.0, seed=1):
    """Discs ``[(centre, radius, value), ...]`` painted in turn over ``background``: partial
    volume (8x8 supersampling), blur, noise.  Values may be grey levels or sRGB colours
    (then a ``(Y, X, 3)`` uint8 slice, the blur per channel)."""
    from scipy.ndimage import gaussian_filter

    s = 8
    rows = (np.arange(shape[0] * s) + 0.5) / s - 0.5
    cols = (np.arange(shape[1] * s) + 0.5) / s - 0.5
    r, c = np.meshgrid(rows, cols, indexing="ij")
    channels = np.shape(background)
    fine = np.empty(r.shape + channels)
    fine[...] = background
    for centre, radius, value in discs:
        fine[np.hypot(r - centre[0], c - centre[1]) < radius] = value
    image = fine.reshape(shape[0], s, shape[1], s, *channels).mean((1, 3))
    image = gaussian_filter(image, (0.7, 0.7) + (0,) * len(channels))
    image = image + np.random.default_rng(seed).normal(0, noise, image.shape)
    return np.clip(image, 0, 255).astype(np.uint8) if channels else image.astype(np.float32)


def star_polygon(centre, radius, offsets):
    t = np.linspace(0, 2 * np.pi, len(offsets), endpoint=False)
    rho = radius + np.asarray(offsets, float)
    return np.column_stack([centre[0] + rho * np.sin(t), centre[1] + rho * np.cos(t)])


def test_bone_finds_the_outer_cortical_surface_from_vertices_in_the_cortex_and_marrow():
    # a 3 px cortex: vertices in the cortex, at the marrow edge and in the marrow (its edge is
    # 3 px inside the surface, and a bright-inside edge from the point's side), up to 6 px out
    centre, outer = (48.3, 47.6), 20.0
    image = ring_image(centre=centre, outer=outer, inner=17.0)
    polygon = star_polygon(centre, outer, [-1.5, 6.0, -3.0, 2.0, -2.5, 5.0, -4.0, 1.0, -2.0, 6.0, -3.5, 3.0])
    result = fit(image, polygon, preset="bone")
    d = boundary_distances(result.points, circle(centre, outer))
    assert np.median(d) <= 0.4 and np.percentile(d, 90) <= 0.8, (np.median(d), np.percentile(d, 90))
    assert point_to_polyline_distance(result.points, circle(centre, outer)).max() < 1.5  # nowhere on the marrow edge
    assert result.verdict == "fitted"


@pytest.mark.parametrize("cortex", [1.5, 2.0, 2.5])
def test_a_thin_cortex_is_found_at_its_surface_not_where_its_blur_peaks(cortex):
    # the cortex of 2-5 px, and thinner: blurred, the gradient maximum of a 2 px cortex
    # lies ~0.6 px outside its surface; the blurred-band model of the bone preset puts it back
    centre, outer = (48.3, 47.6), 20.0
    image = ring_image(centre=centre, outer=outer, inner=outer - cortex, values=(1100.0, 55.0, 10.0))
    polygon = star_polygon(centre, outer, np.random.default_rng(0).uniform(-2.0, 4.0, 12))
    truth = circle(centre, outer)
    d = boundary_distances(fit(image, polygon, preset="bone").points, truth)
    assert np.median(d) <= 0.2 and np.percentile(d, 90) <= 0.5, (np.median(d), np.percentile(d, 90))
    at_gradient_maximum = fit(image, polygon, preset="bone", band_model_width=0.0).points
    assert np.median(boundary_distances(at_gradient_maximum, truth)) > 0.3  # the case tests the model


def _meets_the_target_where_the_strongest_edge_fails(image, polygon, preset, truth):
    """The preset's fit meets the CT target (median 0.4 / p90 0.8 px); the same fit taking the
    strongest edge does not (p90 > 1 px): the case is a real test of the order rule."""
    d = boundary_distances(fit(image, polygon, preset=preset).points, truth)
    assert np.median(d) <= 0.4 and np.percentile(d, 90) <= 0.8, (np.median(d), np.percentile(d, 90))
    strongest = fit(image, polygon, preset=preset, edge_rule="strongest")
    assert np.percentile(boundary_distances(strongest.points, truth), 90) > 1.0


def test_bone_takes_its_own_surface_not_a_stronger_bright_band_outside_it():
    # a subcutaneous bone: marrow | 3 px cortex | 4 px fat | 3 px of skin as bright as the
    # cortex (as a cryosection's colour projection may make it; or a tendon, the next bone) |
    # a dark background, whose edge is the strongest; the polygon's vertices on that side lie
    # in the skin
    centre, outer = (48.3, 47.6), 20.0
    body = (centre[0], centre[1] + outer + 7.0 - 60.0)  # a body of radius 60 whose skin passes the bone
    discs = [(body, 60.0, 900.0), (body, 57.0, 60.0), (centre, outer, 1000.0), (centre, outer - 3.0, 10.0)]
    image = disc_image((96, 96), discs, -500.0)
    polygon = star_polygon(centre, outer, [6.0, 5.0, 1.0, -1.5, 2.0, -2.0, 1.5, -1.0, 2.5, -2.5, 1.0, 5.5])
    _meets_the_target_where_the_strongest_edge_fails(image, polygon, "bone", circle(centre, outer))


def test_thin_bone_keeps_its_surface_not_the_opposite_cortex_across_the_marrow():
    # a 7 px bone, vertices down in its marrow: inwards, across the marrow, the opposite
    # cortex has an edge of the right sides (band inside, dark outside) -- facing the marrow,
    # which the cortex encloses, not the exterior
    centre, outer = (48.3, 47.6), 7.0
    image = ring_image(centre=centre, outer=outer, inner=4.0)
    polygon = star_polygon(centre, outer, [-4.0, 1.0, -3.5, 2.0, -4.0, 0.0, -3.0, 2.5])
    result = fit(image, polygon, preset="bone")
    d = boundary_distances(result.points, circle(centre, outer))
    assert np.median(d) <= 0.4 and np.percentile(d, 90) <= 0.8, (np.median(d), np.percentile(d, 90))


def test_skin_takes_the_outermost_edge_not_the_stronger_scalp_on_skull():
    # air | 4 px of scalp (70) | a bright skull (200) | brain: the scalp/skull edge is the stronger
    centre, skin = (64.0, 64.2), 40.0
    image = ring_image(shape=(128, 128), centre=centre, outer=skin, inner=skin - 4.0, values=(70.0, 2.0, 200.0), noise=3.0)
    image = np.where(np.hypot(*np.mgrid[:128, :128] - np.array(centre)[:, None, None]) < skin - 9.0, 90.0, image).astype(np.float32)
    polygon = star_polygon(centre, skin, [-4.0, 3.0, -3.5, 5.0, -4.5, 2.0, -3.0, 4.0, -4.0, 3.0, -2.5, 5.0])
    _meets_the_target_where_the_strongest_edge_fails(image, polygon, "skin", circle(centre, skin))


def test_skin_is_the_body_s_edge_not_a_sheet_lying_on_it():
    # body (65) | 2.5 px of air | a 3 px sheet (45) under the lower half, as a head rest's
    # cloth on the real CT | air; half the polygon's vertices there lie beyond the sheet.  The
    # sheet's edge against the air borders the background and is the outermost; behind it lies
    # air again, not the body.  Before the skin rule required the body 1-2 side offsets in:
    # median / p90 2.64 / 5.80 px
    centre, skin, gap, sheet = (64.0, 64.2), 40.0, 2.5, 3.0
    wrapped = disc_image((128, 128), [(centre, skin + gap + sheet, 45.0), (centre, skin + gap, 4.0), (centre, skin, 65.0)], 4.0, noise=6.0)
    bare = disc_image((128, 128), [(centre, skin, 65.0)], 4.0, noise=6.0)
    image = np.where(np.mgrid[:128, :128][0] > centre[0], wrapped, bare)
    angles = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    offsets = [-3.0, 2.0, -2.5, 3.0, -2.0, 2.5, -3.0, 2.0, -2.0, 3.0, -2.5, 2.0]
    offsets = [gap + sheet + 1.5 if np.sin(a) > 0 and k % 2 else o for k, (o, a) in enumerate(zip(offsets, angles))]
    result = fit(image, star_polygon(centre, skin, offsets), preset="skin")
    d = boundary_distances(result.points, circle(centre, skin))
    assert np.median(d) <= 0.4 and np.percentile(d, 90) <= 0.8, (np.median(d), np.percentile(d, 90))
    assert result.converged


def test_white_cortex_on_yellow_fat_of_equal_luminance_is_found_in_colour():
    from workbench.synthetic.phantom import COLOURS_VARIANT
    from workbench.segmentation.preprocess import grey_image

    cortex, fat, marrow = (np.asarray(COLOURS_VARIANT[k], float) for k in ("cortex", "fat", "marrow"))
    lum = [float(grey_image(c.reshape(1, 1, 3))[0, 0]) for c in (cortex, fat)]
    assert abs(lum[0] - lum[1]) < 2.0  # luminance does not separate them
    centre, outer = (48.3, 47.6), 20.0
    weights = ring_image(centre=centre, outer=outer, inner=16.5, values=(1.0, 0.0, 2.0), noise=0.0)
    rgb = np.where(weights[..., None] <= 1.0, fat + (cortex - fat) * weights[..., None], cortex + (marrow - cortex) * (weights[..., None] - 1.0))
    rgb = np.clip(rgb + np.random.default_rng(3).normal(0, 5.0, rgb.shape), 0, 255).astype(np.uint8)
    polygon = star_polygon(centre, outer, [-2.0, 5.0, -3.0, 3.0, -1.0, 6.0, -2.5, 2.0, -3.5, 4.0, -1.5, 5.5])
    result = fit(rgb, polygon, preset="bone")
    d = boundary_distances(result.points, circle(centre, outer))
    assert np.median(d) < 0.4 and np.percentile(d, 90) < 0.8, (np.median(d), np.percentile(d, 90))
    assert resolve_parameters("bone", "cryosection").channel == "auto"


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_subcutaneous_bone_on_a_cryosection_keeps_its_cortex_not_the_skin_beside_it(seed):
    # the variant phantom's colours: muscle | white cortex (3 px) over yellow marrow | 2 px of
    # fat | 2 px of pale skin | blue embedding medium; the polygon's vertices on the skin side
    # lie on the skin.  The colour projection brings the skin within a third of the cortex's
    # level, so at the midpoint the skin is band and its outer edge passes for the cortex's
    from workbench.synthetic.phantom import COLOURS_VARIANT

    colours = {k: np.asarray(v, float) for k, v in COLOURS_VARIANT.items()}
    centre, outer, radius = (48.3, 47.6), 14.0, 80.0
    body = (centre[0], centre[1] + outer + 4.0 - radius)
    discs = [(body, radius, colours["skin"]), (body, radius - 2.0, colours["fat"]), (body, radius - 6.0, colours["muscle"]),
             (centre, outer, colours["cortex"]), (centre, outer - 3.0, colours["marrow"])]
    rgb = disc_image((96, 96), discs, colours["medium"], noise=5.0, seed=0)
    offsets = np.random.default_rng(seed).uniform(-2.0, 2.0, 12)
    offsets[[11, 0, 1]] = 2.0  # towards the skin
    polygon = star_polygon(centre, outer, offsets)
    truth = circle(centre, outer)
    assert resolve_parameters("bone", "cryosection").band_level == 0.7
    d = boundary_distances(fit(rgb, polygon, preset="bone").points, truth)
    assert np.median(d) <= 0.6 and np.percentile(d, 90) <= 1.2, (np.median(d), np.percentile(d, 90))
    at_midpoint = boundary_distances(fit(rgb, polygon, preset="bone", band_level=0.5).points, truth)
    assert np.percentile(at_midpoint, 90) > 2.0  # the case tests the band level


def test_the_band_tissue_is_the_palest_of_the_structure_s_colours():
    # Lab colours inside a bone's polygon: white cortex, yellow marrow (the fat's colour) and the
    # blur of the cortex into red muscle, nearest the outline; outside: muscle, some blur, fat
    from workbench.segmentation.snake import _band_tissue

    rng = np.random.default_rng(0)
    cortex, marrow, muscle, fat = np.array([85.0, 2.0, 5.0]), np.array([72.0, 8.0, 46.0]), np.array([39.0, 42.0, 27.0]), np.array([86.0, -1.0, 34.0])
    blend = 0.5 * (cortex + muscle)

    def samples(colour, count):
        return colour + rng.normal(0, 2.0, (count, 3))

    inner = np.vstack([samples(cortex, 300), samples(marrow, 400), samples(blend, 300)]).astype(np.float32)
    outer = np.vstack([samples(muscle, 700), samples(blend, 100), samples(fat, 200)]).astype(np.float32)
    picked = _band_tissue(inner, outer)
    assert len(picked) == 300
    assert np.abs(picked.mean(axis=0) - cortex).max() < 0.5


@pytest.mark.parametrize("preset", ["bone", "skin", "muscle", "fascia"])
@pytest.mark.parametrize("colour", [False, True])
def test_a_slice_without_any_edge_keeps_the_rough_polygon_and_says_so(preset, colour):
    rng = np.random.default_rng(7)
    shape = (120, 120)
    image = (100.0 + rng.normal(0, 6.0, shape + ((3,) if colour else ()))).astype(np.float32)
    if colour:
        image = np.clip(image, 0, 255).astype(np.uint8)
    polygon = star_polygon((60.0, 60.0), 30.0, rng.uniform(-3, 3, 11))
    result = fit(image, polygon, preset=preset)
    assert result.verdict == "failed: kept the rough polygon"
    assert point_to_polyline_distance(result.points, polygon).max() <= 1.0
    assert (result.confidence == 0).all() and result.weak.all()


def test_excursion_is_bounded_in_mm():
    centre = (48.3, 47.6)
    image = ring_image(centre=centre, outer=20.0, inner=17.0)
    polygon = star_polygon(centre, 26.0, [0.0] * 12)  # 6 px outside the bone everywhere
    free = fit(image, polygon, preset="bone", spacing=0.5)  # 6 mm = 12 px: the leash (10 px) binds
    bounded = fit(image, polygon, preset="bone", spacing=2.0)  # 6 mm = 3 px
    assert np.median(boundary_distances(free.points, circle(centre, 20.0))) < 0.3
    assert point_to_polyline_distance(bounded.points, polygon).max() <= 3.0 + 0.05


def test_fits_never_cross_themselves():
    centre = (48.3, 47.6)
    image = ring_image(centre=centre, outer=20.0, inner=17.0, noise=25.0)
    rng = np.random.default_rng(5)
    for _ in range(5):
        polygon = star_polygon(centre, 20.0, rng.uniform(-6, 6, 9))
        if len(self_intersections(polygon)):
            continue
        assert not len(self_intersections(fit(image, polygon, preset="bone").points))


def test_every_preset_has_a_variant_per_modality():
    table = modality_presets()
    for (name, modality), params in table.items():
        assert params == resolve_parameters(name, modality)
    assert {m for _, m in table} == {"ct", "cryosection"}
    assert resolve_parameters("skin", "cryosection").channel == "auto"
    assert resolve_parameters("bone").edge_rule_name == "cortex" and resolve_parameters("skin").edge_rule_name == "outermost"
    assert resolve_parameters("bone", edge_rule="strongest").edge_rule == 1
