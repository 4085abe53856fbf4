"""The 3-D Sobel gradient: edge detection combined with low-pass filtering.

Contract: component ``a`` of :func:`sobel3d` equals
``scipy.ndimage.sobel(volume, axis=a, mode="nearest") / (32 * spacing[a])`` (a derivative in
intensity per millimetre), and the through-slice component ``a = 0`` is multiplied by
``transverse_weight``.

Why not just call scipy: ``ndimage.sobel`` makes three full-volume passes per component (nine
in all) in double precision and allocates a full temporary for each.  The 3-D Sobel kernel is
separable, and the three components share their in-plane work: with ``S = [1, 2, 1]`` and
``D = [-1, 0, 1]``, per slice ``k`` OpenCV's SIMD ``sepFilter2D`` computes ``A = S_y S_x I``,
``B = D_y S_x I`` and ``C = S_y D_x I``; then ``d/dz = A[k+1] - A[k-1]``,
``d/dy = B[k-1] + 2 B[k] + B[k+1]``, ``d/dx = C[k-1] + 2 C[k] + C[k+1]``.  Only a ring of three
filtered slices per worker is kept, so the extra memory is a few slices whatever the volume
size, and slabs of slices run in parallel threads (OpenCV releases the GIL).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from workbench.errors import WorkbenchError, plain
from workbench.volume import Volume

_SMOOTH = np.array([1.0, 2.0, 1.0], dtype=np.float32)
_DERIVE = np.array([-1.0, 0.0, 1.0], dtype=np.float32)
_CV_DEPTHS = {np.dtype(t) for t in (np.uint8, np.uint16, np.int16, np.float32, np.float64)}


def sobel3d(
    volume,
    *,
    spacing=None,
    transverse_weight: float = 1.0,
    magnitude: bool = False,
    out: np.ndarray | None = None,
    workers: int | None = None,
) -> np.ndarray:
    """3-D Sobel gradient of a grey volume, in intensity units per millimetre.

    Parameters
    ----------
    volume : (Z, Y, X) ndarray, dask array or Volume
        Grey volume indexed ``(z, y, x)``.  A 2-D ``(Y, X)`` image is treated as one slice
        (its ``d/dz`` is then zero).  A chunked dask array (e.g. ``dask.array.from_zarr``) is
        processed out of core, block by block with a one-voxel overlap, and a lazy dask array
        of the same contract is returned.
    spacing : sequence of 3 floats, optional
        ``(dz, dy, dx)`` in mm.  Defaults to the Volume's spacing, else 1 mm.
    transverse_weight : float
        Multiplies the through-slice component ``d/dz`` (0 neglects it).
    magnitude : bool
        Return only the gradient magnitude ``(Z, Y, X)`` instead of the components.
    out : ndarray, optional
        float32 array of the result's shape to write into.
    workers : int, optional
        Threads working on slabs of slices (default: CPU count, at most one per 16 slices).

    Returns
    -------
    ndarray of float32
        ``(3, Z, Y, X)`` stacked ``(d/dz, d/dy, d/dx)``, or ``(Z, Y, X)`` with ``magnitude``.
    """
    if isinstance(volume, Volume):
        spacing = volume.spacing if spacing is None else spacing
        volume = volume.array
    if _is_dask(volume):
        if out is not None:
            raise WorkbenchError("out= is for numpy input; store a dask result with dask.array.to_zarr")
        return _sobel3d_chunked(volume, spacing=spacing, transverse_weight=transverse_weight, magnitude=magnitude)
    array = np.asarray(volume)
    if array.ndim == 2:
        array = array[None]
    if array.ndim != 3:
        raise WorkbenchError(f"sobel3d needs a grey (z, y, x) volume, got shape {array.shape}")
    if array.dtype not in _CV_DEPTHS:
        array = array.astype(np.float32)
    spacing = (1.0, 1.0, 1.0) if spacing is None else tuple(float(s) for s in spacing)
    if len(spacing) != 3 or min(spacing) <= 0:
        raise WorkbenchError(f"spacing must be three positive numbers, got {plain(spacing)}")
    shape = array.shape if magnitude else (3,) + array.shape
    if out is None:
        out = np.empty(shape, dtype=np.float32)
    elif out.shape != shape or out.dtype != np.float32:
        raise WorkbenchError(f"out must be float32 of shape {shape}")
    scales = (transverse_weight / (32.0 * spacing[0]), 1.0 / (32.0 * spacing[1]), 1.0 / (32.0 * spacing[2]))
    depth = array.shape[0]
    workers = workers or min(os.cpu_count() or 1, max(1, depth // 16))
    bounds = np.linspace(0, depth, workers + 1).astype(int)
    slabs = [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]
    if len(slabs) == 1:
        _sobel_slab(array, out, slabs[0], scales, magnitude)
    else:
        with ThreadPoolExecutor(len(slabs)) as pool:
            list(pool.map(lambda slab: _sobel_slab(array, out, slab, scales, magnitude), slabs))
    return out


def _sobel_slab(array, out, slab, scales, magnitude) -> None:
    import cv2

    start, stop = slab
    depth = array.shape[0]
    plane = array.shape[1:]
    scale_z, scale_y, scale_x = scales
    kernel_dy = _DERIVE * np.float32(scale_y)
    kernel_dx = _DERIVE * np.float32(scale_x)
    ring = np.empty((3, 3) + plane, dtype=np.float32)
    ring_slice = {}
    scratch = np.empty((3,) + plane, dtype=np.float32) if magnitude else None

    def filtered(k: int):
        k = min(max(k, 0), depth - 1)
        slot = k % 3
        if ring_slice.get(slot) != k:
            image = array[k]
            border = cv2.BORDER_REPLICATE
            cv2.sepFilter2D(image, cv2.CV_32F, _SMOOTH, _SMOOTH, dst=ring[slot, 0], borderType=border)
            cv2.sepFilter2D(image, cv2.CV_32F, _SMOOTH, kernel_dy, dst=ring[slot, 1], borderType=border)
            cv2.sepFilter2D(image, cv2.CV_32F, kernel_dx, _SMOOTH, dst=ring[slot, 2], borderType=border)
            ring_slice[slot] = k
        return ring[slot]

    for k in range(start, stop):
        below, here, above = filtered(k - 1), filtered(k), filtered(k + 1)
        gz, gy, gx = scratch if magnitude else (out[0, k], out[1, k], out[2, k])
        cv2.subtract(above[0], below[0], gz)
        cv2.multiply(gz, scale_z, gz)
        cv2.add(below[1], above[1], gy)
        cv2.scaleAdd(here[1], 2.0, gy, gy)
        cv2.add(below[2], above[2], gx)
        cv2.scaleAdd(here[2], 2.0, gx, gx)
        if magnitude:
            cv2.multiply(gx, gx, gx)
            cv2.accumulateSquare(gy, gx)
            cv2.accumulateSquare(gz, gx)
            cv2.sqrt(gx, out[k])


def _is_dask(array) -> bool:
    return type(array).__module__.startswith("dask.")


def _sobel3d_chunked(array, *, spacing, transverse_weight, magnitude):
    """Out-of-core :func:`sobel3d`: every block is extended by one voxel on each side (edge
    voxels replicated at the volume's border, exactly scipy's ``mode="nearest"``), filtered in
    memory and trimmed back, so the result equals the in-memory one."""
    import dask.array as da

    if array.ndim != 3:
        raise WorkbenchError(f"sobel3d needs a grey (z, y, x) volume, got shape {array.shape}")
    padded = da.overlap.overlap(array, depth={0: 1, 1: 1, 2: 1}, boundary={0: "nearest", 1: "nearest", 2: "nearest"})

    def block(piece):
        result = sobel3d(piece, spacing=spacing, transverse_weight=transverse_weight, magnitude=magnitude, workers=1)
        return result[..., 1:-1, 1:-1, 1:-1]

    if magnitude:
        return padded.map_blocks(block, dtype=np.float32, chunks=array.chunks)
    return padded.map_blocks(block, dtype=np.float32, chunks=((3,),) + array.chunks, new_axis=0)


def gradient_magnitude(components: np.ndarray) -> np.ndarray:
    """Euclidean norm over the first axis of stacked ``(3, ...)`` gradient components."""
    return np.sqrt(np.einsum("i...,i...->...", components, components, dtype=np.float32))
