"""Disparity refinement: the paper's Left-Right Consistency Refinement (LRR, 1/4 resolution) and
the StereoDRNet dilated refinement (full resolution).

Shape letters: B batch, C channels, H x W map. Disparities are (B, 1, H, W) in pixels of the map
they live on (1/4-scale units for the LRR).
"""

from __future__ import annotations

from types import ModuleType
from typing import ClassVar

import torch
import torch.nn as nn
import torch.nn.functional as F

from .layers import BasicConv, grid_sample_border

__all__ = [
    "NORM_EPS",
    "LRR_STEM_CHANNELS",
    "LRR_CHANNELS",
    "MULTISCALE_KERNELS",
    "REFINE_DILATIONS",
    "ResidualBranch",
    "MultiScaleBlock",
    "LeftRightRefinement",
    "ResidualBlock",
    "StereoDRNetRefinement",
    "warp_right_to_left",
]

# v / (||v|| + eps) in the consistency map, as in the correlation.
NORM_EPS = 1e-5
# The shared 1x1 layer expands each disparity to 6 channels.
LRR_STEM_CHANNELS = 6
# Width of the LRR attention and residual path.
LRR_CHANNELS = 8
# First kernel of the three residual branches of each multi-scale block.
MULTISCALE_KERNELS = (3, 5, 7)
MULTISCALE_BLOCKS = 3
# The LRR's residual branches use LeakyReLU(0.2).
LRR_LEAKY_SLOPE = 0.2
# Kernel of the LRR's local aggregation (attention and multi-scale merge).
LRR_AGG_KERNEL = 5
# StereoDRNet: six residual blocks of 32 channels with these dilations.
REFINE_DILATIONS = (1, 2, 4, 8, 1, 1)
REFINE_STEM_CHANNELS = 16
# StereoDRNet's stems and residual blocks use LeakyReLU(0.2).
REFINE_LEAKY_SLOPE = 0.2


class ResidualBranch(nn.Module):
    """act(x + BN(conv3x3(act(BN(conv_kxk(x)))))), act = LeakyReLU(0.2): one branch of a multi-scale block.

    Args:
        channels: C (in = out).
        kernel_size: k of the first convolution (3, 5 or 7).
    """

    # (conv, BN) pairs applied as bn(conv(x)) in forward, for BN folding (ltnet.model.optimize).
    conv_bn_pairs: ClassVar[tuple[tuple[str, str], ...]] = (("conv1", "bn1"), ("conv2", "bn2"))

    def __init__(self, channels: int, kernel_size: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, kernel_size, 1, kernel_size // 2, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, C, H, W)."""
        out = F.leaky_relu(self.bn1(self.conv1(x)), LRR_LEAKY_SLOPE)
        out = self.bn2(self.conv2(out))
        return F.leaky_relu(out + x, LRR_LEAKY_SLOPE)


class MultiScaleBlock(nn.Module):
    """x + agg([x, branch_3(x), branch_5(x), branch_7(x)]): three residual branches (first kernels
    3, 5, 7) concatenated after the input, merged back to C channels.

    Args:
        channels: C (in = out).
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.kernel_blocks = nn.ModuleList(ResidualBranch(channels, k) for k in MULTISCALE_KERNELS)
        merged = channels * (len(MULTISCALE_KERNELS) + 1)
        self.agg = nn.Sequential(
            BasicConv(merged, channels, LRR_AGG_KERNEL, 1, LRR_AGG_KERNEL // 2),
            nn.Conv2d(channels, channels, 3, 1, 1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, C, H, W)."""
        branches = [block(x) for block in self.kernel_blocks]
        return self.agg(torch.cat([x] + branches, dim=1)) + x


def _cosine_map(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(B, C, H, W) x 2 -> (B, 1, H, W): mean over C of the product of the L2-normalised vectors."""
    a = a / (torch.linalg.vector_norm(a, dim=1, keepdim=True) + NORM_EPS)
    b = b / (torch.linalg.vector_norm(b, dim=1, keepdim=True) + NORM_EPS)
    return (a * b).mean(dim=1, keepdim=True)


class LeftRightRefinement(nn.Module):
    """The paper's LRR: refine the left disparity with its consistency to the warped right one.

    mask = where the warp of d_r landed (the occlusion mask);
    C_lr = cosine(stem(d_l), stem(W(d_r)));
    A_lr = tanh(agg_corr([d_l, C_lr]) * mask);
    out = ReLU(d_l + res_conv(mult_conv(d_l * A_lr))).

    The mask is the operator contract's ``valid``. The published code uses the soft mask
    warped / (warped + 1e-5) instead; it differs from ``valid`` only where a (near-)zero
    disparity landed. On the golden pair the published outputs computed with the contract warp
    (``eval_floor``) are reproduced to 5.7e-6 px by the soft mask and to 5.7e-5 px by ``valid``.

    Args:
        rounding: forward-warp rounding ("nearest" or "floor", the published behaviour).
    """

    def __init__(self, rounding: str = "nearest") -> None:
        super().__init__()
        self.rounding = rounding
        self.stem = BasicConv(1, LRR_STEM_CHANNELS, 1)
        self.agg_corr = nn.Sequential(
            BasicConv(2, LRR_CHANNELS, LRR_AGG_KERNEL, 1, LRR_AGG_KERNEL // 2),
            nn.Conv2d(LRR_CHANNELS, LRR_CHANNELS, 1, bias=False),
        )
        self.mult_conv = nn.Sequential(*(MultiScaleBlock(LRR_CHANNELS) for _ in range(MULTISCALE_BLOCKS)))
        self.res_conv = nn.Conv2d(LRR_CHANNELS, 1, 3, 1, 1)

    def forward(self, ops: ModuleType, disp_left: torch.Tensor, disp_right: torch.Tensor) -> torch.Tensor:
        """Refine the left disparity.

        Args:
            ops: the operator namespace providing ``forward_warp``.
            disp_left: (B, 1, H, W) left disparity, >= 0.
            disp_right: (B, 1, H, W) right disparity, >= 0.

        Returns:
            (B, 1, H, W) refined left disparity, >= 0.
        """
        warped, valid = ops.forward_warp(disp_right, "left", self.rounding)
        consistency = _cosine_map(self.stem(disp_left), self.stem(warped))
        attention = torch.tanh(self.agg_corr(torch.cat((disp_left, consistency), dim=1)) * valid)
        residual = self.res_conv(self.mult_conv(disp_left * attention))
        return F.relu(disp_left + residual)


class ResidualBlock(nn.Module):
    """Dilated residual block: act(x + BN(conv(act(BN(conv(x)))))), 3x3 convs, act = LeakyReLU(0.2).

    Args:
        channels: C (in = out).
        dilation: dilation (= padding) of both convolutions.
    """

    conv_bn_pairs: ClassVar[tuple[tuple[str, str], ...]] = (("conv1", "bn1"), ("conv2", "bn2"))

    def __init__(self, channels: int, dilation: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(channels, channels, 3, 1, dilation, dilation=dilation, bias=False)
        self.bn1 = nn.BatchNorm2d(channels)
        self.conv2 = nn.Conv2d(channels, channels, 3, 1, dilation, dilation=dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(channels)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, C, H, W)."""
        out = F.leaky_relu(self.bn1(self.conv1(x)), REFINE_LEAKY_SLOPE)
        out = self.bn2(self.conv2(out))
        return F.leaky_relu(out + x, REFINE_LEAKY_SLOPE)


def warp_right_to_left(right: torch.Tensor, disp: torch.Tensor) -> torch.Tensor:
    """Sample the right image at x - d (bilinear, border padding), as the published refinement does.

    The published code normalises the sampling position as 2 (x / (W - 1) - d / W) - 1 with
    ``align_corners=True``: the shift is divided by W, not W - 1, so the sample lands at
    x - d (W - 1) / W. Kept to reproduce the published checkpoints.

    Args:
        right: (B, C, H, W) right image.
        disp: (B, 1, H, W) left disparity in pixels.

    Returns:
        (B, C, H, W) the right image seen from the left view.
    """
    B, _, H, W = right.shape
    xs = torch.arange(W, device=right.device, dtype=right.dtype) / (W - 1)
    ys = torch.arange(H, device=right.device, dtype=right.dtype) / (H - 1)
    grid_x = 2 * (xs.view(1, 1, W) - disp[:, 0] / W) - 1
    grid_y = (2 * ys.view(1, H, 1) - 1).expand(B, H, W)
    grid = torch.stack((grid_x, grid_y), dim=-1)
    return grid_sample_border(right, grid, align_corners=True)


def _refine_stem(in_channels: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(in_channels, REFINE_STEM_CHANNELS, 3, 1, 1, bias=False),
        nn.BatchNorm2d(REFINE_STEM_CHANNELS),
        nn.LeakyReLU(REFINE_LEAKY_SLOPE),
    )


class StereoDRNetRefinement(nn.Module):
    """StereoDRNet's dilated residual refinement at full resolution.

    error = warp(right, d) - left;  x = [stem_image([error, left]), stem_disp(d)] (32 channels);
    out = ReLU(d + final_conv(dilated_blocks(x))).
    """

    def __init__(self) -> None:
        super().__init__()
        self.conv1 = _refine_stem(6)
        self.conv2 = _refine_stem(1)
        width = 2 * REFINE_STEM_CHANNELS
        self.dilated_blocks = nn.Sequential(*(ResidualBlock(width, d) for d in REFINE_DILATIONS))
        self.final_conv = nn.Conv2d(width, 1, 3, 1, 1)

    def forward(self, disp: torch.Tensor, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        """Refine a full-resolution disparity.

        Args:
            disp: (B, 1, H, W) left disparity in pixels.
            left: (B, 3, H, W) left image (normalised as the network input).
            right: (B, 3, H, W) right image.

        Returns:
            (B, 1, H, W) refined disparity, >= 0.
        """
        error = warp_right_to_left(right, disp) - left
        x = torch.cat((self.conv1(torch.cat((error, left), dim=1)), self.conv2(disp)), dim=1)
        return F.relu(disp + self.final_conv(self.dilated_blocks(x)))
