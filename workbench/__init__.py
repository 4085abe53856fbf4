"""Anatomy workbench: from image slices to a simulation-ready musculoskeletal model.

Arrays are ``(z, y, x)``; spacing ``(dz, dy, dx)`` in mm travels with them in
:class:`workbench.volume.Volume`; meshes and physical points are ``(x, y, z)`` in mm.

Stages, each importing only the ones before it (checked by the import contract in
``pyproject.toml``): the core modules here (``errors``, ``volume``, ``io``, ``contours``,
``geometry``, ``filenames``, ``plugins``, ``lazy``) -> :mod:`~workbench.segmentation` ->
:mod:`~workbench.surfaces` -> :mod:`~workbench.synthetic` -> :mod:`~workbench.registration` ->
:mod:`~workbench.model` -> :mod:`~workbench.pipeline` -> :mod:`~workbench.cli` ->
:mod:`~workbench.napari`.
"""

import importlib
import importlib.abc
import importlib.util
import sys
import warnings

__version__ = "0.1.0"

#: modules that moved into the stage subpackages in 0.2; the old paths work until 0.3
MOVED_MODULES = {
    "workbench.snake_kernels": "workbench.segmentation._snake_kernels",
    "workbench.snake": "workbench.segmentation.snake",
    "workbench.septum": "workbench.segmentation.septum",
    "workbench.segment": "workbench.segmentation.segment",
    "workbench.gradient": "workbench.segmentation.gradient",
    "workbench.preprocess": "workbench.segmentation.preprocess",
    "workbench.metrics": "workbench.segmentation.metrics",
    "workbench.reconstruct": "workbench.surfaces.reconstruct",
    "workbench.mesh": "workbench.surfaces.mesh",
    "workbench.shapes": "workbench.synthetic.shapes",
    "workbench.phantom": "workbench.synthetic.phantom",
    "workbench.matching": "workbench.registration.matching",
    "workbench.transforms": "workbench.registration.transforms",
    "workbench.assemble": "workbench.registration.assemble",
    "workbench.steps": "workbench.pipeline.steps",
    "workbench.evaluation": "workbench.pipeline.evaluation",
    "workbench.matching_cli": "workbench.cli.matching",
    "workbench.cli_common": "workbench.cli.common",
    "workbench.model.cli": "workbench.cli.model",
    "workbench.model.display": "workbench.napari.model_view",
}


class _MovedModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Answers an old module path with the module at its new place (the same object, so a
    monkeypatch through either name is seen by both), with a DeprecationWarning."""

    def find_spec(self, fullname, path=None, target=None):
        return importlib.util.spec_from_loader(fullname, self) if fullname in MOVED_MODULES else None

    def create_module(self, spec):
        new = MOVED_MODULES[spec.name]
        warnings.warn(f"{spec.name} moved to {new}; the old import path will be removed in 0.3", DeprecationWarning, stacklevel=2)
        return importlib.import_module(new)

    def exec_module(self, module):
        pass


if not any(isinstance(finder, _MovedModules) for finder in sys.meta_path):
    sys.meta_path.append(_MovedModules())
