"""Discrete snakes: fit an anatomist's rough closed polygon to the real boundary of a slice.

Written by hand because no library offers this model: ``skimage.segmentation.active_contour``
inverts a dense N x N matrix, follows the gradient of a smoothed image (no search for the
maximum-contrast point, no polarity, no 3-D gradient, no neighbour slices) and is slow.  The
pieces that libraries do well are theirs: OpenCV smooths, differentiates (via
:func:`workbench.gradient.sobel3d`), rasterises the polygon, computes its distance field and
samples everything bilinearly (one ``cv2.remap`` of a four-channel field per step); LAPACK
does the banded solves.

The model (Kass et al. 1987, discrete form, as in the CHARM labelling tool):

* the polygon is resampled to uniform arc length (``point_spacing`` px) and its corners rounded
  (a sharp convex corner makes the inward normals cross and the contour fold);
* each step searches, along every point's outward normal, the point of maximum contrast: the
  3-D Sobel gradient is sampled bilinearly, projected on the normal with the preset's polarity,
  combined with the (weighted) through-slice component, optionally averaged over neighbouring
  points along the contour, weighed by a prior that prefers nearer candidates, and the peak is
  refined to sub-pixel precision by a parabola.  Candidates further than the leash from the
  user's polygon do not count (the polygon's distance field is one of the sampled channels);
* for structures of one tissue (``region_tolerance`` > 0, muscles) an edge counts only where
  that tissue -- its grey level learnt over the polygon's interior -- lies ``region_inset``
  and twice that px inside it, beyond the blur of a strong neighbouring edge such as bone, and
  where the grey level leaves that tissue across it, which rejects the far flank of a thin
  septum between two structures of the same tissue;
* the external force pulls each point towards its edge in proportion to the edge's confidence;
  where the edge is weak, the fitted contours of neighbouring slices pull (spring) and the
  optional balloon and region competition act; edge and spring fractions add up to at most
  one, so a step moves a point to a weighted mean of its targets, never past them;
* the semi-implicit step ``(I + tau K) x_new = x + tau F`` with the cyclic pentadiagonal
  elasticity/rigidity matrix ``K`` is solved in O(N): banded Cholesky of the non-cyclic part
  plus a rank-4 Woodbury correction for the wrap-around, factored once per contour length and
  cached.  ``tau = speed / edge_gain``: with ``speed`` 1 a point on a confident edge reaches in
  one step the equilibrium of edge and internal forces for the current targets (the
  equilibrium ``K x = F`` does not depend on ``tau``), so the fit converges when the targets
  stop moving, in a handful of steps;
* an oscillation guard halves the step of a point whose step reverses, cusps are smoothed out
  every step and loops formed by self-intersection cut off every ten, the spacing is evened out
  when it drifts, and the fit stops when 95 % of the points move less than ``tolerance`` px in
  two consecutive steps.

Coordinates are ``(row, col)`` pixels of the slice (pixel centres at integers).
"""

from __future__ import annotations

import functools
import tomllib
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

from workbench.contours import resample_closed, self_intersections, signed_area
from workbench.errors import WorkbenchError

POLARITIES = ("bright_inside", "dark_inside", "any")
_SEARCH_STEP = 1.0  # px between samples along a normal
_CORNER_ROUNDING = 2.0  # points, Gaussian sigma along the user's polygon before the fit


# ----------------------------------------------------------------------------------------------
# presets
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SnakeParameters:
    """All parameters of a fit; see ``workbench/data/presets.toml`` for their meaning."""

    smoothing: float = 1.0
    elasticity: float = 0.05
    rigidity: float = 0.02
    speed: float = 1.0
    edge_gain: float = 0.6
    polarity: str = "any"
    channel: str = "luminance"
    colour: tuple[float, float, float] | None = None
    transverse_weight: float = 0.0
    capture_range: float = 8.0
    search_decay: float = 0.3
    balloon: float = 0.0
    region_tolerance: float = 0.0
    region_speed: float = 0.0
    region_inset: float = 1.5
    tangential_smoothing: float = 0.0
    neighbour_weight: float = 0.3
    point_spacing: float = 1.0
    max_iterations: int = 200
    tolerance: float = 0.01
    septum_gain: float = 0.0
    septum_polarity: str = "bright"
    septum_length: float = 3.0
    septum_depth: float = 2.0
    septum_offset: float = 3.0
    septum_orientations: int = 8
    septum_foreign: float = 4.0
    septum_threshold: float = 2.0
    septum_saturation: float = 4.0
    septum_sharpness: float = 3.0
    description: str = ""

    def __post_init__(self):
        if self.polarity not in POLARITIES:
            raise WorkbenchError(f"polarity must be one of {', '.join(POLARITIES)}, got {self.polarity!r}")
        for name in ("smoothing", "elasticity", "rigidity", "transverse_weight", "neighbour_weight", "tangential_smoothing"):
            if getattr(self, name) < 0:
                raise WorkbenchError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("speed", "edge_gain", "capture_range", "point_spacing", "tolerance", "region_inset"):
            if getattr(self, name) <= 0:
                raise WorkbenchError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.max_iterations < 1:
            raise WorkbenchError(f"max_iterations must be >= 1, got {self.max_iterations}")
        self.septum_filter()  # checks the septum_* parameters

    def septum_filter(self):
        """The :class:`workbench.septum.SeptumFilter` of the ``septum_*`` parameters."""
        from workbench.septum import SeptumFilter

        return SeptumFilter.from_parameters(self)


@functools.cache
def presets() -> dict[str, SnakeParameters]:
    """The built-in presets, read from ``workbench/data/presets.toml``."""
    text = resources.files("workbench").joinpath("data/presets.toml").read_text(encoding="utf-8")
    return {name: _parameters(values, name) for name, values in tomllib.loads(text).items()}


def _parameters(values: dict, name: str) -> SnakeParameters:
    known = set(SnakeParameters.__dataclass_fields__)
    unknown = sorted(set(values) - known)
    if unknown:
        raise WorkbenchError(f"preset {name!r}: unknown parameter(s) {', '.join(unknown)}")
    values = dict(values)
    if values.get("colour") is not None:
        values["colour"] = tuple(float(c) for c in values["colour"])
    return SnakeParameters(**values)


def resolve_parameters(preset: str | SnakeParameters = "bone", **overrides) -> SnakeParameters:
    """The parameters of ``preset`` with ``overrides`` applied (unknown names are an error)."""
    if isinstance(preset, SnakeParameters):
        base = preset
    else:
        table = presets()
        if preset not in table:
            raise WorkbenchError(f"unknown preset {preset!r}; available: {', '.join(table)}")
        base = table[preset]
    if not overrides:
        return base
    return _parameters({**base.__dict__, **overrides}, preset if isinstance(preset, str) else "custom")


# ----------------------------------------------------------------------------------------------
# the O(N) cyclic pentadiagonal solve
# ----------------------------------------------------------------------------------------------
class CyclicPentadiagonalSolver:
    """Solves ``(I + tau (alpha L2 + beta L4)) x = r`` for a closed contour of ``n`` points.

    ``L2`` and ``L4`` are the cyclic second- and fourth-difference matrices.  The non-cyclic
    band ``B`` is symmetric positive definite (it is ``I + tau (alpha T + beta (T^2 + e0 e0' +
    en en'))`` with ``T`` the Dirichlet Laplacian), so it is Cholesky-factored once; the four
    wrap-around entries form ``P G P'`` with ``P`` selecting points ``0, 1, n-2, n-1`` and are
    handled by Woodbury: ``x = y - Z G H P' y`` with ``y = B^-1 r``, ``Z = B^-1 P`` and
    ``H = (I + P' Z G)^-1``.  Each solve is two banded triangular sweeps plus a 4 x 4 product.
    """

    def __init__(self, n: int, alpha: float, beta: float, tau: float):
        from scipy.linalg import cho_solve_banded, cholesky_banded, get_lapack_funcs

        if n < 5:
            raise WorkbenchError(f"a snake needs at least 5 points, got {n}")
        d0 = 1.0 + tau * (2.0 * alpha + 6.0 * beta)
        d1 = -tau * (alpha + 4.0 * beta)
        d2 = tau * beta
        upper = np.zeros((3, n))
        upper[0, 2:] = d2
        upper[1, 1:] = d1
        upper[2, :] = d0
        self._factor = cholesky_banded(upper)
        # LAPACK's banded triangular sweeps called directly: scipy's cho_solve_banded wrapper
        # costs more than the O(N) sweeps themselves for a few hundred points
        self._pbtrs = get_lapack_funcs("pbtrs", (self._factor,))
        corners = [0, 1, n - 2, n - 1]
        g = np.zeros((4, 4))
        # M[0, n-1] = M[1, n-... ]: entries of the cyclic matrix missing from the band
        g[0, 3] = g[3, 0] = d1
        g[0, 2] = g[2, 0] = d2
        g[1, 3] = g[3, 1] = d2
        p = np.zeros((n, 4))
        p[corners, range(4)] = 1.0
        self._corners = corners
        self._z = cho_solve_banded((self._factor, False), p)
        self._zgh = self._z @ g @ np.linalg.inv(np.eye(4) + self._z[corners] @ g)
        self.n = n

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        y, info = self._pbtrs(self._factor, rhs)
        if info:
            raise WorkbenchError(f"banded solve failed (LAPACK info {info})")
        return y - self._zgh @ y[self._corners]


def cyclic_matrix(n: int, alpha: float, beta: float, tau: float) -> np.ndarray:
    """Dense ``I + tau (alpha L2 + beta L4)``, for tests and reference only."""
    stencil = {0: 2 * alpha + 6 * beta, 1: -(alpha + 4 * beta), 2: beta}
    matrix = np.eye(n)
    for offset, value in stencil.items():
        for sign in (1, -1) if offset else (1,):
            matrix += tau * value * np.roll(np.eye(n), sign * offset, axis=1)
    return matrix


# ----------------------------------------------------------------------------------------------
# the edge field sampled by the snake
# ----------------------------------------------------------------------------------------------
# channels of the field, all sampled by one cv2.remap per iteration (four: OpenCV's vectorised
# path; three or five channels take a generic one several times slower)
_GY, _GX, _GREY, _DIST = range(4)


@dataclass
class EdgeField:
    """In-plane gradient of a slice region, its (smoothed) grey level and the distance to the
    user's polygon: ``(h, w, 4)`` float32 channels ``(d/drow, d/dcol, grey, distance)``, the
    weighted through-plane gradient ``w * d/dz`` ``(h, w)`` if it is used, and the region's
    offset in the slice."""

    channels: np.ndarray
    offset: tuple[int, int]
    shape: tuple[int, int]
    transverse: np.ndarray | None = None
    inside: np.ndarray | None = None
    _uphill: np.ndarray | None = field(default=None, repr=False)  # gradient of the distance channel

    @classmethod
    def from_gradient(cls, gradient: np.ndarray, grey: np.ndarray, box, transverse_weight: float, smoothing: float) -> "EdgeField":
        """From a slice of :func:`workbench.gradient.sobel3d`; ``grey`` is the ``box`` crop."""
        (r0, r1), (c0, c1) = box
        crop = gradient[:, r0:r1, c0:c1]
        # the grey level is compared with the structure's: denoise it like the gradient
        smoothed = _blur(np.ascontiguousarray(grey, dtype=np.float32), smoothing)
        transverse = np.ascontiguousarray(crop[0] * np.float32(transverse_weight)) if transverse_weight > 0 else None
        return cls(_stack(crop[1], crop[2], smoothed), (r0, c0), gradient.shape[1:], transverse)

    @classmethod
    def from_image(cls, grey: np.ndarray, box, margin_box, smoothing: float, shape) -> "EdgeField":
        """From the grey ``margin_box`` crop of a slice: smoothed, 2-D Sobel, cut to ``box``.

        The gradient is :func:`workbench.gradient.sobel3d` of the one slice (whose through-slice
        smoothing then only multiplies by 4), computed by ``cv2.Sobel`` directly: two calls
        instead of sobel3d's three filters and slice arithmetic."""
        import cv2

        (r0, r1), (c0, c1) = box
        (p0, _), (q0, _) = margin_box
        crop = _blur(np.ascontiguousarray(grey, dtype=np.float32), smoothing)
        gy, gx = (cv2.Sobel(crop, cv2.CV_32F, dx, dy, ksize=3, scale=0.125, borderType=cv2.BORDER_REPLICATE) for dx, dy in ((0, 1), (1, 0)))
        inner = np.s_[r0 - p0 : r1 - p0, c0 - q0 : c1 - q0]
        return cls(_stack(gy[inner], gx[inner], crop[inner]), (r0, c0), tuple(shape))

    def add_polygon(self, polygon: np.ndarray, *, fill: bool) -> None:
        """Fill the distance channel -- Euclidean distance (px, to within a pixel: a leash
        needs no more) from the polygon's outline, so the leash is sampled with everything
        else -- and with ``fill`` ``inside``, the polygon's filled mask."""
        import cv2

        height, width = self.channels.shape[:2]
        local = [np.rint((polygon - self.offset)[:, ::-1] * 16.0).astype(np.int32)]  # (col, row), 4 fractional bits
        outline = np.full((height, width), 255, dtype=np.uint8)
        cv2.polylines(outline, local, True, 0, thickness=1, lineType=cv2.LINE_8, shift=4)
        self.channels[..., _DIST] = cv2.distanceTransform(outline, cv2.DIST_L2, cv2.DIST_MASK_3)
        if fill:
            filled = np.zeros((height, width), dtype=np.uint8)
            cv2.fillPoly(filled, local, 1, lineType=cv2.LINE_8, shift=4)
            self.inside = filled.view(bool)

    def hold(self, x: np.ndarray, reach: float) -> np.ndarray:
        """``x`` with every point further than ``reach`` px from the user's polygon moved back
        down the distance field to ``reach`` (the leash): the polygon says where the
        structure is, so a point drifting further has been captured by something else."""
        distance = self.sample(x[:, :1], x[:, 1:])[:, 0, _DIST]
        over = distance > reach
        if not over.any():
            return x
        if self._uphill is None:
            self._uphill = np.stack(np.gradient(self.channels[..., _DIST]), axis=-1).astype(np.float32)
        local = np.subtract(x[over], self.offset, dtype=np.float32)
        import cv2

        uphill = cv2.remap(self._uphill, local[:, 1:], local[:, :1], interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[:, 0]
        uphill /= np.maximum(np.hypot(uphill[:, :1], uphill[:, 1:]), 1e-6)
        x = x.copy()
        x[over] -= (distance[over] - reach)[:, None] * uphill
        return x

    def sample(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Bilinear samples ``(..., 4)`` at slice coordinates (replicated beyond the region)."""
        return self.sample_local(np.subtract(rows, self.offset[0], dtype=np.float32), np.subtract(cols, self.offset[1], dtype=np.float32))

    def sample_transverse(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Bilinear samples of ``w * d/dz`` at float32 coordinates relative to the offset."""
        import cv2

        return cv2.remap(self.transverse, cols, rows, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def sample_local(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """:meth:`sample` at float32 coordinates relative to the region's offset."""
        import cv2

        return cv2.remap(self.channels, cols, rows, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def _stack(gy: np.ndarray, gx: np.ndarray, grey: np.ndarray) -> np.ndarray:
    """The four channels, the distance left at 0 for :meth:`EdgeField.add_polygon`."""
    import cv2

    return cv2.merge([gy, gx, grey, np.zeros_like(grey)])


def _blur(image: np.ndarray, sigma: float) -> np.ndarray:
    import cv2

    if sigma <= 0:
        return image
    return cv2.GaussianBlur(image, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)


def _search_box(points: np.ndarray, shape, reach: float):
    low = np.floor(points.min(axis=0) - reach).astype(int)
    high = np.ceil(points.max(axis=0) + reach).astype(int) + 1
    low = np.maximum(low, 0)
    high = np.minimum(high, shape)
    return (int(low[0]), int(high[0])), (int(low[1]), int(high[1]))


def _grow(box, margin: int, shape):
    (r0, r1), (c0, c1) = box
    return (max(r0 - margin, 0), min(r1 + margin, shape[0])), (max(c0 - margin, 0), min(c1 + margin, shape[1]))


# ----------------------------------------------------------------------------------------------
# fitting
# ----------------------------------------------------------------------------------------------
@dataclass
class SnakeFit:
    """Result of :func:`fit`: ``points`` ``(N, 2)`` ``(row, col)`` and how the fit went."""

    points: np.ndarray
    iterations: int
    converged: bool
    energy: float
    edge_strength: np.ndarray = field(repr=False)
    weak: np.ndarray = field(repr=False)

    def info(self) -> dict:
        """JSON-friendly summary (stored with fitted contours)."""
        return {
            "iterations": int(self.iterations),
            "converged": bool(self.converged),
            "final_energy": round(float(self.energy), 6),
            "weak_fraction": round(float(self.weak.mean()) if len(self.weak) else 0.0, 4),
            "mean_edge_strength": round(float(self.edge_strength.mean()), 6),
        }


def validate_polygon(polygon, shape, *, name: str = "polygon") -> np.ndarray:
    """Check a user polygon: >= 3 finite ``(row, col)`` points inside ``shape``, no self-crossing."""
    points = np.asarray(polygon, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2:
        raise WorkbenchError(f"{name}: expected (N, 2) (row, col) points, got shape {points.shape}")
    if len(points) < 3:
        raise WorkbenchError(f"{name}: a closed polygon needs at least 3 points, got {len(points)}")
    if not np.isfinite(points).all():
        raise WorkbenchError(f"{name}: points contain NaN or infinity")
    rows, cols = shape[:2]
    outside = (points[:, 0] < -0.5) | (points[:, 0] > rows - 0.5) | (points[:, 1] < -0.5) | (points[:, 1] > cols - 0.5)
    if outside.any():
        first = points[np.argmax(outside)]
        raise WorkbenchError(
            f"{name}: {int(outside.sum())} point(s) outside the {rows}x{cols} image, e.g. (row {first[0]:g}, col {first[1]:g})"
        )
    crossings = self_intersections(points)
    if len(crossings):
        i, j = crossings[0]
        raise WorkbenchError(f"{name}: polygon crosses itself (edges {i} and {j})")
    if abs(signed_area(points)) < 1e-9:
        raise WorkbenchError(f"{name}: polygon has zero area")
    return points


def fit_contour(image, polygon, *, preset="bone", gradient=None, neighbours=(), **overrides) -> np.ndarray:
    """Fit a rough closed polygon to the boundary in ``image``; returns ``(N, 2)`` ``(row, col)``.

    Parameters
    ----------
    image : (Y, X) or (Y, X, 3) ndarray
        The slice (grey or colour); colour is reduced to grey by the preset's ``channel``.
    polygon : (M, 2) array_like
        Rough closed polygon, ``(row, col)`` pixel coordinates, M >= 3.
    preset : str or SnakeParameters
        Tissue preset (``workbench presets`` lists them).
    gradient : (3, Y, X) ndarray, optional
        This slice of :func:`workbench.gradient.sobel3d` of the (smoothed, grey) volume,
        ``(d/dz, d/dy, d/dx)``; when given the snake uses it instead of computing a 2-D one,
        and the preset's ``transverse_weight`` weighs ``d/dz``.
    neighbours : sequence of (K, 2) arrays
        Fitted contours of the same structure on adjacent slices, ``(row, col)``.
    **overrides
        Any preset parameter, e.g. ``elasticity=0.2``.
    """
    return fit(image, polygon, preset=preset, gradient=gradient, neighbours=neighbours, **overrides).points


def fit(image, polygon, *, preset="bone", gradient=None, neighbours=(), **overrides) -> SnakeFit:
    """:func:`fit_contour` returning the full :class:`SnakeFit` (iterations, convergence, energy,
    per-point edge strength and weak stretches)."""
    params = resolve_parameters(preset, **overrides)
    image = np.asarray(image)
    if image.ndim not in (2, 3):
        raise WorkbenchError(f"image must be (Y, X) or (Y, X, 3), got shape {image.shape}")
    shape = image.shape[:2]
    points = validate_polygon(polygon, shape)
    if signed_area(points) < 0:
        points = points[::-1]
    box = _search_box(points, shape, _leash_reach(params) + 8.0)
    if gradient is not None:
        gradient = np.asarray(gradient)
        if gradient.shape != (3,) + tuple(shape):
            raise WorkbenchError(f"gradient must have shape (3, {shape[0]}, {shape[1]}), got {gradient.shape}")
        edge_field = EdgeField.from_gradient(gradient, _grey(image, params, box), box, params.transverse_weight, params.smoothing)
    else:
        # the margin keeps the smoothing and the Sobel stencil free of crop-border effects
        margin_box = _grow(box, int(np.ceil(3 * params.smoothing)) + 2, shape)
        edge_field = EdgeField.from_image(_grey(image, params, margin_box), box, margin_box, params.smoothing, shape)
    edge_field.add_polygon(points, fill=params.region_tolerance > 0)
    return _evolve(points, edge_field, _neighbour_trees(neighbours), params, shape)


def _grey(image: np.ndarray, params: SnakeParameters, box) -> np.ndarray:
    """The grey level of the ``box`` crop (colour is converted only where the snake looks)."""
    (r0, r1), (c0, c1) = box
    crop = image[r0:r1, c0:c1]
    if crop.ndim == 2:
        return crop
    from workbench.preprocess import grey_image

    return grey_image(crop, channel=params.channel, colour=params.colour)


def _leash_reach(params: SnakeParameters) -> float:
    """How far (px) a point may stray from the user's polygon."""
    return params.capture_range + 2.0


def _neighbour_trees(neighbours):
    from scipy.spatial import cKDTree

    trees = []
    for contour in neighbours or ():
        contour = np.asarray(contour, dtype=float)
        if contour.ndim == 2 and len(contour) >= 3 and np.isfinite(contour).all():
            dense = resample_closed(contour, spacing=0.5)
            trees.append((cKDTree(dense), dense))
    return trees


def outward_normals(points: np.ndarray) -> np.ndarray:
    """Unit normals of a closed ``(row, col)`` polygon with positive :func:`signed_area`,
    pointing outwards."""
    tangent = np.empty_like(points)  # central differences, cyclic (np.roll costs more)
    tangent[1:-1] = points[2:] - points[:-2]
    tangent[0] = points[1] - points[-1]
    tangent[-1] = points[0] - points[-2]
    normal = tangent[:, ::-1] * np.array([1.0, -1.0])
    normal /= np.maximum(np.hypot(normal[:, :1], normal[:, 1:]), 1e-12)
    return normal


def _quantile(values: np.ndarray, q: float) -> float:
    """The ``q`` quantile by selection (no interpolation): ``np.percentile`` costs ten times
    more and is called twice per iteration."""
    k = int(q * (len(values) - 1))
    return float(np.partition(values, k)[k])


def _smooth_along_contour(profiles: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian average (``sigma`` points, cyclic) of the profiles of neighbouring points: the
    noise along the edge averages out without blurring across it."""
    import cv2

    half = min(int(np.ceil(3 * sigma)), len(profiles) // 2)
    if sigma <= 0 or half < 1:
        return profiles
    weights = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
    weights = (weights / weights.sum()).astype(profiles.dtype)
    padded = np.concatenate([profiles[-half:], profiles, profiles[:half]])
    depth = cv2.CV_64F if profiles.dtype == np.float64 else cv2.CV_32F
    smoothed = cv2.sepFilter2D(padded, depth, np.ones(1, weights.dtype), weights, borderType=cv2.BORDER_REPLICATE)
    return smoothed[half:-half]


@dataclass(frozen=True)
class _Window:
    """Samples along a normal: offsets ``t`` (px), the prior preference of each as an edge
    candidate (0 for samples taken only for the region test) and the index of ``t = 0``."""

    offsets: np.ndarray
    prior: np.ndarray
    centre: int


def _window(half_width: float, params: SnakeParameters, lead: int) -> _Window:
    """Candidates within ``half_width`` px, plus ``lead`` samples further inside."""
    half = int(np.ceil(half_width / _SEARCH_STEP))
    offsets = (np.arange(-half - lead, half + 1) * _SEARCH_STEP).astype(np.float32)
    prior = (1.0 - params.search_decay * np.abs(offsets) / params.capture_range).astype(np.float32)
    prior[:lead] = 0.0
    return _Window(offsets, prior, half + lead)


class _Search:
    """The sampling window along the normals and the profile scoring of one fit.  (A narrower
    window once the contour has nearly settled saves samples, but on the real CT some skin
    points then keep an inner edge they leave later for the skin, so the window stays whole.)"""

    def __init__(self, params: SnakeParameters):
        self.polarity = params.polarity
        self.reach = _leash_reach(params)
        self.region_tolerance = params.region_tolerance
        self.inset = max(1, int(round(params.region_inset / _SEARCH_STEP)))  # samples from an edge to "inside" it
        lead = 2 * self.inset if params.region_tolerance > 0 else 0
        self.window = _window(params.capture_range, params, lead)
        self.tangential = params.tangential_smoothing
        self.tissue = None

    def learn_tissue(self, field: EdgeField) -> None:
        """Robust grey level (median, 1.4826 MAD) of the structure: over the user's polygon
        deeper than ``region_inset`` from its outline, where it is the structure even if the
        outline strays into the neighbours (sampling just inside the outline is not)."""
        grey = field.channels[..., _GREY]
        deep = field.inside & (field.channels[..., _DIST] >= self.inset * _SEARCH_STEP)
        values = grey[deep] if np.count_nonzero(deep) >= 20 else grey[field.inside]
        centre = float(np.median(values))
        spread = 1.4826 * float(np.median(np.abs(values - centre)))
        self.tissue = (centre, max(spread, 1e-6))

    def tissue_match(self, grey: np.ndarray) -> np.ndarray:
        """How well grey levels match the structure's, in [0, 1]."""
        centre, spread = self.tissue
        return np.exp(-0.5 * ((grey - centre) / (self.region_tolerance * spread)) ** 2)

    def best_edges(self, field: EdgeField, points: np.ndarray, normals: np.ndarray):
        """Signed offset (px along the normal) of the strongest edge and its strength per point,
        and the field's samples ``(N, 5)`` at the points themselves.

        Candidates further than the leash from the user's polygon do not count.  With
        ``region_tolerance`` > 0 an edge only counts where the structure's own tissue lies
        ``region_inset`` px inside it and the grey level leaves that tissue across it (see
        :meth:`_region_gate`); a point without any candidate gets strength 0."""
        window = self.window
        t = window.offsets
        start = np.subtract(points, field.offset, dtype=np.float32)
        direction = normals.astype(np.float32)
        rows = direction[:, :1] * t
        rows += start[:, :1]
        cols = direction[:, 1:] * t
        cols += start[:, 1:]
        samples = field.sample_local(rows, cols)
        along = samples[..., _GY] * direction[:, :1]
        along += samples[..., _GX] * direction[:, 1:]
        score = _contrast(along, self.polarity)
        if field.transverse is not None:
            score = np.hypot(score, field.sample_transverse(rows, cols))
        score = _smooth_along_contour(score, self.tangential)
        preference = score * window.prior
        preference *= samples[..., _DIST] <= self.reach  # the leash rules out the rest
        if self.region_tolerance > 0 and self.tissue is not None:
            preference *= self._region_gate(samples[..., _GREY], along)
        best = np.argmax(preference, axis=1)
        rows = np.arange(0, preference.size, len(t))
        found = preference.ravel()[rows + best] > 0
        best = np.minimum(np.maximum(best, 1), len(t) - 2)
        offset, strength = _refine_peak(score, rows + best, t[best])
        offset *= found
        strength *= found
        return offset, strength, samples[:, window.centre]

    def _region_gate(self, grey: np.ndarray, along: np.ndarray) -> np.ndarray:
        """Weight in [0, 1] of each candidate edge for a structure of known grey level.

        ``region_inset`` and twice that px inside the edge the grey level must match the
        structure's (far enough in that the blur of a strong edge such as cortical bone does not
        bias the test, and at two depths so that a thin layer of similar grey -- skin beyond
        the fat around a muscle on CT -- does not pass for the structure);
        and across the edge the profile must leave that level -- the side the gradient points
        to is brighter than the structure for an edge towards brighter tissue, darker for one
        towards darker tissue.  The second test rejects the far flank of a thin septum between
        two structures of the same tissue, whose inside is the septum, not the structure."""
        centre, spread = self.tissue
        k = self.inset
        match = self.tissue_match(_smooth_along_contour(grey, self.tangential))
        gate = np.zeros_like(grey)  # the window's lead (the first 2k samples): never candidates
        np.multiply(match[:, k:-k], match[:, : -2 * k], out=gate[:, 2 * k :])
        leaving = np.sign(along)
        leaving *= grey - centre
        leaving *= 1.0 / spread
        gate *= np.minimum(np.maximum(leaving, 0.0, out=leaving), 1.0, out=leaving)
        return gate


def _contrast(along: np.ndarray, polarity: str) -> np.ndarray:
    """Edge contrast from the gradient along the outward normal, with the preset's polarity."""
    if polarity == "bright_inside":
        return np.maximum(-along, 0.0)
    if polarity == "dark_inside":
        return np.maximum(along, 0.0)
    return np.abs(along)


def _refine_peak(score: np.ndarray, index: np.ndarray, t: np.ndarray):
    """Sub-pixel offset and height of the chosen samples (flat ``index`` into ``score``, at
    offsets ``t``) by a parabola through them and their two neighbours."""
    flat = score.ravel()
    left, centre, right = flat[index - 1], flat[index], flat[index + 1]
    curvature = left - 2.0 * centre + right
    peaked = curvature < 0
    shift = np.where(peaked, 0.5 * (left - right) / np.where(peaked, curvature, -1.0), 0.0)
    np.minimum(np.maximum(shift, -0.5, out=shift), 0.5, out=shift)  # (np.clip's wrapper costs more)
    offset = t + shift * _SEARCH_STEP
    strength = centre - 0.25 * (left - right) * shift
    return offset.astype(float), np.maximum(strength, 0.0).astype(float)


def _evolve(points, field: EdgeField, neighbour_trees, params: SnakeParameters, shape) -> SnakeFit:
    search = _Search(params)
    # the drawn polygon's corners rounded off: moving inwards from a sharp convex corner, the
    # points' normals cross and the contour folds into loops
    x = _smooth_along_contour(resample_closed(points, spacing=params.point_spacing), _CORNER_ROUNDING)
    reach = _leash_reach(params)
    if params.region_tolerance > 0:
        search.learn_tissue(field)
    # tau = speed / edge_gain: with speed 1 a point on a confident edge covers in one step the
    # whole way to the equilibrium of edge and internal forces for the current targets; the
    # equilibrium itself (K x = F) does not depend on tau, only the number of steps does
    tau = params.speed / params.edge_gain
    limits = np.array([shape[0] - 1, shape[1] - 1], dtype=float)
    gain = np.ones(len(x))
    last_step = np.zeros_like(x)
    settled = 0
    converged = False
    iteration = 0
    strength = weight = np.zeros(len(x))
    for iteration in range(1, params.max_iterations + 1):
        normals = outward_normals(x)
        offset, strength, here = search.best_edges(field, x, normals)
        weight = _confidence(strength)
        push = _external_step(x, normals, offset, weight, here, search, neighbour_trees, params, tau)
        push *= gain[:, None]
        push += x
        moved = _solver(len(x), params.elasticity, params.rigidity, tau).solve(push)
        np.minimum(np.maximum(moved, 0.0, out=moved), limits, out=moved)
        step = moved - x
        # oscillation guard: a point whose step reverses is damped, a steady one recovers
        gain = np.where(np.einsum("ij,ij->i", step, last_step) < 0, 0.5 * gain, 1.25 * gain)
        np.minimum(np.maximum(gain, 0.05, out=gain), 1.0, out=gain)
        last_step = step
        x = moved
        # converged when the targets stop moving: with full steps the points follow them
        settled = settled + 1 if _quantile(np.abs(step).max(axis=1), 0.95) < params.tolerance else 0
        if settled >= 2:
            converged = True
            break
        x = _unfold(x)  # a few points moved: their last steps still belong to them
        tidy = _respace(_repair(x) if iteration % 10 == 0 else x, params.point_spacing)
        if tidy is not x:  # cut or resampled: the last steps no longer belong to these points
            settled = 0
            gain = np.ones(len(tidy))
            last_step = np.zeros_like(tidy)
        x = tidy
    x = _repair(field.hold(x, reach))
    energy = _energy(x, strength, params)
    return SnakeFit(x, iteration, converged, energy, strength, weight < 0.3)


def _external_step(x, normals, offset, weight, here, search: _Search, neighbour_trees, params: SnakeParameters, tau: float):
    """``tau F`` for one step, at most ``capture_range / 2`` px per point.

    The edge pulls each point towards its edge in proportion to the edge's confidence; where
    the edge is weak the balloon, region competition and neighbour springs take over (the
    drifting forces stop at the leash)."""
    free = 1.0 - weight
    edge = params.speed * weight  # = tau * edge_gain * weight: fraction of the way to the edge
    spring = tau * params.neighbour_weight * free if neighbour_trees else 0.0
    # two springs towards two targets: fractions adding up to at most 1 move each point to a
    # weighted mean of its targets, never past them (the equilibrium does not change)
    excess = np.maximum(edge + spring, 1.0)
    along = edge / excess * offset
    drift = params.balloon * free
    if search.tissue is not None and params.region_speed:
        # region competition: grow over the structure's own tissue, retreat from anything else
        drift = drift + params.region_speed * free * (2.0 * search.tissue_match(here[:, _GREY]) - 1.0)
    if params.balloon or params.region_speed:
        along = along + tau * drift * (here[:, _DIST] <= search.reach)
    if neighbour_trees and params.neighbour_weight:
        # across the contour only, like the edge: along it the nearest neighbour points would
        # only bunch the points (and every resampling restarts the oscillation guard)
        across = np.einsum("ij,ij->i", _neighbour_pull(x, neighbour_trees, params), normals)
        along = along + spring / excess * across
    push = along[:, None] * normals
    length = np.hypot(push[:, :1], push[:, 1:])
    push *= np.minimum(1.0, params.capture_range / 2.0 / np.maximum(length, 1e-12))
    return push


def _edges(x: np.ndarray) -> np.ndarray:
    """``x[i + 1] - x[i]``, cyclic."""
    edges = np.empty_like(x)
    np.subtract(x[1:], x[:-1], out=edges[:-1])
    np.subtract(x[0], x[-1], out=edges[-1])
    return edges


def _unfold(x: np.ndarray) -> np.ndarray:
    """Points where the contour turns back on itself (a loop starting: consecutive edges point
    in opposite directions) moved to the midpoint of their neighbours -- an O(N) step run every
    iteration; the full crossing search (:func:`_repair`) runs every ten."""
    edges = _edges(x)
    following = np.empty_like(edges)
    following[:-1] = edges[1:]
    following[-1] = edges[0]
    cusps = np.flatnonzero(np.einsum("ij,ij->i", edges, following) < 0) + 1  # point between the two
    if not len(cusps):
        return x
    n = len(x)
    x = x.copy()
    x[cusps % n] = 0.5 * (x[cusps - 1] + x[(cusps + 1) % n])
    return x


def _respace(x: np.ndarray, spacing: float) -> np.ndarray:
    """``x`` redistributed uniformly in arc length if its spacing became uneven (points bunch
    and then fight the edge force), with as many points as before while the mean spacing stays
    within 25 % of ``spacing`` (the factored system stays valid), else ``x`` itself."""
    gaps = _edges(x)
    gaps = np.hypot(gaps[:, 0], gaps[:, 1])
    mean = gaps.mean()
    if abs(mean - spacing) > 0.25 * spacing:
        return resample_closed(x, spacing=spacing)
    if gaps.max() > 1.5 * mean or gaps.min() < 0.5 * mean:
        return resample_closed(x, count=len(x))
    return x


@functools.lru_cache(maxsize=64)
def _solver(n: int, alpha: float, beta: float, tau: float) -> CyclicPentadiagonalSolver:
    """Factored systems shared by all fits (contours of one preset have similar lengths, and
    resampling changes a contour's length back and forth)."""
    return CyclicPentadiagonalSolver(n, alpha, beta, tau)


def _confidence(strength: np.ndarray) -> np.ndarray:
    """Edge confidence in [0, 1]: full where the edge is at least half the contour's typical
    strong edge (75th percentile)."""
    reference = 0.5 * _quantile(strength, 0.75)
    if reference <= 0:
        return np.zeros_like(strength)
    return np.minimum(strength / reference, 1.0)  # strength >= 0


def _neighbour_pull(x: np.ndarray, trees, params: SnakeParameters) -> np.ndarray:
    total = np.zeros_like(x)
    count = np.zeros((len(x), 1))
    for tree, dense in trees:
        distance, index = tree.query(x, distance_upper_bound=params.capture_range)
        near = np.isfinite(distance)
        total[near] += dense[index[near]] - x[near]
        count[near] += 1
    return np.where(count > 0, total / np.maximum(count, 1), 0.0)


def _repair(x: np.ndarray) -> np.ndarray:
    """Cut off the loops formed where the contour crosses itself, keeping the larger part."""
    for _ in range(8):
        crossings = self_intersections(x)
        if not len(crossings):
            return x
        i, j = crossings[0]
        inner = x[i + 1 : j + 1]
        outer = np.vstack([x[: i + 1], x[j + 1 :]])
        x = outer if len(outer) >= len(inner) and len(outer) >= 5 else inner
    return x


def _energy(x: np.ndarray, strength: np.ndarray, params: SnakeParameters) -> float:
    first = np.roll(x, -1, axis=0) - x
    second = np.roll(x, -1, axis=0) - 2 * x + np.roll(x, 1, axis=0)
    internal = params.elasticity * (first**2).sum() + params.rigidity * (second**2).sum()
    external = strength.sum() if len(strength) == len(x) else 0.0
    return float((internal - external) / max(len(x), 1))
