"""Superpixel-guided upsampling of the 1/4 disparity to full resolution.

Each full-resolution pixel is a softmax-weighted sum of the 3x3 neighbourhood of the 1/4 pixel it
falls in (Yang et al., superpixel sampling; as in CoEx / CGI-Stereo). The weights are predicted
from the left 1/4 features and the 1/2 image stem.

Shape letters: B batch, C channels, H x W the full-resolution image, h x w = H/4 x W/4.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from .constants import COST_SCALE
from .layers import UP_KERNEL, UP_PADDING, UP_STRIDE, BasicConv, Conv2x

__all__ = [
    "NEIGHBOURS",
    "SPX_CHANNELS",
    "make_spx_4",
    "make_spx_2",
    "make_spx",
    "context_upsample",
    "context_upsample_from_logits",
]

# A 3x3 neighbourhood: 9 weights per full-resolution pixel.
NEIGHBOURHOOD = 3
NEIGHBOURS = NEIGHBOURHOOD * NEIGHBOURHOOD
SPX_CHANNELS = 32


def make_spx_4(in_channels: int) -> nn.Sequential:
    """``spx_4``: left 1/4 features (C) -> 32: 3x3 BasicConv, 3x3 conv, BN, ReLU."""
    return nn.Sequential(
        BasicConv(in_channels, SPX_CHANNELS, 3, 1, 1),
        nn.Conv2d(SPX_CHANNELS, SPX_CHANNELS, 3, 1, 1, bias=False),
        nn.BatchNorm2d(SPX_CHANNELS),
        nn.ReLU(),
    )


def make_spx_2() -> Conv2x:
    """``spx_2``: 1/4 -> 1/2, concatenated with the 32-channel 1/2 stem, 3x3 BasicConv to 64."""
    return Conv2x(SPX_CHANNELS, SPX_CHANNELS)


def make_spx() -> nn.ConvTranspose2d:
    """``spx``: 1/2 (64 channels) -> full resolution, 9 logits per pixel."""
    return nn.ConvTranspose2d(2 * SPX_CHANNELS, NEIGHBOURS, UP_KERNEL, UP_STRIDE, UP_PADDING)


def context_upsample(disp: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Weighted 3x3-neighbourhood upsampling by 4.

    out[b, 0, 4i + u, 4j + v] = sum_k weights[b, k, 4i + u, 4j + v] * disp[b, 0, i + di_k, j + dj_k]
    with the 3x3 offsets (di_k, dj_k) in row-major order and zeros outside the map. The result
    stays in the units of ``disp`` (multiply by 4 for full-resolution pixels).

    Args:
        disp: (B, 1, h, w).
        weights: (B, 9, 4h, 4w), typically a softmax over the 9 channels.

    Returns:
        (B, 1, 4h, 4w).
    """
    B, _, h, w = disp.shape
    f = COST_SCALE  # the 1/4 disparity is upsampled by 4 in each direction
    neighbours = F.unfold(disp, NEIGHBOURHOOD, padding=NEIGHBOURHOOD // 2).view(B, NEIGHBOURS, h, 1, w, 1)
    # Broadcasting over the 4x4 block of each 1/4 pixel is nearest-neighbour upsampling, without
    # materialising the upsampled (B, 9, H, W) neighbourhood. reshape, not view: the weights are
    # channels-last when the convolutions before them are (ltnet.model.optimize).
    weights = weights.reshape(B, NEIGHBOURS, h, f, w, f)
    return (neighbours * weights).sum(dim=1).reshape(B, 1, h * f, w * f)


def context_upsample_from_logits(disp: torch.Tensor, logits: torch.Tensor) -> torch.Tensor:
    """:func:`context_upsample` with softmax weights, from logits predicted at 1/4 resolution.

    ``logits`` channel ``16 k + 4 u + v`` is neighbour k's logit for the full-resolution pixel
    (4i + u, 4j + v) of 1/4 pixel (i, j), the order ``F.pixel_shuffle(logits, 4)`` puts at full
    resolution: the result equals ``context_upsample(disp, softmax(pixel_shuffle(logits, 4), 1))``.
    Working at 1/4 resolution avoids shuffling 144 channels to full resolution and a softmax
    across channels there (a third of the fast model's time outside its convolutions at
    320x640, docs/realtime.md); only the 16 values of each 1/4 pixel are shuffled.

    Args:
        disp: (B, 1, h, w).
        logits: (B, 9 * 16, h, w).

    Returns:
        (B, 1, 4h, 4w), in the units of ``disp``, float32 (the softmax runs in float32).
    """
    B, _, h, w = disp.shape
    f = COST_SCALE
    if logits.shape != (B, NEIGHBOURS * f * f, h, w):
        raise ValueError(
            f"context_upsample_from_logits: logits must be {(B, NEIGHBOURS * f * f, h, w)} for disp "
            f"{tuple(disp.shape)}, got {tuple(logits.shape)}"
        )
    # Pixel-major (B, h, w, 9, 16): a view of the channels-last logits the optimised network's
    # convolutions give, and each softmax reads 9 values 16 floats apart instead of 9 planes apart.
    logits = logits.permute(0, 2, 3, 1).reshape(B, h, w, NEIGHBOURS, f * f)
    weights = torch.softmax(logits.float(), dim=3)
    neighbours = F.unfold(disp.float(), NEIGHBOURHOOD, padding=NEIGHBOURHOOD // 2).view(B, NEIGHBOURS, h, w)
    blocks = (weights * neighbours.permute(0, 2, 3, 1).unsqueeze(-1)).sum(dim=3)  # (B, h, w, 16)
    return F.pixel_shuffle(blocks.permute(0, 3, 1, 2), f)
