"""Reproducible pipeline runs: a recipe of registered steps, executed into a run folder.

A recipe (TOML or YAML, loaded with ``tomllib`` / ``yaml.safe_load`` -- data only, never
code) names steps by their registered id (:mod:`workbench.plugins`)::

    format = "workbench.recipe/1"
    name = "phantom_arm"

    [[steps]]
    id = "phantom"
    [steps.parameters]
    seed = 0

    [[steps]]
    id = "segment"
    name = "segment_ct"          # unique within the recipe; default: the id
    [steps.parameters]
    modality = "ct"

Steps exchange *artefacts* by kind (``"volume/ct"``, ``"contours/fitted/ct"`` ...).  A step
declares what it reads and writes; ``{parameter}`` in a kind is filled from its parameters, so
the whole chain is checked before anything runs.  Each step writes into ``RUN/<name>/``
(atomically, as a whole) with a ``step.json`` recording its cache key: the SHA-256 of the step
id, version, validated parameters and the content hashes of its inputs.  Re-running a recipe
skips every step whose key and outputs are unchanged; outputs are deterministic, so the same
recipe gives byte-identical files.  ``RUN/provenance.json`` records the recipe hash, per-step
parameters, input/output SHA-256, timings, package versions and the git commit;
``RUN/metrics.json`` is the evaluation step's output.

``scheduler`` runs the per-slice / per-label tasks of a step on a ``dask.distributed`` cluster
(an address such as ``tcp://127.0.0.1:8786``); by default they run on local threads.  Tasks
are pure functions of file paths and parameters, so both give the same bytes.
"""

from __future__ import annotations

import hashlib
import json
import platform
import re
import subprocess
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from workbench.errors import WorkbenchError
from workbench.filenames import check_step_name
from workbench.io import (MANIFEST_FORMAT, MANIFEST_NAME, atomic_folder, content_hash, read_json, read_manifest, read_text, sweep_temporaries,
                          write_json, write_manifest)
from workbench.pipeline.artefacts import artefact_kind, artefact_kinds, check_layout
from workbench.plugins import RunContext, Step, declared_inputs, discover, get_step, resolve_kinds, validate_parameters

RECIPE_FORMAT = "workbench.recipe/1"
#: files of the run folder itself; no step may be named like them
RUN_FILES = ("metrics.json", "provenance.json", MANIFEST_NAME, ".workbench-run.lock")
LOCK_NAME = RUN_FILES[-1]
#: a step that reads this sees every artefact written before it (evaluation, assembly)
ALL_ARTEFACTS = "*"
PACKAGES = ("anatomy-workbench", "numpy", "scipy", "scikit-image", "SimpleITK", "opencv-contrib-python-headless", "OpenImageIO", "pymeshlab",
            "trimesh", "pydantic", "dask", "distributed")


# ----------------------------------------------------------------------------------------------
# recipes
# ----------------------------------------------------------------------------------------------
class RecipeStep(BaseModel):
    model_config = ConfigDict(extra="forbid")

    id: str = Field(min_length=1)
    name: str | None = Field(None, min_length=1)
    parameters: dict[str, Any] = Field(default_factory=dict)

    @property
    def label(self) -> str:
        return self.name or self.id

    @model_validator(mode="after")
    def _folder_name(self):
        """The name is the step's folder in the run: one plain name, never a path (an id used
        as the name is checked once it is known to be a registered step, see :func:`plan`)."""
        if self.name is not None:
            try:
                check_step_name(self.name, reserved=RUN_FILES)
            except WorkbenchError as exc:
                raise ValueError(str(exc)) from None
        return self


class Recipe(BaseModel):
    model_config = ConfigDict(extra="forbid")

    format: str = RECIPE_FORMAT
    name: str = "recipe"
    description: str = ""
    #: plugin packages (distribution names) the recipe's steps come from, checked before planning
    requires: list[str] = Field(default_factory=list)
    steps: list[RecipeStep] = Field(min_length=1)

    @model_validator(mode="after")
    def _unique_names(self):
        seen = set()
        for step in self.steps:
            if step.label in seen:
                raise ValueError(f"two steps are named {step.label!r}; give one a distinct 'name'")
            seen.add(step.label)
        return self


def load_recipe(path: str | Path) -> tuple[Recipe, Path]:
    """Read a TOML or YAML recipe; returns it with the folder its relative paths start from."""
    path = Path(path)
    data = _parse_recipe_text(read_text(path, noun="recipe"), path)
    if data.get("format", RECIPE_FORMAT) != RECIPE_FORMAT:
        raise WorkbenchError(f"not a recipe (format is {data.get('format')!r}, expected {RECIPE_FORMAT!r})", source=path)
    try:
        return Recipe.model_validate(data), path.parent.resolve()
    except ValidationError as exc:
        error = exc.errors()[0]
        where = ".".join(str(p) for p in error["loc"]) or "recipe"
        raise WorkbenchError(f"{where}: {error['msg'].removeprefix('Value error, ')}", source=path) from None


def _parse_recipe_text(text: str, path: Path) -> dict:
    if path.suffix.lower() in (".yaml", ".yml"):
        import yaml

        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise WorkbenchError(f"not valid YAML ({str(exc).splitlines()[0]})", source=path) from None
    else:
        import tomllib

        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise WorkbenchError(f"not valid TOML ({exc})", source=path) from None
    if not isinstance(data, dict):
        raise WorkbenchError("a recipe must be a table/mapping at the top level", source=path)
    return data


# ----------------------------------------------------------------------------------------------
# hashing
# ----------------------------------------------------------------------------------------------
def _canonical(value) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=str)


# ----------------------------------------------------------------------------------------------
# planning
# ----------------------------------------------------------------------------------------------
@dataclass
class PlannedStep:
    spec: RecipeStep
    step: Step
    parameters: BaseModel
    reads: list[str]
    writes: list[str]
    #: declared input paths (parameter name -> resolved paths), checked to exist and be allowed
    files: dict[str, list[Path]] = field(default_factory=dict)


def step_artefacts(step: Step, parameters: BaseModel) -> tuple[list[str], list[str]]:
    """What a step reads and writes with these parameters: its ``artefacts(parameters)`` if it
    has one (for outputs that depend on options), else its templated ``reads``/``writes``."""
    dynamic = getattr(step, "artefacts", None)
    if callable(dynamic):
        reads, writes = dynamic(parameters)
        return list(reads), list(writes)
    return resolve_kinds(step.reads, parameters), resolve_kinds(step.writes, parameters)


def plan(recipe: Recipe, *, available=(), base: str | Path | None = None, allow_outside=()) -> list[PlannedStep]:
    """Check the whole recipe before running: known steps, valid parameters, every read
    artefact written by an earlier step (or in ``available``), and every declared input path
    (:class:`workbench.plugins.InputPath`) present and inside ``base`` (the recipe's folder) or
    one of the ``allow_outside`` folders."""
    _check_requirements(recipe.requires)
    discovery = discover()
    kinds = artefact_kinds()
    produced = set(available)
    planned = []
    roots = [Path(p).resolve() for p in ([base] if base is not None else []) + list(allow_outside)]
    for spec in recipe.steps:
        step = get_step(spec.id, discovery=discovery)
        if spec.name is None:
            check_step_name(spec.id, reserved=RUN_FILES)
        parameters = validate_parameters(step, spec.parameters)
        reads, writes = step_artefacts(step, parameters)
        for kind in [*reads, *writes]:
            if kind != ALL_ARTEFACTS:
                try:
                    artefact_kind(kind, kinds=kinds)
                except WorkbenchError as exc:
                    raise WorkbenchError(f"step {spec.label!r}: {exc}") from None
        missing = [kind for kind in reads if kind not in produced and kind != ALL_ARTEFACTS]
        if missing:
            raise WorkbenchError(f"step {spec.label!r} reads {', '.join(missing)}, which no earlier step writes")
        files = _input_files(spec, parameters, base, roots) if base is not None else {}
        produced.update(writes)
        planned.append(PlannedStep(spec, step, parameters, reads, writes, files))
    return planned


#: a distribution name (PEP 508)
_PACKAGE_NAME = re.compile(r"^[A-Za-z0-9]([A-Za-z0-9._-]*[A-Za-z0-9])?$")


def _check_requirements(packages) -> None:
    """Every plugin package a recipe requires is installed, or a one-line error saying which."""
    from importlib import metadata

    for package in packages:
        if not _PACKAGE_NAME.match(package):
            raise WorkbenchError(f"requires: {package!r} is not a package name (letters, digits, '.', '_', '-')")
        try:
            metadata.distribution(package)
        except metadata.PackageNotFoundError:
            raise WorkbenchError(
                f"the recipe needs the plugin package {package!r}, which is not installed "
                f"(pip install {package}; from a clone of the workbench: pip install -e plugins/{package}, or run scripts/setup)"
            ) from None


def _input_files(spec: RecipeStep, parameters: BaseModel, base, roots: list[Path]) -> dict[str, list[Path]]:
    files: dict[str, list[Path]] = {}
    for name, value, marker in declared_inputs(parameters):
        path = (Path(base) / value).resolve()
        where = f"step {spec.label!r}: {name}"
        if not any(path == root or path.is_relative_to(root) for root in roots):
            raise WorkbenchError(f"{where}: {value} is outside the recipe's folder {roots[0]} (allow its folder with --allow-outside)")
        if not path.exists():
            raise WorkbenchError(f"{where}: {value}: no such {'folder' if marker.kind == 'folder' else 'file'}")
        if marker.kind == "file" and not path.is_file():
            raise WorkbenchError(f"{where}: {value} is a folder; a file is expected")
        if marker.kind == "folder" and not path.is_dir():
            raise WorkbenchError(f"{where}: {value} is a file; a folder is expected")
        files.setdefault(name, []).append(path)
    return files


# ----------------------------------------------------------------------------------------------
# running
# ----------------------------------------------------------------------------------------------
@dataclass
class StepRecord:
    name: str
    id: str
    version: str
    parameters: dict
    key: str
    inputs: dict[str, str]
    outputs: dict[str, str]
    seconds: float
    skipped: bool


@dataclass
class RunResult:
    out_dir: Path
    steps: list[StepRecord] = field(default_factory=list)
    metrics: dict | None = None


def run_recipe(
    recipe_path: str | Path,
    out_dir: str | Path,
    *,
    scheduler: str | None = None,
    progress: Callable[[str], None] | None = None,
    force: bool = False,
    allow_outside=(),
) -> RunResult:
    """Run a recipe file into ``out_dir`` (see the module docstring).

    Input paths in the recipe must lie inside its folder or inside one of ``allow_outside``.
    ``out_dir`` must be new, empty or a run folder the workbench wrote (``force`` accepts any
    folder); a second run into the same folder at the same time is refused (a lock), and
    scratch folders a killed run left behind are removed.
    """
    if scheduler:
        check_scheduler_address(scheduler)
    recipe, base = load_recipe(recipe_path)
    out_dir = Path(out_dir)
    planned = plan(recipe, base=base, allow_outside=allow_outside)
    _check_run_folder(out_dir, force=force)
    if scheduler:
        _connect(scheduler).close()  # fail before any step runs
    with _run_folder_lock(out_dir):
        sweep_temporaries(out_dir)
        artefacts: dict[str, Path] = {}
        result = RunResult(out_dir)
        started = time.perf_counter()
        for number, item in enumerate(planned, start=1):
            say = (lambda text, n=number, name=item.spec.label: progress(f"[{n}/{len(planned)}] {name}: {text}")) if progress else None
            record = _run_step(item, artefacts, out_dir, base=base, scheduler=scheduler, say=say, force=force)
            result.steps.append(record)
        metrics_source = artefacts.get("metrics")
        if metrics_source is not None:
            result.metrics = read_json(metrics_source)
            write_json(out_dir / "metrics.json", result.metrics)
        _write_provenance(recipe_path, recipe, result, seconds=time.perf_counter() - started, scheduler=scheduler)
        _write_run_manifest(out_dir, [item.spec.label for item in planned])
    return result


def _check_run_folder(out_dir: Path, *, force: bool) -> None:
    """A run writes into a new or empty folder, or one it wrote before -- never a user's folder."""
    if out_dir.exists() and not out_dir.is_dir():
        raise WorkbenchError("exists and is not a folder; give a run folder", source=out_dir)
    if force or not out_dir.is_dir() or not any(out_dir.iterdir()):
        return
    foreign = sorted(p.name for p in out_dir.iterdir() if p.name not in RUN_FILES)
    if foreign and not (out_dir / MANIFEST_NAME).is_file() and not _legacy_run_folder(out_dir):
        foreign = foreign[0]
        raise WorkbenchError(
            f"not a run folder of the workbench ({foreign!r} in it was not written by a run); choose a new folder or pass --force",
            source=out_dir,
        )


def _write_run_manifest(out_dir: Path, labels=()) -> None:
    """The run folder's marker: the files runs wrote there (its own files and the step
    folders'; files a user added beside them are not claimed)."""
    files = set(read_manifest(out_dir))
    files |= {name for name in RUN_FILES if (out_dir / name).is_file() and name != MANIFEST_NAME}
    for label in labels:
        files |= {f"{label}/{name}" for name in [MANIFEST_NAME, *read_manifest(out_dir / label)]}
    document = {"format": MANIFEST_FORMAT, "files": sorted(f for f in files if (out_dir / f).is_file())}
    write_json(out_dir / MANIFEST_NAME, document)


def _legacy_run_folder(out_dir: Path) -> bool:
    """A run folder written before run folders carried a manifest: its ``provenance.json``."""
    try:
        return read_json(out_dir / "provenance.json").get("format") == "workbench.provenance/1"
    except WorkbenchError:
        return False


def _adopt_legacy_step_folder(folder: Path) -> None:
    """A step folder written before folders carried a manifest is recognised by its
    ``step.json``, when that lists every file in it; it then gets its manifest."""
    if (folder / MANIFEST_NAME).exists() or not (folder / "step.json").is_file():
        return
    try:
        outputs = [folder / rel for rel in read_json(folder / "step.json").get("outputs", {}).values()]
    except (WorkbenchError, AttributeError):
        return
    files = [p for p in folder.rglob("*") if p.is_file() and p.name != "step.json"]
    if all(any(f == out or out in f.parents for out in outputs) for f in files):
        write_manifest(folder)


class _run_folder_lock:
    """An exclusive ``flock`` on ``RUN/.workbench-run.lock`` for the length of a run; a second
    writer is refused at once (the lock dies with its process, so a killed run never blocks).

    A run folder this run created is removed again when the run fails before any step
    finished, so a failing first step leaves no empty folder behind."""

    def __init__(self, out_dir: Path):
        self.out_dir = out_dir
        self.handle = None
        self.created = False

    def __enter__(self):
        import fcntl

        self.created = not self.out_dir.exists()
        self.out_dir.mkdir(parents=True, exist_ok=True)
        if not (self.out_dir / MANIFEST_NAME).is_file():
            _write_run_manifest(self.out_dir)  # marks the folder as a run folder from the first step on
        self.handle = open(self.out_dir / LOCK_NAME, "a+")
        try:
            fcntl.flock(self.handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.handle.close()
            raise WorkbenchError("another workbench run is writing into this folder; wait for it or choose another folder", source=self.out_dir) from None
        return self

    def __exit__(self, kind, *exc):
        if kind is not None and self.created and all(p.name in RUN_FILES for p in self.out_dir.iterdir()):
            shutil.rmtree(self.out_dir, ignore_errors=True)  # still locked: no other run is in it
        self.handle.close()  # releases the lock; the empty lock file stays (removing it would race)
        return False


def _run_step(item: PlannedStep, artefacts, out_dir: Path, *, base: Path, scheduler, say, force: bool = False) -> StepRecord:
    wanted = artefacts if ALL_ARTEFACTS in item.reads else item.reads
    inputs = {kind: artefacts[kind] for kind in wanted if kind in artefacts}
    input_hashes = {kind: content_hash(path) for kind, path in sorted(inputs.items())}
    parameters = item.parameters.model_dump(mode="json")
    file_hashes = {name: [content_hash(path) for path in paths] for name, paths in sorted(item.files.items())}
    key = hashlib.sha256(_canonical([item.step.id, item.step.version, parameters, input_hashes, file_hashes]).encode()).hexdigest()
    folder = out_dir / item.spec.label
    cached = _cached_outputs(folder, key)
    started = time.perf_counter()
    if cached is not None:
        if say:
            say("unchanged, skipped")
        outputs = cached
    else:
        if say:
            say("running")
        _adopt_legacy_step_folder(folder)
        with atomic_folder(folder, force=force) as tmp:
            context = RunContext(out_dir=tmp, inputs=inputs, progress=_slice_progress(say), scheduler=scheduler, base_dir=base)
            try:
                written = item.step.run(context, item.parameters)
            except WorkbenchError as exc:
                raise WorkbenchError(f"step {item.spec.label!r}: {exc}") from None
            relative = _written_outputs(item, written, tmp)
            hashes = {kind: content_hash(tmp / rel) for kind, rel in sorted(relative.items())}
            write_json(tmp / "step.json", {"id": item.step.id, "version": item.step.version, "key": key, "outputs": relative, "sha256": hashes})
        outputs = {kind: folder / rel for kind, rel in relative.items()}
    artefacts.update(outputs)
    recorded = read_json(folder / "step.json")
    return StepRecord(
        name=item.spec.label,
        id=item.step.id,
        version=item.step.version,
        parameters=parameters,
        key=key,
        inputs=input_hashes,
        outputs=recorded["sha256"],
        seconds=round(time.perf_counter() - started, 3),
        skipped=cached is not None,
    )


def _written_outputs(item: PlannedStep, written: dict, tmp: Path) -> dict[str, str]:
    """What the step returned, checked: exactly its declared kinds, inside its folder, each in
    its kind's layout; as paths relative to the folder."""
    undeclared = sorted(set(written) - set(item.writes))
    if undeclared:
        raise WorkbenchError(f"step {item.spec.label!r} wrote {', '.join(undeclared)}, which it does not declare")
    relative = {}
    for kind, path in written.items():
        path = Path(path).resolve()
        if not path.is_relative_to(tmp.resolve()):
            raise WorkbenchError(f"step {item.spec.label!r}: {kind} was written outside the step's folder ({path})")
        try:
            check_layout(kind, path)
        except WorkbenchError as exc:
            raise WorkbenchError(f"step {item.spec.label!r}: {exc}") from None
        relative[kind] = path.relative_to(tmp.resolve()).as_posix()
    return relative


def _cached_outputs(folder: Path, key: str) -> dict[str, Path] | None:
    record_path = folder / "step.json"
    if not record_path.is_file():
        return None
    try:
        record = json.loads(record_path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if record.get("key") != key:
        return None
    outputs = {kind: folder / rel for kind, rel in record.get("outputs", {}).items()}
    try:
        if any(content_hash(path) != record["sha256"][kind] for kind, path in outputs.items()):
            return None
    except (WorkbenchError, KeyError):
        return None
    return outputs


def _slice_progress(say):
    if say is None:
        return None

    def report(done: int, total: int, what: str = "") -> None:
        say(f"{what} {done}/{total}".strip())

    return report


def _write_provenance(recipe_path, recipe: Recipe, result: RunResult, *, seconds: float, scheduler) -> None:
    from importlib import metadata

    versions = {}
    for package in PACKAGES:
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    provenance = {
        "format": "workbench.provenance/1",
        "recipe": {
            "path": str(recipe_path),
            "sha256": content_hash(Path(recipe_path)),
            "canonical_sha256": hashlib.sha256(_canonical(recipe.model_dump()).encode()).hexdigest(),
            "name": recipe.name,
        },
        "steps": [record.__dict__ for record in result.steps],
        "seconds": round(seconds, 3),
        "scheduler": scheduler or "local threads",
        "python": sys.version.split()[0],
        "platform": platform.platform(),
        "packages": versions,
        "git_commit": _git_commit(),
    }
    write_json(result.out_dir / "provenance.json", provenance)


def _git_commit() -> str | None:
    source = Path(__file__).resolve().parents[2]
    try:
        done = subprocess.run(["git", "-C", str(source), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if done.returncode != 0:
        return None
    dirty = subprocess.run(["git", "-C", str(source), "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True, timeout=5)
    return done.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")


# ----------------------------------------------------------------------------------------------
# task fan-out for steps
# ----------------------------------------------------------------------------------------------
def map_tasks(function, items, *, scheduler: str | None = None, progress=None, what: str = "tasks") -> list:
    """``[function(item) for item in items]``, on a dask.distributed cluster at ``scheduler``
    or on local threads; results come back in order whatever finishes first."""
    items = list(items)
    if not items:
        return []
    if scheduler:
        return _map_distributed(function, items, scheduler, progress, what)
    from concurrent.futures import ThreadPoolExecutor, as_completed

    results: list = [None] * len(items)
    with ThreadPoolExecutor(max_workers=min(len(items), 2)) as pool:
        futures = {pool.submit(function, item): i for i, item in enumerate(items)}
        for done, future in enumerate(as_completed(futures), start=1):
            results[futures[future]] = future.result()
            if progress:
                progress(done, len(items), what)
    return results


#: what a dask.distributed scheduler address looks like: PROTOCOL://HOST:PORT
_SCHEDULER_ADDRESS = re.compile(r"^(tcp|tls|ucx|ws|wss)://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")


def check_scheduler_address(address: str) -> str:
    """Refuse, before anything runs, a ``--scheduler`` that is no ``PROTOCOL://HOST:PORT``:
    dask would print the right error and then hang 20 s closing a client that never connected."""
    found = _SCHEDULER_ADDRESS.match(address)
    if not found or not 0 < int(found.group(3)) < 65536:
        raise WorkbenchError(f"--scheduler {address!r} is not a dask scheduler address; give PROTOCOL://HOST:PORT, e.g. tcp://127.0.0.1:8786")
    return address


def _connect(scheduler: str):
    from distributed import Client

    try:
        return Client(scheduler, timeout="10s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise WorkbenchError(f"cannot reach the dask scheduler at {scheduler} ({exc.__class__.__name__})") from None


def _map_distributed(function, items, scheduler, progress, what):
    with _connect(scheduler) as client:
        futures = client.map(function, items, pure=False)
        results = []
        for done, future in enumerate(futures, start=1):
            results.append(future.result())
            if progress:
                progress(done, len(items), what)
    return results
