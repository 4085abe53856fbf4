"""Forearm plugin: annotate an assembled forearm into a topological model through the
registered annotation plugins' steps (a plugin package like any third party's; entry point
``workbench_forearm:STEPS``, step ``annotate_forearm`` reading ``assembly``, writing
``annotated_model`` and ``topological_model``).

The last modelling stage of the main job (issue 6): from the surfaces of a forearm -- bones
``ulna`` and ``radius``, the ``skin`` and the muscle compartments (whose union is the deep
fascia) -- build a :mod:`workbench.model` document as the topological modeler would:

1. bones ulna and radius (meshes as reconstructed, geometric frames = ``O0``);
2. an ulno-radial hinge (``UR``) along the axis of the cylinder fitted to the radius
   (:func:`workbench.model.geometry.centre_on_axis`), rest read off the assembly, range from the parameters;
3. attachments brushed on the bone surfaces: a pronator-like line from the distal ulna to the
   radius, a supinator-like line from the proximal ulna round a guide on the radius, each in its
   muscle with its PCSA (cm^2);
4. the hand-forearm equivalent cylinder (seed eq. 2.7-2.9) shared by ulna and radius;
5. the skin: outer = the skin surface, inner = the deep fascia, so the thickness map is skin +
   subcutaneous fat.

Every edit is a registered step (``joints.create``, ``muscles.attachment``,
``muscles.action_line``, ``rigid_bodies.hand_forearm``, ``skin.attach``) run through
:func:`workbench.plugins.get_step`, exactly as a pipeline runs them; their parameters are all
validated before the first one runs.  The output folder holds ``model.json`` (+ ``meshes/``,
``skin/``; paths relative to it), ``arm.osim`` (+ ``arm_geometry/*.stl``) and ``frames.json``
(the joint frames at the pose angle), written atomically and byte-identical for the same input.

Meshes and points are ``(x, y, z)`` mm in ``O0`` (the frame of the scan, e.g. the CT space of an
assembled model); angles degrees.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from workbench.errors import WorkbenchError
from workbench.model.editing import MODEL_ARTEFACT
from workbench.model.geometry import centre_on_axis
from workbench.plugins import FunctionStep, RunContext

__version__ = "0.1.0"

#: the bones the forearm annotation is made of (reference bone of the hinge first)
BONES = ("ulna", "radius")
#: parameter names of the ulno-radial hinge (theta about Z, phi about X, psi about Y)
HINGE_PARAMETERS = ("theta_r", "phi_r", "psi_r")
#: name the union of the muscle compartments (the deep fascia) has in the skin edit
FASCIA = "fascia"


# ----------------------------------------------------------------------------------------------
# parameters
# ----------------------------------------------------------------------------------------------
class _Parameters(BaseModel):
    model_config = ConfigDict(extra="forbid")


class HingeParameters(_Parameters):
    """The ulno-radial hinge: its name and range (degrees) about its Z axis (the radius axis)."""

    name: str = Field("UR", min_length=1, pattern=r"^[A-Za-z0-9_.+-]+$")
    min_deg: float = Field(-90.0, ge=-180.0, le=180.0)
    max_deg: float = Field(90.0, ge=-180.0, le=180.0)

    @model_validator(mode="after")
    def _range(self):
        if not self.min_deg < self.max_deg:
            raise ValueError(f"hinge {self.name!r}: min_deg {self.min_deg:g} must be below max_deg {self.max_deg:g}")
        if not self.min_deg <= 0.0 <= self.max_deg:
            raise ValueError(f"hinge {self.name!r}: range [{self.min_deg:g}, {self.max_deg:g}] must contain the assembly posture (0 deg)")
        return self


class ForearmParameters(_Parameters):
    """Parameters of :func:`annotate_forearm` (and of the ``annotate_forearm`` pipeline step).

    ``skin`` and ``fascia`` name the surfaces (assembly components) of the skin and of the
    muscle compartments; PCSA in cm^2, brush radius in mm, ``pose_deg`` the hinge angle of
    ``frames.json`` (degrees, within the hinge range); ``hand_forearm`` overrides the segment
    data of ``rigid_bodies.hand_forearm`` (kg, mm; default the seed's Table 1).
    """

    name: str = Field("phantom-forearm", min_length=1)
    skin: str = Field("skin", min_length=1)
    fascia: list[str] = Field(default_factory=lambda: ["flexors", "extensors"], min_length=1)
    hinge: HingeParameters = Field(default_factory=HingeParameters)
    pronator_pcsa_cm2: float = Field(1.5, gt=0, le=100)
    supinator_pcsa_cm2: float = Field(3.0, gt=0, le=100)
    brush_radius_mm: float = Field(2.5, gt=0, le=10)
    pose_deg: float = 45.0
    hand_forearm: dict[str, float] = Field(default_factory=dict)

    @field_validator("hand_forearm")
    @classmethod
    def _segments(cls, value):
        """Checked against the plugin's own schema now, so a recipe fails before it runs."""
        from workbench.plugins import get_step, validate_parameters

        try:
            validate_parameters(get_step("rigid_bodies.hand_forearm"), {"bones": list(BONES), **value})
        except WorkbenchError as exc:
            raise ValueError(str(exc)) from None
        return value

    @model_validator(mode="after")
    def _pose_in_range(self):
        if not self.hinge.min_deg <= self.pose_deg <= self.hinge.max_deg:
            raise ValueError(f"pose_deg {self.pose_deg:g} is outside the range [{self.hinge.min_deg:g}, {self.hinge.max_deg:g}] "
                             f"of hinge {self.hinge.name!r}")
        return self

    def labels(self) -> list[str]:
        """Every surface the annotation needs: the bones, the skin, the compartments."""
        return [*BONES, self.skin, *self.fascia]

    def pose(self) -> dict:
        """The pose of ``frames.json``: ``{hinge: {theta_r: pose_deg}}``."""
        return {self.hinge.name: {HINGE_PARAMETERS[0]: self.pose_deg}}


# ----------------------------------------------------------------------------------------------
# surfaces
# ----------------------------------------------------------------------------------------------
def surfaces_from_assembly(folder: str | Path, labels) -> tuple[dict, dict]:
    """The meshes of ``labels`` from an assembled model folder.

    Parameters
    ----------
    folder : str or Path
        An ``assemble`` output: ``assembly.json`` (``workbench.assembly/1``) and its meshes.
    labels : iterable of str
        Component names to read (e.g. ``ulna``, ``radius``, ``skin``, ``flexors``).

    Returns
    -------
    meshes : dict
        Label -> trimesh.Trimesh, ``(x, y, z)`` mm in the assembly's space (``O0``).
    source : dict
        Provenance for the model: the manifest's SHA-256 and every component's file (relative
        to the folder), modality and SHA-256 -- no path outside the folder.
    """
    from workbench.io import content_hash
    from workbench.registration.assemble import FORMAT, read_assembly
    from workbench.surfaces.mesh import read_mesh

    folder = Path(folder)
    manifest_path = folder / "assembly.json"
    manifest, _ = read_assembly(folder)
    entries = {entry["name"]: entry for entry in manifest.get("components", [])}
    meshes, record = {}, {}
    for label in labels:
        if label not in entries:
            raise WorkbenchError(f"component {label!r}: not in the assembled model (it has {', '.join(sorted(entries)) or 'none'})",
                                 source=manifest_path)
        meshes[label] = read_mesh(folder / entries[label]["file"])
        record[label] = {"file": entries[label]["file"], "modality": entries[label]["modality"], "sha256": content_hash(folder / entries[label]["file"])}
    source = {"assembly": {"format": FORMAT, "space": manifest.get("space"), "sha256": content_hash(manifest_path), "components": record}}
    return meshes, source


def _require(surfaces: Mapping, labels) -> None:
    for label in labels:
        if label not in surfaces:
            raise WorkbenchError(f"surface {label!r}: missing (given: {', '.join(sorted(surfaces)) or 'none'})")


def _fascia(surfaces: Mapping, labels):
    """The deep fascia: the union (concatenation) of the muscle compartments' surfaces."""
    import trimesh

    return trimesh.util.concatenate([surfaces[label] for label in labels])


# ----------------------------------------------------------------------------------------------
# the edits
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Edit:
    """One plugin step to run on the model: its id, parameters and extra input artefacts."""

    step: str
    parameters: dict
    inputs: dict = field(default_factory=dict)


def _hinge_frame(radius) -> np.ndarray:
    """The hinge's frame in ``O0``: z along the cylinder axis fitted to the radius."""
    frame, _ = centre_on_axis(np.eye(4), radius.vertices)
    return frame


def surface_point(mesh, fraction: float, side) -> list[float]:
    """The vertex of ``mesh`` (mm) at ``fraction`` of its height (z) that lies farthest along
    ``side``: e.g. the point of a bone facing the other bone."""
    low, high = mesh.bounds[:, 2]
    z = low + fraction * (high - low)
    ring = mesh.vertices[np.abs(mesh.vertices[:, 2] - z) < 1.0]
    if not len(ring):
        raise WorkbenchError(f"no surface vertex within 1 mm of z = {z:.2f} mm (height fraction {fraction:g})")
    return ring[np.argmax(ring @ np.asarray(side, float))].tolist()


def attachment_sites(ulna, radius) -> list[tuple[str, str, str, list[float]]]:
    """``(name, bone, kind, centre (x, y, z) mm)`` of the brushed attachments: the pronator
    across the interosseous gap near the distal end, the supinator from the proximal ulna round
    the radius (guide on its front) to its shaft."""
    towards_radius = radius.centroid - ulna.centroid
    front = np.cross([0.0, 0.0, 1.0], towards_radius)
    return [
        ("pronator.origin", "ulna", "origin", surface_point(ulna, 0.2, towards_radius)),
        ("pronator.insertion", "radius", "insertion", surface_point(radius, 0.3, -towards_radius)),
        ("supinator.origin", "ulna", "origin", surface_point(ulna, 0.85, towards_radius)),
        ("supinator.guide", "radius", "guide", surface_point(radius, 0.75, front)),
        ("supinator.insertion", "radius", "insertion", surface_point(radius, 0.6, -towards_radius)),
    ]


def forearm_edits(surfaces: Mapping, parameters: ForearmParameters, surfaces_dir: Path) -> list[Edit]:
    """The plugin edits that annotate the forearm, in order (see the module docstring);
    ``surfaces_dir`` holds ``skin.ply`` and ``fascia.ply`` for ``skin.attach``."""
    hinge = parameters.hinge
    edits = [Edit("joints.create", {
        "name": hinge.name, "type": "hinge", "reference_bone": "ulna", "moving_bone": "radius",
        "reference_frame_o0": _hinge_frame(surfaces["radius"]).tolist(),
        "limits": {HINGE_PARAMETERS[0]: [hinge.min_deg, hinge.max_deg]}, "parameter_names": list(HINGE_PARAMETERS)})]
    for name, bone, kind, centre in attachment_sites(surfaces["ulna"], surfaces["radius"]):
        edits.append(Edit("muscles.attachment", {"name": name, "bone": bone, "kind": kind, "centre_mm": centre,
                                                 "radius_mm": parameters.brush_radius_mm}))
    edits += [
        Edit("muscles.action_line", {"name": "pronator", "attachments": ["pronator.origin", "pronator.insertion"],
                                     "muscle": "pronator_quadratus", "pcsa_cm2": parameters.pronator_pcsa_cm2}),
        Edit("muscles.action_line", {"name": "supinator", "attachments": ["supinator.origin", "supinator.guide", "supinator.insertion"],
                                     "muscle": "supinator", "pcsa_cm2": parameters.supinator_pcsa_cm2}),
        Edit("rigid_bodies.hand_forearm", {"bones": list(BONES), **parameters.hand_forearm}),
        Edit("skin.attach", {"outer": "skin", "inner": FASCIA, "modality": "annotation"}, {"surfaces/annotation": surfaces_dir}),
    ]
    return edits


def _validated(edits: list[Edit]) -> list[tuple]:
    """Every edit's registered step and validated parameters, checked before any runs."""
    from workbench.plugins import discover, get_step, validate_parameters

    discovery = discover()
    steps = []
    for edit in edits:
        step = get_step(edit.step, discovery=discovery)
        steps.append((step, validate_parameters(step, edit.parameters), edit))
    return steps


def run_edits(model_path: Path, edits: list[Edit], work_dir: Path, *, progress: Callable | None = None) -> Path:
    """Run ``edits`` one after the other on ``model_path`` (each into its own folder under
    ``work_dir``, as pipeline steps); returns the final ``model.json``."""
    from workbench.plugins import RunContext

    steps = _validated(edits)
    for number, (step, parameters, edit) in enumerate(steps, start=1):
        folder = Path(work_dir) / f"{number:02d}_{step.id}"
        folder.mkdir(parents=True)
        context = RunContext(out_dir=folder, inputs={MODEL_ARTEFACT: model_path, **edit.inputs})
        model_path = Path(step.run(context, parameters)[MODEL_ARTEFACT])
        if progress:
            progress(number, len(steps), "edits")
    return model_path


def _edit_record(edits: list[Edit]) -> list[dict]:
    """What ran, for ``model.json``'s ``source``: step id, version and parameters."""
    return [{"step": step.id, "version": step.version, "parameters": parameters.model_dump(mode="json")}
            for step, parameters, _ in _validated(edits)]


# ----------------------------------------------------------------------------------------------
# the whole annotation
# ----------------------------------------------------------------------------------------------
def _skeleton(name: str, surfaces: Mapping, source: dict, folder: Path) -> Path:
    """The starting model: the two bones with their meshes, saved into ``folder``."""
    from workbench.model.entities import Model, save_model

    files = {f"meshes/{bone}.ply": surfaces[bone] for bone in BONES}
    skeleton = Model.model_validate({"name": name, "source": source, "bones": [{"name": bone, "mesh": f"meshes/{bone}.ply"} for bone in BONES]})
    return save_model(skeleton, folder / "model.json", meshes=files)


def _write_outputs(model_path: Path, folder: Path, pose: dict) -> Path:
    """``model.json`` (+ files), ``arm.osim`` (+ geometry) and ``frames.json`` at ``pose``."""
    from workbench.io import write_json
    from workbench.model.entities import load_model, save_model
    from workbench.model.export import export_osim
    from workbench.model.kinematics import posture_document

    final = save_model(load_model(model_path), folder / "model.json", copy_from=model_path.parent)
    model = load_model(final)
    export_osim(model, folder / "arm.osim", model_dir=folder)
    write_json(folder / "frames.json", posture_document(model, pose))
    return final


def annotate_forearm(surfaces: Mapping, out_dir: str | Path, parameters: ForearmParameters | None = None, *,
                     source: dict | None = None, progress: Callable | None = None) -> Path:
    """Annotate a forearm into a topological model folder; returns its ``model.json``.

    Parameters
    ----------
    surfaces : mapping of str to trimesh.Trimesh
        ``ulna``, ``radius``, ``parameters.skin`` and every ``parameters.fascia`` compartment,
        vertices ``(x, y, z)`` mm in ``O0``.
    out_dir : str or Path
        The folder to write (replaced atomically): ``model.json`` with ``meshes/`` and
        ``skin/``, ``arm.osim`` with ``arm_geometry/``, ``frames.json`` at ``parameters.pose()``.
    parameters : ForearmParameters, optional
        Hinge range, PCSA, brush radius, pose angle (defaults: :class:`ForearmParameters`).
    source : dict, optional
        Provenance of the surfaces, stored with the edit list in the model's ``source``.
    progress : callable, optional
        ``progress(done, total, what)`` after every edit.

    Returns
    -------
    Path
        ``out_dir / "model.json"``.
    """
    import tempfile

    from workbench.io import atomic_folder
    from workbench.surfaces.mesh import write_mesh

    parameters = parameters or ForearmParameters()
    _require(surfaces, parameters.labels())
    with tempfile.TemporaryDirectory(prefix="workbench-annotate-") as work:
        work = Path(work)
        (work / "surfaces").mkdir()
        write_mesh(surfaces[parameters.skin], work / "surfaces" / "skin.ply")
        write_mesh(_fascia(surfaces, parameters.fascia), work / "surfaces" / f"{FASCIA}.ply")
        edits = forearm_edits(surfaces, parameters, work / "surfaces")
        record = {**(source or {}), "annotation": "workbench_forearm.annotate_forearm", "edits": _edit_record(edits)}
        start = _skeleton(parameters.name, surfaces, record, work / "00_bones")
        final = run_edits(start, edits, work / "edits", progress=progress)
        with atomic_folder(out_dir) as folder:
            _write_outputs(final, folder, parameters.pose())
    return Path(out_dir) / "model.json"


# ----------------------------------------------------------------------------------------------
# the step
# ----------------------------------------------------------------------------------------------
def _annotate_forearm_step(context: RunContext, parameters: ForearmParameters) -> dict[str, Path]:
    surfaces, source = surfaces_from_assembly(context.input("assembly"), parameters.labels())
    model = annotate_forearm(surfaces, context.out_dir / "annotated_model", parameters, source=source, progress=context.progress)
    return {"annotated_model": model.parent, MODEL_ARTEFACT: model}


STEPS = [
    FunctionStep("annotate_forearm", _annotate_forearm_step, ForearmParameters, reads=("assembly",), writes=("annotated_model", MODEL_ARTEFACT),
                 version="1",
                 summary="topological forearm model on the assembly (hinge, action lines, rigid bodies, skin) through the plugin steps"),
]
