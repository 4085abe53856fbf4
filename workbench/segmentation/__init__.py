"""Segmentation: rough polygons fitted to the boundaries of a volume by discrete snakes.

* :mod:`.preprocess` -- filters, grey conversion, reorientation (arrays ``(z, y, x)``, spacing mm)
* :mod:`.gradient` -- 3-D Sobel gradients
* :mod:`.snake` -- the discrete snake on one slice (contours ``(row, col)`` px) and its presets
* :mod:`.septum` -- faint septa between structures of one tissue, drawn into the edge volume
* :mod:`.segment` -- every contour of a document fitted in its volume, with neighbour slices
* :mod:`.metrics` -- boundary distances of fitted contours against ground truth

The compiled kernels (``_snake_kernels``) are private.  Imports only the core.
"""

from workbench.lazy import attach

__getattr__, __dir__, __all__ = attach(__name__, {
    "preprocess": ["downsample", "gaussian", "median", "edge_preserving", "window_level", "to_grey", "grey_image", "reorient", "oriented_spacing"],
    "gradient": ["sobel3d", "gradient_magnitude"],
    "snake": ["SnakeParameters", "SnakeFit", "presets", "resolve_parameters", "fit_contour", "fit", "warm_up"],
    "septum": ["SeptumFilter", "line_strength", "render_septa"],
    "segment": ["segment_document", "edge_volume", "orient_for"],
    "metrics": ["match_contours", "accuracy_table"],
})
