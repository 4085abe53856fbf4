"""Anatomy workbench: from image slices to a simulation-ready musculoskeletal model.

Arrays are ``(z, y, x)``; spacing ``(dz, dy, dx)`` in mm travels with them in
:class:`workbench.volume.Volume`; meshes and physical points are ``(x, y, z)`` in mm.
"""

__version__ = "0.1.0"
