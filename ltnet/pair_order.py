"""Are LEFT and RIGHT swapped? A cheap check of a stereo pair's order, before inference.

In a rectified pair the right camera sits to the right of the left one, so every point shows
further left in the right image: the left pixel (y, x) matches the right pixel (y, x - d) with
d >= 0. With the images swapped the matches lie at negative d, and the network (which searches
d >= 0 only) returns a plausible-looking but wrong map. :func:`check_pair_order` runs OpenCV's
StereoSGBM over a symmetric range [-R, R) on a small grey copy of the pair (about
:data:`WORK_WIDTH` px wide) and counts its confident matches (a strict uniqueness ratio, the
left-right check and the speckle filter keep few false ones) on each side of zero. The pair looks
swapped when at least :data:`SWAPPED_FRACTION` of them lie at negative disparity and at least
:data:`MIN_MATCHED` of the pixels matched at all.

Why not the network's confidence: it is low on swapped pairs (0.27 against 0.90 on the OAK-D
desk), but also on hard pairs in the right order, it needs a second network pass to say what the
other order would give, and it comes after the work. This check costs about 10 ms at any image
size (11-13 ms at 640 x 480 and 1280 x 960 on a loaded 2-core machine), runs before inference
and scores both orders in one pass.

Measured, as the share of matches at negative disparity (``wrong_way``) in the right order /
swapped: the 12 OAK-D pairs (stereodemo) at most 0.009 / 1.000 each; Motorcycle (the demo and
Middlebury 2014 quarter size), Teddy and the SceneFlow frame 0.000 / 1.000. 600 synthetic
scenes (ltnet.data.synthetic, layers and v2, seeds 0-299 each: disparities up to 190 px of
512, periodic and textureless surfaces): no false alarm (the most wrong-way right-order scene
scored 0.58), 589 of the 600 swapped ones caught; of the 11 missed, 8 matched too little to
judge (under MIN_MATCHED: textureless) and 3 match either way (periodic backgrounds).

Shape letters: H x W image size.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from .model.constants import DEFAULT_MAX_DISP

__all__ = [
    "SwappedPairWarning",
    "PairOrder",
    "check_pair_order",
    "warn_if_swapped",
    "SWAPPED_FRACTION",
    "MIN_MATCHED",
    "WORK_WIDTH",
]


class SwappedPairWarning(UserWarning):
    """The left and right images of a stereo pair look swapped (see :mod:`ltnet.pair_order`)."""


# The pair is checked on a grey copy about this wide: small enough to cost a few ms, wide enough
# for OAK-D's 17 px disparities to stay several pixels.
WORK_WIDTH = 256
# A pair looks swapped when this share of its confident matches lies at negative disparity:
# measured at most 0.01 on real pairs and 0.58 on synthetic ones in the right order, at least
# 0.99 on real pairs swapped.
SWAPPED_FRACTION = 0.7
# ... and this share of the pixels matched at all (fewer: no verdict; a blank frame matches none).
MIN_MATCHED = 0.02
# A match counts on one side when at least this far (work pixels) from zero.
SIDE_PX = 1.0
# ... and only where the image has texture: a mean |horizontal difference| of at least this many
# grey levels over the block. On flat areas (a blank frame, saturated or black borders) every
# disparity costs the same, and SGBM's tie goes to the most negative one: a false "swapped".
TEXTURE_GREY = 1.0
# StereoSGBM's settings for the check: its usual block and smoothness (P1, P2 = 8, 32 x block^2
# for grey), a strict uniqueness ratio, its left-right check and speckle filter.
BLOCK_SIZE = 5
P1_FACTOR, P2_FACTOR = 8, 32
UNIQUENESS = 25
LR_CHECK_PX = 1
SPECKLE_WINDOW, SPECKLE_RANGE = 100, 2
# OpenCV's: numDisparities is a multiple of 16, disparities come in 1/16 px.
SGBM_MULTIPLE = 16
SGBM_SUBPIXEL = 16.0
# The range R at most this share of the work width: SGBM leaves 2R columns unmatched.
MAX_RANGE_SHARE = 1 / 3


@dataclass(frozen=True)
class PairOrder:
    """What :func:`check_pair_order` found.

    Attributes:
        matched: the share of the (reduced) pixels SGBM matched confidently, at least
            ``SIDE_PX`` from zero disparity.
        wrong_way: the share of those matches at negative disparity (where a swapped pair has
            them): near 0 for a pair in the right order, near 1 for a swapped one.
        swapped: the verdict: ``wrong_way >= SWAPPED_FRACTION`` and ``matched >= MIN_MATCHED``.
        checked: False when the image was too narrow to check (no verdict).
    """

    matched: float
    wrong_way: float
    swapped: bool
    checked: bool = True


def _grey8(fn: str, name: str, image: Any) -> np.ndarray:
    """(H, W[, 3]) uint8 / uint16 / float [0, 1] -> (H, W) uint8 grey."""
    grey_or_rgb = isinstance(image, np.ndarray) and (image.ndim == 2 or image.ndim == 3 and image.shape[2] in (1, 3))
    if not grey_or_rgb:
        got = image.shape if isinstance(image, np.ndarray) else type(image).__name__
        raise ValueError(f"{fn}: {name} must be an (H, W) or (H, W, 3) numpy image, got {got}")
    if image.dtype == np.uint8:
        scaled = image
    elif image.dtype == np.uint16:
        scaled = (image // 257).astype(np.uint8)
    elif image.dtype in (np.float16, np.float32, np.float64):
        scaled = np.clip(np.rint(np.nan_to_num(image.astype(np.float32)) * 255.0), 0, 255).astype(np.uint8)
    else:
        raise TypeError(f"{fn}: {name} must be uint8, uint16 or float in [0, 1], got dtype {image.dtype}")
    if scaled.ndim == 3:
        scaled = scaled[..., 0] if scaled.shape[2] == 1 else cv2.cvtColor(scaled, cv2.COLOR_RGB2GRAY)
    return np.ascontiguousarray(scaled)


def _textured(grey: np.ndarray) -> np.ndarray:
    """(H, W) bool: where the mean |I(x + 1) - I(x - 1)| / 2 over a block reaches TEXTURE_GREY."""
    difference = np.zeros(grey.shape, np.float32)
    difference[:, 1:-1] = np.abs(grey[:, 2:].astype(np.float32) - grey[:, :-2]) / 2
    return cv2.blur(difference, (BLOCK_SIZE, BLOCK_SIZE)) >= TEXTURE_GREY


def check_pair_order(left: np.ndarray, right: np.ndarray, max_disp: int = DEFAULT_MAX_DISP) -> PairOrder:
    """Whether a rectified pair looks swapped (see :mod:`ltnet.pair_order`): OpenCV StereoSGBM
    over [-R, R) on grey copies about :data:`WORK_WIDTH` px wide, R covering ``max_disp``.

    Args:
        left: (H, W) grey or (H, W, 3) RGB image given as the left view: uint8, uint16, or float
            in [0, 1].
        right: the image given as the right view, same shape.
        max_disp: the disparities to cover, pixels of the input (at most a third of the width
            is searched). Default: 192.

    Returns:
        the :class:`PairOrder`. Checking the other order is ``check_pair_order(right, left)``.

    Raises:
        ValueError / TypeError: an image is not a grey / RGB numpy image, or the shapes differ.

    Example:
        >>> from ltnet.io.demo import load_demo_pair
        >>> left, right, _ = load_demo_pair()
        >>> check_pair_order(left, right).swapped, check_pair_order(right, left).swapped
        (False, True)
    """
    fn = "check_pair_order"
    a, b = _grey8(fn, "left", left), _grey8(fn, "right", right)
    if a.shape != b.shape:
        raise ValueError(f"{fn}: left and right must have the same shape, got {left.shape} and {right.shape}")
    factor = max(1.0, a.shape[1] / WORK_WIDTH)
    if factor > 1:
        size = (max(1, round(a.shape[1] / factor)), max(1, round(a.shape[0] / factor)))
        a, b = (cv2.resize(x, size, interpolation=cv2.INTER_AREA) for x in (a, b))
    wanted = math.ceil(max(1, max_disp) / factor / SGBM_MULTIPLE) * SGBM_MULTIPLE
    search = min(wanted, int(a.shape[1] * MAX_RANGE_SHARE) // SGBM_MULTIPLE * SGBM_MULTIPLE)
    if search < SGBM_MULTIPLE or a.shape[0] < BLOCK_SIZE:
        return PairOrder(0.0, 0.0, False, checked=False)
    sgbm = cv2.StereoSGBM_create(
        minDisparity=-search,
        numDisparities=2 * search,
        blockSize=BLOCK_SIZE,
        P1=P1_FACTOR * BLOCK_SIZE**2,
        P2=P2_FACTOR * BLOCK_SIZE**2,
        uniquenessRatio=UNIQUENESS,
        disp12MaxDiff=LR_CHECK_PX,
        speckleWindowSize=SPECKLE_WINDOW,
        speckleRange=SPECKLE_RANGE,
    )
    disp = sgbm.compute(a, b).astype(np.float32) / SGBM_SUBPIXEL
    known = (disp >= -search) & _textured(a)  # OpenCV marks failures with minDisparity - 1
    right_way = int((known & (disp >= SIDE_PX)).sum())
    wrong_way = int((known & (disp <= -SIDE_PX)).sum())
    matched = (right_way + wrong_way) / disp.size
    share = wrong_way / max(1, right_way + wrong_way)
    return PairOrder(matched, share, bool(matched >= MIN_MATCHED and share >= SWAPPED_FRACTION))


def warn_if_swapped(
    left: np.ndarray, right: np.ndarray, max_disp: int = DEFAULT_MAX_DISP, *, stacklevel: int = 2
) -> PairOrder:
    """:func:`check_pair_order`, and a :class:`SwappedPairWarning` when the pair looks swapped,
    saying what the other order scores (one more check, about 10 ms).

    Args:
        left, right, max_disp: as for :func:`check_pair_order`.
        stacklevel: as for :func:`warnings.warn`: 2 points the warning at the line that called
            this function, 3 at its caller's caller. Default: 2.

    Returns:
        the :class:`PairOrder` of the order given.
    """
    order = check_pair_order(left, right, max_disp)
    if order.swapped:
        other = check_pair_order(right, left, max_disp)
        warnings.warn(
            f"left and right look swapped: {order.wrong_way:.0%} of the points matched between them lie further "
            f"right in the right image, where a rectified pair shows them further left (in the other order "
            f"{1 - other.wrong_way:.0%} would); likely cause: the images given in the wrong order, or the "
            "cameras' left / right names swapped. Pass the left camera's image first",
            SwappedPairWarning,
            stacklevel=stacklevel,
        )
    return order
