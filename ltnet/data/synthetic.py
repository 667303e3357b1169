"""Synthetic rectified stereo pairs with exact dense disparity for both views (FlyingThings spirit).

Two generators share this module's config, outputs and dataset: ``SyntheticConfig(scene="layers")``
(the default, v1, described here) and ``scene="v2"``, ray-cast 3-D scenes (outdoor ground and sky,
rooms, floating objects; curved surfaces, shading, reflections, camera effects), rendered by
:mod:`ltnet.data.scenes`; see ``docs/synthetic_v2.md``.

A v1 scene is a stack of planar layers in front of the left camera: a slanted textured background
plane and many textured foreground shapes (polygons, ellipses, rings, thin bars and branches),
each with its own planar disparity field ``d(x, y) = a + b x + c y`` in left-view pixels. A surface
point at left column x appears in the right view at ``x' = x - d(x, y)``; for a plane that map is
affine, so both views are rendered exactly by affine resampling of the layer's texture and mask
(``cv2.warpAffine``), and composited with a depth test (the largest disparity, the nearest
surface, wins) so occlusions are exact in both views. Textures mix natural images shipped with
scikit-image (when it is installed; the OpenCV wheel ships no images) with procedural ones:
fractal noise, stripes, checkers, near-uniform low-texture regions, water-like ripples, foliage.
After rendering, each view gets its own photometric change (gain, bias, gamma), blur and noise.

Everything is drawn from ``numpy.random.default_rng(seed)``, so a seed gives the same pair on any
machine and in any DataLoader worker.

Outputs of :meth:`SyntheticStereo.generate` (numpy, H x W the configured size):

- ``left``, ``right``: (H, W, 3) float32 RGB in [0, 1], with photometric differences.
- ``left_clean``, ``right_clean``: the same before the photometric step (exactly consistent).
- ``disp``, ``disp_right``: (H, W) float32, pixels, 0 <= d < max_disp, dense (every pixel).
- ``nocc``, ``nocc_right``: (H, W) bool, the pixel's surface is visible in the other view, with
  both pixels around its match on that same surface (so bilinear sampling there is exact).
- ``layer``, ``layer_right``: (H, W) int16 id of the visible layer (0 = background; v2: the
  visible primitive, 0 = the sky outdoors, then the ground / room / backdrop, then objects).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

__all__ = [
    "SyntheticConfig",
    "SyntheticStereo",
    "SyntheticStereoDataset",
    "natural_textures",
]

Seed = int | Sequence[int]

TEXTURE_SIZE = 256
# Natural images are cut to at most this side (then TEXTURE_SIZE crops are taken from them).
_NATURAL_MAX_SIDE = 512
# Relative margin below max_disp that no disparity reaches.
_MAX_DISP_MARGIN = 1e-4
# Blur that band-limits textures so bilinear resampling is nearly exact (sigma in texels).
_TEXTURE_SIGMA = 0.8
# scikit-image sample images used as textures: photographs and natural surfaces. The stereo
# motorcycle pair is left out on purpose: it is our one real evaluation pair.
_SKIMAGE_TEXTURES = (
    "astronaut",
    "brick",
    "camera",
    "cat",
    "cell",
    "coffee",
    "coins",
    "colorwheel",
    "grass",
    "gravel",
    "hubble_deep_field",
    "immunohistochemistry",
    "moon",
    "page",
    "retina",
    "rocket",
    "text",
    "clock",
)


@dataclass(frozen=True)
class SyntheticConfig:
    """Parameters of the synthetic scenes.

    Attributes:
        height, width: image size H x W (>= 16).
        max_disp: every disparity is < max_disp (pixels, <= width).
        num_shapes: (low, high) number of foreground shapes.
        background_disp: (low, high) fraction of max_disp for the background plane's disparity.
        max_slope: largest |b|, |c| of a foreground plane (disparity change per pixel, < 0.5).
        background_slope: largest |b|, |c| of the background plane.
        natural_prob: probability that a layer's texture is a natural image (if available).
        photometric: apply the per-view photometric change, blur and noise.
        gain: (low, high) per-view gain range (a further +-5 % per channel).
        bias: largest per-view additive offset.
        gamma: (low, high) per-view gamma range.
        blur_prob: probability of a Gaussian blur of each view.
        blur_sigma: (low, high) blur sigma, pixels.
        noise_sigma: (low, high) per-view Gaussian noise standard deviation.

    Generator v2 (``scene="v2"``, :mod:`ltnet.data.scenes`; the photometric fields above apply to
    it too, the v1 geometry fields do not):

    Attributes:
        scene: "layers" (v1: planar layers in front of a wall) or "v2" (ray-cast 3-D scenes).
        layout: "mixed" (drawn by layout_weights) or one of "outdoor", "indoor", "flying".
        layout_weights: weights of outdoor, indoor, flying in a mixed layout.
        num_objects: (low, high) foreground objects per scene (standing or floating), besides
            the layout's own furniture (ground, walls, table, skylines, poles).
        objects: kinds of objects drawn, from "sphere", "cylinder", "box", "bumps" (height-field
            mounds), "cutout" (planar silhouettes: trees, fences, branches); curved ones off =
            ("box", "cutout").
        poles: outdoor poles and the wires between them.
        materials: "none" (texture colour only), "diffuse" (Lambertian shading and shadows) or
            "all" (also specular highlights and water reflections, which differ between views).
        shadows: cast shadows onto the ground, floor, walls and backdrop.
        disp_top: (low, high) the scene's largest disparity as a fraction of max_disp.
        disp_power: objects' disparities are d_top (q_lo + (1 - q_lo) u^disp_power) for uniform
            u: larger means more far objects (real depth is heavy at small disparities).
        ground_disp: (low, high) the ground's (floor's) largest disparity, at the image bottom,
            as a fraction of the scene's largest disparity.
        fov: (low, high) horizontal field of view, degrees.
        texture_density: (low, high) texels per pixel at an object's depth (log-uniform; beyond
            1.6 a coarser mip level shows).
        grey_prob: probability of a greyscale scene (luma in all 3 channels, both views).
        vignetting: (low, high) darkening at the image corners (each view +-15 %).
        white_balance: standard deviation of the per-view, per-channel log gain.
        jpeg_prob: probability that a view is JPEG-compressed.
        jpeg_quality: (low, high) JPEG quality.
        supersample_prob: probability that a scene is rendered larger and area-averaged down to
            H x W, as a camera's pixels integrate light: edges become mixed pixels and textures
            lose their aliasing. The ground truth is the disparity at each output pixel's centre
            (the nearest render pixel), divided by the factor. 0 (the default) draws nothing
            from the random stream, so scenes stay those of earlier releases.
        supersample: (low, high) render-size factor when a scene is supersampled, >= 1.
        flat_prob: probability that a foreground object is textureless (a near-uniform colour,
            shaded like any other): large surfaces with nothing to match inside, whose
            disparity must come from their edges. 0 (the default) draws nothing from the
            random stream, so scenes stay those of earlier releases.
    """

    height: int = 256
    width: int = 512
    max_disp: float = 192.0
    num_shapes: tuple[int, int] = (10, 24)
    background_disp: tuple[float, float] = (0.0, 0.3)
    max_slope: float = 0.15
    background_slope: float = 0.08
    natural_prob: float = 0.45
    photometric: bool = True
    gain: tuple[float, float] = (0.8, 1.2)
    bias: float = 0.03
    gamma: tuple[float, float] = (0.85, 1.15)
    blur_prob: float = 0.5
    blur_sigma: tuple[float, float] = (0.3, 1.2)
    noise_sigma: tuple[float, float] = (0.0, 0.02)
    scene: str = "layers"
    layout: str = "mixed"
    layout_weights: tuple[float, float, float] = (0.45, 0.3, 0.25)
    num_objects: tuple[int, int] = (10, 30)
    objects: tuple[str, ...] = ("sphere", "cylinder", "box", "bumps", "cutout")
    poles: bool = True
    materials: str = "all"
    shadows: bool = True
    disp_top: tuple[float, float] = (0.5, 1.0)
    disp_power: float = 1.0
    ground_disp: tuple[float, float] = (0.3, 1.0)
    fov: tuple[float, float] = (40.0, 90.0)
    texture_density: tuple[float, float] = (0.6, 2.5)
    grey_prob: float = 0.2
    vignetting: tuple[float, float] = (0.0, 0.4)
    white_balance: float = 0.05
    jpeg_prob: float = 0.4
    jpeg_quality: tuple[int, int] = (60, 95)
    supersample_prob: float = 0.0
    supersample: tuple[float, float] = (1.5, 2.5)
    flat_prob: float = 0.0

    def __post_init__(self) -> None:
        # --dataset-arg gives TOML arrays as lists; keep the config hashable and comparable.
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, list):
                object.__setattr__(self, f.name, tuple(value))

        def ordered(name: str, low: float = 0.0) -> None:
            lo, hi = getattr(self, name)
            if not low <= lo <= hi:
                raise ValueError(
                    f"SyntheticConfig: {name} must be (low, high) with {low} <= low <= high, got {(lo, hi)}"
                )

        if self.height < 16 or self.width < 16:
            raise ValueError(f"SyntheticConfig: height and width must be >= 16, got {self.height}x{self.width}")
        if not 1 <= self.max_disp <= self.width:
            raise ValueError(f"SyntheticConfig: max_disp must be in [1, width={self.width}], got {self.max_disp}")
        ordered("num_shapes")
        ordered("background_disp")
        if self.background_disp[1] >= 1:
            raise ValueError(f"SyntheticConfig: background_disp must be < 1, got {self.background_disp}")
        if not 0 <= self.max_slope < 0.5 or not 0 <= self.background_slope < 0.5:
            raise ValueError(
                f"SyntheticConfig: max_slope and background_slope must be in [0, 0.5), got "
                f"{self.max_slope}, {self.background_slope}"
            )
        for name in ("gain", "gamma", "blur_sigma", "noise_sigma"):
            ordered(name)
        self._check_v2(ordered)

    def _check_v2(self, ordered: Any) -> None:
        from .scenes import LAYOUTS, MATERIALS, OBJECT_KINDS

        def fail(name: str, expected: str) -> None:
            raise ValueError(f"SyntheticConfig: {name} must be {expected}, got {getattr(self, name)!r}")

        if self.scene not in ("layers", "v2"):
            fail("scene", '"layers" or "v2"')
        if self.layout not in ("mixed",) + LAYOUTS:
            fail("layout", f"one of {('mixed',) + LAYOUTS}")
        weights = self.layout_weights
        if len(weights) != len(LAYOUTS) or min(weights) < 0 or sum(weights) <= 0:
            fail("layout_weights", f"{len(LAYOUTS)} weights >= 0 (outdoor, indoor, flying) with a positive sum")
        ordered("num_objects")
        if not self.objects or any(kind not in OBJECT_KINDS for kind in self.objects):
            fail("objects", f"a non-empty list from {OBJECT_KINDS}")
        if self.materials not in MATERIALS:
            fail("materials", f"one of {MATERIALS}")
        for name in ("disp_top", "ground_disp"):
            ordered(name)
            low, high = getattr(self, name)
            if not (0 < low and high <= 1):
                fail(name, "(low, high) with 0 < low <= high <= 1")
        if not self.disp_power > 0:
            fail("disp_power", "> 0")
        ordered("fov", 10.0)
        if self.fov[1] > 150:
            fail("fov", "(low, high) degrees with 10 <= low <= high <= 150")
        ordered("texture_density")
        if self.texture_density[0] <= 0:
            fail("texture_density", "(low, high) with 0 < low <= high")
        for name in ("grey_prob", "jpeg_prob", "natural_prob", "blur_prob", "supersample_prob", "flat_prob"):
            if not 0 <= getattr(self, name) <= 1:
                fail(name, "a probability in [0, 1]")
        ordered("vignetting")
        if self.vignetting[1] >= 1:
            fail("vignetting", "(low, high) with 0 <= low <= high < 1")
        if self.white_balance < 0:
            fail("white_balance", ">= 0")
        ordered("jpeg_quality", 1)
        if self.jpeg_quality[1] > 100:
            fail("jpeg_quality", "(low, high) with 1 <= low <= high <= 100")
        ordered("supersample", 1.0)


@functools.lru_cache(maxsize=1)
def natural_textures() -> tuple[np.ndarray, ...]:
    """The natural-image texture pool: scikit-image's sample images as float32 RGB.

    Returns:
        Images (h, w, 3) float32 in [0, 1], each side >= TEXTURE_SIZE; empty when scikit-image is
        not installed (the generator then uses procedural textures only).
    """
    try:
        import skimage.data
    except ImportError:
        return ()
    pool = []
    for name in _SKIMAGE_TEXTURES:
        loader = getattr(skimage.data, name, None)
        if loader is None:
            continue
        try:
            image = np.asarray(loader())
        except Exception:  # a sample that needs a download (no network) is skipped
            continue
        if image.dtype == bool:
            image = image.astype(np.uint8) * 255
        if image.ndim == 2:
            image = np.repeat(image[..., None], 3, axis=2)
        image = image[..., :3]
        scale = 1.0 / 255.0 if image.dtype == np.uint8 else 1.0 / max(float(image.max()), 1e-6)
        image = image.astype(np.float32) * np.float32(scale)
        side = max(image.shape[:2])
        if side > _NATURAL_MAX_SIDE:
            f = _NATURAL_MAX_SIDE / side
            image = cv2.resize(image, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)
        short = min(image.shape[:2])
        if short < TEXTURE_SIZE:
            f = TEXTURE_SIZE / short
            image = cv2.resize(image, None, fx=f, fy=f, interpolation=cv2.INTER_LINEAR)
        pool.append(np.ascontiguousarray(np.clip(image, 0.0, 1.0)))
    return tuple(pool)


# ------------------------------------------------------------------------------- texture makers
# Each maker returns a (T, T, 3) float32 texture in [0, 1]; T is a power of two <= TEXTURE_SIZE
# chosen for the layer's size (small shapes get small textures: most of the cost is here).


def _colour(rng: np.random.Generator) -> np.ndarray:
    return rng.random(3, dtype=np.float32)


def _two_colours(pattern: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Map a (T, T) pattern in [0, 1] between two random colours -> (T, T, 3)."""
    c0, c1 = _colour(rng), _colour(rng)
    return c0 + pattern[..., None] * (c1 - c0)


def _fractal_noise(rng: np.random.Generator, size: int, channels: int = 1) -> np.ndarray:
    persistence = rng.uniform(0.4, 0.75)
    total = np.zeros((size, size, channels), np.float32)
    for octave in range(int(rng.integers(3, 7))):
        cells = min(4 * 2**octave, size // 2)
        small = rng.random((cells, cells, channels), dtype=np.float32)
        up = cv2.resize(small, (size, size), interpolation=cv2.INTER_CUBIC)
        total += np.float32(persistence**octave) * up.reshape(size, size, channels)
    low, high = float(total.min()), float(total.max())
    return (total - low) / max(high - low, 1e-6)


def _texture_noise(rng: np.random.Generator, size: int) -> np.ndarray:
    if rng.random() < 0.5:
        return _two_colours(_fractal_noise(rng, size)[..., 0], rng)
    return _fractal_noise(rng, size, 3)


def _plane_wave(size: int, freq: float, angle: float, phase: float) -> np.ndarray:
    """sin(2 pi f (x cos a + y sin a) + phase) on a size x size grid, as two outer products
    (sin(u + v) = sin u cos v + cos u sin v: 2 T sines instead of T^2)."""
    axis = np.arange(size, dtype=np.float32)
    u = np.float32(2 * np.pi * freq * np.cos(angle)) * axis + np.float32(phase)
    v = np.float32(2 * np.pi * freq * np.sin(angle)) * axis
    return np.outer(np.cos(v), np.sin(u)) + np.outer(np.sin(v), np.cos(u))


def _texture_stripes(rng: np.random.Generator, size: int) -> np.ndarray:
    # At most a fifth of a cycle per texel: repetitive, yet band-limited.
    wave = _plane_wave(size, rng.uniform(1 / 48, 1 / 5), rng.uniform(0, np.pi), rng.uniform(0, 2 * np.pi))
    sharp = rng.uniform(1.0, 4.0)
    return _two_colours((np.tanh(np.float32(sharp) * wave) / np.float32(np.tanh(sharp)) + 1) / 2, rng)


def _texture_checker(rng: np.random.Generator, size: int) -> np.ndarray:
    freq, angle = rng.uniform(1 / 40, 1 / 8), rng.uniform(0, np.pi / 2)
    a = _plane_wave(size, freq, angle, rng.uniform(0, 2 * np.pi))
    b = _plane_wave(size, freq, angle + np.pi / 2, rng.uniform(0, 2 * np.pi))
    return _two_colours((np.tanh(4 * a * b) + 1) / 2, rng)


def _texture_flat(rng: np.random.Generator, size: int) -> np.ndarray:
    """Nearly uniform: a colour, a weak gradient, a little noise (ambiguous to match)."""
    axis = np.arange(size, dtype=np.float32) / size
    ramp = np.float32(rng.uniform(-1, 1)) * axis[None, :] + np.float32(rng.uniform(-1, 1)) * axis[:, None]
    amount = np.float32(rng.uniform(0.003, 0.02))
    grey = 0.5 + 0.05 * ramp + amount * (_fractal_noise(rng, size)[..., 0] - 0.5)
    colour = _colour(rng) * np.float32(rng.uniform(0.3, 1.0))
    return colour * (2 * grey[..., None])


def _texture_water(rng: np.random.Generator, size: int) -> np.ndarray:
    """Ripples: waves mostly along the rows, water colours, specular glints."""
    height = np.zeros((size, size), np.float32)
    for _ in range(int(rng.integers(4, 9))):
        angle = np.pi / 2 + rng.normal(0, 0.35)  # wave fronts roughly horizontal
        height += np.float32(rng.uniform(0.3, 1.0)) * _plane_wave(
            size, rng.uniform(1 / 40, 1 / 6), angle, rng.uniform(0, 2 * np.pi)
        )
    height /= max(float(np.abs(height).max()), 1e-6)
    base = np.array([rng.uniform(0.05, 0.35), rng.uniform(0.15, 0.45), rng.uniform(0.2, 0.55)], np.float32)
    tint = base * (0.8 + 0.25 * height[..., None])
    glint = np.clip((height - np.float32(rng.uniform(0.6, 0.9))) * 4, 0, 1)[..., None]
    return tint + glint * (0.9 - tint)


def _texture_foliage(rng: np.random.Generator, size: int) -> np.ndarray:
    """Many small leaves in shades of green on a dark green ground."""
    image = np.empty((size, size, 3), np.float32)
    image[:] = (rng.uniform(0.02, 0.1), rng.uniform(0.08, 0.25), rng.uniform(0.02, 0.1))
    count = int(rng.integers(150, 400) * (size / TEXTURE_SIZE) ** 2) + 8
    centres = rng.integers(0, size, (count, 2))
    axes = rng.integers(2, 9, (count, 2))
    angles = rng.uniform(0, 180, count)
    greens = np.stack([rng.uniform(0.05, 0.4, count), rng.uniform(0.25, 0.75, count), rng.uniform(0.02, 0.3, count)], 1)
    leaves = zip(centres.tolist(), axes.tolist(), angles.tolist(), greens.tolist())
    for (cx, cy), (ax, ay), angle, colour in leaves:
        cv2.ellipse(image, (cx, cy), (ax, ay), angle, 0, 360, colour, -1)
    return image


def _texture_natural(rng: np.random.Generator, size: int, pool: Sequence[np.ndarray]) -> np.ndarray:
    source = pool[int(rng.integers(len(pool)))]
    top = int(rng.integers(0, source.shape[0] - size + 1))
    left = int(rng.integers(0, source.shape[1] - size + 1))
    crop = source[top : top + size, left : left + size]
    if rng.random() < 0.3:
        crop = crop[..., rng.permutation(3)]
    return crop * rng.uniform(0.7, 1.2, 3).astype(np.float32)


_PROCEDURAL = (
    _texture_noise,
    _texture_stripes,
    _texture_checker,
    _texture_flat,
    _texture_water,
    _texture_foliage,
)
# Flat textures are rare and never the background: a first training run on scenes whose
# background (most of the pixels) was often near-uniform learned the disparity prior, not matching.
_PROCEDURAL_WEIGHTS = np.array([0.3, 0.15, 0.08, 0.06, 0.16, 0.16])
_PROCEDURAL_P = _PROCEDURAL_WEIGHTS / _PROCEDURAL_WEIGHTS.sum()
_BACKGROUND_P = np.where([maker is _texture_flat for maker in _PROCEDURAL], 0.0, _PROCEDURAL_WEIGHTS)
_BACKGROUND_P = _BACKGROUND_P / _BACKGROUND_P.sum()
_MIN_TEXTURE = 32
# Probability and amplitude range of the fine grain added to a non-flat texture: real surfaces
# have detail at the pixel scale, which is what matching locks onto.
_GRAIN_PROB = 0.7
_GRAIN_AMPLITUDE = (0.05, 0.25)  # before the band-limiting blur, which divides it by about 3


def _texture(
    rng: np.random.Generator,
    extent: float,
    natural_prob: float,
    pool: Sequence[np.ndarray],
    background: bool = False,
) -> np.ndarray:
    """A random texture with at least ``extent`` texels a side (up to TEXTURE_SIZE; beyond that it
    is mirrored); a ``background`` one is never flat."""
    size = _MIN_TEXTURE
    while size < min(extent, TEXTURE_SIZE):
        size *= 2
    flat = False
    if pool and rng.random() < natural_prob:
        texture = _texture_natural(rng, size, pool)
    else:
        kind = int(rng.choice(len(_PROCEDURAL), p=_BACKGROUND_P if background else _PROCEDURAL_P))
        texture = _PROCEDURAL[kind](rng, size)
        flat = _PROCEDURAL[kind] is _texture_flat
    return _finish_texture(rng, texture, flat)


def _finish_texture(rng: np.random.Generator, texture: np.ndarray, flat: bool) -> np.ndarray:
    """Contrast, pixel-scale grain (not on a ``flat`` texture) and the band-limiting blur of a
    (T, T, 3) texture, as every texture of the generator gets them."""
    size = texture.shape[0]
    # Contrast change around the mean: some surfaces are faint, some strong.
    mean = texture.reshape(-1, 3).mean(0)
    texture = mean + np.float32(rng.uniform(0.6, 1.4)) * (texture - mean)
    if not flat and rng.random() < _GRAIN_PROB:
        grain = rng.standard_normal((size, size, 1), dtype=np.float32)
        texture = texture + np.float32(rng.uniform(*_GRAIN_AMPLITUDE)) * grain
    texture = cv2.GaussianBlur(texture.astype(np.float32, copy=False), (0, 0), _TEXTURE_SIGMA)
    return np.clip(texture, 0.0, 1.0, out=texture)


# --------------------------------------------------------------------------------- shape masks


def _draw_shape(mask: np.ndarray, rng: np.random.Generator, height: int, width: int, max_disp: float) -> None:
    """Rasterise one random shape (value 1) into the (H, Wc) uint8 canvas, in left-view columns.

    Centres fall in the left image or a little to its right (seen by the right camera only).
    """
    cx = rng.uniform(-0.05 * width, width + 0.25 * max_disp)
    cy = rng.uniform(-0.05 * height, 1.05 * height)
    radius = height * rng.uniform(0.04, 0.35)
    kind = rng.choice(4, p=[0.38, 0.24, 0.1, 0.28])
    if kind == 0:  # star-shaped polygon
        n = int(rng.integers(3, 10))
        angles = np.sort(rng.uniform(0, 2 * np.pi, n))
        radii = radius * rng.uniform(0.45, 1.0, n)
        points = np.stack([cx + radii * np.cos(angles), cy + radii * np.sin(angles)], 1)
        cv2.fillPoly(mask, [np.round(points).astype(np.int32)], 1)
    elif kind in (1, 2):  # ellipse, or a ring (a hollow object)
        axes = (int(radius), int(radius * rng.uniform(0.3, 1.0)))
        thickness = -1 if kind == 1 else max(2, int(radius * rng.uniform(0.1, 0.35)))
        cv2.ellipse(mask, (int(cx), int(cy)), axes, float(rng.uniform(0, 180)), 0, 360, 1, thickness)
    else:  # thin structures: a bar, or a branching twig
        if rng.random() < 0.4:
            angle = rng.uniform(0, np.pi)
            half = radius * rng.uniform(1.0, 3.0)
            end = np.array([np.cos(angle), np.sin(angle)]) * half
            p0, p1 = np.array([cx, cy]) - end, np.array([cx, cy]) + end
            cv2.line(mask, tuple(np.round(p0).astype(int)), tuple(np.round(p1).astype(int)), 1, int(rng.integers(1, 7)))
        else:
            _draw_branch(mask, rng, np.array([cx, cy]), rng.uniform(0, 2 * np.pi), radius, 3)


def _draw_branch(
    mask: np.ndarray, rng: np.random.Generator, start: np.ndarray, angle: float, length: float, depth: int
) -> None:
    end = start + length * np.array([np.cos(angle), np.sin(angle)])
    cv2.line(
        mask,
        tuple(np.round(start).astype(int)),
        tuple(np.round(end).astype(int)),
        1,
        max(1, depth - int(rng.integers(0, 2))),
    )
    if depth > 1:
        for _ in range(int(rng.integers(1, 3))):
            turn, shrink = rng.uniform(-0.9, 0.9), rng.uniform(0.45, 0.8)
            _draw_branch(mask, rng, end, angle + turn, length * shrink, depth - 1)


# ------------------------------------------------------------------------------------ renderer


class _Views:
    """Both views' colour, depth buffer (disparity) and layer id while compositing."""

    def __init__(self, height: int, width: int) -> None:
        self.image = [np.zeros((height, width, 3), np.float32) for _ in range(2)]
        self.disp = [np.full((height, width), -np.inf, np.float32) for _ in range(2)]
        self.layer = [np.full((height, width), -1, np.int16) for _ in range(2)]

    def composite(
        self, view: int, y0: int, x0: int, colour: np.ndarray, disp: np.ndarray, mask: np.ndarray, layer: int
    ) -> None:
        h, w = disp.shape
        region = np.s_[y0 : y0 + h, x0 : x0 + w]
        take = mask & (disp > self.disp[view][region])
        np.copyto(self.image[view][region], colour, where=take[..., None])
        np.copyto(self.disp[view][region], disp, where=take)
        self.layer[view][region][take] = layer


def _affine_grid_disp(plane: tuple[float, float, float], G: np.ndarray, h: int, w: int) -> np.ndarray:
    """Disparity a + b x + c y over an h x w grid whose pixel (i, j) sits at (x, y) = G @ (i, j, 1)."""
    a, b, c = plane
    coef = b * G[0] + c * G[1]  # (d/di, d/dj, constant) after substituting x, y
    i = np.arange(w, dtype=np.float64)[None, :]
    j = np.arange(h, dtype=np.float64)[:, None]
    return (a + coef[2] + coef[0] * i + coef[1] * j).astype(np.float32)


def _render_layer(
    views: _Views,
    layer: int,
    mask: np.ndarray,
    bbox: tuple[int, int, int, int],
    plane: tuple[float, float, float],
    texture: np.ndarray,
    texture_map: np.ndarray,
    width: int,
) -> None:
    """Render one planar layer into both views.

    mask: (H, Wc) uint8 in left-view columns; bbox: its (x, y, w, h); plane: (a, b, c) with
    d = a + b x + c y; texture_map: (2, 3) affine from left-view (x, y, 1) to texture (u, v).
    """
    a, b, c = plane
    bx, by, bw, bh = bbox
    warp_flags = cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP
    # Left view: the layer's own columns, cut to the image.
    x0, x1 = max(bx, 0), min(bx + bw, width)
    if x1 > x0:
        G = np.array([[1.0, 0.0, x0], [0.0, 1.0, by]])  # (i, j, 1) -> (x, y)
        colour = cv2.warpAffine(
            texture,
            texture_map @ np.vstack([G, [0, 0, 1]]),
            (x1 - x0, bh),
            flags=warp_flags,
            borderMode=cv2.BORDER_REFLECT_101,
        )
        views.composite(
            0, by, x0, colour, _affine_grid_disp(plane, G, bh, x1 - x0), mask[by : by + bh, x0:x1].astype(bool), layer
        )
    # Right view: x' = x - d = (1 - b) x - a - c y, so x = (x' + a + c y) / (1 - b).
    corners_x = np.array([bx, bx + bw - 1, bx, bx + bw - 1], np.float64)
    corners_y = np.array([by, by, by + bh - 1, by + bh - 1], np.float64)
    xr = corners_x - (a + b * corners_x + c * corners_y)
    r0, r1 = max(int(np.floor(xr.min())) - 1, 0), min(int(np.ceil(xr.max())) + 2, width)
    if r1 <= r0:
        return
    k = 1.0 / (1.0 - b)
    G = np.array([[k, c * k, (r0 + a + c * by) * k], [0.0, 1.0, by]])
    G3 = np.vstack([G, [0, 0, 1]])
    colour = cv2.warpAffine(
        texture, texture_map @ G3, (r1 - r0, bh), flags=warp_flags, borderMode=cv2.BORDER_REFLECT_101
    )
    # Nearest: a right pixel belongs to the layer if its surface point rounds into the mask.
    right_mask = cv2.warpAffine(
        mask,
        G,
        (r1 - r0, bh),
        flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0,
    )
    disp = _affine_grid_disp(plane, G, bh, r1 - r0)
    views.composite(1, by, r0, colour, disp, right_mask.astype(bool), layer)


def _non_occluded(disp: np.ndarray, layer: np.ndarray, other_layer: np.ndarray, sign: float) -> np.ndarray:
    """Pixels whose match (x + sign * d) lies inside the other view, between two pixels that
    both show the same layer."""
    H, W = disp.shape
    target = np.arange(W, dtype=np.float32)[None, :] + sign * disp
    lo = np.floor(target).astype(np.int64)
    hi = np.where(target == lo, lo, lo + 1)
    inside = (lo >= 0) & (hi <= W - 1)
    lo_c, hi_c = np.clip(lo, 0, W - 1), np.clip(hi, 0, W - 1)
    same_lo = np.take_along_axis(other_layer, lo_c, 1) == layer
    same = same_lo & (np.take_along_axis(other_layer, hi_c, 1) == layer)
    return inside & same


def _photometric(image: np.ndarray, config: SyntheticConfig, rng: np.random.Generator) -> np.ndarray:
    gain = (rng.uniform(*config.gain) * rng.uniform(0.95, 1.05, 3)).astype(np.float32)
    bias = np.float32(rng.uniform(-config.bias, config.bias))
    out = np.clip(image * gain + bias, 0.0, 1.0)
    out = cv2.pow(out, float(rng.uniform(*config.gamma)))
    if rng.random() < config.blur_prob:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(*config.blur_sigma))
    sigma = rng.uniform(*config.noise_sigma)
    if sigma > 0:
        # Uniform luminance noise with standard deviation sigma: a third of the cost of
        # Gaussian colour noise (numpy's normal draws dominate the generator otherwise).
        noise = rng.random(out.shape[:2] + (1,), dtype=np.float32)
        out = out + np.float32(sigma * np.sqrt(12.0)) * (noise - np.float32(0.5))
    return np.clip(out, 0.0, 1.0, out=out)


class SyntheticStereo:
    """Generator of synthetic stereo pairs (see the module docstring).

    Args:
        config: scene parameters. Default: ``SyntheticConfig()`` (256 x 512, max_disp 192).
        textures: natural-image texture pool ((h, w, 3) float32 in [0, 1], sides >= 256).
            Default: :func:`natural_textures` (scikit-image's sample images).

    Example:
        >>> pair = SyntheticStereo().generate(seed=0)
        >>> pair["left"].shape, pair["disp"].shape
        ((256, 512, 3), (256, 512))
    """

    def __init__(self, config: SyntheticConfig | None = None, textures: Sequence[np.ndarray] | None = None) -> None:
        self.config = config or SyntheticConfig()
        pool = natural_textures() if textures is None else tuple(textures)
        for i, t in enumerate(pool):
            if t.ndim != 3 or t.shape[2] != 3 or min(t.shape[:2]) < TEXTURE_SIZE:
                raise ValueError(
                    f"SyntheticStereo: textures[{i}] must be (h, w, 3) with h, w >= {TEXTURE_SIZE}, got {t.shape}"
                )
        self.textures = tuple(np.ascontiguousarray(t, dtype=np.float32) for t in pool)
        self._pyramids: tuple | None = None  # the pool as mip pyramids, built when v2 first needs them

    def _layer_texture(
        self, rng: np.random.Generator, bbox: tuple[int, int, int, int], background: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """A texture for the layer and the affine map from left-view (x, y, 1) to its texels
        (a rotation, 0.6..1.6 texels per pixel, a little anisotropy), centred on the bbox."""
        bx, by, bw, bh = bbox
        theta = rng.uniform(0, 2 * np.pi)
        scale = rng.uniform(0.6, 1.6)
        aspect = rng.uniform(0.8, 1.25)
        R = np.array([[np.cos(theta), -np.sin(theta)], [np.sin(theta), np.cos(theta)]])
        A = R @ np.diag([scale * aspect, scale / aspect])
        # Texels the bbox covers along its diagonal, whatever the rotation.
        extent = np.hypot(bw, bh) * scale * max(aspect, 1 / aspect)
        texture = _texture(rng, extent, self.config.natural_prob, self.textures, background)
        size = texture.shape[0]
        centre = np.array([bx + bw / 2, by + bh / 2])
        offset = rng.uniform(0, size, 2) - A @ centre
        return texture, np.hstack([A, offset[:, None]])

    def _plane(
        self,
        rng: np.random.Generator,
        bbox: tuple[int, int, int, int],
        low: float,
        high: float,
        slope: float,
    ) -> tuple[float, float, float]:
        """A plane d = a + b x + c y that stays in [low, high] over the bbox."""
        bx, by, bw, bh = bbox
        xc, yc = bx + (bw - 1) / 2, by + (bh - 1) / 2
        centre = rng.uniform(low, high)
        b, c = rng.uniform(-slope, slope, 2)
        spread = abs(b) * (bw - 1) / 2 + abs(c) * (bh - 1) / 2
        room = min(centre - low, high - centre)
        if spread > room:  # flatten the plane until its corners are in range
            shrink = room / spread if spread > 0 else 0.0
            b, c = b * shrink, c * shrink
        return centre - b * xc - c * yc, b, c

    def generate(self, seed: Seed) -> dict[str, np.ndarray]:
        """Render one pair.

        Args:
            seed: an int or a sequence of ints (e.g. ``(dataset_seed, index)``).

        Returns:
            dict of numpy arrays: ``left``, ``right``, ``left_clean``, ``right_clean``
            ((H, W, 3) float32 in [0, 1]), ``disp``, ``disp_right`` ((H, W) float32 pixels),
            ``nocc``, ``nocc_right`` ((H, W) bool), ``layer``, ``layer_right`` ((H, W) int16).
        """
        cfg = self.config
        rng = np.random.default_rng(seed)
        if cfg.scene == "v2":
            from . import scenes  # imports this module: loaded on first use

            if self._pyramids is None:
                self._pyramids = scenes.natural_pyramids(self.textures)
            return scenes.generate(cfg, rng, self._pyramids)
        H, W, D = cfg.height, cfg.width, float(cfg.max_disp)
        # Left-view columns that the right view can see: up to W - 1 + max_disp.
        Wc = W + int(np.ceil(D)) + 2
        # Stay a hair below max_disp so float rounding never reaches it.
        d_max = D * (1.0 - _MAX_DISP_MARGIN)
        views = _Views(H, W)

        bg_low, bg_high = sorted(rng.uniform(*cfg.background_disp, 2) * D)
        full = np.ones((H, Wc), np.uint8)
        bbox = (0, 0, Wc, H)
        plane = self._plane(rng, bbox, bg_low, bg_high, cfg.background_slope)
        texture, texture_map = self._layer_texture(rng, bbox, background=True)
        _render_layer(views, 0, full, bbox, plane, texture, texture_map, W)

        mask = np.zeros((H, Wc), np.uint8)
        for layer in range(1, int(rng.integers(cfg.num_shapes[0], cfg.num_shapes[1] + 1)) + 1):
            mask[:] = 0
            _draw_shape(mask, rng, H, W, D)
            bbox = cv2.boundingRect(mask)
            if bbox[2] == 0 or bbox[3] == 0:
                continue
            # Mostly in front of the background; skewed towards the smaller disparities.
            centre = bg_low + (d_max - bg_low) * rng.random() ** 1.5
            spread = (d_max - bg_low) * rng.uniform(0.02, 0.25)
            low, high = max(0.0, centre - spread), min(d_max, centre + spread)
            plane = self._plane(rng, bbox, low, high, cfg.max_slope)
            texture, texture_map = self._layer_texture(rng, bbox)
            _render_layer(views, layer, mask, bbox, plane, texture, texture_map, W)

        disp_left, disp_right = (np.clip(d, 0.0, d_max) for d in views.disp)
        left_clean, right_clean = views.image
        out = {
            "left_clean": left_clean,
            "right_clean": right_clean,
            "disp": disp_left,
            "disp_right": disp_right,
            "nocc": _non_occluded(disp_left, views.layer[0], views.layer[1], -1.0),
            "nocc_right": _non_occluded(disp_right, views.layer[1], views.layer[0], 1.0),
            "layer": views.layer[0],
            "layer_right": views.layer[1],
        }
        if cfg.photometric:
            out["left"] = _photometric(left_clean, cfg, rng)
            out["right"] = _photometric(right_clean, cfg, rng)
        else:
            out["left"], out["right"] = left_clean.copy(), right_clean.copy()
        return out


def _chw(image: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))


def _map(array: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(array)).unsqueeze(0)


class SyntheticStereoDataset(Dataset):
    """Synthetic pairs as a dataset, in the sample format of the real datasets.

    Item i is ``SyntheticStereo(config).generate((seed, i))``: the same seed gives the same items
    in any order, process or DataLoader worker.

    Sample keys: ``left``, ``right`` ((3, H, W) float32 in [0, 1]), ``disp``, ``disp_right``
    ((1, H, W) float32 pixels, exact), ``valid``, ``valid_right`` ((1, H, W) bool, all True),
    ``nocc``, ``nocc_right`` ((1, H, W) bool), ``name``; with ``clean=True`` also
    ``left_clean``, ``right_clean``.

    Args:
        length: number of items.
        seed: the dataset's seed.
        config: scene parameters (a :class:`SyntheticConfig`) or None for the default.
        transform: applied to each sample (e.g. :func:`~ltnet.data.transforms.train_transform`).
        clean: include the pair before the photometric step.
        textures: natural-image pool (see :class:`SyntheticStereo`).
        **config_overrides: :class:`SyntheticConfig` fields (``height=128, max_disp=64``...).
    """

    def __init__(
        self,
        length: int = 10_000,
        seed: int = 0,
        config: SyntheticConfig | None = None,
        transform: Any = None,
        clean: bool = False,
        textures: Sequence[np.ndarray] | None = None,
        **config_overrides: Any,
    ) -> None:
        if not isinstance(length, int) or length < 0:
            raise ValueError(f"SyntheticStereoDataset: length must be an int >= 0, got {length!r}")
        if config is not None and config_overrides:
            raise ValueError("SyntheticStereoDataset: give config or config fields, not both")
        config = config or SyntheticConfig(**config_overrides)
        self.length = length
        self.seed = int(seed)
        self.generator = SyntheticStereo(config, textures)
        self.transform = transform
        self.clean = clean

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not -self.length <= index < self.length:
            raise IndexError(f"SyntheticStereoDataset: index {index} out of range for {self.length} items")
        index %= self.length
        pair = self.generator.generate((self.seed, index))
        sample: dict[str, Any] = {"left": _chw(pair["left"]), "right": _chw(pair["right"])}
        for view in ("", "_right"):
            sample["disp" + view] = _map(pair["disp" + view])
            sample["valid" + view] = torch.ones_like(sample["disp" + view], dtype=torch.bool)
            sample["nocc" + view] = _map(pair["nocc" + view])
        if self.clean:
            sample["left_clean"] = _chw(pair["left_clean"])
            sample["right_clean"] = _chw(pair["right_clean"])
        sample["name"] = f"synthetic/{self.seed}/{index:06d}"
        return self.transform(sample) if self.transform is not None else sample
