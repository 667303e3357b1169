"""Looking at disparities: colour-mapped PNGs and coloured PLY point clouds.

Shape letters: H x W image size, N points. Disparity is in pixels of the left view. Depth and
the 3-D points come from a calibration (:mod:`ltnet.io.calibration`); every prediction output
kind is written by :mod:`ltnet.io.outputs`.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from ._types import PathLike

__all__ = [
    "COLOR_PERCENTILE",
    "check_disparity",
    "colorize_disparity",
    "write_disparity_png",
    "write_ply",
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


def write_ply(
    path: PathLike,
    points: np.ndarray,
    colors: np.ndarray | None = None,
    binary: bool = True,
) -> None:
    """Write a point cloud as a PLY file (MeshLab, CloudCompare, Open3D read it).

    Args:
        path: the ``.ply`` file to write.
        points: (N, 3) coordinates, written as float32 x, y, z.
        colors: optional (N, 3) uint8 RGB, written as uchar red, green, blue.
        binary: binary little-endian (compact, fast) or ASCII (readable). Default: True.
    """
    points = np.asarray(points, dtype=np.float32)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"write_ply: points must be (N, 3), got shape {points.shape}")
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        colors = np.asarray(colors)
        if colors.shape != points.shape or colors.dtype != np.uint8:
            raise ValueError(
                f"write_ply: colors must be (N, 3) uint8 like points {points.shape}, got {colors.shape} {colors.dtype}"
            )
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vertices = np.empty(len(points), dtype=fields)
    vertices["x"], vertices["y"], vertices["z"] = points.T
    if colors is not None:
        vertices["red"], vertices["green"], vertices["blue"] = colors.T
    ply_types = {"<f4": "float", "u1": "uchar"}
    header = [
        "ply",
        f"format {'binary_little_endian' if binary else 'ascii'} 1.0",
        "comment written by ltnet",
        f"element vertex {len(points)}",
        *(f"property {ply_types[kind]} {name}" for name, kind in fields),
        "end_header",
    ]
    with open(Path(path), "wb") as file:
        file.write(("\n".join(header) + "\n").encode("ascii"))
        if binary:
            file.write(vertices.tobytes())
        elif len(points):
            table = points.astype(np.float64)
            fmt = ["%.7g"] * 3
            if colors is not None:
                table = np.hstack([table, colors])
                fmt += ["%d"] * 3
            np.savetxt(file, table, fmt=fmt)
