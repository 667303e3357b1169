"""The network's facts, defined once: input sizes, disparity range, normalisation, precisions.

Every other module (inference, training, export, data transforms, the CLI, the operators'
argument checks) imports these names from here; nothing restates them. This module imports no
torch, so the command line can build its parsers quickly.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import torch


__all__ = [
    "MODELS",
    "SIZE_MULTIPLE",
    "DISP_MULTIPLE",
    "DEFAULT_MAX_DISP",
    "COST_SCALE",
    "TOP_K",
    "WARP_ROUNDINGS",
    "PRECISIONS",
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "check_max_disp",
    "round_up",
    "padded_size",
    "replicate_border_",
    "pad_to_network",
]

# The backbone goes down to 1/32: image sides must be multiples of 32.
SIZE_MULTIPLE = 32
# max_disp / 4 bins are halved three times by the hourglass: max_disp must be a multiple of 32.
DISP_MULTIPLE = 32
# The disparity search range in pixels when none is given (the usual one for SceneFlow and KITTI).
DEFAULT_MAX_DISP = 192
# The cost volume and the LRR work at 1/4 of the image resolution.
COST_SCALE = 4
# The LRR's forward warp rounds its target column to the nearest one (ours) or down ("floor":
# the published code, whose checkpoints were trained with it).
WARP_ROUNDINGS = ("nearest", "floor")
# The networks: "default" is LTNet as published (ltnet.model.LTNet, the accurate choice), "fast"
# the real-time FastLTNet (ltnet.model.fast). A checkpoint's metadata "model" names it (none: default).
MODELS = ("default", "fast")
# Top-k soft-argmin keeps the 2 best bins (paper, section "Disparity Regression").
TOP_K = 2
# Numeric precisions of inference and training: float32, or bfloat16 autocast (the disparity
# regressions stay float32 in both).
PRECISIONS = ("fp32", "bf16")
# The backbone was trained on ImageNet-normalised RGB (torchvision's constants).
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def check_max_disp(fn: str, max_disp: Any) -> int:
    """``max_disp`` as an int, or a TypeError / ValueError naming ``fn``: a positive multiple of 32."""
    if isinstance(max_disp, bool) or not isinstance(max_disp, int) and not hasattr(max_disp, "__index__"):
        raise TypeError(f"{fn}: max_disp must be an int, got {type(max_disp).__name__}")
    max_disp = int(max_disp)
    if max_disp < DISP_MULTIPLE or max_disp % DISP_MULTIPLE:
        raise ValueError(f"{fn}: max_disp must be a positive multiple of {DISP_MULTIPLE}, got {max_disp}")
    return max_disp


def round_up(value: int, multiple: int) -> int:
    """The smallest multiple of ``multiple`` that is >= ``value``."""
    return -(-value // multiple) * multiple


def padded_size(height: int, width: int, max_disp: int) -> tuple[int, int]:
    """The network input size for an H x W pair: multiples of 32, and at least max_disp wide
    (the cost volume needs max_disp columns to shift over)."""
    return round_up(height, SIZE_MULTIPLE), max(round_up(width, SIZE_MULTIPLE), max_disp)


def replicate_border_(padded: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Fill ``padded[..., height:, :]`` and ``padded[..., :, width:]`` in place by replicating the
    last real row and column, as ``F.pad(mode="replicate")`` on the bottom and right does.

    Padding goes at the far sides so every real pixel keeps its column in both views (padding at
    the left would add padded columns as right-view candidates ``x - d``), and it replicates
    rather than adds zeros: a constant band at the same columns of both views would be a strong
    identical edge, a false match at disparity 0 for the pixels beside it.

    Args:
        padded: (..., Hp, Wp) with the real image in ``[..., :height, :width]``.
        height, width: the real image's size, >= 1.

    Returns:
        ``padded``.
    """
    padded[..., :height, width:] = padded[..., :height, width - 1 : width]
    padded[..., height:, :] = padded[..., height - 1 : height, :]
    return padded


def pad_to_network(image: torch.Tensor, max_disp: int) -> torch.Tensor:
    """(B, C, H, W) -> (B, C, Hp, Wp) of :func:`padded_size`, replicating the bottom and right
    border (see :func:`replicate_border_`); crop the network's output back with ``[..., :H, :W]``."""
    import torch.nn.functional as F

    height, width = image.shape[-2:]
    padded_height, padded_width = padded_size(height, width, max_disp)
    pad = (0, padded_width - width, 0, padded_height - height)
    return F.pad(image, pad, mode="replicate") if any(pad) else image
