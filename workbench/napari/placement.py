"""Where layers sit: the keywords that put a layer on an image layer's voxel grid, and the
:class:`~workbench.volume.Volume` behind an Image layer (no Qt; used by the labelling dock and
the reference views alike).

Coordinates: napari layers hold the volume's ``(z, y, x)`` data coordinates, placed in
physical mm by ``scale`` (mm per voxel), ``translate`` (mm) and ``affine``.
"""

from __future__ import annotations

import numpy as np

from workbench.errors import WorkbenchError
from workbench.volume import Volume, axis_index


def layer_placement(image_layer) -> dict:
    """Layer keywords putting another layer on ``image_layer``'s voxel grid (same mm placement)."""
    return {
        "scale": tuple(image_layer.scale),
        "translate": tuple(image_layer.translate),
        "affine": image_layer.affine.affine_matrix,
        "units": tuple(image_layer.units),
    }


def slab_placement(image_layer, axis: str, slice_index: int) -> dict:
    """:func:`layer_placement` for a one-slice-thick layer holding slice ``slice_index`` of
    ``axis`` (its data index 0 along the axis is the image's ``slice_index``)."""
    geometry = layer_placement(image_layer)
    translate = np.asarray(geometry["translate"], dtype=float)
    translate[axis_index(axis)] += slice_index * geometry["scale"][axis_index(axis)]
    geometry["translate"] = tuple(translate)
    return geometry


def layer_volume(layer) -> Volume:
    """The :class:`Volume` of an Image layer: the reader's own, else its ``(z, y, x)`` data with
    the layer's scale (mm per voxel) and translate (mm, reversed to the volume's ``(x, y, z)``
    origin) as geometry."""
    volume = layer.metadata.get("workbench_volume")
    if isinstance(volume, Volume):
        return volume
    data = np.asarray(layer.data)
    spatial = data.ndim - (1 if layer.rgb else 0)
    if spatial != 3:
        raise WorkbenchError(f"layer {layer.name!r}: labelling needs a 3-D (z, y, x) image, got {spatial}-D")
    return Volume(data, spacing=tuple(layer.scale[-3:]), origin=tuple(layer.translate[-3:][::-1]))
