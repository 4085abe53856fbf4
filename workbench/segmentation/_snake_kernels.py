"""Compiled inner loops of the discrete snake (:mod:`workbench.segmentation.snake`) and of polygon tidying.

Written by hand, and compiled by numba, because the work of one snake step is small: a few
hundred points, a few thousand samples along their normals, and one banded solve. Written as
numpy, OpenCV and LAPACK calls, the ~40 calls per step cost more in call overhead than in
arithmetic. That overhead was about 80 % of a fit's time, and it is what kept the snake at
7x skimage's ``active_contour`` rather than 20x. Here each function is a single pass over
the points. The compiled code is cached on disk (``cache=True``), so only the first use after
installation compiles.

The model, and why each step is there, is documented in :mod:`workbench.segmentation.snake`.
``tests/test_snake_kernels.py`` checks these functions against numpy, scipy and OpenCV
references.

Conventions: points are ``(row, col)`` pixels as float64 arrays of shape ``(N, 2)``; images are
2-D float32 planes with pixel centres at integer coordinates.
"""

from __future__ import annotations

import math

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

from workbench.polygon_kernels import resample_closed, self_intersections  # noqa: F401  (used by the snake's tidying)

POLARITY_CODES = {"bright_inside": 0, "dark_inside": 1, "any": 2}

_jit = njit(cache=True, nogil=True)
# for the helpers of the per-candidate loops: called once per candidate with a dozen arrays
# (each passed as its data pointer, shape and strides), a call cost more than its work
_inlined = njit(cache=True, nogil=True, inline="always")


# ----------------------------------------------------------------------------------------------
# sampling
# ----------------------------------------------------------------------------------------------
@_jit
def _cell(size, position):
    """Lower index, upper index and fraction of ``position`` on an axis of ``size`` samples,
    clamped to it (the border replicated, as OpenCV's ``BORDER_REPLICATE``)."""
    if position <= 0.0:
        return 0, 0, 0.0
    if position >= size - 1:
        return size - 1, size - 1, 0.0
    low = int(position)
    return low, low + 1, position - low


@_jit
def _lerp(plane, r0, r1, fr, c0, c1, fc):
    top = plane[r0, c0] + fc * (plane[r0, c1] - plane[r0, c0])
    bottom = plane[r1, c0] + fc * (plane[r1, c1] - plane[r1, c0])
    return top + fr * (bottom - top)


@_jit
def sample_bilinear(plane, points):
    """Bilinear samples of ``plane`` at ``(row, col)`` ``points`` ``(N, 2)``, border replicated."""
    height, width = plane.shape
    out = np.empty(len(points))
    for i in range(len(points)):
        r0, r1, fr = _cell(height, points[i, 0])
        c0, c1, fc = _cell(width, points[i, 1])
        out[i] = _lerp(plane, r0, r1, fr, c0, c1, fc)
    return out


@_jit
def bilinear_gradient(plane, points):
    """``(d/drow, d/dcol)`` ``(N, 2)`` of the bilinear interpolant of ``plane`` by central
    differences one pixel either side of ``points``."""
    out = np.empty((len(points), 2))
    for a in range(2):
        ahead = points.copy()
        behind = points.copy()
        ahead[:, a] += 1.0
        behind[:, a] -= 1.0
        out[:, a] = 0.5 * (sample_bilinear(plane, ahead) - sample_bilinear(plane, behind))
    return out


@_jit
def edge_channels(padded, coarse_distance):
    """The snake's field ``(h, w, 4)`` float32 from a smoothed slice region padded by one
    replicated pixel on every side ``(h + 2, w + 2)``: its 3x3 Sobel derivatives d/drow and
    d/dcol scaled by 1/8 (exactly ``cv2.Sobel(..., ksize=3, scale=0.125,
    borderType=cv2.BORDER_REPLICATE)`` of the unpadded region), the smoothed grey level,
    and the distance to the user's polygon interpolated from ``coarse_distance``, a
    half-resolution distance map whose pixel ``k`` is fine coordinate ``2 k + 0.5`` (as
    ``2 * cv2.resize(coarse, None, fx=2, fy=2, interpolation=cv2.INTER_LINEAR)``).

    One pass writes the interleaved channels that ``cv2.remap`` samples together: separate
    filters followed by a channel merge move about twice as much memory."""
    height, width = padded.shape[0] - 2, padded.shape[1] - 2
    coarse_height, coarse_width = coarse_distance.shape
    column_low = np.empty(width, dtype=np.int64)
    column_high = np.empty(width, dtype=np.int64)
    column_fraction = np.empty(width, dtype=np.float32)
    for c in range(width):
        column_low[c], column_high[c], fraction = _cell(coarse_width, 0.5 * c - 0.25)
        column_fraction[c] = fraction
    eighth, two = np.float32(0.125), np.float32(2.0)
    out = np.empty((height, width, 4), dtype=np.float32)
    for r in range(height):
        above, row, below = padded[r], padded[r + 1], padded[r + 2]
        d0, d1, fd = _cell(coarse_height, 0.5 * r - 0.25)
        fd = np.float32(fd)
        upper, lower = coarse_distance[d0], coarse_distance[d1]
        for c in range(width):
            down = below[c] + two * below[c + 1] + below[c + 2]
            up = above[c] + two * above[c + 1] + above[c + 2]
            right = above[c + 2] + two * row[c + 2] + below[c + 2]
            left = above[c] + two * row[c] + below[c]
            e0, e1, fe = column_low[c], column_high[c], column_fraction[c]
            top = upper[e0] + fe * (upper[e1] - upper[e0])
            bottom = lower[e0] + fe * (lower[e1] - lower[e0])
            out[r, c, 0] = eighth * (down - up)
            out[r, c, 1] = eighth * (right - left)
            out[r, c, 2] = row[c + 1]
            out[r, c, 3] = two * (top + fd * (bottom - top))
    return out


# ----------------------------------------------------------------------------------------------
# geometry of a closed polygon
# ----------------------------------------------------------------------------------------------
@_jit
def outward_normals(points):
    """Unit normals of a closed polygon (central differences, cyclic): ``(tc, -tr)`` of the
    tangent ``(tr, tc)``, outwards for a positive ``signed_area`` in ``(row, col)``."""
    n = len(points)
    normals = np.empty((n, 2))
    for i in range(n):
        tr = points[(i + 1) % n, 0] - points[i - 1, 0]
        tc = points[(i + 1) % n, 1] - points[i - 1, 1]
        norm = max(math.hypot(tr, tc), 1e-12)
        normals[i, 0] = tc / norm
        normals[i, 1] = -tr / norm
    return normals


@_jit
def smooth_cyclic(values, weights):
    """Cyclic convolution along axis 0 of ``values`` ``(N, M)`` with odd-length ``weights``."""
    n, m = values.shape
    half = len(weights) // 2
    out = np.zeros((n, m), dtype=values.dtype)
    for i in range(n):
        for k in range(len(weights)):
            source = (i + k - half) % n
            w = weights[k]
            for j in range(m):
                out[i, j] += w * values[source, j]
    return out


@_jit
def unfold(points):
    """A copy of ``points`` with every point where the contour turns back on itself (the edges
    before and after it point in opposite directions: a loop starting) moved to the midpoint
    of its neighbours, all computed from the input."""
    n = len(points)
    out = points.copy()
    for i in range(n):
        before_r, before_c = points[i, 0] - points[i - 1, 0], points[i, 1] - points[i - 1, 1]
        after_r = points[(i + 1) % n, 0] - points[i, 0]
        after_c = points[(i + 1) % n, 1] - points[i, 1]
        if before_r * after_r + before_c * after_c < 0:
            for a in range(2):
                out[i, a] = 0.5 * (points[i - 1, a] + points[(i + 1) % n, a])
    return out


@_jit
def spacing_drift(points, spacing):
    """0 if the points' spacing is even and near ``spacing``; 1 if the mean spacing is more
    than 25 % off ``spacing`` (resample to ``spacing``); 2 if some gap is over 1.5x or under
    0.5x the mean (resample to as many points)."""
    n = len(points)
    gaps = np.empty(n)
    for i in range(n):
        gaps[i] = math.hypot(points[(i + 1) % n, 0] - points[i, 0], points[(i + 1) % n, 1] - points[i, 1])
    mean = gaps.mean()
    if abs(mean - spacing) > 0.25 * spacing:
        return 1
    if gaps.max() > 1.5 * mean or gaps.min() < 0.5 * mean:
        return 2
    return 0


@_jit
def unfold_and_check_spacing(points, spacing):
    """:func:`unfold` and the :func:`spacing_drift` of the result, in one call."""
    unfolded = unfold(points)
    return unfolded, spacing_drift(unfolded, spacing)


@_jit
def internal_energy(points):
    """Sums of squared first and second differences of a closed polygon (membrane and
    thin-plate terms)."""
    n = len(points)
    stretch = bend = 0.0
    for i in range(n):
        for a in range(2):
            first = points[(i + 1) % n, a] - points[i, a]
            second = points[(i + 1) % n, a] - 2.0 * points[i, a] + points[i - 1, a]
            stretch += first * first
            bend += second * second
    return stretch, bend


@_jit
def quantile(values, q):
    """The ``q`` quantile by selection (the ``int(q (n - 1))``-th smallest, no interpolation)."""
    k = int(q * (len(values) - 1))
    return np.partition(values, k)[k]


# ----------------------------------------------------------------------------------------------
# one snake step
# ----------------------------------------------------------------------------------------------
@_jit
def _contrast(along, polarity):
    if polarity == 0:
        return max(-along, 0.0)
    if polarity == 1:
        return max(along, 0.0)
    return abs(along)


# OpenCV (4.11 on) interpolates a float32 image bilinearly with fused multiply-adds,
# horizontally first: top = fma(fx, p01 - p00, p00), bottom likewise, value = fma(fy, bottom -
# top, top).  The kernels below do the same, so that a profile sampled here has the very
# values cv2.remap gave (the snake's results stay bit-identical), in one compiled pass.
_FLOAT4 = ir.VectorType(ir.FloatType(), 4)


def _fma_function(builder, kind, name):
    """LLVM's ``fma`` intrinsic of float32 values of ``kind`` (scalar ``f32``, vector ``v4f32``)."""
    return cgutils.get_or_insert_function(builder.module, ir.FunctionType(kind, [kind, kind, kind]), f"llvm.fma.{name}")


def _lerp_codegen(builder, fma, fx, fy, p00, p01, p10, p11):
    top = builder.call(fma, [fx, builder.fsub(p01, p00), p00])
    bottom = builder.call(fma, [fx, builder.fsub(p11, p10), p10])
    return builder.call(fma, [fy, builder.fsub(bottom, top), top])


@intrinsic
def _bilinear(typingctx, fx, fy, p00, p01, p10, p11):
    """The float32 bilinear interpolation of four pixels ``p00`` (row 0, column 0) ... ``p11``
    at the float32 fractions ``fx`` (along the row) and ``fy``, OpenCV's way (see above)."""
    signature = types.float32(fx, fy, p00, p01, p10, p11)

    def codegen(context, builder, sig, args):
        return _lerp_codegen(builder, _fma_function(builder, ir.FloatType(), "f32"), *args)

    return signature, codegen


@intrinsic
def _bilinear_pixel(typingctx, source, o00, o01, o10, o11, fx, fy, target, at):
    """Interpolate the four float32 channels of the pixels at flat offsets ``o00`` ...
    ``o11`` of the flat array ``source`` (:func:`_bilinear`, the four channels at once as
    one vector) and store them at flat offset ``at`` of ``target``.  (Numba leaves the
    superword vectoriser off; channel by channel, the loads and arithmetic took twice as
    long as ``cv2.remap``.)"""
    signature = types.none(source, o00, o01, o10, o11, fx, fy, target, at)

    def codegen(context, builder, sig, args):
        source_data = context.make_array(sig.args[0])(context, builder, args[0]).data
        target_data = context.make_array(sig.args[7])(context, builder, args[7]).data

        def pixel(offset):
            return builder.load(builder.bitcast(builder.gep(source_data, [offset]), _FLOAT4.as_pointer()), align=4)

        def splat(value):
            vector = ir.Constant(_FLOAT4, None)
            for k in range(4):
                vector = builder.insert_element(vector, value, ir.Constant(ir.IntType(32), k))
            return vector

        value = _lerp_codegen(builder, _fma_function(builder, _FLOAT4, "v4f32"), splat(args[5]), splat(args[6]), *(pixel(o) for o in args[1:5]))
        builder.store(value, builder.bitcast(builder.gep(target_data, [args[8]]), _FLOAT4.as_pointer()), align=4)
        return context.get_dummy_value()

    return signature, codegen


@_jit
def _remap_cells(points, normals, i, offsets, height, width, corners, fractions, nearest):
    """The pixels and fractions of profile ``i`` (``points[i] + offsets[t] * normals[i]``,
    rounded to float32 as the maps of ``cv2.remap``) as ``cv2.remap`` (``INTER_LINEAR``,
    ``BORDER_REPLICATE``) takes them: the fractions of the unclamped positions, the pixels
    clamped into the region, written to ``corners`` ``(T, 4)`` (int32 offsets of the four
    pixels in a flat four-channel ``(height, width, 4)`` array) and ``fractions`` ``(T, 2)``
    (float32, along the column and the row), and to ``nearest`` ``(T,)`` (unless it is
    empty) the offset of the nearest pixel in a flat ``(height, width)`` plane, as
    ``INTER_NEAREST`` (cvRound: halves to even).  Int32 and one pass per profile, so that it
    vectorises (the rounding, clamping and offsets were half the sampling's time)."""
    zero, one, four = np.int32(0), np.int32(1), np.int32(4)
    last_row, last_col, row_size = np.int32(height - 1), np.int32(width - 1), np.int32(4 * width)
    pr, pc, nr, nc = points[i, 0], points[i, 1], normals[i, 0], normals[i, 1]
    for t in range(len(offsets)):
        row = np.float32(pr + offsets[t] * nr)
        col = np.float32(pc + offsets[t] * nc)
        row_floor, col_floor = np.floor(row), np.floor(col)  # float32 (math.floor is a library call)
        fractions[t, 0] = col - col_floor
        fractions[t, 1] = row - row_floor
        r, c = np.int32(row_floor), np.int32(col_floor)
        above = min(max(r, zero), last_row) * row_size
        below = min(max(r + one, zero), last_row) * row_size
        left = min(max(c, zero), last_col) * four
        right = min(max(c + one, zero), last_col) * four
        corners[t, 0] = above + left
        corners[t, 1] = above + right
        corners[t, 2] = below + left
        corners[t, 3] = below + right
        if nearest.size:
            # rounding half to even: up from a fraction over a half, or of a half from an odd pixel
            down_to = r + np.int32(fractions[t, 1] > 0.5 or (fractions[t, 1] == 0.5 and r & one))
            across_to = c + np.int32(fractions[t, 0] > 0.5 or (fractions[t, 0] == 0.5 and c & one))
            nearest[t] = min(max(down_to, zero), last_row) * np.int32(width) + min(max(across_to, zero), last_col)


@_jit
def _remap_plane(flat, corners, fx, fy):
    """A float32 plane ``(h, w)``, flattened, at the pixels ``corners`` of :func:`_remap_cells`
    (offsets in a four-channel array, so four times the plane's), as ``cv2.remap``."""
    return _bilinear(fx, fy, flat[corners[0] >> 2], flat[corners[1] >> 2], flat[corners[2] >> 2], flat[corners[3] >> 2])


@_jit
def remap_profiles(channels, transverse, extra, labels, points, offsets):
    """The outward normals of the closed polygon ``points`` (region ``(row, col)``) and its
    profiles ``points + offsets[t] * normals`` sampled as ``cv2.remap``
    (``BORDER_REPLICATE``) samples them, given those coordinates in float32 (the same float32 values): ``channels``
    ``(h, w, 4)`` (C-contiguous) and the float32 planes ``transverse`` and ``extra`` ``(h,
    w)`` bilinearly (``(N, T, 4)``, ``(N, T)``), the float32 ``labels`` ``(h, w)`` at the
    nearest pixel (``(N, T)``; each plane's profiles empty if the plane is).  One compiled
    pass instead of the coordinate maps and a ``cv2.remap`` per plane (each call's overhead
    was as much as its sampling)."""
    if channels.size >= 2**31:
        raise ValueError("remap_profiles: region too large for int32 offsets")
    normals = outward_normals(points)
    n, count = len(points), len(offsets)
    height, width = channels.shape[0], channels.shape[1]
    flat = channels.reshape(-1)
    samples = np.empty((n, count, 4), dtype=np.float32)
    flat_samples = samples.reshape(-1)
    across = np.empty((n if transverse.size else 0, count), dtype=np.float32)
    extras = np.empty((n if extra.size else 0, count), dtype=np.float32)
    labelled = np.empty((n if labels.size else 0, count), dtype=np.float32)
    corners = np.empty((count, 4), dtype=np.int32)
    fractions = np.empty((count, 2), dtype=np.float32)
    flat_transverse, flat_extra, flat_labels = transverse.reshape(-1), extra.reshape(-1), labels.reshape(-1)
    nearest = np.empty(count if labels.size else 0, dtype=np.int32)
    for i in range(n):
        _remap_cells(points, normals, i, offsets, height, width, corners, fractions, nearest)
        at = 4 * i * count
        for t in range(count):
            _bilinear_pixel(flat, corners[t, 0], corners[t, 1], corners[t, 2], corners[t, 3], fractions[t, 0], fractions[t, 1],
                            flat_samples, at + 4 * t)
        if transverse.size:
            for t in range(count):
                across[i, t] = _remap_plane(flat_transverse, corners[t], fractions[t, 0], fractions[t, 1])
        if extra.size:
            for t in range(count):
                extras[i, t] = _remap_plane(flat_extra, corners[t], fractions[t, 0], fractions[t, 1])
        for t in range(len(nearest)):
            labelled[i, t] = flat_labels[nearest[t]]
    return normals, samples, across, extras, labelled


@_inlined
def _classified(grey, score, i, t, polarity, side, min_contrast, rule, level_low, level_high, exterior):
    """Whether candidate ``t`` of profile ``i`` passes :func:`best_edges`' anatomical
    classification (``side`` > 0), ``grey`` ``(N, T)`` being the profiles' smoothed grey
    levels and ``score`` ``(T, N)`` their scores.  The inside is read as the extreme
    (brightest for bright inside) of the ``2 side`` samples inside the candidate -- the peak
    of a thin band blurred below its true level -- and the contrast up to the opposite
    extreme of the ``2 side`` samples outside; the single sample ``side`` outside says
    whether the outside is the background (``outermost``) or not the band (``cortex``).  For
    ``cortex`` with ``exterior`` samples ``(N, T)`` (not empty) one of the ``2 side`` samples
    outside must also lie in the exterior: the non-band region connected to the far
    surroundings, not a marrow cavity or another hole the band encloses."""
    if score[t, i] <= 0.0 or score[t, i] < score[t - 1, i] or score[t, i] < score[t + 1, i]:
        return False
    sign = -1.0 if polarity == 1 else 1.0
    inner_peak = -1e300
    outer_low = 1e300
    for d in range(1, 2 * side + 1):
        inner_peak = max(inner_peak, sign * grey[i, t - d])
        outer_low = min(outer_low, sign * grey[i, t + d])
    if polarity == 2:
        difference = abs(grey[i, t - side] - grey[i, t + side])
    else:
        difference = inner_peak - outer_low
    if difference < min_contrast:
        return False
    if rule == 1 or rule == 3:
        # the inside is the body, through and through from side to 2 side samples in (not a
        # thin layer outside it: a sheet or a pad's edge, an air gap behind it), and (rule 1)
        # the outside borders the background
        deep = min(sign * grey[i, t - side], sign * grey[i, t - 2 * side])
        if polarity == 1:
            return -deep <= level_high and (rule == 3 or grey[i, t + side] >= level_low)
        return deep >= level_low and (rule == 3 or grey[i, t + side] <= level_high)
    if rule == 2:
        # the inside is the band, the outside (side samples out) is not
        if polarity == 1:
            banded = -inner_peak <= level_low < grey[i, t + side]
        else:
            banded = inner_peak >= level_high > grey[i, t + side]
        if not banded or exterior.size == 0:
            return banded
        for d in range(1, 2 * side + 1):
            if exterior[i, t + d] >= 0.5:
                return True
        return False
    return True


@_inlined
def _band_inside(bands, i, t, side):
    """The band label (:func:`best_edges`' ``bands``) nearest inside candidate ``t`` of
    profile ``i`` within ``2 side`` samples, 0 if none."""
    for d in range(1, 2 * side + 1):
        if bands[i, t - d] > 0.0:
            return bands[i, t - d]
    return 0.0


@_inlined
def _ordered_pick(grey, dist, score, prior, i, first, last, reach, outward, polarity, side, min_contrast, rule,
                  level_low, level_high, share, exterior, bands):
    """The order rules of :func:`best_edges` on profile ``i`` (``grey`` and ``dist`` ``(N,
    T)``, ``score`` ``(T, N)``), among the candidates ``first`` to ``last - 1`` within
    ``reach`` that pass :func:`_classified` (without the ``exterior`` test): ``outward``, the
    outermost whose preference (score x prior) is at least ``share`` of the best one's; else
    the innermost such candidate that also passes the ``exterior`` test and whose band
    (``bands``, labels ``(N, T)``; empty: not checked) is another than the best one's, or the
    best one if none does.  Returns ``(index, preference)``, ``(0, 0.0)`` if no candidate
    passes.

    The share keeps a faint edge that merely passes the test (texture, a partial-volume
    step) from beating a clear one just because it lies further out (in).  Inwards the best
    candidate needs no exterior test, only a deeper one does: where the exterior is not
    what it seems (a cavity open to the surroundings only below the threshold, two bones
    enclosing soft tissue between them) the rule falls back to the strongest edge."""
    unchecked = exterior[:0]
    top, top_index = 0.0, 0
    for t in range(first, last):
        if dist[i, t] > reach or prior[t] <= 0.0:
            continue
        preference = score[t, i] * prior[t]
        if preference > top and _classified(grey, score, i, t, polarity, side, min_contrast, rule, level_low, level_high, unchecked):
            top, top_index = preference, t
    if top <= 0.0:
        return 0, 0.0
    start, stop, step = (last - 1, first - 1, -1) if outward else (first, top_index, 1)
    top_band = _band_inside(bands, i, top_index, side) if bands.size > 0 else 0.0
    for t in range(start, stop, step):
        if dist[i, t] > reach or prior[t] <= 0.0:
            continue
        preference = score[t, i] * prior[t]
        if preference >= share * top and _classified(grey, score, i, t, polarity, side, min_contrast, rule, level_low, level_high,
                                                     unchecked if outward else exterior):
            # inwards, only the surface of another band than the strongest one's: the same
            # band's deeper surface is the opposite cortex of a thin bone seen across its marrow
            if outward or bands.size == 0 or _band_inside(bands, i, t, side) != top_band:
                return t, preference
    return top_index, top


@_jit
def _smooth_rows_cyclic(values, start, weights):
    """Each row from ``start`` on of ``values`` ``(T, N)`` convolved cyclically with the
    odd-length ``weights`` (in place): as :func:`smooth_cyclic` of the transpose, summed in
    the same order (so the same values), but along contiguous rows, which vectorises.  Each
    row is copied with its wrap-around (``half`` values either side) so that the passes need
    no index arithmetic, and a pass adds four weights' terms, in order, to each sum: a
    quarter of the loads and stores of the sums."""
    count, n = values.shape
    taps = len(weights)
    half = taps // 2
    smoothed = np.empty(n)
    wrapped = np.empty(n + 2 * half)
    for t in range(start, count):
        row = values[t]
        if half <= n:
            wrapped[half : half + n] = row
            wrapped[:half] = row[n - half :]
            wrapped[half + n :] = row[:half]
        else:  # weights reaching more than once round the contour
            for j in range(n + 2 * half):
                wrapped[j] = row[(j - half) % n]
        smoothed[:] = 0.0
        k = 0
        while k + 4 <= taps:
            w0, w1, w2, w3 = weights[k], weights[k + 1], weights[k + 2], weights[k + 3]
            a, b, c, d = wrapped[k : k + n], wrapped[k + 1 : k + 1 + n], wrapped[k + 2 : k + 2 + n], wrapped[k + 3 : k + 3 + n]
            for i in range(n):
                smoothed[i] = smoothed[i] + w0 * a[i] + w1 * b[i] + w2 * c[i] + w3 * d[i]
            k += 4
        while k < taps:
            w, a = weights[k], wrapped[k : k + n]
            for i in range(n):
                smoothed[i] += w * a[i]
            k += 1
        row[:] = smoothed


@_jit
def _scored(along, transverse, polarity):
    """The candidates' scores ``(T, N)`` of the gradient ``along`` the normals ``(N, T)``: its
    contrast with ``polarity``, combined by ``hypot`` with ``transverse`` ``(N, T)`` unless it
    is empty."""
    n, count = along.shape
    use_transverse = transverse.size > 0
    score = np.empty((count, n))
    for i in range(n):
        for t in range(count):
            value = _contrast(along[i, t], polarity)
            if use_transverse:
                value = math.hypot(value, transverse[i, t])
            score[t, i] = value
    return score


@_jit
def best_edges(samples, transverse, normals, offsets, prior, polarity, reach, along_weights,
               tissue_centre, tissue_spread, tissue_tolerance, inset,
               rule=0, side=0, min_contrast=0.0, level_low=0.0, level_high=0.0, outer_share=0.3,
               exterior=np.empty((0, 0), dtype=np.float32), bands=np.empty((0, 0), dtype=np.float32)):
    """Signed offset (px along the normal) and strength of the strongest edge on each
    point's profile, and the samples at the point itself (``offsets == 0``).

    ``samples`` ``(N, T, 4)`` are ``(d/drow, d/dcol, grey, distance to the user's polygon)``
    at ``points + offsets[t] * normals`` (:func:`remap_profiles`).  A candidate's score is the gradient's contrast along the
    normal with ``polarity`` (0 bright inside, 1 dark inside, 2 any), combined by ``hypot``
    with ``transverse`` ``(N, T)`` if it is not empty, and averaged over neighbouring points
    with ``along_weights`` (cyclic; a single weight means none).  Its preference is the score
    times ``prior``, zero beyond ``reach`` of the user's polygon and, with
    ``tissue_tolerance`` > 0, times the region gate: the smoothed grey level ``inset`` and
    ``2 inset`` samples inside must match the tissue (``tissue_centre``, ``tissue_spread``)
    and the grey level at the candidate must leave it in the direction the gradient says.
    The best candidate's peak is refined by a parabola through it and its neighbours; a
    profile without any candidate gives strength 0.

    Anatomical classification (``side`` > 0): a candidate counts only if it is a peak of its
    profile's score and the smoothed grey levels ``side`` samples inside (``gi``) and outside
    (``go``) it have the declared polarity with a contrast of at least ``min_contrast``
    (``polarity`` 2: either sign).  ``rule`` then says which edge the structure's boundary is:

    * 0 -- the strongest (times ``prior``), as without classification;
    * 1 (``outermost``, skin) -- the outermost candidate whose outside borders the background
      (``go`` at most ``level_high``) and whose inside is the body (at least ``level_low``,
      the midpoint between body and background, ``side`` and ``2 side`` samples in), and
      whose preference is at least ``outer_share`` of the best such candidate's (for dark
      inside ``go >= level_low``, the inside at most ``level_high``); where no candidate
      borders the background, the strongest whose inside is the body; where none is, the
      strongest of the polarity and contrast (from a start beyond the window's reach of the
      body).  The inside is read twice because a thin layer on the skin -- a sheet or a head
      rest's cloth, an air gap behind it -- has the body's grey level and the background
      beyond it, but air again a few px in;
    * 2 (``cortex``, bone) -- the strongest candidate whose inside is the bright band and
      whose outside is not: ``gi >= level_high > go`` (``gi <= level_low < go`` for dark
      inside), i.e. ``level_high`` is the midpoint between the band's and the surroundings'
      grey level; or, in its place, the innermost deeper such candidate whose preference is
      at least ``outer_share`` of the strongest's, whose outside, with ``exterior``
      samples, is the exterior and whose band, with ``bands`` samples (connected-component
      labels), is another than the strongest's (see :func:`_classified` and
      :func:`_ordered_pick`).  From a
      point in the band or in the marrow beyond it the band's inner edge has the wrong sides
      and only the outer surface remains.  A deeper surface wins because other bright bands
      lie outside a bone, within the reach of a loosely drawn polygon: the skin over a
      subcutaneous bone (whose edge against air or the embedding medium is the stronger, and
      whose colour a cryosection's projection may make as bright as the cortex), a tendon
      on it, the neighbouring bone at a joint.  Inside the bone the same profile can hold a
      band and a dark gap before the surface -- the opposite cortex across the marrow of a
      thin bone, trabeculae around a cavity -- and grey levels cannot tell that gap (marrow)
      from the fat between a bone and the skin: only the topology can, the marrow being
      enclosed by the band and the fat connected to the far surroundings (and where a porous
      marrow is open to them, the opposite cortex is still the same band).

    The order rules (1, 2) do not apply the region gate.  :func:`sampled_edges` is the same
    search sampling the profiles itself.
    """
    n, count = samples.shape[0], samples.shape[1]
    along = np.empty((n, count))
    for i in range(n):
        for t in range(count):
            along[i, t] = samples[i, t, 0] * normals[i, 0] + samples[i, t, 1] * normals[i, 1]
    centre_index = _centre_index(offsets)
    here = np.empty((n, 4))
    for i in range(n):
        for a in range(4):
            here[i, a] = samples[i, centre_index, a]
    offset, strength = _chosen_edges(samples[:, :, 2], samples[:, :, 3], along, _scored(along, transverse, polarity), offsets, prior, polarity, reach,
                                     along_weights, tissue_centre, tissue_spread, tissue_tolerance, inset,
                                     rule, side, min_contrast, level_low, level_high, outer_share, exterior, bands)
    return offset, strength, here


@_jit
def sampled_edges(channels, transverse, extra, labels, points, origin, offsets, prior, polarity, reach, along_weights,
                  tissue_centre, tissue_spread, tissue_tolerance, inset,
                  rule, side, min_contrast, level_low, level_high, outer_share):
    """:func:`best_edges` of the profiles of the slice ``points`` ``(N, 2)`` in a region
    whose first pixel is the slice's ``origin`` ``(2,)``, sampled by :func:`remap_profiles`
    (``channels``, ``transverse``, the exterior ``extra``, the band ``labels``; empty planes
    unused): the outward normals, offsets, strengths and the samples at the points, in one
    compiled call per snake step."""
    local = np.empty_like(points)
    for i in range(len(points)):
        for a in range(2):
            local[i, a] = points[i, a] - origin[a]
    normals, samples, across, exterior, bands = remap_profiles(channels, transverse, extra, labels, local, offsets)
    offset, strength, here = best_edges(samples, across, normals, offsets, prior, polarity, reach, along_weights,
                                        tissue_centre, tissue_spread, tissue_tolerance, inset,
                                        rule, side, min_contrast, level_low, level_high, outer_share, exterior, bands)
    return normals, offset, strength, here


@_inlined
def _region_gate(grey, along, level, i, t, inset, tissue_centre, tissue_spread, width):
    """The region gate of candidate ``t`` of profile ``i`` (see :func:`best_edges`), in [0,
    1]: whether the grey level at the candidate leaves the tissue in the direction the
    gradient ``along`` says, times how well the smoothed grey ``level`` ``(T, N)`` ``inset``
    and ``2 inset`` samples inside matches the tissue."""
    direction = 1.0 if along[i, t] > 0 else (-1.0 if along[i, t] < 0 else 0.0)
    leaving = min(max(direction * (grey[i, t] - tissue_centre) / tissue_spread, 0.0), 1.0)
    if leaving <= 0.0:
        return 0.0
    near = (level[t - inset, i] - tissue_centre) / width
    deep = (level[t - 2 * inset, i] - tissue_centre) / width
    return math.exp(-0.5 * (near * near + deep * deep)) * leaving


@_inlined
def _strongest_gated(grey, dist, along, score, level, prior, i, first, last, reach, inset, tissue_centre, tissue_spread, width,
                     polarity, side, min_contrast, rule, level_low, level_high, exterior, raw):
    """The candidate ``first`` to ``last - 1`` of profile ``i`` within ``reach`` whose
    preference (score x prior x :func:`_region_gate`) is the largest (the first of equals)
    and that passes :func:`_classified` if ``side`` > 0: ``(index, preference)``, ``(0,
    0.0)`` if there is none.

    The candidates are gated strongest first (``raw``, scratch of ``T`` values, holds their
    ungated preferences): the gate being at most 1, once the next one's ungated preference is
    below the best gated one none can win, so most profiles take one or two exps where a
    scan along the profile took one per rising sample."""
    for t in range(first, last):
        raw[t] = score[t, i] * prior[t] if dist[i, t] <= reach else 0.0
    best, best_preference = 0, 0.0
    while True:
        pick, top = -1, 0.0
        for t in range(first, last):
            if raw[t] > top:
                pick, top = t, raw[t]
        if pick < 0 or top < best_preference:
            return best, best_preference
        raw[pick] = 0.0
        preference = top * _region_gate(grey, along, level, i, pick, inset, tissue_centre, tissue_spread, width)
        if preference <= 0.0 or preference < best_preference or (preference == best_preference and pick > best):
            continue
        if side > 0 and not _classified(grey, score, i, pick, polarity, side, min_contrast, rule, level_low, level_high, exterior):
            continue
        best, best_preference = pick, preference


@_inlined
def _strongest_classified(grey, dist, score, prior, i, first, last, reach, polarity, side, min_contrast, rule,
                          level_low, level_high, exterior):
    """The candidate ``first`` to ``last - 1`` of profile ``i`` within ``reach`` of the
    largest preference (score x prior; the first of equals) that passes :func:`_classified`
    with ``rule`` if ``side`` > 0: ``(index, preference)``, ``(0, 0.0)`` if there is none."""
    best, best_preference = 0, 0.0
    for t in range(first, last):
        if dist[i, t] > reach:
            continue
        preference = score[t, i] * prior[t]
        if preference <= best_preference:
            continue
        if side > 0 and not _classified(grey, score, i, t, polarity, side, min_contrast, rule, level_low, level_high, exterior):
            continue
        best, best_preference = t, preference
    return best, best_preference


@_jit
def _centre_index(offsets):
    """The index of ``offsets == 0`` (the point itself), 0 if there is none."""
    centre_index = 0
    for t in range(len(offsets)):
        if offsets[t] == 0.0:
            centre_index = t
    return centre_index


@_jit
def _chosen_edges(grey, dist, along, score, offsets, prior, polarity, reach, along_weights,
                  tissue_centre, tissue_spread, tissue_tolerance, inset,
                  rule, side, min_contrast, level_low, level_high, outer_share, exterior, bands):
    """:func:`best_edges` from the profiles' grey levels, distances to the user's polygon and
    gradients along the normals ``(N, T)`` and their scores ``(T, N)`` (smoothed here, in
    place): the offset and strength per profile."""
    n, count = grey.shape
    smoothing = len(along_weights) > 1
    gated = tissue_tolerance > 0
    # the first sample that can be a candidate (the same on every profile); the smoothed
    # score is read from the one before it on (the parabola's and the peak test's left
    # neighbour), the smoothed grey level only up to inset samples before the end: the
    # averages along the contour are computed on those columns only (each column on its
    # own, so the same values); the columns before keep their raw score, which is never read
    first_candidate = 2 * inset if gated else 0
    if side > 0:
        first_candidate = max(first_candidate, 2 * side)
    if smoothing:
        _smooth_rows_cyclic(score, min(max(first_candidate - 1, 0), count), along_weights)
    level = np.empty((0, 0))
    if gated:
        level = np.empty((max(count - inset, 0), n))
        for i in range(n):
            for t in range(count - inset):
                level[t, i] = grey[i, t]
        if smoothing:
            _smooth_rows_cyclic(level, 0, along_weights)
    offset = np.zeros(n)
    strength = np.zeros(n)
    step = offsets[1] - offsets[0]
    width = tissue_tolerance * tissue_spread
    raw = np.empty(count)  # scratch of _strongest_gated
    for i in range(n):
        best, best_preference = 0, 0.0
        first = first_candidate
        last = count - 2 * side if side > 0 else count
        if rule == 1 or rule == 2:
            best, best_preference = _ordered_pick(grey, dist, score, prior, i, first, last, reach, rule == 1, polarity, side,
                                                  min_contrast, rule, level_low, level_high, outer_share, exterior, bands)
            if rule == 2 or best_preference > 0.0:
                last = first  # the loop below has nothing left to do
            # else (outermost) no edge borders the background here (a fold of the skin, a bulge
            # the polygon cut off beyond the leash, a pad pressed against the skin): the
            # strongest edge with the body inside, below
        point_rule = 3 if rule == 1 else rule  # outermost: the inside must still be the body
        if gated and first < last:
            best, best_preference = _strongest_gated(grey, dist, along, score, level, prior, i, first, last, reach, inset,
                                                     tissue_centre, tissue_spread, width, polarity, side, min_contrast,
                                                     point_rule, level_low, level_high, exterior, raw)
        elif first < last:
            best, best_preference = _strongest_classified(grey, dist, score, prior, i, first, last, reach, polarity, side,
                                                          min_contrast, point_rule, level_low, level_high, exterior)
            if rule == 1 and best_preference <= 0.0:
                # no body within the window either (the start lies beyond its reach, outside
                # a sheet or pad on the skin): the strongest edge of the polarity, towards it
                best, best_preference = _strongest_classified(grey, dist, score, prior, i, first, last, reach, polarity, side,
                                                              min_contrast, 0, level_low, level_high, exterior)
        if best_preference <= 0.0:
            continue
        best = min(max(best, 1), count - 2)
        left, centre, right = score[best - 1, i], score[best, i], score[best + 1, i]
        curvature = left - 2.0 * centre + right
        shift = min(max(0.5 * (left - right) / curvature, -0.5), 0.5) if curvature < 0 else 0.0
        offset[i] = offsets[best] + shift * step
        strength[i] = max(centre - 0.25 * (left - right) * shift, 0.0)
    return offset, strength


@_jit
def catmull_rom_closed(vertices, per_vertex):
    """``per_vertex`` points per vertex of the closed centripetal Catmull-Rom spline through
    ``vertices`` ``(N, 2)`` (N >= 4), from each vertex towards the next: knots at the square
    roots of the chord lengths, the Barry-Goldman pyramid per segment."""
    n = len(vertices)
    curve = np.empty((n * per_vertex, 2))
    for i in range(n):
        p = (vertices[(i - 1) % n], vertices[i], vertices[(i + 1) % n], vertices[(i + 2) % n])
        t0 = 0.0
        t1 = t0 + max(math.hypot(p[1][0] - p[0][0], p[1][1] - p[0][1]), 1e-9) ** 0.5
        t2 = t1 + max(math.hypot(p[2][0] - p[1][0], p[2][1] - p[1][1]), 1e-9) ** 0.5
        t3 = t2 + max(math.hypot(p[3][0] - p[2][0], p[3][1] - p[2][1]), 1e-9) ** 0.5
        for k in range(per_vertex):
            t = t1 + (t2 - t1) * k / per_vertex
            for a in range(2):
                a1 = ((t1 - t) * p[0][a] + (t - t0) * p[1][a]) / (t1 - t0)
                a2 = ((t2 - t) * p[1][a] + (t - t1) * p[2][a]) / (t2 - t1)
                a3 = ((t3 - t) * p[2][a] + (t - t2) * p[3][a]) / (t3 - t2)
                b1 = ((t2 - t) * a1 + (t - t0) * a2) / (t2 - t0)
                b2 = ((t3 - t) * a2 + (t - t1) * a3) / (t3 - t1)
                curve[i * per_vertex + k, a] = ((t2 - t) * b1 + (t - t1) * b2) / (t2 - t1)
    return curve


@_jit
def uncovered(polygon, points, limit):
    """Per vertex of ``polygon``: whether no point of ``points`` lies within ``limit`` px.
    Both are ordered along one outline, so each search starts from the previous vertex's
    nearest point and walks both ways: a pass over the points, unless most are uncovered."""
    n, m = len(polygon), len(points)
    out = np.zeros(n, dtype=np.bool_)
    if m == 0:
        out[:] = True
        return out
    squared = limit * limit
    last = 0
    for i in range(n):
        found = False
        for k in range(m // 2 + 1):
            for j in ((last + k) % m, (last - k) % m):
                dr, dc = points[j, 0] - polygon[i, 0], points[j, 1] - polygon[i, 1]
                if dr * dr + dc * dc <= squared:
                    last, found = j, True
                    break
            if found:
                break
        out[i] = not found
    return out


@_jit
def confidence(strength):
    """Edge confidence in [0, 1]: full where the edge is at least half the contour's typical
    strong edge (75th percentile)."""
    reference = 0.5 * quantile(strength, 0.75)
    if reference <= 0:
        return np.zeros_like(strength)
    return np.minimum(strength / reference, 1.0)


@_jit
def step_targets(points, normals, offset, strength, here, pull, gain, speed, tau, neighbour_weight,
                 balloon, region_speed, tissue_centre, tissue_spread, tissue_tolerance, reach, capture_range):
    """The right-hand side ``x + gain tau F`` of the semi-implicit step (see
    :func:`workbench.segmentation.snake._evolve`) and the edges' :func:`confidence`.  Per point: the edge's
    fraction (speed x confidence) of the way to its edge, the neighbour spring's fraction of
    ``pull`` across the contour (``pull`` is empty without neighbours), the balloon and
    region-competition drift where the edge is weak (inside the leash), all along the normal
    and at most ``capture_range / 2`` px."""
    n = len(points)
    weight = confidence(strength)
    springs = pull.size > 0 and neighbour_weight > 0
    region = tissue_tolerance > 0 and region_speed != 0
    target = np.empty((n, 2))
    for i in range(n):
        free = 1.0 - weight[i]
        edge = speed * weight[i]
        spring = tau * neighbour_weight * free if springs else 0.0
        excess = max(edge + spring, 1.0)
        move = edge / excess * offset[i]
        drift = balloon * free
        if region:
            z = (here[i, 2] - tissue_centre) / (tissue_tolerance * tissue_spread)
            drift += region_speed * free * (2.0 * math.exp(-0.5 * z * z) - 1.0)
        if here[i, 3] <= reach:
            move += tau * drift
        if springs:
            move += spring / excess * (pull[i, 0] * normals[i, 0] + pull[i, 1] * normals[i, 1])
        move = min(max(move, -0.5 * capture_range), 0.5 * capture_range)
        for a in range(2):
            target[i, a] = points[i, a] + gain[i] * move * normals[i, a]
    return target, weight


@_jit
def solve_cyclic(factor, correction, rhs):
    """Solve the cyclic pentadiagonal system of :class:`workbench.segmentation.snake.CyclicPentadiagonalSolver`
    for ``rhs`` ``(n, k)``: LAPACK's upper banded Cholesky ``factor`` ``(3, n)`` of the
    non-cyclic band (``U' U``), two triangular sweeps, then the wrap-around's Woodbury
    ``correction`` ``(n, 4)`` applied to the solution at points ``0, 1, n-2, n-1``."""
    n, k = rhs.shape
    y = np.empty((n, k))
    for j in range(n):  # U' y = rhs
        for a in range(k):
            value = rhs[j, a]
            if j >= 1:
                value -= factor[1, j] * y[j - 1, a]
            if j >= 2:
                value -= factor[0, j] * y[j - 2, a]
            y[j, a] = value / factor[2, j]
    for j in range(n - 1, -1, -1):  # U x = y
        for a in range(k):
            value = y[j, a]
            if j + 1 < n:
                value -= factor[1, j + 1] * y[j + 1, a]
            if j + 2 < n:
                value -= factor[0, j + 2] * y[j + 2, a]
            y[j, a] = value / factor[2, j]
    corners = (0, 1, n - 2, n - 1)
    for a in range(k):
        c0, c1, c2, c3 = y[corners[0], a], y[corners[1], a], y[corners[2], a], y[corners[3], a]
        for j in range(n):
            y[j, a] -= correction[j, 0] * c0 + correction[j, 1] * c1 + correction[j, 2] * c2 + correction[j, 3] * c3
    return y


@_jit
def settle(moved, points, last_step, gain, max_row, max_col, weight=np.empty(0)):
    """Clamp ``moved`` into the slice (in place), return the step and the 95th percentile of
    its largest component -- over the points held by an edge (``weight`` >= 0.3) if there are
    ``weight`` values and at least a fifth of the points are held: the rest merely follow
    their neighbours, creeping for many steps by amounts that change nothing; the oscillation
    guard halves ``gain`` where the step reversed and raises it by 25 % elsewhere, within
    [0.01, 1] (in place).  The floor is low enough that a point flipping between two edges
    (real-CT skin against a head rest's cloth) soon steps by less than the tolerance: with
    0.05 such points, 5 % of the contour, kept two of the test slices from converging."""
    n = len(points)
    step = np.empty((n, 2))
    largest = np.empty(n)
    for i in range(n):
        moved[i, 0] = min(max(moved[i, 0], 0.0), max_row)
        moved[i, 1] = min(max(moved[i, 1], 0.0), max_col)
        step[i, 0] = moved[i, 0] - points[i, 0]
        step[i, 1] = moved[i, 1] - points[i, 1]
        reversed_ = step[i, 0] * last_step[i, 0] + step[i, 1] * last_step[i, 1] < 0
        gain[i] = min(max(gain[i] * (0.5 if reversed_ else 1.25), 0.01), 1.0)
        largest[i] = max(abs(step[i, 0]), abs(step[i, 1]))
    if len(weight) == n:
        held = 0
        for i in range(n):
            if weight[i] >= 0.3:
                held += 1
        if 5 * held >= n:
            chosen = np.empty(held)
            k = 0
            for i in range(n):
                if weight[i] >= 0.3:
                    chosen[k] = largest[i]
                    k += 1
            return step, quantile(chosen, 0.95)
    return step, quantile(largest, 0.95)


@_jit
def untangled(moved, points):
    """``moved`` with the points around every self-crossing it has put back where they were in
    ``points`` (the 2 before and 3 after either crossing edge's first point), up to four
    times, until no crossing is left; at worst a copy of ``points``.  A step therefore never
    creates a loop.  If ``points`` itself crosses, ``moved`` is returned as it is (for the
    snake's loop cutting to deal with).  ``moved`` is not modified."""
    crossings = self_intersections(moved)
    if len(crossings) == 0 or len(self_intersections(points)) > 0:
        return moved
    n = len(points)
    moved = moved.copy()
    for _ in range(4):
        held = np.zeros(n, dtype=np.bool_)
        for c in range(len(crossings)):
            for k in (crossings[c, 0], crossings[c, 1]):
                for d in range(-2, 4):
                    held[(k + d) % n] = True
        for i in range(n):
            if held[i]:
                moved[i, 0] = points[i, 0]
                moved[i, 1] = points[i, 1]
        crossings = self_intersections(moved)
        if len(crossings) == 0:
            return moved
    return points.copy()


@_jit
def advance(points, normals, offset, strength, here, pull, gain, last_step, speed, tau, neighbour_weight,
            balloon, region_speed, tissue_centre, tissue_spread, tissue_tolerance, reach, capture_range,
            factor, correction, untangle, max_row, max_col, spacing):
    """One semi-implicit snake step after the edge search, in one call (each compiled call
    from Python costs microseconds of dispatch; a step made five of them): the
    :func:`step_targets`, the banded solve (:func:`solve_cyclic` with a
    :class:`workbench.segmentation.snake.CyclicPentadiagonalSolver`'s ``factor`` and
    ``correction``), with ``untangle`` :func:`untangled`, the oscillation guard and clamping
    of :func:`settle` (``gain`` updated in place; the step judged on the points the edges
    hold, by their weights) and :func:`unfold_and_check_spacing` of the result.

    Returns the moved points ``(N, 2)`` ``(row, col)``, their unfolded copy, its spacing
    drift, the step ``(N, 2)``, the step's 95th percentile and the edges' weights ``(N,)``."""
    target, weight = step_targets(points, normals, offset, strength, here, pull, gain, speed, tau, neighbour_weight,
                                  balloon, region_speed, tissue_centre, tissue_spread, tissue_tolerance, reach, capture_range)
    moved = solve_cyclic(factor, correction, target)
    if untangle:
        moved = untangled(moved, points)
    step, largest = settle(moved, points, last_step, gain, max_row, max_col, weight)
    unfolded, drift = unfold_and_check_spacing(moved, spacing)
    return moved, unfolded, drift, step, largest, weight


@_jit
def region_samples(field, reach, inside, lag, stride):
    """Samples of a snake's field ``(h, w, 4)`` (grey level in channel 2, distance to the
    user's polygon in channel 3) on every ``stride``-th row and column, for the statistics
    that classify candidate edges: the grey levels within ``reach`` px inside and outside the
    polygon (``inside`` its filled mask), the differences of grey levels ``lag`` px apart
    along rows and columns, and of neighbouring pixels along rows."""
    height, width = field.shape[0], field.shape[1]
    size = (height // stride + 1) * (width // stride + 1)
    inner = np.empty(size, dtype=np.float32)
    outer = np.empty(size, dtype=np.float32)
    apart = np.empty(2 * size, dtype=np.float32)
    adjacent = np.empty(size, dtype=np.float32)
    ni = no = na = nd = 0
    for r in range(0, height, stride):
        for c in range(0, width, stride):
            grey = field[r, c, 2]
            if field[r, c, 3] <= reach:
                if inside[r, c]:
                    inner[ni] = grey
                    ni += 1
                else:
                    outer[no] = grey
                    no += 1
            if c + lag < width:
                apart[nd] = field[r, c + lag, 2] - grey
                nd += 1
            if r + lag < height:
                apart[nd] = field[r + lag, c, 2] - grey
                nd += 1
            if c + 1 < width:
                adjacent[na] = field[r, c + 1, 2] - grey
                na += 1
    return inner[:ni], outer[:no], apart[:nd], adjacent[:na]



@_jit
def _median(values):
    """``np.median`` of float64 ``values`` ``(N,)`` (not modified), by bucket selection: one
    pass counts the values into ``N`` buckets of equal width between the extremes (a
    monotone function of the value, so the buckets are in order), and only the bucket(s)
    holding the middle rank(s) are sorted -- a few dozen values where quickselect moves all
    of them several times (the classification statistics select among 10^4 values 4 times
    per fit).  The same value as ``np.median``, which is the fallback for non-finite values
    and for a middle bucket holding an eighth of them (many ties)."""
    n = len(values)
    if n < 64:
        return np.median(values)
    lowest, highest = values.min(), values.max()
    span = highest - lowest
    if not math.isfinite(span) or span <= 0.0:
        return np.median(values)
    scale = n / span
    counts = np.zeros(n, dtype=np.int64)
    for i in range(n):
        counts[min(int((values[i] - lowest) * scale), n - 1)] += 1
    upper_rank = n >> 1  # the middle rank (odd n), or the upper of the two middle ones
    lower_rank = upper_rank if n & 1 else upper_rank - 1
    below = 0  # values in the buckets before the lower rank's
    first = 0
    while below + counts[first] <= lower_rank:
        below += counts[first]
        first += 1
    last = first
    through = below + counts[first]
    while through <= upper_rank:
        last += 1
        through += counts[last]
    held = through - below
    if 8 * held > n:
        return np.median(values)
    middle = np.empty(held)
    k = 0
    for i in range(n):
        bucket = min(int((values[i] - lowest) * scale), n - 1)
        if first <= bucket <= last:
            middle[k] = values[i]
            k += 1
    middle.sort()
    low, high = middle[lower_rank - below], middle[upper_rank - below]
    if n & 1:
        return high
    return (low + high) / 2


@_jit
def robust_level(values):
    """Median and 1.4826 MAD (at least 1e-6) of ``values``, as
    :func:`workbench.segmentation.septum.tissue_level` (in float64, by selection)."""
    copy = values.astype(np.float64)
    centre = _median(copy)
    spread = 1.4826 * _median(np.abs(copy - centre))
    return centre, max(spread, 1e-6)


@_jit
def linear_quantile(values, q):
    """The ``q`` quantile of ``values`` with linear interpolation (``np.quantile``'s default)."""
    return np.quantile(values.astype(np.float64), q)


# ----------------------------------------------------------------------------------------------
# colour
# ----------------------------------------------------------------------------------------------
_CBRT_TABLE_SIZE = 8192
_CBRT_TOP = 1.25  # X/Xn, Y/Yn, Z/Zn of sRGB colours stay below 1.0001


def _lab_tables():
    """Look-up tables of :func:`srgb_to_lab`: the sRGB transfer function of the 256 levels of an
    8-bit channel, and CIE's ``f(t)`` (cube root above ``(6/29)^3``, linear below) on a
    uniform grid of ``t`` in ``[0, _CBRT_TOP]``."""
    level = np.arange(256) / 255.0
    linear = np.where(level <= 0.04045, level / 12.92, ((level + 0.055) / 1.055) ** 2.4)
    t = np.linspace(0.0, _CBRT_TOP, _CBRT_TABLE_SIZE + 1)
    cbrt = np.where(t > (6.0 / 29.0) ** 3, np.cbrt(t), t / (3.0 * (6.0 / 29.0) ** 2) + 4.0 / 29.0)
    return linear, cbrt


_LINEAR_TABLE, _CBRT_TABLE = _lab_tables()
# sRGB (D65) to XYZ, each row divided by the white point's component (Xn, Yn, Zn)
_XYZ = np.array([[0.412453, 0.357580, 0.180423], [0.212671, 0.715160, 0.072169], [0.019334, 0.119193, 0.950227]])
_XYZ_WHITE = _XYZ / np.array([[0.950456], [1.0], [1.088754]])


@_jit
def _lab_f(t, table, top):
    position = min(max(t, 0.0), top) * ((len(table) - 1) / top)
    low = min(int(position), len(table) - 2)
    fraction = position - low
    return table[low] + fraction * (table[low + 1] - table[low])


@_jit
def _linear(value, scale, is_byte, linear_table):
    if is_byte:
        return linear_table[int(value)]
    v = min(max(float(value) * scale, 0.0), 1.0)
    return v / 12.92 if v <= 0.04045 else ((v + 0.055) / 1.055) ** 2.4


@_jit
def _srgb_to_lab(rgb, scale, is_byte, linear_table, cbrt_table, top, matrix):
    height, width = rgb.shape[0], rgb.shape[1]
    out = np.empty((height, width, 3), dtype=np.float32)
    m00, m01, m02 = matrix[0, 0], matrix[0, 1], matrix[0, 2]
    m10, m11, m12 = matrix[1, 0], matrix[1, 1], matrix[1, 2]
    m20, m21, m22 = matrix[2, 0], matrix[2, 1], matrix[2, 2]
    for r in range(height):
        for c in range(width):
            red = _linear(rgb[r, c, 0], scale, is_byte, linear_table)
            green = _linear(rgb[r, c, 1], scale, is_byte, linear_table)
            blue = _linear(rgb[r, c, 2], scale, is_byte, linear_table)
            fx = _lab_f(m00 * red + m01 * green + m02 * blue, cbrt_table, top)
            fy = _lab_f(m10 * red + m11 * green + m12 * blue, cbrt_table, top)
            fz = _lab_f(m20 * red + m21 * green + m22 * blue, cbrt_table, top)
            out[r, c, 0] = 116.0 * fy - 16.0
            out[r, c, 1] = 500.0 * (fx - fy)
            out[r, c, 2] = 200.0 * (fy - fz)
    return out


def srgb_to_lab(rgb):
    """CIE L*a*b* (D65; L in [0, 100]) ``(h, w, 3)`` float32 of an sRGB image ``(h, w, 3+)``
    (uint8, uint16 or floats on the 0-255 scale), as ``cv2.cvtColor(rgb / 255, COLOR_RGB2Lab)``
    (within 0.01), in one compiled pass: the 8-bit transfer function and the cube root are
    tabulated (the cube root interpolated linearly on 8193 points, error below 1e-5)."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3:
        raise ValueError("srgb_to_lab needs an (h, w, 3) image")
    rgb = rgb[..., :3]
    is_byte = rgb.dtype == np.uint8
    scale = 1.0 / 65535.0 if rgb.dtype == np.uint16 else 1.0 / 255.0
    if not is_byte and rgb.dtype not in (np.uint16, np.float32, np.float64):
        rgb = rgb.astype(np.float32)
    return _srgb_to_lab(rgb, scale, is_byte, _LINEAR_TABLE, _CBRT_TABLE, _CBRT_TOP, _XYZ_WHITE)


@_jit
def nearest_centre_counts(colours, centres):
    """How many of the float32 ``colours`` ``(K, 3)`` lie nearest (squared Euclidean distance,
    in float32, first centre on ties) to each of the float32 ``centres`` ``(C, 3)``: as
    ``np.bincount(np.argmin(((colours[:, None] - centres[None]) ** 2).sum(-1), 1), minlength=C)``
    without its broadcasting over a length-3 axis (a numpy loop per colour)."""
    clusters = len(centres)
    counts = np.zeros(clusters, dtype=np.int64)
    for i in range(len(colours)):
        best, best_distance = 0, np.float32(0.0)
        for j in range(clusters):
            d0 = colours[i, 0] - centres[j, 0]
            d1 = colours[i, 1] - centres[j, 1]
            d2 = colours[i, 2] - centres[j, 2]
            distance = d0 * d0 + d1 * d1 + d2 * d2
            if j == 0 or distance < best_distance:
                best, best_distance = j, distance
        counts[best] += 1
    return counts


# ----------------------------------------------------------------------------------------------
# the outer surface of a thin band, from a model of its blurred profile
# ----------------------------------------------------------------------------------------------
@_jit
def _band_normal_equations(t, g, params, normal, gradient):
    """The squared residual of the blurred band ``c_in + (h - c_in) Phi((t - t_i) / s) +
    (c_out - h) Phi((t - t_o) / s)`` (``params = (c_in, h, c_out, t_i, t_o, s)``) against the
    profile ``g`` at ``t``; with ``normal`` ``(6, 6)`` not empty, its Gauss-Newton normal
    equations ``J^T J`` and ``J^T r`` written into ``normal`` and ``gradient`` (summed sample
    by sample: no Jacobian is stored)."""
    c_in, h, c_out, t_i, t_o, s = params
    root = 1.0 / math.sqrt(2.0)
    density = 1.0 / (math.sqrt(2.0 * math.pi) * s)
    with_normal = normal.size > 0
    if with_normal:
        normal[:, :] = 0.0
        gradient[:] = 0.0
    row = np.empty(6)
    cost = 0.0
    for k in range(len(t)):
        u_i, u_o = (t[k] - t_i) / s, (t[k] - t_o) / s
        step_i, step_o = 0.5 * math.erfc(-u_i * root), 0.5 * math.erfc(-u_o * root)
        residual = g[k] - (c_in + (h - c_in) * step_i + (c_out - h) * step_o)
        cost += residual * residual
        if not with_normal:
            continue
        bump_i, bump_o = density * math.exp(-0.5 * u_i * u_i), density * math.exp(-0.5 * u_o * u_o)
        row[0], row[1], row[2] = 1.0 - step_i, step_i - step_o, step_o
        row[3], row[4] = -(h - c_in) * bump_i, -(c_out - h) * bump_o
        row[5] = -(h - c_in) * bump_i * u_i - (c_out - h) * bump_o * u_o
        for a in range(6):
            gradient[a] += row[a] * residual
            for b in range(a + 1):
                normal[a, b] += row[a] * row[b]
    return cost


@_jit
def _damped_step(normal, gradient, damping, step):
    """``step`` solving ``(N + damping diag N) step = gradient`` for the lower triangle of
    the symmetric ``normal`` (Cholesky in place on a copy); False if it is not positive."""
    n = len(gradient)
    factor = np.empty((n, n))
    for a in range(n):
        for b in range(a + 1):
            factor[a, b] = normal[a, b]
        factor[a, a] = normal[a, a] * (1.0 + damping) + 1e-9
    for a in range(n):
        for b in range(a + 1):
            total = factor[a, b]
            for c in range(b):
                total -= factor[a, c] * factor[b, c]
            if a == b:
                if total <= 0.0:
                    return False
                factor[a, a] = math.sqrt(total)
            else:
                factor[a, b] = total / factor[b, b]
    for a in range(n):
        total = gradient[a]
        for c in range(a):
            total -= factor[a, c] * step[c]
        step[a] = total / factor[a, a]
    for a in range(n - 1, -1, -1):
        total = step[a]
        for c in range(a + 1, n):
            total -= factor[c, a] * step[c]
        step[a] = total / factor[a, a]
    return True


@_jit
def _fit_band(t, g, t_i, iterations):
    """Levenberg-Marquardt fit of the blurred band (:func:`_band_normal_equations`) to the
    profile ``g`` at ``t`` from an inner surface near ``t_i`` and an outer one near 0, until
    the outer surface moves by under 1e-3 px; ``(t_o, t_i, ok)``."""
    n = len(t)
    params = np.array([g[0], g[0], g[n - 1], t_i, 0.0, 1.0])
    for k in range(n):
        if t_i <= t[k] <= 0.0 and g[k] > params[1]:
            params[1] = g[k]
    normal, gradient = np.empty((6, 6)), np.empty(6)
    # the trial's normal equations are built with its cost (one pass of the model's erfc and
    # exp per trial, not two): an accepted trial's become the current ones
    trial_normal, trial_gradient = np.empty((6, 6)), np.empty(6)
    step, trial = np.empty(6), np.empty(6)
    cost = _band_normal_equations(t, g, params, normal, gradient)
    damping = 1e-2
    for _ in range(iterations):
        if not _damped_step(normal, gradient, damping, step):
            damping *= 10.0
            continue
        for a in range(6):
            trial[a] = params[a] + step[a]
        trial[5] = min(max(trial[5], 0.3), 3.0)
        trial_cost = _band_normal_equations(t, g, trial, trial_normal, trial_gradient)
        if trial_cost < cost:
            moved = abs(trial[4] - params[4])
            params[:] = trial
            cost = trial_cost
            normal, trial_normal = trial_normal, normal
            gradient, trial_gradient = trial_gradient, gradient
            damping = max(damping * 0.3, 1e-7)
            if moved < 1e-3:
                break
        else:
            damping *= 10.0
            if damping > 1e7:
                break
    c_in, h, c_out, t_i, t_o, _ = params
    ok = h > c_in and h > c_out and 0.0 < t_o - t_i and abs(t_o) <= 1.5
    return t_o, t_i, ok


@_jit
def thin_band_offsets(grey, offsets, skip, max_width, outside_reach):
    """Per profile ``i`` of ``grey`` ``(N, T)`` (bright band inside, sampled at ``offsets``
    px along the outward normal; offset 0 on the band's outer surface as an edge search found
    it), where the outer surface of the band really lies: the ``t_o`` of a blurred band
    (:func:`_band_normal_equations`) fitted to the samples from 3 px inside its inner surface (the
    strongest rise inwards, within ``max_width`` + 0.5 px) to ``outside_reach`` px outside, or 0
    where the band is wider than ``max_width`` px, has no inner surface, or ``skip[i]``.
    Every other profile is fitted; those between take their fitted neighbours' mean.

    The maximum of the gradient of a band a few pixels thin, blurred, lies outside its surface
    -- the two flanks' blurs overlap and push the maxima apart (+0.6 px for a 2 px cortex
    blurred by ~1.3 px) -- while a model of both flanks is unbiased.  (Written here: a
    six-parameter least-squares fit per profile, hundreds per contour, is what scipy's
    ``least_squares`` would take a millisecond per profile for.)"""
    n, count = grey.shape
    result = np.zeros(n)
    fitted = np.zeros(n, dtype=np.bool_)
    centre = 0
    for k in range(count):
        if abs(offsets[k]) < abs(offsets[centre]):
            centre = k
    step = offsets[1] - offsets[0]
    for i in range(0, n, 2):
        if skip[i]:
            continue
        outer_slope = abs(grey[i, min(centre + 1, count - 1)] - grey[i, max(centre - 1, 0)])
        best, rise = -1, 0.0
        for k in range(2, centre):
            # the gradient maxima of a thin band lie up to ~0.7 px outside each surface
            if offsets[k] > -0.5 or offsets[k] < -(max_width + 0.5):
                continue
            slope = grey[i, k + 1] - grey[i, k - 1]
            if slope > rise:
                best, rise = k, slope
        if best < 0 or rise <= 0.25 * outer_slope or grey[i, best] - grey[i, best - 2] > rise:
            # an isolated step (its gradient maximum is unbiased), or a rise that goes on
            # inwards beyond the window: a band wider than max_width
            continue
        first = best
        while first > 0 and offsets[first] > offsets[best] - 3.0:
            first -= 1
        last = centre
        while last < count - 1 and offsets[last] < outside_reach - 0.5 * step:
            last += 1
        t_o, t_i, ok = _fit_band(offsets[first:last + 1], grey[i, first:last + 1].astype(np.float64), offsets[best], 30)
        if ok and t_o - t_i <= max_width:
            result[i] = t_o
            fitted[i] = True
    # the profiles in between from their neighbours' fits: the offsets are averaged along the
    # contour anyway, and a fit per profile costs ~10 us
    for i in range(1, n, 2):
        if skip[i]:
            continue
        after = (i + 1) % n
        count_fitted = int(fitted[i - 1]) + int(fitted[after])
        if count_fitted > 0:
            result[i] = (result[i - 1] + result[after]) / count_fitted
    return result


@_jit
def mean_and_covariance(values):
    """The mean ``(3,)`` and the sample covariance ``(3, 3)`` (``np.cov(values.T)``, divisor
    ``K - 1``) of ``values`` ``(K, 3)`` (K >= 2), in float64: two passes, the second over the
    centred values, in one compiled call (numpy's mean and ``cov`` of two colour bands took
    half a millisecond of a cryosection fit)."""
    count = values.shape[0]
    mean = np.zeros(3)
    for k in range(count):
        for a in range(3):
            mean[a] += values[k, a]
    mean /= count
    covariance = np.zeros((3, 3))
    for k in range(count):
        d0, d1, d2 = values[k, 0] - mean[0], values[k, 1] - mean[1], values[k, 2] - mean[2]
        covariance[0, 0] += d0 * d0
        covariance[0, 1] += d0 * d1
        covariance[0, 2] += d0 * d2
        covariance[1, 1] += d1 * d1
        covariance[1, 2] += d1 * d2
        covariance[2, 2] += d2 * d2
    for a in range(3):
        for b in range(a):
            covariance[a, b] = covariance[b, a]
    covariance /= count - 1
    return mean, covariance


@_jit
def colour_bands(lab, distance, inside, band):
    """The colours of ``lab`` ``(h, w, 3)`` where ``distance`` ``(h, w)`` (float32, to a
    polygon's outline) is at most the float32 ``band``, split by the polygon's filled mask
    ``inside`` ``(h, w)``: the inner colours ``(K, 3)`` and the outer ones ``(M, 3)``, in
    row-major order -- what ``lab[near & inside]`` and ``lab[near & ~inside]`` give, in one
    pass instead of four masks and two gathers."""
    height, width = distance.shape
    inner_count = outer_count = 0
    for r in range(height):
        for c in range(width):
            if distance[r, c] <= band:
                if inside[r, c]:
                    inner_count += 1
                else:
                    outer_count += 1
    inner = np.empty((inner_count, 3), dtype=lab.dtype)
    outer = np.empty((outer_count, 3), dtype=lab.dtype)
    k = m = 0
    for r in range(height):
        for c in range(width):
            if distance[r, c] <= band:
                if inside[r, c]:
                    inner[k] = lab[r, c]
                    k += 1
                else:
                    outer[m] = lab[r, c]
                    m += 1
    return inner, outer
