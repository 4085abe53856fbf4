"""A faster thumbnail for every Vectors layer: napari's ``Vectors._update_thumbnail`` without its
Python loop over vectors and pixels.

Why by hand: napari (0.9) redraws a Vectors layer's thumbnail on every change of its data, in
the GUI thread, drawing each vector into the 32 x 32 thumbnail pixel by pixel in Python (two
``np.linspace`` calls per vector, one assignment per pixel).  The model view's three Vectors
layers (reference and relative joint frames, action lines) change on every joint-slider step:
~15-20 ms of the template's redraw (issue 17) went there.  :func:`update_thumbnail` computes the
same pixels as arrays: each vector's ``np.linspace`` points by linspace's own arithmetic
(``arange * step + start``, the end point set to ``stop``, its special case for a zero step),
truncated to pixel indices as ``int()`` does, and each pixel given the colour of the last vector
drawn over it, as the loop leaves it -- the same thumbnail bit for bit (checked against napari's
own method in ``tests/napari/test_vectors_thumbnail.py``).  A layer with more vectors than the
thumbnail samples (napari then picks random ones), no vectors, or data napari's loop would not
draw (not finite) keeps napari's method.

It changes every Vectors layer of the process, only in speed.  :func:`install` replaces the
method only while napari's is the one this was written against (its source text unchanged);
otherwise napari is left alone.
"""

from __future__ import annotations

import hashlib
import inspect

import numpy as np

#: sha256 of ``inspect.getsource(napari.layers.Vectors._update_thumbnail)`` in napari 0.9.2
_NAPARI_SOURCE = "f7a2af97ef4bb28177a3d42277260aa1f7d5e5d726c4354b1cb253345ce34769"
#: napari's method, kept by :func:`install` (what the fast one falls back to, and the tests compare with)
ORIGINAL = None


def _source_digest(function) -> str:
    return hashlib.sha256(inspect.getsource(function).encode()).hexdigest()


def _linspace_points(start: np.ndarray, stop: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """``np.concatenate([np.linspace(a, b, n) for a, b, n in zip(start, stop, counts)])`` for
    float64 ``start`` and ``stop`` ``(M,)`` and counts ``(M,) >= 0``, computed as linspace does."""
    owner = np.repeat(np.arange(len(counts)), counts)
    first = np.cumsum(counts) - counts
    t = (np.arange(counts.sum()) - first[owner]).astype(np.float64)
    a, b, n = start[owner], stop[owner], counts[owner]
    delta = np.subtract(b, a, dtype=np.float64)
    div = np.maximum(n - 1, 1).astype(np.float64)  # n == 1 (div 0): linspace gives 0 * delta + start
    with np.errstate(divide="ignore", invalid="ignore"):
        step = delta / div
        y = np.where(n > 1, np.where(step == 0, t / div * delta, t * step), t * delta)
    y = y + a
    last = (t == n - 1) & (n > 1)
    y[last] = b[last]
    return y


def update_thumbnail(self) -> None:
    """napari's ``Vectors._update_thumbnail``, the same pixels by arrays (see the module docstring)."""
    if len(self.data) == 0 or self._view_data.shape[0] > self._max_vectors_thumbnail:
        return ORIGINAL(self)
    de = self._extent_data
    offset = (np.array([de[0, d] for d in self._slice_input.displayed]) + 0.5)[-2:]
    shape = np.ceil([de[1, d] - de[0, d] + 1 for d in self._slice_input.displayed]).astype(int)[-2:]
    zoom_factor = np.divide(self._thumbnail_shape[:2], shape).min()
    vectors = np.array(self._view_data[:, :, -2:])
    vectors[:, 1, :] = vectors[:, 0, :] + vectors[:, 1, :] * self.length
    downsampled = np.clip((vectors - offset) * zoom_factor, 0, np.subtract(self._thumbnail_shape[:2], 1))
    if downsampled.dtype != np.float64 or not np.all(np.isfinite(downsampled)):
        return ORIGINAL(self)
    start, stop = downsampled[:, 0], downsampled[:, 1]
    counts = np.ceil(np.max(abs(stop - start), axis=1)).astype(int)
    x = _linspace_points(start[:, 0], stop[:, 0], counts).astype(np.intp)  # int(): truncation, the values being >= 0
    y = _linspace_points(start[:, 1], stop[:, 1], counts).astype(np.intp)
    owner = np.repeat(np.arange(len(counts)), counts)
    colormapped = np.zeros(self._thumbnail_shape, dtype=np.uint8)
    colormapped[..., 3] = 1
    height, width = self._thumbnail_shape[:2]
    pixels = x * width + y
    _, last_reversed = np.unique(pixels[::-1], return_index=True)  # the last point drawn on each pixel wins
    last = len(pixels) - 1 - last_reversed
    edge_colors = self._edge.colors[self._view_indices]
    flat = colormapped.reshape(height * width, -1)
    flat[pixels[last]] = edge_colors[owner[last]]
    colormapped[..., 3] = (colormapped[..., 3] * self.opacity).astype(np.uint8)
    self.thumbnail = colormapped
    return None


def install() -> bool:
    """Make napari's Vectors layers use :func:`update_thumbnail`; idempotent.  False (napari
    untouched) if napari's method is not the one this reproduces."""
    global ORIGINAL
    from napari.layers import Vectors

    current = Vectors.__dict__.get("_update_thumbnail")
    if current is update_thumbnail:
        return True
    if current is None or _source_digest(current) != _NAPARI_SOURCE:
        return False
    ORIGINAL = current
    Vectors._update_thumbnail = update_thumbnail
    return True
