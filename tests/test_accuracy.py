"""Snakes against the phantom's ground truth (targets of issue 2)."""

import numpy as np
import pytest

from workbench.contours import boundary_distances, parse_document
from workbench.segmentation.metrics import accuracy_table, match_contours
from workbench.segmentation.segment import segment_document

TARGETS = {  # (modality, label): (median px, p90 px)
    ("ct", "skin"): (0.4, 0.8), ("ct", "radius"): (0.4, 0.8), ("ct", "ulna"): (0.4, 0.8),
    ("ct", "flexors"): (0.5, 1.0), ("ct", "extensors"): (0.5, 1.0),
    ("cryo", "skin"): (0.6, 1.2), ("cryo", "flexors"): (0.6, 1.2), ("cryo", "extensors"): (0.6, 1.2),
}
# targets not met yet: (modality, label) -> the measured numbers, e.g. "median 0.07, p90 1.94"
# (strict expected failures, so that they turn red once met).  The CT muscles' p90 was 1.94 /
# 1.62 px on seed 0 until the septum between them (a 50 HU, 0.6 mm line under 12 HU noise,
# about half the noise per pixel) was drawn in by workbench.segmentation.septum: then 0.67 /
# 0.82, and 0.63 / 0.64 since the phantom paints the septum without a seam of fat beside it.
NOT_YET_MET: dict[tuple[str, str], str] = {}
MUSCLES = ("flexors", "extensors")


def _target(key):
    if key in NOT_YET_MET:
        reason = f"target {TARGETS[key][0]}/{TARGETS[key][1]} px not yet met: {NOT_YET_MET[key]} (issue 2)"
        return pytest.param(key, marks=pytest.mark.xfail(strict=True, reason=reason), id="-".join(key))
    return pytest.param(key, id="-".join(key))


@pytest.fixture(scope="module")
def tables(phantom):
    result = {}
    for modality, volume in (("ct", phantom.ct), ("cryo", phantom.cryo)):
        rough = parse_document(phantom.rough[modality])
        fitted = segment_document(volume, rough)
        result[modality] = accuracy_table(match_contours(fitted, parse_document(phantom.truth[modality])))
        result[modality + "_rough"] = accuracy_table(match_contours(rough, parse_document(phantom.truth[modality])))
    return result


@pytest.mark.parametrize("key", [_target(key) for key in sorted(TARGETS)])
def test_accuracy_targets(tables, key):
    modality, label = key
    median, p90 = TARGETS[key]
    row = tables[modality][label]
    assert row["median"] <= median and row["p90"] <= p90, row


@pytest.mark.parametrize("modality", ["ct", "cryo"])
def test_fit_improves_on_the_rough_polygons_everywhere(tables, modality):
    for label, row in tables[modality].items():
        rough = tables[modality + "_rough"][label]
        assert row["median"] < 0.5 * rough["median"], (label, row, rough)


def _muscle_distances(volume, rough, truth, *, neighbours):
    fitted = segment_document(volume, rough, neighbours=neighbours)
    pairs = [pair for pair in match_contours(fitted, truth) if pair[0] in MUSCLES]
    return np.concatenate([boundary_distances(points, reference) for _, points, reference in pairs])


def test_neighbour_reinforcement_costs_the_touching_muscles_nothing(phantom):
    # the neighbours pull only where a slice's own edge is weak (tests/test_snake.py); where the
    # septum filter finds the septum on every slice, the fits of the touching muscles need no
    # help and the pull must not drag them off the septum
    rough = parse_document(phantom.rough["ct"])
    rough = rough.model_copy(update={"contours": [c for c in rough.contours if c.label in MUSCLES]})
    truth = parse_document(phantom.truth["ct"])
    alone = _muscle_distances(phantom.ct, rough, truth, neighbours=False)
    helped = _muscle_distances(phantom.ct, rough, truth, neighbours=True)
    assert np.percentile(helped, 90) <= np.percentile(alone, 90) + 0.02
    assert np.median(helped) <= np.median(alone) + 0.01
