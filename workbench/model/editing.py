"""Support for steps that edit a model: read it, change it, write it into the step's folder.

Every annotation plugin (joints, muscles, rigid bodies, skin) is a :class:`workbench.plugins.Step`
reading the artefact ``"topological_model"`` (a ``model.json``) and writing a new one; this is the shared
load -> edit -> save, so a plugin only writes the edit itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from workbench.model.entities import Model, load_model, save_model

#: the artefact kind of a model.json that the annotation plugins read and write
MODEL_ARTEFACT = "topological_model"

#: ``edit(model, model_dir, parameters) -> (new_model, new_mesh_files)``
ModelEdit = Callable[[Model, Path, object], tuple[Model, dict]]


@dataclass
class ModelEditor:
    """A model open in an editing dock: ``model`` and the folder its files are relative to.
    Plugins' editors (joints, muscles, rigid bodies, skin) subclass it and add their own state;
    :meth:`save` writes the model with :meth:`new_files` and copies its other files."""

    model: Model
    model_dir: Path

    @classmethod
    def open(cls, path):
        """The editor of the ``model.json`` at ``path``."""
        path = Path(path)
        return cls(load_model(path), path.parent)

    def new_files(self) -> dict:
        """Files made by the edits, model-relative name -> mesh, written beside the model."""
        return {}

    def save(self, path) -> Path:
        """Write the edited model, its new files and the model's other files atomically to ``path``."""
        return save_model(self.model, path, meshes=self.new_files() or None, copy_from=self.model_dir)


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


def fill_rigid_bodies(model: Model, meshes: dict, density_kg_m3: float) -> tuple[Model, dict[str, float]]:
    """Give every moving bone without a rigid body the mass and inertia of its mesh filled at
    ``density_kg_m3`` (kg/m^3); ``meshes`` maps bone names to meshes in the bone's geometric
    frame (mm).  The inertial frame is the centre of mass with the bone's axes.  Returns the new
    model and each filled bone's mass (kg)."""
    import numpy as np

    from workbench.errors import WorkbenchError
    from workbench.model.entities import RigidBody
    from workbench.model.geometry import filled_mesh_body

    moving = {joint.moving_bone for joint in model.tree_joints()}
    bones, masses = [], {}
    for bone in model.bones:
        if bone.name not in moving or bone.rigid_body is not None:
            bones.append(bone)
            continue
        if bone.name not in meshes:
            raise WorkbenchError(f"bone {bone.name!r}: has no rigid body and no mesh to fill with the density")
        try:
            mass, centre, inertia = filled_mesh_body(meshes[bone.name], density_kg_m3)
        except WorkbenchError as exc:
            raise WorkbenchError(f"bone {bone.name!r}: {exc}") from None
        frame = np.eye(4)
        frame[:3, 3] = centre
        body = RigidBody(mass_kg=mass, inertia_kg_mm2=(0.5 * (inertia + inertia.T)).tolist(), inertial_frame=frame.tolist())
        bones.append(bone.model_copy(update={"rigid_body": body}))
        masses[bone.name] = mass
    return model.model_copy(update={"bones": bones}), masses
