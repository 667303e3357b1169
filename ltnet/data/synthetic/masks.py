"""2-D silhouettes: the shapes of v1's layers and of v2's cut-outs, which share the branching twig."""

from __future__ import annotations

import cv2
import numpy as np

from .textures import fractal_noise

__all__ = ["MASK_SIZE", "cutout_mask", "draw_branch", "draw_shape"]

# Side of a v2 cut-out's mask.
MASK_SIZE = 128


def draw_shape(mask: np.ndarray, rng: np.random.Generator, height: int, width: int, max_disp: float) -> None:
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
            draw_branch(mask, rng, np.array([cx, cy]), rng.uniform(0, 2 * np.pi), radius, 3)


def draw_branch(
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
            draw_branch(mask, rng, end, angle + turn, length * shrink, depth - 1)


def cutout_mask(rng: np.random.Generator, kind: str | None = None) -> np.ndarray:
    """A (m, m) uint8 silhouette filling most of its square: polygon, ring, branches, blob,
    fence or tree."""
    m = MASK_SIZE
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
        draw_branch(mask, rng, start, -np.pi / 2 + rng.uniform(-0.4, 0.4), m * 0.4, 4)
        mask = cv2.dilate(mask, np.ones((2, 2), np.uint8)) * 255
    elif kind == "blob" or kind == "tree":
        noise = fractal_noise(rng, m)[..., 0]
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
