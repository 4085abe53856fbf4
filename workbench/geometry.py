"""4 x 4 homogeneous transforms of physical points (``(x, y, z)`` mm): the one place they are applied."""

from __future__ import annotations

import numpy as np


def apply_matrix(matrix, points) -> np.ndarray:
    """Map ``(..., 3)`` physical ``(x, y, z)`` mm through a 4 x 4 homogeneous ``matrix``.

    Examples
    --------
    >>> shift = np.eye(4); shift[:3, 3] = [1.0, 2.0, 3.0]
    >>> apply_matrix(shift, [[0.0, 0.0, 0.0]]).tolist()
    [[1.0, 2.0, 3.0]]
    """
    matrix = np.asarray(matrix, dtype=float)
    return np.asarray(points, dtype=float) @ matrix[:3, :3].T + matrix[:3, 3]


def invert(matrix) -> np.ndarray:
    """The inverse of a 4 x 4 homogeneous transform."""
    return np.linalg.inv(np.asarray(matrix, dtype=float))
