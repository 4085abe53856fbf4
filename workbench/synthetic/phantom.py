"""A synthetic forearm phantom with exact ground truth, in two modalities.

The anatomy is a set of implicit fields ``f(x, y, z)`` in world millimetres (positive inside,
approximately a signed distance near the boundary), varying smoothly along the limb axis z:

* skin (outer body surface), subcutaneous fat under a skin layer, the deep-fascia compartment;
* two muscle groups (``flexors``, ``extensors``) filling the compartment, touching only across a
  thin fascia septum that runs through both bones (the interosseous membrane);
* ``radius`` and ``ulna`` with a cortical shell and marrow.

Both modalities sample the same fields: a CT-like volume (HU + 1024 as uint16, partial volume,
blur, noise, anisotropic spacing) on the world grid, and a cryosection-like RGB stack (tissue
colours, fibre texture in muscle, lobules in fat, blue embedding medium, illumination gradient,
noise) on its own grid, misaligned by a known affine.  Ground truth: label volumes, boundary
polylines per slice (zero level sets, sub-pixel) and the rough polygons an anatomist would draw.
Everything is deterministic from the seed; other seeds give other shapes.

Two *makes* share the code (``PhantomSpec.make``; :data:`MAKES`):

* ``standard`` -- the project's phantom (its tables :data:`HU`, :data:`COLOURS`);
* ``variant`` -- a phantom of another make, for checking that nothing was tuned to the first:
  finer and different grids, other grey levels and colours (white cortex against yellow fat of
  the same luminance, as in real cryosections, and yellow marrow), a cortex 2-5 px thick that
  differs per bone, the ulna subcutaneous (its cortex borders the fat), the whole anatomy
  rotated in the slice plane, and rough polygons drawn loosely: vertices from inside the
  cortex (or, for soft tissue, a few px inside) to 6 px outside.

Hand-written because no library generates anatomical phantoms with exact boundaries.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from workbench.contours import FORMAT, resample_closed, self_intersections, signed_area
from workbench.volume import Volume
from workbench.geometry import apply_matrix, invert

LABELS = {"skin": 1, "fat": 2, "flexors": 3, "extensors": 4, "fascia": 5, "radius": 6, "radius_marrow": 7, "ulna": 8, "ulna_marrow": 9}
#: structures with ground-truth boundaries and rough polygons, and the preset that fits them
STRUCTURES = {"skin": "skin", "flexors": "muscle", "extensors": "muscle", "radius": "bone", "ulna": "bone"}
HU = {"air": -1000.0, "skin": 30.0, "fat": -100.0, "muscle": 45.0, "fascia": 95.0, "cortex": 1400.0, "marrow": -30.0}
COLOURS = {  # sRGB 0-255 of frozen tissue in a cryosection photograph
    "medium": (38, 64, 150),
    "skin": (214, 170, 150),
    "fat": (232, 204, 122),
    "muscle": (142, 40, 42),
    "fascia": (226, 214, 200),
    "cortex": (238, 232, 214),
    "marrow": (196, 122, 70),
}

#: the variant make's tissue tables (see the module docstring)
HU_VARIANT = {"air": -1000.0, "skin": 40.0, "fat": -80.0, "muscle": 55.0, "fascia": 80.0, "cortex": 1100.0, "marrow": 10.0}
COLOURS_VARIANT = {  # cortex and fat: equal luminance (214), blue differs by 55 levels
    "medium": (52, 88, 120),
    "skin": (226, 182, 160),
    "fat": (236, 214, 150),
    "muscle": (160, 58, 50),
    "fascia": (220, 210, 196),
    "cortex": (222, 212, 205),
    "marrow": (216, 170, 92),
}


@dataclass(frozen=True)
class PhantomSpec:
    """Sizes of the two grids (``(z, y, x)`` order, mm) and the imaging parameters."""

    length_mm: float = 40.0
    ct_shape: tuple[int, int, int] = (16, 192, 192)
    ct_spacing: tuple[float, float, float] = (2.5, 0.5, 0.5)
    cryo_shape: tuple[int, int, int] = (16, 200, 200)
    cryo_spacing: tuple[float, float, float] = (2.4, 0.48, 0.48)
    ct_blur_mm: tuple[float, float, float] = (0.8, 0.35, 0.35)
    ct_noise_hu: float = 12.0
    cryo_noise: float = 4.0
    skin_mm: float = 1.6
    fat_mm: float = 4.0
    septum_mm: float = 0.6
    cortex_mm: float = 2.0
    #: ``standard`` or ``variant`` (:data:`MAKES`): tissue tables, anatomy and polygon style
    make: str = "standard"


def variant_spec(**changes) -> PhantomSpec:
    """The grids and imaging of the ``variant`` make (``changes`` override fields)."""
    values = dict(
        length_mm=36.0, ct_shape=(14, 160, 172), ct_spacing=(2.0, 0.55, 0.55), cryo_shape=(14, 176, 184),
        cryo_spacing=(2.1, 0.52, 0.52), ct_blur_mm=(0.7, 0.3, 0.3), ct_noise_hu=15.0, cryo_noise=5.0,
        skin_mm=1.4, fat_mm=3.6, septum_mm=0.7, cortex_mm=1.8, make="variant",
    )
    return PhantomSpec(**(values | changes))


#: make -> (Hounsfield table, cryosection colour table)
MAKES = {"standard": (HU, COLOURS), "variant": (HU_VARIANT, COLOURS_VARIANT)}


def tissue_tables(spec: PhantomSpec) -> tuple[dict, dict]:
    """The Hounsfield and sRGB colour tables of the phantom's make."""
    if spec.make not in MAKES:
        raise ValueError(f"unknown phantom make {spec.make!r} ({', '.join(MAKES)})")
    return MAKES[spec.make]


@dataclass
class Phantom:
    """A generated phantom: volumes, label volumes, truth and rough contour documents."""

    spec: PhantomSpec
    seed: int
    ct: Volume
    ct_labels: Volume
    cryo: Volume
    cryo_labels: Volume
    cryo_to_ct: np.ndarray
    truth: dict = field(default_factory=dict)  # modality -> contour document (dict)
    rough: dict = field(default_factory=dict)
    landmarks: dict = field(default_factory=dict)  # modality -> {label: (x, y, z) mm, as picked}


# ----------------------------------------------------------------------------------------------
# anatomy as implicit fields
# ----------------------------------------------------------------------------------------------
class Anatomy:
    """Random-but-plausible forearm geometry drawn from ``seed``; evaluates fields at points."""

    def __init__(self, seed: int, spec: PhantomSpec):
        rng = np.random.default_rng(seed)
        jitter = lambda scale: 1.0 + scale * rng.uniform(-1, 1)  # noqa: E731
        self.spec = spec
        self.body_axes = (34.0 * jitter(0.08), 27.0 * jitter(0.08))
        self.taper = 0.12 * jitter(0.3)
        self.body_modes = [(k, 0.035 * rng.uniform(0.3, 1.0) / (k - 1), rng.uniform(0, 2 * np.pi)) for k in (2, 3, 4, 5)]
        self.body_twist = 0.15 * rng.uniform(-1, 1)
        self.radius = dict(centre=(-10.0 * jitter(0.1), -3.0 + rng.uniform(-1, 1)), size=6.5 * jitter(0.08), drift=(2.0, 0.5))
        self.ulna = dict(centre=(10.0 * jitter(0.1), -5.0 + rng.uniform(-1, 1)), size=5.8 * jitter(0.08), drift=(-1.0, 1.0))
        self.bone_modes = [(2, 0.06 * rng.uniform(0.3, 1), rng.uniform(0, 2 * np.pi)), (3, 0.03 * rng.uniform(0.3, 1), rng.uniform(0, 2 * np.pi))]
        self.rotation = 0.0  # radians: the anatomy's frame turned in the slice plane
        self.radius["cortex"] = self.ulna["cortex"] = spec.cortex_mm
        if spec.make == "variant":
            # drawn after the standard make's numbers, which therefore stay as they were
            self.rotation = rng.uniform(0.35, 0.9) * rng.choice([-1.0, 1.0])
            self.body_axes = (31.0 * jitter(0.06), 25.0 * jitter(0.06))
            self.taper = 0.04 * jitter(0.3)
            # an ulna under the skin: its cortex reaches through the compartment into the fat
            self.ulna.update(size=5.2 * jitter(0.06), drift=(-0.8, 0.6))
            depth = spec.skin_mm + 0.5 * spec.fat_mm + 0.6 + self.ulna["size"] * 0.85 * (1 - 0.1)
            self.ulna["centre"] = (9.0 * jitter(0.1), -self.body_axes[1] + depth)
            self.radius.update(size=6.8 * jitter(0.06), centre=(-11.0 * jitter(0.08), 1.0 + rng.uniform(-1, 1)))
            low, high = 2.2 * spec.ct_spacing[1], 4.6 * spec.ct_spacing[1]
            self.radius["cortex"], self.ulna["cortex"] = (float(c) for c in rng.uniform(low, high, 2))

    def _u(self, z):
        return np.clip(z / self.spec.length_mm, 0.0, 1.0)

    def _star(self, x, y, cx, cy, a, b, rotation, modes):
        dx, dy = x - cx, y - cy
        rho = np.hypot(dx, dy)
        theta = np.arctan2(dy, dx) - rotation

        def boundary(t):
            r = a * b / np.sqrt((b * np.cos(t)) ** 2 + (a * np.sin(t)) ** 2)
            for k, amplitude, phase in modes:
                r = r * (1.0 + amplitude * np.cos(k * t + phase))
            return r

        eps = 1e-3
        r = boundary(theta)
        slope = (boundary(theta + eps) - boundary(theta - eps)) / (2 * eps)
        return (r - rho) / np.sqrt(1.0 + (slope / np.maximum(r, 1e-9)) ** 2)

    def body_centre(self, z):
        u = self._u(z)
        return 0.6 * np.sin(2 * u), 0.4 * u

    def body(self, x, y, z):
        u = self._u(z)
        a, b = self.body_axes
        shrink = 1.0 - self.taper * u
        return self._star(x, y, *self.body_centre(z), a * shrink, b * shrink, self.body_twist * u, self.body_modes)

    def _bone_centre(self, bone, z):
        u = self._u(z)
        (cx, cy), (ux, uy) = bone["centre"], bone["drift"]
        return cx + ux * u, cy + uy * u

    def bone(self, bone, x, y, z):
        u = self._u(z)
        cx, cy = self._bone_centre(bone, z)
        size = bone["size"] * (1.0 - 0.1 * u)
        return self._star(x, y, cx, cy, size, 0.85 * size, 0.3 + 0.2 * u, self.bone_modes)

    def _named_bone(self, name: str) -> dict:
        if name not in ("radius", "ulna"):
            raise ValueError(f"the phantom has no bone {name!r} (radius, ulna)")
        return getattr(self, name)

    def bone_axis(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """The centre line of bone ``name`` (``radius`` or ``ulna``) as its ``(x, y, z)`` mm
        points at z = 0 and z = length: the cross-sections' centre drifts linearly along z."""
        bone, length = self._named_bone(name), self.spec.length_mm
        return (np.array([*self._to_world(*self._bone_centre(bone, 0.0)), 0.0]),
                np.array([*self._to_world(*self._bone_centre(bone, length)), length]))

    def bone_field(self, name: str, points) -> np.ndarray:
        """The field of bone ``name`` at ``(x, y, z)`` mm points: about the signed distance (mm)
        to its outer surface near it, positive inside."""
        points = np.asarray(points, float).reshape(-1, 3)
        return self.bone(self._named_bone(name), *self._to_anatomy(points[:, 0], points[:, 1]), points[:, 2])

    def septum(self, x, y, z):
        """Signed distance (mm) to the line through both bone centres (+ on the dorsal side)."""
        rx, ry = self._bone_centre(self.radius, z)
        ux, uy = self._bone_centre(self.ulna, z)
        tx, ty = ux - rx, uy - ry
        norm = np.hypot(tx, ty)
        return ((x - rx) * ty - (y - ry) * tx) / norm

    def _to_anatomy(self, x, y):
        """World ``(x, y)`` mm -> the anatomy's own frame (turned by ``rotation``)."""
        if self.rotation == 0.0:
            return x, y
        c, s = np.cos(self.rotation), np.sin(self.rotation)
        return c * x + s * y, -s * x + c * y

    def _to_world(self, x, y):
        if self.rotation == 0.0:
            return x, y
        c, s = np.cos(self.rotation), np.sin(self.rotation)
        return c * x - s * y, s * x + c * y

    def fields(self, x, y, z) -> dict[str, np.ndarray]:
        """Every region's field at the world points (same shape as x)."""
        s = self.spec
        x, y = self._to_anatomy(x, y)
        body = self.body(x, y, z)
        compartment = body - s.skin_mm - s.fat_mm
        septum = self.septum(x, y, z)
        half = s.septum_mm / 2
        radius = self.bone(self.radius, x, y, z)
        ulna = self.bone(self.ulna, x, y, z)
        return {
            "skin": body,
            "fat": body - s.skin_mm,
            "flexors": np.minimum(compartment, -septum - half),
            "extensors": np.minimum(compartment, septum - half),
            "fascia": np.minimum(compartment, half - np.abs(septum)),
            "radius": radius,
            "radius_marrow": radius - self.radius["cortex"],
            "ulna": ulna,
            "ulna_marrow": ulna - self.ulna["cortex"],
        }

    def structure_field(self, name, fields):
        """The field of a named structure as a solid (bones cut the muscles they touch)."""
        if name in ("flexors", "extensors"):
            return np.minimum(fields[name], -np.maximum(fields["radius"], fields["ulna"]))
        return fields[name]


# painting order: later regions cover earlier ones
_LAYERS = [("skin", "skin"), ("fat", "fat"), ("flexors", "muscle"), ("extensors", "muscle"), ("fascia", "fascia"),
           ("radius", "cortex"), ("radius_marrow", "marrow"), ("ulna", "cortex"), ("ulna_marrow", "marrow")]


def _label_map(fields) -> np.ndarray:
    labels = np.zeros(next(iter(fields.values())).shape, dtype=np.uint8)
    for name, _ in _LAYERS:
        labels[fields[name] > 0] = LABELS[name]
    return labels


def _coverage(fields, width) -> dict[str, np.ndarray]:
    return {name: np.clip(0.5 + f / width, 0.0, 1.0) for name, f in fields.items()}


# ----------------------------------------------------------------------------------------------
# sampling the grids
# ----------------------------------------------------------------------------------------------
def _grid_points(volume_shape, spacing, origin, direction, *, z_offset=0.0):
    nz, ny, nx = volume_shape
    k, j, i = np.meshgrid(np.arange(nz) + z_offset, np.arange(ny), np.arange(nx), indexing="ij")
    index = np.stack([k, j, i], axis=-1).astype(float)
    geometry = Volume(np.zeros((1, 1, 1)), spacing=spacing, origin=origin, direction=direction)
    return geometry.index_to_physical(index)


def _sample(anatomy, points, to_world=None):
    if to_world is not None:
        points = apply_matrix(to_world, points)
    return anatomy.fields(points[..., 0], points[..., 1], points[..., 2])


def _rendered_coverage(anatomy, shape, spacing, origin, direction, to_world=None):
    """Partial-volume coverage of every region: in-plane from the field, along z by averaging
    three sub-slices of the voxel."""
    total = None
    for offset in (-1 / 3, 0.0, 1 / 3):
        points = _grid_points(shape, spacing, origin, direction, z_offset=offset)
        cover = _coverage(_sample(anatomy, points, to_world), spacing[2])
        total = cover if total is None else {k: total[k] + cover[k] for k in total}
    return {k: v / 3.0 for k, v in total.items()}


#: regions that tile one region side by side (the compartment: two muscle groups and the septum
#: between them); painted as one layer, see :func:`_composite`
_TILES = ("flexors", "extensors", "fascia")


def _composite(coverage, values, background):
    """Paint the layers in order, each over what lies under it with its coverage.  Regions that
    tile a region side by side are one layer whose colour is their coverage-weighted mix: painted
    one over the other, a pixel half muscle and half septum would show a quarter of the fat
    under both (an over-painting's ``(1 - a) * (1 - b)``), a dark seam of fat between two
    muscles that lie against the septum."""
    shape = next(iter(coverage.values())).shape
    image = np.broadcast_to(np.asarray(background, dtype=float), shape + np.shape(background)).copy()
    colour = image.ndim == len(shape) + 1
    tiles = [(n, t) for n, t in _LAYERS if n in _TILES]
    for name, tissue in _LAYERS:
        if name in _TILES and name != tiles[0][0]:
            continue  # painted with the first of the tiles
        parts = tiles if name in _TILES else [(name, tissue)]
        total = sum(coverage[n] for n, _ in parts)
        alpha = np.clip(total, 0.0, 1.0)
        # the parts' shares of the layer (their coverages overlap only within the blur of rounding)
        share = alpha / np.maximum(total, 1e-12)
        paint = sum((coverage[n] * share)[..., None] * np.asarray(values[t], dtype=float) if colour else coverage[n] * share * values[t] for n, t in parts)
        image = image * (1.0 - (alpha[..., None] if colour else alpha)) + paint
    return image


def _ct(anatomy, spec, rng):
    from scipy.ndimage import gaussian_filter

    origin = _centred_origin(spec.ct_shape, spec.ct_spacing, spec.length_mm)
    coverage = _rendered_coverage(anatomy, spec.ct_shape, spec.ct_spacing, origin, np.eye(3))
    table = tissue_tables(spec)[0]
    hu = _composite(coverage, table, table["air"])
    hu = gaussian_filter(hu, np.asarray(spec.ct_blur_mm) / np.asarray(spec.ct_spacing), mode="nearest")
    hu += rng.normal(0.0, spec.ct_noise_hu, hu.shape)
    stored = np.clip(np.rint(hu + 1024.0), 0, 65535).astype(np.uint16)
    labels = _label_map(_sample(anatomy, _grid_points(spec.ct_shape, spec.ct_spacing, origin, np.eye(3))))
    return Volume(stored, spacing=spec.ct_spacing, origin=origin), Volume(labels, spacing=spec.ct_spacing, origin=origin)


def _centred_origin(shape, spacing, length_mm):
    """Origin of a grid centred on the limb axis in x/y and on the limb's length in z."""
    nz, ny, nx = shape
    dz, dy, dx = spacing
    return (-(nx - 1) * dx / 2, -(ny - 1) * dy / 2, (length_mm - (nz - 1) * dz) / 2)


def _misalignment(rng) -> np.ndarray:
    """cryosection physical (x, y, z) mm -> CT physical mm: a small rotation, scale and shift."""
    from scipy.spatial.transform import Rotation

    angles = np.deg2rad([rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(3, 6) * rng.choice([-1, 1])])
    rotation = Rotation.from_euler("xyz", angles).as_matrix()
    scale = np.diag(1.0 + rng.uniform(-0.02, 0.02, 3))
    matrix = np.eye(4)
    matrix[:3, :3] = rotation @ scale
    matrix[:3, 3] = rng.uniform(-3, 3, 3)
    return matrix


def _cryo(anatomy, spec, rng, to_world):
    import cv2

    origin = _centred_origin(spec.cryo_shape, spec.cryo_spacing, spec.length_mm)
    coverage = _rendered_coverage(anatomy, spec.cryo_shape, spec.cryo_spacing, origin, np.eye(3), to_world)
    points = _grid_points(spec.cryo_shape, spec.cryo_spacing, origin, np.eye(3))
    world = points @ to_world[:3, :3].T + to_world[:3, 3]
    values = {k: np.asarray(v, dtype=float) for k, v in tissue_tables(spec)[1].items()}
    rgb = _composite(coverage, values, values["medium"])
    rgb *= _textures(anatomy, coverage, world, rng)[..., None]
    nz, ny, nx = spec.cryo_shape
    ramp = 1.0 + 0.12 * (np.arange(nx) / nx - 0.5)[None, None, :] - 0.08 * (np.arange(ny) / ny - 0.5)[None, :, None]
    rgb *= ramp[..., None]
    for k in range(nz):
        cv2.GaussianBlur(rgb[k], (0, 0), 0.6, dst=rgb[k])
    rgb += rng.normal(0.0, spec.cryo_noise, rgb.shape)
    image = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
    labels = _label_map(_sample(anatomy, points, to_world))
    return Volume(image, spacing=spec.cryo_spacing, origin=origin), Volume(labels, spacing=spec.cryo_spacing, origin=origin)


def _textures(anatomy, coverage, world, rng) -> np.ndarray:
    """Multiplicative brightness: fibre stipple in muscle, lobule septa in fat."""
    from scipy.ndimage import gaussian_filter
    from scipy.spatial import cKDTree

    fibres = gaussian_filter(rng.normal(0.0, 1.0, world.shape[:3]), (0, 0.8, 0.8))
    fibres *= 0.08 / max(fibres.std(), 1e-9)
    seeds = rng.uniform(-45, 45, (600, 2))
    distance, _ = cKDTree(seeds).query(world[..., :2].reshape(-1, 2), k=2)
    septa = (np.abs(distance[:, 1] - distance[:, 0]) < 0.35).reshape(world.shape[:3])
    muscle = coverage["flexors"] + coverage["extensors"]
    fat = np.clip(coverage["fat"] - muscle - coverage["fascia"], 0, 1)
    return 1.0 + fibres * muscle - 0.12 * septa * fat


# ----------------------------------------------------------------------------------------------
# ground-truth boundaries and rough polygons
# ----------------------------------------------------------------------------------------------
def _truth_document(anatomy, shape, spacing, origin, to_world, *, upsample=2) -> dict:
    from skimage.measure import find_contours

    nz, ny, nx = shape
    fine = np.arange(ny * upsample) / upsample - (upsample - 1) / (2 * upsample)
    fine_cols = np.arange(nx * upsample) / upsample - (upsample - 1) / (2 * upsample)
    contours = []
    geometry = Volume(np.zeros((1, 1, 1)), spacing=spacing, origin=origin)
    for k in range(nz):
        rows, cols = np.meshgrid(fine, fine_cols, indexing="ij")
        index = np.stack([np.full_like(rows, k), rows, cols], axis=-1)
        points = geometry.index_to_physical(index)
        fields = _sample(anatomy, points, to_world)
        for name in STRUCTURES:
            solid = anatomy.structure_field(name, fields)
            for line in find_contours(solid, 0.0):
                if len(line) < 8 or np.abs(line[0] - line[-1]).max() > 1e-6:
                    continue
                pixel = line[:-1] / upsample - (upsample - 1) / (2 * upsample)
                if abs(signed_area(pixel)) < 4.0:
                    continue
                # 0.5 px chords of these smooth curves deviate from them by < 0.005 px
                pixel = resample_closed(pixel, spacing=0.5)
                contours.append({"label": name, "slice": k, "points": np.round(pixel, 3).tolist(), "preset": STRUCTURES[name]})
    return {"format": FORMAT, "axis": "axial", "spacing": list(spacing), "origin": list(origin), "truth": True, "contours": contours}


def rough_polygon(truth: np.ndarray, rng, *, max_offset=6.0, vertices=(8, 16), inset=None) -> np.ndarray:
    """What an anatomist draws: 8-16 vertices near the boundary, each off by up to ``max_offset``
    px -- less around small structures (at most a third of their equivalent radius).  With
    ``inset`` (px) the offsets are drawn from ``[-inset, max_offset]`` instead of
    ``[-max_offset, max_offset]`` (inside up to ``inset``, outside up to ``max_offset``, for
    any size of structure): a loosely drawn polygon, e.g. vertices inside a bone's cortex."""
    dense = resample_closed(truth, count=720)
    if inset is None:
        max_offset = min(max_offset, np.sqrt(abs(signed_area(dense)) / np.pi) / 3.0)
    normals = np.roll(dense, -1, axis=0) - np.roll(dense, 1, axis=0)
    normals = np.column_stack([normals[:, 1], -normals[:, 0]]) / np.linalg.norm(normals, axis=1, keepdims=True)
    if signed_area(dense) < 0:
        normals = -normals
    for attempt in range(50):
        count = int(rng.integers(vertices[0], vertices[1] + 1))
        start = rng.uniform(0, 720 / count)
        picks = (start + np.arange(count) * 720 / count + rng.uniform(-0.2, 0.2, count) * 720 / count).astype(int) % 720
        picks = np.sort(picks)
        scale = max_offset if attempt < 25 else max_offset / 2
        low = -scale if inset is None else -inset * scale / max_offset
        offsets = rng.uniform(low, scale, count)
        polygon = dense[picks] + offsets[:, None] * normals[picks]
        if not len(self_intersections(polygon)) and abs(signed_area(polygon)) > 0.3 * abs(signed_area(dense)):
            return np.round(polygon, 2)
    return np.round(dense[:: 720 // vertices[0]], 2)


def _rough_document(truth_doc: dict, rng, insets=None) -> dict:
    """Rough polygons for every truth contour; ``insets`` (label -> px) draws them loosely
    (:func:`rough_polygon`'s ``inset``)."""
    contours = []
    for contour in truth_doc["contours"]:
        inset = None if insets is None else insets[contour["label"]]
        polygon = rough_polygon(np.asarray(contour["points"]), rng, inset=inset)
        contours.append({"label": contour["label"], "slice": contour["slice"], "points": polygon.tolist(), "preset": contour["preset"]})
    return {key: value for key, value in truth_doc.items() if key not in ("contours", "truth")} | {"contours": contours}


# ----------------------------------------------------------------------------------------------
# public API
# ----------------------------------------------------------------------------------------------
def make_phantom(seed: int = 0, spec: PhantomSpec | None = None, *, make: str | None = None) -> Phantom:
    """Generate the two-modality forearm phantom deterministically from ``seed``.

    ``make="variant"`` (or a ``spec`` with that make, e.g. :func:`variant_spec`) gives the
    phantom of another make described in the module docstring."""
    if spec is None:
        spec = variant_spec() if make == "variant" else PhantomSpec()
    elif make is not None and make != spec.make:
        spec = PhantomSpec(**(asdict(spec) | {"make": make}))
    tissue_tables(spec)
    anatomy = Anatomy(seed, spec)
    rng = np.random.default_rng([seed, 1])
    cryo_to_ct = _misalignment(rng)
    ct, ct_labels = _ct(anatomy, spec, rng)
    cryo, cryo_labels = _cryo(anatomy, spec, rng, cryo_to_ct)
    truth = {
        "ct": _truth_document(anatomy, spec.ct_shape, spec.ct_spacing, ct.origin, None),
        "cryo": _truth_document(anatomy, spec.cryo_shape, spec.cryo_spacing, cryo.origin, cryo_to_ct),
    }
    rough = {}
    for i, (modality, doc) in enumerate(truth.items()):
        insets = None
        if spec.make == "variant":
            pixel = (spec.ct_spacing if modality == "ct" else spec.cryo_spacing)[1]
            # bones: vertices anywhere in the cortex, down to the marrow; soft tissue: 3 px in
            insets = {name: 3.0 for name in STRUCTURES} | {bone: getattr(anatomy, bone)["cortex"] / pixel for bone in ("radius", "ulna")}
        rough[modality] = _rough_document(doc, np.random.default_rng([seed, 2, i]), insets)
    landmarks = _landmarks(anatomy, cryo_to_ct, np.random.default_rng([seed, 3]))
    return Phantom(spec, seed, ct, ct_labels, cryo, cryo_labels, cryo_to_ct, truth, rough, landmarks)


#: root-mean-square picking error (mm) of the phantom's landmarks
PICKING_ERROR_MM = 0.5


def _landmarks(anatomy, cryo_to_ct, rng) -> dict:
    """Anatomical feature points an anatomist would pick in both modalities: the centres of
    radius and ulna and four skin points (left, front, right, back of the body centre) at
    three levels along the limb, each picked with ``PICKING_ERROR_MM`` RMS error.  CT physical
    space is the world; cryosection points are the world mapped by ``inv(cryo_to_ct)``."""
    world = {}
    for name, u in (("proximal", 0.15), ("middle", 0.5), ("distal", 0.85)):
        z = u * anatomy.spec.length_mm
        for bone in ("radius", "ulna"):
            world[f"{bone}_{name}"] = (*anatomy._to_world(*anatomy._bone_centre(getattr(anatomy, bone), z)), z)
        for side, angle in (("left", 0.0), ("front", 90.0), ("right", 180.0), ("back", 270.0)):
            world[f"skin_{side}_{name}"] = _skin_point(anatomy, z, np.deg2rad(angle))
    points = np.array(list(world.values()))
    cryo = apply_matrix(invert(cryo_to_ct), points)
    sigma = PICKING_ERROR_MM / np.sqrt(3)
    picked = {
        "ct": points + rng.normal(0, sigma, points.shape),
        "cryo": cryo + rng.normal(0, sigma, points.shape),
    }
    return {modality: dict(zip(world, np.round(values, 4).tolist())) for modality, values in picked.items()}


def _skin_point(anatomy, z, angle):
    """Where the ray from the body's centre line at angle ``angle`` leaves the skin (bisection)."""
    cx, cy = anatomy.body_centre(z)
    inside, outside = 0.0, 2.0 * max(anatomy.body_axes)
    for _ in range(60):
        middle = 0.5 * (inside + outside)
        x, y = cx + middle * np.cos(angle), cy + middle * np.sin(angle)
        if anatomy.body(np.array([x]), np.array([y]), np.array([z]))[0] > 0:  # the anatomy's frame
            inside = middle
        else:
            outside = middle
    r = 0.5 * (inside + outside)
    return (*anatomy._to_world(cx + r * np.cos(angle), cy + r * np.sin(angle)), z)


def write_phantom(phantom: Phantom, out_dir: str | Path, *, force: bool = False) -> Path:
    """Write every part of ``phantom`` into the folder ``out_dir`` -- atomically as a whole,
    replacing an existing folder only if the workbench wrote it (unless ``force``) -- with a
    manifest ``phantom.json`` of geometry, tissue tables, the true cryo->CT affine and SHA-256s."""
    from workbench.io import atomic_folder

    with atomic_folder(out_dir, force=force) as folder:
        _write_phantom_files(phantom, folder)
    return Path(out_dir)


def _write_phantom_files(phantom: Phantom, out: Path) -> None:
    from workbench.io import write_json, write_volume

    write_volume(phantom.ct, out / "ct.nii.gz")
    write_volume(phantom.ct_labels, out / "ct_labels.nii.gz")
    write_volume(phantom.cryo, out / "cryo")
    write_volume(phantom.cryo_labels, out / "cryo_labels.nii.gz")
    for modality in ("ct", "cryo"):
        write_json(out / f"truth_{modality}.json", phantom.truth[modality], compact=True)
        write_json(out / f"rough_{modality}.json", phantom.rough[modality], compact=True)
        write_landmarks_csv(out / f"landmarks_{modality}.csv", phantom.landmarks[modality])
    files = sorted(p for p in out.rglob("*") if p.is_file() and p.name != "phantom.json")
    manifest = {
        "format": "workbench.phantom/1",
        "seed": phantom.seed,
        # the standard make's manifest reads as it did before there were makes
        "spec": {k: v for k, v in asdict(phantom.spec).items() if k != "make" or v != "standard"},
        "ct": {"file": "ct.nii.gz", "stored": "HU + 1024, uint16", "spacing": list(phantom.ct.spacing), "origin": list(phantom.ct.origin)},
        "cryo": {"folder": "cryo", "spacing": list(phantom.cryo.spacing), "origin": list(phantom.cryo.origin)},
        "labels": LABELS,
        "structures": STRUCTURES,
        "hounsfield": tissue_tables(phantom.spec)[0],
        "colours": {k: list(v) for k, v in tissue_tables(phantom.spec)[1].items()},
        "cryo_to_ct": np.round(phantom.cryo_to_ct, 12).tolist(),
        "landmarks": {"files": ["landmarks_ct.csv", "landmarks_cryo.csv"], "picking_error_rms_mm": PICKING_ERROR_MM},
        "sha256": {str(p.relative_to(out)): hashlib.sha256(p.read_bytes()).hexdigest() for p in files},
    }
    write_json(out / "phantom.json", manifest)


def write_landmarks_csv(path: str | Path, landmarks: dict) -> Path:
    """``label,x,y,z`` (mm) rows, written atomically."""
    from workbench.io import write_text

    rows = ["label,x,y,z"] + [f"{label},{x:.4f},{y:.4f},{z:.4f}" for label, (x, y, z) in landmarks.items()]
    return write_text(path, "\n".join(rows) + "\n")


def anatomy_from_manifest(manifest: dict) -> Anatomy:
    """The analytic anatomy of a written phantom, from the seed and spec of its ``phantom.json``."""
    spec = PhantomSpec(**{k: tuple(v) if isinstance(v, list) else v for k, v in manifest["spec"].items()})
    return Anatomy(manifest["seed"], spec)


def load_manifest(out_dir: str | Path) -> dict:
    return json.loads((Path(out_dir) / "phantom.json").read_text())
