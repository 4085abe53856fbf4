"""Preprocessing: make the data readable, reduce resolution, enhance by filtering.

Pure functions ``Volume -> Volume`` (new arrays, geometry carried along).  Filters whose width
is given in millimetres honour anisotropic spacing.  The heavy lifting is SimpleITK (physical-
space smoothing, resampling, edge-preserving diffusion) and OpenCV (per-slice median).
"""

from __future__ import annotations

import numpy as np

from workbench import ranges
from workbench.errors import WorkbenchError, plain
from workbench.volume import Volume, axis_index

#: Rec. 601 luma weights, the usual "luminance" of an sRGB photograph.
LUMA_WEIGHTS = np.array([0.299, 0.587, 0.114])
CHANNELS = ("luminance", "red", "green", "blue", "colour_distance")


def _sitk():
    import SimpleITK as sitk

    return sitk


def _require_grey(volume: Volume, what: str) -> None:
    if volume.is_colour:
        raise WorkbenchError(f"{what} needs a grey volume; convert colour first with to_grey()")


def downsample(volume: Volume, *, factors=(1, 2, 2)) -> Volume:
    """Anti-aliased downsampling by integer-or-real ``factors`` along ``(z, y, x)``.

    A Gaussian of sigma ``0.5 * factor`` voxels (the usual anti-aliasing choice) precedes linear
    resampling onto the coarser grid; the physical extent and origin of the first voxel's
    footprint are preserved, and the spacing grows by the factors.
    """
    sitk = _sitk()
    from workbench.io import from_sitk, to_sitk

    factors = _check_factors(factors, volume.shape)
    spacing = np.asarray(volume.spacing) * factors
    shape = np.maximum(1, np.floor(np.asarray(volume.shape) / factors)).astype(int)
    image = to_sitk(volume.with_array(volume.array.astype(np.float32)))
    sigmas_mm = (0.5 * (factors - 1) * np.asarray(volume.spacing))[::-1]
    if np.any(sigmas_mm > 0):
        image = sitk.SmoothingRecursiveGaussian(image, [max(s, 1e-6) for s in sigmas_mm])
    # keep the footprint: the new first centre sits half a new voxel in from the old edge
    shift_index = 0.5 * (factors - 1)
    origin = volume.index_to_physical(shift_index)
    resampled = sitk.Resample(
        image,
        [int(n) for n in shape[::-1]],
        sitk.Transform(),
        sitk.sitkLinear,
        tuple(origin),
        tuple(spacing[::-1]),
        tuple(volume.direction.ravel()),
        0.0,
        image.GetPixelID(),
    )
    result = from_sitk(resampled)
    return result.with_array(result.array.astype(np.float32))


def _check_factors(factors, shape) -> np.ndarray:
    """Three factors in :data:`ranges.DOWNSAMPLE_FACTOR`, none larger than its axis (which would
    leave a volume of one meaningless voxel along it)."""
    values = np.ravel(factors) if np.ndim(factors) else np.repeat(factors, 3)
    if values.size != 3:
        raise WorkbenchError(f"downsampling factors must be three numbers (z, y, x), got {plain(factors)}")
    values = np.array([ranges.DOWNSAMPLE_FACTOR.check(v, name="downsampling factor") for v in values], dtype=float)
    too_large = [f"{f:g} along an axis of {n} voxels" for f, n in zip(values, shape) if f > 1 and f > n / 2]
    if too_large:
        raise WorkbenchError(f"downsampling factor {too_large[0]} would leave fewer than 2 voxels along it")
    return values


def gaussian(volume: Volume, *, sigma_mm: float) -> Volume:
    """Gaussian smoothing with a physical sigma (mm), exact for anisotropic spacing (0: unchanged)."""
    _require_grey(volume, "gaussian")
    if ranges.SIGMA_MM.check(sigma_mm, name="gaussian sigma_mm") == 0:
        return volume
    sitk = _sitk()
    from workbench.io import to_sitk

    image = to_sitk(volume.with_array(volume.array.astype(np.float32)))
    smoothed = sitk.SmoothingRecursiveGaussian(image, float(sigma_mm))
    return volume.with_array(sitk.GetArrayFromImage(smoothed))


def map_slices(function, array):
    """Apply ``function(slice_2d) -> slice_2d`` to every ``(y, x)`` slice of a ``(z, y, x)``
    array.  A dask array is processed out of core, one task per block of whole slices (it is
    rechunked to full slices first), and a lazy dask array is returned."""
    if type(array).__module__.startswith("dask."):
        whole = array.rechunk({1: -1, 2: -1})
        return whole.map_blocks(lambda block: np.stack([function(image) for image in block]), dtype=np.float32)
    return np.stack([function(image) for image in np.asarray(array)]).astype(np.float32, copy=False)


def smooth_slices(volume: Volume, *, sigma_px: float) -> Volume:
    """In-plane Gaussian of ``sigma_px`` pixels on every slice (OpenCV), no mixing across slices."""
    import cv2

    if sigma_px <= 0:
        return volume
    array = np.asarray(volume.array, dtype=np.float32)
    out = np.empty_like(array)
    for k in range(array.shape[0]):
        cv2.GaussianBlur(array[k], (0, 0), sigma_px, dst=out[k], borderType=cv2.BORDER_REPLICATE)
    return volume.with_array(out)


def median(volume: Volume, *, radius: int = 1) -> Volume:
    """Per-slice median filter of a ``(2 radius + 1)`` square window, any pixel type.

    ``radius`` is in :data:`ranges.MEDIAN_RADIUS_PX` and the window must fit in a slice.
    OpenCV filters 8-bit slices and small windows of 16-bit and float32 slices; SimpleITK the
    rest (OpenCV takes larger windows only for 8-bit pixels, and no other types), exactly.
    """
    import cv2

    _require_grey(volume, "median")
    radius = ranges.MEDIAN_RADIUS_PX.check(radius, name="median radius")
    if 2 * radius + 1 > min(volume.shape[1:]):
        raise WorkbenchError(f"median radius {radius} px: the {2 * radius + 1} px window is larger than the "
                             f"{volume.shape[1]}x{volume.shape[2]} slices")
    array = np.asarray(volume.array)
    if array.dtype == np.uint8 or (radius <= 2 and array.dtype in (np.uint16, np.float32)):
        window = 2 * radius + 1
        return volume.with_array(np.stack([cv2.medianBlur(np.ascontiguousarray(s), window) for s in array]))
    return volume.with_array(_sitk_slice_median(array, radius))


def _sitk_slice_median(array: np.ndarray, radius: int) -> np.ndarray:
    """The in-plane median of every ``(y, x)`` slice in the array's own type (SimpleITK,
    radius 0 across slices, edges replicated as OpenCV does)."""
    sitk = _sitk()
    image = sitk.GetImageFromArray(array.astype(np.uint8) if array.dtype == bool else array)
    return sitk.GetArrayFromImage(sitk.Median(image, [radius, radius, 0])).astype(array.dtype, copy=False)


def edge_preserving(volume: Volume, *, iterations: int = 5, time_step: float | None = None, conductance: float = 3.0) -> Volume:
    """Anisotropic (Perona-Malik gradient) diffusion: smooths regions, keeps edges (SimpleITK).

    ``time_step`` defaults to the largest stable one, ``min(spacing) / 2**(3 + 1)`` mm (ITK's
    bound for a 3-D image in physical units)."""
    _require_grey(volume, "edge_preserving")
    iterations = ranges.DIFFUSION_ITERATIONS.check(iterations, name="edge_preserving iterations")
    if time_step is None:
        time_step = min(volume.spacing) / 2**4
    sitk = _sitk()
    from workbench.io import to_sitk

    image = to_sitk(volume.with_array(volume.array.astype(np.float32)))
    smoothed = sitk.GradientAnisotropicDiffusion(
        image, timeStep=time_step, conductanceParameter=conductance, numberOfIterations=int(iterations)
    )
    return volume.with_array(sitk.GetArrayFromImage(smoothed))


def window_level(volume: Volume, *, window: float, level: float) -> Volume:
    """Map ``[level - window/2, level + window/2]`` linearly onto ``[0, 1]`` (clipped), float32."""
    window = ranges.WINDOW.check(window, name="window")
    level = ranges.LEVEL.check(level, name="level")
    low = level - window / 2.0
    array = (np.asarray(volume.array, dtype=np.float32) - np.float32(low)) / np.float32(window)
    return volume.with_array(np.clip(array, 0.0, 1.0))


def to_grey(volume: Volume, *, channel: str = "luminance", colour=None) -> Volume:
    """Reduce a colour volume to one grey channel (float32).

    Parameters
    ----------
    channel : {"luminance", "red", "green", "blue", "colour_distance"}
        ``luminance`` uses Rec. 601 weights; ``colour_distance`` is the Euclidean distance in
        CIE L*a*b* to ``colour`` (an sRGB triple, 0-255), small inside the picked tissue.
    colour : sequence of 3 numbers
        The picked tissue colour for ``colour_distance``.
    """
    if not volume.is_colour:
        return volume.with_array(np.asarray(volume.array, dtype=np.float32))
    return volume.with_array(grey_image(volume.array, channel=channel, colour=colour))


def grey_image(rgb: np.ndarray, *, channel: str = "luminance", colour=None) -> np.ndarray:
    """:func:`to_grey` for a bare ``(..., 3)`` array of any leading shape."""
    rgb = np.asarray(rgb)
    if channel == "luminance":
        return (rgb[..., :3].astype(np.float32) @ LUMA_WEIGHTS.astype(np.float32)).astype(np.float32)
    if channel in ("red", "green", "blue"):
        return rgb[..., ("red", "green", "blue").index(channel)].astype(np.float32)
    if channel == "colour_distance":
        if colour is None or len(colour) != 3:
            raise WorkbenchError("colour_distance needs a tissue colour (three 0-255 values)")
        return _lab_distance(rgb[..., :3], np.asarray(colour, dtype=np.float32))
    raise WorkbenchError(f"unknown channel {channel!r}; choose one of {', '.join(CHANNELS)}")


def _lab_distance(rgb: np.ndarray, colour: np.ndarray) -> np.ndarray:
    import cv2

    scale = 1.0 / 65535.0 if rgb.dtype == np.uint16 else 1.0 / 255.0
    flat = (rgb.reshape(-1, 1, 3).astype(np.float32) * np.float32(scale))
    lab = cv2.cvtColor(flat, cv2.COLOR_RGB2Lab).reshape(rgb.shape)
    ref = cv2.cvtColor((colour / 255.0).reshape(1, 1, 3).astype(np.float32), cv2.COLOR_RGB2Lab).reshape(3)
    return np.linalg.norm(lab - ref, axis=-1).astype(np.float32)


def reorient(volume: Volume, axis: str | int) -> Volume:
    """Re-slice so that slices are taken along ``axis`` (axial 0, coronal 1, sagittal 2).

    The array is transposed (no resampling) and spacing and direction are permuted with it, so
    every voxel keeps its physical position.  Applying the same axis again restores the input.
    """
    index = axis_index(axis)
    order = {0: (0, 1, 2), 1: (1, 0, 2), 2: (2, 0, 1)}[index]
    return permute_axes(volume, order)


def oriented_spacing(spacing, axis: str | int, *, direction=None) -> tuple[float, float, float]:
    """``(d_slice, d_row, d_col)`` mm of the stack :func:`reorient` makes along ``axis``."""
    geometry = Volume(np.zeros((1, 1, 1)), spacing=spacing, direction=np.eye(3) if direction is None else direction)
    return reorient(geometry, axis).spacing


def permute_axes(volume: Volume, order) -> Volume:
    """Transpose the spatial ``(z, y, x)`` axes by ``order``, keeping physical positions."""
    order = tuple(int(o) for o in order)
    full = order + ((3,) if volume.is_colour else ())
    array = np.transpose(volume.array, full)  # lazy for a dask array (it is read where needed)
    array = array if volume.is_lazy else np.ascontiguousarray(array)
    spacing = tuple(volume.spacing[o] for o in order)
    # direction columns are in ITK (x, y, z) = reversed array order
    itk_columns = [2 - o for o in order[::-1]]
    direction = volume.direction[:, itk_columns]
    return Volume(array, spacing=spacing, origin=volume.origin, direction=direction)


def undo_reorient(volume: Volume, axis: str | int) -> Volume:
    """Inverse of :func:`reorient`."""
    index = axis_index(axis)
    order = {0: (0, 1, 2), 1: (1, 0, 2), 2: (1, 2, 0)}[index]
    return permute_axes(volume, order)
