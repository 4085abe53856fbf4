"""Discrete snakes: fit an anatomist's rough closed polygon to the real boundary of a slice.

Written by hand because no library offers this model: ``skimage.segmentation.active_contour``
inverts a dense N x N matrix, follows the gradient of a smoothed image (no search for the
maximum-contrast point, no polarity, no 3-D gradient, no neighbour slices) and is slow.  The
pieces that libraries do well are theirs: OpenCV smooths, rasterises the polygon and computes its
distance field, :func:`workbench.segmentation.gradient.sobel3d` differentiates volumes, LAPACK factors the banded
system.  The per-step work on the points -- sampling the profiles bilinearly (with
``cv2.remap``'s own arithmetic, so its values), scoring them, the step targets, the banded
sweeps, settling and tidying -- is compiled by numba in :mod:`workbench.segmentation._snake_kernels`,
one call for the edge search and one for the step (as numpy and OpenCV calls, their overhead
was most of a fit's time).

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
* candidates are classified by anatomy, not only scored (``edge_rule``, ``side_offset``,
  ``edge_significance``): the grey levels on both sides of a candidate must have the declared
  polarity with a contrast of ``edge_significance`` robust SDs of the region's noise, and the
  preset's order rule picks the boundary among those left -- ``outermost`` (skin: the
  outermost edge whose outside is the background and whose inside the body), ``cortex``
  (bone: the outer surface of the bright band, whichever side of it the rough vertex fell
  on; in its place a deeper surface whose outside is the exterior -- connected to the far
  surroundings, not a marrow cavity -- and whose band is another connected band than the
  strongest's, since other bright bands, such as the skin over a subcutaneous bone, lie
  outside a bone); both prefer the outermost (deeper) candidate only if its contrast is at
  least ``outer_share`` of the best one's.  The statistics
  (background, body, band and surroundings levels, noise, the exterior) are learnt from the
  bands inside and outside the rough polygon.  A point with no acceptable candidate gets no
  edge force and follows its neighbours;
* colour slices are reduced to grey per preset and modality: ``channel = auto`` (the
  cryosection presets) is the Fisher discriminant of CIE L*a*b* colours just inside vs just
  outside the rough polygon (:func:`colour_discriminant`; for bone, the cortex's colours
  against the surroundings), which separates white cortex from yellow fat of equal
  luminance;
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
* an oscillation guard halves the step of a point whose step reverses (kept through
  respacing late in a fit), cusps are smoothed out every step; in the first ten steps loops
  formed by self-intersection (a loosely drawn polygon's spikes collapsing) are cut off at
  once, after that a step may not create one (the points around a crossing stay where they
  were); the spacing is evened out when it drifts, and the fit stops when 95 % of the points
  move less than ``tolerance`` px in two consecutive steps;
* never worse than the polygon: no point ends further from the rough polygon than the leash
  (``capture_range + 2`` px, ``max_excursion`` px, ``max_excursion_mm`` with a known pixel
  size); each point's confidence is the evidence of a significant, accepted edge at the
  point itself, and a fit with more than ``failed_fraction`` weak points returns the rough
  polygon with the verdict ``failed: kept the rough polygon`` (``partly weak`` above
  ``partly_weak_fraction``, else ``fitted``).

Coordinates are ``(row, col)`` pixels of the slice (pixel centres at integers).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import threading
import tomllib
from dataclasses import dataclass, field
from importlib import resources

import numpy as np

from workbench.contours import box_around, perimeter, resample_closed, self_intersections, signed_area
from workbench.errors import WorkbenchError, plain
from workbench.segmentation.septum import SeptumFilter

# The compiled kernels (workbench.segmentation._snake_kernels) are imported inside the functions
# that use them, so that numba loads with the first fit rather than with this module, and as
# ``import workbench.segmentation._snake_kernels as kernels``: a look-up in sys.modules, where
# ``from workbench.segmentation import _snake_kernels`` goes through importlib's fromlist
# handling (microseconds, and the hot functions run several times per step).

POLARITIES = ("bright_inside", "dark_inside", "any")
#: how the rough polygon's vertices are joined: chords, or a closed spline through them
POLYGON_CURVES = ("straight", "spline")
#: which candidate along a normal is the boundary (:func:`workbench.segmentation._snake_kernels.best_edges`)
EDGE_RULES = ("strongest", "outermost", "cortex")
_RULE_CODES = {"strongest": 0, "outermost": 1, "cortex": 2}
#: imaging modalities a preset can be specialised for; colour volumes are cryosections
MODALITIES = ("ct", "cryosection")
#: per-contour verdicts of :class:`SnakeFit`
VERDICTS = ("fitted", "partly weak", "failed: kept the rough polygon")
_SEARCH_STEP = 1.0  # px between samples along a normal
_CORNER_ROUNDING = 2.0  # points, Gaussian sigma along the user's polygon before the fit
_EVIDENCE_SIGNIFICANCE = 4.0  # robust noise SDs of contrast for an edge to count as evidence
_FREE_STEPS = 10  # steps in which loops may form (and are cut off at once) before none may
#: the pixel size (mm) the built-in presets were tuned at (the phantom's CT)
REFERENCE_PIXEL_MM = 0.5
#: preset keys that are lengths (or lengths per unit time): in mm, converted to pixels with the
#: slice's pixel size by :meth:`SnakeParameters.in_pixels`
LENGTH_KEYS = ("smoothing", "capture_range", "region_inset", "side_offset", "point_spacing", "tolerance",
               "max_excursion", "balloon", "region_speed", "septum_length", "septum_offset", "band_model_width")
_R = REFERENCE_PIXEL_MM


# ----------------------------------------------------------------------------------------------
# presets
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SnakeParameters:
    """All parameters of a fit; see ``workbench/data/presets.toml`` for their meaning.

    Lengths (:data:`LENGTH_KEYS`) are in mm; :meth:`in_pixels` converts them for a slice's
    pixel size (a fit does so itself, given ``spacing``).  ``reference_pixel_mm`` is the pixel
    size below which they are physical: on a finer image every length covers as many mm (and
    so more pixels), on a coarser one it keeps the pixels it has at ``reference_pixel_mm`` --
    a search or a smoothing cannot shrink below what the pixel grid resolves, and a polygon
    drawn on a coarse image is as loose in pixels as on a fine one."""

    smoothing: float = 1.0 * _R
    elasticity: float = 0.05
    rigidity: float = 0.02
    speed: float = 1.0
    edge_gain: float = 0.6
    polarity: str = "any"
    channel: str = "luminance"
    colour: tuple[float, float, float] | None = None
    transverse_weight: float = 0.0
    capture_range: float = 8.0 * _R
    search_decay: float = 0.3
    balloon: float = 0.0
    region_tolerance: float = 0.0
    region_speed: float = 0.0
    region_inset: float = 1.5 * _R
    tangential_smoothing: float = 0.0
    neighbour_weight: float = 0.3
    point_spacing: float = 1.0 * _R
    max_iterations: int = 200
    tolerance: float = 0.01 * _R
    # anatomical edge choice (workbench.segmentation._snake_kernels.best_edges): which candidate is the
    # boundary, how far either side of it the grey levels are compared, and how significant
    # (in SDs of the noise of that comparison) the contrast must be
    # a name of EDGE_RULES or its number (1, 2, 3), stored as the number: editors that build
    # a widget per field (the GUI's parameter panel) know numbers, not this choice
    edge_rule: int = 1
    # "spline": the rough polygon is the closed curve through its vertices (as 3D Slicer's
    # closed curves), not its chords -- a skin outline of a dozen clicks cuts 7-13 px into a
    # convex body between them, beyond the leash of the true edge
    polygon_curve: str = "straight"
    side_offset: float = 0.0
    edge_significance: float = 0.0
    outer_share: float = 0.3
    # cortex: the fraction of the way from the surroundings' grey level to the band's at which
    # a pixel is the band (the candidates' inside, the band's components); the exterior stays
    # beyond the midpoint
    band_level: float = 0.5
    # cortex: bands up to this wide (mm; 0 = off) have their outer surface placed by a model
    # of the blurred band, not at the gradient maximum, which a thin band's blur pushes out
    band_model_width: float = 0.0
    # never worse than the polygon: how far (px and mm; 0 = no bound beyond the leash) a point
    # may end from the rough polygon, and the weak fractions that make a fit "partly weak" or
    # "failed" (then the rough polygon is kept)
    max_excursion: float = 0.0
    max_excursion_mm: float = 0.0
    partly_weak_fraction: float = 0.15
    failed_fraction: float = 0.6
    # the septum filter's settings (workbench.segmentation.septum.SeptumFilter, whose defaults these are);
    # off unless a preset turns it on
    septum_gain: float = 0.0
    septum_polarity: str = SeptumFilter.polarity
    septum_length: float = SeptumFilter.length * _R
    septum_depth: float = SeptumFilter.depth
    septum_offset: float = SeptumFilter.offset * _R
    septum_orientations: int = SeptumFilter.orientations
    septum_foreign: float = SeptumFilter.foreign
    septum_threshold: float = SeptumFilter.threshold
    septum_saturation: float = SeptumFilter.saturation
    septum_sharpness: float = SeptumFilter.sharpness
    reference_pixel_mm: float = REFERENCE_PIXEL_MM
    description: str = ""

    def __post_init__(self):
        if self.polarity not in POLARITIES:
            raise WorkbenchError(f"polarity must be one of {', '.join(POLARITIES)}, got {self.polarity!r}")
        rule = self.edge_rule
        if isinstance(rule, str) and rule in EDGE_RULES:
            object.__setattr__(self, "edge_rule", EDGE_RULES.index(rule) + 1)
        elif isinstance(rule, bool) or not isinstance(rule, (int, np.integer)) or not 1 <= rule <= len(EDGE_RULES):
            raise WorkbenchError(f"edge_rule must be one of {', '.join(EDGE_RULES)} (or 1-{len(EDGE_RULES)}), got {rule!r}")
        else:
            object.__setattr__(self, "edge_rule", int(rule))
        if self.edge_rule_name != "strongest" and (self.polarity == "any" or self.side_offset <= 0):
            raise WorkbenchError(f"edge_rule {self.edge_rule_name!r} needs a polarity and a side_offset > 0")
        if self.polygon_curve not in POLYGON_CURVES:
            raise WorkbenchError(f"polygon_curve must be one of {', '.join(POLYGON_CURVES)}, got {self.polygon_curve!r}")
        for name in ("side_offset", "edge_significance", "max_excursion", "max_excursion_mm", "band_model_width"):
            if getattr(self, name) < 0:
                raise WorkbenchError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0 < self.partly_weak_fraction <= self.failed_fraction <= 1:
            raise WorkbenchError("need 0 < partly_weak_fraction <= failed_fraction <= 1")
        if not 0 < self.outer_share <= 1:
            raise WorkbenchError(f"outer_share must be in (0, 1], got {self.outer_share}")
        if not 0 < self.band_level < 1:
            raise WorkbenchError(f"band_level must be in (0, 1), got {self.band_level}")
        for name in ("smoothing", "elasticity", "rigidity", "transverse_weight", "neighbour_weight", "tangential_smoothing"):
            if getattr(self, name) < 0:
                raise WorkbenchError(f"{name} must be >= 0, got {getattr(self, name)}")
        for name in ("speed", "edge_gain", "capture_range", "point_spacing", "tolerance", "region_inset"):
            if getattr(self, name) <= 0:
                raise WorkbenchError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.reference_pixel_mm > 0:
            raise WorkbenchError(f"reference_pixel_mm must be > 0, got {self.reference_pixel_mm}")
        if self.max_iterations < 1:
            raise WorkbenchError(f"max_iterations must be >= 1, got {self.max_iterations}")
        self.septum_filter()  # checks the septum_* parameters

    @property
    def scale(self) -> float:
        """Pixels of the fitted slice per pixel at ``reference_pixel_mm`` (1 in mm units)."""
        return 1.0

    @property
    def leash_reach(self) -> float:
        """How far a point may stray from the user's polygon (px, of :meth:`in_pixels`'
        parameters): the capture range and 2 reference pixels, or less if ``max_excursion``
        says so (``max_excursion_mm`` needs the pixel size: :func:`_leash_reach`)."""
        reach = self.capture_range + 2.0 * self.scale
        return min(reach, self.max_excursion) if self.max_excursion > 0 else reach

    def in_pixels(self, pixel_mm: float | None = None) -> "PixelParameters":
        """These parameters for a slice of ``pixel_mm`` mm pixels (``None``: unknown, taken as
        ``reference_pixel_mm``): every length of :data:`LENGTH_KEYS` divided by
        ``min(pixel_mm, reference_pixel_mm)``.  The point spacing being a length, a contour
        on an upsampled image has as many points as on the original, its geometry scaled, so
        elasticity and rigidity (per point, relative to the edge force) are unchanged and
        the same preset gives the same contour in mm."""
        return _in_pixels(self, None if pixel_mm is None else float(pixel_mm))

    @property
    def edge_rule_name(self) -> str:
        """The name (:data:`EDGE_RULES`) of ``edge_rule``."""
        return EDGE_RULES[self.edge_rule - 1]

    def septum_filter(self):
        """The :class:`workbench.segmentation.septum.SeptumFilter` of the ``septum_*`` parameters."""
        return SeptumFilter.from_parameters(self)


@dataclass(frozen=True)
class PixelParameters(SnakeParameters):
    """:class:`SnakeParameters` whose lengths are pixels of one slice (:meth:`SnakeParameters.in_pixels`);
    ``pixel_scale`` is that slice's pixels per pixel at ``reference_pixel_mm``."""

    pixel_scale: float = 1.0

    @property
    def scale(self) -> float:
        return self.pixel_scale

    def in_pixels(self, pixel_mm: float | None = None) -> "PixelParameters":
        """Already in pixels: these parameters."""
        return self


@functools.lru_cache(maxsize=256)
def _in_pixels(params: SnakeParameters, pixel_mm: float | None) -> PixelParameters:
    reference = params.reference_pixel_mm
    if pixel_mm is not None and not (np.isfinite(pixel_mm) and pixel_mm > 0):
        raise WorkbenchError(f"pixel size must be positive mm, got {plain(pixel_mm)}")
    size = reference if pixel_mm is None else min(pixel_mm, reference)
    scale = reference / size
    values = {name: getattr(params, name) / size for name in LENGTH_KEYS}
    return PixelParameters(**(params.__dict__ | values), pixel_scale=scale)


@functools.cache
def _preset_tables() -> dict[str, dict]:
    text = resources.files("workbench").joinpath("data/presets.toml").read_text(encoding="utf-8")
    return tomllib.loads(text)


@functools.cache
def presets() -> dict[str, SnakeParameters]:
    """The built-in presets, read from ``workbench/data/presets.toml``: tissue name -> its
    parameters on CT (grey images).  :func:`modality_presets` has every modality's."""
    return {name: _parameters({k: v for k, v in values.items() if k not in MODALITIES}, name) for name, values in _preset_tables().items()}


@functools.cache
def modality_presets() -> dict[tuple[str, str], SnakeParameters]:
    """Every built-in preset per modality: ``(tissue, modality) -> parameters``.  A tissue's
    ``[<tissue>.cryosection]`` table overrides its CT values; without one a modality uses
    them unchanged."""
    table = {}
    for name, values in _preset_tables().items():
        base = {k: v for k, v in values.items() if k not in MODALITIES}
        for modality in MODALITIES:
            table[name, modality] = _parameters(base | values.get(modality, {}), f"{name} ({modality})")
    return table


def modality_of(image) -> str:
    """``cryosection`` for colour images or volumes (trailing axis of 3 or 4), else ``ct``."""
    shape = np.shape(image)
    return "cryosection" if len(shape) >= 3 and shape[-1] in (3, 4) else "ct"


def _parameters(values: dict, name: str) -> SnakeParameters:
    known = set(SnakeParameters.__dataclass_fields__)
    unknown = sorted(set(values) - known)
    if unknown:
        raise WorkbenchError(f"preset {name!r}: unknown parameter(s) {', '.join(unknown)}")
    values = dict(values)
    if values.get("colour") is not None:
        values["colour"] = tuple(float(c) for c in values["colour"])
    return SnakeParameters(**values)


def resolve_parameters(preset: str | SnakeParameters = "bone", modality: str | None = None, **overrides) -> SnakeParameters:
    """The parameters of ``preset`` (for ``modality``, one of :data:`MODALITIES`; default CT)
    with ``overrides`` applied (unknown names are an error)."""
    if isinstance(preset, SnakeParameters):
        base = preset
    else:
        table = presets()
        if preset not in table:
            raise WorkbenchError(f"unknown preset {preset!r}; available: {', '.join(table)}")
        if modality is not None and modality not in MODALITIES:
            raise WorkbenchError(f"unknown modality {modality!r}; available: {', '.join(MODALITIES)}")
        base = modality_presets()[preset, modality or "ct"]
    if not overrides:
        return base
    if isinstance(base, PixelParameters):
        return dataclasses.replace(base, **overrides)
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
        corners = [0, 1, n - 2, n - 1]
        g = np.zeros((4, 4))
        # entries of the cyclic matrix missing from the band: M[0, n-1], M[0, n-2], M[1, n-1]
        g[0, 3] = g[3, 0] = d1
        g[0, 2] = g[2, 0] = d2
        g[1, 3] = g[3, 1] = d2
        p = np.zeros((n, 4))
        p[corners, range(4)] = 1.0
        z = cho_solve_banded((self._factor, False), p)
        self._correction = np.ascontiguousarray(z @ g @ np.linalg.inv(np.eye(4) + z[corners] @ g))
        self.n = n

    @property
    def factors(self) -> tuple[np.ndarray, np.ndarray]:
        """``(banded Cholesky factor of B, Woodbury correction)``: what
        :func:`workbench.segmentation._snake_kernels.solve_cyclic` (and ``advance``, which solves
        inside its compiled step) takes."""
        return self._factor, self._correction

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        """The solution for ``rhs`` ``(n,)`` or ``(n, k)``: two banded sweeps and the
        wrap-around correction in one compiled pass (:func:`workbench.segmentation._snake_kernels.solve_cyclic`)."""
        import workbench.segmentation._snake_kernels as kernels

        if rhs.ndim == 2 and rhs.dtype == np.float64 and rhs.flags.c_contiguous and len(rhs) == self.n:
            return kernels.solve_cyclic(self._factor, self._correction, rhs)  # the snake's case
        rhs = np.asarray(rhs, dtype=float)
        if rhs.shape[0] != self.n:
            raise WorkbenchError(f"right-hand side has {rhs.shape[0]} rows, the system {self.n}")
        solution = kernels.solve_cyclic(self._factor, self._correction, np.ascontiguousarray(rhs.reshape(self.n, -1)))
        return solution.reshape(rhs.shape)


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
# channels of the field, interleaved: a profile sample interpolates all four as one vector
# (workbench.segmentation._snake_kernels.remap_profiles)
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

    @classmethod
    def from_gradient(
        cls, gradient: np.ndarray, grey: np.ndarray, box, polygon: np.ndarray, *, transverse_weight: float, smoothing: float, fill: bool
    ) -> "EdgeField":
        """From a slice of :func:`workbench.segmentation.gradient.sobel3d`; ``grey`` is the ``box`` crop
        (see :meth:`from_image` for ``polygon`` and ``fill``)."""
        import cv2

        (r0, r1), (c0, c1) = box
        crop = gradient[:, r0:r1, c0:c1]
        # the grey level is compared with the structure's: denoise it like the gradient
        smoothed = _blur(_plane(grey), smoothing)
        transverse = _plane(crop[0] * np.float32(transverse_weight)) if transverse_weight > 0 else None
        distance = _fine_distance(_coarse_distance(polygon, (r0, c0), smoothed.shape), smoothed.shape)
        channels = cv2.merge([_plane(crop[1]), _plane(crop[2]), smoothed, distance])
        return cls(channels, (r0, c0), gradient.shape[1:], transverse, _inside(polygon, (r0, c0), smoothed.shape) if fill else None)

    @classmethod
    def from_image(cls, grey: np.ndarray, box, polygon: np.ndarray, *, smoothing: float, shape, fill: bool) -> "EdgeField":
        """From the grey ``box`` crop of a slice: smoothed and 2-D Sobel.  The distance channel
        is the distance to the user's ``polygon`` (slice coordinates); with ``fill``
        ``inside`` is its filled mask.

        The gradient is :func:`workbench.segmentation.gradient.sobel3d` of the one slice (whose through-slice
        smoothing then only multiplies by 4), computed with the channels in one pass by
        :func:`workbench.segmentation._snake_kernels.edge_channels`."""
        import cv2

        import workbench.segmentation._snake_kernels as kernels

        (r0, _), (c0, _) = box
        smoothed = _blur(_plane(grey), smoothing)
        padded = cv2.copyMakeBorder(smoothed, 1, 1, 1, 1, cv2.BORDER_REPLICATE)
        channels = kernels.edge_channels(padded, _coarse_distance(polygon, (r0, c0), smoothed.shape))
        return cls(channels, (r0, c0), tuple(shape), None, _inside(polygon, (r0, c0), smoothed.shape) if fill else None)

    @property
    def grey(self) -> np.ndarray:
        return self.channels[..., _GREY]

    @property
    def dist(self) -> np.ndarray:
        return self.channels[..., _DIST]

    def __post_init__(self):
        # the offset as a float64 row once: converting the tuple on every call cost more
        # than the subtraction (called twice per step)
        self._origin = np.array(self.offset, dtype=float)

    def local(self, points: np.ndarray) -> np.ndarray:
        """Slice ``(row, col)`` points as float64 coordinates relative to the region."""
        points = np.asarray(points)
        if points.dtype != np.float64:
            return np.subtract(points, self.offset, dtype=float)
        return points - self._origin

    def profiles(self, points: np.ndarray, offsets: np.ndarray, extra: np.ndarray | None = None, labels: np.ndarray | None = None):
        """The outward normals of the closed polygon ``points`` (slice ``(row, col)``), and the
        channels ``(N, T, 4)``, the transverse gradient ``(N, T)`` and the float32 plane
        ``extra`` of the region ``(N, T)`` sampled bilinearly at ``points + offsets[t] *
        normals``, and the float32 plane of labels ``labels`` ``(N, T)`` at the nearest pixels
        (each of the last three empty if unused): the values of ``cv2.remap`` with
        ``BORDER_REPLICATE`` (:func:`workbench.segmentation._snake_kernels.remap_profiles`; a fit
        samples them inside its compiled edge search, :meth:`_Search.best_edges`)."""
        import workbench.segmentation._snake_kernels as kernels

        return kernels.remap_profiles(self.channels, _plane_or_empty(self.transverse), _plane_or_empty(extra), _plane_or_empty(labels),
                                      self.local(points), offsets)

    def hold(self, x: np.ndarray, reach: float) -> np.ndarray:
        """``x`` with every point further than ``reach`` px from the user's polygon moved back
        down the distance field to ``reach`` (the leash): the polygon says where the
        structure is, so a point drifting further has been captured by something else."""
        import workbench.segmentation._snake_kernels as kernels

        local = self.local(x)
        distance = kernels.sample_bilinear(self.dist, local)
        over = distance > reach
        if not over.any():
            return x
        uphill = kernels.bilinear_gradient(self.dist, local[over])
        uphill /= np.maximum(np.hypot(uphill[:, :1], uphill[:, 1:]), 1e-6)
        x = x.copy()
        x[over] -= (distance[over] - reach)[:, None] * uphill
        return x


_NO_TRANSVERSE = np.zeros((0, 0), dtype=np.float32)


def _plane_or_empty(plane: np.ndarray | None) -> np.ndarray:
    """``plane``, or an empty float32 plane for none (what the kernels take for "unused")."""
    return _NO_TRANSVERSE if plane is None else plane


def _coarse_distance(polygon: np.ndarray, offset, shape) -> np.ndarray:
    """Distance (px) from the outline of ``polygon`` (slice ``(row, col)``) on a grid of half
    the resolution of a region of ``shape`` at ``offset``; coarse pixel ``k`` is region
    coordinate ``2 k + 0.5`` (see :func:`_fine_distance`).

    OpenCV's Euclidean distance transform at half resolution: within about a pixel, which is
    all a leash needs, at a quarter of the cost (the transform was the costliest step of
    setting up a fit)."""
    import cv2

    height, width = shape
    coarse = ((height + 1) // 2 + 1, (width + 1) // 2 + 1)
    outline = np.full(coarse, 255, dtype=np.uint8)
    cv2.polylines(outline, [_fixed_point((polygon - offset - 0.5) / 2.0)], True, 0, thickness=1, lineType=cv2.LINE_8, shift=4)
    return cv2.distanceTransform(outline, cv2.DIST_L2, cv2.DIST_MASK_3)


def _fine_distance(coarse: np.ndarray, shape) -> np.ndarray:
    """:func:`_coarse_distance` interpolated to the region's ``shape`` (px)."""
    import cv2

    fine = cv2.resize(coarse, (2 * coarse.shape[1], 2 * coarse.shape[0]), interpolation=cv2.INTER_LINEAR)
    return np.multiply(fine[: shape[0], : shape[1]], np.float32(2.0))


def _inside(polygon: np.ndarray, offset, shape) -> np.ndarray:
    """The filled mask of ``polygon`` (slice ``(row, col)``) on a region of ``shape`` at ``offset``."""
    import cv2

    filled = np.zeros(shape, dtype=np.uint8)
    cv2.fillPoly(filled, [_fixed_point(polygon - offset)], 1, lineType=cv2.LINE_8, shift=4)
    return filled.view(bool)


def _fixed_point(points: np.ndarray) -> np.ndarray:
    """``(row, col)`` points as OpenCV's ``(x, y)`` with 4 fractional bits (``shift=4``)."""
    return np.rint(points[:, ::-1] * 16.0).astype(np.int32)


def _plane(array: np.ndarray) -> np.ndarray:
    """A C-contiguous float32 copy (or the array itself if it is one): what the kernels take."""
    return np.ascontiguousarray(array, dtype=np.float32)


def _blur(image: np.ndarray, sigma: float) -> np.ndarray:
    import cv2

    if sigma <= 0:
        return image
    return cv2.GaussianBlur(image, (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)

_search_box = box_around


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
    #: per point of ``points``, in [0, 1]: how well an accepted image edge supports it
    confidence: np.ndarray | None = field(default=None, repr=False)
    #: one of :data:`VERDICTS`; ``failed: kept the rough polygon`` means ``points`` are the
    #: user's polygon (resampled), the fit having found too little evidence
    verdict: str = "fitted"

    def info(self) -> dict:
        """JSON-friendly summary (stored with fitted contours)."""
        return {
            "iterations": int(self.iterations),
            "converged": bool(self.converged),
            "final_energy": round(float(self.energy), 6),
            "weak_fraction": round(float(self.weak.mean()) if len(self.weak) else 0.0, 4),
            "mean_edge_strength": round(float(self.edge_strength.mean()), 6) if len(self.edge_strength) else 0.0,
            "verdict": self.verdict,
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


def fit_contour(image, polygon, *, preset="bone", gradient=None, neighbours=(), spacing=None, **overrides) -> np.ndarray:
    """Fit a rough closed polygon to the boundary in ``image``; returns ``(N, 2)`` ``(row, col)``.

    Parameters
    ----------
    image : (Y, X) or (Y, X, 3) ndarray
        The slice (grey or colour); colour is reduced to grey by the preset's ``channel``.
    polygon : (M, 2) array_like
        Rough closed polygon, ``(row, col)`` pixel coordinates, M >= 3.
    preset : str or SnakeParameters
        Tissue preset (``workbench presets`` lists them); a name takes its variant for the
        image's modality (:func:`modality_of`: colour images are cryosections).
    gradient : (3, Y, X) ndarray, optional
        This slice of :func:`workbench.segmentation.gradient.sobel3d` of the (smoothed, grey) volume,
        ``(d/dz, d/dy, d/dx)``; when given the snake uses it instead of computing a 2-D one,
        and the preset's ``transverse_weight`` weighs ``d/dz``.
    neighbours : sequence of (K, 2) arrays
        Fitted contours of the same structure on adjacent slices, ``(row, col)``.
    spacing : float or (dy, dx), optional
        Pixel size in mm (``(dy, dx)``: the larger counts).  The preset's lengths are mm and
        are converted with it (:meth:`SnakeParameters.in_pixels`); without it the pixel is
        taken to be ``reference_pixel_mm`` and ``max_excursion_mm`` does not apply.
    **overrides
        Any preset parameter, e.g. ``elasticity=0.2``; lengths in mm (``capture_range=3.0``).
    """
    return fit(image, polygon, preset=preset, gradient=gradient, neighbours=neighbours, spacing=spacing, **overrides).points


def fit(image, polygon, *, preset="bone", gradient=None, neighbours=(), spacing=None, **overrides) -> SnakeFit:
    """:func:`fit_contour` returning the full :class:`SnakeFit` (iterations, convergence, energy,
    per-point edge strength and confidence, weak stretches, verdict)."""
    params = resolve_parameters(preset, modality_of(image) if isinstance(preset, str) else None, **overrides)
    pixel_mm = _pixel_mm(spacing)
    with _opencv_single_threaded():
        return _fit(image, polygon, params.in_pixels(pixel_mm), gradient, neighbours, pixel_mm)


def _through_vertices(vertices: np.ndarray, shape, per_vertex: int = 8) -> np.ndarray:
    """The closed centripetal Catmull-Rom spline through the polygon's vertices (``per_vertex``
    points per vertex, inside the slice ``shape``); the vertices themselves where it crosses
    itself.  Centripetal (knots at the square roots of the chord lengths), because unlike an
    interpolating cubic spline it never overshoots into a cusp or a loop where clicks are
    unevenly spaced (Yuksel et al. 2011) -- at the neck-shoulder corner of a real CT slice the
    periodic cubic spline swung 10 px into the body.  Hand-written (compiled,
    :func:`workbench.segmentation._snake_kernels.catmull_rom_closed`): scipy has no Catmull-Rom."""
    import workbench.segmentation._snake_kernels as kernels

    if len(vertices) < 4:
        return vertices
    curve = kernels.catmull_rom_closed(np.ascontiguousarray(vertices, dtype=float), per_vertex)
    curve = np.clip(curve, 0.0, np.asarray(shape, float) - 1.0)
    return vertices if len(self_intersections(curve)) else curve


def _pixel_mm(spacing) -> float | None:
    """The in-plane pixel size (mm) of ``spacing`` (a number or ``(dy, dx)``; the larger
    counts), ``None`` if unknown."""
    if spacing is None:
        return None
    values = np.atleast_1d(np.asarray(spacing, dtype=float))
    if not np.isfinite(values).all() or (values <= 0).any():
        raise WorkbenchError(f"spacing must be positive mm, got {plain(spacing)}")
    return float(values.max())


def _fit(image, polygon, params: SnakeParameters, gradient, neighbours, pixel_mm=None) -> SnakeFit:
    image = np.asarray(image)
    if image.ndim not in (2, 3):
        raise WorkbenchError(f"image must be (Y, X) or (Y, X, 3), got shape {image.shape}")
    shape = image.shape[:2]
    points = validate_polygon(polygon, shape)
    if signed_area(points) < 0:
        points = points[::-1]
    drawn = points
    if params.polygon_curve == "spline":
        points = _through_vertices(points, shape)
    box = _search_box(points, shape, _leash_reach(params) + 8.0 * params.scale)
    fill = params.region_tolerance > 0 or params.side_offset > 0
    if gradient is not None:
        gradient = np.asarray(gradient)
        if gradient.shape != (3,) + tuple(shape):
            raise WorkbenchError(f"gradient must have shape (3, {shape[0]}, {shape[1]}), got {gradient.shape}")
        edge_field = EdgeField.from_gradient(
            gradient, _grey(image, params, box, points), box, points, transverse_weight=params.transverse_weight, smoothing=params.smoothing, fill=fill
        )
    else:
        # the margin keeps the smoothing and the Sobel stencil free of crop-border effects in
        # the box (the margin itself is never sampled)
        margin_box = _grow(box, int(np.ceil(3 * params.smoothing)) + 2, shape)
        edge_field = EdgeField.from_image(_grey(image, params, margin_box, points), margin_box, points, smoothing=params.smoothing, shape=shape, fill=fill)
    return _evolve(points, edge_field, _neighbour_trees(neighbours), params, shape, pixel_mm, drawn=drawn)


_opencv_threads_lock = threading.Lock()
_opencv_threads_state = {"fits": 0, "threads": 1}


@contextlib.contextmanager
def _opencv_single_threaded():
    """OpenCV single-threaded while any fit runs (and its own thread count restored after the
    last): on the region-sized images of one fit, waking its thread pool for every blur and
    remap costs more than it saves -- 15 % of a fit's time measured on two cores, more when
    the other core is busy.  Concurrent fits share the setting; other OpenCV work meanwhile
    only runs on fewer threads."""
    import cv2

    with _opencv_threads_lock:
        if _opencv_threads_state["fits"] == 0:
            _opencv_threads_state["threads"] = cv2.getNumThreads()
            cv2.setNumThreads(1)
        _opencv_threads_state["fits"] += 1
    try:
        yield
    finally:
        with _opencv_threads_lock:
            _opencv_threads_state["fits"] -= 1
            if _opencv_threads_state["fits"] == 0:
                cv2.setNumThreads(_opencv_threads_state["threads"])


def warm_up() -> None:
    """Compile the snake's kernels (:mod:`workbench.segmentation._snake_kernels`) if this is their first use
    since installation (about 15 s), else load them from numba's cache on disk (well under a
    second), by fitting a small synthetic disc along every code path: a 2-D and a 3-D
    gradient, with and without the region gate, transverse gradient and neighbour springs, and
    a colour slice (the cryosection presets' Lab conversion and colour discriminant).
    ``scripts/setup`` runs it once; the GUI runs it in the background when it opens, so the
    first fit an anatomist asks for is not the one that compiles."""
    rows, cols = np.mgrid[:48, :48]
    image = np.where(np.hypot(rows - 24.0, cols - 24.0) < 12.0, 100.0, 0.0).astype(np.float32)
    polygon = np.array([[10.0, 10.0], [10.0, 38.0], [38.0, 38.0], [38.0, 10.0]])
    gradient = np.stack([np.zeros_like(image), *np.gradient(image)])
    fit(image, polygon, preset="bone")
    fit(image, polygon, preset="muscle", neighbours=[polygon])
    fit(image, polygon, preset="muscle", gradient=gradient, transverse_weight=0.5)
    colour = np.stack([image + 100.0, image + 80.0, 150.0 - image], axis=-1).clip(0, 255).astype(np.uint8)
    fit(colour, polygon, preset="bone")  # the cryosection variant: CIE Lab and the colour discriminant


def _grey(image: np.ndarray, params: SnakeParameters, box, polygon=None) -> np.ndarray:
    """The grey level of the ``box`` crop (colour is converted only where the snake looks;
    ``channel = auto`` learns its projection from the user's ``polygon``, slice coordinates)."""
    (r0, r1), (c0, c1) = box
    crop = image[r0:r1, c0:c1]
    if crop.ndim == 2:
        return crop
    if params.channel == "auto":
        # CIE Lab once, for learning the projection and applying it
        lab = _lab(crop)
        shifted = np.asarray(polygon, dtype=float) - (r0, c0)
        return _discriminant(*_colour_bands(lab, shifted, _leash_reach(params)), params).project(lab)
    from workbench.segmentation.preprocess import grey_image

    return grey_image(crop, channel=params.channel, colour=params.colour)


def _leash_reach(params: SnakeParameters, pixel_mm: float | None = None) -> float:
    """How far (px) a point may stray from the user's polygon: the capture range and 2 px,
    or less if ``max_excursion`` (px) or ``max_excursion_mm`` (with a known ``pixel_mm``) say so."""
    reach = params.leash_reach
    if params.max_excursion_mm > 0 and pixel_mm:
        reach = min(reach, params.max_excursion_mm / pixel_mm)
    return reach


# ----------------------------------------------------------------------------------------------
# colour: a Fisher discriminant of the structure's colours against its surroundings'
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ColourProjection:
    """A linear map of CIE L*a*b* colour to grey, ``grey = lab @ weights``: the Fisher
    discriminant of the colours just inside a structure's rough polygons against those just
    outside, oriented with the preset's polarity (``bright_inside``: the structure's side is the
    brighter; ``any``: as luminance) and scaled so that the two sides' means differ by 100."""

    weights: tuple[float, float, float]
    separation: float  # Fisher's criterion of the two sides (difference of means / pooled SD)

    def apply(self, rgb: np.ndarray) -> np.ndarray:
        """The grey image ``(...)`` float32 of an sRGB array ``(..., 3)`` (uint8, uint16 or 0-255 floats)."""
        return self.project(_lab(rgb))

    def project(self, lab: np.ndarray) -> np.ndarray:
        """The grey image ``(...)`` float32 of CIE L*a*b* colours ``(..., 3)`` (:func:`_lab`)."""
        w0, w1, w2 = (np.float32(w) for w in self.weights)
        return w0 * lab[..., 0] + w1 * lab[..., 1] + w2 * lab[..., 2]


def _lab(rgb: np.ndarray) -> np.ndarray:
    """CIE L*a*b* (D65) float32 ``(..., 3)`` of sRGB colours ``(..., 3+)`` (uint8, uint16 or
    0-255 floats): :func:`workbench.segmentation._snake_kernels.srgb_to_lab`."""
    import workbench.segmentation._snake_kernels as kernels

    rgb = np.asarray(rgb)[..., :3]
    flat = rgb.reshape(-1, 1, 3) if rgb.ndim < 3 else rgb.reshape(-1, rgb.shape[-2], 3)
    return kernels.srgb_to_lab(flat).reshape(rgb.shape)


_BAND_SAMPLES = 20000


def _band_tissue(inner: np.ndarray, outer: np.ndarray, *, clusters: int = 4) -> np.ndarray:
    """The colours of the band tissue (cortex) among the ``inner`` band's (Lab): of the inner
    band's colour clusters (k-means), those more frequent inside than in ``outer`` are the
    structure's tissues (the surroundings' are more frequent outside, however loosely the
    polygon was drawn), and of these the band is the palest (least chroma, ``hypot(a*, b*)``):
    cortical bone is white, the marrow and fat yellow, muscle red, and the blur of the
    cortex into its neighbours a blend of their colours, more saturated than the cortex --
    the nearest the outline would be that blend where the cortex is thin, or the fat where the
    polygon was drawn into the fat around a subcutaneous bone.  Without such a cluster, the
    whole inner band."""
    import cv2

    import workbench.segmentation._snake_kernels as kernels

    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 20, 0.5)
    cv2.setRNGSeed(0)
    _, assigned, centres = cv2.kmeans(np.ascontiguousarray(inner, dtype=np.float32), clusters, None, criteria, 2, cv2.KMEANS_PP_CENTERS)
    assigned = assigned.ravel()
    # counted per cluster (the same shares as np.mean(labels == c), without a dozen numpy
    # passes per cluster; the outer colours' nearest centres in one compiled pass)
    inside_counts = np.bincount(assigned, minlength=clusters)
    outside_counts = kernels.nearest_centre_counts(np.ascontiguousarray(outer, dtype=np.float32), centres)
    best, best_chroma = None, np.inf
    for c in range(clusters):
        share_inside = inside_counts[c] / len(assigned)
        if share_inside < 0.05:
            continue
        if outside_counts[c] / len(outer) < share_inside:
            chroma = float(np.hypot(centres[c, 1], centres[c, 2]))
            if chroma < best_chroma:
                best, best_chroma = c, chroma
    return inner if best is None else inner[assigned == best]


def colour_discriminant(rgb: np.ndarray, polygons, params: SnakeParameters, *, slices=None) -> ColourProjection:
    """The :class:`ColourProjection` of a structure, learnt from its rough ``polygons``
    (``(row, col)`` arrays) on ``rgb`` (a ``(Y, X, 3)`` slice, or with ``slices`` a ``(Z, Y,
    X, 3)`` stack and each polygon's slice index).  The two sides are the bands within the
    leash (:func:`_leash_reach`) inside and outside each outline: where the boundary can be,
    whichever way the polygon missed it.  For the ``cortex`` rule the inside is the band
    tissue's colours only (:func:`_band_tissue`): the marrow's colour may be the fat's.  Where
    luminance separates the two sides the discriminant is close to luminance; where it does
    not (white cortex against yellow fat) it finds the colour difference.  The colours are
    learnt once per contour (or structure), never per step of a fit."""
    band = _leash_reach(params)
    inner, outer = [], []
    for k, polygon in enumerate(polygons):
        image = rgb if slices is None else rgb[slices[k]]
        polygon = np.asarray(polygon, dtype=float)
        (r0, r1), (c0, c1) = _search_box(polygon, image.shape[:2], band + 1.0)
        inside, outside = _colour_bands(_lab(image[r0:r1, c0:c1]), polygon - (r0, c0), band)
        inner.append(inside)
        outer.append(outside)
    return _discriminant(np.concatenate(inner), np.concatenate(outer), params)


def _colour_bands(lab: np.ndarray, polygon: np.ndarray, band: float):
    """The Lab colours ``(K, 3)`` within ``band`` px inside and outside the closed ``polygon``
    (``(row, col)`` of the ``lab`` region)."""
    import cv2

    import workbench.segmentation._snake_kernels as kernels

    shape = lab.shape[:2]
    outline = np.full(shape, 255, dtype=np.uint8)
    cv2.polylines(outline, [_fixed_point(polygon)], True, 0, thickness=1, lineType=cv2.LINE_8, shift=4)
    distance = cv2.distanceTransform(outline, cv2.DIST_L2, cv2.DIST_MASK_3)
    # float32, as numpy compares a float32 array with a Python float
    return kernels.colour_bands(lab, distance, _inside(polygon, (0, 0), shape), np.float32(band))


def _discriminant(inner: np.ndarray, outer: np.ndarray, params: SnakeParameters) -> ColourProjection:
    """The Fisher discriminant of ``inner`` against ``outer`` Lab colours (see
    :func:`colour_discriminant`)."""
    if len(inner) < 10 or len(outer) < 10:
        return ColourProjection((1.0, 0.0, 0.0), 0.0)  # too little to learn from: lightness
    rng = np.random.default_rng(0) if max(len(inner), len(outer)) > _BAND_SAMPLES else None
    if len(inner) > _BAND_SAMPLES:
        inner = inner[rng.choice(len(inner), _BAND_SAMPLES)]
    outer = outer[rng.choice(len(outer), _BAND_SAMPLES)] if len(outer) > _BAND_SAMPLES else outer
    if params.edge_rule_name == "cortex":
        inner = _band_tissue(inner, outer)
    import workbench.segmentation._snake_kernels as kernels

    inner_mean, inner_covariance = kernels.mean_and_covariance(np.ascontiguousarray(inner))
    outer_mean, outer_covariance = kernels.mean_and_covariance(np.ascontiguousarray(outer))
    difference = inner_mean - outer_mean
    pooled = inner_covariance + outer_covariance
    pooled += np.eye(3) * (1e-3 * np.trace(pooled) / 3 + 1e-6)
    weights = np.linalg.solve(pooled, difference)
    contrast = float(weights @ difference)
    if contrast <= 0:
        return ColourProjection((1.0, 0.0, 0.0), 0.0)
    separation = contrast / np.sqrt(float(weights @ pooled @ weights) / 2.0)
    weights *= 100.0 / contrast
    if params.polarity == "dark_inside" or (params.polarity == "any" and weights[0] < 0):
        weights = -weights
    return ColourProjection(tuple(float(w) for w in weights), float(separation))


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
    pointing outwards (central differences, cyclic)."""
    import workbench.segmentation._snake_kernels as kernels

    return kernels.outward_normals(np.ascontiguousarray(points, dtype=float))


@functools.lru_cache(maxsize=256)
def _along_weights(sigma: float, count: int) -> np.ndarray:
    """Normalised Gaussian weights (``sigma`` points, at most half the contour either side) for
    averaging along a contour of ``count`` points; ``[1]`` for none."""
    half = min(int(np.ceil(3 * sigma)), count // 2) if sigma > 0 else 0
    weights = np.exp(-0.5 * (np.arange(-half, half + 1) / max(sigma, 1e-12)) ** 2)
    return weights / weights.sum()


def _smooth_along_contour(values: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian average (``sigma`` points, cyclic) of per-point ``values`` ``(N, M)``: the noise
    along the edge averages out without blurring across it."""
    import workbench.segmentation._snake_kernels as kernels

    weights = _along_weights(float(sigma), len(values))
    if len(weights) == 1:
        return values
    return kernels.smooth_cyclic(np.ascontiguousarray(values, dtype=float), weights)


@dataclass(frozen=True)
class _Window:
    """Samples along a normal: offsets ``t`` (px), the prior preference of each as an edge
    candidate (0 for samples taken only for the region test) and the index of ``t = 0``."""

    offsets: np.ndarray
    prior: np.ndarray
    centre: int


@functools.lru_cache(maxsize=64)
def _window(half_width: float, search_decay: float, lead: int, tail: int = 0) -> _Window:
    """Candidates within ``half_width`` px (the capture range), plus ``lead`` samples further
    inside and ``tail`` further outside that are read but never candidates (shared by all fits
    with these parameters: not to be modified)."""
    half = int(np.ceil(half_width / _SEARCH_STEP))
    offsets = np.arange(-half - lead, half + tail + 1) * _SEARCH_STEP
    prior = 1.0 - search_decay * np.abs(offsets) / half_width
    prior[:lead] = 0.0
    if tail:
        prior[-tail:] = 0.0
    return _Window(offsets, prior, half + lead)


class _Search:
    """The sampling window along the normals and the profile scoring of one fit.  (A narrower
    window once the contour has nearly settled saves samples, but on the real CT some skin
    points then keep an inner edge they leave later for the skin, so the window stays whole.)"""

    def __init__(self, params: SnakeParameters, pixel_mm: float | None = None):
        from workbench.segmentation._snake_kernels import POLARITY_CODES

        self.params = params
        self.polarity = POLARITY_CODES[params.polarity]
        self.reach = _leash_reach(params, pixel_mm)
        self.region_tolerance = params.region_tolerance
        self.inset = max(1, int(round(params.region_inset / _SEARCH_STEP)))  # samples from an edge to "inside" it
        self.side = int(round(params.side_offset / _SEARCH_STEP))
        lead = max(2 * self.inset if params.region_tolerance > 0 else 0, 2 * self.side)
        self.window = _window(params.capture_range, params.search_decay, lead, 2 * self.side)
        self.tangential = params.tangential_smoothing
        self.tissue = (0.0, 1.0)  # grey level (centre, spread) of the structure, once learnt
        # the anatomical classification: rule code, least contrast, levels (learn_levels)
        self.rule = _RULE_CODES[params.edge_rule_name]
        self.classify = (0, 0, 0.0, 0.0, 0.0, params.outer_share)
        self.exterior = None  # cortex: the region's exterior (learn_levels)
        self.bands = None  # cortex: the band's connected components, labelled (learn_levels)

    def learn_levels(self, field: EdgeField) -> None:
        """The statistics of the structure and its surroundings that classify candidate edges
        (see :func:`workbench.segmentation._snake_kernels.best_edges`), from the bands within the leash inside
        and outside the user's polygon:

        * the least contrast: ``edge_significance`` robust SDs of the grey difference between
          two samples ``2 side_offset`` px apart over the region (noise and texture, which an
          image with no edge at all consists of);
        * ``outermost``: the background is the dark (bright, for dark inside) tail of the
          outer band, the body the inner band's median; an edge borders the background if its
          outside lies within a quarter of the way from it to the body (at least 3 SDs of the
          pixel noise), and its inside is the body's if it lies beyond their midpoint;
        * ``cortex``: the band is the bright (dark) tail of the inner band, the surroundings
          the outer band's median; a pixel is the band beyond ``band_level`` of the way from
          the surroundings to the band, and the exterior is the part of the region beyond
          their midpoint (towards the surroundings) connected to the region's border
          (:func:`_band_topology`).  A ``band_level`` above the midpoint keeps a paler band
          touching the bone -- the skin over a subcutaneous bone on a cryosection, which the
          colour projection brings within a third of the cortex's level -- from passing for
          the cortex or joining it.

        Without enough pixels in either band the rule falls back to ``strongest``."""
        if self.side <= 0 or field.inside is None:
            return
        import workbench.segmentation._snake_kernels as kernels

        # every other pixel: robust statistics of thousands of pixels need no more
        stride = 2 if field.inside.size > 4000 else 1
        inner, outer, differences, adjacent = kernels.region_samples(field.channels, float(self.reach), field.inside, 2 * self.side, stride)
        _, contrast_noise = kernels.robust_level(differences)
        min_contrast = self.params.edge_significance * contrast_noise
        rule, low, high = self.rule, 0.0, 0.0
        if min(len(inner), len(outer)) < 20:
            rule = 0
        elif rule == 1:
            dark = self.polarity == 1
            background = float(kernels.linear_quantile(outer, 0.9 if dark else 0.1))
            body = float(kernels.robust_level(inner)[0])
            _, pixel_noise = kernels.robust_level(adjacent)  # only this rule needs it
            tolerance = max(3.0 * pixel_noise, 0.25 * abs(body - background))
            middle = 0.5 * (body + background)
            low, high = (background - tolerance, middle) if dark else (middle, background + tolerance)
        elif rule == 2:
            dark = self.polarity == 1
            band = float(kernels.linear_quantile(inner, 0.05 if dark else 0.95))
            surround = float(kernels.robust_level(outer)[0])
            low = high = surround + self.params.band_level * (band - surround)
            self.exterior, self.bands = _band_topology(field.grey, 0.5 * (band + surround), low, dark)
        self.classify = (rule, self.side, float(min_contrast), low, high, self.params.outer_share)

    @property
    def gated(self) -> float:
        """The region gate's tolerance, 0 if there is none."""
        return self.region_tolerance if self.region_tolerance > 0 else 0.0

    def learn_tissue(self, field: EdgeField) -> None:
        """Robust grey level (median, 1.4826 MAD) of the structure: over the user's polygon
        deeper than ``region_inset`` from its outline, where it is the structure even if the
        outline strays into the neighbours (sampling just inside the outline is not)."""
        import workbench.segmentation._snake_kernels as kernels

        deep = field.inside & (field.dist >= self.inset * _SEARCH_STEP)
        values = field.grey[deep] if np.count_nonzero(deep) >= 20 else field.grey[field.inside]
        if not len(values):
            raise WorkbenchError("no pixels to learn the structure's grey level from")
        centre, spread = kernels.robust_level(values)
        # a noise-free structure has no spread: then grey levels within 0.1 % of the region's
        # contrast count as its tissue (a zero spread would match nothing but exact values)
        contrast = float(field.grey.max() - field.grey.min())
        self.tissue = (centre, max(spread, 1e-3 * contrast))

    def best_edges(self, field: EdgeField, points: np.ndarray):
        """The outward normals, the signed offset (px along the normal) of the strongest edge
        and its strength per point, and the field's samples ``(N, 4)`` ``(gy, gx, grey,
        dist)`` at the points themselves.

        Candidates further than the leash from the user's polygon do not count.  With
        ``region_tolerance`` > 0 an edge only counts where the structure's own tissue lies
        ``region_inset`` and twice that px inside it (far enough in that the blur of a strong
        edge such as cortical bone does not bias the test, and at two depths so that a thin
        layer of similar grey -- skin beyond the fat around a muscle on CT -- does not pass
        for the structure), and where across it the profile leaves that level in the direction
        the gradient says (which rejects the far flank of a thin septum between two structures
        of the same tissue, whose inside is the septum).  A point without any candidate gets
        strength 0.  See :func:`workbench.segmentation._snake_kernels.best_edges`; the profiles
        are sampled in the same compiled call (:func:`workbench.segmentation._snake_kernels.sampled_edges`)."""
        import workbench.segmentation._snake_kernels as kernels

        window = self.window
        return kernels.sampled_edges(
            field.channels, _plane_or_empty(field.transverse), _plane_or_empty(self.exterior), _plane_or_empty(self.bands),
            np.ascontiguousarray(points, dtype=float), field._origin, window.offsets, window.prior, self.polarity, self.reach,
            _along_weights(self.tangential, len(points)), *self.tissue, self.gated, self.inset, *self.classify,
        )


def _band_topology(grey: np.ndarray, level: float, band_level: float, dark: bool) -> tuple[np.ndarray, np.ndarray]:
    """The exterior and the band's components of the region ``grey``: a float32 mask (1 =
    exterior) of the pixels that are not the band (below ``level``, above it for a ``dark``
    band) and are connected (4-connectivity) to the region's border, and the labels of the
    band's pixels (beyond ``band_level``).

    The region reaches beyond the leash on every side, so its border lies in the
    structure's far surroundings: what the outer surface of a bone faces is connected to it,
    the marrow, enclosed by the cortex, is not -- trabeculae or bright specks in the marrow
    do not open it, and a diagonal gap in a blurred cortex does not either (4-connectivity).
    A region enclosed by bands but not by the bone's alone (the fat between a finger's
    phalanx and its skin, where the box holds the whole finger) counts as enclosed too: the
    cortex rule then keeps its strongest edge, as it would without the exterior.

    The band's connected components (8-connectivity) are labelled 1, 2, ... as a float32
    plane (0 off the band): a deeper surface replaces the strongest only if it belongs
    to another band than the strongest one's -- the skin is another band than the bone under
    it, while the opposite cortex of a thin bone (the mandible's arch, whose porous marrow is
    open to the exterior through its sockets) is the same bone."""
    import cv2

    outside = (grey > level) if dark else (grey < level)
    count, regions = cv2.connectedComponents(outside.view(np.uint8), connectivity=4)
    reaches = np.zeros(count, dtype=np.float32)
    for edge in (regions[0], regions[-1], regions[:, 0], regions[:, -1]):
        reaches[edge] = 1.0
    reaches[0] = 0.0  # label 0: the band
    band = (grey <= band_level) if dark else (grey >= band_level)
    _, bands = cv2.connectedComponents(band.view(np.uint8), connectivity=8, ltype=cv2.CV_32S)
    return reaches[regions], bands.astype(np.float32)


def _evolve(points, field: EdgeField, neighbour_trees, params: SnakeParameters, shape, pixel_mm=None, drawn=None) -> SnakeFit:
    """The fit from ``points`` (the polygon, or the curve through its vertices); ``drawn``
    (default ``points``) is the polygon as drawn, which a failed fit returns."""
    import workbench.segmentation._snake_kernels as kernels

    search = _Search(params, pixel_mm)
    # the drawn polygon's corners rounded off: moving inwards from a sharp convex corner, the
    # points' normals cross and the contour folds into loops
    rough = resample_closed(points, spacing=params.point_spacing)
    # within the leash a contour grows by at most 2 pi (leash) px beyond the polygon's length
    limit = 2 * len(rough) + 64
    x = _repair(_smooth_along_contour(rough, _CORNER_ROUNDING))
    reach = search.reach
    if params.region_tolerance > 0:
        search.learn_tissue(field)
    search.learn_levels(field)
    # after the first steps (in which the spikes of a loosely drawn polygon collapse, folding
    # into loops that are cut off) a step may not make the contour cross itself: cut off
    # every ten steps, loops re-formed where the image pulls neighbouring points across each
    # other, and the fit never converged
    # tau = speed / edge_gain: with speed 1 a point on a confident edge covers in one step the
    # whole way to the equilibrium of edge and internal forces for the current targets; the
    # equilibrium itself (K x = F) does not depend on tau, only the number of steps does
    tau = params.speed / params.edge_gain
    no_pull = np.zeros((0, 2))
    gain = np.ones(len(x))
    last_step = np.zeros_like(x)
    settled = 0
    converged = False
    iteration = 0
    strength = weight = np.zeros(len(x))
    # the step's constants as locals, out of the loop
    region_speed, (tissue_centre, tissue_spread), gated = params.region_speed, search.tissue, search.gated
    max_row, max_col = shape[0] - 1.0, shape[1] - 1.0
    for iteration in range(1, params.max_iterations + 1):
        normals, offset, strength, here = search.best_edges(field, x)
        pull = _neighbour_pull(x, neighbour_trees, params) if neighbour_trees else no_pull
        solver = _solver(len(x), params.elasticity, params.rigidity, tau)
        # targets, banded solve, (after the free steps) no new loops, the oscillation guard (a
        # point whose step reverses is damped, a steady one recovers) and the cusps smoothed,
        # in one compiled call (kernels.advance)
        x, unfolded, drift, last_step, largest, weight = kernels.advance(
            x, normals, offset, strength, here, pull, gain, last_step, params.speed, tau, params.neighbour_weight,
            params.balloon, region_speed, tissue_centre, tissue_spread, gated, reach, params.capture_range,
            *solver.factors, iteration > _FREE_STEPS, max_row, max_col, params.point_spacing,
        )
        # converged when the targets stop moving: with full steps the points follow them.
        # Judged on the points an edge holds (kernels.settle): the others merely follow their
        # neighbours, creeping by amounts that change nothing -- muscles take 9 steps, not
        # 16.5 (both phantoms' rough polygons, every third slice), their CT p90 within
        # -0.02 / +0.05 px of judging every point
        settled = settled + 1 if largest < params.tolerance else 0
        if settled >= 2:
            converged = True
            break
        # cusps smoothed: a few points moved, their last steps still belong to them
        x = unfolded
        repaired = _repair(x) if iteration <= _FREE_STEPS or iteration % 10 == 0 else x
        # advance judged the spacing of x already: only a cut contour needs judging again
        tidy = _resampled(x, drift, params.point_spacing, limit) if repaired is x else _respace(repaired, params.point_spacing, limit)
        if tidy is not x:
            settled = 0
            # cut or resampled: the last steps no longer belong to these points -- except late
            # in a fit that is still moving, when a contour merely respaced keeps its damping:
            # points jumping between two edges make the spacing uneven, and would never be
            # damped (real-CT skin that never converged)
            if len(tidy) != len(x) or 4 * iteration < params.max_iterations:
                gain = np.ones(len(tidy))
                last_step = np.zeros_like(tidy)
        x = tidy
    x = _repair(field.hold(x, reach))
    # the evidence where the contour ended: an accepted edge at the point itself, and one of
    # significant contrast even for presets whose fit does without that test (a region-gated
    # muscle takes faint edges, but on a slice without any edge it must not claim success)
    judge = search
    if search.side <= 0 or params.edge_significance < _EVIDENCE_SIGNIFICANCE:
        judge = _Search(_judge_parameters(params), pixel_mm)
        judge.tissue = search.tissue
        judge.learn_levels(field)
    _, offset, strength, _ = judge.best_edges(field, x)
    confidence = kernels.confidence(strength) * np.clip(1.5 - 0.5 * np.abs(offset) / params.scale, 0.0, 1.0)
    weak = confidence < 0.3
    energy = _energy(x, strength, params)
    verdict = VERDICTS[0]
    lacking = max(weak.mean(), _uncovered(rough, x, reach).mean())
    if lacking > params.failed_fraction:
        # too little evidence to move the user's polygon: keep it, and say so
        x = rough if drawn is None else resample_closed(drawn, spacing=params.point_spacing)
        strength, confidence, weak = np.zeros(len(x)), np.zeros(len(x)), np.ones(len(x), dtype=bool)
        verdict = VERDICTS[2]
    elif lacking > params.partly_weak_fraction:
        verdict = VERDICTS[1]
    if verdict != VERDICTS[2] and params.band_model_width > 0 and search.classify[0] == 2:
        x = _thin_band_surface(x, field, weak, params)
    return SnakeFit(x, iteration, converged, energy, strength, weak, confidence, verdict)


#: px between the samples of a band's profile for :func:`_thin_band_surface`, how far outside
#: its surface they reach, and over how many points (Gaussian SD) the offsets are averaged
_BAND_PROFILE_STEP, _BAND_PROFILE_OUTSIDE, _BAND_SHIFT_SMOOTHING = 0.5, 2.0, 3.0


def _thin_band_surface(x: np.ndarray, field: EdgeField, weak: np.ndarray, params: SnakeParameters) -> np.ndarray:
    """``x`` (on a band's outer surface, as the edge search placed it) with the points of
    every stretch of band up to ``band_model_width`` px wide moved to the surface of a
    blurred-band model fitted across it
    (:func:`workbench.segmentation._snake_kernels.thin_band_offsets`); the offsets are averaged
    over a few neighbouring points (the fit of one profile is noisy)."""
    import workbench.segmentation._snake_kernels as kernels

    width = params.band_model_width
    offsets = np.arange(-(width + 6.0), _BAND_PROFILE_OUTSIDE + 1e-9, _BAND_PROFILE_STEP)
    normals, samples, *_ = field.profiles(x, offsets)
    grey = samples[..., _GREY]
    if params.polarity == "dark_inside":
        grey = -grey
    shift = kernels.thin_band_offsets(np.ascontiguousarray(grey), offsets, weak, float(width), _BAND_PROFILE_OUTSIDE)
    if not shift.any():
        return x
    shift = _smooth_along_contour(shift[:, None], _BAND_SHIFT_SMOOTHING)[:, 0]
    return x + shift[:, None] * normals



@functools.lru_cache(maxsize=256)
def _judge_parameters(params: SnakeParameters) -> SnakeParameters:
    """``params`` with the classification that judges the evidence of a fitted contour: a
    side offset of at least a reference pixel and a significance of at least
    :data:`_EVIDENCE_SIGNIFICANCE` (cached: replacing a field validates every parameter
    again, a tenth of a millisecond per fit)."""
    return dataclasses.replace(params, side_offset=max(params.side_offset, params.scale),
                               edge_significance=max(params.edge_significance, _EVIDENCE_SIGNIFICANCE))


def _respace(x: np.ndarray, spacing: float, limit: int | None = None) -> np.ndarray:
    """``x`` redistributed uniformly in arc length if its spacing became uneven (points bunch
    and then fight the edge force), with as many points as before while the mean spacing stays
    within 25 % of ``spacing`` (the factored system stays valid), else ``x`` itself."""
    import workbench.segmentation._snake_kernels as kernels

    return _resampled(x, kernels.spacing_drift(x, spacing), spacing, limit)


def _resampled(x: np.ndarray, drift: int, spacing: float, limit: int | None = None) -> np.ndarray:
    """``x`` resampled as :func:`workbench.segmentation._snake_kernels.spacing_drift` says (``x`` if 0), with
    at most ``limit`` points: a contour whose points jump between edges turns jagged, its
    length grows, and resampling it at a fixed spacing would feed that without end."""
    if drift == 1:
        if limit is not None and perimeter(x) > limit * spacing:
            return resample_closed(x, count=limit)
        return resample_closed(x, spacing=spacing)
    if drift == 2:
        return resample_closed(x, count=len(x))
    return x


@functools.lru_cache(maxsize=1024)
def _solver(n: int, alpha: float, beta: float, tau: float) -> CyclicPentadiagonalSolver:
    """Factored systems shared by all fits (contours of one preset have similar lengths, and
    resampling changes a contour's length back and forth)."""
    return CyclicPentadiagonalSolver(n, alpha, beta, tau)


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
    """Cut off the loops formed where the contour crosses itself, keeping the part that encloses
    the larger area.  Not the part with more points: a jagged contour's long thin folds can
    outnumber the body they hang from (a real-CT shoulder slice once kept a 20-point fragment
    of a 1600-point skin contour)."""
    for _ in range(8):
        crossings = self_intersections(x)
        if not len(crossings):
            return x
        i, j = crossings[0]
        inner = x[i + 1 : j + 1]
        outer = np.vstack([x[: i + 1], x[j + 1 :]])
        keep_outer = len(inner) < 5 or (len(outer) >= 5 and abs(signed_area(outer)) >= abs(signed_area(inner)))
        x = outer if keep_outer else inner
    return x


def _uncovered(rough: np.ndarray, x: np.ndarray, reach: float) -> np.ndarray:
    """Per point of the (resampled) rough polygon: whether the fitted contour ``x`` passes
    further than the leash from it.  Every fitted point is held within the leash of the
    polygon, but not every stretch of the polygon keeps a fitted contour near it: where loops
    were cut off, part of the structure is gone, and no point is left to be marked weak."""
    import workbench.segmentation._snake_kernels as kernels

    # the fitted *points* are tested, not its polyline: 1 px of slack covers their spacing
    return kernels.uncovered(rough, x, reach + 2.0)


def _energy(x: np.ndarray, strength: np.ndarray, params: SnakeParameters) -> float:
    """Mean energy per point: membrane and thin-plate terms minus the edge strength (when
    ``strength`` still belongs to these points)."""
    import workbench.segmentation._snake_kernels as kernels

    stretch, bend = kernels.internal_energy(x)
    external = strength.sum() if len(strength) == len(x) else 0.0
    return float((params.elasticity * stretch + params.rigidity * bend - external) / max(len(x), 1))
