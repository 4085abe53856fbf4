"""The built-in pipeline steps, registered under ``workbench.plugins`` like any plugin.

Artefact kinds (``{m}`` is a modality name such as ``ct`` or ``cryo``):

* ``volume/{m}`` -- an image (``.mha``, geometry included; a ``.zarr`` store when the recipe
  loads one, read lazily by the steps after);
* ``contours/rough/{m}``, ``contours/fitted/{m}``, ``contours/truth/{m}`` -- contour documents;
* ``landmarks/{m}`` -- ``label,x,y,z`` CSV in the modality's physical mm;
* ``surfaces/{m}`` -- a folder of ``<label>.ply`` + ``report.json``;
* ``transform/{moving}_to_{fixed}`` -- a ``workbench.transform/1`` document;
* ``assembly`` -- the assembled folder (``assembly.json`` + meshes in the reference space);
* ``topological_model`` -- a ``model.json`` (``model.from_assembly``, then the annotation plugins'
  edits; the forearm plugin's ``annotate_forearm`` writes one too, in ``annotated_model``);
* ``phantom`` -- the phantom manifest (true misalignment, spacing);
* ``metrics`` -- the evaluation against ground truth.

Each step is a small function of its inputs and validated parameters; fan-out over labels goes
through :func:`workbench.pipeline.run.map_tasks`, so the same step runs on local threads or on a
dask.distributed cluster with identical results.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from workbench import ranges
from workbench.errors import WorkbenchError
from workbench.plugins import FunctionStep, InputFile, InputFileOrFolder, RunContext


class _Parameters(BaseModel):
    model_config = ConfigDict(extra="forbid")


VoxelMm = ranges.VOXEL_MM.type()
#: a recipe's downsampling factors are whole numbers (the library takes real ones too)
WholeFactor = replace(ranges.DOWNSAMPLE_FACTOR, integer=True).type()


# ----------------------------------------------------------------------------------------------
# phantom / load / preprocess
# ----------------------------------------------------------------------------------------------
class PhantomParameters(_Parameters):
    seed: ranges.SEED.type() = 0


def _phantom(context: RunContext, parameters: PhantomParameters) -> dict[str, Path]:
    from workbench.io import write_volume
    from workbench.synthetic.phantom import make_phantom, write_phantom

    folder = write_phantom(make_phantom(parameters.seed), context.out_dir / "phantom")
    # the cryosection slices carry no geometry on disk; keep one self-describing volume
    write_volume(_cryo_volume(folder), context.out_dir / "cryo.mha")
    outputs = {
        "phantom": folder / "phantom.json",
        "volume/ct": folder / "ct.nii.gz",
        "volume/cryo": context.out_dir / "cryo.mha",
    }
    for modality in ("ct", "cryo"):
        outputs[f"contours/rough/{modality}"] = folder / f"rough_{modality}.json"
        outputs[f"contours/truth/{modality}"] = folder / f"truth_{modality}.json"
        outputs[f"landmarks/{modality}"] = folder / f"landmarks_{modality}.csv"
    return outputs


def _cryo_volume(folder: Path):
    """The cryosection slices with the geometry the manifest records for them."""
    from workbench.io import read_volume
    from workbench.synthetic.phantom import load_manifest
    from workbench.volume import Volume

    manifest = load_manifest(folder)["cryo"]
    slices = read_volume(folder / manifest["folder"])
    return Volume(slices.array, spacing=tuple(manifest["spacing"]), origin=tuple(manifest["origin"]))


class LoadParameters(_Parameters):
    modality: str = Field(pattern=r"^[A-Za-z0-9_]+$")
    #: an image file, DICOM or slice folder, or zarr store (relative to the recipe)
    image: InputFileOrFolder
    #: rough polygons (``workbench.contours/1``), parsed before they enter the run
    contours: InputFile | None = None
    #: landmarks (CSV or 3D Slicer ``.mrk.json``), parsed and stored as ``label,x,y,z`` CSV
    landmarks: InputFile | None = None
    spacing: tuple[VoxelMm, VoxelMm, VoxelMm] | None = None


def _load_artefacts(parameters: LoadParameters):
    m = parameters.modality
    writes = [f"volume/{m}"]
    writes += [f"contours/rough/{m}"] if parameters.contours else []
    writes += [f"landmarks/{m}"] if parameters.landmarks else []
    return [], writes


def _load(context: RunContext, parameters: LoadParameters) -> dict[str, Path]:
    """Inputs enter the run only as what they claim to be: each is read and validated, and
    the run keeps the validated document, never a blind copy of whatever the path named."""
    from workbench.contours import load_document, save_document
    from workbench.io import read_volume, write_volume
    from workbench.registration.matching import read_landmarks, write_landmarks

    volume = read_volume(context.path(parameters.image), spacing=parameters.spacing)
    m = parameters.modality
    # a zarr store stays one (copied block by block): the steps after read only the slabs they need
    outputs = {f"volume/{m}": write_volume(volume, context.out_dir / (f"{m}.zarr" if volume.is_lazy else f"{m}.mha"))}
    if parameters.contours is not None:
        document = load_document(context.path(parameters.contours))
        outputs[f"contours/rough/{m}"] = save_document(document, context.out_dir / f"{m}_rough.json")
    if parameters.landmarks is not None:
        landmarks = read_landmarks(context.path(parameters.landmarks))
        outputs[f"landmarks/{m}"] = write_landmarks(landmarks, context.out_dir / f"{m}_landmarks.csv")
    return outputs


class Operation(_Parameters):
    op: Literal["median", "gaussian", "edge_preserving", "window_level", "downsample"]
    radius: ranges.MEDIAN_RADIUS_PX.type() = 1
    sigma_mm: ranges.SIGMA_MM.type() = 0.5
    iterations: ranges.DIFFUSION_ITERATIONS.type() = 5
    window: ranges.WINDOW.type() = 400.0
    level: ranges.LEVEL.type() = 40.0
    factors: tuple[WholeFactor, WholeFactor, WholeFactor] = (1, 2, 2)


class PreprocessParameters(_Parameters):
    modality: str
    operations: list[Operation] = Field(default_factory=list)


def _preprocess(context: RunContext, parameters: PreprocessParameters) -> dict[str, Path]:
    from workbench.segmentation import preprocess
    from workbench.io import read_volume, write_volume

    volume = read_volume(context.input(f"volume/{parameters.modality}"))
    for operation in parameters.operations:
        volume = _apply_operation(preprocess, volume, operation)
    return {f"volume/{parameters.modality}": write_volume(volume, context.out_dir / f"{parameters.modality}.mha")}


def _apply_operation(preprocess, volume, operation: Operation):
    if operation.op == "median":
        return preprocess.median(volume, radius=operation.radius)
    if operation.op == "gaussian":
        return preprocess.gaussian(volume, sigma_mm=operation.sigma_mm)
    if operation.op == "edge_preserving":
        return preprocess.edge_preserving(volume, iterations=operation.iterations)
    if operation.op == "window_level":
        return preprocess.window_level(volume, window=operation.window, level=operation.level)
    return preprocess.downsample(volume, factors=operation.factors)


# ----------------------------------------------------------------------------------------------
# segment / reconstruct
# ----------------------------------------------------------------------------------------------
class SegmentParameters(_Parameters):
    modality: str
    preset: str | None = None
    neighbours: bool = True


def segment_label_task(task: tuple) -> list[dict]:
    """Fit one label's contours (a picklable task: image path, document JSON, label, options)."""
    from workbench.contours import parse_document
    from workbench.io import read_volume
    from workbench.segmentation.segment import orient_for, segment_document

    image, document_json, label, preset, neighbours = task
    document = parse_document(document_json)
    document = document.model_copy(update={"contours": [c for c in document.contours if c.label == label]})
    volume = orient_for(read_volume(image), document)
    fitted = segment_document(volume, document, preset=preset, neighbours=neighbours)
    return [c.model_dump(mode="json", exclude_none=True) for c in fitted.contours]


def _segment(context: RunContext, parameters: SegmentParameters) -> dict[str, Path]:
    from workbench.contours import load_document, parse_document, save_document
    from workbench.io import read_volume
    from workbench.pipeline.run import map_tasks
    from workbench.segmentation.preprocess import oriented_spacing

    m = parameters.modality
    image = context.input(f"volume/{m}")
    document = load_document(context.input(f"contours/rough/{m}"))
    data = document.to_json()
    tasks = [(str(image), data, label, parameters.preset, parameters.neighbours) for label in document.labels()]
    results = map_tasks(segment_label_task, tasks, scheduler=context.scheduler, progress=context.progress, what="labels fitted")
    by_label = {label: iter(contours) for label, contours in zip(document.labels(), results)}
    contours = [next(by_label[c.label]) for c in document.contours]  # keep the document's order
    volume = read_volume(image)
    fitted = parse_document(data | {"contours": contours, "origin": list(volume.origin), "direction": volume.direction.tolist()})
    fitted = fitted.model_copy(update={"spacing": oriented_spacing(volume.spacing, document.axis)})
    return {f"contours/fitted/{m}": save_document(fitted, context.out_dir / f"fitted_{m}.json")}


class ReconstructParameters(_Parameters):
    modality: str
    caps: Literal["flat", "half", "rounded"] = "rounded"
    edge_length: ranges.EDGE_LENGTH_MM.type() | None = None
    labels: list[str] | None = None
    source: Literal["fitted", "truth", "rough"] = "fitted"


def reconstruct_label_task(task: tuple):
    """Reconstruct and finish one label (picklable task)."""
    from workbench.contours import parse_document
    from workbench.surfaces.reconstruct import finish, reconstruct_label

    document_json, label, caps, edge_length = task
    surface = reconstruct_label(parse_document(document_json), label, caps=caps)
    return finish(surface, edge_length=edge_length)


def _reconstruct(context: RunContext, parameters: ReconstructParameters) -> dict[str, Path]:
    from workbench.contours import load_document
    from workbench.pipeline.run import map_tasks
    from workbench.surfaces.reconstruct import export_surfaces

    m = parameters.modality
    document = load_document(context.input(f"contours/{parameters.source}/{m}"))
    labels = parameters.labels or document.labels()
    data = document.to_json()
    surfaces = map_tasks(
        reconstruct_label_task,
        [(data, label, parameters.caps, parameters.edge_length) for label in labels],
        scheduler=context.scheduler,
        progress=context.progress,
        what="surfaces",
    )
    out = context.out_dir / f"surfaces_{m}"
    export_surfaces(dict(zip(labels, surfaces)), out, parameters=parameters.model_dump(mode="json"))
    return {f"surfaces/{m}": out}


# ----------------------------------------------------------------------------------------------
# match / assemble
# ----------------------------------------------------------------------------------------------
class MatchParameters(_Parameters):
    fixed: str = "ct"
    moving: str = "cryo"
    model: Literal["rigid", "similarity", "affine", "auto"] = "auto"
    ransac: bool = True
    ransac_threshold: ranges.DISTANCE_MM.type() | None = None
    #: false-alarm level of the leverage-aware outlier test, for the whole landmark set
    outlier_alpha: ranges.OUTLIER_ALPHA.type() = 0.01
    seed: ranges.SEED.type() = 0


def _match(context: RunContext, parameters: MatchParameters) -> dict[str, Path]:
    from workbench.io import write_json
    from workbench.registration.matching import match_landmarks, read_landmarks

    fixed = read_landmarks(context.input(f"landmarks/{parameters.fixed}"))
    moving = read_landmarks(context.input(f"landmarks/{parameters.moving}"))
    result = match_landmarks(
        fixed, moving, model=parameters.model, ransac=parameters.ransac, ransac_threshold=parameters.ransac_threshold, seed=parameters.seed,
        outlier_alpha=parameters.outlier_alpha,
    )
    kind = f"transform/{parameters.moving}_to_{parameters.fixed}"
    path = write_json(context.out_dir / f"{parameters.moving}_to_{parameters.fixed}.json", result.to_json(fixed=parameters.fixed, moving=parameters.moving))
    return {kind: path}


class AssembleParameters(_Parameters):
    reference: str = "ct"
    #: label -> modality it is taken from; labels not listed come from the reference
    components: dict[str, str] = Field(default_factory=dict)


def _assemble(context: RunContext, parameters: AssembleParameters) -> dict[str, Path]:
    from workbench.registration.assemble import Component, assemble_model
    from workbench.surfaces.reconstruct import read_surfaces

    reference = context.input(f"surfaces/{parameters.reference}")
    chosen = {label: parameters.reference for label in read_surfaces(reference)} | parameters.components
    components = []
    for label, modality in sorted(chosen.items()):
        files = read_surfaces(context.input(f"surfaces/{modality}"))
        if label not in files:
            raise WorkbenchError(f"component {label!r}: no surface from modality {modality!r}", source=context.input(f"surfaces/{modality}"))
        source = files[label]
        transform = None if modality == parameters.reference else context.input(f"transform/{modality}_to_{parameters.reference}")
        components.append(Component(label, modality, source, transform))
    folder = context.out_dir / "model"
    assemble_model(components, folder, space=parameters.reference, relative_to=context.out_dir.parent)
    return {"assembly": folder}


# ----------------------------------------------------------------------------------------------
# the topological model
# ----------------------------------------------------------------------------------------------
class FromAssemblyParameters(_Parameters):
    #: the assembly's components that are bones (the rest -- skin, muscles -- stay surfaces)
    bones: list[str] = Field(min_length=1)
    name: str = Field("model", min_length=1)


def _model_from_assembly(context: RunContext, parameters: FromAssemblyParameters) -> dict[str, Path]:
    from workbench.model.skeleton import model_from_assembly

    out = model_from_assembly(context.input("assembly"), parameters.bones, context.out_dir / "model.json", name=parameters.name)
    return {"topological_model": out}


class TemplateParameters(_Parameters):
    """Which template (``workbench model template`` writes the same model)."""

    template: Literal["upper-limb"] = "upper-limb"


def _model_template(context: RunContext, parameters: TemplateParameters) -> dict[str, Path]:
    from workbench.model.entities import save_model
    from workbench.model.template import upper_limb

    model, files = upper_limb()
    return {"topological_model": save_model(model, context.out_dir / "model.json", meshes=files)}


# ----------------------------------------------------------------------------------------------
# evaluate
# ----------------------------------------------------------------------------------------------
class EvaluateParameters(_Parameters):
    modalities: list[str] = Field(default_factory=lambda: ["ct", "cryo"])
    samples: ranges.Range("a number of samples", 1, 10**7, integer=True).type() = 5000


def _evaluate(context: RunContext, parameters: EvaluateParameters) -> dict[str, Path]:
    from workbench.pipeline import evaluation
    from workbench.io import write_json

    metrics = evaluation.run_metrics(context.inputs, modalities=parameters.modalities, samples=parameters.samples)
    return {"metrics": write_json(context.out_dir / "metrics.json", metrics)}


STEPS = [
    FunctionStep("phantom", _phantom, PhantomParameters, reads=(), version="1",
                 writes=("phantom", "volume/ct", "volume/cryo", "contours/rough/ct", "contours/rough/cryo", "contours/truth/ct",
                         "contours/truth/cryo", "landmarks/ct", "landmarks/cryo"),
                 summary="the two-modality forearm phantom with ground truth, rough polygons and landmarks"),
    FunctionStep("load", _load, LoadParameters, reads=(), writes=("volume/{modality}", "contours/rough/{modality}", "landmarks/{modality}"),
                 artefacts_function=_load_artefacts, version="1",
                 summary="read an image (and optional rough contours / landmarks) for one modality"),
    FunctionStep("preprocess", _preprocess, PreprocessParameters, reads=("volume/{modality}",), writes=("volume/{modality}",),
                 version="1", summary="filter a modality's volume (median, gaussian, edge-preserving, window/level, downsample)"),
    FunctionStep("segment", _segment, SegmentParameters, reads=("volume/{modality}", "contours/rough/{modality}"),
                 writes=("contours/fitted/{modality}",), version="1", summary="fit every rough polygon with discrete snakes"),
    FunctionStep("reconstruct", _reconstruct, ReconstructParameters, reads=("contours/{source}/{modality}",),
                 writes=("surfaces/{modality}",), version="1", summary="join each label's contours into a closed surface"),
    FunctionStep("match", _match, MatchParameters, reads=("landmarks/{fixed}", "landmarks/{moving}"),
                 writes=("transform/{moving}_to_{fixed}",), version="1", summary="landmark-based transform between two modalities"),
    FunctionStep("assemble", _assemble, AssembleParameters, reads=("surfaces/{reference}", "*"), writes=("assembly",), version="1",
                 summary="gather the components of all modalities into one space (mm)"),
    FunctionStep("model.from_assembly", _model_from_assembly, FromAssemblyParameters, reads=("assembly",), writes=("topological_model",),
                 version="1", summary="start a topological model (model.json) from an assembly: its bones with their meshes, frames = O0"),
    FunctionStep("model.template", _model_template, TemplateParameters, reads=(), writes=("topological_model",), version="1",
                 summary="a template topological model (the seed's upper limb, placeholder bone geometry)"),
    FunctionStep("evaluate", _evaluate, EvaluateParameters, reads=("*",), writes=("metrics",), version="1",
                 summary="accuracy against the phantom's ground truth: boundary, surface and target errors"),
]
