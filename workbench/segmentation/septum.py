"""Thin septa between two structures of one tissue: found by a line filter integrated along
them and through the neighbouring slices, then drawn into the image with a contrast a snake
sees.

On CT the fascia septum between two muscle groups is a line thinner than the blur, a few tens
of HU above the muscles and about half the noise per pixel: the snake's search along one
normal cannot find it, and where it does, the edge is so much weaker than the contour's bone
and fat edges that its confidence stays near zero.  Averaged along its length and through the
slices (a septum is a sheet) the line stands out.  :func:`slab_septa`, run once per slab by
:func:`workbench.segmentation.segment.segment_document`, draws every septum it detects into the smoothed
slices with a contrast of ``septum_gain`` robust SDs of the tissue, before the Sobel gradient.
The snake is unchanged: it meets a clear bright line, whose near flank its region gate accepts
(the structure's tissue inside, a brighter grey level across) and whose far flank it rejects.

The detector works on the grey levels relative to the structure's own ``c`` (median over the
rough polygons' interiors; robust spread ``s``).  Grey levels further than ``septum_foreign *
s`` from ``c`` (bone, fat, a septum already plain to see, after a 1 px Gaussian so that noise
does not count) and their rim are another tissue and are set to ``c``: they neither leak into
the averages along a line nor end one that runs into them, and their rim is no line.  After a
Gaussian through the slices (sigma ``septum_depth`` slices), per slice and per orientation
``theta`` (``septum_orientations`` of them over 180 degrees):

* ``L`` = the slice smoothed along ``theta`` (Gaussian, sigma ``septum_length`` px) and hardly
  across it (sigma 0.5 px: the septum's profile is kept) -- one FFT product;
* ``P``, ``M`` = ``L`` at ``+-septum_offset`` px across ``theta`` (rounded to whole pixels);
* ``S = min(L - P, L - M) * max(0, 1 - ((P - c)^2 + (M - c)^2) / T^2)``, ``T =
  region_tolerance * s'``: brighter than *both* sides, so a step edge gives nothing, and only
  between two sides of the structure's tissue.  ``s'`` is the tissue's spread after the 1 px
  Gaussian (at most ``s``): the sides are smoothed values, and in raw spreads, which grow with
  the pixel noise, the blurred fat beside a muscle passed for muscle at 30 HU of CT noise
  (false septa along the muscles' rims; variant phantom, extensors p90 6.2 px).

The strongest orientation wins.  Its significance ``z = S / sigma`` (``sigma``: the robust
spread of ``L - P`` over the polygons' interiors -- the filter's own noise, however correlated
the image noise is) gives a confidence ``clip((z - septum_threshold) / (septum_saturation -
septum_threshold), 0, 1)``, spread over the septum's flanks by a dilation of half the side
offset.  What is drawn is ``septum_gain * s * confidence * (S / peak)^septum_sharpness``, with
``peak`` the 3 x 3 maximum of ``S``: the septum's own profile, narrowed so that the flanks the
snake finds lie near the septum's edges, where the structures end.

Hand-written because neither OpenCV nor scikit-image offers an oriented line detector that is
blind to step edges and to other tissues; the filtering itself is scipy's FFT and OpenCV's
blur and dilations.  Cost: about 3 ms per 200 x 200 px slice region with eight orientations
(half of it the nine FFTs), once per slab -- 2-3 % of ``workbench segment`` on the phantom.
Arrays are ``(z, y, x)``.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass

import numpy as np

from workbench.contours import box_around
from workbench.errors import WorkbenchError

SEPTUM_POLARITIES = ("bright", "dark")
_ACROSS_SIGMA = 0.5  # px: the rotated kernel samples the pixel grid smoothly and keeps the profile
_PEAK_WINDOW = 3  # px: the local peak of the strength across a line (for the sharpening)
_MIN_NOISE_SAMPLES = 50


@dataclass(frozen=True)
class SeptumFilter:
    """The detector's settings (``septum_*`` preset parameters, ``region_tolerance``); see
    ``workbench/data/presets.toml``."""

    gain: float = 20.0
    length: float = 3.0
    depth: float = 2.0
    offset: float = 3.0
    orientations: int = 8
    foreign: float = 4.0
    tolerance: float = 3.0
    threshold: float = 2.0
    saturation: float = 4.0
    sharpness: float = 3.0
    polarity: str = "bright"

    def __post_init__(self):
        if self.polarity not in SEPTUM_POLARITIES:
            raise WorkbenchError(f"septum_polarity must be one of {', '.join(SEPTUM_POLARITIES)}, got {self.polarity!r}")
        if self.gain < 0:
            raise WorkbenchError(f"septum_gain must be >= 0, got {self.gain}")
        if self.orientations < 2:
            raise WorkbenchError(f"septum_orientations must be >= 2, got {self.orientations}")
        for name in ("length", "offset", "foreign", "tolerance", "sharpness"):
            if getattr(self, name) <= 0:
                raise WorkbenchError(f"septum_{name} must be > 0, got {getattr(self, name)}")
        if self.depth < 0:
            raise WorkbenchError(f"septum_depth must be >= 0, got {self.depth}")
        if not self.saturation > self.threshold:
            raise WorkbenchError(f"septum_saturation ({self.saturation}) must exceed septum_threshold ({self.threshold})")

    @classmethod
    def from_parameters(cls, params) -> "SeptumFilter":
        """The filter of a :class:`workbench.segmentation.snake.SnakeParameters`: each setting is its
        ``septum_<name>`` parameter, the tolerance its ``region_tolerance`` (3 if unset)."""
        names = [f.name for f in dataclasses.fields(cls) if f.name != "tolerance"]
        tolerance = params.region_tolerance if params.region_tolerance > 0 else 3.0
        return cls(tolerance=tolerance, **{name: getattr(params, f"septum_{name}") for name in names})

    @property
    def radius(self) -> int:
        """Pixels of context the in-plane filter reads on each side of a result pixel."""
        return int(np.ceil(3.0 * self.length + self.offset)) + 1

    @property
    def depth_radius(self) -> int:
        """Slices of context the through-slice smoothing reads on each side."""
        return int(np.ceil(2.5 * self.depth)) if self.depth > 0 else 0


# ----------------------------------------------------------------------------------------------
# the structure's tissue
# ----------------------------------------------------------------------------------------------
def interior_mask(shape, polygons, *, inset: float) -> np.ndarray:
    """Pixels of ``shape`` inside any of the ``(row, col)`` polygons and at least ``inset`` px
    from their outline: the structure even where a rough outline strays into its neighbours."""
    import cv2

    filled = np.zeros(shape, dtype=np.uint8)
    for polygon in polygons:
        points = [np.rint(np.asarray(polygon, float)[:, ::-1] * 16.0).astype(np.int32)]  # (col, row), 4 fractional bits
        cv2.fillPoly(filled, points, 1, lineType=cv2.LINE_8, shift=4)
    if inset <= 0:
        return filled.astype(bool)
    return cv2.distanceTransform(filled, cv2.DIST_L2, cv2.DIST_MASK_3) >= inset


def tissue_level(values: np.ndarray) -> tuple[float, float]:
    """Robust grey level of a structure's pixels: median and 1.4826 MAD (at least 1e-6)."""
    values = np.asarray(values, dtype=np.float64).ravel()
    if not len(values):
        raise WorkbenchError("no pixels to learn the structure's grey level from")
    centre = float(np.median(values))
    spread = 1.4826 * float(np.median(np.abs(values - centre)))
    return centre, max(spread, 1e-6)


# ----------------------------------------------------------------------------------------------
# the detector
# ----------------------------------------------------------------------------------------------
def line_strength(volume, tissue, septum: SeptumFilter, *, noise_mask=None, slices=None):
    """Septum strength ``S`` and its significance ``z`` (``(Z, Y, X)`` float32 each; zero on
    slices not evaluated).

    Parameters
    ----------
    volume : (Z, Y, X) or (Y, X) array_like
        Grey slices (a 2-D image is one slice); the through-slice smoothing runs over ``Z``, so
        pass a few slices of context beyond those needed (``septum.depth_radius``).
    tissue : (float, float)
        The structure's grey level and robust spread (:func:`tissue_level`).
    noise_mask : bool array like ``volume``, optional
        Pixels of the structure's interior, where the filter's noise is measured; default (or
        fewer than 50 pixels): every pixel of the tissue (not another one, see below).
    slices : (start, stop), optional
        Evaluate only these slices (the others are context for the through-slice smoothing).
    """
    image = np.asarray(volume, dtype=np.float32)
    flat = image.ndim == 2
    if flat:
        image = image[None]
        noise_mask = None if noise_mask is None else np.asarray(noise_mask)[None]
    if image.ndim != 3:
        raise WorkbenchError(f"septum detection needs (z, y, x) or (y, x) grey data, got shape {image.shape}")
    centre, spread = float(tissue[0]), max(float(tissue[1]), 1e-6)
    limit = septum.foreign * spread
    # dark septa are bright ones of the mirrored image
    values = (image - np.float32(centre)) * np.float32(1.0 if septum.polarity == "bright" else -1.0)
    smooth = _lightly_smoothed(values)
    foreign = _foreign(smooth, limit)
    if noise_mask is None or np.count_nonzero(noise_mask) < _MIN_NOISE_SAMPLES:
        noise_mask = ~foreign
    # the side tolerance below in spreads of the smoothed tissue (the module docstring's s')
    side_spread = spread
    if np.count_nonzero(noise_mask) >= _MIN_NOISE_SAMPLES:
        side_spread = min(spread, max(_robust_sigma(smooth[noise_mask]), 1e-6))
    # another tissue (bone, fat; a septum already plain to see) counts as the structure's own
    # level, so that it neither leaks into the averages along a line nor ends one that runs
    # into it, and its rim is no line
    values[foreign] = 0.0
    values = _smooth_through_slices(values, septum.depth)
    tolerance = np.float32(-1.0 / (septum.tolerance * side_spread) ** 2)
    strength = np.zeros_like(values)
    noise = []
    bank = _kernel_bank(values.shape[1:], septum.length, septum.orientations, septum.offset)
    line, weight, other = (np.empty(values.shape[1:], np.float32) for _ in range(3))
    start, stop = (0, len(values)) if slices is None or flat else slices
    for k in range(start, stop):
        # the filter's own noise, measured where the tissue is (every 8th pixel of every
        # other orientation is plenty)
        samples = np.flatnonzero(noise_mask[k])[::8]
        for i, (along, plus, minus) in enumerate(_oriented_smoothings(values[k], bank)):
            np.subtract(along, plus, out=line)
            if i % 2 == 0:
                noise.append(line.ravel()[samples])
            np.minimum(line, np.subtract(along, minus, out=weight), out=line)
            # both sides within the tissue's tolerance T (values are centred on the tissue):
            # weight 1 - (P^2 + M^2) / T^2, at least 0
            np.square(plus, out=weight)
            weight += np.square(minus, out=other)
            weight *= tolerance
            weight += 1.0
            line *= np.maximum(weight, 0.0, out=weight)
            np.maximum(strength[k], line, out=strength[k])
    sigma = _robust_sigma(np.concatenate(noise)) if noise else 1.0
    significance = strength / np.float32(max(sigma, 1e-6))
    if flat:
        return strength[0], significance[0]
    return strength, significance


def render_septa(volume, tissue, septum: SeptumFilter, *, noise_mask=None, slices=None) -> np.ndarray:
    """What to add to ``volume`` to make its septa plain to a snake: each detected septum with
    a contrast of ``septum.gain`` tissue spreads (a faint septum as clearly as a plain one)
    times its confidence, in the shape of its own profile narrowed across the line; negative
    for ``polarity = "dark"``.  Same shape as ``volume``; arguments as :func:`line_strength`."""
    import cv2

    strength, significance = line_strength(volume, tissue, septum, noise_mask=noise_mask, slices=slices)
    flat = strength.ndim == 2
    strength, significance = (strength[None], significance[None]) if flat else (strength, significance)
    confidence = np.clip((significance - septum.threshold) / (septum.saturation - septum.threshold), 0.0, 1.0)
    # the significance peaks on the centre line; the flanks (within half the side offset) are
    # as much the septum as its centre
    reach = max(1, int(np.ceil(septum.offset / 2.0)))
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * reach + 1, 2 * reach + 1))
    window = np.ones((_PEAK_WINDOW, _PEAK_WINDOW), np.uint8)
    rendering = np.empty_like(strength)
    for k in range(len(strength)):
        positive = np.maximum(strength[k], 0.0)
        peak = cv2.dilate(positive, window)
        profile = positive / np.maximum(peak, 1e-6)
        rendering[k] = cv2.dilate(confidence[k].astype(np.float32), disk) * profile**septum.sharpness
    rendering *= np.float32(septum.gain * (tissue[1] if septum.polarity == "bright" else -tissue[1]))
    return rendering[0] if flat else rendering


def slab_septa(volume, params, slab, polygons) -> np.ndarray:
    """:func:`render_septa` for the ``(first, stop)`` slices of ``volume`` (a
    :class:`workbench.volume.Volume`, slices along axis 0) and one preset's ``params``: what
    :func:`workbench.segmentation.segment.segment_document` adds to the smoothed grey slices before the
    snake's gradient (zero where no septum is detected, and everywhere for ``septum_gain`` 0).

    ``polygons`` maps slice index -> the preset's rough ``(row, col)`` polygons on it: the
    tissue (grey level, spread, the filter's noise) is learnt over their interiors deeper than
    ``region_inset``, and only the snakes' search boxes around them are filtered.  The
    through-slice smoothing reads ``septum.depth_radius`` slices beyond the slab."""
    from workbench.segmentation.preprocess import to_grey

    septum = params.septum_filter()
    first, stop = slab
    depth, height, width = volume.shape[:3]
    out = np.zeros((stop - first, height, width), dtype=np.float32)
    drawn = {k: [np.asarray(p, float) for p in polygons.get(k, ())] for k in range(first, stop)}
    drawn = {k: v for k, v in drawn.items() if v}
    if not drawn or params.septum_gain <= 0:
        return out
    (r0, r1), (c0, c1) = _union_box(
        [box_around(p, (height, width), params.leash_reach + 8.0) for v in drawn.values() for p in v], septum.radius, (height, width)
    )
    low, high = max(first - septum.depth_radius, 0), min(stop + septum.depth_radius, depth)
    part = volume.with_array(volume.array[low:high, r0:r1, c0:c1])
    grey = to_grey(part, channel=params.channel, colour=params.colour).array
    masks = np.zeros(grey.shape, dtype=bool)
    for k, shapes in drawn.items():
        masks[k - low] = interior_mask(grey.shape[1:], [p - (r0, c0) for p in shapes], inset=params.region_inset)
    if not masks.any():  # polygons too small for a deep interior: all of them
        for k, shapes in drawn.items():
            masks[k - low] = interior_mask(grey.shape[1:], [p - (r0, c0) for p in shapes], inset=0.0)
    if not masks.any():
        return out
    rendering = render_septa(grey, tissue_level(grey[masks]), septum, noise_mask=masks, slices=(first - low, stop - low))
    out[:, r0:r1, c0:c1] = rendering[first - low : stop - low]
    return out


def _union_box(boxes, margin: int, shape):
    (r0, r1), (c0, c1) = boxes[0]
    for (a0, a1), (b0, b1) in boxes[1:]:
        r0, r1, c0, c1 = min(r0, a0), max(r1, a1), min(c0, b0), max(c1, b1)
    return (max(r0 - margin, 0), min(r1 + margin, shape[0])), (max(c0 - margin, 0), min(c1 + margin, shape[1]))


# ----------------------------------------------------------------------------------------------
# pieces
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Bank:
    """Frequency responses of the oriented smoothings for one slice shape, and where each
    orientation's two sides lie."""

    responses: np.ndarray  # (orientations, H, W // 2 + 1) float32, H x W the padded shape
    sides: tuple  # per orientation: the + side's whole-pixel (row, col) offset
    shape: tuple[int, int]  # the slice's
    padded: tuple[int, int]
    pad: int  # px of replicated border around the slice: filter reach plus side offset


@functools.lru_cache(maxsize=32)
def _kernel_bank(shape, length: float, orientations: int, offset: float) -> _Bank:
    """Gaussian of ``length`` px along each orientation and 0.5 px across, as its (analytic)
    frequency response.  The sides are ``offset`` px along the normal rounded to whole pixels
    (crops of the filtered, padded slice: no interpolation; a side a few degrees off the
    normal still lies beyond the septum)."""
    from scipy import fft

    sides = []
    for i in range(orientations):
        angle = np.pi * i / orientations
        sides.append((int(round(offset * np.cos(angle))), int(round(offset * np.sin(angle)))))
    pad = int(np.ceil(3.0 * length)) + max(max(abs(r), abs(c)) for r, c in sides) + 1
    # padded to a multiple of 16 first: crops of similar size share one bank
    padded = tuple(fft.next_fast_len(-(-(n + 2 * pad) // 16) * 16, real=True) for n in shape)
    f_row = np.fft.fftfreq(padded[0])[:, None]  # cycles per px
    f_col = np.fft.rfftfreq(padded[1])[None, :]
    responses = []
    for i in range(orientations):
        angle = np.pi * i / orientations
        across = f_row * np.cos(angle) + f_col * np.sin(angle)
        along = -f_row * np.sin(angle) + f_col * np.cos(angle)
        responses.append(np.exp(-2.0 * np.pi**2 * ((length * along) ** 2 + (_ACROSS_SIGMA * across) ** 2)))
    return _Bank(np.stack(responses).astype(np.float32), tuple(sides), tuple(shape), padded, pad)


def _oriented_smoothings(image: np.ndarray, bank: _Bank):
    """Per orientation of ``bank``: ``image`` smoothed along it, and the same at its two sides
    (views into one filtered, padded slice; edges replicated)."""
    import cv2
    from scipy import fft

    pad = bank.pad
    height, width = bank.shape
    padded = cv2.copyMakeBorder(image, pad, bank.padded[0] - height - pad, pad, bank.padded[1] - width - pad, cv2.BORDER_REPLICATE)
    spectrum = fft.rfft2(padded)
    product = np.empty_like(spectrum)
    for response, (d_row, d_col) in zip(bank.responses, bank.sides):
        smooth = fft.irfft2(np.multiply(spectrum, response, out=product), s=bank.padded, overwrite_x=True)

        def crop(r, c):
            return smooth[pad + r : pad + r + height, pad + c : pad + c + width]

        yield crop(0, 0), crop(d_row, d_col), crop(-d_row, -d_col)


def _lightly_smoothed(values: np.ndarray) -> np.ndarray:
    """``values`` ``(Z, Y, X)`` after a 1 px Gaussian per slice: the noise must not trigger the
    test for another tissue."""
    import cv2

    return np.stack([cv2.GaussianBlur(image, (0, 0), 1.0, borderType=cv2.BORDER_REPLICATE) for image in values])


def _foreign(smooth: np.ndarray, limit: float) -> np.ndarray:
    """Pixels of another tissue: of the lightly smoothed values (:func:`_lightly_smoothed`)
    further than ``limit`` from the tissue, and their immediate neighbours (the blurred rim)."""
    import cv2

    ring = np.ones((3, 3), np.uint8)
    foreign = np.empty(smooth.shape, dtype=bool)
    for k, image in enumerate(smooth):
        far = (np.abs(image) > limit).view(np.uint8)
        foreign[k] = cv2.dilate(far, ring).view(bool)
    return foreign


def _smooth_through_slices(volume: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian of ``sigma`` slices along ``z``, end slices replicated."""
    if sigma <= 0 or len(volume) == 1:
        return volume
    radius = int(np.ceil(2.5 * sigma))
    weights = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    weights = (weights / weights.sum()).astype(np.float32)
    index = np.clip(np.arange(-radius, len(volume) + radius), 0, len(volume) - 1)
    out = np.zeros_like(volume)
    for j, weight in enumerate(weights):
        out += weight * volume[index[j : j + len(volume)]]
    return out


def _robust_sigma(values: np.ndarray, *, samples: int = 20000) -> float:
    """1.4826 MAD of (at most ``samples`` evenly picked) ``values``."""
    if not len(values):
        return 1.0
    values = values[:: max(1, len(values) // samples)]
    return 1.4826 * float(np.median(np.abs(values - np.median(values))))
