"""An image grid in physical space.

Conventions (used throughout the workbench):

* ``array`` is indexed ``(z, y, x)`` -- slice, row, column -- with an optional trailing channel
  axis for colour data, ``(z, y, x, c)``.
* ``spacing`` is in array order, ``(dz, dy, dx)``, in millimetres.
* ``origin`` is the physical position ``(x, y, z)`` in millimetres of the centre of voxel
  ``(0, 0, 0)``.
* ``direction`` is the 3 x 3 ITK direction matrix: column ``j`` is the physical unit vector of
  index axis ``j`` in ITK order (``j = 0`` is the x/column axis, ``1`` the y/row axis, ``2`` the
  z/slice axis).  A physical point is ``origin + direction @ (spacing_xyz * index_xyz)``.

This is exactly SimpleITK's model of an image, with the array axes in numpy order.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from workbench.errors import WorkbenchError, plain
from workbench.geometry import apply_matrix

AXES = ("axial", "coronal", "sagittal")


def _as_triple(values, name: str) -> tuple[float, float, float]:
    try:
        triple = tuple(float(v) for v in np.asarray(values, dtype=float).ravel())
    except (TypeError, ValueError):
        triple = ()
    if len(triple) != 3 or not all(np.isfinite(triple)):
        raise WorkbenchError(f"{name} must be three finite numbers, got {plain(values)}")
    return triple  # type: ignore[return-value]


def is_lazy(array) -> bool:
    """True for a dask array (checked without importing dask)."""
    return type(array).__module__.startswith("dask.")


@dataclass(frozen=True, eq=False)
class Volume:
    """A 3-D image (optionally multi-channel) with its physical geometry.

    Parameters
    ----------
    array : ndarray or dask array
        Voxels indexed ``(z, y, x)`` or ``(z, y, x, c)`` for colour; a dask array (a ``.zarr``
        store read by :func:`workbench.io.read_volume`) stays lazy.
    spacing : sequence of 3 floats
        ``(dz, dy, dx)`` in millimetres.
    origin : sequence of 3 floats
        Physical ``(x, y, z)`` in millimetres of the centre of voxel ``(0, 0, 0)``.
    direction : (3, 3) array_like
        ITK direction cosines (columns are the x, y, z index axes in physical space).
    """

    array: np.ndarray
    spacing: tuple[float, float, float] = (1.0, 1.0, 1.0)
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    direction: np.ndarray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self):
        array = self.array if is_lazy(self.array) else np.asarray(self.array)
        if array.ndim not in (3, 4):
            raise WorkbenchError(f"a volume needs 3 (z, y, x) or 4 (z, y, x, c) axes, got shape {array.shape}")
        spacing = _as_triple(self.spacing, "spacing")
        if min(spacing) <= 0:
            raise WorkbenchError(f"spacing must be positive, got {plain(spacing)}")
        direction = np.asarray(self.direction, dtype=float).reshape(3, 3)
        if not np.allclose(np.abs(np.linalg.det(direction)), 1.0, atol=1e-3):
            raise WorkbenchError("direction must be an orthonormal 3 x 3 matrix")
        object.__setattr__(self, "array", array)
        object.__setattr__(self, "spacing", spacing)
        object.__setattr__(self, "origin", _as_triple(self.origin, "origin"))
        object.__setattr__(self, "direction", direction)

    # -- shape ---------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int, int]:
        """Spatial shape ``(Z, Y, X)`` (without the channel axis)."""
        return tuple(self.array.shape[:3])  # type: ignore[return-value]

    @property
    def is_lazy(self) -> bool:
        """True for a chunked dask array (e.g. read from a ``.zarr`` store): voxels are read
        only when a part of it is converted with ``np.asarray``."""
        return is_lazy(self.array)

    @property
    def is_colour(self) -> bool:
        return self.array.ndim == 4

    @property
    def channels(self) -> int:
        return self.array.shape[3] if self.is_colour else 1

    def with_array(self, array: np.ndarray, *, spacing=None) -> "Volume":
        """A new volume with ``array`` and this geometry (optionally another spacing)."""
        return replace(self, array=array, spacing=self.spacing if spacing is None else spacing)

    # -- physical space --------------------------------------------------------------------
    @property
    def affine(self) -> np.ndarray:
        """4 x 4 matrix mapping homogeneous ``(z, y, x, 1)`` indices to ``(x, y, z, 1)`` mm."""
        scale = np.diag(self.spacing[::-1])
        index_xyz_from_zyx = np.eye(3)[::-1]
        affine = np.eye(4)
        affine[:3, :3] = self.direction @ scale @ index_xyz_from_zyx
        affine[:3, 3] = self.origin
        return affine

    def index_to_physical(self, indices) -> np.ndarray:
        """Map ``(..., 3)`` continuous ``(z, y, x)`` indices to physical ``(x, y, z)`` mm."""
        indices = np.asarray(indices, dtype=float)
        return apply_matrix(self.affine, indices)

    def physical_to_index(self, points) -> np.ndarray:
        """Map ``(..., 3)`` physical ``(x, y, z)`` mm to continuous ``(z, y, x)`` indices."""
        points = np.asarray(points, dtype=float)
        inverse = np.linalg.inv(self.affine)
        return apply_matrix(inverse, points)


def axis_index(axis: str | int) -> int:
    """Array axis along which slices are taken: axial 0, coronal 1, sagittal 2."""
    if isinstance(axis, (int, np.integer)) and 0 <= int(axis) <= 2:
        return int(axis)
    try:
        return AXES.index(str(axis).lower())
    except ValueError:
        raise WorkbenchError(f"unknown axis {axis!r}; choose one of {', '.join(AXES)}") from None


def check_not_constant(volume: Volume, *, purpose: str, slices=None, source=None) -> None:
    """Refuse a volume in which every voxel (of ``slices``, when given) has one value.

    Parameters
    ----------
    volume : Volume
        The image (a lazy one is read slice by slice).
    purpose : str
        What the contrast is needed for, ending the message: ``"a snake needs edges to fit to"``.
    slices : iterable of int, optional
        Only these slices along axis 0 (the ones a computation will read).
    source : str or Path, optional
        The file or entity the error names.
    """
    parts = [volume.array] if slices is None else [volume.array[k] for k in sorted(set(slices))]
    low, high = np.inf, -np.inf
    for part in parts:
        low, high = min(low, float(_reduce(part, "min"))), max(high, float(_reduce(part, "max")))
    if low == high:
        where = "every voxel" if slices is None else "every voxel of the slices used"
        raise WorkbenchError(f"the image is constant ({where} is {plain(low)}): {purpose}", source=source)


def _reduce(array, how: str):
    """``array.min()`` or ``.max()``, computed for a dask array."""
    value = getattr(array, how)()
    return value.compute() if is_lazy(value) else value
