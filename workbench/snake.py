"""Discrete snakes: fit an anatomist's rough closed polygon to the real boundary of a slice.

Written by hand because no library offers this model: ``skimage.segmentation.active_contour``
inverts a dense N x N matrix, follows the gradient of a smoothed image (no search for the
maximum-contrast point, no polarity, no 3-D gradient, no neighbour slices) and is slow.

The model (Kass et al. 1987, discrete form, as in the CHARM labelling tool):

* the polygon is resampled to uniform arc length (``point_spacing`` px);
* each step searches, along every point's outward normal within ``capture_range``, the point of
  maximum contrast: the 3-D Sobel gradient is sampled with bilinear interpolation, projected on
  the normal with the preset's polarity, combined with the (weighted) through-slice component,
  and the peak is refined to sub-pixel precision by a parabola;
* the external force pulls each point towards its peak in proportion to the local edge
  strength; where the edge is weak, the fitted contours of neighbouring slices pull softly
  (spring) and the optional balloon inflates;
* the semi-implicit step ``(I + tau K) x_new = x + tau F`` with the cyclic pentadiagonal
  elasticity/rigidity matrix ``K`` is solved in O(N): banded Cholesky of the non-cyclic part
  (factored once) plus a rank-4 Woodbury correction for the wrap-around;
* an oscillation guard halves the step when the motion stops shrinking, loops formed by
  self-intersection are cut off, and the fit stops when no point moves more than
  ``tolerance`` px.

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
_SEARCH_STEP = 0.5  # px between samples along a normal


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
    neighbour_weight: float = 0.3
    point_spacing: float = 1.0
    max_iterations: int = 200
    tolerance: float = 0.01
    description: str = ""

    def __post_init__(self):
        if self.polarity not in POLARITIES:
            raise WorkbenchError(f"polarity must be one of {', '.join(POLARITIES)}, got {self.polarity!r}")
        for name in ("smoothing", "elasticity", "rigidity", "transverse_weight", "neighbour_weight"):
            if getattr(self, name) < 0:
                raise WorkbenchError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("speed", "edge_gain", "capture_range", "point_spacing", "tolerance"):
            if getattr(self, name) <= 0:
                raise WorkbenchError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.max_iterations < 1:
            raise WorkbenchError(f"max_iterations must be >= 1, got {self.max_iterations}")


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
        from scipy.linalg import cho_solve_banded, cholesky_banded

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
        self._solve_banded = cho_solve_banded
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
        y = self._solve_banded((self._factor, False), rhs, check_finite=False)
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
@dataclass
class EdgeField:
    """In-plane and weighted through-plane gradient of a slice region plus its grey level,
    ``(h, w, 4)`` float32 channels ``(d/drow, d/dcol, w * d/dz, grey)``, with the region's
    offset in the slice."""

    channels: np.ndarray
    offset: tuple[int, int]
    shape: tuple[int, int]

    @classmethod
    def from_gradient(cls, gradient: np.ndarray, grey: np.ndarray, box, transverse_weight: float, smoothing: float) -> "EdgeField":
        import cv2

        (r0, r1), (c0, c1) = box
        crop = gradient[:, r0:r1, c0:c1]
        channels = np.empty(crop.shape[1:] + (4,), dtype=np.float32)
        channels[..., 0] = crop[1]
        channels[..., 1] = crop[2]
        channels[..., 2] = crop[0] * np.float32(transverse_weight)
        region = np.ascontiguousarray(grey[r0:r1, c0:c1], dtype=np.float32)
        if smoothing > 0:  # the grey level is compared with the structure's: denoise it like the gradient
            region = cv2.GaussianBlur(region, (0, 0), smoothing, borderType=cv2.BORDER_REPLICATE)
        channels[..., 3] = region
        return cls(channels, (r0, c0), gradient.shape[1:])

    @classmethod
    def from_image(cls, grey: np.ndarray, box, smoothing: float) -> "EdgeField":
        import cv2

        from workbench.gradient import sobel3d

        (r0, r1), (c0, c1) = box
        margin = int(np.ceil(3 * smoothing)) + 2
        rows, cols = grey.shape
        p0, p1 = max(r0 - margin, 0), min(r1 + margin, rows)
        q0, q1 = max(c0 - margin, 0), min(c1 + margin, cols)
        crop = np.ascontiguousarray(grey[p0:p1, q0:q1], dtype=np.float32)
        if smoothing > 0:
            crop = cv2.GaussianBlur(crop, (0, 0), smoothing, borderType=cv2.BORDER_REPLICATE)
        gradient = sobel3d(crop[None])[:, 0]
        (a0, a1), (b0, b1) = (r0 - p0, r1 - p0), (c0 - q0, c1 - q0)
        channels = np.zeros((a1 - a0, b1 - b0, 4), dtype=np.float32)
        channels[..., 0] = gradient[1, a0:a1, b0:b1]
        channels[..., 1] = gradient[2, a0:a1, b0:b1]
        channels[..., 3] = crop[a0:a1, b0:b1]
        return cls(channels, (r0, c0), (rows, cols))

    def sample(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Bilinear samples ``(..., 4)`` at slice coordinates (replicated beyond the region)."""
        import cv2

        map_rows = (rows - self.offset[0]).astype(np.float32)
        map_cols = (cols - self.offset[1]).astype(np.float32)
        return cv2.remap(
            self.channels, map_cols, map_rows, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )


def _search_box(points: np.ndarray, shape, reach: float):
    low = np.floor(points.min(axis=0) - reach).astype(int)
    high = np.ceil(points.max(axis=0) + reach).astype(int) + 1
    low = np.maximum(low, 0)
    high = np.minimum(high, shape)
    return (int(low[0]), int(high[0])), (int(low[1]), int(high[1]))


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
    reach = params.capture_range + 2.0
    box = _search_box(points, shape, reach + 8.0)
    if gradient is not None:
        gradient = np.asarray(gradient)
        if gradient.shape != (3,) + tuple(shape):
            raise WorkbenchError(f"gradient must have shape (3, {shape[0]}, {shape[1]}), got {gradient.shape}")
        edge_field = EdgeField.from_gradient(gradient, _grey(image, params), box, params.transverse_weight, params.smoothing)
    else:
        edge_field = EdgeField.from_image(_grey(image, params), box, params.smoothing)
    neighbour_trees = _neighbour_trees(neighbours)
    return _evolve(points, edge_field, neighbour_trees, params, shape)


def _grey(image: np.ndarray, params: SnakeParameters) -> np.ndarray:
    if image.ndim == 2:
        return image
    from workbench.preprocess import grey_image

    return grey_image(image, channel=params.channel, colour=params.colour)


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
    tangent = np.roll(points, -1, axis=0) - np.roll(points, 1, axis=0)
    normal = np.column_stack([tangent[:, 1], -tangent[:, 0]])
    length = np.linalg.norm(normal, axis=1, keepdims=True)
    return normal / np.maximum(length, 1e-12)


class _Search:
    """Sampling offsets along the normals and the profile scoring of one fit."""

    def __init__(self, params: SnakeParameters):
        half = int(np.ceil(params.capture_range / _SEARCH_STEP))
        self.offsets = (np.arange(-half, half + 1) * _SEARCH_STEP).astype(np.float32)
        self.penalty = (1.0 - params.search_decay * np.abs(self.offsets) / params.capture_range).astype(np.float32)
        self.polarity = params.polarity
        self.region_tolerance = params.region_tolerance
        self.inner = int(round(1.5 / _SEARCH_STEP))  # samples from an edge to "just inside" it
        self.tissue = None

    def learn_tissue(self, field: EdgeField, points: np.ndarray, normals: np.ndarray) -> None:
        """Robust grey level (median, MAD) of the structure, sampled 2 px inside the contour."""
        inside = points - 2.0 * normals
        grey = field.sample(inside[:, :1], inside[:, 1:])[..., 3].ravel()
        centre = float(np.median(grey))
        spread = 1.4826 * float(np.median(np.abs(grey - centre)))
        self.tissue = (centre, max(spread, 1e-6))

    def best_edges(self, field: EdgeField, points: np.ndarray, normals: np.ndarray):
        """Signed offset (px along the normal) of the strongest edge and its strength, per point.

        With ``region_tolerance`` > 0, an edge only counts if the grey level just inside it
        matches the structure's own (within that many robust standard deviations), so a muscle
        contour is not captured by the skin or the air boundary beyond the fat."""
        t = self.offsets
        rows = points[:, :1] + normals[:, :1] * t
        cols = points[:, 1:] + normals[:, 1:] * t
        samples = field.sample(rows, cols)
        along = samples[..., 0] * normals[:, :1].astype(np.float32) + samples[..., 1] * normals[:, 1:].astype(np.float32)
        if self.polarity == "bright_inside":
            contrast = np.maximum(-along, 0.0)
        elif self.polarity == "dark_inside":
            contrast = np.maximum(along, 0.0)
        else:
            contrast = np.abs(along)
        score = np.sqrt(contrast * contrast + samples[..., 2] * samples[..., 2])
        preference = score * self.penalty
        if self.region_tolerance > 0 and self.tissue is not None:
            grey = samples[..., 3]
            inner = np.concatenate([np.repeat(grey[:, :1], self.inner, axis=1), grey[:, : -self.inner]], axis=1)
            centre, spread = self.tissue
            preference = preference * np.exp(-0.5 * ((inner - centre) / (self.region_tolerance * spread)) ** 2)
        best = np.argmax(preference, axis=1)
        self.tissue_here = None
        if self.region_tolerance > 0 and self.tissue is not None:
            centre, spread = self.tissue
            here = samples[:, len(t) // 2, 3]
            self.tissue_here = np.exp(-0.5 * ((here - centre) / (self.region_tolerance * spread)) ** 2)
        best = np.clip(best, 1, len(t) - 2)
        index = np.arange(len(points))
        left, centre, right = score[index, best - 1], score[index, best], score[index, best + 1]
        curvature = left - 2.0 * centre + right
        shift = np.where(curvature < 0, 0.5 * (left - right) / np.where(curvature < 0, curvature, -1.0), 0.0)
        shift = np.clip(shift, -0.5, 0.5)
        offset = t[best] + shift * _SEARCH_STEP
        strength = centre - 0.25 * (left - right) * shift
        return offset.astype(float), np.maximum(strength, 0.0).astype(float)


def _evolve(points, field: EdgeField, neighbour_trees, params: SnakeParameters, shape) -> SnakeFit:
    search = _Search(params)
    x = resample_closed(points, spacing=params.point_spacing)
    leash = _Leash(points, params.capture_range + 2.0)
    if params.region_tolerance > 0:
        search.learn_tissue(field, x, outward_normals(x))
    tau = params.speed
    solver = CyclicPentadiagonalSolver(len(x), params.elasticity, params.rigidity, tau)
    limits = np.array([shape[0] - 1, shape[1] - 1], dtype=float)
    gain = np.ones(len(x))
    last_step = np.zeros_like(x)
    settled = 0
    converged = False
    iteration = 0
    strength = np.zeros(len(x))
    weight = np.zeros(len(x))
    for iteration in range(1, params.max_iterations + 1):
        normals = outward_normals(x)
        offset, strength = search.best_edges(field, x, normals)
        weight = _confidence(strength)
        force = (params.edge_gain * weight * offset)[:, None] * normals
        if params.balloon:
            force += (params.balloon * (1.0 - weight))[:, None] * normals
        if search.tissue_here is not None and params.region_speed:
            # region competition where no edge holds the point: grow over the structure's own
            # tissue, retreat from anything else
            force += (params.region_speed * (1.0 - weight) * (2.0 * search.tissue_here - 1.0))[:, None] * normals
        if neighbour_trees and params.neighbour_weight:
            force += _neighbour_pull(x, neighbour_trees, params) * (params.neighbour_weight * (1.0 - weight))[:, None]
        length = np.linalg.norm(force, axis=1, keepdims=True)
        force *= np.minimum(1.0, params.capture_range / 2.0 / np.maximum(length, 1e-12)) * gain[:, None]
        moved = leash.hold(np.clip(solver.solve(x + tau * force), 0.0, limits))
        step = moved - x
        # oscillation guard: a point whose step reverses is damped, a steady one recovers
        reversed_ = np.einsum("ij,ij->i", step, last_step) < 0
        gain = np.where(reversed_, np.maximum(gain * 0.5, 0.05), np.minimum(gain * 1.25, 1.0))
        last_step = step
        x = moved
        motion = float(np.percentile(np.abs(step).max(axis=1), 95))
        settled = settled + 1 if motion < params.tolerance else 0
        if settled >= 2:
            converged = True
            break
        if iteration % 10 == 0:
            count = len(x)
            x = _repair(x)
            spacing = np.linalg.norm(np.roll(x, -1, axis=0) - x, axis=1)
            if spacing.max() > 1.5 * params.point_spacing or spacing.min() < 0.5 * params.point_spacing:
                x = resample_closed(x, spacing=params.point_spacing)
            if len(x) != count:
                solver = CyclicPentadiagonalSolver(len(x), params.elasticity, params.rigidity, tau)
                gain = np.ones(len(x))
                last_step = np.zeros_like(x)
    x = _repair(x)
    energy = _energy(x, strength, params)
    return SnakeFit(x, iteration, converged, energy, strength, weight < 0.3)


class _Leash:
    """Keeps every point within ``reach`` px of the user's polygon: the polygon says where the
    structure is, so a point drifting further has been captured by something else."""

    def __init__(self, polygon: np.ndarray, reach: float):
        from scipy.spatial import cKDTree

        self.anchor = resample_closed(polygon, spacing=0.5)
        self.tree = cKDTree(self.anchor)
        self.reach = reach

    def hold(self, x: np.ndarray) -> np.ndarray:
        distance, index = self.tree.query(x)
        over = distance > self.reach
        if over.any():
            base = self.anchor[index[over]]
            x = x.copy()
            x[over] = base + (x[over] - base) * (self.reach / distance[over])[:, None]
        return x


def _confidence(strength: np.ndarray) -> np.ndarray:
    """Edge confidence in [0, 1]: full where the edge is at least half the contour's typical
    strong edge (75th percentile)."""
    reference = 0.5 * np.percentile(strength, 75)
    if reference <= 0:
        return np.zeros_like(strength)
    return np.clip(strength / reference, 0.0, 1.0)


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
