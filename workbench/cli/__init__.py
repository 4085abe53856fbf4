"""The ``workbench`` command line (headless: never imports Qt or napari).

* :mod:`.main` -- the app, ``segment``, ``evaluate``, ``presets``, ``phantom``, ``reconstruct``,
  ``plugins``, ``run``, ``gui``; one-line errors (exit 2), ``--debug`` for tracebacks
* :mod:`.matching` -- ``match``, ``apply``, ``assemble``
* :mod:`.model` -- ``workbench model ...``
* :mod:`.common` -- options shared by the commands
"""

from workbench.cli.main import app, main

__all__ = ["app", "main"]
