"""Textures of both generators: the natural-image pool and the procedural makers.

Textures mix natural images shipped with scikit-image (when it is installed; the OpenCV wheel
ships no images) with procedural ones: fractal noise, stripes, checkers, near-uniform low-texture
regions, water-like ripples, foliage. Every texture gets a contrast change, pixel-scale grain and
the band-limiting blur (:func:`finish_texture`). v1 draws a texture per layer
(:func:`random_texture`); v2 keeps a bank of them as mip pyramids
(:mod:`ltnet.data.synthetic.scenes.mipmaps`).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import cv2
import numpy as np

__all__ = [
    "BACKGROUND_P",
    "FLAT",
    "FOLIAGE",
    "GRAIN_AMPLITUDE",
    "GRAIN_PROB",
    "NOISE",
    "PROCEDURAL",
    "PROCEDURAL_P",
    "TEXTURE_SIGMA",
    "TEXTURE_SIZE",
    "WATER",
    "finish_texture",
    "fractal_noise",
    "natural_textures",
    "random_texture",
]

TEXTURE_SIZE = 256
# Natural images are cut to at most this side (then TEXTURE_SIZE crops are taken from them).
_NATURAL_MAX_SIDE = 512
# Blur that band-limits textures so bilinear resampling is nearly exact (sigma in texels).
TEXTURE_SIGMA = 0.8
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


def fractal_noise(rng: np.random.Generator, size: int, channels: int = 1) -> np.ndarray:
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
        return _two_colours(fractal_noise(rng, size)[..., 0], rng)
    return fractal_noise(rng, size, 3)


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
    grey = 0.5 + 0.05 * ramp + amount * (fractal_noise(rng, size)[..., 0] - 0.5)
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


PROCEDURAL = (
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
PROCEDURAL_P = _PROCEDURAL_WEIGHTS / _PROCEDURAL_WEIGHTS.sum()
BACKGROUND_P = np.where([maker is _texture_flat for maker in PROCEDURAL], 0.0, _PROCEDURAL_WEIGHTS)
BACKGROUND_P = BACKGROUND_P / BACKGROUND_P.sum()
_MIN_TEXTURE = 32
# Probability and amplitude range of the fine grain added to a non-flat texture: real surfaces
# have detail at the pixel scale, which is what matching locks onto.
GRAIN_PROB = 0.7
GRAIN_AMPLITUDE = (0.05, 0.25)  # before the band-limiting blur, which divides it by about 3
# Indices of the makers that some surfaces ask for by kind.
NOISE = PROCEDURAL.index(_texture_noise)
FLAT = PROCEDURAL.index(_texture_flat)
WATER = PROCEDURAL.index(_texture_water)
FOLIAGE = PROCEDURAL.index(_texture_foliage)


def random_texture(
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
        kind = int(rng.choice(len(PROCEDURAL), p=BACKGROUND_P if background else PROCEDURAL_P))
        texture = PROCEDURAL[kind](rng, size)
        flat = PROCEDURAL[kind] is _texture_flat
    return finish_texture(rng, texture, flat)


def finish_texture(rng: np.random.Generator, texture: np.ndarray, flat: bool) -> np.ndarray:
    """Contrast, pixel-scale grain (not on a ``flat`` texture) and the band-limiting blur of a
    (T, T, 3) texture, as every texture of the generator gets them."""
    size = texture.shape[0]
    # Contrast change around the mean: some surfaces are faint, some strong.
    mean = texture.reshape(-1, 3).mean(0)
    texture = mean + np.float32(rng.uniform(0.6, 1.4)) * (texture - mean)
    if not flat and rng.random() < GRAIN_PROB:
        grain = rng.standard_normal((size, size, 1), dtype=np.float32)
        texture = texture + np.float32(rng.uniform(*GRAIN_AMPLITUDE)) * grain
    texture = cv2.GaussianBlur(texture.astype(np.float32, copy=False), (0, 0), TEXTURE_SIGMA)
    return np.clip(texture, 0.0, 1.0, out=texture)
