"""segment_document: block-wise edge volumes and lazy (zarr) volumes give the same fits."""

import numpy as np
import pytest

from workbench.contours import parse_document
from workbench.errors import WorkbenchError
from workbench.io import read_volume, write_volume
from workbench.segmentation.segment import segment_document


def _points(document):
    return [c.array() for c in document.contours]


@pytest.fixture(scope="module")
def ct_document(phantom):
    rough = parse_document(phantom.rough["ct"])
    return rough.model_copy(update={"contours": [c for c in rough.contours if c.label in ("radius", "flexors")]})


@pytest.fixture(scope="module")
def whole(phantom, ct_document):
    return segment_document(phantom.ct, ct_document)


def test_blocks_of_a_few_slices_give_the_fits_of_one_block(phantom):
    # bone and skin: their edge volumes depend on the slices alone (a septum preset learns its
    # tissue over the polygons of each block, so its blocks differ slightly by design)
    rough = parse_document(phantom.rough["ct"])
    document = rough.model_copy(update={"contours": [c for c in rough.contours if c.label in ("radius", "skin")]})
    per_slice = 24 * phantom.ct.shape[1] * phantom.ct.shape[2]
    blocked = segment_document(phantom.ct, document, memory_budget=5 * per_slice)  # blocks of 3 slices
    for a, b in zip(_points(segment_document(phantom.ct, document)), _points(blocked)):
        np.testing.assert_array_equal(a, b)


def test_a_zarr_volume_is_read_lazily_and_fits_the_same(phantom, ct_document, whole, tmp_path):
    write_volume(phantom.ct, tmp_path / "ct.zarr")
    lazy = read_volume(tmp_path / "ct.zarr")
    assert lazy.is_lazy and lazy.spacing == phantom.ct.spacing and lazy.origin == phantom.ct.origin
    fitted = segment_document(lazy, ct_document)
    for a, b in zip(_points(whole), _points(fitted)):
        np.testing.assert_array_equal(a, b)


def test_non_finite_slices_of_a_lazy_volume_are_reported(phantom, ct_document, tmp_path):
    array = phantom.ct.array.astype(np.float32)
    array[ct_document.contours[0].slice, 5, 5] = np.nan
    write_volume(phantom.ct.with_array(array), tmp_path / "bad.zarr")
    with pytest.raises(WorkbenchError, match="NaN"):
        segment_document(read_volume(tmp_path / "bad.zarr"), ct_document)
