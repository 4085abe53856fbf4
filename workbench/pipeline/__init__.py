"""Reproducible pipeline runs: recipes of registered steps, run into hash-checked run folders.

* :mod:`.run` -- recipes (:func:`load_recipe`, :func:`plan`), :func:`run_recipe`, the run folder,
  :func:`content_hash`, :func:`map_tasks` (local threads or dask.distributed)
* :mod:`.artefacts` -- the registry of artefact kinds: one meaning, one reader and one writer each
* :mod:`.steps` -- the built-in steps (registered through entry points like any plugin)
* :mod:`.evaluation` -- a run's accuracy against the phantom's ground truth

The plugin contract itself (:class:`~workbench.plugins.Step`, :class:`~workbench.plugins.RunContext`)
is core: :mod:`workbench.plugins`.
"""

from workbench.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "run": ["Recipe", "RecipeStep", "PlannedStep", "RunResult", "StepRecord", "load_recipe", "plan", "run_recipe", "content_hash",
            "map_tasks", "RECIPE_FORMAT"],
    "artefacts": ["ArtefactKind", "artefact_kind", "artefact_kinds", "read_artefact"],
})
