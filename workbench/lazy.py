"""Public API of a subpackage, loaded on first use (PEP 562).

A stage's ``__init__`` states its public names and the module each lives in; importing the
package costs nothing, so ``workbench --help`` never pays for numba, SimpleITK or trimesh.
(scikit-image does the same with ``lazy_loader``; this is its few lines without the
dependency.)
"""

from __future__ import annotations

import importlib


def attach(package: str, exports: dict[str, list[str]]):
    """``(__getattr__, __dir__, __all__)`` for ``package`` exporting ``{module: [names]}``.

    Examples
    --------
    >>> getattr_, dir_, all_ = attach("workbench", {"errors": ["WorkbenchError"]})
    >>> getattr_("WorkbenchError").__name__
    'WorkbenchError'
    """
    where = {name: module for module, names in exports.items() for name in names}

    def __getattr__(name: str):
        if name in where:
            return getattr(importlib.import_module(f"{package}.{where[name]}"), name)
        if name in exports:  # the submodule itself
            return importlib.import_module(f"{package}.{name}")
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__():
        return sorted(where)

    return __getattr__, __dir__, sorted(where)
