"""The skin editor's state, independent of any GUI (the napari dock in
:mod:`workbench_skin.napari` only wires controls to it): outer and inner surfaces attached
(:func:`workbench_skin.attach_skin`), the thickness map of each skin and its statistics.

Surfaces are meshes with vertices ``(x, y, z)`` in mm in ``O0``; thickness is mm, one value per
vertex of the outer surface (the distance to the inner surface).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from workbench.errors import WorkbenchError
from workbench.model.editing import ModelEditor
from workbench.surfaces.mesh import read_mesh, skin_thickness
from workbench_skin import attach_skin


def thickness_summary(thickness) -> dict[str, float]:
    """``{"min", "median", "mean", "max"}`` (mm) of per-vertex thickness values."""
    values = np.asarray(thickness, float).ravel()
    if not len(values) or not np.isfinite(values).all():
        raise WorkbenchError("no finite thickness values")
    return {"min": float(values.min()), "median": float(np.median(values)), "mean": float(values.mean()), "max": float(values.max())}


@dataclass
class SkinEditor(ModelEditor):
    """A model open for skin editing; ``pending`` holds the surface files of skins attached
    since it was opened (model-relative name -> mesh), written by :meth:`save`."""

    pending: dict = field(default_factory=dict)

    def attach(self, outer, inner, *, name: str = "skin") -> dict[str, float]:
        """Attach the outer and inner surface files (``(x, y, z)`` mm, ``O0``) as skin ``name``
        (replacing a skin of that name); returns the thickness summary (mm)."""
        if not name:
            raise WorkbenchError("name the skin")
        self.model, files = attach_skin(self.model, outer=read_mesh(outer), inner=read_mesh(inner), name=name)
        self.pending.update(files)
        return thickness_summary(self.thickness_map(name)[2])

    def _surface(self, name: str):
        return self.pending[name] if name in self.pending else read_mesh(self.model_dir / name)

    def thickness_map(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Skin ``name``'s outer surface and its thickness: ``(vertices (x, y, z) mm in O0,
        faces, thickness mm per vertex)`` -- the stored ``thickness`` vertex attribute of the
        outer surface, or, when the file lacks it, the distance to the inner surface."""
        skin = next((s for s in self.model.skins if s.name == name), None)
        if skin is None:
            raise WorkbenchError(f"no skin {name!r} in the model")
        outer = self._surface(skin.outer)
        thickness = outer.vertex_attributes.get("thickness")
        if thickness is None:
            if skin.inner is None:
                raise WorkbenchError(f"skin {name!r} has no thickness map and no inner surface to compute one")
            thickness = skin_thickness(outer, self._surface(skin.inner))
        return np.asarray(outer.vertices, float), np.asarray(outer.faces), np.asarray(thickness, float).ravel()

    def new_files(self) -> dict:
        """The surface files of the skins attached since the model was opened."""
        return self.pending
