"""Errors the workbench raises for bad input.

Every error that a user can cause (a bad file, a bad parameter) is a :class:`WorkbenchError`
whose message is one line naming the file or entity and the problem.  The CLI prints that
line and exits with status 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import contextlib
from pathlib import Path


class WorkbenchError(ValueError):
    """A user-facing error: one line naming the file/entity and the problem."""

    def __init__(self, message: str, *, source: str | Path | None = None):
        text = " ".join(str(message).split())
        if source is not None:
            text = f"{source}: {text}"
        super().__init__(text)
        self.source = source


@contextlib.contextmanager
def naming(source: str | Path | None):
    """Give the errors raised inside that name no file or entity ``source`` as theirs.

    ``with naming(path): work(path)`` turns ``WorkbenchError("is constant")`` into
    ``WorkbenchError("is constant", source=path)``; an error naming its own source is kept."""
    try:
        yield
    except WorkbenchError as exc:
        if exc.source is not None or source is None:
            raise
        raise WorkbenchError(str(exc), source=source) from None


def plain(value) -> str:
    """``value`` as a message shows it: numbers plainly (``0.5``, not ``np.float64(0.5)``; a
    huge integer briefly), sequences and arrays as ``(1, 2, 3)``, ``true``/``false``/``null`` as
    in JSON, strings quoted, anything else by ``repr``."""
    if hasattr(value, "tolist"):  # a numpy scalar or array
        value = value.tolist()
    if isinstance(value, bool) or value is None:
        return {True: "true", False: "false", None: "null"}[value]  # as JSON, TOML and YAML spell them
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, int):
        return str(value) if abs(value) < 10**15 else f"{float(value):g}" if abs(value) < 10**308 else "a huge integer"
    if isinstance(value, (list, tuple)):  # a long one shows its first 8 values
        return "(" + ", ".join([plain(v) for v in value[:8]] + (["..."] if len(value) > 8 else [])) + ")"
    return repr(value)
