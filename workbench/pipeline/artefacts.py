"""Artefact kinds: what steps hand each other, each with one meaning, one layout and one reader.

A step declares the kinds it reads and writes (``"volume/ct"``, ``"topological_model"`` ...); the
part before the first ``/`` is the *family*, which fixes what the artefact is.  :func:`plan
<workbench.pipeline.run.plan>` refuses a recipe naming a family nobody registered, and a step
that writes a folder where its kind is a file (or the reverse) is stopped when it returns, so a
mismatch between steps never surfaces as "Is a directory" three steps later.  Any plugin step
can follow any step that writes its inputs.

Plugins add families through the entry-point group ``workbench.artefacts`` (a list of
:class:`ArtefactKind`); the built-in ones are :data:`BUILTIN_KINDS`.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any, Callable

from workbench.errors import WorkbenchError

ENTRY_POINT_GROUP = "workbench.artefacts"


@dataclass(frozen=True)
class ArtefactKind:
    """One family of artefacts.

    Attributes
    ----------
    family : str
        The kind's first part (``"surfaces"`` for ``"surfaces/ct"``).
    layout : {"file", "folder"}
        What the artefact is on disk.
    description : str
        Its meaning and format, for ``workbench plugins`` and the docs.
    reader : callable
        ``reader(path)`` -> the artefact in memory (the one reader of that format).
    """

    family: str
    layout: str
    description: str
    reader: Callable[[Path], Any]


def _volume(path):
    from workbench.io import read_volume

    return read_volume(path)


def _contours(path):
    from workbench.contours import load_document

    return load_document(path)


def _landmarks(path):
    from workbench.registration.matching import read_landmarks

    return read_landmarks(path)


def _surfaces(path):
    from workbench.surfaces.reconstruct import read_surfaces

    return read_surfaces(path)


def _transform(path):
    from workbench.registration.matching import read_transform

    return read_transform(path)


def _assembly(path):
    from workbench.registration.assemble import read_assembly

    return read_assembly(path)


def _model(path):
    from workbench.model.entities import load_model

    return load_model(path)


def _annotated(path):
    from workbench.model.entities import load_model

    return load_model(Path(path) / "model.json")


def _json(path):
    from workbench.io import read_json

    return read_json(path)


BUILTIN_KINDS = (
    ArtefactKind("phantom", "file", "the phantom's manifest (phantom.json): geometry, true cryo->CT affine, SHA-256s", _json),
    ArtefactKind("volume", "any", "an image with its geometry (.mha/.nii.gz file, or a .zarr store read lazily); arrays (z, y, x)", _volume),
    ArtefactKind("contours", "file", "a workbench.contours/1 document: (row, col) px polygons per slice and label", _contours),
    ArtefactKind("landmarks", "file", "label,x,y,z CSV: physical (x, y, z) mm, ITK/LPS", _landmarks),
    ArtefactKind("surfaces", "folder", "a surfaces folder: a mesh per label ((x, y, z) mm) + report.json naming each label's file", _surfaces),
    ArtefactKind("transform", "file", "a workbench.transform/1 document: 4 x 4 matrix moving -> fixed, mm", _transform),
    ArtefactKind("assembly", "folder", "an assembled model folder: assembly.json + <modality>/<name> meshes in one space (mm)", _assembly),
    ArtefactKind("topological_model", "file", "a workbench.model/1 model.json (bones, joints, muscles ...; mm, deg, O0) with its files beside it", _model),
    ArtefactKind("annotated_model", "folder", "an annotated model folder: model.json (+ meshes), arm.osim (+ geometry), frames.json", _annotated),
    ArtefactKind("metrics", "file", "a run's accuracy against ground truth (JSON)", _json),
)


def artefact_kinds() -> dict[str, ArtefactKind]:
    """Every registered family: the built-in ones and those of installed plugins."""
    kinds = {kind.family: kind for kind in BUILTIN_KINDS}
    for entry in sorted(metadata.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        try:
            loaded = entry.load()
        except Exception:  # a broken plugin's kinds are missing; `workbench plugins` reports it
            continue
        for kind in loaded if isinstance(loaded, (list, tuple)) else [loaded]:
            if isinstance(kind, ArtefactKind) and kind.family not in kinds:
                kinds[kind.family] = kind
    return kinds


def artefact_kind(kind: str, *, kinds: dict[str, ArtefactKind] | None = None) -> ArtefactKind:
    """The family of ``kind`` (``"surfaces/ct"`` -> surfaces), or a one-line error."""
    kinds = kinds if kinds is not None else artefact_kinds()
    family = kind.split("/", 1)[0]
    if family not in kinds:
        raise WorkbenchError(f"unknown artefact kind {kind!r} (known: {', '.join(sorted(kinds))})")
    return kinds[family]


def check_layout(kind: str, path: Path, *, kinds: dict[str, ArtefactKind] | None = None) -> None:
    """Refuse an artefact whose file/folder layout is not its kind's."""
    expected = artefact_kind(kind, kinds=kinds).layout
    actual = "folder" if Path(path).is_dir() else "file" if Path(path).is_file() else None
    if actual is None:
        raise WorkbenchError(f"artefact {kind!r}: nothing was written at {path}")
    if expected != "any" and actual != expected:
        raise WorkbenchError(f"artefact {kind!r} must be a {expected}, but the step wrote a {actual} ({Path(path).name})")


def read_artefact(kind: str, path: str | Path):
    """Read an artefact with its kind's reader."""
    return artefact_kind(kind).reader(Path(path))
