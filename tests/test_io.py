import numpy as np
import pytest

from workbench.errors import WorkbenchError
from workbench.io import read_volume, write_volume, write_slice_directory, atomic_path, natural_key
from workbench.volume import Volume

ROTATION = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def sample_volume(dtype=np.int16, colour=False):
    rng = np.random.default_rng(0)
    shape = (4, 9, 11) + ((3,) if colour else ())
    array = rng.integers(0, 200, shape).astype(dtype)
    return Volume(array, spacing=(2.5, 0.7, 0.6), origin=(-10.0, 5.5, 3.25), direction=ROTATION)


@pytest.mark.parametrize("suffix", [".nii", ".nii.gz", ".mha", ".mhd", ".nrrd"])
def test_3d_formats_round_trip_geometry(tmp_path, suffix):
    volume = sample_volume()
    path = write_volume(volume, tmp_path / f"v{suffix}")
    back = read_volume(path)
    np.testing.assert_array_equal(back.array, volume.array)
    np.testing.assert_allclose(back.spacing, volume.spacing, rtol=1e-6)
    np.testing.assert_allclose(back.origin, volume.origin, atol=1e-5)
    np.testing.assert_allclose(back.direction, volume.direction, atol=1e-6)
    # a physical point maps to the same voxel
    np.testing.assert_allclose(back.index_to_physical([1, 2, 3]), volume.index_to_physical([1, 2, 3]), atol=1e-4)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_multipage_tiff_and_colour_nifti(tmp_path):
    volume = sample_volume(np.uint8)
    write_volume(volume, tmp_path / "v.tif")
    np.testing.assert_array_equal(read_volume(tmp_path / "v.tif").array, volume.array)
    colour = sample_volume(np.uint8, colour=True)
    write_volume(colour, tmp_path / "c.nii.gz")
    back = read_volume(tmp_path / "c.nii.gz")
    assert back.is_colour and back.array.shape == colour.array.shape
    np.testing.assert_array_equal(back.array, colour.array)


def test_dicom_series_round_trip(tmp_path):
    volume = sample_volume()
    folder = write_volume(volume, tmp_path / "series.dcm")
    back = read_volume(folder)
    np.testing.assert_array_equal(back.array, volume.array)
    np.testing.assert_allclose(back.spacing, volume.spacing, rtol=1e-5)
    np.testing.assert_allclose(back.origin, volume.origin, atol=1e-4)
    np.testing.assert_allclose(back.direction, volume.direction, atol=1e-5)


@pytest.mark.parametrize("fmt,dtype,colour", [("png", np.uint8, False), ("png", np.uint16, False), ("png", np.uint8, True),
                                              ("tif", np.uint16, True), ("bmp", np.uint8, False), ("exr", np.float32, False)])
def test_slice_directories(tmp_path, fmt, dtype, colour):
    volume = sample_volume(dtype, colour)
    write_slice_directory(volume, tmp_path / "s", slice_format=fmt)
    back = read_volume(tmp_path / "s", spacing=(3.0, 0.5, 0.5))
    np.testing.assert_array_equal(back.array, volume.array)
    assert back.array.dtype == dtype and back.spacing == (3.0, 0.5, 0.5)


def test_jpeg_slices_are_read_lossy_but_close(tmp_path):
    volume = sample_volume(np.uint8)
    smooth = volume.with_array(np.full_like(volume.array, 120))
    write_slice_directory(smooth, tmp_path / "j", slice_format="jpg")
    assert np.abs(read_volume(tmp_path / "j").array.astype(int) - 120).max() <= 2


def test_natural_sort_order(tmp_path):
    import OpenImageIO as oiio

    folder = tmp_path / "n"
    folder.mkdir()
    for index in (10, 2, 1):
        out = oiio.ImageOutput.create(str(folder / f"img_{index}.png"))
        out.open(str(folder / f"img_{index}.png"), oiio.ImageSpec(4, 3, 1, oiio.UINT8))
        out.write_image(np.full((3, 4), index, np.uint8))
        out.close()
    assert list(read_volume(folder).array[:, 0, 0]) == [1, 2, 10]
    assert sorted(["s10", "s2", "s1"], key=natural_key) == ["s1", "s2", "s10"]


def test_bad_inputs_name_the_file(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(WorkbenchError, match="empty.*no slice images"):
        read_volume(tmp_path / "empty")
    corrupt = tmp_path / "corrupt"
    corrupt.mkdir()
    write_slice_directory(sample_volume(np.uint8), corrupt)
    data = (corrupt / "slice_001.png").read_bytes()
    (corrupt / "slice_001.png").write_bytes(data[: len(data) // 2])
    with pytest.raises(WorkbenchError, match="slice_001.png"):
        read_volume(corrupt)
    mixed = tmp_path / "mixed"
    write_slice_directory(sample_volume(np.uint8), mixed)
    write_slice_directory(Volume(np.zeros((1, 5, 5), np.uint8)), tmp_path / "other")
    (tmp_path / "other" / "slice_000.png").rename(mixed / "slice_009.png")
    with pytest.raises(WorkbenchError, match="slice_009.png.*5x5"):
        read_volume(mixed)
    (tmp_path / "junk.nii.gz").write_bytes(b"not a volume")
    with pytest.raises(WorkbenchError, match="junk.nii.gz"):
        read_volume(tmp_path / "junk.nii.gz")
    nan = Volume(np.full((2, 3, 3), np.nan, np.float32))
    write_volume(nan, tmp_path / "nan.mha")
    with pytest.raises(WorkbenchError, match="non-finite"):
        read_volume(tmp_path / "nan.mha")
    with pytest.raises(WorkbenchError, match="no such file"):
        read_volume(tmp_path / "missing.nii")


def test_atomic_write_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "out.json"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_text("partial")
            raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.json"]
