"""The ``workbench`` command line (headless: never imports Qt or napari).

* :mod:`.main` -- the app, ``segment``, ``evaluate``, ``presets``, ``phantom``, ``reconstruct``,
  ``plugins``, ``run``, ``gui``; one-line errors (exit 2), ``--debug`` for tracebacks
* :mod:`.matching` -- ``match``, ``apply``, ``assemble``
* :mod:`.model` -- ``workbench model ...``
* :mod:`.common` -- options shared by the commands
"""

import os

# typer renders help through rich when rich is installed, which costs ~0.2 s of imports on every
# start (half of a `--help`); plain click help unless the user asks for rich
os.environ.setdefault("TYPER_USE_RICH", "0")

from workbench.cli.main import app, main  # noqa: E402  (after the setting above)

__all__ = ["app", "main"]
