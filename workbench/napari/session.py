"""The labelling session: structures, contours per structure and slice, parameters, undo/redo and
the autosaved sidecar file.  Pure Python (no Qt, no napari), so it is tested on its own.

Conventions: contour points are ``(row, col)`` pixel coordinates of slice ``slice`` of the
volume re-sliced along ``axis`` (:func:`workbench.segmentation.preprocess.reorient`), exactly as in
``workbench.contours/1`` documents.

Every change builds a new immutable :class:`SessionState`; the previous one goes on the undo
stack, listeners are told, and the state is written atomically to the sidecar.  A sidecar that
cannot be read is renamed to a ``.corrupt-<time>`` backup (never overwritten) and the session
starts empty, saying so in :attr:`Session.restore_message`.
"""

from __future__ import annotations

import contextlib
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Iterable, Mapping

import numpy as np

from workbench.errors import WorkbenchError
from workbench.volume import AXES

SESSION_FORMAT = "workbench.session/1"
#: distinct, colour-blind friendly defaults (Okabe-Ito), cycled for new structures
PALETTE = ("#e69f00", "#56b4e9", "#009e73", "#f0e442", "#0072b2", "#d55e00", "#cc79a7", "#ffffff")
UNDO_LIMIT = 200


@dataclass(frozen=True)
class Structure:
    """One anatomical structure being labelled: its name, display colour (``#rrggbb``), snake
    preset and the parameters overridden on top of that preset."""

    name: str
    colour: str
    preset: str
    overrides: tuple[tuple[str, object], ...] = ()

    def parameters(self, modality: str | None = None):
        """The :class:`workbench.segmentation.snake.SnakeParameters` this structure is fitted with,
        on an image of ``modality`` (``ct`` or ``cryosection``, the preset's variant for colour
        images; ``None``: CT).  Lengths are in mm."""
        from workbench.segmentation.snake import resolve_parameters

        return resolve_parameters(self.preset, modality, **dict(self.overrides))


@dataclass(frozen=True, eq=False)
class ContourRecord:
    """One closed contour of a structure on one slice.

    ``points`` are ``(row, col)`` of slice ``slice`` along ``axis``; ``rough`` is the polygon the
    contour was fitted from (refits start there, not from the previous fit); ``fit`` is
    :meth:`workbench.segmentation.snake.SnakeFit.info` (``None`` for a contour not fitted since its last
    edit), ``weak`` flags each point where the image edge was weak and ``confidence`` is the
    fit's per-point confidence in [0, 1] (:attr:`workbench.segmentation.snake.SnakeFit.confidence`).
    """

    uid: int
    structure: str
    axis: str
    slice: int
    points: np.ndarray
    rough: np.ndarray | None = None
    fit: Mapping | None = None
    weak: np.ndarray | None = None
    confidence: np.ndarray | None = None

    def same_points(self, points) -> bool:
        points = np.asarray(points, dtype=float)
        return points.shape == self.points.shape and np.allclose(points, self.points, atol=1e-6)


def _frozen(values, dtype=float) -> np.ndarray | None:
    """A read-only copy, so records shared by the undo stack cannot change under it."""
    if values is None:
        return None
    array = np.array(values, dtype=dtype)
    array.setflags(write=False)
    return array


def _weak_flags(weak) -> np.ndarray | None:
    return _frozen(weak, dtype=bool)


@dataclass(frozen=True)
class SessionState:
    """An immutable snapshot: what undo/redo restores and what the sidecar stores."""

    structures: tuple[Structure, ...] = ()
    contours: Mapping[int, ContourRecord] = field(default_factory=dict)
    next_uid: int = 1

    def structure(self, name: str) -> Structure:
        for structure in self.structures:
            if structure.name == name:
                return structure
        raise WorkbenchError(f"no structure named {name!r}")


class Session:
    """Mutable holder of the current :class:`SessionState` with undo/redo and autosave.

    Parameters
    ----------
    sidecar : path, optional
        Where the session is autosaved after every change (atomically); ``None`` keeps it in
        memory only.
    image : dict, optional
        Identity of the labelled image (e.g. ``{"path": ..., "shape": [Z, Y, X]}``), stored in
        the sidecar and checked when it is reopened.
    saver : BackgroundSaver, optional
        Writes the autosaves on a thread (the GUI's choice: big sessions take a while to encode);
        without it they are written before each change returns.
    """

    def __init__(self, *, sidecar: str | Path | None = None, image: Mapping | None = None, saver: "BackgroundSaver | None" = None):
        self.sidecar = Path(sidecar) if sidecar is not None else None
        self.saver = saver
        self.image = dict(image or {})
        #: the labelled image's modality (``ct`` or ``cryosection``: colour), which picks each
        #: preset's variant (:meth:`parameters`); set by the dock when it opens an image
        self.modality: str | None = None
        self.state = SessionState()
        self.restore_message = ""
        self._undo: list[tuple[SessionState, str, object]] = []
        self._redo: list[tuple[SessionState, str, object]] = []
        self._listeners: list[Callable[[str], None]] = []
        self._draft: SessionState | None = None

    # -- observation -------------------------------------------------------------------------
    def subscribe(self, listener: Callable[[str], None]) -> None:
        """Call ``listener(description)`` after every change, undo and redo."""
        self._listeners.append(listener)

    def unsubscribe(self, listener: Callable[[str], None]) -> None:
        self._listeners.remove(listener)

    def _notify(self, description: str) -> None:
        for listener in list(self._listeners):
            listener(description)

    # -- changing ------------------------------------------------------------------------------
    @property
    def _current(self) -> SessionState:
        return self._draft if self._draft is not None else self.state

    def _set(self, new: SessionState, description: str) -> None:
        if self._draft is not None:
            self._draft = new
        else:
            self._commit(new, description)

    @contextlib.contextmanager
    def change(self, description: str, *, merge_key=None):
        """Group the changes made inside the block into one undo step.

        Consecutive blocks with the same (not ``None``) ``merge_key`` share one undo step, so a
        background fit of a slice range, applied slice by slice, is undone at once.
        """
        if self._draft is not None:  # nested: the outer block commits
            yield self
            return
        self._draft = self.state
        try:
            yield self
            new = self._draft
        finally:
            self._draft = None
        self._commit(new, description, merge_key=merge_key)

    def _commit(self, new: SessionState, description: str, *, merge_key=None) -> None:
        if new is self.state:
            return
        if merge_key is None or not self._undo or self._undo[-1][2] != merge_key:
            self._undo.append((self.state, description, merge_key))
            del self._undo[:-UNDO_LIMIT]
        self._redo.clear()
        self.state = new
        self._after_change(description)

    def _after_change(self, description: str) -> None:
        try:
            self.autosave()
        finally:  # the views follow the state even when saving it failed
            self._notify(description)

    # -- undo / redo ---------------------------------------------------------------------------
    @property
    def can_undo(self) -> bool:
        return bool(self._undo)

    @property
    def can_redo(self) -> bool:
        return bool(self._redo)

    def undo(self) -> str | None:
        """Restore the state before the last change; returns its description (``None`` if none)."""
        return self._step(self._undo, self._redo)

    def redo(self) -> str | None:
        """Re-apply the last undone change; returns its description (``None`` if none)."""
        return self._step(self._redo, self._undo)

    def _step(self, source, target) -> str | None:
        if not source or self._draft is not None:
            return None
        previous, description, _ = source.pop()
        target.append((self.state, description, None))
        self.state = previous
        self._after_change(description)
        return description

    # -- structures ----------------------------------------------------------------------------
    def parameters(self, name: str):
        """The snake parameters of structure ``name`` for this session's image modality."""
        return self._current.structure(name).parameters(self.modality)

    def add_structure(self, name: str, *, preset: str = "bone", colour: str | None = None) -> Structure:
        """Add a structure (names are unique; the preset must exist)."""
        from workbench.segmentation.snake import resolve_parameters

        name = _clean_name(name)
        state = self._current
        if any(s.name == name for s in state.structures):
            raise WorkbenchError(f"a structure named {name!r} already exists")
        resolve_parameters(preset)
        colour = colour or PALETTE[len(state.structures) % len(PALETTE)]
        structure = Structure(name, _hex_colour(colour), preset)
        self._set(replace(state, structures=state.structures + (structure,)), f"add {name}")
        return structure

    def rename_structure(self, old: str, new: str) -> None:
        """Rename a structure and relabel its contours."""
        new = _clean_name(new)
        state = self._current
        structure = state.structure(old)
        if new == old:
            return
        if any(s.name == new for s in state.structures):
            raise WorkbenchError(f"a structure named {new!r} already exists")
        structures = tuple(replace(s, name=new) if s.name == old else s for s in state.structures)
        contours = {uid: replace(c, structure=new) if c.structure == old else c for uid, c in state.contours.items()}
        self._set(replace(state, structures=structures, contours=contours), f"rename {structure.name} to {new}")

    def remove_structure(self, name: str) -> None:
        """Delete a structure and all its contours."""
        state = self._current
        state.structure(name)
        structures = tuple(s for s in state.structures if s.name != name)
        contours = {uid: c for uid, c in state.contours.items() if c.structure != name}
        self._set(replace(state, structures=structures, contours=contours), f"delete {name}")

    def update_structure(self, name: str, *, colour: str | None = None, preset: str | None = None) -> None:
        """Change a structure's colour and/or preset (a new preset drops the overrides)."""
        from workbench.segmentation.snake import resolve_parameters

        state = self._current
        structure = state.structure(name)
        changes = {}
        if colour is not None:
            changes["colour"] = _hex_colour(colour)
        if preset is not None and preset != structure.preset:
            resolve_parameters(preset)
            changes |= {"preset": preset, "overrides": ()}
        if changes:
            self._replace_structure(state, replace(structure, **changes), f"edit {name}")

    def set_parameter(self, name: str, parameter: str, value) -> None:
        """Override one snake parameter of a structure's preset (validated at once)."""
        state = self._current
        structure = state.structure(name)
        overrides = dict(structure.overrides) | {parameter: value}
        candidate = replace(structure, overrides=tuple(sorted(overrides.items())))
        candidate.parameters(self.modality)  # raises a WorkbenchError for unknown names or bad values
        self._replace_structure(state, candidate, f"{name}: {parameter} = {value}")

    def reset_parameters(self, name: str) -> None:
        """Back to the plain preset."""
        state = self._current
        self._replace_structure(state, replace(state.structure(name), overrides=()), f"{name}: reset parameters")

    def _replace_structure(self, state: SessionState, structure: Structure, description: str) -> None:
        old = state.structure(structure.name)
        if old == structure:
            return
        structures = tuple(structure if s.name == structure.name else s for s in state.structures)
        self._set(replace(state, structures=structures), description)

    # -- contours ------------------------------------------------------------------------------
    def contours(self, *, structure: str | None = None, axis: str | None = None, slice: int | None = None) -> list[ContourRecord]:
        """Contours matching every filter given, in creation order."""
        return [
            c
            for c in self._current.contours.values()
            if (structure is None or c.structure == structure)
            and (axis is None or c.axis == axis)
            and (slice is None or c.slice == slice)
        ]

    def has_contour(self, uid: int) -> bool:
        return uid in self._current.contours

    def contour(self, uid: int) -> ContourRecord:
        try:
            return self._current.contours[uid]
        except KeyError:
            raise WorkbenchError(f"no contour with id {uid}") from None

    def add_contour(self, structure: str, *, axis: str, slice: int, points, rough=None, fit=None, weak=None, confidence=None) -> int:
        """Add a contour; ``points`` ``(N, 2)`` are ``(row, col)`` of slice ``slice`` along
        ``axis``.  Returns its id."""
        state = self._current
        state.structure(structure)
        record = _record(state.next_uid, structure, axis, slice, points, rough=rough, fit=fit, weak=weak, confidence=confidence)
        contours = dict(state.contours) | {record.uid: record}
        self._set(replace(state, contours=contours, next_uid=state.next_uid + 1), f"add {structure} contour")
        return record.uid

    def update_contour(self, uid: int, *, points, rough=None, fit=None, weak=None, confidence=None, slice: int | None = None) -> None:
        """Replace a contour's points (``(row, col)``), rough polygon and fit record (optionally
        moving it to another slice)."""
        state = self._current
        old = self.contour(uid)
        record = _record(uid, old.structure, old.axis, old.slice if slice is None else slice, points, rough=rough, fit=fit, weak=weak, confidence=confidence)
        self._set(replace(state, contours=dict(state.contours) | {uid: record}), f"edit {old.structure} contour")

    def remove_contours(self, uids: Iterable[int]) -> None:
        state = self._current
        uids = set(uids)
        if uids & set(state.contours):
            contours = {uid: c for uid, c in state.contours.items() if uid not in uids}
            self._set(replace(state, contours=contours), "delete contours")

    def sync_drawn(self, structure: str, *, axis: str, shapes: list[tuple[int | None, int, np.ndarray]]) -> list[int]:
        """Make the structure's contours on ``axis`` equal to what is drawn.

        ``shapes`` are ``(uid or None, slice, (row, col) points)`` read from the drawing layer:
        unknown ids are new polygons, changed points are edits (which drop the fit record), and
        contours no longer drawn are deleted -- all one undo step.  Returns the id of each shape.
        """
        uids: list[int] = []
        with self.change(f"draw {structure}"):
            known = {c.uid: c for c in self.contours(structure=structure, axis=axis)}
            for uid, slice_, points in shapes:
                record = known.pop(uid, None) if uid is not None else None
                if record is None:
                    uids.append(self.add_contour(structure, axis=axis, slice=slice_, points=points, rough=points))
                else:
                    if record.slice != slice_ or not record.same_points(points):
                        self.update_contour(record.uid, points=points, rough=points, slice=slice_)
                    uids.append(record.uid)
            self.remove_contours(known)
        return uids

    # -- persistence ---------------------------------------------------------------------------
    def to_json(self) -> dict:
        return _session_json(self.state, self.image)

    def autosave(self) -> None:
        """Write the session to its sidecar (atomically); no-op without a sidecar.

        With a ``saver`` (e.g. :class:`BackgroundSaver`) the snapshot is handed to it and written
        off the caller's thread; a failure of an earlier background write is raised here.
        """
        if self.sidecar is None:
            return
        state, image = self.state, dict(self.image)
        if self.saver is None:
            from workbench.io import write_json

            write_json(self.sidecar, _session_json(state, image), compact=True)
        else:
            self.saver.save(self.sidecar, lambda: _session_json(state, image))

    def flush(self) -> None:
        """Wait until every autosave handed to the background saver is on disk."""
        if self.saver is not None:
            self.saver.flush()

    @classmethod
    def open(cls, sidecar: str | Path, *, image: Mapping | None = None, saver: "BackgroundSaver | None" = None) -> "Session":
        """Restore the session saved in ``sidecar`` (or start empty if there is none).

        A sidecar that is unreadable, of another format or saved for another image (different
        ``shape``) is renamed to ``<sidecar>.corrupt-<UTC time>`` and the new session starts
        empty; :attr:`restore_message` says what happened in one line.
        """
        session = cls(sidecar=sidecar, image=image, saver=saver)
        sidecar = Path(sidecar)
        if not sidecar.exists():
            return session
        try:
            session.state = _parse_session(sidecar, image or {})
        except WorkbenchError as exc:
            backup = sidecar.with_name(f"{sidecar.name}.corrupt-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}")
            sidecar.rename(backup)
            session.restore_message = f"{exc}; kept it as {backup.name} and started a new session"
            return session
        count = len(session.state.contours)
        session.restore_message = f"restored {len(session.state.structures)} structure(s) and {count} contour(s) from {sidecar.name}"
        return session


class BackgroundSaver:
    """Writes session snapshots to their sidecars on a worker thread, newest first: a snapshot
    still waiting when a newer one arrives is dropped (the newer one contains it).  The thread
    ends when idle and is not a daemon, so the interpreter finishes a write before exiting."""

    def __init__(self):
        self._condition = threading.Condition()
        self._pending: tuple[Path, Callable[[], dict]] | None = None
        self._busy = False
        self._error: Exception | None = None

    def save(self, path: Path, document: Callable[[], dict]) -> None:
        """Queue ``document()`` (a JSON-ready dict, built on the worker) for ``path``."""
        with self._condition:
            if self._error is not None:
                error, self._error = self._error, None
                raise WorkbenchError(f"autosave failed ({error})", source=path)
            self._pending = (path, document)
            if not self._busy:
                self._busy = True
                threading.Thread(target=self._run, name="session-autosave").start()

    def flush(self) -> None:
        """Block until nothing is pending or being written."""
        with self._condition:
            self._condition.wait_for(lambda: not self._busy)

    def _run(self) -> None:
        from workbench.io import write_json

        while True:
            with self._condition:
                if self._pending is None:
                    self._busy = False
                    self._condition.notify_all()
                    return
                (path, document), self._pending = self._pending, None
            try:
                write_json(path, document(), compact=True)
            except Exception as exc:  # reported by the next save(); the thread must not die silently
                with self._condition:
                    self._error = exc


def _session_json(state: SessionState, image: Mapping) -> dict:
    return {
        "format": SESSION_FORMAT,
        "image": dict(image),
        "structures": [
            {"name": s.name, "colour": s.colour, "preset": s.preset, "overrides": dict(s.overrides)} for s in state.structures
        ],
        "next_uid": state.next_uid,
        "contours": [_record_json(c) for c in state.contours.values()],
    }


def _record(uid, structure, axis, slice_, points, *, rough=None, fit=None, weak=None, confidence=None) -> ContourRecord:
    if axis not in AXES:
        raise WorkbenchError(f"unknown axis {axis!r}; choose one of {', '.join(AXES)}")
    points = _frozen(points)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) < 3 or not np.isfinite(points).all():
        raise WorkbenchError(f"{structure} contour: expected >= 3 finite (row, col) points, got shape {points.shape}")
    if confidence is not None and len(confidence) != len(points):
        confidence = None  # belongs to other points (e.g. a fit's, after an edit)
    return ContourRecord(uid, structure, axis, int(slice_), points, _frozen(rough), fit, _weak_flags(weak), _frozen(confidence))


def _record_json(record: ContourRecord) -> dict:
    data = {
        "uid": record.uid,
        "structure": record.structure,
        "axis": record.axis,
        "slice": record.slice,
        "points": np.round(record.points, 4).tolist(),
    }
    if record.rough is not None:
        data["rough"] = np.round(record.rough, 4).tolist()
    if record.fit is not None:
        data["fit"] = dict(record.fit)
    if record.weak is not None:
        data["weak"] = np.flatnonzero(record.weak).tolist()
    if record.confidence is not None:
        data["confidence"] = np.round(record.confidence, 3).tolist()
    return data


def _parse_session(sidecar: Path, image: Mapping) -> SessionState:
    from workbench.io import read_json

    data = read_json(sidecar)
    if data.get("format") != SESSION_FORMAT:
        raise WorkbenchError(f"not a labelling session (format is {data.get('format')!r})", source=sidecar)
    saved_shape = (data.get("image") or {}).get("shape")
    if image.get("shape") is not None and saved_shape is not None and list(saved_shape) != list(image["shape"]):
        raise WorkbenchError(f"saved for an image of shape {saved_shape}, this one is {list(image['shape'])}", source=sidecar)
    try:
        structures = tuple(
            Structure(s["name"], _hex_colour(s["colour"]), s["preset"], tuple(sorted(s.get("overrides", {}).items())))
            for s in data["structures"]
        )
        contours = {}
        for c in data["contours"]:
            weak = None
            if "weak" in c:
                weak = np.zeros(len(c["points"]), dtype=bool)
                weak[np.asarray(c["weak"], dtype=int)] = True
            record = _record(int(c["uid"]), c["structure"], c["axis"], c["slice"], c["points"], rough=c.get("rough"), fit=c.get("fit"), weak=weak,
                             confidence=c.get("confidence"))
            contours[record.uid] = record
        next_uid = max([int(data.get("next_uid", 1)), *(uid + 1 for uid in contours)])
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        message = exc.args[0] if isinstance(exc, WorkbenchError) else f"{type(exc).__name__}: {exc}"
        raise WorkbenchError(f"damaged labelling session ({message})", source=sidecar) from None
    names = {s.name for s in structures}
    orphans = sorted({c.structure for c in contours.values()} - names)
    if orphans or len(names) != len(structures):
        raise WorkbenchError(f"damaged labelling session (contours of unknown structures {orphans} or duplicate names)", source=sidecar)
    return SessionState(structures, contours, next_uid)


def _clean_name(name: str) -> str:
    name = " ".join(str(name).split())
    if not name:
        raise WorkbenchError("a structure needs a name")
    return name


def _hex_colour(colour) -> str:
    """``#rrggbb`` from a hex string or an RGB(A) sequence of 0-1 floats."""
    if isinstance(colour, str):
        text = colour.strip().lower()
        if len(text) in (7, 9) and text.startswith("#") and all(ch in "0123456789abcdef" for ch in text[1:]):
            return text[:7]
        raise WorkbenchError(f"colour must be #rrggbb, got {colour!r}")
    values = np.asarray(colour, dtype=float).ravel()[:3]
    if len(values) != 3 or not np.all((0 <= values) & (values <= 1)):
        raise WorkbenchError(f"colour must be #rrggbb or three 0-1 numbers, got {colour!r}")
    return "#" + "".join(f"{int(round(v * 255)):02x}" for v in values)


def sidecar_for(image_path: str | Path) -> Path:
    """The session sidecar of an image file or slice folder: ``<name>.workbench-session.json``
    beside it, or -- when that folder is not writable (shared, read-only data) -- in the user's
    state folder (``$XDG_STATE_HOME/anatomy-workbench/sessions``), named after the image's
    absolute path so that reopening the same image finds it again."""
    import hashlib
    import os

    path = Path(image_path).absolute()
    name = f"{path.name}.workbench-session.json"
    if os.access(path.parent, os.W_OK):
        return path.parent / name
    state = Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state")
    digest = hashlib.sha256(str(path).encode()).hexdigest()[:12]
    return state / "anatomy-workbench" / "sessions" / f"{digest}-{name}"
