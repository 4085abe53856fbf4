"""Base of the topological modeler's napari dock widgets (imported by the plugins' ``napari``
modules only; headless code never imports it): a model file chooser, the plugin's controls, a
status line, and bad input reported in the status line instead of as a traceback."""

from __future__ import annotations

from magicgui.widgets import Container, FileEdit, Label

from workbench.errors import WorkbenchError


class ModelDock(Container):
    """A dock widget editing one model on ``viewer``; subclasses implement :meth:`load`."""

    def __init__(self, viewer, controls: list, *, model_path=None):
        super().__init__(labels=True)
        self.viewer = viewer
        self.path = FileEdit(label="model", filter="*.json")
        self.status = Label(value="")
        self.extend([self.path, *controls, self.status])
        self.path.changed.connect(self.open)
        if model_path is not None:
            self.path.value = model_path

    def open(self, path) -> None:
        """Load the model at ``path`` (errors go to the status line)."""
        self.guard(self.load, path)

    def load(self, path) -> None:
        raise NotImplementedError

    def guard(self, action, *args) -> bool:
        """Run ``action``; a :class:`WorkbenchError` is shown in the status line."""
        try:
            action(*args)
            return True
        except WorkbenchError as exc:
            self.status.value = f"error: {exc}"
            return False
