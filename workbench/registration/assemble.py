"""Model assembly: the surfaces of every modality in one space, one unit system, one folder.

Each component is a mesh (``(x, y, z)`` mm in its modality's physical frame) with the
transform (moving -> model space, ``workbench.transform/1``) of its modality, or none for the
modality that defines the model space.  The model folder holds ``<modality>/<name>.<suffix>``
meshes already mapped into the model space and ``assembly.json``, which records for every
component where it came from: source file and SHA-256, modality, transform file, SHA-256 and
matrix, plus its size in the model.  The folder is written atomically.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from workbench.errors import WorkbenchError

FORMAT = "workbench.assembly/1"  # the annotated model built on it is ``workbench.model/1``


@dataclass(frozen=True)
class Component:
    """One surface to assemble: its ``name``, ``modality``, mesh ``path`` (``(x, y, z)`` mm in
    the modality's frame) and the ``transform`` JSON taking that frame into the model space
    (``None``: already there)."""

    name: str
    modality: str
    path: Path
    transform: Path | None = None


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def components_from(modality: str, path: str | Path, *, transform: str | Path | None = None) -> list[Component]:
    """Components of one modality: a mesh file, or every mesh in a folder (e.g. the output of
    ``workbench reconstruct``), named by file stem."""
    from workbench.surfaces.mesh import MESH_SUFFIXES

    path = Path(path)
    files = sorted(p for p in path.iterdir() if p.suffix.lower() in MESH_SUFFIXES) if path.is_dir() else [path]
    if not files:
        raise WorkbenchError(f"no meshes ({', '.join(MESH_SUFFIXES)}) in this folder", source=path)
    return [Component(file.stem, modality, file, None if transform is None else Path(transform)) for file in files]


def assemble_model(
    components,
    out_dir: str | Path,
    *,
    space: str,
    allow_reflection: bool = False,
    relative_to: str | Path | None = None,
    force: bool = False,
) -> dict:
    """Map every component into the model space and write the model folder.

    Parameters
    ----------
    components : sequence of Component
        Meshes with their modality's transform; components of modality ``space`` need none.
    out_dir : str or Path
        The model folder (written atomically as a whole; an existing folder is replaced only if
        the workbench wrote it, unless ``force``).  Meshes go to ``<modality>/<name>.<suffix>``
        with both parts made safe file names (:func:`workbench.filenames.safe_filename`), so no
        name can place a file outside the folder; ``assembly.json`` records each file.
    space : str
        The modality whose physical ``(x, y, z)`` mm frame is the model's.
    allow_reflection : bool
        Accept transforms that mirror (refused by default).
    relative_to : str or Path, optional
        Record source and transform paths relative to this folder (portable, reproducible
        manifests, e.g. inside a pipeline run); absolute otherwise.

    Returns
    -------
    dict
        The ``assembly.json`` manifest.
    """
    from workbench.io import atomic_folder, check_replaceable, write_json
    from workbench.registration.matching import read_transform
    from workbench.surfaces.mesh import read_mesh, write_mesh
    from workbench.registration.transforms import check_reflection, transform_mesh

    components = list(components)
    _check_components(components, space)
    check_replaceable(out_dir, force=force)
    files = _component_files(components)
    entries, meshes = [], []
    for component in components:
        mesh = read_mesh(component.path)
        matrix = np.eye(4) if component.transform is None else read_transform(component.transform)
        check_reflection(matrix, allow_reflection=allow_reflection, source=component.transform)
        meshes.append(transform_mesh(mesh, matrix))
        entries.append(_entry(component, matrix, meshes[-1], file=files[component], relative_to=relative_to))
    manifest = {"format": FORMAT, "space": space, "units": "mm", "frame": "physical (x, y, z) mm, ITK/LPS", "components": entries}
    with atomic_folder(out_dir, force=force) as tmp:
        for entry, mesh in zip(entries, meshes):
            write_mesh(mesh, tmp / entry["file"])
        write_json(tmp / "assembly.json", manifest)
    return manifest


def _check_components(components: list[Component], space: str) -> None:
    if not components:
        raise WorkbenchError("nothing to assemble: no components")
    seen = set()
    for component in components:
        key = (component.modality, component.name)
        if key in seen:
            raise WorkbenchError(f"two {component.modality} components are named {component.name!r}", source=component.path)
        seen.add(key)
        if component.transform is None and component.modality != space:
            raise WorkbenchError(
                f"{component.modality} component {component.name!r} has no transform into the {space} space", source=component.path
            )


def _component_files(components: list[Component]) -> dict[Component, str]:
    """``<modality>/<name><suffix>`` per component, both parts safe and distinct file names."""
    from workbench.filenames import unique_filenames

    folders = unique_filenames(sorted({c.modality for c in components}))
    files = {}
    for modality, folder in folders.items():
        mine = [c for c in components if c.modality == modality]
        stems = unique_filenames([c.name for c in mine])
        files |= {c: f"{folder}/{stems[c.name]}{c.path.suffix.lower()}" for c in mine}
    return files


def _entry(component: Component, matrix: np.ndarray, mesh, *, file: str, relative_to=None) -> dict:
    transform = None
    if component.transform is not None:
        transform = {"file": _shown(component.transform, relative_to), "sha256": _sha256(component.transform), "matrix": matrix.tolist()}
    return {
        "name": component.name,
        "modality": component.modality,
        "file": file,
        "source": _shown(component.path, relative_to),
        "source_sha256": _sha256(component.path),
        "transform": transform,
        "vertices": int(len(mesh.vertices)),
        "faces": int(len(mesh.faces)),
        "bounds_mm": mesh.bounds.tolist(),
        "watertight": bool(mesh.is_watertight),
        "volume_mm3": float(mesh.volume) if mesh.is_watertight else None,
    }


def _shown(path: Path, relative_to) -> str:
    if relative_to is None:
        return str(path)
    import os

    return Path(os.path.relpath(Path(path).resolve(), Path(relative_to).resolve())).as_posix()


def read_assembly(folder: str | Path) -> tuple[dict, dict[str, Path]]:
    """The ``assembly.json`` manifest of a model folder and ``component name -> mesh file``:
    the one reader of that format (meshes ``(x, y, z)`` mm in the manifest's ``space``).
    Components of several modalities may share a name; the last one listed wins the name."""
    from workbench.io import read_json

    folder = Path(folder)
    path = folder / "assembly.json"
    manifest = read_json(path)
    if manifest.get("format") != FORMAT:
        raise WorkbenchError(f"not a {FORMAT} document (format is {manifest.get('format')!r})", source=path)
    files = {}
    for entry in manifest.get("components", []):
        mesh = (folder / str(entry.get("file", ""))).resolve()
        if not mesh.is_relative_to(folder.resolve()) or not mesh.is_file():
            raise WorkbenchError(f"component {entry.get('name')!r}: mesh {entry.get('file')!r} is missing from the folder", source=path)
        files[entry["name"]] = folder / entry["file"]
    return manifest, files
