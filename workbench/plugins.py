"""Plugins: the steps that pipeline recipes name and that third parties add.

A plugin is any object satisfying :class:`Step` -- an ``id``, a ``version``, a pydantic
``Parameters`` schema, the artefact kinds it ``reads`` and ``writes``, and ``run(context,
parameters)``.  Built-in steps and third-party packages register the same way, through the
entry-point group :data:`ENTRY_POINT_GROUP` in their ``pyproject.toml``::

    [project.entry-points."workbench.plugins"]
    my_step = "my_package.module:STEP"

:func:`discover` loads them with :mod:`importlib.metadata`; a recipe names a step by its ``id``,
never by a Python path.  A broken plugin is reported, not fatal, so one bad package cannot take
the workbench down.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Annotated, Any, Callable, Protocol, get_args, get_origin, runtime_checkable

from pydantic import BaseModel, ConfigDict

from workbench.errors import WorkbenchError

ENTRY_POINT_GROUP = "workbench.plugins"


class NoParameters(BaseModel):
    """Schema of a step that takes no parameters."""

    model_config = ConfigDict(extra="forbid")


# ----------------------------------------------------------------------------------------------
# declared inputs: parameters that name files or folders
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class InputPath:
    """Marks a string parameter as the path of an input ``"file"``, ``"folder"`` or ``"any"``.

    The pipeline resolves it against the recipe's folder, refuses it outside that folder
    (unless the user allows the place with ``--allow-outside``), checks that it exists before
    anything runs, and hashes its *content* into the step's cache key -- so editing the file
    re-runs the step.  Use the aliases :data:`InputFile`, :data:`InputFolder`, :data:`InputFileOrFolder`.
    """

    kind: str = "any"


#: a parameter naming an input file (relative to the recipe)
InputFile = Annotated[str, InputPath("file")]
#: a parameter naming an input folder (relative to the recipe)
InputFolder = Annotated[str, InputPath("folder")]
#: a parameter naming an input file or folder (an image file, a DICOM or slice folder, a zarr store)
InputFileOrFolder = Annotated[str, InputPath("any")]


def declared_inputs(parameters: BaseModel) -> list[tuple[str, str, InputPath]]:
    """Every ``(field name, path value, marker)`` of ``parameters`` whose schema declares an
    :class:`InputPath` (directly, in an ``Optional``, or in a list), in field order."""
    found = []
    for name, info in type(parameters).model_fields.items():
        marker = next((m for m in info.metadata if isinstance(m, InputPath)), None) or _marker_in(info.annotation)
        if marker is None:
            continue
        value = getattr(parameters, name)
        values = value if isinstance(value, (list, tuple)) else [value]
        found += [(name, str(v), marker) for v in values if v is not None]
    return found


def _marker_in(annotation) -> InputPath | None:
    if get_origin(annotation) is Annotated:
        return next((m for m in get_args(annotation)[1:] if isinstance(m, InputPath)), None)
    for argument in get_args(annotation):
        marker = _marker_in(argument)
        if marker is not None:
            return marker
    return None


@dataclass
class RunContext:
    """What a step sees while it runs.

    Attributes
    ----------
    out_dir : Path
        The step's own output folder (inside the run folder); write outputs here.
    inputs : dict
        Artefact kind -> path of what earlier steps wrote (e.g. ``"contours/ct"``).
    progress : callable or None
        ``progress(done, total, what)`` for slice-level progress bars.
    scheduler : str or None
        Dask scheduler address for steps that scale out (``None``: local threads).
    base_dir : Path or None
        Folder that relative input paths in parameters start from (the recipe's folder).
    """

    out_dir: Path
    inputs: dict[str, Path] = field(default_factory=dict)
    progress: Callable[[int, int, str], None] | None = None
    scheduler: str | None = None
    base_dir: Path | None = None

    def path(self, value: str | Path) -> Path:
        """A parameter's path, relative to :attr:`base_dir` unless absolute."""
        value = Path(value)
        return value if value.is_absolute() or self.base_dir is None else self.base_dir / value

    def input(self, kind: str) -> Path:
        try:
            return self.inputs[kind]
        except KeyError:
            known = ", ".join(sorted(self.inputs)) or "nothing yet"
            raise WorkbenchError(f"needs {kind!r}, which no earlier step wrote (available: {known})") from None


@runtime_checkable
class Step(Protocol):
    """The plugin interface (structural: any object with these members is a step)."""

    id: str
    version: str
    summary: str
    Parameters: type[BaseModel]
    reads: tuple[str, ...]
    writes: tuple[str, ...]

    def run(self, context: RunContext, parameters: BaseModel) -> dict[str, Path]:
        """Do the work; return artefact kind -> written path (inside ``context.out_dir``)."""


@dataclass(frozen=True)
class FunctionStep:
    """A :class:`Step` made from a plain function ``run(context, parameters) -> outputs``."""

    id: str
    run_function: Callable[[RunContext, Any], dict[str, Path]]
    Parameters: type[BaseModel] = NoParameters
    reads: tuple[str, ...] = ()
    writes: tuple[str, ...] = ()
    version: str = "1"
    summary: str = ""
    #: optional ``(parameters) -> (reads, writes)`` for outputs that depend on the options
    artefacts_function: Callable[[Any], tuple[list[str], list[str]]] | None = None

    def run(self, context: RunContext, parameters: BaseModel) -> dict[str, Path]:
        return self.run_function(context, parameters)

    def artefacts(self, parameters: BaseModel) -> tuple[list[str], list[str]]:
        """Kinds read and written with these parameters (``{name}`` filled from them)."""
        if self.artefacts_function is not None:
            return self.artefacts_function(parameters)
        return resolve_kinds(self.reads, parameters), resolve_kinds(self.writes, parameters)


def resolve_kinds(kinds, parameters: BaseModel) -> list[str]:
    """Fill ``{name}`` placeholders of artefact kinds from the step's parameters."""
    values = parameters.model_dump()
    try:
        return [kind.format(**values) for kind in kinds]
    except KeyError as exc:
        raise WorkbenchError(f"artefact kind uses unknown parameter {exc}") from None


@dataclass(frozen=True)
class Discovery:
    """Result of :func:`discover`: the steps by id, and plugins that failed to load."""

    steps: dict[str, Step]
    errors: dict[str, str]


def discover() -> Discovery:
    """Load every step registered under :data:`ENTRY_POINT_GROUP` (built-ins included)."""
    steps: dict[str, Step] = {}
    errors: dict[str, str] = {}
    for entry in sorted(metadata.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        try:
            loaded = entry.load()
        except Exception as exc:  # a third party's import error must not break the workbench
            errors[entry.name] = f"{exc.__class__.__name__}: {exc}"
            continue
        for step in loaded if isinstance(loaded, (list, tuple)) else [loaded]:
            problem = _interface_problem(step)
            if problem:
                errors[entry.name] = problem
            elif step.id in steps:
                errors[entry.name] = f"step id {step.id!r} is already registered"
            else:
                steps[step.id] = step
    return Discovery(steps, errors)


def _interface_problem(step) -> str | None:
    if not isinstance(step, Step):
        missing = [name for name in ("id", "version", "summary", "Parameters", "reads", "writes", "run") if not hasattr(step, name)]
        return f"not a workbench step (missing {', '.join(missing)})"
    if not (isinstance(step.Parameters, type) and issubclass(step.Parameters, BaseModel)):
        return "Parameters must be a pydantic model class"
    return None


def get_step(step_id: str, *, discovery: Discovery | None = None) -> Step:
    """The registered step ``step_id``, or a one-line error listing the known ones."""
    discovery = discovery or discover()
    try:
        return discovery.steps[step_id]
    except KeyError:
        hint = f" (failed to load: {discovery.errors[step_id]})" if step_id in discovery.errors else ""
        raise WorkbenchError(
            f"unknown step {step_id!r}{hint} (is the plugin package that provides it installed? `workbench plugins` lists what is); "
            f"known steps: {', '.join(sorted(discovery.steps))}"
        ) from None


def validate_parameters(step: Step, values: dict) -> BaseModel:
    """Check ``values`` against the step's schema; one-line error naming step and field."""
    from pydantic import ValidationError

    try:
        return step.Parameters.model_validate(values or {})
    except ValidationError as exc:
        error = exc.errors()[0]
        where = ".".join(str(part) for part in error["loc"]) or "parameters"
        raise WorkbenchError(f"step {step.id!r}: {where}: {error['msg'].removeprefix('Value error, ')}") from None
