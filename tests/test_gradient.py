import numpy as np
import pytest
from scipy import ndimage

from workbench.segmentation.gradient import sobel3d
from workbench.volume import Volume


def reference(volume, spacing, weight):
    parts = [ndimage.sobel(volume.astype(np.float64), axis=a, mode="nearest") / (32 * spacing[a]) for a in range(3)]
    parts[0] *= weight
    return np.stack(parts)


@pytest.mark.parametrize("shape", [(1, 9, 11), (2, 7, 6), (5, 12, 13), (37, 40, 33)])
@pytest.mark.parametrize("spacing,weight", [((1, 1, 1), 1.0), ((2.5, 0.5, 0.7), 0.3), ((1.2, 0.8, 0.8), 0.0)])
def test_components_equal_scipy_definition(shape, spacing, weight):
    volume = np.random.default_rng(1).normal(size=shape).astype(np.float32)
    result = sobel3d(volume, spacing=spacing, transverse_weight=weight)
    assert result.dtype == np.float32 and result.shape == (3,) + shape
    np.testing.assert_allclose(result, reference(volume, spacing, weight), atol=2e-6, rtol=1e-5)


def test_magnitude_and_volume_spacing():
    array = np.random.default_rng(2).integers(0, 4000, (20, 24, 25)).astype(np.uint16)
    volume = Volume(array, spacing=(2.0, 0.5, 0.6))
    expected = np.sqrt((reference(array, (2.0, 0.5, 0.6), 0.5) ** 2).sum(0))
    magnitude = sobel3d(volume, transverse_weight=0.5, magnitude=True)
    np.testing.assert_allclose(magnitude, expected, rtol=1e-5, atol=1e-3)


def test_threads_match_single_worker_and_out_is_used():
    volume = np.random.default_rng(3).random((64, 30, 31), dtype=np.float32)
    single = sobel3d(volume, workers=1)
    out = np.empty_like(single)
    parallel = sobel3d(volume, workers=4, out=out)
    assert parallel is out
    np.testing.assert_array_equal(single, parallel)


def test_two_dimensional_image_has_no_transverse_component():
    image = np.random.default_rng(4).random((20, 21), dtype=np.float32)
    result = sobel3d(image)
    assert result.shape == (3, 1, 20, 21)
    assert np.all(result[0] == 0)
    np.testing.assert_allclose(result[2, 0], ndimage.sobel(image, axis=1, mode="nearest") * 4 / 32, rtol=1e-5, atol=1e-6)


def test_linear_ramp_gives_its_slope_in_mm():
    z, y, x = np.meshgrid(np.arange(6), np.arange(7), np.arange(8), indexing="ij")
    volume = (3.0 * z * 2.5 + 2.0 * y * 0.5 - 1.0 * x * 0.4).astype(np.float32)  # in mm units
    g = sobel3d(volume, spacing=(2.5, 0.5, 0.4))
    inner = (slice(1, -1),) * 3
    np.testing.assert_allclose(g[0][inner], 3.0, rtol=1e-5)
    np.testing.assert_allclose(g[1][inner], 2.0, rtol=1e-5)
    np.testing.assert_allclose(g[2][inner], -1.0, rtol=1e-5)


def test_bad_input():
    from workbench.errors import WorkbenchError

    with pytest.raises(WorkbenchError, match="grey"):
        sobel3d(np.zeros((2, 3, 4, 3)))
    with pytest.raises(WorkbenchError, match="spacing"):
        sobel3d(np.zeros((2, 3, 4)), spacing=(1, 0, 1))


@pytest.mark.parametrize("magnitude", [False, True])
def test_chunked_dask_input_matches_the_in_memory_result(magnitude):
    da = pytest.importorskip("dask.array")
    volume = np.random.default_rng(3).normal(size=(23, 31, 40)).astype(np.float32)
    chunked = da.from_array(volume, chunks=(7, 12, 15))  # blocks smaller than the volume in every axis
    lazy = sobel3d(chunked, spacing=(2.0, 0.5, 0.7), transverse_weight=0.4, magnitude=magnitude)
    assert type(lazy).__module__.startswith("dask")
    expected = sobel3d(volume, spacing=(2.0, 0.5, 0.7), transverse_weight=0.4, magnitude=magnitude)
    np.testing.assert_allclose(lazy.compute(), expected, rtol=1e-5, atol=1e-5)


def test_zarr_volume_round_trip_through_sobel(tmp_path):
    da = pytest.importorskip("dask.array")
    pytest.importorskip("zarr")
    volume = np.random.default_rng(4).normal(size=(20, 24, 24)).astype(np.float32)
    da.from_array(volume, chunks=(5, 24, 24)).to_zarr(str(tmp_path / "v.zarr"))
    sobel3d(da.from_zarr(str(tmp_path / "v.zarr")), magnitude=True).to_zarr(str(tmp_path / "g.zarr"))
    stored = np.asarray(da.from_zarr(str(tmp_path / "g.zarr")))
    from scipy import ndimage

    reference = np.sqrt(sum((ndimage.sobel(volume.astype(float), axis=a, mode="nearest") / 32) ** 2 for a in range(3)))
    np.testing.assert_allclose(stored, reference, rtol=1e-4, atol=1e-4)
