"""Skin plugin: attach the reconstructed outer and inner skin surfaces and the thickness map.

The seed's Skin class (§5.2.5) is one object made of the reconstructed outer and inner surfaces,
so that the local thickness is available to the finite-element analysis.  Surfaces are meshes
with vertices ``(x, y, z)`` in mm in ``O0``; the thickness (mm) at each outer vertex is its
distance to the inner surface (:func:`workbench.surfaces.mesh.with_thickness`), stored as the PLY vertex
attribute ``thickness`` of the outer surface file.

Step (entry point ``workbench_skin:STEPS``): ``skin.attach`` reads ``topological_model`` and
``surfaces/<modality>`` (a ``workbench reconstruct`` output folder).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from workbench.errors import WorkbenchError
from workbench.model.editing import MODEL_ARTEFACT, run_model_edit, with_entity
from workbench.model.entities import Model, Skin
from workbench.plugins import FunctionStep

__version__ = "0.1.0"


def attach_skin(model: Model, *, outer, inner, name: str = "skin") -> tuple[Model, dict]:
    """A copy of ``model`` with skin ``name`` and the files to write beside it:
    ``skin/<name>_outer.ply`` (with per-vertex ``thickness``, mm) and ``skin/<name>_inner.ply``."""
    from workbench.surfaces.mesh import with_thickness

    outer_file, inner_file = f"skin/{name}_outer.ply", f"skin/{name}_inner.ply"
    outer = with_thickness(outer, inner)
    thickness = np.asarray(outer.vertex_attributes["thickness"], float)
    summary = {"mean": float(thickness.mean()), "min": float(thickness.min()), "max": float(thickness.max())}
    skin = Skin(name=name, outer=outer_file, inner=inner_file, thickness_mm=summary)
    return with_entity(model, "skins", skin), {outer_file: outer, inner_file: inner}


class AttachParameters(BaseModel):
    """``skin.attach``: the labels of the outer and inner surfaces in the ``surfaces`` folder."""

    model_config = ConfigDict(extra="forbid")
    outer: str = "skin"
    inner: str
    name: str = "skin"
    #: the modality whose surfaces folder (``surfaces/<modality>``) holds outer and inner
    modality: str = Field("ct", pattern=r"^[A-Za-z0-9_]+$")


def _surface(folder: Path, label: str):
    from workbench.surfaces.mesh import read_mesh
    from workbench.surfaces.reconstruct import read_surfaces

    files = read_surfaces(folder)
    if label not in files:
        raise WorkbenchError(f"no surface {label!r} in the surfaces folder (it has {', '.join(sorted(files)) or 'none'})", source=folder)
    return read_mesh(files[label])


def _attach(context, parameters: AttachParameters):
    folder = Path(context.input(f"surfaces/{parameters.modality}"))

    def edit(model, _dir, p):
        return attach_skin(model, outer=_surface(folder, p.outer), inner=_surface(folder, p.inner), name=p.name)

    return run_model_edit(context, parameters, edit)


STEPS = [
    FunctionStep("skin.attach", _attach, AttachParameters, reads=(MODEL_ARTEFACT, "surfaces/{modality}"), writes=(MODEL_ARTEFACT,), version=__version__,
                 summary="attach outer/inner skin surfaces with the per-vertex thickness map (mm)"),
]
