"""Clicks on the 3-D or 2-D view that pick a bone surface point (the model docks' mouse
handling; the geometry is :func:`workbench.model.picking.pick_surface`, headless).

A press and release without a drag is a click; a drag still turns the camera.  Positions and
view directions are napari's world ``(z, y, x)`` mm, reversed to ``(x, y, z)`` by the callers.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

#: a press and release farther apart than this (canvas pixels) is a drag (camera), not a click
CLICK_TOLERANCE_PX = 4.0


def click_callback(on_click: Callable, *, enabled: Callable[[], bool] = lambda: True) -> Callable:
    """A napari ``mouse_drag_callbacks`` entry calling ``on_click(position, view_direction)``
    for a left click without a drag: ``position`` is the click in world ``(z, y, x)`` mm,
    ``view_direction`` the view direction ``(z, y, x)`` in a 3-D view and ``None`` in a 2-D
    slice view.  Nothing happens while ``enabled()`` is false."""

    def on_press(layer, event):
        if not enabled() or event.button != 1:
            return
        position, direction, pressed = np.asarray(event.position, float), event.view_direction, np.asarray(event.pos, float)
        displayed = list(event.dims_displayed)
        yield
        dragged = False
        while event.type == "mouse_move":
            dragged = dragged or float(np.linalg.norm(np.asarray(event.pos, float) - pressed)) > CLICK_TOLERANCE_PX
            yield
        if not dragged:
            on_click(position, None if direction is None or len(displayed) != 3 else np.asarray(direction, float))

    return on_press


def visible_bones(viewer, model, *, prefix: str = "") -> list[str]:
    """The bones with a mesh whose layer (``"{prefix}bone {name}"``, :mod:`workbench.napari.model_view`)
    is on ``viewer`` and visible: what a click can pick."""
    return [bone.name for bone in model.bones if bone.mesh is not None and f"{prefix}bone {bone.name}" in viewer.layers
            and viewer.layers[f"{prefix}bone {bone.name}"].visible]
