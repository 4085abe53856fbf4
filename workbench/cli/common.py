"""Options shared by the ``workbench`` commands (headless: typer only).

Every numeric option is made by :func:`number_option` from a :class:`workbench.ranges.Range`:
its value is checked (finite, within the range, whole where it counts) before the command
runs, a bad value is one line naming the option, and ``--help`` shows the range.  Output file
options refuse a folder the same way (:func:`output_file_option`), before any work is done.
"""

from __future__ import annotations

from pathlib import Path

import typer

from workbench.errors import WorkbenchError
from workbench.ranges import Range

#: every command that writes a folder refuses to replace one it did not write, unless --force
FORCE_OPTION = typer.Option(
    False,
    "--force",
    help="Replace an existing output folder even if the workbench did not write it (its files are lost).",
)


def number_option(default, *flags: str, allowed: Range, help: str, **options):
    """A typer option for a number (or a tuple of numbers) that ``range`` accepts.

    Parameters
    ----------
    default
        The default value (``...`` when required, ``None`` when optional).
    *flags : str
        The option's names; the first names it in messages.
    allowed : Range
        The allowed values; ``--help`` shows them after ``help``.
    help : str
        What the option means.
    **options
        Passed to :func:`typer.Option`.
    """
    name = flags[0]

    def check(value):
        if value is None:
            return None
        if isinstance(value, tuple):
            return tuple(allowed.check(v, name=name) for v in value)
        return allowed.check(value, name=name)

    check.allowed = allowed  # what the fuzz tests read to know the option's range
    return typer.Option(default, *flags, callback=check, parser=_number, help=f"{help} ({allowed.describe()}).", **options)


def _number(text: str):
    """The option's text as a float, or the text itself for the range to refuse by name
    (typer's own parsing would refuse ``1e3`` for an integer in its own words)."""
    try:
        return float(text)
    except ValueError:
        return text


def check_output_file(path: Path | None) -> Path | None:
    """Refuse a folder as an output file, before any work is done (``None`` passes)."""
    if path is not None and path.is_dir():
        raise WorkbenchError("is a folder; give a file name", source=path)
    return path


def output_file_option(default, *flags: str, help: str, **options):
    """A typer option naming an output *file*: an existing folder is refused up front."""
    return typer.Option(default, *flags, callback=check_output_file, help=help, **options)
