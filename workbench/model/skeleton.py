"""The starting topological model of an assembly: its bones, nothing else yet.

The bridge from reconstruction to annotation: an ``assemble`` output (``assembly.json`` and
meshes in one space) becomes a ``model.json`` whose bones carry those meshes, with geometric
frames equal to ``O0`` = the assembly's space (mm).  Joints, attachments, action lines, rigid
bodies and skin are then added by the annotation plugins' steps, each reading and writing the
``topological_model`` artefact.
"""

from __future__ import annotations

from pathlib import Path

from workbench.errors import WorkbenchError
from workbench.filenames import unique_filenames
from workbench.io import content_hash
from workbench.model.entities import Model, save_model
from workbench.registration.assemble import read_assembly


def model_from_assembly(folder: str | Path, bones, out: str | Path, *, name: str = "model") -> Path:
    """Write ``out`` (a ``model.json``) with ``bones`` (component names of the assembly in
    ``folder``) as bones, their meshes copied to ``meshes/`` beside it; returns ``out``.

    Every bone's frame is the identity: its mesh vertices are ``(x, y, z)`` mm in ``O0``, the
    assembly's space.  ``source`` records the assembly's SHA-256 and each mesh's origin.
    """
    from workbench.surfaces.mesh import read_mesh

    manifest, files = read_assembly(folder)
    bones = list(bones)
    missing = [bone for bone in bones if bone not in files]
    if missing:
        raise WorkbenchError(f"bone {missing[0]!r} is not a component of the assembly (it has {', '.join(sorted(files)) or 'none'})",
                             source=Path(folder) / "assembly.json")
    stems = unique_filenames(bones)
    meshes = {f"meshes/{stems[bone]}.ply": read_mesh(files[bone]) for bone in bones}
    source = {"assembly": {"space": manifest.get("space"), "sha256": content_hash(Path(folder) / "assembly.json"),
                           "components": {bone: {"file": files[bone].relative_to(folder).as_posix(), "sha256": content_hash(files[bone])}
                                          for bone in bones}}}
    model = Model.model_validate({"name": name, "source": source,
                                  "bones": [{"name": bone, "mesh": f"meshes/{stems[bone]}.ply"} for bone in bones]})
    return save_model(model, out, meshes=meshes)
