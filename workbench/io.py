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
import errno
import hashlib
import json
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Iterator

import numpy as np

from workbench.errors import WorkbenchError, plain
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
# atomic, verified output
# ----------------------------------------------------------------------------------------------
#: the marker every folder output carries: the list of what the workbench wrote into it
MANIFEST_NAME = "workbench-manifest.json"
MANIFEST_FORMAT = "workbench.manifest/1"
_TEMPORARY_PATTERN = ".*.tmp"  # what :func:`atomic_path` names its scratch folders


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary file path beside ``path`` (same suffix); rename it onto ``path`` on success.

    The file is flushed to disk (fsync) before the rename, so a crash or a full disk never
    leaves a partial file under the final name; a full disk becomes a one-line
    :class:`WorkbenchError`.  ``path`` must not be a folder (see :func:`atomic_folder`).
    """
    path = Path(path)
    if path.is_dir():
        raise WorkbenchError("is a folder; give a file name", source=path)
    with _scratch(path) as tmp:
        tmp = tmp / f"out{file_suffix(path)}"
        yield tmp
        if not tmp.is_file():
            raise RuntimeError(f"no file was written for {path}")
        _fsync_file(tmp)
        os.replace(tmp, path)
        _fsync_file(path.parent)


@contextlib.contextmanager
def atomic_folder(path: str | Path, *, force: bool = False) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``path``; on success it replaces ``path`` as a whole.

    An existing ``path`` is replaced only if the workbench wrote it: it must carry the
    manifest (:data:`MANIFEST_NAME`) listing every file in it.  A folder holding anything else
    -- a user's notes, a scan, a folder of their own -- is refused *before any work is done*,
    naming the first foreign file, unless ``force``.  The new folder gets its own manifest,
    its files are flushed to disk, and it is swapped into place atomically (Linux
    ``renameat2(RENAME_EXCHANGE)``), so a reader sees either the old folder or the new one.
    """
    path = Path(path)
    check_replaceable(path, force=force)
    with _scratch(path) as tmp:
        folder = tmp / "out"
        folder.mkdir()
        yield folder
        write_manifest(folder)
        _fsync_tree(folder)
        _swap_into_place(folder, path)
        _fsync_file(path.parent)


def check_replaceable(path: str | Path, *, force: bool = False) -> None:
    """Raise unless ``path`` is absent, an empty folder, or a folder the workbench wrote
    (``force`` accepts any folder).  A file where a folder is wanted is always refused."""
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        return
    if path.is_symlink() or not path.is_dir():
        raise WorkbenchError("exists and is not a folder; not replacing it with one", source=path)
    if force:
        return
    foreign = first_foreign_entry(path)
    if foreign is not None:
        raise WorkbenchError(
            f"not replacing this folder: {foreign!r} in it was not written by the workbench "
            "(move it away, choose another folder, or pass --force)",
            source=path,
        )


def first_foreign_entry(folder: str | Path) -> str | None:
    """The first entry (sorted, relative ``a/b`` name) of ``folder`` that its manifest does not
    list, or ``None`` if the workbench wrote everything in it."""
    folder = Path(folder)
    listed = set(read_manifest(folder))
    parents = {parent.as_posix() for name in listed for parent in Path(name).parents if parent != Path(".")}
    for entry in sorted(folder.rglob("*")):
        name = entry.relative_to(folder).as_posix()
        if name == MANIFEST_NAME:
            continue
        if entry.is_dir() and not entry.is_symlink():
            if name not in parents:
                return name + "/"
        elif name not in listed:
            return name
    return None


def read_manifest(folder: str | Path) -> list[str]:
    """The files a workbench folder output lists in its manifest (empty if it has none)."""
    try:
        document = json.loads((Path(folder) / MANIFEST_NAME).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return []
    if not isinstance(document, dict) or document.get("format") != MANIFEST_FORMAT:
        return []
    files = document.get("files", [])
    return [name for name in files if isinstance(name, str)] if isinstance(files, list) else []


def write_manifest(folder: str | Path) -> Path:
    """Record every file now in ``folder`` (relative ``a/b`` names, sorted) in its manifest."""
    folder = Path(folder)
    files = sorted(name for p in folder.rglob("*") if p.is_file() and (name := p.relative_to(folder).as_posix()) != MANIFEST_NAME)
    target = folder / MANIFEST_NAME
    target.write_text(json.dumps({"format": MANIFEST_FORMAT, "files": files}, indent=2) + "\n", encoding="utf-8")
    return target


def sweep_temporaries(folder: str | Path) -> list[Path]:
    """Remove the scratch folders (``.<name>.*.tmp``) that a killed process left in ``folder``.

    Only call this while holding the folder's lock (a live writer's scratch looks the same)."""
    removed = []
    for stale in Path(folder).glob(_TEMPORARY_PATTERN):
        if stale.is_dir() and not stale.is_symlink():
            shutil.rmtree(stale, ignore_errors=True)
            removed.append(stale)
    return removed


def ensure_free_space(path: str | Path, nbytes: int) -> None:
    """Refuse, naming the sizes, to write ``nbytes`` next to ``path`` when the disk lacks them."""
    path = Path(path)
    parent = next((p for p in (path.parent, *path.parents) if p.exists()), Path("."))
    free = shutil.disk_usage(parent).free
    if nbytes > free:
        raise WorkbenchError(f"not enough free disk space: writing needs about {_megabytes(nbytes)}, {_megabytes(free)} free", source=path)


def _megabytes(nbytes: int) -> str:
    return f"{nbytes / 1e6:.1f} MB"


@contextlib.contextmanager
def _scratch(path: Path) -> Iterator[Path]:
    """A scratch folder beside ``path`` (same file system, so the final rename is atomic),
    always removed; a full disk inside becomes a one-line error naming ``path``."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp_dir = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    except OSError as exc:
        raise _os_error(exc, path) from None
    try:
        yield tmp_dir
    except OSError as exc:
        if exc.errno in _DISK_FULL:
            raise _os_error(exc, path) from None
        raise
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)


_DISK_FULL = (errno.ENOSPC, errno.EDQUOT)


def _os_error(exc: OSError, path: Path) -> WorkbenchError:
    if exc.errno in _DISK_FULL:
        return WorkbenchError("no space left on the device; nothing was written", source=path)
    return WorkbenchError(f"cannot write ({exc.strerror or exc})", source=path)


def _fsync_file(path: Path) -> None:
    flags = os.O_RDONLY | (os.O_DIRECTORY if path.is_dir() else 0)
    descriptor = os.open(path, flags)
    try:
        os.fsync(descriptor)
    except OSError as exc:
        if exc.errno in _DISK_FULL:
            raise
        # some file systems cannot fsync a directory (EINVAL); the data files were synced
    finally:
        os.close(descriptor)


def _fsync_tree(folder: Path) -> None:
    for item in folder.rglob("*"):
        if item.is_file() and not item.is_symlink():
            _fsync_file(item)
    _fsync_file(folder)


def _swap_into_place(new: Path, target: Path) -> None:
    """Put folder ``new`` at ``target``; an existing ``target`` is exchanged atomically with it
    (left at ``new``'s place in the scratch folder, which is then removed)."""
    if not target.exists() and not target.is_symlink():
        os.rename(new, target)
        return
    if target.is_dir() and not target.is_symlink() and _exchange(new, target):
        return
    # no atomic exchange on this platform or file system: two renames
    backup = new.parent / "previous"
    target.rename(backup)
    new.rename(target)


def _exchange(a: Path, b: Path) -> bool:
    """``renameat2(a, b, RENAME_EXCHANGE)``: swap two paths in one step (Linux >= 3.15)."""
    global _RENAMEAT2
    if _RENAMEAT2 is None:
        _RENAMEAT2 = _load_renameat2()
    if not _RENAMEAT2:
        return False
    at_fdcwd, rename_exchange = -100, 2
    result = _RENAMEAT2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange)
    return result == 0


_RENAMEAT2 = None


def _load_renameat2():
    import ctypes
    import ctypes.util

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        function = libc.renameat2
    except (OSError, AttributeError):
        return False
    function.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    function.restype = ctypes.c_int
    return function


def content_hash(path: str | Path) -> str:
    """SHA-256 of a file, or of a folder's sorted (relative name, file hash) list."""
    path = Path(path)
    if path.is_file():
        digest = hashlib.sha256()
        with path.open("rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
        return digest.hexdigest()
    if path.is_dir():
        entries = [f"{p.relative_to(path).as_posix()}:{content_hash(p)}" for p in sorted(path.rglob("*")) if p.is_file()]
        return hashlib.sha256("\n".join(entries).encode()).hexdigest()
    raise WorkbenchError("missing", source=path)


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


def read_text(path: str | Path, *, noun: str | None = None) -> str:
    """A UTF-8 text file's content; a missing or unreadable file is a one-line
    :class:`WorkbenchError` naming it (``noun``: what the file is, e.g. ``"recipe"``)."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise WorkbenchError(f"{noun or 'file'} not found", source=path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise WorkbenchError(f"cannot read{' ' + noun if noun else ''} ({exc})", source=path) from None


def read_json(path: str | Path) -> dict:
    """Read a JSON object, turning any failure into a one-line :class:`WorkbenchError`."""
    path = Path(path)
    text = read_text(path)
    try:
        document = json.loads(text)
    except json.JSONDecodeError as exc:
        raise WorkbenchError(f"not valid JSON ({exc.msg} at line {exc.lineno})", source=path) from None
    except RecursionError:
        raise WorkbenchError("JSON nested too deeply to read", source=path) from None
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

    if not any(p.is_file() and file_suffix(p) not in SLICE_SUFFIXES and p.name != MANIFEST_NAME for p in path.iterdir()):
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

    if path.stat().st_size == 0:
        raise WorkbenchError("empty file (0 bytes); not a volume", source=path)
    if file_suffix(path) in (".nii", ".nii.gz"):
        check_nifti(path)
    if file_suffix(path) in (".mha", ".mhd"):
        check_metaimage_header(path)
    _check_header_size(path)
    try:
        image = sitk.ReadImage(str(path))
    except RuntimeError as exc:
        raise WorkbenchError(f"cannot read volume ({_sitk_reason(exc)})", source=path) from None
    if image.GetDimension() == 2:
        image = sitk.JoinSeries(image)
    return from_sitk(image)


def _check_header_size(path: Path) -> None:
    """Refuse, before ITK allocates it, a volume whose header promises more voxels than memory holds."""
    import SimpleITK as sitk

    reader = sitk.ImageFileReader()
    reader.SetFileName(str(path))
    try:
        reader.ReadImageInformation()
    except RuntimeError as exc:
        raise WorkbenchError(f"cannot read volume ({_sitk_reason(exc)})", source=path) from None
    size = reader.GetSize()
    pixel = sitk.GetPixelIDValueAsString(reader.GetPixelID()).removeprefix("vector of ")
    per_voxel = reader.GetNumberOfComponents() * np.dtype(_SITK_BYTES.get(pixel, "f8")).itemsize
    check_memory(int(np.prod(size, dtype=np.float64)) * per_voxel, what=f"the header promises {'x'.join(map(str, size))} voxels", source=path)


#: bytes per pixel component, by SimpleITK's pixel type name
_SITK_BYTES = {"8-bit unsigned integer": "u1", "8-bit signed integer": "i1", "16-bit unsigned integer": "u2", "16-bit signed integer": "i2",
               "32-bit unsigned integer": "u4", "32-bit signed integer": "i4", "32-bit float": "f4"}


def available_memory() -> int:
    """Bytes of memory available to a new allocation (``MemAvailable``; all of it where unknown)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as handle:
            for line in handle:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")


def check_memory(nbytes: float, *, what: str, source=None) -> None:
    """Refuse, with the estimate, to allocate ``nbytes`` when memory has not that much available.

    ``what`` says what would take it (``the header promises 512x512x400 voxels``)."""
    free = available_memory()
    if nbytes > free:
        raise WorkbenchError(f"{what}, {_gigabytes(nbytes)}: more than the {_gigabytes(free)} of memory available", source=source)


def _gigabytes(nbytes: float) -> str:
    return f"{nbytes / 1e9:.3g} GB"


#: the numeric geometry fields of a MetaImage header (ITK reads a non-number in them as 0)
_METAIMAGE_GEOMETRY = ("Offset", "Origin", "Position", "ElementSpacing", "ElementSize", "TransformMatrix", "Rotation", "Orientation",
                       "CenterOfRotation", "DimSize")


def check_metaimage_header(path: str | Path) -> None:
    """Refuse a MetaImage (``.mha``/``.mhd``) whose geometry fields hold NaN, infinity or no
    number: ITK's reader silently takes them as 0, moving the volume in space."""
    path = Path(path)
    with open(path, "rb") as handle:
        head = handle.read(65536).decode("latin-1")
    for line in head.splitlines():
        key, _, value = line.partition("=")
        key = key.strip()
        if key == "ElementDataFile":
            return
        if key in _METAIMAGE_GEOMETRY:
            numbers = [_finite_float(token) for token in value.split()]
            if not numbers or None in numbers:
                raise WorkbenchError(f"header field {key} = {value.strip()!r} is not all finite numbers", source=path)


def _finite_float(token: str) -> float | None:
    try:
        number = float(token)
    except ValueError:
        return None
    return number if np.isfinite(number) else None


#: NIfTI datatype codes of floating-point voxels -> numpy type (``>``/``<`` added by the header's byte order)
_NIFTI_FLOATS = {16: "f4", 64: "f8", 1536: "f16", 32: "c8", 1792: "c16"}


def check_nifti(path: str | Path) -> None:
    """Refuse a NIfTI file (``.nii`` or ``.nii.gz``) that is truncated, corrupt, or holds
    non-finite voxels -- all three of which ITK's reader passes over silently (missing voxels
    read as 0, NaN and infinity read as 0).

    The whole file is decompressed once and its size checked against what the header promises
    (``vox_offset`` + voxels x bits per voxel); floating-point voxels are then checked for NaN
    and infinity.  Files that are not NIfTI-1/2 are left to ITK to judge.
    """
    import gzip
    import struct
    import zlib

    path = Path(path)
    try:
        with (gzip.open(path, "rb") if file_suffix(path) == ".nii.gz" else open(path, "rb")) as handle:
            data = handle.read()
    except (EOFError, gzip.BadGzipFile, zlib.error) as exc:
        raise WorkbenchError(f"truncated or corrupt compressed volume ({exc.__class__.__name__}: {exc})", source=path) from None
    except OSError as exc:
        raise WorkbenchError(f"cannot read volume ({exc.strerror or exc})", source=path) from None
    header = _nifti_header(data, struct)
    if header is None:
        return
    endian, dims, datatype, bitpix, offset = header
    _check_nifti_geometry(data, endian, len(dims), path)
    voxels = int(np.prod(dims, dtype=np.int64))
    expected = offset + voxels * bitpix // 8
    if len(data) < expected:
        raise WorkbenchError(f"truncated volume: {len(data)} bytes where the header promises {expected} ({'x'.join(map(str, dims))} voxels)",
                             source=path)
    if datatype in _NIFTI_FLOATS:
        values = np.frombuffer(data, dtype=endian + _NIFTI_FLOATS[datatype], count=voxels, offset=offset)
        bad = int(np.count_nonzero(~np.isfinite(values)))
        if bad:
            raise WorkbenchError(f"{bad} non-finite voxel value(s) (NaN or infinity)", source=path)


def _check_nifti_geometry(data: bytes, endian: str, rank: int, path: Path) -> None:
    """Refuse NaN or infinite voxel sizes, or a NaN/infinite qform or sform that the header
    says to use: ITK turns them into a volume at the origin, or a NaN origin."""
    import struct

    nifti2 = struct.unpack(endian + "i", data[:4])[0] == 540
    real, size = ("d", 8) if nifti2 else ("f", 4)
    pixdim_at, codes_at, codes = (104, 344, "2i") if nifti2 else (76, 252, "2h")
    quatern_at = codes_at + struct.calcsize(codes)
    fields = {"pixdim": struct.unpack_from(endian + 8 * real, data, pixdim_at)[1: rank + 1]}
    qform_code, sform_code = struct.unpack_from(endian + codes, data, codes_at)
    if qform_code > 0:
        fields["qform"] = struct.unpack_from(endian + 6 * real, data, quatern_at)
    if sform_code > 0:
        fields["sform"] = struct.unpack_from(endian + 12 * real, data, quatern_at + 6 * size)
    for name, values in fields.items():
        if not np.all(np.isfinite(values)):
            raise WorkbenchError(f"non-finite {name} in the header {plain(values)}; the volume's geometry is unknown", source=path)


def _nifti_header(data: bytes, struct):
    """``(byte order, dims, datatype, bitpix, vox_offset)`` of a NIfTI-1 or NIfTI-2 header, or None."""
    for endian in ("<", ">"):
        if len(data) >= 348 and struct.unpack(endian + "i", data[:4])[0] == 348:
            rank = struct.unpack(endian + "h", data[40:42])[0]
            dims = struct.unpack(endian + "7h", data[42:56])[: max(min(rank, 7), 0)]
            datatype, bitpix = struct.unpack(endian + "2h", data[70:74])
            offset = int(struct.unpack(endian + "f", data[108:112])[0])
            return endian, dims, datatype, bitpix, max(offset, 348)
        if len(data) >= 540 and struct.unpack(endian + "i", data[:4])[0] == 540:
            datatype, bitpix = struct.unpack(endian + "2h", data[12:16])
            rank = struct.unpack(endian + "q", data[16:24])[0]
            dims = struct.unpack(endian + "7q", data[24:80])[: max(min(rank, 7), 0)]
            offset = struct.unpack(endian + "q", data[168:176])[0]
            return endian, dims, datatype, bitpix, max(offset, 540)
    return None


def _sitk_reason(exc: Exception) -> str:
    """What an ITK exception says went wrong: its description, else its last line (the first
    names only the C++ source line), without the library's prefixes and the file's name."""
    text = str(exc)
    for line in text.splitlines():
        if "Description:" in line:
            return line.split("Description:", 1)[1].strip()
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    if len(lines) < 2:
        return _first_line(text)
    reason = re.sub(r"^(sitk::ERROR|itk::ERROR|\[\w+\] \w+):\s*", "", lines[-1])
    return re.sub(r"\s*(for )?\"[^\"]*\"$", "", reason) or _first_line(text)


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
def write_volume(volume: Volume, path: str | Path, *, slice_format: str = "png", force: bool = False) -> Path:
    """Write ``volume`` atomically, verified.

    ``path`` ending in a 3-D suffix (``.nii``, ``.nii.gz``, ``.mha``, ``.mhd``, ``.nrrd``,
    ``.tif``) is written by SimpleITK with its geometry; ``.zarr`` writes a chunked store (whole
    slices, 16 per chunk) with the geometry in its attributes, streaming a lazy volume block by
    block (bounded memory); ``.dcm`` writes a DICOM series folder
    (``path`` without the suffix); any other path is a folder of 2-D ``slice_NNN.<slice_format>``
    images written by OpenImageIO (geometry is then not stored; keep it in a sidecar).

    SimpleITK and OpenImageIO do not report a short write (a full disk), so every file they
    write is read back and compared with the data before it is renamed into place; an
    uncompressed format is refused up front when the disk lacks its size.  Folder formats
    replace an existing folder only if the workbench wrote it (see :func:`atomic_folder`).
    """
    path = Path(path)
    suffix = file_suffix(path)
    if suffix in (".nii", ".nii.gz") and not volume.is_lazy and volume.array.dtype.kind == "f" and not np.isfinite(volume.array).all():
        raise WorkbenchError("NaN or infinite voxels do not survive NIfTI through ITK (they read back as 0); write .mha or .nrrd", source=path)
    if suffix in VOLUME_SUFFIXES and suffix not in _COMPRESSED_SUFFIXES:
        ensure_free_space(path, _volume_bytes(volume))
    if suffix == ZARR_SUFFIX:
        with atomic_folder(path, force=force) as tmp:
            _write_zarr(volume, tmp)
    elif suffix in VOLUME_SUFFIXES:
        with atomic_path(path) as tmp:
            if suffix == ".mhd":
                _write_mhd(volume, path, tmp)
            else:
                _write_sitk(volume, tmp)
    elif suffix == ".dcm":
        path = path.with_suffix("")
        with atomic_folder(path, force=force) as tmp:
            _write_dicom_series(volume, tmp)
    else:
        with atomic_folder(path, force=force) as tmp:
            write_slice_directory(volume, tmp, slice_format=slice_format)
    return path


_COMPRESSED_SUFFIXES = (".nii.gz", ".mha", ".nrrd")


def _volume_bytes(volume: Volume) -> int:
    return int(np.prod(volume.array.shape)) * np.dtype(volume.array.dtype).itemsize


@contextlib.contextmanager
def _native_messages() -> Iterator[list[str]]:
    """Collect what native code (ITK) prints on file descriptor 2 while the block runs.

    ITK reports a short write only as a line on stderr (``** ERROR: NWAD: wrote only 0 of ...``)
    and carries on; the line is kept for the one-line error, and re-printed when all went well."""
    messages: list[str] = []
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile(mode="w+b") as capture:
        os.dup2(capture.fileno(), 2)
        failed = True
        try:
            yield messages
            failed = False
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            capture.seek(0)
            text = capture.read().decode("utf-8", "replace")
            messages.extend(line.strip() for line in text.splitlines() if line.strip())
            if not failed and text:
                sys.stderr.write(text)


def _write_failure(path: Path, expected_bytes: int, messages=()) -> WorkbenchError:
    """The one-line error for a file that did not read back as written."""
    detail = f" ({messages[0]})" if messages else ""
    if shutil.disk_usage(path.parent).free < expected_bytes:
        return WorkbenchError(f"no space left on the device: the written file was cut short{detail}; nothing was kept", source=path)
    return WorkbenchError(f"the written file differs from the data when read back{detail}; nothing was kept", source=path)


def _verify_sitk(image, path: Path, messages=()) -> None:
    """Read ``path`` back and compare it with ``image`` (pixels and geometry)."""
    import SimpleITK as sitk

    expected_bytes = image.GetNumberOfPixels() * image.GetSizeOfPixelComponent() * image.GetNumberOfComponentsPerPixel()
    try:
        with _native_messages() as reading:
            back = sitk.ReadImage(str(path))
    except RuntimeError:
        raise _write_failure(path, expected_bytes, [*messages, *reading]) from None
    written, expected = np.squeeze(sitk.GetArrayViewFromImage(back)), np.squeeze(sitk.GetArrayViewFromImage(image))
    same_pixels = written.shape == expected.shape and np.array_equal(written, expected, equal_nan=expected.dtype.kind in "fc")
    axes = min(back.GetDimension(), image.GetDimension())  # a DICOM slice may read back as 3-D
    same_geometry = np.allclose(back.GetSpacing()[:axes], image.GetSpacing()[:axes]) and np.allclose(back.GetOrigin()[:axes], image.GetOrigin()[:axes])
    same_geometry = same_geometry or file_suffix(path) in (".tif", ".tiff")  # TIFF stores no origin
    if not (same_pixels and same_geometry):
        raise _write_failure(path, expected_bytes, messages)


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

    image = to_sitk(volume)
    with _native_messages() as messages:
        try:
            sitk.WriteImage(image, str(path), useCompression=file_suffix(path) in _COMPRESSED_SUFFIXES)
        except RuntimeError as exc:
            raise WorkbenchError(f"cannot write volume ({_sitk_reason(exc)})", source=path) from None
        _verify_sitk(image, path, messages)


def _write_mhd(volume: Volume, final: Path, tmp: Path) -> None:
    # The header names its raw file, so write both under the final names inside a scratch
    # folder, move the raw file into place first, then hand the header back for the rename.
    import SimpleITK as sitk

    scratch = tmp.parent / "mhd"
    scratch.mkdir()
    image = to_sitk(volume)
    sitk.WriteImage(image, str(scratch / final.name))
    _verify_sitk(image, scratch / final.name)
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
        _verify_image(file, pixels, exact=_stores_exactly(pixels.dtype, slice_format))


def _stores_exactly(dtype: np.dtype, slice_format: str) -> bool:
    """Whether ``slice_format`` keeps pixels of ``dtype`` bit for bit (else they are converted)."""
    if slice_format.lower() in ("jpg", "jpeg"):
        return False
    if dtype in (np.uint8, np.uint16):
        return True
    return slice_format.lower() in ("tif", "tiff", "exr")


def _verify_image(file: Path, pixels: np.ndarray, *, exact: bool) -> None:
    """OpenImageIO does not report a short write: read the image back and compare (the
    pixels where the format stores them exactly, else the size)."""
    try:
        back = read_image(file)
    except WorkbenchError:
        back = None
    expected = pixels[:, :, 0] if pixels.ndim == 3 and pixels.shape[2] == 1 else pixels
    if back is None or back.shape != expected.shape or (exact and not np.array_equal(back, expected)):
        raise _write_failure(file, pixels.nbytes)


def _write_dicom_series(volume: Volume, folder: Path) -> None:
    """A minimal CT series: one file per slice with position, orientation and spacing tags."""
    import SimpleITK as sitk

    if volume.is_colour:
        raise WorkbenchError("DICOM export supports grey volumes only")
    folder.mkdir(parents=True, exist_ok=True)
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
        _verify_sitk(piece, folder / f"slice_{k:04d}.dcm")
