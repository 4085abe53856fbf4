"""Reading and writing volumes, slice stacks and JSON documents -- never losing geometry.

* 2-D slice directories (PNG, TIFF, JPEG, BMP, EXR; grey or RGB; 8/16-bit or float) go through
  OpenImageIO, stacked in natural sort order (``slice_2`` before ``slice_10``).
* 3-D files (NIfTI, MHA/MHD, NRRD, multi-page TIFF) and DICOM series go through SimpleITK, which
  keeps spacing, origin and direction.

Every writer is atomic: the data go to a temporary file (or folder) next to the target, which is
renamed into place only once complete, so a failure never leaves a partial output behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

import numpy as np

from workbench.errors import WorkbenchError
from workbench.volume import Volume

SLICE_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp", ".exr")
VOLUME_SUFFIXES = (".nii", ".nii.gz", ".mha", ".mhd", ".nrrd", ".nhdr", ".tif", ".tiff")
ZARR_SUFFIX = ".zarr"  # a chunked store, read lazily (dask), geometry in its attributes
_ZARR_GEOMETRY = "workbench_geometry"
_ZARR_SLICES_PER_CHUNK = 16


def file_suffix(path: str | Path) -> str:
    """The lower-case suffix that names a file's format (``.nii.gz`` counts as one)."""
    path = Path(path)
    name = path.name.lower()
    return ".nii.gz" if name.endswith(".nii.gz") else path.suffix.lower()


def natural_key(name: str) -> list:
    """Sort key placing ``slice_2`` before ``slice_10``."""
    return [int(part) if part.isdigit() else part.lower() for part in re.split(r"(\d+)", name)]


# ----------------------------------------------------------------------------------------------
# atomic output
# ----------------------------------------------------------------------------------------------
@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same suffix); rename it onto ``path`` on success.

    Works for files and for folders (the caller creates whatever it wants at the yielded path).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    suffix = file_suffix(path) if not path.is_dir() else ""
    tmp_dir = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    tmp = tmp_dir / f"out{suffix}"
    try:
        yield tmp
        if not tmp.exists():
            raise RuntimeError(f"nothing was written for {path}")
        if path.is_dir() and tmp.is_dir():
            backup = tmp_dir / "previous"
            path.rename(backup)
            tmp.rename(path)
        else:
            os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_json(path: str | Path, document, *, compact: bool = False) -> Path:
    """Write a JSON document atomically (UTF-8, trailing newline; 2-space indent unless
    ``compact``, which puts it on one line for large point lists)."""
    if compact:
        text = json.dumps(document, separators=(",", ":"), ensure_ascii=False)
    else:
        text = json.dumps(document, indent=2, ensure_ascii=False)
    return write_text(path, text + "\n")


def read_json(path: str | Path) -> dict:
    """Read a JSON object, turning any failure into a one-line :class:`WorkbenchError`."""
    path = Path(path)
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise WorkbenchError("file not found", source=path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise WorkbenchError(f"cannot read ({exc})", source=path) from None
    except json.JSONDecodeError as exc:
        raise WorkbenchError(f"not valid JSON ({exc.msg} at line {exc.lineno})", source=path) from None
    if not isinstance(document, dict):
        raise WorkbenchError("expected a JSON object at the top level", source=path)
    return document


# ----------------------------------------------------------------------------------------------
# reading
# ----------------------------------------------------------------------------------------------
def read_volume(path: str | Path, *, spacing=None) -> Volume:
    """Read a volume from a 3-D file, a DICOM series folder or a folder of 2-D slices.

    Parameters
    ----------
    path : str or Path
        A NIfTI/MHA/MHD/NRRD/TIFF file, a DICOM series folder, a folder of slice images, or
        a ``.zarr`` store (written by :func:`write_volume`; read lazily, as a dask array, so
        volumes larger than memory work: only the slabs a computation needs are read).
    spacing : sequence of 3 floats, optional
        ``(dz, dy, dx)`` in mm, overriding what the file says.

    Returns
    -------
    Volume
        Array ``(z, y, x)`` or ``(z, y, x, c)`` with spacing, origin and direction.
    """
    path = Path(path)
    if not path.exists():
        raise WorkbenchError("no such file or folder", source=path)
    if file_suffix(path) == ZARR_SUFFIX:
        volume = _read_zarr(path)
    elif path.is_dir():
        volume = _read_dicom_series(path) if _dicom_series(path) else read_slice_directory(path)
    elif file_suffix(path) in VOLUME_SUFFIXES:
        volume = _read_sitk(path)
    elif file_suffix(path) in SLICE_SUFFIXES:
        volume = _stack([path])
    else:
        raise WorkbenchError(f"unsupported file type {file_suffix(path) or '(none)'!r}", source=path)
    if not volume.is_lazy:  # a lazy store is checked slab by slab where it is read
        _check_finite(volume.array, path)
    if spacing is not None:
        volume = volume.with_array(volume.array, spacing=spacing)
    return volume


def volume_has_geometry(path: str | Path) -> bool:
    """True when ``path`` stores spacing/origin itself (3-D files, DICOM series), False for
    2-D slice images, whose spacing must come from elsewhere."""
    path = Path(path)
    if file_suffix(path) == ZARR_SUFFIX:
        return True
    if path.is_dir():
        return bool(_dicom_series(path))
    return file_suffix(path) in VOLUME_SUFFIXES and not _is_plain_2d_tiff(path)


def _is_plain_2d_tiff(path: Path) -> bool:
    if file_suffix(path) not in (".tif", ".tiff"):
        return False
    import tifffile

    try:
        with tifffile.TiffFile(path) as tif:
            return len(tif.pages) == 1
    except Exception:
        return False


def read_slice_directory(path: str | Path) -> Volume:
    """Stack the 2-D images of a folder in natural sort order into a volume (1 mm spacing)."""
    path = Path(path)
    files = sorted(
        (p for p in path.iterdir() if p.is_file() and file_suffix(p) in SLICE_SUFFIXES),
        key=lambda p: natural_key(p.name),
    )
    if not files:
        raise WorkbenchError(f"no slice images ({', '.join(SLICE_SUFFIXES)}) in this folder", source=path)
    return _stack(files)


def _stack(files: list[Path]) -> Volume:
    first = read_image(files[0])
    stack = np.empty((len(files),) + first.shape, dtype=first.dtype)
    stack[0] = first
    for index, file in enumerate(files[1:], start=1):
        image = read_image(file)
        if image.shape != first.shape or image.dtype != first.dtype:
            raise WorkbenchError(
                f"slice is {_describe(image)} but {files[0].name} is {_describe(first)}", source=file
            )
        stack[index] = image
    return Volume(stack)


def _describe(image: np.ndarray) -> str:
    channels = f"x{image.shape[2]}" if image.ndim == 3 else ""
    return f"{image.shape[0]}x{image.shape[1]}{channels} {image.dtype}"


def read_image(path: str | Path) -> np.ndarray:
    """Read one 2-D image with OpenImageIO: ``(y, x)`` grey or ``(y, x, 3)`` colour (alpha dropped)."""
    import OpenImageIO as oiio

    path = Path(path)
    reader = oiio.ImageInput.open(str(path))
    if reader is None:
        raise WorkbenchError(f"cannot read image ({_first_line(oiio.geterror())})", source=path)
    try:
        spec = reader.spec()
        fmt = {"uint8": oiio.UINT8, "uint16": oiio.UINT16}.get(str(spec.format), oiio.FLOAT)
        pixels = reader.read_image(0, 0, 0, spec.nchannels, fmt)
        if pixels is None:
            raise WorkbenchError(f"corrupt image ({_first_line(reader.geterror())})", source=path)
    finally:
        reader.close()
    pixels = np.asarray(pixels)
    if pixels.ndim == 2:
        return pixels
    channels = pixels.shape[2]
    if channels in (1, 2):
        return np.ascontiguousarray(pixels[:, :, 0])
    return np.ascontiguousarray(pixels[:, :, :3])


def _first_line(message: str) -> str:
    lines = [line.strip() for line in str(message).splitlines() if line.strip()]
    return lines[0] if lines else "unknown error"


def _check_finite(array: np.ndarray, path: Path) -> None:
    if array.dtype.kind == "f" and not np.isfinite(array).all():
        bad = int(np.count_nonzero(~np.isfinite(array)))
        raise WorkbenchError(f"{bad} non-finite voxel value(s) (NaN or infinity)", source=path)


def _dicom_series(path: Path) -> list[str]:
    import SimpleITK as sitk

    if not any(p.is_file() and file_suffix(p) not in SLICE_SUFFIXES for p in path.iterdir()):
        return []
    return list(sitk.ImageSeriesReader.GetGDCMSeriesIDs(str(path)) or [])


def _read_dicom_series(path: Path) -> Volume:
    import SimpleITK as sitk

    series = _dicom_series(path)
    if len(series) > 1:
        raise WorkbenchError(f"{len(series)} DICOM series in one folder; keep one series per folder", source=path)
    reader = sitk.ImageSeriesReader()
    reader.SetFileNames(reader.GetGDCMSeriesFileNames(str(path), series[0]))
    try:
        image = reader.Execute()
    except RuntimeError as exc:
        raise WorkbenchError(f"cannot read DICOM series ({_first_line(exc)})", source=path) from None
    return from_sitk(image)


def _read_sitk(path: Path) -> Volume:
    import SimpleITK as sitk

    try:
        image = sitk.ReadImage(str(path))
    except RuntimeError as exc:
        raise WorkbenchError(f"cannot read volume ({_sitk_reason(exc)})", source=path) from None
    if image.GetDimension() == 2:
        image = sitk.JoinSeries(image)
    return from_sitk(image)


def _sitk_reason(exc: Exception) -> str:
    text = str(exc)
    for line in text.splitlines():
        if "Description:" in line:
            return line.split("Description:", 1)[1].strip()
    return _first_line(text)


def from_sitk(image) -> Volume:
    """Convert a 3-D SimpleITK image (scalar or vector pixels) to a :class:`Volume`."""
    import SimpleITK as sitk

    array = sitk.GetArrayFromImage(image)
    if image.GetDimension() != 3:
        raise WorkbenchError(f"expected a 3-D image, got {image.GetDimension()}-D")
    return Volume(
        array,
        spacing=image.GetSpacing()[::-1],
        origin=image.GetOrigin(),
        direction=np.asarray(image.GetDirection()).reshape(3, 3),
    )


def to_sitk(volume: Volume):
    """Convert a :class:`Volume` to a SimpleITK image with the same geometry."""
    import SimpleITK as sitk

    image = sitk.GetImageFromArray(volume.array, isVector=volume.is_colour)
    image.SetSpacing(volume.spacing[::-1])
    image.SetOrigin(volume.origin)
    image.SetDirection(tuple(volume.direction.ravel()))
    return image


# ----------------------------------------------------------------------------------------------
# writing
# ----------------------------------------------------------------------------------------------
def write_volume(volume: Volume, path: str | Path, *, slice_format: str = "png") -> Path:
    """Write ``volume`` atomically.

    ``path`` ending in a 3-D suffix (``.nii``, ``.nii.gz``, ``.mha``, ``.mhd``, ``.nrrd``,
    ``.tif``) is written by SimpleITK with its geometry; ``.zarr`` writes a chunked store (whole
    slices, 16 per chunk) with the geometry in its attributes, streaming a lazy volume block by
    block (bounded memory); ``.dcm`` writes a DICOM series folder
    (``path`` without the suffix); any other path is a folder of 2-D ``slice_NNN.<slice_format>``
    images written by OpenImageIO (geometry is then not stored; keep it in a sidecar).
    """
    path = Path(path)
    suffix = file_suffix(path)
    if suffix == ZARR_SUFFIX:
        with atomic_path(path) as tmp:
            _write_zarr(volume, tmp)
    elif suffix in VOLUME_SUFFIXES:
        with atomic_path(path) as tmp:
            if suffix == ".mhd":
                _write_mhd(volume, path, tmp)
            else:
                _write_sitk(volume, tmp)
    elif suffix == ".dcm":
        path = path.with_suffix("")
        with atomic_path(path) as tmp:
            _write_dicom_series(volume, tmp)
    else:
        with atomic_path(path) as tmp:
            write_slice_directory(volume, tmp, slice_format=slice_format)
    return path


def _read_zarr(path: Path) -> Volume:
    import dask.array as da
    import zarr

    try:
        store = zarr.open_array(str(path), mode="r")
    except Exception as error:  # zarr raises several types for a folder that is no array store
        raise WorkbenchError(f"not a zarr array store ({type(error).__name__}: {error})", source=path) from None
    geometry = dict(store.attrs.get(_ZARR_GEOMETRY, {}))
    if store.ndim not in (3, 4):
        raise WorkbenchError(f"a volume needs 3 (z, y, x) or 4 (z, y, x, c) axes, got shape {store.shape}", source=path)
    return Volume(
        da.from_zarr(store),
        spacing=geometry.get("spacing", (1.0, 1.0, 1.0)),
        origin=geometry.get("origin", (0.0, 0.0, 0.0)),
        direction=np.asarray(geometry.get("direction", np.eye(3).tolist())),
    )


def _write_zarr(volume: Volume, path: Path) -> None:
    import dask.array as da
    import zarr

    chunks = (min(_ZARR_SLICES_PER_CHUNK, volume.shape[0]),) + tuple(volume.array.shape[1:])
    data = da.asarray(volume.array).rechunk(chunks)
    store = zarr.create_array(str(path), shape=data.shape, chunks=chunks, dtype=data.dtype)
    da.store(data, store, lock=False)
    store.attrs[_ZARR_GEOMETRY] = {"spacing": list(volume.spacing), "origin": list(volume.origin), "direction": volume.direction.tolist()}


def _write_sitk(volume: Volume, path: Path) -> None:
    import SimpleITK as sitk

    sitk.WriteImage(to_sitk(volume), str(path), useCompression=file_suffix(path) in (".nii.gz", ".mha", ".nrrd"))


def _write_mhd(volume: Volume, final: Path, tmp: Path) -> None:
    # The header names its raw file, so write both under the final names inside a scratch
    # folder, move the raw file into place first, then hand the header back for the rename.
    import SimpleITK as sitk

    scratch = tmp.parent / "mhd"
    scratch.mkdir()
    sitk.WriteImage(to_sitk(volume), str(scratch / final.name))
    for raw in scratch.iterdir():
        if raw.suffix.lower() != ".mhd":
            os.replace(raw, final.parent / raw.name)
    os.replace(scratch / final.name, tmp)


def write_slice_directory(volume: Volume, folder: str | Path, *, slice_format: str = "png") -> None:
    """Write each z-slice as ``slice_NNN.<slice_format>`` with OpenImageIO (not atomic by itself)."""
    import OpenImageIO as oiio

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    array = volume.array
    type_desc = {np.dtype(np.uint8): oiio.UINT8, np.dtype(np.uint16): oiio.UINT16}.get(array.dtype, oiio.FLOAT)
    if type_desc == oiio.FLOAT:
        array = array.astype(np.float32)
    digits = max(3, len(str(volume.shape[0] - 1)))
    for index, image in enumerate(array):
        file = folder / f"slice_{index:0{digits}d}.{slice_format}"
        channels = image.shape[2] if image.ndim == 3 else 1
        writer = oiio.ImageOutput.create(str(file))
        if writer is None:
            raise WorkbenchError(f"cannot write images of this type ({_first_line(oiio.geterror())})", source=file)
        spec = oiio.ImageSpec(image.shape[1], image.shape[0], channels, type_desc)
        pixels = np.ascontiguousarray(image.reshape(image.shape[0], image.shape[1], channels))
        if not (writer.open(str(file), spec) and writer.write_image(pixels)):
            raise WorkbenchError(f"cannot write image ({_first_line(writer.geterror())})", source=file)
        writer.close()


def _write_dicom_series(volume: Volume, folder: Path) -> None:
    """A minimal CT series: one file per slice with position, orientation and spacing tags."""
    import SimpleITK as sitk

    if volume.is_colour:
        raise WorkbenchError("DICOM export supports grey volumes only")
    folder.mkdir(parents=True)
    image = to_sitk(volume.with_array(volume.array.astype(np.int16)))
    direction = volume.direction
    orientation = "\\".join(f"{v:.6f}" for v in (*direction[:, 0], *direction[:, 1]))
    writer = sitk.ImageFileWriter()
    writer.KeepOriginalImageUIDOn()
    series_uid = "1.2.826.0.1.3680043.2.1125." + "".join(str(ord(c) % 10) for c in folder.name)[:20]
    for k in range(image.GetDepth()):
        piece = image[:, :, k]
        position = image.TransformIndexToPhysicalPoint((0, 0, k))
        for tag, value in (
            ("0008|0060", "CT"),
            ("0020|000e", series_uid),
            ("0020|0037", orientation),
            ("0020|0032", "\\".join(f"{v:.6f}" for v in position)),
            ("0020|0013", str(k + 1)),
            ("0018|0050", f"{volume.spacing[0]:.6f}"),
            ("0028|0030", f"{volume.spacing[1]:.6f}\\{volume.spacing[2]:.6f}"),
        ):
            piece.SetMetaData(tag, value)
        writer.SetFileName(str(folder / f"slice_{k:04d}.dcm"))
        writer.Execute(piece)
