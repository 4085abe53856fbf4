"""The napari labelling application: every Qt/napari import of the workbench lives here.

* :mod:`workbench.napari.session` -- the labelling session model (no Qt)
* :mod:`workbench.napari.labelling` -- fit / propagate / range actions and geometry (no Qt)
* :mod:`workbench.napari.placement` -- layer placement on an image's voxel grid (no Qt)
* :mod:`workbench.napari.plugin` -- npe2 readers, writer and sample data (no Qt)
* :mod:`workbench.napari.widget` -- the labelling dock (Qt, magicgui), assembled from the parts
  in :mod:`workbench.napari.dock` (layers, structures, fitting, propagation, parameters, views);
  :mod:`workbench.napari.ortho` its reference views (see ``docs/gui.md``)
* :mod:`workbench.napari.surfaces` -- the *Surfaces* dock
* :mod:`workbench.napari.model_view`, :mod:`workbench.napari.model_dock` -- what the plugins'
  model docks draw, and their base class
* :mod:`workbench.napari.app` -- ``workbench gui``: a viewer with the widget, screenshots

Core modules never import this package.
"""
