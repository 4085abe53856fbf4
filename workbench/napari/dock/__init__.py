"""The parts of the labelling dock (:class:`workbench.napari.widget.LabellingWidget`), one
responsibility each -- see ``docs/gui.md``:

* :mod:`~workbench.napari.dock.layers` -- structure Shapes layers <-> session, overlays
* :mod:`~workbench.napari.dock.structures` -- the structure list
* :mod:`~workbench.napari.dock.fitting` -- fits, quality, snap preview (the one worker)
* :mod:`~workbench.napari.dock.propagation` -- J/K propagation and range fits
* :mod:`~workbench.napari.dock.parameters` -- the snake-parameter editors
* :mod:`~workbench.napari.dock.views` -- snake-input preview, stack view, reference views
* :mod:`~workbench.napari.dock.bindings` -- the ledger that releases every hook on close

Each part takes the dock (the hub) and reads the shared state from it; none imports another
part (they meet through the hub), so this package imports nothing at its top.
"""
