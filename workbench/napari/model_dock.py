"""Base of the topological modeler's napari dock widgets (imported by the plugins' ``napari``
modules only; headless code never imports it): a model file chooser, the plugin's controls, a
status line, and bad input reported in the status line instead of as a traceback.

Choice boxes of a model dock take their choices from a callable on the open model (see
:meth:`ModelDock.names`), never from a list set once: napari resets every ComboBox of a docked
magicgui widget to the choices it was built with on each layer-list change (``reset_choices``),
so a list set after loading would be emptied by the next layer the dock draws.

A dock's hooks into the viewer go through a :class:`~workbench.napari.dock.bindings.Bindings`
and are released when the dock closes (its ✕, ``viewer.window.remove_dock_widget`` or
:meth:`ModelDock.close`), including the ``reset_choices`` connections napari makes when docking
and never undoes.
"""

from __future__ import annotations

from typing import Callable

from magicgui.widgets import Container, FileEdit, Label

from workbench.errors import WorkbenchError
from workbench.napari.dock.bindings import Bindings, CloseWatch

#: the viewer's layer-list events napari connects a docked widget's ``reset_choices`` to
RESET_CHOICES_EVENTS = ("inserted", "removed", "reordered", "renamed")


class ModelDock(Container):
    """A dock widget editing one model on ``viewer``; subclasses implement :meth:`load`."""

    def __init__(self, viewer, controls: list, *, model_path=None):
        super().__init__(labels=True)
        self.viewer = viewer
        self.closed = False
        self.bindings = Bindings()
        self.path = FileEdit(label="model", filter="*.json")
        self.status = Label(value="")
        self.status.native.setWordWrap(True)  # long messages wrap instead of widening the dock (and shrinking the canvas)
        self.extend([self.path, *controls, self.status])
        self.path.changed.connect(self.open)
        for name in RESET_CHOICES_EVENTS:  # napari connects these when docking and never disconnects them
            self.bindings.adopt(getattr(viewer.layers.events, name), self.reset_choices)
        # napari gives a plugin's dock widget no close hook: closing its dock unparents the widget
        self._close_watch = CloseWatch(self.close)
        self.native.installEventFilter(self._close_watch)
        self.bindings.on_release(lambda: self.native.removeEventFilter(self._close_watch))
        if model_path is not None:
            self.path.value = model_path

    @staticmethod
    def names(source: Callable[[], list]) -> Callable:
        """A magicgui ``choices`` callable: ``source()`` (names from the open model), or no
        choice while nothing is open or chosen yet (``source`` raising ``AttributeError`` on a
        ``None`` editor or a :class:`WorkbenchError` for a ``None`` name)."""

        def choices(_widget=None):
            try:
                return list(source())
            except (AttributeError, WorkbenchError):
                return []

        return choices

    def open(self, path) -> None:
        """Load the model at ``path`` (errors go to the status line), then refill every choice
        box from it."""
        if self.guard(self.load, path):
            self.reset_choices()
            self.loaded()

    def load(self, path) -> None:
        raise NotImplementedError

    def loaded(self) -> None:
        """Called after :meth:`load` succeeded and the choice boxes were refilled."""

    def save_target(self):
        """Where *save* writes: the dock's ``save_path`` field ("save to") when filled, else the
        model file that is open -- so saving elsewhere never needs the model field changed (which
        would re-open that path)."""
        target = getattr(self, "save_path", None)
        target = target.value if target is not None else None
        if target is None or str(target) in ("", "."):
            target = self.path.value
        if target is None or str(target) in ("", "."):
            raise WorkbenchError("choose where to save the model (the 'save to' field)")
        return target

    def when_changed(self, widget, action, *, with_value: bool = False) -> None:
        """Run ``action`` (given the new value when ``with_value``) through :meth:`guard`
        whenever ``widget`` changes (a button's click, a field's edit)."""
        if with_value:
            widget.changed.connect(lambda value: self.guard(action, value))
        else:
            widget.changed.connect(lambda _=None: self.guard(action))

    def guard(self, action, *args) -> bool:
        """Run ``action``; a :class:`WorkbenchError` (or a value a control refuses) is shown in
        the status line, never raised into Qt (which aborts the process on an exception in a
        slot)."""
        try:
            action(*args)
            return True
        except (WorkbenchError, ValueError) as exc:
            self.status.value = f"error: {exc}"
            return False

    def close(self) -> None:
        """Release every hook into the viewer (idempotent)."""
        if self.closed:
            return
        self.closed = True
        self.bindings.release()
        super().close()
