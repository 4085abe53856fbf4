import numpy as np
import pytest
from scipy import ndimage

from workbench.segmentation import preprocess
from workbench.volume import Volume

DIRECTION = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


@pytest.mark.parametrize("axis", ["axial", "coronal", "sagittal"])
def test_reorient_keeps_every_voxel_in_place(axis):
    array = np.random.default_rng(0).random((4, 5, 6))
    volume = Volume(array, spacing=(2.0, 0.5, 0.7), origin=(1.0, -2.0, 3.0), direction=DIRECTION)
    turned = preprocess.reorient(volume, axis)
    axis_index = ["axial", "coronal", "sagittal"].index(axis)
    assert turned.shape[0] == array.shape[axis_index]
    rng = np.random.default_rng(1)
    for _ in range(10):
        index = tuple(rng.integers(0, n) for n in turned.shape)
        point = turned.index_to_physical(index)
        original = np.rint(volume.physical_to_index(point)).astype(int)
        assert turned.array[index] == array[tuple(original)]
    back = preprocess.undo_reorient(turned, axis)
    np.testing.assert_array_equal(back.array, array)
    np.testing.assert_allclose(back.direction, DIRECTION)


def test_gaussian_is_in_millimetres():
    array = np.random.default_rng(2).random((20, 30, 30)).astype(np.float32)
    volume = Volume(array, spacing=(2.0, 0.5, 0.5))
    smoothed = preprocess.gaussian(volume, sigma_mm=1.0).array
    expected = ndimage.gaussian_filter(array, (0.5, 2.0, 2.0), mode="nearest")
    inner = (slice(4, -4), slice(8, -8), slice(8, -8))
    assert np.abs(smoothed[inner] - expected[inner]).max() < 0.02


def test_downsample_spacing_extent_and_mean():
    array = np.random.default_rng(3).random((8, 40, 40)).astype(np.float32)
    volume = Volume(array, spacing=(1.0, 0.5, 0.5), origin=(0.0, 0.0, 0.0))
    small = preprocess.downsample(volume, factors=(1, 2, 2))
    assert small.shape == (8, 20, 20) and small.spacing == (1.0, 1.0, 1.0)
    assert small.origin == pytest.approx((0.25, 0.25, 0.0))
    assert small.array.mean() == pytest.approx(array.mean(), abs=0.01)
    assert small.array.std() < array.std()  # anti-aliased


def test_window_level_median_edge_preserving():
    volume = Volume(np.array([[[-1000.0, 40.0, 240.0, 2000.0]]]))
    np.testing.assert_allclose(preprocess.window_level(volume, window=400, level=40).array, [[[0, 0.5, 1, 1]]])
    noisy = np.zeros((1, 21, 21), np.float32)
    noisy[0, 10, 10] = 100
    assert preprocess.median(Volume(noisy), radius=1).array.max() == 0
    step = np.zeros((1, 20, 20), np.float32)
    step[:, :, 10:] = 100
    step += np.random.default_rng(4).normal(0, 5, step.shape).astype(np.float32)
    smoothed = preprocess.edge_preserving(Volume(step), iterations=10).array
    assert smoothed[0, :, :8].std() < step[0, :, :8].std()
    assert smoothed[0, :, 11:].mean() - smoothed[0, :, :9].mean() > 90


def test_colour_to_grey():
    rgb = np.zeros((1, 2, 2, 3), np.uint8)
    rgb[0, 0, 0] = (142, 40, 42)
    rgb[0, 1, 1] = (232, 204, 122)
    volume = Volume(rgb)
    luminance = preprocess.to_grey(volume).array
    assert luminance[0, 0, 0] == pytest.approx(0.299 * 142 + 0.587 * 40 + 0.114 * 42, abs=1e-3)
    assert preprocess.to_grey(volume, channel="red").array[0, 1, 1] == 232
    distance = preprocess.to_grey(volume, channel="colour_distance", colour=(142, 40, 42)).array
    assert distance[0, 0, 0] == pytest.approx(0.0, abs=1e-3) and distance[0, 1, 1] > 30


def test_map_slices_runs_per_slice_on_dask_and_numpy_alike():
    import cv2

    da = pytest.importorskip("dask.array")
    volume = np.random.default_rng(5).normal(size=(9, 30, 33)).astype(np.float32)

    def blur(image):
        return cv2.GaussianBlur(image, (0, 0), 1.5, borderType=cv2.BORDER_REPLICATE)

    from workbench.segmentation.preprocess import map_slices

    expected = np.stack([blur(image) for image in volume])
    np.testing.assert_array_equal(map_slices(blur, volume), expected)
    # chunks that split slices in-plane are merged first, so every slice is blurred whole
    lazy = map_slices(blur, da.from_array(volume, chunks=(2, 10, 11)))
    np.testing.assert_array_equal(lazy.compute(), expected)


@pytest.mark.parametrize("dtype, radius", [(np.int16, 3), (np.float32, 4), (np.uint16, 2), (np.uint8, 5), (np.float64, 1)])
def test_median_of_any_radius_and_type_is_the_in_plane_median(dtype, radius):
    """Issue 18: a radius above 2 on CT (int16) crashed in OpenCV, which takes only 8-bit pixels for large windows."""
    array = (np.random.default_rng(5).random((3, 24, 26)) * 200).astype(dtype)
    filtered = preprocess.median(Volume(array), radius=radius).array
    expected = ndimage.median_filter(array, size=(1, 2 * radius + 1, 2 * radius + 1), mode="nearest")
    assert filtered.dtype == dtype
    np.testing.assert_array_equal(filtered, expected)


@pytest.mark.parametrize("call, needle", [
    (lambda v: preprocess.median(v, radius=100_000), "median radius must be a number of pixels in [1, 50], got 100000"),
    (lambda v: preprocess.median(v, radius=20), "the 41 px window is larger than the 24x26 slices"),
    (lambda v: preprocess.median(v, radius=True), "got true"),
    (lambda v: preprocess.gaussian(v, sigma_mm=-1), "gaussian sigma_mm must be a number of mm in [0, 1000], got -1"),
    (lambda v: preprocess.downsample(v, factors=(1000, 1000, 1000)), "fewer than 2 voxels"),
    (lambda v: preprocess.downsample(v, factors=(1, float("nan"), 2)), "downsampling factor must be a factor in [1, 1000], got nan"),
    (lambda v: preprocess.window_level(v, window=float("inf"), level=0), "window must be a window width"),
    (lambda v: preprocess.edge_preserving(v, iterations=-2), "edge_preserving iterations must be a number of iterations"),
])
def test_nonsense_filter_parameters_are_one_line_errors(call, needle):
    from workbench.errors import WorkbenchError

    with pytest.raises(WorkbenchError) as error:
        call(Volume(np.zeros((3, 24, 26), np.float32)))
    assert needle in str(error.value) and "\n" not in str(error.value)
