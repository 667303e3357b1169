"""Looking at disparities: colour-mapped images and PNGs.

Shape letters: H x W image size. Disparity is in pixels of the left view. Point clouds are a
file format (:func:`ltnet.data.formats.write_ply`); every prediction output kind is written by
:mod:`ltnet.io.outputs`.
"""

from __future__ import annotations

import os

import cv2
import numpy as np

from ._types import PathLike

__all__ = [
    "COLOR_PERCENTILE",
    "check_disparity",
    "colorize_disparity",
    "write_disparity_png",
]


# Colour scale of colorize_disparity when no vmax is given: the 99th percentile of the finite
# disparities, so a few wild pixels (occlusions, borders) do not wash out the whole image.
COLOR_PERCENTILE = 99.0
# Turbo: perceptually ordered, high contrast; near (large disparity) = red, far = blue.
DEFAULT_COLORMAP = cv2.COLORMAP_TURBO
_UINT8_MAX = 255


def check_disparity(fn: str, disp: np.ndarray) -> np.ndarray:
    """``disp`` as a float32 (H, W) array, or an error naming ``fn`` (not 2-D, empty, not real numbers)."""
    disp = np.asarray(disp)
    if disp.ndim != 2 or disp.size == 0:
        raise ValueError(f"{fn}: disp must be a non-empty (H, W) array, got shape {disp.shape}")
    if not np.issubdtype(disp.dtype, np.floating) and not np.issubdtype(disp.dtype, np.integer):
        raise TypeError(f"{fn}: disp must hold real numbers, got dtype {disp.dtype}")
    return disp.astype(np.float32, copy=False)


def colorize_disparity(
    disp: np.ndarray,
    vmax: float | None = None,
    colormap: int = DEFAULT_COLORMAP,
    percentile: float = COLOR_PERCENTILE,
) -> np.ndarray:
    """Map a disparity image to colours (0 = far end of the colormap, ``vmax`` = near end).

    Args:
        disp: (H, W) disparity in pixels; non-finite pixels are drawn black.
        vmax: the disparity drawn with the last colour; larger values saturate. Pass the network's
            max_disp for colours that are comparable between images. Default: the ``percentile``-th
            percentile of the finite disparities of this image (uses the whole colour range for
            the scene at hand; robust to a few outliers).
        colormap: an OpenCV colormap id. Default: ``cv2.COLORMAP_TURBO``.
        percentile: see ``vmax``. Default: 99.

    Returns:
        (H, W, 3) uint8 RGB.
    """
    disp = check_disparity("colorize_disparity", disp)
    finite = np.isfinite(disp)
    if vmax is None:
        vmax = float(np.percentile(disp[finite], percentile)) if finite.any() else 1.0
    if not np.isfinite(vmax) or vmax <= 0:
        # An all-zero (or all-negative) map: any positive scale draws it as the far colour.
        vmax = 1.0
    scaled = np.clip(np.where(finite, disp, 0.0) / vmax, 0.0, 1.0)
    index = np.round(scaled * _UINT8_MAX).astype(np.uint8)
    bgr = cv2.applyColorMap(index, colormap)
    bgr[~finite] = 0
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def write_disparity_png(
    path: PathLike,
    disp: np.ndarray,
    vmax: float | None = None,
    colormap: int = DEFAULT_COLORMAP,
) -> None:
    """Write :func:`colorize_disparity` of ``disp`` as an 8-bit colour image (PNG by suffix).

    Args:
        path: the file to write; its folder must exist.
        disp: (H, W) disparity in pixels.
        vmax: see :func:`colorize_disparity`. Default: the 99th percentile.
        colormap: an OpenCV colormap id. Default: ``cv2.COLORMAP_TURBO``.

    Raises:
        OSError: the file cannot be written.
    """
    rgb = colorize_disparity(disp, vmax=vmax, colormap=colormap)
    if not cv2.imwrite(os.fspath(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"write_disparity_png: cannot write {path}")
