"""What both networks check and derive from their inputs and cost volumes.

Shape letters: B batch, D disparity bins, H x W image, h x w the cost volume's map.
"""

from __future__ import annotations

import torch

from .constants import SIZE_MULTIPLE, TOP_K

__all__ = ["check_pair", "peak_mass"]


def check_pair(who: str, left: torch.Tensor, right: torch.Tensor, max_disp: int) -> None:
    """Raise a ValueError naming ``who`` unless left and right are (B, 3, H, W) of one floating
    dtype, H and W multiples of 32, W >= max_disp."""
    if left.dim() != 4 or left.shape[1] != 3:
        raise ValueError(f"{who}: left must be (B, 3, H, W), got {tuple(left.shape)}")
    if right.shape != left.shape:
        raise ValueError(f"{who}: right must have the shape of left {tuple(left.shape)}, got {tuple(right.shape)}")
    if not left.is_floating_point() or right.dtype != left.dtype:
        raise ValueError(f"{who}: left and right must share a floating dtype, got {left.dtype} and {right.dtype}")
    H, W = left.shape[-2:]
    if H % SIZE_MULTIPLE or W % SIZE_MULTIPLE:
        raise ValueError(f"{who}: H and W must be multiples of {SIZE_MULTIPLE} (pad the images), got {H} x {W}")
    if max_disp > W:
        raise ValueError(f"{who}: max_disp ({max_disp}) must not exceed the image width ({W})")


def peak_mass(cost: torch.Tensor) -> torch.Tensor:
    """(B, D, h, w) cost -> (B, 1, h, w) in [0, 1]: the softmax probability over all D bins that
    falls on the top-k bins the regression uses (near 1 where the cost has one clear peak)."""
    probability = torch.softmax(cost.float(), dim=1)
    return probability.topk(TOP_K, dim=1).values.sum(dim=1, keepdim=True)
