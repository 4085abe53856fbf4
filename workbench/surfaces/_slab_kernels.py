"""Compiled test of which grid columns of a slab provably stay on one side of the surface
(:func:`workbench.surfaces.reconstruct._slab_volume`).

Written by hand, and compiled by numba, because the test is a few dozen flops per column on
every column of every slab (240 000 columns x 80 slabs on a CT-sized stack), and written as
numpy it took some twenty full-grid temporaries per slab: 2.5x the whole reconstruction's time
on that stack.  Here it is one pass over the columns, without temporaries.  The arithmetic is
that of :func:`~workbench.surfaces.reconstruct._radial_field`,
:func:`~workbench.surfaces.reconstruct._hermite_slopes` and
:func:`~workbench.surfaces.reconstruct._hermite_excursion`, which remain the reference
(``tests/test_reconstruct.py`` checks the two agree).  Compiled code is cached on disk
(``cache=True``).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _slope(nodes, values, i):
    """The limited three-point slope at node ``i`` of one column's ``values``."""
    count = len(nodes)
    if count == 2:
        return (values[1] - values[0]) / (nodes[1] - nodes[0])
    if i == 0:
        h0, h1 = nodes[1] - nodes[0], nodes[2] - nodes[1]
        left = (values[1] - values[0]) / h0
        right = left
        slope = ((2 * h0 + h1) * left - h0 * (values[2] - values[1]) / h1) / (h0 + h1)
    elif i == count - 1:
        h1, h0 = nodes[i] - nodes[i - 1], nodes[i - 1] - nodes[i - 2]
        left = (values[i] - values[i - 1]) / h1
        right = left
        slope = ((2 * h1 + h0) * left - h1 * (values[i - 1] - values[i - 2]) / h0) / (h0 + h1)
    else:
        h0, h1 = nodes[i] - nodes[i - 1], nodes[i + 1] - nodes[i]
        left = (values[i] - values[i - 1]) / h0
        right = (values[i + 1] - values[i]) / h1
        slope = (h1 * left + h0 * right) / (h0 + h1)
    if left * right > 0:
        same = (slope > 0) == (left > 0) and slope != 0
        size = min(abs(slope) if same else 0.0, 3 * min(abs(left), abs(right)))
        return size if left > 0 else -size
    return slope


@njit(cache=True, nogil=True)
def columns_that_stay(nodes, fields, radii, k, reach):
    """Per column of ``fields`` (``(len(nodes), columns)`` in-plane distances, mm, at the
    planes ``nodes``), whether it stays on one side between planes ``k`` and ``k + 1``: the
    same sign on both, at least ``reach`` from zero on both, and a Hermite piece of
    ``d (2 r + d)`` (``radii`` per plane) that cannot leave its chord by its smaller end."""
    count, columns = fields.shape
    stays = np.zeros(columns, dtype=np.bool_)
    values = np.empty(count)
    h = nodes[k + 1] - nodes[k]
    for c in range(columns):
        a, b = fields[k, c], fields[k + 1, c]
        if (a < 0) != (b < 0) or min(abs(a), abs(b)) < reach:
            continue
        for i in range(count):
            d = np.float64(fields[i, c])
            values[i] = d * (2.0 * radii[i] + d)
        secant = (values[k + 1] - values[k]) / h
        excursion = (4.0 / 27.0) * h * (abs(_slope(nodes, values, k) - secant) + abs(_slope(nodes, values, k + 1) - secant))
        stays[c] = min(abs(values[k]), abs(values[k + 1])) > excursion
    return stays
