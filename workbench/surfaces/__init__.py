"""Surfaces: contours of successive slices joined into closed triangle meshes in mm.

* :mod:`.reconstruct` -- signed-distance interpolation across slices, marching cubes, caps; the
  surfaces folder (``<label>.ply`` + ``report.json``) and its one reader, :func:`read_surfaces`
* :mod:`.mesh` -- remeshing, smoothing, repair, quality, mesh files (vertices ``(x, y, z)`` mm)

Imports the core and :mod:`workbench.segmentation` only.
"""

from workbench.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "reconstruct": ["Surface", "SurfaceCache", "reconstruct", "reconstruct_label", "finish", "export_surfaces", "read_surfaces", "stack_geometry"],
    "mesh": ["read_mesh", "write_mesh", "remesh", "decimate", "smooth", "repair", "quality_report", "point_distance", "with_thickness", "MESH_SUFFIXES"],
})
