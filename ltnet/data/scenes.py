"""Generator v2 of :mod:`ltnet.data.synthetic` (``SyntheticConfig(scene="v2")``): ray-cast 3-D scenes.

Geometry. A rectified pinhole pair: both cameras have focal ``f`` and principal point ``(cx, cy)``;
the left one sits at the origin, the right one at ``(b, 0, 0)``, both looking along +z (x right,
y down). Every pixel of every view casts its own ray ``((x - cx) / f, (y - cy) / f, 1)`` from its
camera, so a hit's ray parameter is its depth Z and its disparity is exactly ``f b / Z`` in
either view. Primitives are intersected analytically (spheres, boxes, capped cylinders, planes,
cut-out planes, skylines) or by marching (height fields), each over the pixels of its screen
bounding box, keeping the nearest hit: a depth test, so occlusions are exact in both views.
Nothing is antialiased (one ray per pixel): each pixel shows the one surface its disparity
belongs to, so the ground truth is exact up to object edges (which are jagged; the camera
step's defocus softens them in the training images).

Appearance. A surface's colour is a function of its 3-D point alone: texture coordinates come
from the hit point in the primitive's own frame, the mip level from its depth and slant as seen
from the left camera, Lambertian shading and cast shadows from one directional light. So both
views give a point the same colour (``left_clean``, ``right_clean``). What depends on the view
comes after: specular highlights, water reflections (the scene mirrored in the water plane,
ray-cast again) and the camera (exposure, white balance, vignetting, defocus, gamma, noise,
JPEG), each drawn per view (``left``, ``right``).

Scale. Lengths are in units of the nearest allowed depth: every visible surface has Z >= 1
(objects are pushed back, rooms and ground planes scaled until it holds), and the baseline is
``b = d_top / f`` for the scene's largest disparity ``d_top < max_disp``. So disparities stay in
[0, d_top] by construction, with nothing clipped.

Layouts: ``outdoor`` (a ground plane of road, field or river to the horizon, sky, skylines at
near-zero disparity, upright objects, trees, poles and wires), ``indoor`` (a room with floor,
walls, ceiling, a table with objects, posters) and ``flying`` (a slanted backdrop and floating
objects, FlyingThings style). Each also gets ``num_objects`` foreground objects, standing or
floating.

Textures: scikit-image's photographs (the natural pool of :mod:`ltnet.data.synthetic`) and the
generator's procedural textures, as mip pyramids. Procedural textures come from a bank generated
on first use from fixed seeds (8 per kind), so a scene costs no texture synthesis and a seed
still gives the same pair in every process; each use gets its own rotation, scale, offset, tint,
contrast and pixel-scale grain.
"""

from __future__ import annotations

import copy
import functools
import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import cv2
import numpy as np

from .synthetic import (
    _BACKGROUND_P,
    _GRAIN_AMPLITUDE,
    _GRAIN_PROB,
    _MAX_DISP_MARGIN,
    _PROCEDURAL,
    _PROCEDURAL_P,
    _TEXTURE_SIGMA,
    TEXTURE_SIZE,
    _draw_branch,
    _finish_texture,
    _fractal_noise,
    _texture_flat,
    _texture_foliage,
    _texture_noise,
    _texture_water,
)

if TYPE_CHECKING:
    from .synthetic import SyntheticConfig

__all__ = [
    "Camera",
    "Texture",
    "Material",
    "Shape",
    "Plane",
    "Cutout",
    "Skyline",
    "Sphere",
    "Box",
    "Cylinder",
    "HeightField",
    "Sky",
    "Scene",
    "render",
    "build_scene",
    "generate",
    "natural_pyramids",
    "LAYOUTS",
    "OBJECT_KINDS",
]

LAYOUTS = ("outdoor", "indoor", "flying")
OBJECT_KINDS = ("sphere", "cylinder", "box", "bumps", "cutout")
MATERIALS = ("none", "diffuse", "all")

# Hits closer than this along a ray are ignored (scene units: the nearest surface is at Z = 1).
_T_MIN = 1e-4
# Texels per pixel shown at a mip level before the next coarser one takes over (v1 shows
# textures at up to 1.6 texels per pixel, which its exactness bounds were measured with).
_LOD_TEXELS = 1.6
# The right view must find a left pixel's point at this relative depth to call it visible.
_VISIBLE_RTOL = 1e-3
_BANK_SEED = 20250507
_BANK_PER_KIND = 8
_MASK_SIZE = 128
# Indices of the procedural makers that some surfaces ask for by kind.
_WATER = _PROCEDURAL.index(_texture_water)
_FOLIAGE = _PROCEDURAL.index(_texture_foliage)
_NOISE = _PROCEDURAL.index(_texture_noise)
_FLAT = _PROCEDURAL.index(_texture_flat)


# ------------------------------------------------------------------------------------ sampling


def _lookup(image: np.ndarray, mx: np.ndarray, my: np.ndarray, border: int) -> np.ndarray:
    """cv2.remap (bilinear) of ``image`` at float coordinates of any shape -> that shape (+ C).

    remap takes maps of fewer than 32767 rows and columns, so long lists are folded into rows."""
    shape = np.shape(mx)
    n = int(np.prod(shape))
    channels = image.shape[2] if image.ndim == 3 else 0
    if n == 0:
        return np.zeros(shape + ((channels,) if channels else ()), np.float32)
    cols = 256 if n > 256 else n
    rows = -(-n // cols)
    pad = rows * cols - n
    fx = np.ravel(mx).astype(np.float32, copy=False)
    fy = np.ravel(my).astype(np.float32, copy=False)
    if pad:
        fx = np.concatenate([fx, np.zeros(pad, np.float32)])
        fy = np.concatenate([fy, np.zeros(pad, np.float32)])
    out = cv2.remap(
        image, fx.reshape(rows, cols), fy.reshape(rows, cols), cv2.INTER_LINEAR, borderMode=border, borderValue=0
    )
    out = out.reshape(rows * cols, -1)[:n]
    return out.reshape(shape + ((channels,) if channels else ()))


class Texture:
    """A mip pyramid of an (h, w, C) or (h, w) float32 image, sampled trilinearly with mirrored
    repetition (continuous: a texture never jumps).

    The levels sit side by side in one atlas, each with a 1-texel mirrored border, so a
    trilinear lookup is two remaps over all pixels whatever their levels.

    Args:
        image: level 0, already band-limited (blurred by about 0.8 texels). It is cropped to
            sides divisible by 32, so that every level's edges are level 0's edges scaled:
            coordinates are folded once, at level 0.
    """

    def __init__(self, image: np.ndarray) -> None:
        h, w = (image.shape[0] // 32) * 32, (image.shape[1] // 32) * 32
        levels = [np.ascontiguousarray(image[:h, :w], dtype=np.float32)]
        while min(levels[-1].shape[:2]) > 8 and not any(side % 2 for side in levels[-1].shape[:2]):
            levels.append(cv2.pyrDown(levels[-1]))
        self.channels = image.shape[2] if image.ndim == 3 else 1
        self.mean = levels[0].reshape(-1, self.channels).mean(0).astype(np.float32)
        self.period = (np.float32(2 * w), np.float32(2 * h))
        self.top = len(levels) - 1
        # Atlas: level 0 on the left, the coarser levels stacked in a column to its right.
        column = sum(lv.shape[0] + 2 for lv in levels[1:])
        atlas = np.zeros(
            (max(h + 2, column), w + 2 + (levels[1].shape[1] + 2 if self.top else 0)) + image.shape[2:], np.float32
        )
        ox, oy, y = [], [], 0
        for i, lv in enumerate(levels):
            x0, y0 = (0, 0) if i == 0 else (w + 2, y)
            lh, lw = lv.shape[:2]
            atlas[y0 : y0 + lh + 2, x0 : x0 + lw + 2] = cv2.copyMakeBorder(lv, 1, 1, 1, 1, cv2.BORDER_REFLECT)
            ox.append(x0 + 1)
            oy.append(y0 + 1)
            if i:
                y += lh + 2
        self.atlas = atlas
        self._ox, self._oy = np.array(ox, np.float32), np.array(oy, np.float32)
        self._scale = np.array([0.5**i for i in range(len(levels))], np.float32)

    def _at(self, level: np.ndarray | int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        # Texel centres: level-l coordinate = (u + 0.5) / 2^l - 0.5.
        s = self._scale[level]
        shift = np.float32(0.5) * s - np.float32(0.5)
        x = u * s + (shift + self._ox[level])
        y = v * s + (shift + self._oy[level])
        return _lookup(self.atlas, x, y, cv2.BORDER_REPLICATE).reshape(-1, self.channels)

    def _at_levels(self, level: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        lo, hi = int(level.min()), int(level.max())
        # One level for all (an object at one depth): scalars, no gathers.
        return self._at(lo if lo == hi else level, u, v)

    def sample(self, u: np.ndarray, v: np.ndarray, lod: np.ndarray, fold: bool = True) -> np.ndarray:
        """Colours (N, C) at texel coordinates u, v (N,) of level 0 and mip level ``lod`` (N,);
        ``fold=False`` when the coordinates are known to lie inside level 0."""
        if fold:  # a triangle wave about the texture's edges at -0.5 and side - 0.5
            pu, pv = self.period
            eu, ev = pu / 2 - np.float32(0.5), pv / 2 - np.float32(0.5)
            u = eu - np.abs(u - pu * np.floor(u / pu) - eu)
            v = ev - np.abs(v - pv * np.floor(v / pv) - ev)
        if not u.size or self.top == 0 or float(lod.max()) <= 0:  # magnified: level 0 only
            return _lookup(self.atlas, u + self._ox[0], v + self._oy[0], cv2.BORDER_REPLICATE).reshape(
                -1, self.channels
            )
        lod = np.clip(lod, 0.0, self.top).astype(np.float32, copy=False)
        base = lod.astype(np.int32)
        frac = lod - base
        colour = self._at_levels(base, u, v)
        # The next level only where it is blended in (not where lod was clipped to 0 or top).
        blend = np.flatnonzero(frac > 0)
        if blend.size == frac.size:
            colour += frac[:, None] * (self._at_levels(np.minimum(base + 1, self.top), u, v) - colour)
        elif blend.size:
            part = colour[blend]
            part += frac[blend, None] * (self._at_levels(base[blend] + 1, u[blend], v[blend]) - part)
            colour[blend] = part
        return colour


@functools.cache
def _bank(kind: int, index: int) -> Texture:
    """Procedural texture ``index`` of maker ``kind``, the same in every process."""
    rng = np.random.default_rng((_BANK_SEED, kind, index))
    maker = _PROCEDURAL[kind]
    return Texture(_finish_texture(rng, maker(rng, TEXTURE_SIZE), maker is _texture_flat))


@functools.lru_cache(maxsize=1)
def _grain() -> Texture:
    """Unit Gaussian grain band-limited as the textures are (standard deviation about 0.35),
    the same amplitude the v1 textures' grain has after their blur."""
    rng = np.random.default_rng((_BANK_SEED, 1))
    noise = rng.standard_normal((TEXTURE_SIZE, TEXTURE_SIZE), dtype=np.float32)
    return Texture(cv2.GaussianBlur(noise, (0, 0), _TEXTURE_SIGMA))


@functools.lru_cache(maxsize=1)
def _cloud_noise() -> Texture:
    rng = np.random.default_rng((_BANK_SEED, 2))
    return Texture(_fractal_noise(rng, TEXTURE_SIZE)[..., 0])


def natural_pyramids(pool: Sequence[np.ndarray]) -> tuple[Texture, ...]:
    """Mip pyramids of a natural-image pool ((h, w, 3) float32 in [0, 1]), band-limited as the
    procedural textures are."""
    return tuple(Texture(cv2.GaussianBlur(image, (0, 0), _TEXTURE_SIGMA)) for image in pool)


class Material:
    """A texture mapped onto a surface, with its colour changes and specular response.

    Args:
        texture: the pyramid.
        density: texels per scene unit.
        angle, offset: rotation (radians) and texel offset of the mapping.
        tint: (3,) colour multiplier; contrast: factor around the texture's mean.
        perm: channel order (a permutation of 0, 1, 2).
        grain: amplitude of added pixel-scale grain (0: none).
        specular, shininess: Blinn-Phong highlight strength and exponent (view-dependent, only
            in the final images).
        macro: optional (texture, density, amount): low-frequency brightness variation.
    """

    def __init__(
        self,
        texture: Texture,
        density: float,
        angle: float = 0.0,
        offset: tuple[float, float] = (0.0, 0.0),
        tint: Any = (1.0, 1.0, 1.0),
        contrast: float = 1.0,
        perm: Any = (0, 1, 2),
        grain: float = 0.0,
        specular: float = 0.0,
        shininess: float = 32.0,
        macro: tuple[Texture, float, float] | None = None,
    ) -> None:
        self.texture = texture
        self.density = float(density)
        self.cos, self.sin = float(np.cos(angle)), float(np.sin(angle))
        self.offset = (float(offset[0]), float(offset[1]))
        self.tint = np.asarray(tint, np.float32)
        self.contrast = np.float32(contrast)
        self.perm = tuple(int(p) for p in perm)
        self.grain = float(grain)
        self.specular = float(specular)
        self.shininess = float(shininess)
        self.macro = macro
        self.fold = True
        self.saturation = 1.0

    def _colour_matrix(self) -> np.ndarray:
        """Channel order, saturation, contrast about the mean and tint as one 3 x 4 transform
        (built on first use: the builder may still change tint or saturation before)."""
        if getattr(self, "_matrix", None) is None:
            select = np.zeros((3, 3), np.float32)
            select[np.arange(3), list(self.perm)] = 1
            grey = np.tile(np.array([0.299, 0.587, 0.114], np.float32), (3, 1))
            mix = self.saturation * select + (1 - self.saturation) * grey
            M = np.zeros((3, 4), np.float32)
            M[:, :3] = (self.contrast * self.tint)[:, None] * mix
            M[:, 3] = (1 - self.contrast) * (mix @ self.texture.mean) * self.tint
            self._matrix = M
        return self._matrix

    def fit(self, extent: float, rng: np.random.Generator) -> None:
        """Place the texture so that surface coordinates within +-extent stay inside it (then
        sampling need not fold them); no change if they would not fit."""
        side = min(
            self.texture.atlas.shape[0],
            self.texture.period[0] / 2,
            self.texture.period[1] / 2,
            TEXTURE_SIZE if self.grain > 0 else np.inf,
        )
        reach = 1.5 * self.density * extent  # |c u - s v| <= sqrt(2) extent, with a margin
        if 2 * reach + 4 < side:
            self.offset = tuple(float(o) for o in rng.uniform(reach + 2, side - reach - 2, 2))
            self.fold = False

    def albedo(self, u: np.ndarray, v: np.ndarray, footprint: np.ndarray) -> np.ndarray:
        """Colours (N, 3) at surface coordinates u, v (N,) (scene units), where one pixel covers
        ``footprint`` (N,) scene units."""
        d = self.density
        tu = d * (self.cos * u - self.sin * v) + self.offset[0]
        tv = d * (self.sin * u + self.cos * v) + self.offset[1]
        lod = np.log2(np.maximum(d * footprint, 1e-6) / _LOD_TEXELS)
        rgb = self.texture.sample(tu, tv, lod, self.fold)
        rgb = cv2.transform(rgb.reshape(-1, 1, 3), self._colour_matrix()).reshape(-1, 3)
        if self.grain > 0:
            rgb += np.float32(self.grain) * _grain().sample(tu, tv, lod, self.fold)
        if self.macro is not None:
            texture, density, amount = self.macro
            m = texture.sample(density * u, density * v, np.log2(np.maximum(density * footprint, 1e-6))).mean(
                1, keepdims=True
            )
            rgb *= 1 + np.float32(2 * amount) * (m - np.float32(0.5))
        return rgb

    def water_mask(self, u: np.ndarray, v: np.ndarray) -> np.ndarray | None:
        return None


class RoadMaterial(Material):
    """A road along the surface's v axis (|u - centre| < half width), verges beyond it, painted
    lines (solid at the edges, dashed between lanes)."""

    def __init__(
        self,
        road: Material,
        verge: Material,
        centre: float,
        half_width: float,
        lanes: int,
        line_width: float,
        dash: tuple[float, float],
        paint: Any,
    ) -> None:
        self.road, self.verge = road, verge
        self.specular, self.shininess = road.specular, road.shininess
        self.centre, self.half_width, self.lanes = centre, half_width, lanes
        self.line_width, self.dash, self.paint = line_width, dash, np.asarray(paint, np.float32)

    def albedo(self, u, v, footprint):
        x = u - self.centre
        on_road = np.abs(x) < self.half_width
        rgb = np.empty((u.size, 3), np.float32)
        for mat, sel in ((self.road, on_road), (self.verge, ~on_road)):
            idx = np.flatnonzero(sel)
            if idx.size:
                rgb[idx] = mat.albedo(u[idx], v[idx], footprint[idx])
        # Lines: the edges (solid) and the lane boundaries (dashed), as functions of the point.
        lane = 2 * self.half_width / self.lanes
        k = np.clip(np.round((x + self.half_width) / lane), 0, self.lanes)
        near = np.abs(x + self.half_width - k * lane) < self.line_width / 2
        edge = (k == 0) | (k == self.lanes)
        period, length = self.dash
        dashed = v - period * np.floor(v / period) < length
        paint = near & (edge | dashed)
        rgb[paint] = self.paint * (0.9 + 0.1 * rgb[paint])
        return rgb


class RiverMaterial(Material):
    """Water where |u - centre(v)| < half width (the river meanders along v), banks beyond."""

    def __init__(
        self, water: Material, bank: Material, centre: float, half_width: float, meander: tuple[float, float, float]
    ) -> None:
        self.water_material, self.bank = water, bank
        self.specular, self.shininess = water.specular, water.shininess
        self.centre, self.half_width, self.meander = centre, half_width, meander

    def water_mask(self, u, v):
        amplitude, freq, phase = self.meander
        return np.abs(u - self.centre - amplitude * np.sin(freq * v + phase)) < self.half_width

    def albedo(self, u, v, footprint):
        wet = self.water_mask(u, v)
        rgb = np.empty((u.size, 3), np.float32)
        for mat, sel in ((self.water_material, wet), (self.bank, ~wet)):
            idx = np.flatnonzero(sel)
            if idx.size:
                rgb[idx] = mat.albedo(u[idx], v[idx], footprint[idx])
        return rgb


# ------------------------------------------------------------------------------------- camera


@dataclass(frozen=True)
class Camera:
    """A rectified pinhole pair (see the module docstring): image size, focal length and
    principal point in pixels, baseline in scene units."""

    height: int
    width: int
    focal: float
    cx: float
    cy: float
    baseline: float

    def origin(self, view: int) -> tuple[float, float, float]:
        """Centre of the left (view 0) or right (view 1) camera."""
        return (0.0 if view == 0 else float(self.baseline), 0.0, 0.0)

    @functools.cached_property
    def gx(self) -> np.ndarray:
        return ((np.arange(self.width) - self.cx) / self.focal).astype(np.float32)

    @functools.cached_property
    def gy(self) -> np.ndarray:
        return ((np.arange(self.height) - self.cy) / self.focal).astype(np.float32)

    @property
    def full(self) -> tuple[slice, slice]:
        return slice(0, self.height), slice(0, self.width)

    def bbox(self, corners: np.ndarray | None, view: int) -> tuple[slice, slice] | None:
        """Rows and columns of the pixels whose rays can meet the convex hull of ``corners``
        (K, 3); the whole image for None or points near the camera plane, None if off-screen."""
        if corners is None:
            return self.full
        z = corners[:, 2]
        if (z <= 1e-3).any():
            return self.full
        x = self.focal * (corners[:, 0] - self.origin(view)[0]) / z + self.cx
        y = self.focal * corners[:, 1] / z + self.cy
        x0, x1 = max(int(np.floor(x.min())), 0), min(int(np.ceil(x.max())) + 1, self.width)
        y0, y1 = max(int(np.floor(y.min())), 0), min(int(np.ceil(y.max())) + 1, self.height)
        if x1 <= x0 or y1 <= y0:
            return None
        return slice(y0, y1), slice(x0, x1)


# ------------------------------------------------------------------------------------- shapes

Vec = tuple[Any, Any, Any]


class Shape:
    """A primitive: a local frame (``origin``; rows of ``axes`` = its x, y, z axes in camera
    coordinates), a local bounding box (``lo``, ``hi``; None: unbounded) and a material.

    ``intersect(O, D)`` takes ray origins and directions as 3-tuples of scalars or broadcastable
    float32 arrays and returns the nearest ray parameter t > 0 of a hit (inf: none), float32.
    ``surface(p)`` takes local hit points and returns local normals and surface coordinates.
    """

    two_sided = False
    caster = True

    def __init__(self, origin: Any, axes: Any, lo: Any, hi: Any, material: Material | None) -> None:
        self.material = material
        self.lo = None if lo is None else np.asarray(lo, np.float64)
        self.hi = None if hi is None else np.asarray(hi, np.float64)
        self._set_frame(np.asarray(origin, np.float64), np.asarray(axes, np.float64))

    def _set_frame(self, origin: np.ndarray, axes: np.ndarray) -> None:
        self.origin, self.axes = origin, axes
        # Python floats: numpy keeps the pixel arrays float32 when scaled by them.
        self._o = [float(v) for v in origin]
        self._R = [[float(v) for v in row] for row in axes]

    def corners(self) -> np.ndarray | None:
        if self.lo is None:
            return None
        local = np.array(list(itertools.product(*zip(self.lo, self.hi))))
        return self.origin + local @ self.axes

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        centre = self.origin + ((self.lo + self.hi) / 2) @ self.axes
        return centre, float(np.linalg.norm(self.hi - self.lo) / 2)

    def uv_extent(self) -> float:
        """Largest |surface coordinate| on the shape (inf: unbounded)."""
        return np.inf if self.lo is None else self.bounding_sphere()[1]

    def translate(self, delta: np.ndarray) -> None:
        self._set_frame(self.origin + delta, self.axes)

    def mirrored(self, normal: np.ndarray, offset: float) -> Shape:
        """The shape reflected in the plane normal . P = offset (for water reflections); its
        local coordinates, hence its texture, are those of the original point."""
        M = np.eye(3) - 2 * np.outer(normal, normal)
        twin = copy.copy(self)
        twin._set_frame(M @ self.origin + 2 * offset * np.asarray(normal), self.axes @ M)
        return twin

    def to_local(self, O: Vec, D: Vec | None = None) -> tuple[Vec, Vec | None]:
        R, o = self._R, self._o
        rel = (O[0] - o[0], O[1] - o[1], O[2] - o[2])
        Ol = tuple(R[i][0] * rel[0] + R[i][1] * rel[1] + R[i][2] * rel[2] for i in range(3))
        if D is None:
            return Ol, None
        Dl = tuple(R[i][0] * D[0] + R[i][1] * D[1] + R[i][2] * D[2] for i in range(3))
        return Ol, Dl

    def to_world(self, n: Vec) -> Vec:
        R = self._R
        return tuple(R[0][j] * n[0] + R[1][j] * n[1] + R[2][j] * n[2] for j in range(3))

    def intersect(self, O: Vec, D: Vec) -> np.ndarray:
        raise NotImplementedError

    def surface(self, p: Vec) -> tuple[Vec, tuple[np.ndarray, np.ndarray]]:
        raise NotImplementedError


def _hit(valid: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.where(valid & (t > _T_MIN), t, np.float32(np.inf)).astype(np.float32, copy=False)


class Plane(Shape):
    """The infinite plane z = 0 of its frame (normal = local z); surface coordinates = local x, y."""

    two_sided = True
    caster = False

    def __init__(self, origin: Any, axes: Any, material: Material) -> None:
        super().__init__(origin, axes, None, None, material)

    @property
    def normal(self) -> np.ndarray:
        return self.axes[2]

    @property
    def offset(self) -> float:
        """c of the plane normal . P = c."""
        return float(self.axes[2] @ self.origin)

    def _plane_t(self, O: Vec, D: Vec) -> tuple[np.ndarray, Vec, Vec]:
        Ol, Dl = self.to_local(O, D)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -Ol[2] / Dl[2]
        return np.asarray(t, np.float32), Ol, Dl

    def intersect(self, O, D):
        # Only the normal's components matter: t = (c - n . O) / (n . D).
        n = self._R[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.asarray(
                (self.offset - (n[0] * O[0] + n[1] * O[1] + n[2] * O[2])) / (n[0] * D[0] + n[1] * D[1] + n[2] * D[2]),
                np.float32,
            )
        return _hit(np.isfinite(t), t)

    def surface(self, p):
        zero = np.zeros_like(p[0])
        return (zero, zero, zero + 1), (p[0], p[1])


class Cutout(Plane):
    """A rectangle |x| < half_u, |y| < half_v of its plane, cut out by a binary mask
    ((m, m) uint8, 255 = solid, row 0 at y = -half_v)."""

    caster = True

    def __init__(self, origin, axes, half_u: float, half_v: float, mask: np.ndarray, material: Material) -> None:
        Shape.__init__(self, origin, axes, (-half_u, -half_v, -1e-3), (half_u, half_v, 1e-3), material)
        self.half_u, self.half_v = float(half_u), float(half_v)
        self.mask = mask

    def intersect(self, O, D):
        t, Ol, Dl = self._plane_t(O, D)
        with np.errstate(invalid="ignore"):
            u = Ol[0] + t * Dl[0]
            v = Ol[1] + t * Dl[1]
            inside = (np.abs(u) < self.half_u) & (np.abs(v) < self.half_v) & (t > _T_MIN)
        hit = np.zeros(np.broadcast_shapes(np.shape(u), np.shape(t)), bool)
        idx = np.nonzero(inside)
        if idx[0].size:
            m = self.mask.shape[0]
            mu = (np.broadcast_to(u, hit.shape)[idx] / self.half_u + 1) * (m / 2) - 0.5
            mv = (np.broadcast_to(v, hit.shape)[idx] / self.half_v + 1) * (m / 2) - 0.5
            hit[idx] = _lookup(self.mask, mu, mv, cv2.BORDER_CONSTANT) > 127
        return _hit(hit, np.broadcast_to(t, hit.shape))


class Skyline(Plane):
    """The part of its plane below a height profile: local y <= interp(x; xs, heights)
    (hills, tree lines, buildings on the horizon)."""

    caster = False

    def __init__(self, origin, axes, xs: np.ndarray, heights: np.ndarray, material: Material) -> None:
        super().__init__(origin, axes, material)
        self.xs, self.heights = xs, heights

    def intersect(self, O, D):
        t, Ol, Dl = self._plane_t(O, D)
        with np.errstate(invalid="ignore"):
            u = np.asarray(Ol[0] + t * Dl[0])
            v = Ol[1] + t * Dl[1]
            below = v <= np.interp(np.nan_to_num(u), self.xs, self.heights)
        return _hit(below & np.isfinite(t), t)


class Sphere(Shape):
    """A sphere of ``radius`` about ``origin``, textured by triplanar projection in its frame
    (the three axis-aligned planar maps, weighted by the normal): no seam, no pole, and a
    projection only ever magnifies the texture, so the mip level from depth and slant holds."""

    def __init__(self, origin, axes, radius: float, material: Material) -> None:
        r = float(radius)
        super().__init__(origin, axes, (-r, -r, -r), (r, r, r), material)
        self.radius = r

    def intersect(self, O, D):
        o = self._o
        rel = (O[0] - o[0], O[1] - o[1], O[2] - o[2])
        a = D[0] * D[0] + D[1] * D[1] + D[2] * D[2]
        tc = -(rel[0] * D[0] + rel[1] * D[1] + rel[2] * D[2]) / a
        # Distance from the centre to the ray's closest point: no cancellation for thin spheres.
        px, py, pz = rel[0] + tc * D[0], rel[1] + tc * D[1], rel[2] + tc * D[2]
        h2 = self.radius**2 - (px * px + py * py + pz * pz)
        with np.errstate(invalid="ignore"):
            t = tc - np.sqrt(h2 / a)
        return _hit(h2 >= 0, np.asarray(t, np.float32))

    def surface(self, p):
        r = self.radius
        n = (p[0] / r, p[1] / r, p[2] / r)
        # A high power keeps the blend zones (2-3 texture samples) narrow.
        w = [(c * c) ** 4 for c in n]
        total = w[0] + w[1] + w[2]
        return n, [(w[0] / total, p[1], p[2]), (w[1] / total, p[0], p[2]), (w[2] / total, p[0], p[1])]


class Box(Shape):
    """A box |x| <= hx, |y| <= hy, |z| <= hz of its frame; each face maps the texture flat."""

    def __init__(self, origin, axes, half: Any, material: Material) -> None:
        h = np.asarray(half, np.float64)
        super().__init__(origin, axes, -h, h, material)
        self.half = [float(v) for v in h]

    def intersect(self, O, D):
        Ol, Dl = self.to_local(O, D)
        near, far = None, None
        with np.errstate(divide="ignore", invalid="ignore"):
            for i in range(3):
                inv = 1.0 / np.asarray(Dl[i], np.float32)
                t1 = (-self.half[i] - Ol[i]) * inv
                t2 = (self.half[i] - Ol[i]) * inv
                lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
                near = lo if near is None else np.maximum(near, lo)
                far = hi if far is None else np.minimum(far, hi)
            return _hit(near <= far, near)

    def surface(self, p):
        ratios = np.stack([np.abs(p[i]) / self.half[i] for i in range(3)])
        face = np.argmax(ratios, 0)
        n = tuple(np.where(face == i, np.sign(p[i]), 0).astype(np.float32) for i in range(3))
        u = np.where(face == 0, p[1], p[0])
        v = np.where(face == 2, p[1], p[2])
        return n, (u, v)


class Cylinder(Shape):
    """A capped cylinder of ``radius`` around its local z axis, |z| <= half_height."""

    def __init__(self, origin, axes, radius: float, half_height: float, material: Material) -> None:
        r, hz = float(radius), float(half_height)
        super().__init__(origin, axes, (-r, -r, -hz), (r, r, hz), material)
        self.radius, self.half_height = r, hz

    def uv_extent(self) -> float:
        return max(np.pi * self.radius, self.half_height)

    def intersect(self, O, D):
        (ox, oy, oz), (dx, dy, dz) = self.to_local(O, D)
        r, hz = self.radius, self.half_height
        with np.errstate(divide="ignore", invalid="ignore"):
            a = dx * dx + dy * dy
            tc = -(ox * dx + oy * dy) / a
            px, py = ox + tc * dx, oy + tc * dy
            h2 = r * r - (px * px + py * py)
            ts = np.asarray(tc - np.sqrt(h2 / a), np.float32)
            side = (h2 >= 0) & (np.abs(oz + ts * dz) <= hz) & (ts > _T_MIN)
            # The cap facing the ray.
            tcap = np.asarray((np.where(dz > 0, -hz, hz) - oz) / dz, np.float32)
            cx, cy = ox + tcap * dx, oy + tcap * dy
            cap = (cx * cx + cy * cy <= r * r) & (tcap > _T_MIN)
        t = np.where(side, ts, np.float32(np.inf))
        t = np.where(cap & (tcap < t), tcap, t)
        return t.astype(np.float32, copy=False)

    def surface(self, p):
        r, hz = self.radius, self.half_height
        rho = np.sqrt(p[0] ** 2 + p[1] ** 2)
        cap = (hz - np.abs(p[2])) < (r - rho)
        safe = np.maximum(rho, 1e-12)
        n = (np.where(cap, 0, p[0] / safe), np.where(cap, 0, p[1] / safe), np.where(cap, np.sign(p[2]), 0))
        u = np.where(cap, p[0], np.abs(np.arctan2(p[1], p[0])) * r)
        v = np.where(cap, p[1], p[2])
        return tuple(c.astype(np.float32) for c in n), (u, v)


class HeightField(Shape):
    """A mound: the solid 0 <= z <= h(x, y) over |x| < half_u, |y| < half_v, with
    h = (1 - (x/half_u)^2) (1 - (y/half_v)^2) (base + sum_k amp_k cos(kx_k x + ky_k y + phase_k)),
    zero on its border. Found by marching the ray through the bounding box and refining the first
    crossing (Illinois false position)."""

    _STEPS = 12
    _REFINE = 6

    def __init__(
        self,
        origin,
        axes,
        half_u: float,
        half_v: float,
        base: float,
        amps: Any,
        waves: Any,
        phases: Any,
        material: Material,
    ) -> None:
        self.half_u, self.half_v, self.base = float(half_u), float(half_v), float(base)
        self.amps = [float(a) for a in amps]
        self.waves = [(float(k[0]), float(k[1])) for k in waves]
        self.phases = [float(p) for p in phases]
        peak = self.base + sum(abs(a) for a in self.amps)
        super().__init__(origin, axes, (-half_u, -half_v, 0.0), (half_u, half_v, peak), material)

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        s = self.base
        for a, (kx, ky), ph in zip(self.amps, self.waves, self.phases):
            s = s + a * np.cos(kx * x + ky * y + ph)
        return (1 - (x / self.half_u) ** 2) * (1 - (y / self.half_v) ** 2) * s

    def intersect(self, O, D):
        (ox, oy, oz), (dx, dy, dz) = self.to_local(O, D)
        shape = np.broadcast_shapes(*(np.shape(c) for c in (ox, oy, oz, dx, dy, dz)))
        lo, hi = self.lo, self.hi
        near, far = None, None
        with np.errstate(divide="ignore", invalid="ignore"):
            for i, (o, d) in enumerate(((ox, dx), (oy, dy), (oz, dz))):
                inv = 1.0 / np.asarray(d, np.float32)
                t1, t2 = (float(lo[i]) - o) * inv, (float(hi[i]) - o) * inv
                a, b = np.minimum(t1, t2), np.maximum(t1, t2)
                near = a if near is None else np.maximum(near, a)
                far = b if far is None else np.minimum(far, b)
            near = np.broadcast_to(np.maximum(near, _T_MIN), shape)
            far = np.broadcast_to(far, shape)
            idx = np.nonzero(near <= far)
        out = np.full(shape, np.inf, np.float32)
        if not idx[0].size:
            return out
        comp = [np.broadcast_to(np.asarray(c, np.float32), shape)[idx] for c in (ox, oy, oz, dx, dy, dz)]
        ox, oy, oz, dx, dy, dz = comp
        t0, t1 = near[idx].astype(np.float32), far[idx].astype(np.float32)

        def gap(t):  # > 0 above the surface, <= 0 inside the solid
            return oz + t * dz - self.height(ox + t * dx, oy + t * dy)

        steps = t0 + (t1 - t0) * np.linspace(0, 1, self._STEPS + 1, dtype=np.float32)[:, None]
        g = gap(steps)
        inside = g <= 0
        first = np.argmax(inside, 0)
        found = inside.any(0)
        cols = np.arange(first.size)
        # Entered through a wall or the base: the hit is the box entry itself.
        at_entry = found & (first == 0)
        ta = steps[np.maximum(first - 1, 0), cols]
        tb = steps[first, cols]
        ga = g[np.maximum(first - 1, 0), cols]
        gb = g[first, cols]
        refine = found & ~at_entry
        for _ in range(self._REFINE):
            with np.errstate(divide="ignore", invalid="ignore"):
                tm = np.where(refine, tb - gb * (tb - ta) / (gb - ga), tb)
            tm = np.clip(tm, np.minimum(ta, tb), np.maximum(ta, tb))
            gm = gap(tm)
            below = gm <= 0
            # Illinois: halve the stale end's value so the bracket shrinks from both sides.
            ga = np.where(below, ga * 0.5, gm)
            ta = np.where(below, ta, tm)
            tb = np.where(below, tm, tb)
            gb = np.where(below, gm, gb * 0.5)
        t = np.where(at_entry, steps[0], tb)
        out[idx] = np.where(found, t, np.inf)
        return out

    def surface(self, p):
        x, y, z = p
        U, V = x / self.half_u, y / self.half_v
        s = self.base
        su, sv = 0.0, 0.0
        for a, (kx, ky), ph in zip(self.amps, self.waves, self.phases):
            arg = kx * x + ky * y + ph
            s = s + a * np.cos(arg)
            su = su - a * kx * np.sin(arg)
            sv = sv - a * ky * np.sin(arg)
        w = (1 - U**2) * (1 - V**2)
        hx = -2 * U / self.half_u * (1 - V**2) * s + w * su
        hy = -2 * V / self.half_v * (1 - U**2) * s + w * sv
        top = z > 1e-4 * (self.hi[2] - self.lo[2])
        norm = np.sqrt(hx * hx + hy * hy + 1)
        # The base (z = 0) faces down.
        n = (np.where(top, -hx / norm, 0), np.where(top, -hy / norm, 0), np.where(top, 1 / norm, -1))
        return tuple(c.astype(np.float32) for c in n), (x, y)


class Sky:
    """The sky at infinite depth (disparity 0): a colour for each ray direction, so both views
    agree: uniform, a gradient from the horizon up, or clouds on a layer far above."""

    def __init__(
        self,
        up: np.ndarray,
        right: np.ndarray,
        forward: np.ndarray,
        horizon: Any,
        zenith: Any,
        clouds: float,
        cloud_rgb: Any,
        cloud_density: float,
        focal: float,
        cloud_offset: tuple[float, float],
    ) -> None:
        self.up, self.right, self.forward = up, right, forward
        self.horizon = np.asarray(horizon, np.float32)
        self.zenith = np.asarray(zenith, np.float32)
        self.clouds, self.cloud_rgb = clouds, np.asarray(cloud_rgb, np.float32)
        self.cloud_density, self.focal, self.cloud_offset = cloud_density, focal, cloud_offset

    def colour(self, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray) -> np.ndarray:
        """(N, 3) colours for directions (N,)."""
        norm = np.sqrt(dx * dx + dy * dy + dz * dz)
        up = self.up
        e = (up[0] * dx + up[1] * dy + up[2] * dz) / norm
        ramp = np.sqrt(np.clip(e, 0, 1))[:, None]
        rgb = self.horizon + ramp * (self.zenith - self.horizon)
        if self.clouds > 0:
            lifted = np.flatnonzero(e > 0.02)
            el = e[lifted]
            # Where the ray meets a cloud layer one unit up, in its right/forward coordinates.
            px = (
                (self.right[0] * dx[lifted] + self.right[1] * dy[lifted] + self.right[2] * dz[lifted])
                / norm[lifted]
                / el
            )
            py = (
                (self.forward[0] * dx[lifted] + self.forward[1] * dy[lifted] + self.forward[2] * dz[lifted])
                / norm[lifted]
                / el
            )
            d = self.cloud_density
            lod = np.log2(np.maximum(d / (self.focal * el**2), 1e-6) / _LOD_TEXELS)
            n = _cloud_noise().sample(d * px + self.cloud_offset[0], d * py + self.cloud_offset[1], lod)[:, 0]
            # Thresholded noise, thinning out towards the horizon where the layer is far.
            cover = np.clip((n - (1 - self.clouds)) * 5, 0, 1) * np.clip(el * 6, 0, 1)
            rgb[lifted] += cover[:, None] * (self.cloud_rgb - rgb[lifted])
        return rgb


@dataclass
class Scene:
    """A scene to render: camera, shapes (layer ids 1.. when there is a sky, which is id 0,
    else 0..), sky, light and what receives shadows and reflections.

    Attributes:
        light: (3,) unit vector towards the (directional) light.
        ambient, diffuse: shading = ambient + diffuse * max(n . light, 0) * (not in shadow).
        light_rgb: (3,) light colour.
        shading: "none" (albedo only), "diffuse" (Lambert and shadows) or "all" (also specular
            highlights and water reflections, in the final images only).
        shadows: cast shadows onto the ``receivers`` (indices of Plane shapes).
        water: index of the shape (a Plane) whose material has water, or None.
        reflectivity: scale of the water's Fresnel reflectance.
        exposure: if set, both views are scaled by one factor (0.5..4) that brings the left
            view's mean grey to this value, as a camera's auto-exposure would.
    """

    camera: Camera
    shapes: list[Shape]
    sky: Sky | None = None
    light: np.ndarray = field(default_factory=lambda: np.array([0.0, -1.0, 0.0]))
    ambient: float = 0.4
    diffuse: float = 0.6
    light_rgb: np.ndarray = field(default_factory=lambda: np.ones(3, np.float32))
    shading: str = "diffuse"
    shadows: bool = True
    receivers: tuple[int, ...] = ()
    water: int | None = None
    reflectivity: float = 1.0
    # Ripples of the water's reflections: wave numbers (across, along), phase, tilt amplitudes.
    ripple: tuple[float, float, float, float, float] = (3.0, 9.0, 0.0, 0.004, 0.012)
    exposure: float | None = None

    @property
    def first_id(self) -> int:
        return 1 if self.sky is not None else 0


# ------------------------------------------------------------------------------------ renderer


@dataclass
class _View:
    depth: np.ndarray  # (H, W) float32, ray parameter = Z; inf for the sky
    layer: np.ndarray  # (H, W) int16
    boxes: list  # per shape: (rows, cols) slices or None


def _cast(
    scene: Scene,
    view: int,
    dirs: tuple[np.ndarray, np.ndarray] | None = None,
    depth: np.ndarray | None = None,
    t_min: np.ndarray | None = None,
) -> _View:
    """Nearest hits of the rays of one view: (depth, layer id, each shape's screen box).

    dirs: (H, W) ray slopes x and y instead of the camera's pixel grid; depth: initial depth
    (0 where no ray is cast); t_min: per-pixel hits to ignore up to this ray parameter."""
    cam = scene.camera
    O = cam.origin(view)
    shapes = scene.shapes
    if depth is None:
        depth = np.full((cam.height, cam.width), np.inf, np.float32)
    layer = np.full((cam.height, cam.width), 0 if scene.sky is not None else -1, np.int16)
    boxes = []
    for k, shape in enumerate(shapes):
        box = None if shape is None else cam.bbox(shape.corners(), view)
        boxes.append(box)
        if box is None:
            continue
        rows, cols = box
        if dirs is None:
            D = (cam.gx[cols][None, :], cam.gy[rows][:, None], 1.0)
        else:
            D = (dirs[0][rows, cols], dirs[1][rows, cols], 1.0)
        t = shape.intersect(O, D)
        if t_min is not None:
            t = np.where(t > t_min[rows, cols], t, np.float32(np.inf))
        zone = depth[rows, cols]
        closer = t < zone
        zone[closer] = t[closer]
        layer[rows, cols][closer] = k + scene.first_id
    return _View(depth, layer, boxes)


def _pixels(v: _View, layer_id: int, box: tuple[slice, slice]) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = box
    yy, xx = np.nonzero(v.layer[rows, cols] == layer_id)
    return yy + rows.start, xx + cols.start


def _points(cam: Camera, view: int, v: _View, yy: np.ndarray, xx: np.ndarray) -> Vec:
    """Hit points (camera coordinates) of pixels (yy, xx) of a view."""
    t = v.depth[yy, xx]
    return (cam.origin(view)[0] + t * cam.gx[xx], t * cam.gy[yy], t)


def _dot(a: Vec, b: Any) -> np.ndarray:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _footprint(P: Vec, n: Vec, focal: float, baseline: float) -> np.ndarray:
    """Length on the surface (normal n) at P of one pixel step along an image row, the larger
    of the two cameras': max over views of max(|dP/dx|, |dP/dy| / 2).

    Both views sample a surface along the same curves (the epipolar planes, image rows), so the
    texture must be band-limited along rows for the sparser of the two samplings (a face seen
    at a grazing angle by one camera only) for the views to agree; the half weight of the column
    direction only tempers vertical aliasing. A function of the point, like the colour.

    For a ray D = (P - O) / Z from camera centre O, dP/dx = (Z / f) (e_x - D n_x / (n . D)), so
    |dP/dx|^2 (f / Z)^2 = 1 + a (a |D|^2 - 2 D_x) with a = n_x / (n . D); the right camera's D
    is the left one's less (b / Z, 0, 0).
    """
    iz = 1 / P[2]
    dx, dy = P[0] * iz, P[1] * iz
    nD = n[0] * dx + n[1] * dy + n[2]
    DD = dx * dx + dy * dy + 1
    shift = np.float32(baseline) * iz
    with np.errstate(divide="ignore", invalid="ignore"):
        a = n[0] / nD
        scale = 1 + a * (a * DD - 2 * dx)
        dxr = dx - shift
        ar = n[0] / (nD - n[0] * shift)
        np.fmax(scale, 1 + ar * (ar * (DD - shift * (dx + dxr)) - 2 * dxr), out=scale)
        ay = n[1] / nD
        np.fmax(scale, 0.25 * (1 + ay * (ay * DD - 2 * dy)), out=scale)
        # Grazing rays (n . D -> 0) are capped at 32 pixels' worth; fmin also maps NaN there.
        np.fmin(scale, np.float32(1024), out=scale)
    return (np.sqrt(np.maximum(scale, 0)) * (P[2] / np.float32(focal))).astype(np.float32, copy=False)


def _shade(
    scene: Scene,
    shape: Shape,
    P: Vec,
    O: tuple[float, float, float],
    lit: np.ndarray,
    light: np.ndarray,
    want_extra: bool,
) -> tuple[np.ndarray, np.ndarray | None, Vec]:
    """Colours (N, 3) of points P of ``shape`` (the view-independent part), the view's
    highlights (N, 3) or None, and the world normals."""
    cam = scene.camera
    pl, _ = shape.to_local(P)
    nl, uv = shape.surface(pl)
    n = shape.to_world(nl)
    if shape.two_sided:
        # Turned towards the left camera, in both views: the shading stays a function of the point.
        sign = np.where(_dot(n, P) > 0, np.float32(-1), np.float32(1))
        n = (n[0] * sign, n[1] * sign, n[2] * sign)
    footprint = _footprint(P, n, cam.focal, cam.baseline)
    if isinstance(uv, list):  # weighted projections
        rgb = np.zeros((footprint.size, 3), np.float32)
        for w, u, v in uv:
            sel = np.flatnonzero(w > 0.01)
            if sel.size:
                part = shape.material.albedo(u[sel].astype(np.float32), v[sel].astype(np.float32), footprint[sel])
                rgb[sel] += w[sel, None].astype(np.float32) * part
        rgb /= np.maximum(sum(np.where(w > 0.01, w, 0) for w, _, _ in uv), 1e-6)[:, None].astype(np.float32)
    else:
        u, v = uv
        rgb = shape.material.albedo(u.astype(np.float32, copy=False), v.astype(np.float32, copy=False), footprint)
    if scene.shading == "none":
        return rgb, None, n
    lx, ly, lz = (float(c) for c in light)
    ndl = n[0] * lx + n[1] * ly + n[2] * lz
    diffuse = np.maximum(ndl, 0) * lit
    rgb *= (np.float32(scene.ambient) + np.float32(scene.diffuse) * diffuse)[:, None]
    rgb *= scene.light_rgb
    extra = None
    material = shape.material
    if want_extra and scene.shading == "all" and material.specular > 0:
        V = (O[0] - P[0], O[1] - P[1], O[2] - P[2])
        vn = np.sqrt(_dot(V, V))
        H = (V[0] / vn + lx, V[1] / vn + ly, V[2] / vn + lz)
        hn = np.sqrt(_dot(H, H))
        ndh = np.maximum(_dot(n, H) / hn, 0)
        spec = np.float32(material.specular) * ndh**material.shininess * (ndl > 0) * lit
        extra = spec[:, None] * scene.light_rgb
    return rgb, extra, n


def _clip_near(polygon: Sequence[np.ndarray], z0: float) -> np.ndarray | None:
    """The part Z >= z0 of a convex polygon (vertices in order), or None if it is all nearer."""
    out = []
    for a, b in zip(polygon, polygon[1:] + polygon[:1]):
        if a[2] >= z0:
            out.append(a)
        if (a[2] >= z0) != (b[2] >= z0):
            out.append(a + (b - a) * (z0 - a[2]) / (b[2] - a[2]))
    return np.array(out) if out else None


def _shadows(scene: Scene, view: int, v: _View) -> np.ndarray:
    """1 where a receiver pixel sees the light, 0 in a cast shadow (other pixels 1)."""
    cam = scene.camera
    lit = np.ones((cam.height, cam.width), np.float32)
    if not scene.shadows or scene.shading == "none":
        return lit
    L = np.asarray(scene.light, np.float64)
    casters = [s for s in scene.shapes if s.caster and s.lo is not None]
    spheres = [s.bounding_sphere() for s in casters]
    Ld = tuple(float(c) for c in L)
    for r in scene.receivers:
        plane = scene.shapes[r]
        n, c = plane.normal, plane.offset
        nL = float(n @ L)
        if abs(nL) < 0.05:
            continue
        e1, e2 = plane.axes[0], plane.axes[1]
        rid = r + scene.first_id
        for caster, (centre, radius) in zip(casters, spheres):
            s0 = (float(n @ centre) - c) / nL
            if s0 <= 0:
                continue
            S = centre - s0 * L
            a = radius / abs(nL)
            quad = [S + i * a * e1 + j * a * e2 for i, j in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
            # Nothing visible is nearer than Z = 1: clip there, or a shadow reaching behind the
            # camera would box the whole image.
            corners = _clip_near(quad, 1.0)
            if corners is None:
                continue
            box = cam.bbox(corners, view)
            if box is None:
                continue
            yy, xx = _pixels(v, rid, box)
            if not yy.size:
                continue
            P = _points(cam, view, v, yy, xx)
            blocked = np.isfinite(caster.intersect(P, Ld))
            lit[yy[blocked], xx[blocked]] = 0
    return lit


def _shade_view(scene: Scene, view: int, v: _View) -> tuple[np.ndarray, np.ndarray, Any]:
    """Clean image (H, W, 3), highlights (H, W, 3), and the water pixels' data for reflections."""
    cam = scene.camera
    H, W = cam.height, cam.width
    image = np.zeros((H, W, 3), np.float32)
    extra = np.zeros((H, W, 3), np.float32)
    # Flat views: one index array per scatter instead of two.
    image_flat, extra_flat = image.reshape(-1, 3), extra.reshape(-1, 3)
    O = cam.origin(view)
    lit = _shadows(scene, view, v).ravel()
    water = None
    if scene.sky is not None:
        yy, xx = np.nonzero(v.layer == 0)
        image[yy, xx] = scene.sky.colour(cam.gx[xx], cam.gy[yy], np.ones(yy.size, np.float32))
    for k, shape in enumerate(scene.shapes):
        box = v.boxes[k]
        if box is None:
            continue
        yy, xx = _pixels(v, k + scene.first_id, box)
        if not yy.size:
            continue
        flat = yy * W + xx
        P = _points(cam, view, v, yy, xx)
        rgb, spec, n = _shade(scene, shape, P, O, lit[flat], scene.light, True)
        image_flat[flat] = rgb
        if spec is not None:
            extra_flat[flat] = spec
        if k == scene.water and scene.shading == "all":
            pl, _ = shape.to_local(P)
            wet = shape.material.water_mask(pl[0], pl[1])
            if wet is not None and wet.any():
                water = (yy[wet], xx[wet], tuple(c[wet] for c in P), tuple(c[wet] for c in n))
    return image, extra, water


def _reflect(scene: Scene, view: int, water: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Colours reflected by the water pixels: the scene mirrored in the water plane, ray-cast
    from this view through ripple-perturbed directions at half resolution (ripples blur
    reflections anyway; it halves the cost of water scenes); returns (yy, xx, rgb (N, 3),
    fresnel (N,)) for the water pixels."""
    cam = scene.camera
    yy, xx, P, n = water
    plane = scene.shapes[scene.water]
    normal, offset = plane.normal, plane.offset
    M = np.eye(3) - 2 * np.outer(normal, normal)
    O = cam.origin(view)
    # Ray (i, j) of the half camera passes through full-resolution point (2j + 0.5, 2i + 0.5).
    Hh, Wh = (cam.height + 1) // 2, (cam.width + 1) // 2
    half = Camera(Hh, Wh, cam.focal / 2, (cam.cx - 0.5) / 2, (cam.cy - 0.5) / 2, cam.baseline)
    wet = np.zeros((Hh, Wh), bool)
    wet[yy // 2, xx // 2] = True
    hy, hx = np.nonzero(wet)
    dx0, dy0 = half.gx[hx], half.gy[hy]
    tw = plane.intersect(O, (dx0, dy0, 1.0))
    tw = np.where(np.isfinite(tw), tw, np.float32(0))  # a block centre above the horizon
    pl, _ = plane.to_local((O[0] + tw * dx0, tw * dy0, tw))
    # Ripples tilt the reflected rays (more vertically: reflections streak downwards).
    kx, ky, ph, ax, ay = scene.ripple
    dxh = np.zeros((Hh, Wh), np.float32)
    dyh = np.zeros((Hh, Wh), np.float32)
    dxh[hy, hx] = dx0 + np.float32(ax) * np.sin(kx * pl[0] + ky * pl[1] + ph)
    dyh[hy, hx] = dy0 + np.float32(ay) * np.sin(0.7 * ky * pl[0] - 1.3 * kx * pl[1] + 2 * ph)
    t_min = np.zeros((Hh, Wh), np.float32)
    t_min[hy, hx] = tw * np.float32(1.0001)
    depth = np.zeros((Hh, Wh), np.float32)  # 0: never hit; inf: look for the nearest hit
    depth[hy, hx] = np.inf
    twins = [s.mirrored(normal, offset) if k != scene.water else None for k, s in enumerate(scene.shapes)]
    mirror = copy.copy(scene)
    mirror.camera, mirror.shapes, mirror.light = half, twins, M @ np.asarray(scene.light)
    v = _cast(mirror, view, dirs=(dxh, dyh), depth=depth, t_min=t_min)
    rgb = np.zeros((Hh, Wh, 3), np.float32)
    hit = v.layer[hy, hx]
    miss = np.flatnonzero(hit < scene.first_id)
    if scene.sky is not None and miss.size:  # the sky in the mirrored direction
        d = M @ np.stack([dxh[hy[miss], hx[miss]], dyh[hy[miss], hx[miss]], np.ones(miss.size, np.float32)])
        rgb[hy[miss], hx[miss]] = scene.sky.colour(*d.astype(np.float32))
    for k, twin in enumerate(twins):
        sel = np.flatnonzero(hit == k + scene.first_id) if twin is not None else ()
        if not len(sel):
            continue
        iy, ix = hy[sel], hx[sel]
        t = v.depth[iy, ix]
        Q = (O[0] + t * dxh[iy, ix], t * dyh[iy, ix], t)
        rgb[iy, ix], _, _ = _shade(mirror, twin, Q, O, np.ones(sel.size, np.float32), mirror.light, False)
    # Spread into the dry neighbours (normalised blur), so upsampling mixes in no black.
    weight = cv2.GaussianBlur(wet.astype(np.float32), (0, 0), 0.8)
    rgb = cv2.GaussianBlur(rgb, (0, 0), 0.8) / np.maximum(weight, 1e-6)[..., None]
    rgb = cv2.resize(rgb, (cam.width, cam.height), interpolation=cv2.INTER_LINEAR)[yy, xx]
    # Schlick's Fresnel term for water (F0 = 0.02) at the angle to this view.
    V = (O[0] - P[0], O[1] - P[1], O[2] - P[2])
    cos = np.abs(_dot(n, V)) / np.sqrt(_dot(V, V))
    fresnel = (0.02 + 0.98 * (1 - cos) ** 5) * np.float32(scene.reflectivity)
    return yy, xx, rgb, np.clip(fresnel, 0, 1).astype(np.float32)


def _non_occluded(scene: Scene, view: int, v: _View, other: _View, disp: np.ndarray) -> np.ndarray:
    """Pixels whose point the other view sees: its match lies inside that view, between two
    pixels of the same shape, and the other camera's ray through the point meets that shape
    first at the point itself (no self-occlusion)."""
    cam = scene.camera
    H, W = disp.shape
    sign = -1.0 if view == 0 else 1.0
    target = np.arange(W, dtype=np.float32)[None, :] + np.float32(sign) * disp
    lo = np.floor(target).astype(np.int64)
    hi = np.where(target == lo, lo, lo + 1)
    inside = (lo >= 0) & (hi <= W - 1)
    lo_c, hi_c = np.clip(lo, 0, W - 1), np.clip(hi, 0, W - 1)
    same = (np.take_along_axis(other.layer, lo_c, 1) == v.layer) & (np.take_along_axis(other.layer, hi_c, 1) == v.layer)
    nocc = inside & same & (v.layer >= 0)
    O = cam.origin(1 - view)
    for k, shape in enumerate(scene.shapes):
        if isinstance(shape, Plane) and not isinstance(shape, Cutout):
            continue  # a plane never hides itself
        box = v.boxes[k]
        if box is None:
            continue
        rows, cols = box
        yy, xx = np.nonzero(nocc[rows, cols] & (v.layer[rows, cols] == k + scene.first_id))
        if not yy.size:
            continue
        yy, xx = yy + rows.start, xx + cols.start
        P = _points(cam, view, v, yy, xx)
        D = ((P[0] - O[0]) / P[2], P[1] / P[2], np.ones_like(P[2]))
        t = shape.intersect(O, D)
        nocc[yy, xx] = t >= P[2] * np.float32(1 - _VISIBLE_RTOL)
    return nocc


def render(scene: Scene, reflections: bool = True) -> dict[str, np.ndarray]:
    """Render both views of ``scene``.

    Args:
        scene: what to render.
        reflections: ray-cast the water's reflections (shading "all" and a scene.water only).

    Returns:
        dict with ``left_clean``, ``right_clean`` ((H, W, 3) float32, the view-independent
        colours, clipped to [0, 1]), ``left_extra``, ``right_extra`` ((H, W, 3) float32:
        highlights and reflections to add in the final images; zero unless shading="all"),
        ``disp``, ``disp_right`` ((H, W) float32 pixels, f b / Z, 0 for the sky), ``nocc``,
        ``nocc_right`` ((H, W) bool), ``layer``, ``layer_right`` ((H, W) int16).
    """
    cam = scene.camera
    fb = float(cam.focal) * float(cam.baseline)
    views = [_cast(scene, view) for view in (0, 1)]
    out: dict[str, np.ndarray] = {}
    disps = []
    for v in views:
        with np.errstate(divide="ignore"):
            disps.append((np.float32(fb) / v.depth).astype(np.float32))
    gain = None
    for view, (v, name) in enumerate(zip(views, ("left", "right"))):
        image, extra, water = _shade_view(scene, view, v)
        if reflections and water is not None:
            yy, xx, rgb, fresnel = _reflect(scene, view, water)
            # Stored as the change the reflection makes: final = clean + extra.
            base = image[yy, xx]
            extra[yy, xx] += fresnel[:, None] * (rgb - base)
        if scene.exposure is not None:
            # One factor for both views (from the left one), so the clean pair stays consistent.
            if gain is None:
                gain = np.float32(np.clip(scene.exposure / max(float(image.mean()), 1e-3), 0.5, 4.0))
            image *= gain
            extra *= gain
        out[f"{name}_clean"] = np.clip(image, 0.0, 1.0, out=image)
        out[f"{name}_extra"] = extra
    out["disp"], out["disp_right"] = disps
    out["nocc"] = _non_occluded(scene, 0, views[0], views[1], disps[0])
    out["nocc_right"] = _non_occluded(scene, 1, views[1], views[0], disps[1])
    out["layer"], out["layer_right"] = views[0].layer, views[1].layer
    return out


# ------------------------------------------------------------------------------- scene builder


def _unit(v: Any) -> np.ndarray:
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


def _rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation (rows = axes)."""
    q = rng.standard_normal(4)
    a, b, c, d = q / np.linalg.norm(q)
    return np.array(
        [
            [a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)],
            [2 * (b * c + a * d), a * a - b * b + c * c - d * d, 2 * (c * d - a * b)],
            [2 * (b * d - a * c), 2 * (c * d + a * b), a * a - b * b - c * c + d * d],
        ]
    )


def _frame_about(up: np.ndarray, heading: np.ndarray, yaw: float) -> np.ndarray:
    """Axes (x horizontal, y horizontal, z = up) turned by ``yaw`` about ``up`` from ``heading``."""
    h = _unit(heading - (heading @ up) * up)
    side = np.cross(up, h)
    x = np.cos(yaw) * h + np.sin(yaw) * side
    return np.array([x, np.cross(up, x), up])


def _cutout_mask(rng: np.random.Generator, kind: str | None = None) -> np.ndarray:
    """A (m, m) uint8 silhouette filling most of its square: polygon, ring, branches, blob,
    fence or tree."""
    m = _MASK_SIZE
    mask = np.zeros((m, m), np.uint8)
    c = m / 2
    kind = kind or str(rng.choice(["polygon", "ring", "branch", "blob", "fence"], p=[0.3, 0.15, 0.2, 0.2, 0.15]))
    if kind == "polygon":
        n = int(rng.integers(3, 10))
        angles = np.sort(rng.uniform(0, 2 * np.pi, n))
        radii = c * rng.uniform(0.45, 0.98, n)
        pts = np.stack([c + radii * np.cos(angles), c + radii * np.sin(angles)], 1)
        cv2.fillPoly(mask, [np.round(pts).astype(np.int32)], 255)
    elif kind == "ring":
        axes = (int(c * 0.95), int(c * rng.uniform(0.4, 0.95)))
        thick = max(2, int(c * rng.uniform(0.1, 0.35)))
        cv2.ellipse(mask, (int(c), int(c)), axes, float(rng.uniform(0, 180)), 0, 360, 255, thick)
    elif kind == "branch":
        start = np.array([c, m - 2.0])
        _draw_branch(mask, rng, start, -np.pi / 2 + rng.uniform(-0.4, 0.4), m * 0.4, 4)
        mask = cv2.dilate(mask, np.ones((2, 2), np.uint8)) * 255
    elif kind == "blob" or kind == "tree":
        noise = _fractal_noise(rng, m)[..., 0]
        yy, xx = np.mgrid[0:m, 0:m] / (m / 2) - 1
        crown_y = -0.25 if kind == "tree" else 0.0
        r = np.sqrt(xx**2 + ((yy - crown_y) / (0.75 if kind == "tree" else 1.0)) ** 2)
        mask = ((noise + 0.6 * (1 - r)) > 0.75).astype(np.uint8) * 255
        if kind == "tree":
            w = max(2, int(m * rng.uniform(0.04, 0.1)))
            mask[int(m * 0.55) :, int(c) - w : int(c) + w] = 255
    else:  # fence: posts and rails
        posts = int(rng.integers(3, 9))
        w = max(2, int(m / posts * rng.uniform(0.15, 0.5)))
        for x in np.linspace(w, m - w, posts):
            mask[:, int(x) - w // 2 : int(x) + (w + 1) // 2] = 255
        for y in rng.uniform(0.1, 0.9, int(rng.integers(1, 4))) * m:
            mask[int(y) - w // 2 : int(y) + w // 2 + 1] = 255
    # Row 0 of the mask is local y = -half_v; the makers draw images top down, local y is up.
    return np.ascontiguousarray(mask[::-1])


class _Builder:
    """Draws one scene of a layout from the rng; lengths in units of the nearest depth."""

    def __init__(self, config: SyntheticConfig, rng: np.random.Generator, natural: Sequence[Texture]) -> None:
        self.cfg, self.rng, self.natural = config, rng, natural
        H, W = config.height, config.width
        fov = np.deg2rad(rng.uniform(*config.fov))
        self.f = W / (2 * np.tan(fov / 2))
        self.cx = (W - 1) / 2 + rng.uniform(-0.03, 0.03) * W
        self.cy = (H - 1) / 2 + rng.uniform(-0.03, 0.03) * H
        d_max = float(config.max_disp) * (1 - _MAX_DISP_MARGIN)
        self.d_top = d_max * rng.uniform(*config.disp_top)
        self.camera = Camera(H, W, self.f, self.cx, self.cy, self.d_top / self.f)
        self.shapes: list[Shape] = []
        self.H, self.W = H, W

    # ------------------------------------------------------------------ materials
    def material(
        self,
        z_ref: float,
        kinds: Sequence[int] | None = None,
        natural: bool | None = None,
        background: bool = False,
        macro: bool = False,
        specular: bool = True,
    ) -> Material:
        rng, cfg = self.rng, self.cfg
        if kinds is None and natural is None and not background and cfg.flat_prob > 0:
            if rng.random() < cfg.flat_prob:  # a textureless foreground object
                kinds, natural = [_FLAT], False
        if natural is None:
            natural = rng.random() < cfg.natural_prob
        perm = (0, 1, 2)
        photo = bool(natural and self.natural)
        if photo:
            texture = self.natural[int(rng.integers(len(self.natural)))]
            if rng.random() < 0.3:
                perm = tuple(rng.permutation(3))
            tint = rng.uniform(0.7, 1.2, 3)
        else:
            if kinds is None:
                kind = int(rng.choice(len(_PROCEDURAL), p=_BACKGROUND_P if background else _PROCEDURAL_P))
            else:
                kind = int(kinds[int(rng.integers(len(kinds)))])
            texture = _bank(kind, int(rng.integers(_BANK_PER_KIND)))
            tint = rng.uniform(0.75, 1.25, 3)
        rho = np.exp(rng.uniform(*np.log(cfg.texture_density)))
        density = rho * self.f / z_ref
        # Bank textures carry v1's grain already; photographs get it here, as v1 gives it them.
        grain = rng.uniform(*_GRAIN_AMPLITUDE) if photo and rng.random() < _GRAIN_PROB else 0.0
        spec, shin = 0.0, 32.0
        if specular and rng.random() < 0.4:
            spec, shin = rng.uniform(0.1, 0.6), float(np.exp(rng.uniform(np.log(8), np.log(200))))
        macro_spec = None
        if macro:
            macro_spec = (
                _bank(_NOISE, int(rng.integers(_BANK_PER_KIND))),
                density / rng.uniform(16, 64),
                rng.uniform(0.1, 0.45),
            )
        return Material(
            texture,
            density,
            rng.uniform(0, 2 * np.pi),
            rng.uniform(0, 4096, 2),
            tint,
            rng.uniform(0.6, 1.4),
            perm,
            grain,
            spec,
            shin,
            macro_spec,
        )

    # ------------------------------------------------------------------ objects
    def inverse_depth(self, q_lo: float) -> float:
        """Disparity as a fraction of d_top: many far objects, a few near ones."""
        return q_lo + (1 - q_lo) * self.rng.random() ** self.cfg.disp_power

    def object_kind(self) -> str:
        kinds = self.cfg.objects
        weights = np.array(
            [{"sphere": 1.0, "cylinder": 1.0, "box": 1.2, "bumps": 0.4, "cutout": 1.0}[k] for k in kinds]
        )
        return str(kinds[int(self.rng.choice(len(kinds), p=weights / weights.sum()))])

    def make(self, kind: str, centre: np.ndarray, radius: float, axes: np.ndarray, z_ref: float) -> Shape:
        """A shape of ``kind`` whose bounding sphere is (centre, radius)."""
        rng = self.rng
        material = self.material(z_ref)
        if kind == "sphere":
            return Sphere(centre, axes, radius, material)
        if kind == "box":
            half = _unit(rng.uniform(0.15, 1.0, 3)) * radius
            return Box(centre, axes, half, material)
        if kind == "cylinder":
            alpha = rng.uniform(0.2, 1.35)
            return Cylinder(centre, axes, radius * np.cos(alpha), radius * np.sin(alpha), material)
        if kind == "bumps":
            dims = _unit([rng.uniform(0.6, 1.0), rng.uniform(0.6, 1.0), rng.uniform(0.15, 0.5)]) * radius
            a, b, half_h = dims
            peak = 2 * half_h
            n = int(rng.integers(2, 4))
            amps = rng.uniform(0.05, 0.2, n) * peak
            base = peak - amps.sum()
            waves = rng.uniform(-1, 1, (n, 2)) * (2 * np.pi / np.array([a, b])) * rng.uniform(0.5, 1.5)
            origin = centre - half_h * axes[2]
            return HeightField(origin, axes, a, b, base, amps, waves, rng.uniform(0, 2 * np.pi, n), material)
        beta = rng.uniform(0.5, 1.07)
        return Cutout(centre, axes, radius * np.cos(beta), radius * np.sin(beta), _cutout_mask(rng), material)

    def push_back(self, shape: Shape, direction: np.ndarray) -> Shape:
        """Move ``shape`` along ``direction`` until all of it is at depth >= 1."""
        z = shape.corners()[:, 2].min()
        if z < 1.001:
            shape.translate(direction * (1.001 - z) / direction[2])
        return shape

    def floating(self, q_lo: float, near: bool = False) -> Shape:
        rng, W, H = self.rng, self.W, self.H
        q = rng.uniform(0.85, 1.0) if near else self.inverse_depth(q_lo)
        z = 1 / q
        d = q * self.d_top
        x = rng.uniform(-0.1 * W, 1.05 * W + d)
        y = rng.uniform(-0.1 * H, 1.1 * H)
        r_px = H * np.exp(rng.uniform(np.log(0.03), np.log(0.3)))
        centre = np.array([(x - self.cx) * z / self.f, (y - self.cy) * z / self.f, z])
        radius = r_px * z / self.f
        shape = self.make(self.object_kind(), centre, radius, _rotation(rng), z)
        return self.push_back(shape, np.array([0.0, 0.0, 1.0]))

    def standing(
        self, kind: str, ground_point: np.ndarray, up: np.ndarray, height: float, width: float, heading: np.ndarray
    ) -> Shape:
        """An upright object of ``kind`` on a support plane at ``ground_point``."""
        rng = self.rng
        z_ref = max(float(ground_point[2]), 1.0)
        yaw = rng.uniform(-np.pi, np.pi)
        axes = _frame_about(up, heading, yaw)
        material = self.material(z_ref)
        if kind == "sphere":
            r = width / 2
            return Sphere(ground_point + up * r * rng.uniform(0.4, 1.0), _rotation(rng), r, material)
        if kind == "cylinder":
            return Cylinder(ground_point + up * height / 2, axes, width / 2, height / 2, material)
        if kind == "box":
            half = np.array([width / 2, width / 2 * rng.uniform(0.3, 1.5), height / 2])
            return Box(ground_point + up * height / 2, axes, half, material)
        if kind == "bumps":
            a, b = width / 2, width / 2 * rng.uniform(0.6, 1.4)
            peak = min(height, width) * rng.uniform(0.3, 0.8)
            n = int(rng.integers(2, 4))
            amps = rng.uniform(0.05, 0.2, n) * peak
            waves = rng.uniform(-1, 1, (n, 2)) * (2 * np.pi / np.array([a, b])) * rng.uniform(0.5, 1.5)
            return HeightField(
                ground_point - up * 0.02 * peak,
                axes,
                a,
                b,
                peak - amps.sum(),
                amps,
                waves,
                rng.uniform(0, 2 * np.pi, n),
                material,
            )
        # Cut-outs stand facing the camera, give or take.
        facing = _frame_about(up, heading, np.pi / 2 + rng.uniform(-0.8, 0.8))
        cut_axes = np.array([facing[0], up, np.cross(facing[0], up)])
        mask_kind = str(rng.choice(["tree", "fence", "polygon", "branch"], p=[0.4, 0.25, 0.2, 0.15]))
        return Cutout(
            ground_point + up * height / 2,
            cut_axes,
            width / 2,
            height / 2,
            _cutout_mask(rng, mask_kind),
            self.material(z_ref, kinds=[_FOLIAGE]) if mask_kind == "tree" else material,
        )

    # ------------------------------------------------------------------ environment helpers
    def corner_rays(self) -> list[tuple[tuple[float, float, float], np.ndarray]]:
        cam = self.camera
        xs, ys = (0.0, self.W - 1.0), (0.0, self.H - 1.0)
        return [
            (cam.origin(v), np.array([(x - self.cx) / self.f, (y - self.cy) / self.f, 1.0]))
            for v in (0, 1)
            for x in xs
            for y in ys
        ]

    def offset_for(self, normal: np.ndarray, q_max: float) -> float | None:
        """Offset c of the plane normal . P = c that the image corners of both views see at
        inverse depth <= q_max (the plane's largest disparity is q_max d_top); None if a corner
        does not see it (the plane's 1/Z is affine over the image, so corners bound it)."""
        c = 0.0
        for O, D in self.corner_rays():
            nd = float(normal @ D)
            if nd > 0:
                c = max(c, nd / q_max + float(normal @ O))
        return c

    def plane(self, normal: np.ndarray, offset: float, heading: np.ndarray, material: Material) -> Plane:
        normal = _unit(normal)
        x = _unit(np.cross(heading, normal)) if abs(heading @ normal) < 0.99 else _unit(np.cross([1.0, 0, 0], normal))
        return Plane(normal * offset, np.array([x, np.cross(normal, x), normal]), material)

    def light(
        self, up: np.ndarray, right: np.ndarray, forward: np.ndarray, elevation: tuple[float, float]
    ) -> np.ndarray:
        rng = self.rng
        el = np.deg2rad(rng.uniform(*elevation))
        az = rng.uniform(0, 2 * np.pi)
        return _unit(np.cos(el) * (np.cos(az) * right + np.sin(az) * forward) + np.sin(el) * up)

    def pose(self, horizon: tuple[float, float], roll: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Up, forward (horizontal) and right vectors of a camera whose horizon is at a row drawn
        from ``horizon`` (fractions of H), rolled by up to ``roll`` degrees."""
        rng = self.rng
        y_h = rng.uniform(*horizon) * self.H
        pitch = np.arctan((self.cy - y_h) / self.f)  # > 0: looking down
        up = np.array([0.0, -np.cos(pitch), -np.sin(pitch)])
        forward = np.array([0.0, -np.sin(pitch), np.cos(pitch)])
        a = np.deg2rad(rng.uniform(-roll, roll))
        Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        up, forward = Rz @ up, Rz @ forward
        return up, forward, np.cross(forward, up)

    def scene(self, **kwargs: Any) -> Scene:
        cfg, rng = self.cfg, self.rng
        # Small shapes' textures placed so that no folding is needed (faster, same look); a
        # material shared by several shapes (a table's parts) is placed for the largest.
        extents: dict[int, tuple[Material, float]] = {}
        for shape in self.shapes:
            if type(shape.material) is Material:
                material, extent = extents.get(id(shape.material), (shape.material, 0.0))
                extents[id(material)] = (material, max(extent, shape.uv_extent()))
        for material, extent in extents.values():
            if np.isfinite(extent):
                material.fit(extent, rng)
        return Scene(
            camera=self.camera,
            shapes=self.shapes,
            shading=cfg.materials,
            shadows=cfg.shadows,
            ambient=rng.uniform(0.25, 0.55),
            diffuse=rng.uniform(0.5, 0.9),
            light_rgb=rng.uniform(0.9, 1.1, 3).astype(np.float32),
            exposure=rng.uniform(0.35, 0.55),
            **kwargs,
        )

    # ------------------------------------------------------------------ layouts
    def outdoor(self) -> Scene:
        rng, cfg, H = self.rng, self.cfg, self.H
        up, forward, right = self.pose((0.2, 0.55), 3.0)
        down = -up
        g = rng.uniform(*cfg.ground_disp)
        h = self.offset_for(down, g)
        # Ground coordinates: u across, v along a road / river turned a little from straight ahead.
        heading = _frame_about(up, forward, rng.uniform(-0.35, 0.35))[0]
        ground_kind = str(rng.choice(["road", "field", "water"], p=[0.35, 0.3, 0.35]))
        z_near = 1 / g
        # Grass, earth, gravel: photographs or foliage, in muted colours.
        field = self.material(z_near, kinds=[_FOLIAGE], background=True, macro=True, specular=False)
        field.saturation = rng.uniform(0.3, 1.0)
        if ground_kind == "road":
            road = self.material(z_near, kinds=[_NOISE], natural=rng.random() < 0.4, background=True, macro=True)
            road.tint = np.full(3, rng.uniform(0.35, 0.8), np.float32) * rng.uniform(0.95, 1.05, 3).astype(np.float32)
            road.saturation = rng.uniform(0.0, 0.3)
            lanes = int(rng.integers(1, 4))
            half = h * rng.uniform(1.2, 2.2) * lanes
            material: Material = RoadMaterial(
                road,
                field,
                rng.uniform(-0.5, 0.5) * half,
                half,
                lanes,
                h * rng.uniform(0.05, 0.1),
                (h * rng.uniform(4, 8), h * rng.uniform(1.5, 3)),
                rng.uniform(0.8, 0.95, 3) * [1, 1, rng.uniform(0.5, 1)],
            )
        elif ground_kind == "water":
            water = self.material(z_near, kinds=[_WATER], natural=False, background=True)
            water.specular, water.shininess = rng.uniform(0.3, 0.9), rng.uniform(60, 400)
            width = h * rng.uniform(4, 40)
            material = RiverMaterial(
                water,
                field,
                rng.uniform(-0.3, 0.3) * width,
                width,
                (width * rng.uniform(0, 0.5), 2 * np.pi / (h * rng.uniform(20, 200)), rng.uniform(0, 2 * np.pi)),
            )
        else:
            material = field
        ground = Plane(down * h, _ground_axes(up, heading), material)
        self.shapes.append(ground)
        receivers = [0]
        # Skylines: hills, tree lines, buildings at near-zero disparity.
        q_far = rng.uniform(0.004, 0.04)
        for layer in range(int(rng.integers(0, 3))):
            q = q_far * (1 + 1.5 * layer) * rng.uniform(0.8, 1.2)
            z = 1 / q
            base = down * h + forward * ((z - float(down[2] * h)) / forward[2])
            top_px = H * rng.uniform(0.03, 0.3)
            xs, heights = _profile(rng, z * self.W / self.f * 3, top_px * z / self.f)
            axes = _frame_about(up, forward, np.pi / 2 + rng.uniform(-0.3, 0.3))
            sky_axes = np.array([axes[0], up, np.cross(axes[0], up)])
            self.shapes.append(
                Skyline(
                    base,
                    sky_axes,
                    xs,
                    heights,
                    self.material(z, kinds=[_FOLIAGE, _NOISE], background=True, specular=False),
                )
            )
        q_lo = q_far * 1.5
        # Poles and wires.
        if cfg.poles and rng.random() < 0.6:
            self.poles(up, down, h, forward, heading, q_lo)
        count = int(rng.integers(cfg.num_objects[0], cfg.num_objects[1] + 1))
        for i in range(count):
            if rng.random() < 0.35:
                self.shapes.append(self.floating(q_lo, near=i == 0 and rng.random() < 0.7))
                continue
            q = rng.uniform(0.85, 1.0) if i == 0 and rng.random() < 0.7 else self.inverse_depth(q_lo)
            z = 1 / q
            x = rng.uniform(-0.1 * self.W, 1.05 * self.W + q * self.d_top)
            point = self.ground_point(down, h, x, z)
            # At most most of the image tall: a near object must not hide the whole scene.
            size = min(h * np.exp(rng.uniform(np.log(0.15), np.log(3.0))), rng.uniform(0.3, 0.9) * H * z / self.f)
            kind = self.object_kind()
            if (
                kind in ("sphere", "cylinder")
                and "sphere" in cfg.objects
                and "cylinder" in cfg.objects
                and rng.random() < 0.3
            ):
                self.tree(point, up, size * 2, forward)
                continue
            width = size * rng.uniform(0.3, 1.2)
            self.shapes.append(self.push_back(self.standing(kind, point, up, size, width, forward), forward))
        # The sky: uniform, a gradient or clouds.
        style = rng.choice(3, p=[0.25, 0.35, 0.4])
        horizon_rgb = rng.uniform([0.6, 0.65, 0.7], [0.95, 0.95, 1.0])
        zenith = horizon_rgb if style == 0 else rng.uniform([0.15, 0.3, 0.55], [0.55, 0.7, 0.95])
        if rng.random() < 0.15:  # overcast or dusk
            zenith = horizon_rgb * rng.uniform(0.6, 1.0, 3)
        sky = Sky(
            up,
            right,
            forward,
            horizon_rgb,
            zenith,
            rng.uniform(0.3, 0.7) if style == 2 else 0.0,
            np.full(3, rng.uniform(0.8, 1.0)) * rng.uniform(0.95, 1.0, 3),
            rng.uniform(4.0, 16.0),
            self.f,
            tuple(rng.uniform(0, 1000, 2)),
        )
        light = self.light(up, right, forward, (15, 75))
        ripple = (
            rng.uniform(1, 6) / h,
            rng.uniform(4, 16) / h,
            rng.uniform(0, 2 * np.pi),
            rng.uniform(0.0, 0.006),
            rng.uniform(0.003, 0.02),
        )
        return self.scene(
            sky=sky,
            light=light,
            receivers=tuple(receivers),
            water=0 if ground_kind == "water" else None,
            reflectivity=rng.uniform(0.6, 1.0),
            ripple=ripple,
        )

    def ground_point(self, down: np.ndarray, h: float, x: float, z: float) -> np.ndarray:
        """The point of the plane down . P = h at depth z below image column x."""
        X = (x - self.cx) * z / self.f
        # down . (X, Y, z) = h
        Y = (h - down[0] * X - down[2] * z) / down[1]
        return np.array([X, Y, z])

    def tree(self, point: np.ndarray, up: np.ndarray, height: float, forward: np.ndarray) -> None:
        rng = self.rng
        z_ref = max(float(point[2]), 1.0)
        trunk_r = height * rng.uniform(0.015, 0.05)
        trunk_h = height * rng.uniform(0.4, 0.7)
        trunk = Cylinder(
            point + up * trunk_h / 2,
            _frame_about(up, forward, 0.0),
            trunk_r,
            trunk_h / 2,
            self.material(z_ref, kinds=[_NOISE]),
        )
        shapes = [trunk]
        crown_r = height * rng.uniform(0.15, 0.35)
        foliage = self.material(z_ref, kinds=[_FOLIAGE], natural=False, specular=False)
        for _ in range(int(rng.integers(1, 4))):
            offset = up * (trunk_h + crown_r * rng.uniform(-0.2, 0.6)) + _unit(rng.standard_normal(3)) * crown_r * 0.4
            shapes.append(Sphere(point + offset, _rotation(rng), crown_r * rng.uniform(0.6, 1.0), foliage))
        # Keep the tree together when it must move back.
        z = min(s.corners()[:, 2].min() for s in shapes)
        if z < 1.001:
            delta = forward * (1.001 - z) / forward[2]
            for s in shapes:
                s.translate(delta)
        self.shapes.extend(shapes)

    def poles(self, up, down, h, forward, heading, q_lo) -> None:
        """A row of poles along the road / bank, wires between their tops."""
        rng = self.rng
        n = int(rng.integers(2, 7))
        side = rng.choice([-1, 1]) * h * rng.uniform(1.5, 8)
        across = _ground_axes(up, heading)[0]
        start = rng.uniform(1.5, 6) * h
        step = h * rng.uniform(4, 15)
        height = h * rng.uniform(2, 5)
        tops = []
        material = self.material(start, kinds=[_NOISE], natural=False)
        base0 = down * h  # the ground point below the camera
        for i in range(n):
            foot = base0 + across * side + heading * (start + i * step)
            if foot[2] < 1.05:
                continue
            r = max(h * rng.uniform(0.02, 0.05), 0.8 * foot[2] / self.f)
            pole = Cylinder(foot + up * height / 2, _frame_about(up, heading, 0.0), r, height / 2, material)
            self.shapes.append(self.push_back(pole, heading))
            tops.append(pole.origin + up * height * 0.45)
        wire = self.material(start, kinds=[_NOISE], natural=False, specular=False)
        wire.tint = np.full(3, rng.uniform(0.1, 0.4), np.float32)
        for wires in range(int(rng.integers(1, 4))):
            drop = up * height * 0.08 * wires
            for a, b in zip(tops[:-1], tops[1:]):
                a, b = a - drop, b - drop
                sag = h * rng.uniform(0.05, 0.3)
                pts = [a + (b - a) * s - up * sag * 4 * s * (1 - s) for s in np.linspace(0, 1, 4)]
                for p, q in zip(pts[:-1], pts[1:]):
                    self.segment(p, q, wire)

    def segment(self, a: np.ndarray, b: np.ndarray, material: Material) -> None:
        """A thin cylinder from a to b, at least about one pixel wide."""
        axis = b - a
        length = np.linalg.norm(axis)
        z = _unit(axis)
        x = _unit(np.cross(z, [0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.cross(z, [1.0, 0.0, 0.0]))
        r = 0.6 * max(a[2], b[2]) / self.f
        if min(a[2], b[2]) - r < 1.001:
            return
        segment = Cylinder((a + b) / 2, np.array([x, np.cross(z, x), z]), r, length / 2, material)
        segment.caster = False  # a wire's shadow is a line few pixels would show, at a cost per receiver
        self.shapes.append(segment)

    def indoor(self) -> Scene:
        rng, cfg = self.rng, self.cfg
        up, forward, right = self.pose((0.35, 0.65), 2.0)
        hfov = np.arctan(self.W / 2 / self.f)
        yaw = rng.uniform(-1, 1) * min(np.deg2rad(35), np.deg2rad(85) - hfov)
        room = _frame_about(up, forward, yaw)  # rows: across, along, up
        across, along = room[1] * -1, room[0]
        # Room in units of the camera's height above the floor, then scaled to the near limit.
        dims = {
            "floor": (-up, 1.0),
            "ceiling": (up, rng.uniform(0.3, 1.5)),
            "left": (-across, rng.uniform(0.8, 4.0)),
            "right": (across, rng.uniform(0.8, 4.0)),
            "back": (along, rng.uniform(2.5, 10.0)),
        }
        g = rng.uniform(*cfg.ground_disp)
        scale = 0.0
        for normal, c in dims.values():
            for O, D in self.corner_rays():
                nd = float(normal @ D)
                if nd > 0:
                    scale = max(scale, (nd / g + float(normal @ O)) / c)
        receivers = []
        for name, (normal, c) in dims.items():
            z_ref = 1 / g
            natural = None if name in ("back", "left", "right") else (rng.random() < 0.4)
            material = self.material(
                z_ref, natural=natural, background=True, macro=name == "floor", specular=name == "floor"
            )
            receivers.append(len(self.shapes))
            self.shapes.append(self.plane(normal, c * scale, along if name in ("floor", "ceiling") else up, material))
        hc = scale  # camera height above the floor
        back = dims["back"][1] * scale
        floor_point = lambda x, z: self.ground_point(-up, hc, x, z)  # noqa: E731
        q_lo = 1 / back
        count = int(rng.integers(cfg.num_objects[0], cfg.num_objects[1] + 1))
        placed = 0
        if rng.random() < 0.75:
            placed = self.table(up, along, across, hc, q_lo, count)
        # Posters on the back wall.
        back_plane = self.shapes[receivers[4]]
        for _ in range(int(rng.integers(0, 4))):
            x, y = rng.uniform(0.1, 0.9) * self.W, rng.uniform(0.05, 0.6) * self.H
            d = np.array([(x - self.cx) / self.f, (y - self.cy) / self.f, 1.0])
            t = back_plane.offset / float(back_plane.normal @ d)
            if not np.isfinite(t) or t <= 1:
                continue
            size = t / self.f * self.H * rng.uniform(0.1, 0.3)
            axes = np.array([back_plane.axes[0], back_plane.axes[1], back_plane.normal])
            half = (size * rng.uniform(0.6, 1.4), size, size * 0.02)
            self.shapes.append(
                Box(
                    d * t - back_plane.normal * size * 0.02,
                    axes,
                    half,
                    self.material(t, natural=True if self.natural else None, specular=True),
                )
            )
        for i in range(placed, count):
            if rng.random() < 0.5:
                self.shapes.append(self.floating(q_lo, near=i == placed and rng.random() < 0.6))
                continue
            q = self.inverse_depth(q_lo)
            point = floor_point(rng.uniform(-0.1, 1.1) * self.W, 1 / q)
            size = min(hc * np.exp(rng.uniform(np.log(0.1), np.log(1.2))), rng.uniform(0.3, 0.9) * self.H / q / self.f)
            kind = self.object_kind()
            self.shapes.append(
                self.push_back(self.standing(kind, point, up, size, size * rng.uniform(0.3, 1.5), along), along)
            )
        light = self.light(up, right, forward, (30, 85))
        return self.scene(light=light, receivers=tuple(receivers))

    def table(self, up, along, across, hc, q_lo, count) -> int:
        """A table (top and four legs) with objects on it; returns how many objects it holds."""
        rng = self.rng
        z = 1 / self.inverse_depth(max(q_lo, 0.15))
        centre_floor = self.ground_point(-up, hc, rng.uniform(0.25, 0.75) * self.W, z)
        top_h = hc * rng.uniform(0.45, 0.8)
        half = np.array([hc * rng.uniform(0.3, 0.8), hc * rng.uniform(0.25, 0.6), hc * 0.02])
        axes = _frame_about(up, along, rng.uniform(-0.5, 0.5))
        material = self.material(z)
        parts = [Box(centre_floor + up * top_h, axes, half, material)]
        leg = hc * 0.025
        for sx in (-1, 1):
            for sy in (-1, 1):
                foot = centre_floor + axes[0] * sx * (half[0] - 2 * leg) + axes[1] * sy * (half[1] - 2 * leg)
                parts.append(Box(foot + up * top_h / 2, axes, (leg, leg, top_h / 2), material))
        n = min(count, int(rng.integers(2, 7)))
        top_point = centre_floor + up * (top_h + half[2])
        for _ in range(n):
            point = top_point + axes[0] * rng.uniform(-0.8, 0.8) * half[0] + axes[1] * rng.uniform(-0.8, 0.8) * half[1]
            size = hc * np.exp(rng.uniform(np.log(0.05), np.log(0.35)))
            parts.append(self.standing(self.object_kind(), point, up, size, size * rng.uniform(0.4, 1.2), along))
        z_min = min(p.corners()[:, 2].min() for p in parts)
        if z_min < 1.001:
            delta = along * (1.001 - z_min) / along[2]
            for p in parts:
                p.translate(delta)
        self.shapes.extend(parts)
        return n

    def flying(self) -> Scene:
        rng, cfg = self.rng, self.cfg
        tilt = rng.uniform(-0.45, 0.45, 2)
        q_bg = rng.uniform(0.01, 0.35)
        for _ in range(8):
            normal = _unit([tilt[0], tilt[1], 1.0])
            if all(float(normal @ D) > 0.05 for _, D in self.corner_rays()):
                break
            tilt = tilt / 2
        c = self.offset_for(normal, q_bg)
        self.shapes.append(
            self.plane(
                normal,
                c,
                np.array([0.0, -1.0, 0.0]),
                self.material(1 / q_bg, background=True, macro=rng.random() < 0.5),
            )
        )
        count = int(rng.integers(cfg.num_objects[0], cfg.num_objects[1] + 1))
        for i in range(count):
            self.shapes.append(self.floating(q_bg * 1.05, near=i == 0 and rng.random() < 0.7))
        light = _unit([rng.uniform(-1, 1), rng.uniform(-1, 0.3), -rng.uniform(0.3, 1.0)])
        return self.scene(light=light, receivers=(0,))


def _ground_axes(up: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Frame of a ground plane: x across, y = ``heading`` (along), z = down (its normal)."""
    along = _unit(heading - (heading @ up) * up)
    down = -up
    return np.array([np.cross(along, down), along, down])


def _noise_1d(rng: np.random.Generator, n: int) -> np.ndarray:
    """Fractal noise in [0, 1] at n points: octaves of linearly interpolated random values."""
    total = np.zeros(n)
    x = np.linspace(0, 1, n)
    persistence = rng.uniform(0.4, 0.75)
    for octave in range(int(rng.integers(3, 7))):
        knots = 4 * 2**octave + 1
        total += persistence**octave * np.interp(x, np.linspace(0, 1, knots), rng.random(knots))
    return (total - total.min()) / max(np.ptp(total), 1e-9)


def _profile(rng: np.random.Generator, extent: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """A skyline: heights (>= 0) at positions over [-extent, extent]: rolling hills, a tree
    line (bumpy) or buildings (steps)."""
    n = 512
    xs = np.linspace(-extent, extent, n)
    style = rng.choice(3)
    if style == 0:
        heights = height * (0.2 + 0.8 * _noise_1d(rng, n))
    elif style == 1:
        heights = height * (0.4 + 0.3 * _noise_1d(rng, n) + 0.3 * rng.random(n) ** 2)
    else:
        edges = np.sort(rng.uniform(-extent, extent, int(rng.integers(8, 40))))
        levels = height * rng.uniform(0.1, 1.0, edges.size + 1)
        heights = levels[np.searchsorted(edges, xs)]
        # Duplicate each edge so interp makes vertical walls.
        xs = np.concatenate([xs, edges - 1e-6 * extent, edges + 1e-6 * extent])
        heights = np.concatenate([heights, levels[:-1], levels[1:]])
        order = np.argsort(xs, kind="stable")
        xs, heights = xs[order], heights[order]
    return xs.astype(np.float64), heights.astype(np.float64)


def build_scene(config: SyntheticConfig, rng: np.random.Generator, natural: Sequence[Texture] = ()) -> Scene:
    """Draw one scene of the configured layouts from ``rng``."""
    builder = _Builder(config, rng, natural)
    weights = np.asarray(config.layout_weights, np.float64)
    if config.layout != "mixed":
        layout = config.layout
    else:
        layout = LAYOUTS[int(rng.choice(len(LAYOUTS), p=weights / weights.sum()))]
    return getattr(builder, layout)()


# ------------------------------------------------------------------------------- camera effects


def _camera_effects(
    image: np.ndarray, config: SyntheticConfig, rng: np.random.Generator, vignette: np.ndarray | None, grey: bool
) -> np.ndarray:
    """One view through its camera: exposure and white balance, vignetting, defocus, gamma,
    signal-dependent noise, 8-bit JPEG."""
    cfg = config
    H, W = image.shape[:2]
    gain = rng.uniform(*cfg.gain) * np.exp(rng.normal(0, cfg.white_balance, 3))
    if grey:
        gain[:] = gain[0]
    out = image * gain.astype(np.float32) + np.float32(rng.uniform(-cfg.bias, cfg.bias))
    if vignette is not None:
        out *= vignette[..., None]
    np.clip(out, 0.0, 1.0, out=out)
    if rng.random() < cfg.blur_prob:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(*cfg.blur_sigma))
    out = cv2.pow(out, float(rng.uniform(*cfg.gamma)))
    sigma = rng.uniform(*cfg.noise_sigma)
    if sigma > 0:
        channels = 1 if grey else 3
        # Uniform noise of unit variance: a third of the cost of numpy's Gaussian draws.
        noise = rng.random((H, W, channels), dtype=np.float32) - np.float32(0.5)
        # Shot noise grows with the signal, read noise does not: variance sigma^2 at mid grey.
        out += np.float32(sigma * np.sqrt(12.0)) * np.sqrt(np.float32(0.3) + np.float32(1.4) * out) * noise
    np.clip(out, 0.0, 1.0, out=out)
    if rng.random() < cfg.jpeg_prob:
        quality = int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1))
        data = np.rint(out * 255).astype(np.uint8)
        if grey:
            data = data[..., 0]
        ok, buf = cv2.imencode(".jpg", data, [cv2.IMWRITE_JPEG_QUALITY, quality])
        decoded = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        out = decoded.astype(np.float32).reshape(H, W, -1) * np.float32(1 / 255)
        if out.shape[2] == 1:
            out = np.repeat(out, 3, 2)
    elif grey:
        out = np.repeat(out[..., :1], 3, 2)
    return out


def _downsampled(out: dict[str, np.ndarray], height: int, width: int) -> dict[str, np.ndarray]:
    """A render brought down to height x width: colours area-averaged, ground truth (disparity,
    occlusion, layer ids) at each output pixel's centre, disparities in output pixels."""
    size = (width, height)
    factor = np.float32(width / out["disp"].shape[1])
    small = {}
    for key, value in out.items():
        if value.ndim == 3:  # colours
            small[key] = cv2.resize(value, size, interpolation=cv2.INTER_AREA)
        else:
            mask = value.dtype == np.bool_
            source = value.astype(np.uint8) if mask else value
            picked = cv2.resize(source, size, interpolation=cv2.INTER_NEAREST_EXACT)
            small[key] = picked.astype(bool) if mask else picked
    for key in ("disp", "disp_right"):
        # On a smooth surface the area average is the disparity at the pixel's centre; where the
        # pixel straddles a depth step it would be a value of neither surface, so the nearest
        # render pixel's is kept there.
        averaged = cv2.resize(out[key], size, interpolation=cv2.INTER_AREA)
        smooth = np.abs(averaged - small[key]) < np.float32(0.5)
        small[key] = np.where(smooth, averaged, small[key]) * factor
    return small


def _grey(image: np.ndarray) -> np.ndarray:
    luma = image @ np.array([0.299, 0.587, 0.114], np.float32)
    return np.repeat(luma[..., None], 3, 2)


def generate(
    config: SyntheticConfig, rng: np.random.Generator, natural: Sequence[Texture] = ()
) -> dict[str, np.ndarray]:
    """One v2 pair in the output format of :meth:`ltnet.data.synthetic.SyntheticStereo.generate`."""
    factor = 1.0
    if config.supersample_prob > 0 and rng.random() < config.supersample_prob:
        factor = float(rng.uniform(*config.supersample))
    if factor > 1.0:
        H, W = round(config.height * factor), round(config.width * factor)
        large = replace(config, height=H, width=W, max_disp=config.max_disp * W / config.width)
        scene = build_scene(large, rng, natural)
        out = _downsampled(render(scene), config.height, config.width)
    else:
        scene = build_scene(config, rng, natural)
        out = render(scene)
    grey = rng.random() < config.grey_prob
    extras = (out.pop("left_extra"), out.pop("right_extra"))
    if grey:
        out["left_clean"], out["right_clean"] = _grey(out["left_clean"]), _grey(out["right_clean"])
    if not config.photometric:
        out["left"], out["right"] = out["left_clean"].copy(), out["right_clean"].copy()
        return out
    H, W = config.height, config.width
    strength = rng.uniform(*config.vignetting)
    vignette = None
    if strength > 0:
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        # The optical centre in output pixels (the scene may have been rendered larger).
        cx, cy = scene.camera.cx * W / scene.camera.width, scene.camera.cy * H / scene.camera.height
        r2 = ((xx - cx) ** 2 + (yy - cy) ** 2) / np.float32((W / 2) ** 2 + (H / 2) ** 2)
    for name, extra in zip(("left", "right"), extras):
        image = out[f"{name}_clean"] + extra
        if grey:
            image = _grey(image)
        if strength > 0:
            # Each lens of the pair vignettes a little differently.
            vignette = 1 - np.float32(strength * rng.uniform(0.85, 1.15)) * r2 ** np.float32(rng.uniform(1.0, 2.0))
        out[name] = _camera_effects(image, config, rng, vignette, grey)
    return out
