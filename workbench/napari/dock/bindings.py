"""Every hook the labelling dock puts into objects that outlive it, so that closing the dock
takes all of them out again.

The viewer, its layer list, dims and cursor, the image layer and the session all live longer
than a dock widget: a callback left in any of them keeps the closed dock alive and answering
(a second dock then fits twice per key press).  Parts of the dock therefore never call
``connect`` / ``bind_key`` / ``append`` on those objects directly but go through a
:class:`Bindings`, and :meth:`Bindings.release` undoes them all, newest first.

Qt signals between the dock's own child widgets need no entry: they die with the widgets.
"""

from __future__ import annotations

from typing import Callable

from qtpy.QtCore import QEvent, QObject


class Bindings:
    """A ledger of connections that can all be released at once.

    Examples
    --------
    >>> from psygnal import Signal
    >>> class Source:
    ...     changed = Signal(int)
    >>> source, seen = Source(), []
    >>> bindings = Bindings()
    >>> _ = bindings.connect(source.changed, seen.append)
    >>> source.changed.emit(1)
    >>> bindings.release()
    >>> source.changed.emit(2)
    >>> seen, len(bindings)
    ([1], 0)
    """

    def __init__(self):
        self._releases: list[Callable[[], None]] = []

    def __len__(self) -> int:
        return len(self._releases)

    def connect(self, signal, slot):
        """``signal.connect(slot)`` until :meth:`release`; returns ``slot``.

        ``signal`` is anything with ``connect`` / ``disconnect`` taking the slot: a napari
        ``EventEmitter``, a psygnal ``SignalInstance`` or a bound Qt signal.
        """
        signal.connect(slot)
        self._releases.append(lambda: _quietly(signal.disconnect, slot))
        return slot

    def adopt(self, signal, slot) -> None:
        """Disconnect ``slot`` from ``signal`` on :meth:`release`, though someone else connected it
        (napari connects a docked widget's ``reset_choices`` and never disconnects it)."""
        self._releases.append(lambda: _quietly(signal.disconnect, slot))

    def append(self, callbacks: list, callback):
        """Add ``callback`` to a napari callback list (``mouse_move_callbacks``,
        ``mouse_drag_callbacks``, ...) until :meth:`release`; returns ``callback``."""
        callbacks.append(callback)
        self._releases.append(lambda: callback in callbacks and callbacks.remove(callback))
        return callback

    def bind_key(self, provider, key: str, func: Callable) -> Callable:
        """``provider.bind_key(key, func)`` (a napari viewer or layer) until :meth:`release`,
        which puts back whatever ``key`` was bound to before; returns ``func``."""
        previous = provider.bind_key(key, func, overwrite=True)

        def unbind():
            current = provider.bind_key(key, None)
            if current is not func and current is not None:  # rebound since: not ours to take
                provider.bind_key(key, current, overwrite=True)
            elif previous is not None:
                provider.bind_key(key, previous, overwrite=True)

        self._releases.append(unbind)
        return func

    def subscribe(self, session, listener: Callable[[str], None]):
        """``session.subscribe(listener)`` (a :class:`~workbench.napari.session.Session`) until
        :meth:`release`; returns ``listener``."""
        session.subscribe(listener)
        self._releases.append(lambda: session.unsubscribe(listener))
        return listener

    def on_release(self, action: Callable[[], None]) -> None:
        """Run ``action`` on :meth:`release` (for a hook none of the methods above covers)."""
        self._releases.append(action)

    def release(self) -> None:
        """Undo every binding, newest first; the ledger is empty afterwards."""
        while self._releases:
            self._releases.pop()()


def _quietly(disconnect, slot) -> None:
    # a slot is gone already when its owner was deleted first (Qt) or the emitter dropped a
    # dead weak reference (napari): nothing is left to release
    try:
        disconnect(slot)
    except (TypeError, RuntimeError, ValueError):
        pass


class CloseWatch(QObject):
    """An event filter calling ``on_close`` when the watched widget leaves the dock it was in
    (napari's removal) or gets a close event (a future napari calling ``close()`` on removal,
    napari/napari#8598); install it with ``widget.installEventFilter``."""

    def __init__(self, on_close: Callable[[], None]):
        super().__init__()
        self._on_close = on_close
        self._docked = False

    def eventFilter(self, watched, event):  # noqa: N802 (Qt's name)
        kind = event.type()
        if kind == QEvent.Type.ParentChange:
            if watched.parent() is not None:
                self._docked = True
            elif self._docked:
                self._on_close()
        elif kind == QEvent.Type.Close:
            self._on_close()
        return False
