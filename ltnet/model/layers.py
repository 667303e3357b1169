"""Building blocks shared by the LTNet modules.

Shape letters: B batch, C channels, D disparity bins, H x W feature map.

The attribute names (``conv``, ``bn``, ``conv1``, ``conv2``) are those of the published checkpoints,
so a published state_dict loads without renaming.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F

__all__ = [
    "LEAKY_SLOPE",
    "BasicConv",
    "Conv2x",
    "grid_sample_border",
    "leaky_relu",
]

# Negative slope of the LeakyReLU after every BasicConv (torch's default, used by the published model).
LEAKY_SLOPE = 0.01

# Transposed convolutions that double the resolution: kernel 4, stride 2, padding 1.
UP_KERNEL, UP_STRIDE, UP_PADDING = 4, 2, 1

_Size = int | Sequence[int]


def leaky_relu(x: torch.Tensor) -> torch.Tensor:
    """LeakyReLU with the BasicConv slope (not in place: the input may be needed by autograd)."""
    return F.leaky_relu(x, LEAKY_SLOPE)


def grid_sample_border(image: torch.Tensor, grid: torch.Tensor, align_corners: bool) -> torch.Tensor:
    """``F.grid_sample``, bilinear with border padding, safe to differentiate when a sampling
    position is NaN (a diverging disparity).

    torch's CPU backward kernel segfaults on a NaN position (pytorch/pytorch#19826, #24823; hit on
    an AVX2 CPU when adaptation at a huge learning rate wrecked the weights); its forward and
    infinite positions are safe. Where a gradient is wanted, NaN positions become the centre and
    get no gradient (``nan_to_num``'s gradient is zero there); the loss they feed is NaN anyway
    through the disparity itself, which the training guards catch.
    """
    if grid.requires_grad:
        grid = torch.nan_to_num(grid, nan=0.0)
    return F.grid_sample(image, grid, mode="bilinear", padding_mode="border", align_corners=align_corners)


class BasicConv(nn.Module):
    """Convolution without bias, then optional BatchNorm and LeakyReLU(0.01); 2-D or 3-D.

    The BatchNorm module is created even when ``bn=False`` (and then unused): the published
    checkpoints hold its tensors, and keeping it makes those keys load 1:1.

    Args:
        in_channels: C_in.
        out_channels: C_out.
        kernel_size: convolution kernel (int or tuple).
        stride: convolution stride. Default: 1.
        padding: convolution padding. Default: 0.
        dilation: convolution dilation. Default: 1.
        deconv: use a transposed convolution. Default: False.
        is_3d: 3-D layers on (B, C, D, H, W) volumes instead of 2-D on (B, C, H, W). Default: False.
        bn: apply the BatchNorm. Default: True.
        relu: apply the LeakyReLU. Default: True.
    """

    def __init__(
        self,
        in_channels: int,
        out_channels: int,
        kernel_size: _Size,
        stride: _Size = 1,
        padding: _Size = 0,
        dilation: _Size = 1,
        *,
        deconv: bool = False,
        is_3d: bool = False,
        bn: bool = True,
        relu: bool = True,
    ) -> None:
        super().__init__()
        self.use_bn = bn
        self.use_relu = relu
        if is_3d:
            conv_cls = nn.ConvTranspose3d if deconv else nn.Conv3d
            self.bn = nn.BatchNorm3d(out_channels)
        else:
            conv_cls = nn.ConvTranspose2d if deconv else nn.Conv2d
            self.bn = nn.BatchNorm2d(out_channels)
        self.conv = conv_cls(
            in_channels, out_channels, kernel_size, stride=stride, padding=padding, dilation=dilation, bias=False
        )

    @property
    def conv_bn_pairs(self) -> tuple[tuple[str, str], ...]:
        """The (conv, BN) attribute pairs that forward applies as ``bn(conv(x))``: none when
        ``use_bn`` is False (the BN is then unused). Read by :mod:`ltnet.model.optimize`."""
        return (("conv", "bn"),) if self.use_bn else ()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C_in, [D,] H, W) -> (B, C_out, [D',] H', W')."""
        x = self.conv(x)
        if self.use_bn:
            x = self.bn(x)
        if self.use_relu:
            x = leaky_relu(x)
        return x


class Conv2x(nn.Module):
    """Upsample by 2 with a transposed convolution, concatenate a skip input, then a 3x3 BasicConv.

    ``conv1``: transposed BasicConv C_in -> C_out (kernel 4, stride 2, padding 1, BN, LeakyReLU);
    if its output size differs from the skip's (odd sizes), it is resized to it (nearest).
    ``conv2``: 3x3 BasicConv 2 C_out -> 2 C_out on the concatenation.

    Args:
        in_channels: C_in of the coarse input.
        out_channels: C_out, also the channel count of the skip input.
        bn: BatchNorm in ``conv2``. Default: True.
        relu: LeakyReLU in ``conv2``. Default: True.
    """

    def __init__(self, in_channels: int, out_channels: int, *, bn: bool = True, relu: bool = True) -> None:
        super().__init__()
        self.conv1 = BasicConv(in_channels, out_channels, UP_KERNEL, UP_STRIDE, UP_PADDING, deconv=True)
        self.conv2 = BasicConv(2 * out_channels, 2 * out_channels, 3, 1, 1, bn=bn, relu=relu)

    def forward(self, x: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        """x: (B, C_in, H, W), skip: (B, C_out, 2H, 2W) -> (B, 2 C_out, 2H, 2W)."""
        x = self.conv1(x)
        if x.shape[-2:] != skip.shape[-2:]:
            x = F.interpolate(x, size=skip.shape[-2:], mode="nearest")
        return self.conv2(torch.cat((x, skip), dim=1))
