"""OpenCV's StereoSGBM: the baseline every benchmark compares with, the sparse anchors of
test-time adaptation, and the "sgbm" teacher of distillation (one configuration for all three).

Only OpenCV and numpy (and torch for the anchors' tensors): the inference layer uses it
(:func:`ltnet.adapt.adapt_to_pair`'s anchors) and so does training (:mod:`ltnet.train.distill`).
"""

from __future__ import annotations

import math

import numpy as np
import torch

__all__ = [
    "SGBM_BLOCK_SIZE",
    "LR_CHECK_PX",
    "sgbm_disparity",
    "sgbm_anchors",
]

# StereoSGBM's setting, the baseline of every benchmark and of the validation score: 3-way,
# block 5, P1 / P2 = 8 / 32 x 3 x block^2.
SGBM_BLOCK_SIZE = 5
SGBM_P1_FACTOR, SGBM_P2_FACTOR = 8, 32
SGBM_UNIQUENESS = 10
SGBM_SPECKLE_WINDOW, SGBM_SPECKLE_RANGE = 100, 2
# OpenCV returns disparities in 1/16 pixels and needs numDisparities in multiples of 16.
SGBM_SUBPIXEL = 16.0
# Left-right check: a left disparity is kept when the right view's, at its match, differs by at most this.
LR_CHECK_PX = 1.0
# The anchors' SGBM search range: this quantile of the starting prediction times the margin,
# rounded up to SGBM's multiple.
ANCHOR_RANGE_QUANTILE = 0.995
ANCHOR_RANGE_MARGIN = 1.2
SGBM_RANGE_MULTIPLE = 16


def _to_uint8(image: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(image * 255.0), 0, 255).astype(np.uint8)


def sgbm_disparity(
    left: np.ndarray,
    right: np.ndarray,
    max_disp: int,
    block_size: int = SGBM_BLOCK_SIZE,
    lr_check: float | None = LR_CHECK_PX,
) -> np.ndarray:
    """OpenCV StereoSGBM (3-way) disparity with an optional left-right consistency check.

    The right view's disparity comes from the same matcher on the mirrored pair; a left pixel
    keeps its disparity d when the right view's at round(x - d) agrees within ``lr_check``.

    Args:
        left, right: (H, W, 3) float RGB in [0, 1] (or uint8).
        max_disp: the search range in pixels (rounded up to a multiple of 16).
        block_size: SGBM's matching block (odd). Default: 5.
        lr_check: tolerance of the left-right check in pixels; None skips the check.

    Returns:
        (H, W) float32 left disparity in pixels, ``inf`` where SGBM or the check fails.
    """
    import cv2

    left8 = left if left.dtype == np.uint8 else _to_uint8(left)
    right8 = right if right.dtype == np.uint8 else _to_uint8(right)
    num = int(-(-max_disp // 16) * 16)
    channels = left8.shape[2] if left8.ndim == 3 else 1
    matcher = cv2.StereoSGBM_create(
        minDisparity=0,
        numDisparities=num,
        blockSize=block_size,
        P1=SGBM_P1_FACTOR * channels * block_size**2,
        P2=SGBM_P2_FACTOR * channels * block_size**2,
        uniquenessRatio=SGBM_UNIQUENESS,
        speckleWindowSize=SGBM_SPECKLE_WINDOW,
        speckleRange=SGBM_SPECKLE_RANGE,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    disp_left = matcher.compute(left8, right8).astype(np.float32) / SGBM_SUBPIXEL
    known = disp_left >= 0  # OpenCV marks failures with (minDisparity - 1)
    if lr_check is not None:
        # Mirrored, the right image is a left view with positive disparities.
        mirrored = matcher.compute(np.ascontiguousarray(right8[:, ::-1]), np.ascontiguousarray(left8[:, ::-1]))
        disp_right = mirrored[:, ::-1].astype(np.float32) / SGBM_SUBPIXEL
        H, W = disp_left.shape
        columns = np.arange(W, dtype=np.float32)[None, :]
        target = np.rint(columns - disp_left).astype(np.int64)
        inside = known & (target >= 0) & (target < W)
        rows = np.broadcast_to(np.arange(H)[:, None], (H, W))
        matched = disp_right[rows, np.clip(target, 0, W - 1)]
        known = inside & (matched >= 0) & (np.abs(matched - disp_left) <= lr_check)
    return np.where(known, disp_left, np.float32(np.inf)).astype(np.float32)


def sgbm_anchors(left: torch.Tensor, right: torch.Tensor, start: torch.Tensor) -> torch.Tensor:
    """Sparse anchors from OpenCV StereoSGBM: its disparities that pass a left-right check.

    The search range comes from the network's own starting prediction (its high percentile,
    with a margin, rounded up to SGBM's multiple of 16): SGBM leaves the first ``range``
    columns empty, so a range far above the scene's disparities costs anchors.

    Args:
        left: (B, 3, H, W) RGB in [0, 1].
        right: (B, 3, H, W) RGB in [0, 1].
        start: (B, 1, H, W) the starting disparity estimate, pixels.

    Returns:
        (B, 1, H, W) float32 anchors in pixels, inf where SGBM or its check fails.
    """
    anchors = []
    for b in range(left.shape[0]):
        high = float(torch.quantile(start[b].float().flatten(), ANCHOR_RANGE_QUANTILE))
        search = max(
            SGBM_RANGE_MULTIPLE, math.ceil(high * ANCHOR_RANGE_MARGIN / SGBM_RANGE_MULTIPLE) * SGBM_RANGE_MULTIPLE
        )
        images = [
            (image[b].permute(1, 2, 0).clamp(0, 1) * 255).round().to(torch.uint8).cpu().numpy()
            for image in (left, right)
        ]
        anchors.append(torch.from_numpy(sgbm_disparity(images[0], images[1], search)))
    return torch.stack(anchors)[:, None].to(left.device)
