"""The napari labelling application: every Qt/napari import of the workbench lives here.

* :mod:`workbench.napari.session` -- the labelling session model (no Qt)
* :mod:`workbench.napari.labelling` -- fit / propagate / range actions and geometry (no Qt)
* :mod:`workbench.napari.plugin` -- npe2 readers, writer and sample data (no Qt)
* :mod:`workbench.napari.widget` -- the labelling dock widget (Qt, magicgui); `parameters`, `ortho` its panels
* :mod:`workbench.napari.app` -- ``workbench gui``: a viewer with the widget, screenshots

Core modules never import this package.
"""
