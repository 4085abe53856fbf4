"""Support for steps that edit a model: read it, change it, write it into the step's folder.

Every annotation plugin (joints, muscles, rigid bodies, skin) is a :class:`workbench.plugins.Step`
reading the artefact ``"topological_model"`` (a ``model.json``) and writing a new one; this is the shared
load -> edit -> save, so a plugin only writes the edit itself.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable

from workbench.model.entities import Model, load_model, save_model

#: the artefact kind of a model.json that the annotation plugins read and write
MODEL_ARTEFACT = "topological_model"

#: ``edit(model, model_dir, parameters) -> (new_model, new_mesh_files)``
ModelEdit = Callable[[Model, Path, object], tuple[Model, dict]]


def run_model_edit(context, parameters, edit: ModelEdit) -> dict[str, Path]:
    """Apply ``edit`` to the context's input model; write ``out_dir/model.json`` (+ meshes)."""
    source = Path(context.input(MODEL_ARTEFACT))
    model = load_model(source)
    new_model, meshes = edit(model, source.parent, parameters)
    out = Path(context.out_dir) / "model.json"
    save_model(new_model, out, meshes=meshes, copy_from=source.parent)
    return {MODEL_ARTEFACT: out}


def replace_entity(items: list, entity) -> list:
    """``items`` with ``entity`` replacing the one of the same name (or appended)."""
    names = [item.name for item in items]
    if entity.name in names:
        return [entity if item.name == entity.name else item for item in items]
    return [*items, entity]


def with_entity(model: Model, field: str, entity) -> Model:
    """A validated copy of ``model`` with ``entity`` added to (or replacing in) ``field``."""
    from workbench.model.entities import parse_model

    data = model.to_json()
    data[field] = [item.model_dump(mode="json") for item in replace_entity(getattr(model, field), entity)]
    return parse_model(data)
