"""Errors the workbench raises for bad input.

Every error that a user can cause (a bad file, a bad parameter) is a :class:`WorkbenchError`
whose message is one line naming the file or entity and the problem.  The CLI prints that
line and exits with status 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

from pathlib import Path


class WorkbenchError(ValueError):
    """A user-facing error: one line naming the file/entity and the problem."""

    def __init__(self, message: str, *, source: str | Path | None = None):
        text = " ".join(str(message).split())
        if source is not None:
            text = f"{source}: {text}"
        super().__init__(text)
        self.source = source
