"""Names that become paths: labels, modalities and step names turned into safe file names.

A label such as ``"left radius"`` or ``"../x"`` must never become a path that leaves its
folder; a recipe's step name must never name a folder outside the run.  Every writer that
derives a file name from user data goes through here, and every reader finds the file through
the format's own index (``report.json``, ``assembly.json``), never by re-deriving the name.
"""

from __future__ import annotations

import re

from workbench.errors import WorkbenchError

#: what a step name (a folder of the run) may look like
STEP_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.-]*$"


def safe_filename(label: str) -> str:
    """A label as one file-name component: path separators and awkward characters become ``_``.

    Letters of any script are kept (``"Muskel ä"`` -> ``"Muskel_ä"``); the result never
    contains ``/``, never starts with ``.``, and is never empty.

    Examples
    --------
    >>> safe_filename("left radius")
    'left_radius'
    >>> safe_filename("../../etc")
    'etc'
    """
    name = re.sub(r"[^\w.+-]+", "_", label).strip("._")
    return name or "label"


def unique_filenames(labels) -> dict[str, str]:
    """``label -> safe file stem``, distinct for distinct labels (``-2``, ``-3`` ... on clashes,
    compared without case so the names are distinct on any file system too).

    Examples
    --------
    >>> unique_filenames(["a b", "a_b", "c"])
    {'a b': 'a_b', 'a_b': 'a_b-2', 'c': 'c'}
    """
    taken: set[str] = set()
    names = {}
    for label in labels:
        stem, number = safe_filename(label), 1
        candidate = stem
        while candidate.lower() in taken:
            number += 1
            candidate = f"{stem}-{number}"
        taken.add(candidate.lower())
        names[label] = candidate
    return names


def check_step_name(name: str, *, reserved=()) -> str:
    """Refuse a step name that is not one plain folder name, or that is ``reserved``."""
    if not re.match(STEP_NAME_PATTERN, name):
        raise WorkbenchError(f"step name {name!r} must be a plain folder name (letters, digits, '_', '.', '-'; not starting with '.')")
    if name.lower() in {r.lower() for r in reserved}:
        raise WorkbenchError(f"step name {name!r} is reserved for the run folder's own files")
    return name
