"""The *structures* part of the labelling dock: the list of structures being labelled (add,
choose, rename, recolour, change preset, delete), each an undoable session change."""

from __future__ import annotations

from magicgui.widgets import ComboBox, Container, LineEdit, PushButton

from workbench.errors import WorkbenchError
from workbench.segmentation.snake import presets


class StructurePanel:
    """The structure controls of the labelling dock ``dock`` (a
    :class:`~workbench.napari.widget.LabellingWidget`).

    Choosing a structure fills its fields and the parameter panel and activates its layer;
    editing a field changes the session, which then refreshes everything through the dock.
    """

    def __init__(self, dock):
        self.dock = dock
        self._panel_structure = None  # the Structure whose fields are shown
        self._quiet = False  # True while this part itself writes to its fields
        # choices are callables because napari resets a dock widget's choices on layer events
        self.new_name = LineEdit(label="new structure")
        self.new_preset = ComboBox(label="with preset", choices=list(presets()))
        self.structure_choice = ComboBox(label="structure", choices=self.names, nullable=True)
        self.name_edit = LineEdit(label="name")
        self.preset_choice = ComboBox(label="preset", choices=list(presets()))
        self.colour_edit = LineEdit(label="colour")
        self.add_button = PushButton(text="Add structure")
        self.rename_button = PushButton(text="Rename")
        self.delete_button = PushButton(text="Delete")
        self.structure_choice.changed.connect(self._on_chosen)
        self.preset_choice.changed.connect(self._on_preset_edited)
        # a colour applies when typed to the end (Enter / focus out), not at every keystroke
        self.colour_edit.native.editingFinished.connect(lambda: self._on_colour_edited(self.colour_edit.value))
        self.add_button.changed.connect(lambda: dock.guard(self._add_typed))
        self.rename_button.changed.connect(lambda: dock.guard(self.rename, self.name_edit.value))
        self.delete_button.changed.connect(lambda: dock.guard(self.delete))

    def widgets(self) -> list:
        """The controls, in the order the dock shows them."""
        row = lambda *widgets: Container(widgets=widgets, layout="horizontal", labels=False)  # noqa: E731
        return [
            Container(widgets=[self.new_name, self.new_preset]),
            self.add_button,
            Container(widgets=[self.structure_choice, self.name_edit, self.preset_choice, self.colour_edit]),
            row(self.rename_button, self.delete_button),
        ]

    def names(self, widget=None) -> list[str]:
        return [s.name for s in self.dock.session.state.structures]

    @property
    def current(self) -> str | None:
        """The structure chosen, ``None`` when there is none."""
        return self.structure_choice.value

    @property
    def structure(self) -> str:
        """The structure chosen (a :class:`WorkbenchError` when there is none)."""
        if self.current is None:
            raise WorkbenchError("add a structure first")
        return self.current

    # -- actions -----------------------------------------------------------------------------
    def add(self, name: str | None = None, *, preset: str = "bone", colour: str | None = None) -> str:
        """Add a structure and make it the current one; returns its name."""
        self.dock.require_image()
        session = self.dock.session
        name = name or f"structure {len(session.state.structures) + 1}"
        session.add_structure(name, preset=preset, colour=colour)
        self.select(name)
        return name

    def _add_typed(self) -> None:
        self.add(self.new_name.value.strip() or None, preset=self.new_preset.value)
        self.new_name.value = ""

    def rename(self, new: str) -> None:
        self.dock.session.rename_structure(self.structure, new)
        self.select(" ".join(new.split()))

    def delete(self) -> None:
        self.dock.session.remove_structure(self.structure)

    def select(self, name: str) -> None:
        self.structure_choice.value = name
        self.dock.contour_layers.activate(name)

    # -- session -> fields -----------------------------------------------------------------
    def refresh(self) -> None:
        """Offer the session's structures, keeping the current one if it still exists."""
        names = self.names()
        current = self.current
        self._quiet = True
        try:
            self.structure_choice.reset_choices()
            self.structure_choice.value = current if current in names else (names[-1] if names else None)
        finally:
            self._quiet = False
        self._on_chosen(self.current)

    def forget(self) -> None:
        """Refill the fields at the next choice (a new session)."""
        self._panel_structure = None

    def _on_chosen(self, name) -> None:
        dock = self.dock
        structure = dock.session.state.structure(name) if name is not None else None
        if structure is self._panel_structure and structure is not None:
            return  # unchanged (structures are immutable): refilling the fields would cost each change
        self._panel_structure = structure
        if structure is None:
            dock.parameters.show(None)
            return
        self._quiet = True
        try:
            self.name_edit.value = structure.name
            self.preset_choice.value = structure.preset
            self.colour_edit.value = structure.colour
        finally:
            self._quiet = False
        dock.parameters.show(structure)
        dock.contour_layers.activate(name)
        dock.fitting.update_quality()
        dock.views.update_preview()

    def _on_preset_edited(self, preset) -> None:
        if not self._quiet and self.current is not None:
            self.dock.guard(self.dock.session.update_structure, self.structure, preset=preset)

    def _on_colour_edited(self, colour) -> None:
        if not self._quiet and self.current is not None:
            self.dock.guard(self.dock.session.update_structure, self.structure, colour=colour)
