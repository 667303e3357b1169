"""Generator v1 (``SyntheticConfig(scene="layers")``, the default): planar layers.

A v1 scene is a stack of planar layers in front of the left camera: a slanted textured background
plane and many textured foreground shapes (polygons, ellipses, rings, thin bars and branches),
each with its own planar disparity field ``d(x, y) = a + b x + c y`` in left-view pixels. A surface
point at left column x appears in the right view at ``x' = x - d(x, y)``; for a plane that map is
affine, so both views are rendered exactly by affine resampling of the layer's texture and mask
(``cv2.warpAffine``), and composited with a depth test (the largest disparity, the nearest
surface, wins) so occlusions are exact in both views. After rendering, each view gets its own
photometric change (gain, bias, gamma), blur and noise (:func:`~.photometric.photometric`).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from .config import MAX_DISP_MARGIN, SyntheticConfig
from .masks import draw_shape
from .photometric import photometric
from .textures import random_texture

__all__ = ["generate_layers"]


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


def _layer_texture(
    rng: np.random.Generator,
    bbox: tuple[int, int, int, int],
    natural_prob: float,
    pool: Sequence[np.ndarray],
    background: bool = False,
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
    texture = random_texture(rng, extent, natural_prob, pool, background)
    size = texture.shape[0]
    centre = np.array([bx + bw / 2, by + bh / 2])
    offset = rng.uniform(0, size, 2) - A @ centre
    return texture, np.hstack([A, offset[:, None]])


def _plane(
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


def generate_layers(
    config: SyntheticConfig, rng: np.random.Generator, textures: Sequence[np.ndarray] = ()
) -> dict[str, np.ndarray]:
    """One v1 pair drawn from ``rng``, in the output format of
    :meth:`~ltnet.data.synthetic.SyntheticStereo.generate`; ``textures``: the natural-image pool."""
    cfg = config
    H, W, D = cfg.height, cfg.width, float(cfg.max_disp)
    # Left-view columns that the right view can see: up to W - 1 + max_disp.
    Wc = W + int(np.ceil(D)) + 2
    # Stay a hair below max_disp so float rounding never reaches it.
    d_max = D * (1.0 - MAX_DISP_MARGIN)
    views = _Views(H, W)

    bg_low, bg_high = sorted(rng.uniform(*cfg.background_disp, 2) * D)
    full = np.ones((H, Wc), np.uint8)
    bbox = (0, 0, Wc, H)
    plane = _plane(rng, bbox, bg_low, bg_high, cfg.background_slope)
    texture, texture_map = _layer_texture(rng, bbox, cfg.natural_prob, textures, background=True)
    _render_layer(views, 0, full, bbox, plane, texture, texture_map, W)

    mask = np.zeros((H, Wc), np.uint8)
    for layer in range(1, int(rng.integers(cfg.num_shapes[0], cfg.num_shapes[1] + 1)) + 1):
        mask[:] = 0
        draw_shape(mask, rng, H, W, D)
        bbox = cv2.boundingRect(mask)
        if bbox[2] == 0 or bbox[3] == 0:
            continue
        # Mostly in front of the background; skewed towards the smaller disparities.
        centre = bg_low + (d_max - bg_low) * rng.random() ** 1.5
        spread = (d_max - bg_low) * rng.uniform(0.02, 0.25)
        low, high = max(0.0, centre - spread), min(d_max, centre + spread)
        plane = _plane(rng, bbox, low, high, cfg.max_slope)
        texture, texture_map = _layer_texture(rng, bbox, cfg.natural_prob, textures)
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
        out["left"] = photometric(left_clean, cfg, rng)
        out["right"] = photometric(right_clean, cfg, rng)
    else:
        out["left"], out["right"] = left_clean.copy(), right_clean.copy()
    return out
