"""Textures as v2 samples them: mip pyramids in one atlas, trilinear lookups, and the texture bank.

Procedural textures come from a bank generated on first use from fixed seeds
(:data:`BANK_PER_KIND` per maker), so a scene costs no texture synthesis and a seed still gives
the same pair in every process; natural images become pyramids once per generator
(:func:`natural_pyramids`).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import cv2
import numpy as np

from ..textures import FLAT, PROCEDURAL, TEXTURE_SIGMA, TEXTURE_SIZE, finish_texture, fractal_noise

__all__ = [
    "BANK_PER_KIND",
    "LOD_TEXELS",
    "Texture",
    "bank_texture",
    "cloud_noise",
    "grain_texture",
    "lookup",
    "natural_pyramids",
]

# Texels per pixel shown at a mip level before the next coarser one takes over (v1 shows
# textures at up to 1.6 texels per pixel, which its exactness bounds were measured with).
LOD_TEXELS = 1.6
# The bank's seed and its textures per procedural maker.
_BANK_SEED = 20250507
BANK_PER_KIND = 8


def lookup(image: np.ndarray, mx: np.ndarray, my: np.ndarray, border: int) -> np.ndarray:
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
        return lookup(self.atlas, x, y, cv2.BORDER_REPLICATE).reshape(-1, self.channels)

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
            return lookup(self.atlas, u + self._ox[0], v + self._oy[0], cv2.BORDER_REPLICATE).reshape(-1, self.channels)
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
def bank_texture(kind: int, index: int) -> Texture:
    """Procedural texture ``index`` of maker ``kind``, the same in every process."""
    rng = np.random.default_rng((_BANK_SEED, kind, index))
    maker = PROCEDURAL[kind]
    return Texture(finish_texture(rng, maker(rng, TEXTURE_SIZE), kind == FLAT))


@functools.lru_cache(maxsize=1)
def grain_texture() -> Texture:
    """Unit Gaussian grain band-limited as the textures are (standard deviation about 0.35),
    the same amplitude the v1 textures' grain has after their blur."""
    rng = np.random.default_rng((_BANK_SEED, 1))
    noise = rng.standard_normal((TEXTURE_SIZE, TEXTURE_SIZE), dtype=np.float32)
    return Texture(cv2.GaussianBlur(noise, (0, 0), TEXTURE_SIGMA))


@functools.lru_cache(maxsize=1)
def cloud_noise() -> Texture:
    """Fractal noise in [0, 1], one channel: the sky's clouds."""
    rng = np.random.default_rng((_BANK_SEED, 2))
    return Texture(fractal_noise(rng, TEXTURE_SIZE)[..., 0])


def natural_pyramids(pool: Sequence[np.ndarray]) -> tuple[Texture, ...]:
    """Mip pyramids of a natural-image pool ((h, w, 3) float32 in [0, 1]), band-limited as the
    procedural textures are."""
    return tuple(Texture(cv2.GaussianBlur(image, (0, 0), TEXTURE_SIGMA)) for image in pool)
