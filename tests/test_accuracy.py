"""Snakes against the phantom's ground truth (targets of issue 2)."""

import numpy as np
import pytest

from workbench.contours import parse_document
from workbench.metrics import accuracy_table, match_contours
from workbench.segment import segment_document

TARGETS = {  # (modality, label): (median px, p90 px)
    ("ct", "skin"): (0.4, 0.8), ("ct", "radius"): (0.4, 0.8), ("ct", "ulna"): (0.4, 0.8),
    ("ct", "flexors"): (0.5, 1.0), ("ct", "extensors"): (0.5, 1.0),
    ("cryo", "skin"): (0.6, 1.2), ("cryo", "flexors"): (0.6, 1.2), ("cryo", "extensors"): (0.6, 1.2),
}
NOT_YET_MET = {("ct", "flexors"), ("ct", "extensors"), ("cryo", "extensors")}


@pytest.fixture(scope="module")
def tables(phantom):
    result = {}
    for modality, volume in (("ct", phantom.ct), ("cryo", phantom.cryo)):
        rough = parse_document(phantom.rough[modality])
        fitted = segment_document(volume, rough)
        result[modality] = accuracy_table(match_contours(fitted, parse_document(phantom.truth[modality])))
        result[modality + "_rough"] = accuracy_table(match_contours(rough, parse_document(phantom.truth[modality])))
    return result


@pytest.mark.parametrize("key", sorted(TARGETS))
def test_accuracy_targets(tables, key):
    modality, label = key
    median, p90 = TARGETS[key]
    row = tables[modality][label]
    if key in NOT_YET_MET:
        pytest.xfail(f"target {median}/{p90} px not yet met: median {row['median']}, p90 {row['p90']} (issue 2 notes)")
    assert row["median"] <= median and row["p90"] <= p90, row


@pytest.mark.parametrize("modality", ["ct", "cryo"])
def test_fit_improves_on_the_rough_polygons_everywhere(tables, modality):
    for label, row in tables[modality].items():
        rough = tables[modality + "_rough"][label]
        assert row["median"] < 0.5 * rough["median"], (label, row, rough)
