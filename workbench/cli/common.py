"""Options shared by the ``workbench`` commands (headless: typer only)."""

from __future__ import annotations

import typer

#: every command that writes a folder refuses to replace one it did not write, unless --force
FORCE_OPTION = typer.Option(
    False,
    "--force",
    help="Replace an existing output folder even if the workbench did not write it (its files are lost).",
)
