"""npe2 contributions (``napari.yaml``): readers, the contours writer and the phantom samples.

No Qt here: readers and writers return or take napari *layer data tuples* (plain data and
keyword dicts), so napari itself is not imported either.  Image layers carry the physical
geometry (``scale``/``translate`` in mm, world axes ``(z, y, x)``) and, in ``metadata``, the
:class:`~workbench.volume.Volume` and the session sidecar that the labelling widget uses.
Contour layers are Shapes in the image's ``(z, y, x)`` data coordinates, one layer per label.
"""

from __future__ import annotations

import functools
from pathlib import Path

import numpy as np

from workbench.errors import WorkbenchError
from workbench.volume import Volume, axis_index

CONTOUR_SUFFIXES = (".json",)


# ----------------------------------------------------------------------------------------------
# images
# ----------------------------------------------------------------------------------------------
def image_layer_data(volume: Volume, *, name: str, sidecar: str | Path | None = None, source: str | None = None) -> tuple:
    """The napari Image layer tuple of a volume, placed in physical mm."""
    from workbench.napari.labelling import layer_geometry

    kwargs = {
        "name": name,
        "rgb": volume.is_colour,
        "metadata": {"workbench_volume": volume, "workbench_sidecar": str(sidecar) if sidecar else None, "workbench_source": source},
        **layer_geometry(volume),
    }
    if not volume.is_colour:
        low, high = np.percentile(volume.array[:: max(volume.shape[0] // 8, 1)], [0.5, 99.5])
        kwargs["contrast_limits"] = (float(low), float(max(high, low + 1e-6)))
    return (volume.array, kwargs, "image")


def get_volume_reader(path):
    """npe2 reader: NIfTI/MHA/MHD/NRRD/TIFF files, DICOM series and slice folders."""
    from workbench.io import SLICE_SUFFIXES, VOLUME_SUFFIXES, file_suffix

    path = _single_path(path)
    if path is None:
        return None
    if path.is_dir() or file_suffix(path) in VOLUME_SUFFIXES + SLICE_SUFFIXES:
        return read_volume_layers
    return None


def _single_path(path) -> Path | None:
    """napari passes a path or a list of paths; these readers take exactly one."""
    if isinstance(path, (list, tuple)):
        if len(path) != 1:
            return None
        path = path[0]
    return Path(path)


def read_volume_layers(path) -> list[tuple]:
    from workbench.io import read_volume
    from workbench.napari.session import sidecar_for

    path = Path(path[0] if isinstance(path, list) else path)
    return [image_layer_data(read_volume(path), name=path.name, sidecar=sidecar_for(path), source=str(path))]


# ----------------------------------------------------------------------------------------------
# meshes
# ----------------------------------------------------------------------------------------------
def get_mesh_reader(path):
    """npe2 reader: triangle meshes (``.ply/.stl/.obj/.off``, physical ``(x, y, z)`` mm) as
    Surface layers over the image layers (world ``(z, y, x)`` mm); a PLY ``thickness`` vertex
    attribute (skin thickness) becomes the layer's colour values."""
    from workbench.surfaces.mesh import MESH_SUFFIXES

    path = _single_path(path)
    if path is None or path.suffix.lower() not in MESH_SUFFIXES or not path.is_file():
        return None
    return read_mesh_layers


def read_mesh_layers(path) -> list[tuple]:
    from workbench.surfaces.mesh import read_mesh
    from workbench.napari.surfaces import surface_layer_tuples

    path = Path(path[0] if isinstance(path, list) else path)
    mesh = read_mesh(path)
    (vertices, faces), kwargs, kind = surface_layer_tuples({path.stem: mesh})[0]
    kwargs["name"] = path.name
    thickness = mesh.vertex_attributes.get("thickness")
    data = (vertices, faces) if thickness is None else (vertices, faces, np.asarray(thickness, dtype=np.float32))
    if thickness is not None:
        kwargs["colormap"] = "viridis"
    return [(data, kwargs, kind)]


# ----------------------------------------------------------------------------------------------
# contours
# ----------------------------------------------------------------------------------------------
def get_contour_reader(path):
    """npe2 reader for ``workbench.contours/1`` JSON (other JSON is left to other readers)."""
    path = _single_path(path)
    if path is None or path.suffix.lower() not in CONTOUR_SUFFIXES or not path.is_file():
        return None
    try:
        head = path.read_text(encoding="utf-8", errors="replace")[:4096]
    except OSError:
        return None
    return read_contour_layers if "workbench.contours/1" in head else None


def read_contour_layers(path) -> list[tuple]:
    from workbench.contours import load_document

    path = Path(path[0] if isinstance(path, list) else path)
    return contour_layers(load_document(path), source=str(path))


def contour_layers(document, *, source: str | None = None, colours: dict | None = None) -> list[tuple]:
    """Shapes layer tuples, one per label, of a contour document: vertices in the unreoriented
    ``(z, y, x)`` data coordinates of the volume, scaled by the document's spacing (mm)."""
    from workbench.napari.labelling import slice_to_data
    from workbench.napari.session import PALETTE

    order = _orientation(document.axis)
    geometry = {}
    if document.spacing is not None:
        spacing = np.empty(3)
        spacing[list(order)] = document.spacing  # the document's spacing is the re-sliced volume's
        geometry["scale"] = tuple(spacing)
        if document.origin is not None:
            geometry["translate"] = tuple(document.origin[::-1])
    layers = []
    for index, label in enumerate(document.labels()):
        contours = [c for c in document.contours if c.label == label]
        colour = (colours or {}).get(label, PALETTE[index % len(PALETTE)])
        data = [slice_to_data(document.axis, c.slice, c.array()) for c in contours]
        kwargs = {
            "name": label,
            "shape_type": "polygon",
            "edge_color": colour,
            "face_color": "transparent",
            "edge_width": 0.5,
            "metadata": {"workbench_structure": label, "workbench_axis": document.axis, "workbench_source": source,
                         "workbench_presets": [c.preset for c in contours]},
            **geometry,
        }
        layers.append((data, kwargs, "shapes"))
    return layers


def _orientation(axis: str) -> tuple[int, int, int]:
    from workbench.napari.labelling import dims_order

    return dims_order(axis)


def write_contours(path: str, layer_data: list[tuple]) -> list[str]:
    """npe2 writer: Shapes layers -> one ``workbench.contours/1`` document (atomic).

    Each layer's name is the contours' label; the slicing axis is the layer's
    ``metadata["workbench_axis"]`` (default axial), and every polygon must lie on one slice of it.
    """
    from workbench.contours import Contour, ContourDocument, save_document

    axes = {meta.get("metadata", {}).get("workbench_axis", "axial") for _, meta, _ in layer_data}
    if len(axes) != 1:
        raise WorkbenchError(f"the layers to save are drawn along different axes ({', '.join(sorted(axes))}); save them separately", source=path)
    axis = axes.pop()
    order = _orientation(axis)
    contours, spacing = [], None
    for data, meta, _ in layer_data:
        label = meta.get("metadata", {}).get("workbench_structure") or meta.get("name") or "contour"
        if meta.get("scale") is not None and spacing is None:
            spacing = tuple(float(meta["scale"][a]) for a in order)
        for number, vertices in enumerate(data):
            contours.append(Contour(label=label, slice=_slice_of(vertices, axis, label, number, path), points=_points_of(vertices, axis)))
    document = ContourDocument(axis=axis, spacing=spacing, contours=contours)
    save_document(document, path)
    return [str(path)]


def _slice_of(vertices, axis, label, number, path) -> int:
    from workbench.napari.labelling import data_to_slice

    vertices = np.asarray(vertices, dtype=float)
    along = vertices[:, axis_index(axis)]
    if np.ptp(along) > 1e-6:
        raise WorkbenchError(f"{label} shape {number} is not drawn on one {axis} slice", source=path)
    return data_to_slice(axis, vertices)[0]


def _points_of(vertices, axis) -> list:
    from workbench.napari.labelling import data_to_slice

    return np.round(data_to_slice(axis, vertices)[1], 4).tolist()


def write_label_volume(path: str, data, meta: dict) -> list[str]:
    """npe2 writer: a Labels layer -> NIfTI/MHA/NRRD label volume with its physical geometry
    (spacing from the layer's ``scale``, origin from its ``translate``), written atomically."""
    from workbench.io import VOLUME_SUFFIXES, file_suffix, write_volume

    if file_suffix(Path(path)) not in VOLUME_SUFFIXES:
        raise WorkbenchError(f"label volumes are written as {', '.join(VOLUME_SUFFIXES)}", source=path)
    array = np.asarray(data)
    if array.ndim != 3:
        raise WorkbenchError(f"expected a 3-D (z, y, x) label volume, got {array.ndim}-D", source=path)
    dtype = np.uint8 if array.max(initial=0) < 256 else np.uint16
    scale = meta.get("scale") if meta.get("scale") is not None else (1.0, 1.0, 1.0)
    translate = meta.get("translate") if meta.get("translate") is not None else (0.0, 0.0, 0.0)
    volume = Volume(array.astype(dtype), spacing=tuple(scale)[-3:], origin=tuple(translate)[-3:][::-1])
    return [str(write_volume(volume, path))]


# ----------------------------------------------------------------------------------------------
# sample data: the forearm phantom
# ----------------------------------------------------------------------------------------------
SAMPLES = {"forearm": "ct", "forearm_cryo": "cryo"}


@functools.cache
def _phantom():
    from workbench.synthetic.phantom import make_phantom

    return make_phantom(0)


def sample_volume(name: str) -> Volume:
    """The volume of sample ``name`` (``forearm``: phantom CT; ``forearm_cryo``: cryosections)."""
    if name not in SAMPLES:
        raise WorkbenchError(f"unknown sample {name!r}; available: {', '.join(SAMPLES)}")
    return getattr(_phantom(), SAMPLES[name])


def sample_forearm_ct() -> list[tuple]:
    """npe2 sample: the forearm phantom's CT (HU + 1024, 2.5 x 0.5 x 0.5 mm)."""
    return [image_layer_data(sample_volume("forearm"), name="forearm CT")]


def sample_forearm_cryo() -> list[tuple]:
    """npe2 sample: the forearm phantom's colour cryosections (2.4 x 0.48 x 0.48 mm)."""
    return [image_layer_data(sample_volume("forearm_cryo"), name="forearm cryosections")]
