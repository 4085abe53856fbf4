"""Applying a 4 x 4 transform (moving -> fixed, physical ``(x, y, z)`` mm) to data.

Points, landmark files and meshes (trimesh: ``.ply``, ``.stl``, ``.obj``, ``.off``, ``.glb``)
have their ``(x, y, z)`` mm coordinates mapped directly.  Volumes are resampled with SimpleITK
(linear for images, nearest neighbour for label volumes) onto a grid in the fixed space that
keeps the input's spacing, turns its direction by the transform's rotation (so a rigid
transform moves the grid without blurring it) and covers the whole transformed volume; or onto
a given reference grid.  A reflection is refused unless explicitly allowed.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from workbench.errors import WorkbenchError, naming
from workbench.registration.matching import Landmarks, apply_matrix, markups_coordinate_system, read_landmarks, write_landmarks
from workbench.volume import Volume

from workbench.surfaces.mesh import MESH_SUFFIXES, read_mesh, write_mesh  # noqa: E402,F401  (one mesh IO for the workbench)
LANDMARK_SUFFIXES = (".csv", ".mrk.json")
#: names that mark an integer volume as a label map (nearest-neighbour resampling)
LABEL_NAME_HINTS = ("label", "seg", "mask", "annotation")


def check_reflection(matrix, *, allow_reflection: bool = False, source=None) -> None:
    """Raise :class:`WorkbenchError` when ``matrix`` reflects (negative determinant) unless
    ``allow_reflection``: mirrored anatomy is almost always an LPS/RAS mix-up."""
    determinant = float(np.linalg.det(np.asarray(matrix, dtype=float)[:3, :3]))
    if determinant < 0 and not allow_reflection:
        raise WorkbenchError(
            f"the transform is a reflection (determinant {determinant:.3f}); pass --allow-reflection to apply it anyway",
            source=source,
        )


def transform_landmarks(landmarks: Landmarks, matrix) -> Landmarks:
    """Map landmark positions (physical ``(x, y, z)`` mm) through the 4 x 4 ``matrix``."""
    return landmarks.with_points(apply_matrix(matrix, landmarks.points))


def transform_mesh(mesh, matrix):
    """A copy of a ``trimesh.Trimesh`` with vertices (``(x, y, z)`` mm) mapped by ``matrix``;
    trimesh flips the face winding when ``matrix`` reflects, so normals keep pointing out."""
    moved = mesh.copy()
    moved.apply_transform(np.asarray(matrix, dtype=float))
    return moved


def is_label_volume(volume: Volume, name: str = "") -> bool:
    """True for boolean volumes and integer volumes whose file ``name`` says label/seg/mask."""
    kind = volume.array.dtype.kind
    if kind == "b":
        return True
    return kind in "iu" and not volume.is_colour and any(hint in name.lower() for hint in LABEL_NAME_HINTS)


def corner_points(volume: Volume) -> np.ndarray:
    """Physical ``(x, y, z)`` mm of the centres of the eight corner voxels, ``(8, 3)``."""
    corners = np.array(np.meshgrid(*[[0, n - 1] for n in volume.shape], indexing="ij")).reshape(3, -1).T
    return volume.index_to_physical(corners)


@dataclass(frozen=True)
class Grid:
    """A voxel grid in physical space: shape ``(z, y, x)``, spacing ``(dz, dy, dx)`` mm,
    origin ``(x, y, z)`` mm, ITK direction."""

    shape: tuple[int, int, int]
    spacing: tuple[float, float, float]
    origin: tuple[float, float, float]
    direction: np.ndarray

    @classmethod
    def of(cls, volume: Volume) -> "Grid":
        return cls(volume.shape, volume.spacing, volume.origin, volume.direction)


def output_grid(volume: Volume, matrix) -> Grid:
    """The grid a transformed ``volume`` is resampled onto: the input's spacing, its direction
    turned by the rotation of ``matrix`` (polar factor), covering all transformed voxel centres."""
    from workbench.registration.matching import decompose

    matrix = np.asarray(matrix, dtype=float)
    direction = np.asarray(decompose(matrix)["rotation"]) @ volume.direction
    step = direction @ np.diag(volume.spacing[::-1])  # columns: one voxel along x, y, z
    start = apply_matrix(matrix, volume.origin)
    mapped = apply_matrix(matrix, corner_points(volume))
    offsets = np.linalg.solve(step, (mapped - start).T).T  # (x, y, z) voxel units from `start`
    # a small tolerance keeps a rigid move on exactly the input lattice despite rounding
    low = np.floor(offsets.min(axis=0) + 1e-6)
    high = np.ceil(offsets.max(axis=0) - 1e-6)
    origin = start + step @ low
    shape = tuple(int(n) for n in (high - low + 1)[::-1])
    return Grid(shape, volume.spacing, tuple(origin), direction)


def _check_grid_memory(grid: Grid, volume: Volume) -> None:
    """Refuse, with the estimate, an output grid larger than memory (a transform that scales by
    1e12 asks for one): the resampled voxels in float and their copy in the input's type."""
    from workbench.io import check_memory

    voxels = float(np.prod(np.asarray(grid.shape, dtype=float)))
    nbytes = voxels * volume.channels * (4 + np.dtype(volume.array.dtype).itemsize)
    check_memory(nbytes, what=f"the transformed volume would be {' x '.join(f'{n:g}' for n in map(float, grid.shape))} voxels")


def transform_volume(
    volume: Volume, matrix, *, labels: bool = False, reference: Grid | Volume | None = None, fill: float = 0.0
) -> Volume:
    """Resample ``volume`` (moving space) into the fixed space of ``matrix``.

    Parameters
    ----------
    volume : Volume
        Array ``(z, y, x[, c])`` with spacing, origin and direction in the moving space.
    matrix : (4, 4) array_like
        Moving -> fixed physical ``(x, y, z)`` mm.
    labels : bool
        Nearest-neighbour interpolation (label maps keep their values); linear otherwise.
    reference : Grid or Volume, optional
        Output grid; default :func:`output_grid`.
    fill : float
        Value outside the input.

    Returns
    -------
    Volume
        The resampled volume with the output grid's geometry and the input's dtype.
    """
    import SimpleITK as sitk

    from workbench.io import from_sitk, to_sitk

    grid = output_grid(volume, matrix) if reference is None else (Grid.of(reference) if isinstance(reference, Volume) else reference)
    _check_grid_memory(grid, volume)
    inverse = np.linalg.inv(np.asarray(matrix, dtype=float))  # SimpleITK maps output -> input points
    transform = sitk.AffineTransform(3)
    transform.SetMatrix(inverse[:3, :3].ravel().tolist())
    transform.SetTranslation(inverse[:3, 3].tolist())
    source = volume.with_array(volume.array.astype(np.uint8)) if volume.array.dtype == bool else volume
    # interpolate integers in float and round: ITK would truncate 129.9999 to 129
    as_float = not labels and volume.array.dtype.kind in "iu"
    pixel_type = (sitk.sitkVectorFloat32 if volume.is_colour else sitk.sitkFloat32) if as_float else sitk.sitkUnknown
    resampled = sitk.Resample(
        to_sitk(source),
        [int(n) for n in grid.shape[::-1]],
        transform,
        sitk.sitkNearestNeighbor if labels else sitk.sitkLinear,
        [float(v) for v in grid.origin],
        [float(v) for v in grid.spacing[::-1]],
        np.asarray(grid.direction, dtype=float).ravel().tolist(),
        float(fill),
        pixel_type,
    )
    result = from_sitk(resampled)
    array = result.array
    if as_float:
        limits = np.iinfo(volume.array.dtype)
        array = np.clip(np.rint(array), limits.min, limits.max)
    return result.with_array(array.astype(volume.array.dtype, copy=False))


# ----------------------------------------------------------------------------------------------
# files
# ----------------------------------------------------------------------------------------------
def input_kind(path: str | Path) -> str:
    """``"mesh"``, ``"landmarks"`` or ``"volume"`` from the file name (folders are volumes)."""
    from workbench.io import SLICE_SUFFIXES, VOLUME_SUFFIXES, file_suffix

    path = Path(path)
    name = path.name.lower()
    if path.is_dir():
        return "volume"
    if name.endswith(LANDMARK_SUFFIXES):
        return "landmarks"
    if file_suffix(path) in MESH_SUFFIXES:
        return "mesh"
    if file_suffix(path) in VOLUME_SUFFIXES + SLICE_SUFFIXES:
        return "volume"
    raise WorkbenchError(
        f"cannot tell what to transform: expected a mesh ({', '.join(MESH_SUFFIXES)}), landmarks "
        f"({', '.join(LANDMARK_SUFFIXES)}) or a volume",
        source=path,
    )


def read_physical_volume(path: str | Path) -> Volume:
    """Read a volume that stores its physical geometry (NIfTI, MHA/MHD, NRRD, DICOM series):
    transforms act in millimetres, so a folder of 2-D slices, whose spacing and origin are
    unknown, is refused rather than silently taken as 1 mm voxels at the origin."""
    from workbench.io import read_volume, volume_has_geometry

    if Path(path).exists() and not volume_has_geometry(path):
        raise WorkbenchError(
            "has no physical geometry (2-D slices have no spacing or origin); write it as NIfTI, MHA or NRRD with its geometry first",
            source=path,
        )
    return read_volume(path)


def prepare(path: str | Path, matrix, *, labels: bool | None = None, reference: Volume | None = None):
    """Read and transform one input; returns a function writing the result to a path, so that
    every input of a command is transformed before anything is written."""
    from workbench.io import write_volume

    path = Path(path)
    kind = input_kind(path)
    if kind == "mesh":
        mesh = transform_mesh(read_mesh(path), matrix)
        return lambda out: write_mesh(mesh, out)
    if kind == "landmarks":
        moved = transform_landmarks(read_landmarks(path), matrix)
        system = markups_coordinate_system(path) if path.name.lower().endswith(".json") else "LPS"
        return lambda out: write_landmarks(moved, out, coordinate_system=system)
    volume = read_physical_volume(path)
    nearest = is_label_volume(volume, path.name) if labels is None else labels
    with naming(path):
        resampled = transform_volume(volume, matrix, labels=nearest, reference=reference)
    return lambda out: write_volume(resampled, out)


def _check_targets(inputs: list[Path], targets: list[Path], out: Path, *, to_folder: bool) -> None:
    """Refuse, before anything is read or written, targets that cannot all be written: two
    inputs onto one name, a file where the output folder should be, or a folder where a
    file output should go (a later refusal would leave the earlier files written)."""
    clashes = sorted({t.name for t in targets if targets.count(t) > 1})
    if clashes:
        raise WorkbenchError(f"several inputs would be written to the same name(s) {', '.join(clashes)}", source=out)
    if to_folder and out.exists() and not out.is_dir():
        raise WorkbenchError("exists and is not a folder; give a folder for several inputs", source=out)
    for source, target in zip(inputs, targets):
        if target.is_dir() and not source.is_dir():
            raise WorkbenchError(f"is a folder; cannot write {source.name} there (nothing was written)", source=target)


def apply_to_files(
    matrix,
    inputs,
    out: str | Path,
    *,
    labels: bool | None = None,
    reference: Volume | None = None,
    allow_reflection: bool = False,
    source=None,
) -> list[Path]:
    """Transform every input file and write the results (atomically, all or nothing).

    ``out`` is a folder receiving each result under the input's name when there are
    several inputs, when it is an existing folder or when its name has no suffix; otherwise
    it is the output file of the one input.
    ``labels`` forces nearest (True) or linear (False) resampling for volumes; by default
    it is decided per volume by :func:`is_label_volume`.
    """
    check_reflection(matrix, allow_reflection=allow_reflection, source=source)
    inputs = [Path(p) for p in inputs]
    out = Path(out)
    to_folder = len(inputs) > 1 or out.is_dir() or not out.suffix
    targets = [out / p.name for p in inputs] if to_folder else [out]
    _check_targets(inputs, targets, out, to_folder=to_folder)
    writers = [prepare(p, matrix, labels=labels, reference=reference) for p in inputs]
    return [writer(target) for writer, target in zip(writers, targets)]
