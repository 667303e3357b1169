"""MobileNetV2 1.0 feature extractor in timm's ``mobilenetv2_100`` layout, and the feature decoder.

The published LTNet takes its backbone from timm; we build the same network here (no timm or
torchvision dependency) with the same parameter names, so the published checkpoints load 1:1.
ImageNet initialisation comes from torchvision's published MobileNetV2 file (same architecture,
other key names) through :func:`imagenet_state_dict_to_backbone`.

Shape letters: B batch, C channels, H x W image.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import ClassVar

import torch
import torch.nn as nn
import torch.nn.functional as F

from .checkpoint import load_file
from .layers import BasicConv, Conv2x

__all__ = [
    "STAGES",
    "BLOCK_STAGES",
    "FEATURE_CHANNELS",
    "UP_CHANNELS",
    "DepthwiseSeparable",
    "InvertedResidual",
    "MobileNetV2Backbone",
    "LTNetFeature",
    "FeatureUp",
    "imagenet_state_dict_to_backbone",
    "load_imagenet_weights",
    "make_image_stem",
]

# MobileNetV2 1.0 stages 0-5 as (expansion t, output channels c, repeats n, first stride s).
# Stage 6 (320 channels) and the 1280-channel head are not used by LTNet.
STAGES = ((1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2), (6, 96, 3, 1), (6, 160, 3, 2))
# Which stages make up block0 .. block4 of the published extractor (1/2, 1/4, 1/8, 1/16, 1/32).
BLOCK_STAGES = ((0,), (1,), (2,), (3, 4), (5,))
STEM_CHANNELS = 32
# Output channels of block0 .. block4.
FEATURE_CHANNELS = (16, 24, 32, 96, 160)
# Channels of the decoded features at 1/4, 1/8, 1/16, 1/32 (FeatureUp output).
UP_CHANNELS = (48, 64, 192, 160)


class DepthwiseSeparable(nn.Module):
    """MobileNetV2 stage 0 block: 3x3 depthwise conv + BN + ReLU6, 1x1 conv + BN (no skip: C changes).

    Args:
        in_channels: C_in.
        out_channels: C_out.
    """

    # (conv, BN) pairs applied as bn(conv(x)) in forward, for BN folding (ltnet.model.optimize).
    conv_bn_pairs: ClassVar[tuple[tuple[str, str], ...]] = (("conv_dw", "bn1"), ("conv_pw", "bn2"))

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv_dw = nn.Conv2d(in_channels, in_channels, 3, 1, 1, groups=in_channels, bias=False)
        self.bn1 = nn.BatchNorm2d(in_channels)
        self.conv_pw = nn.Conv2d(in_channels, out_channels, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.has_skip = in_channels == out_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C_in, H, W) -> (B, C_out, H, W)."""
        out = self.bn2(self.conv_pw(F.relu6(self.bn1(self.conv_dw(x)))))
        return out + x if self.has_skip else out


class InvertedResidual(nn.Module):
    """MobileNetV2 block: 1x1 expand + BN + ReLU6, 3x3 depthwise + BN + ReLU6, 1x1 project + BN.

    The input is added back when stride is 1 and the channel count is kept.

    Args:
        in_channels: C_in.
        out_channels: C_out.
        stride: depthwise stride (1 or 2).
        expansion: hidden channels = expansion * C_in.
    """

    conv_bn_pairs: ClassVar[tuple[tuple[str, str], ...]] = (
        ("conv_pw", "bn1"),
        ("conv_dw", "bn2"),
        ("conv_pwl", "bn3"),
    )

    def __init__(self, in_channels: int, out_channels: int, stride: int, expansion: int) -> None:
        super().__init__()
        hidden = in_channels * expansion
        self.conv_pw = nn.Conv2d(in_channels, hidden, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(hidden)
        self.conv_dw = nn.Conv2d(hidden, hidden, 3, stride, 1, groups=hidden, bias=False)
        self.bn2 = nn.BatchNorm2d(hidden)
        self.conv_pwl = nn.Conv2d(hidden, out_channels, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(out_channels)
        self.has_skip = stride == 1 and in_channels == out_channels

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C_in, H, W) -> (B, C_out, H / stride, W / stride)."""
        out = F.relu6(self.bn1(self.conv_pw(x)))
        out = F.relu6(self.bn2(self.conv_dw(out)))
        out = self.bn3(self.conv_pwl(out))
        return out + x if self.has_skip else out


def _stage(in_channels: int, expansion: int, out_channels: int, repeats: int, stride: int) -> nn.Sequential:
    blocks = []
    for i in range(repeats):
        block_in = in_channels if i == 0 else out_channels
        block_stride = stride if i == 0 else 1
        if expansion == 1:
            blocks.append(DepthwiseSeparable(block_in, out_channels))
        else:
            blocks.append(InvertedResidual(block_in, out_channels, block_stride, expansion))
    return nn.Sequential(*blocks)


class MobileNetV2Backbone(nn.Module):
    """MobileNetV2 1.0 up to stage 5, returning the 1/4, 1/8, 1/16 and 1/32 features.

    Parameter names follow timm's ``mobilenetv2_100`` (``conv_stem``, ``bn1``) with its stages
    grouped as ``block0`` .. ``block4`` (see :data:`BLOCK_STAGES`): ``blockK.S.R`` is repeat R of
    the S-th stage of block K.
    """

    conv_bn_pairs: ClassVar[tuple[tuple[str, str], ...]] = (("conv_stem", "bn1"),)

    def __init__(self, blocks: int = len(BLOCK_STAGES)) -> None:
        super().__init__()
        if not 1 <= blocks <= len(BLOCK_STAGES):
            raise ValueError(f"MobileNetV2Backbone: blocks must be in [1, {len(BLOCK_STAGES)}], got {blocks}")
        self.blocks = blocks
        self.conv_stem = nn.Conv2d(3, STEM_CHANNELS, 3, 2, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(STEM_CHANNELS)
        channels = STEM_CHANNELS
        for index, stage_ids in enumerate(BLOCK_STAGES[:blocks]):
            stages = []
            for s in stage_ids:
                expansion, out_channels, repeats, stride = STAGES[s]
                stages.append(_stage(channels, expansion, out_channels, repeats, stride))
                channels = out_channels
            setattr(self, f"block{index}", nn.Sequential(*stages))

    def levels(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Image (B, 3, H, W) -> the outputs of block0 .. block{blocks - 1}: (B, 16, H/2, W/2),
        (B, 24, H/4, W/4), (B, 32, H/8, W/8), (B, 96, H/16, W/16), (B, 160, H/32, W/32)."""
        x = F.relu6(self.bn1(self.conv_stem(x)))
        out = []
        for index in range(self.blocks):
            x = getattr(self, f"block{index}")(x)
            out.append(x)
        return out

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        """Image (B, 3, H, W) -> :meth:`levels` without the 1/2 one: [(B, 24, H/4, W/4),
        (B, 32, H/8, W/8), (B, 96, H/16, W/16), (B, 160, H/32, W/32)] for the whole backbone."""
        return self.levels(x)[1:]


class LTNetFeature(MobileNetV2Backbone):
    """The published ``feature`` module: the backbone plus an unused ``deconv32_16``.

    The published checkpoints hold ``feature.deconv32_16`` (578,112 parameters) although its
    forward never calls it (the decoder ``feature_up`` has its own). It is kept so that those
    checkpoints load without dropping keys and the parameter count matches; it gets no gradient.
    """

    def __init__(self) -> None:
        super().__init__()
        self.deconv32_16 = Conv2x(FEATURE_CHANNELS[4], FEATURE_CHANNELS[3])


class FeatureUp(nn.Module):
    """Decoder 1/32 -> 1/16 -> 1/8 -> 1/4: transposed conv, concat with the backbone feature, 3x3 conv.

    Channels: 1/16 = 96 + 96 = 192, 1/8 = 32 + 32 = 64, 1/4 = 24 + 24 = 48, then a 3x3 BasicConv.
    """

    def __init__(self) -> None:
        super().__init__()
        c2, c4, c8, c16, c32 = FEATURE_CHANNELS
        self.deconv32_16 = Conv2x(c32, c16)
        self.deconv16_8 = Conv2x(2 * c16, c8)
        self.deconv8_4 = Conv2x(2 * c8, c4)
        self.conv4 = BasicConv(2 * c4, 2 * c4, 3, 1, 1)

    def forward(self, features: list[torch.Tensor]) -> list[torch.Tensor]:
        """Backbone features [x4, x8, x16, x32] -> [(B, 48, H/4, W/4), (B, 64, H/8, W/8),
        (B, 192, H/16, W/16), (B, 160, H/32, W/32)] (the 1/32 input passes through)."""
        x4, x8, x16, x32 = features
        x16 = self.deconv32_16(x32, x16)
        x8 = self.deconv16_8(x16, x8)
        x4 = self.conv4(self.deconv8_4(x8, x4))
        return [x4, x8, x16, x32]


# Torchvision's layout: features.0 = stem (0.0 conv, 0.1 BN); features.1 = stage 0 block
# (conv.0.0 depthwise, conv.0.1 BN, conv.1 pointwise, conv.2 BN); features.i >= 2 = inverted
# residuals (conv.0.0 expand, conv.0.1 BN, conv.1.0 depthwise, conv.1.1 BN, conv.2 project, conv.3 BN).
_TV_STEM = {"features.0.0": "conv_stem", "features.0.1": "bn1"}
_TV_STAGE0 = {"conv.0.0": "conv_dw", "conv.0.1": "bn1", "conv.1": "conv_pw", "conv.2": "bn2"}
_TV_INVERTED = {
    "conv.0.0": "conv_pw",
    "conv.0.1": "bn1",
    "conv.1.0": "conv_dw",
    "conv.1.1": "bn2",
    "conv.2": "conv_pwl",
    "conv.3": "bn3",
}


def _torchvision_module_map() -> dict[str, str]:
    """torchvision module prefix -> backbone module prefix, for every module the backbone has."""
    mapping = dict(_TV_STEM)
    feature_index = 1  # features.0 is the stem
    for block, stage_ids in enumerate(BLOCK_STAGES):
        for stage_pos, s in enumerate(stage_ids):
            repeats = STAGES[s][2]
            for r in range(repeats):
                table = _TV_STAGE0 if s == 0 else _TV_INVERTED
                for tv_name, our_name in table.items():
                    mapping[f"features.{feature_index}.{tv_name}"] = f"block{block}.{stage_pos}.{r}.{our_name}"
                feature_index += 1
    return mapping


def imagenet_state_dict_to_backbone(
    torchvision_state_dict: Mapping[str, torch.Tensor],
) -> tuple[dict[str, torch.Tensor], list[str]]:
    """Rename torchvision MobileNetV2 keys to :class:`MobileNetV2Backbone` keys.

    Args:
        torchvision_state_dict: torchvision's ``mobilenet_v2`` state_dict (e.g. the ImageNet file
            ``mobilenet_v2-b0353104.pth``).

    Returns:
        (state_dict, unused): the renamed tensors, and the torchvision keys LTNet does not use
        (stage 6, the 1280-channel head and the classifier).
    """
    modules = _torchvision_module_map()
    renamed: dict[str, torch.Tensor] = {}
    unused: list[str] = []
    for key, value in torchvision_state_dict.items():
        prefix, _, param = key.rpartition(".")
        if prefix in modules:
            renamed[f"{modules[prefix]}.{param}"] = value
        else:
            unused.append(key)
    return renamed, unused


def load_imagenet_weights(
    backbone: MobileNetV2Backbone, source: str | os.PathLike | Mapping[str, torch.Tensor]
) -> list[str]:
    """Initialise a backbone from torchvision's ImageNet MobileNetV2 weights.

    Every backbone tensor must be provided (``feature.deconv32_16`` of :class:`LTNetFeature` is not
    part of MobileNetV2 and keeps its initialisation).

    Args:
        backbone: the module to fill in place.
        source: a path to the torchvision file or its state_dict.

    Returns:
        The torchvision keys that were not used (stage 6, head, classifier).

    Raises:
        KeyError: a backbone tensor has no counterpart in ``source``, or shapes differ.
    """
    if isinstance(source, (str, os.PathLike)):
        source = load_file(source, "load_imagenet_weights")
    renamed, unused = imagenet_state_dict_to_backbone(source)
    own = {k: v for k, v in backbone.state_dict().items() if not k.startswith("deconv32_16.")}
    missing = sorted(set(own) - set(renamed))
    if missing:
        raise KeyError(f"load_imagenet_weights: no ImageNet tensor for {len(missing)} keys, e.g. {missing[:3]}")
    for key, value in renamed.items():
        if key not in own or own[key].shape != value.shape:
            raise KeyError(
                f"load_imagenet_weights: {key} expected {tuple(own[key].shape) if key in own else 'no such key'}, "
                f"got {tuple(value.shape)}"
            )
    backbone.load_state_dict(renamed, strict=False)
    return unused


def make_image_stem(in_channels: int, out_channels: int) -> nn.Sequential:
    """A stride-2 image stem level: 3x3 s2 BasicConv, 3x3 conv, BN, ReLU.

    LTNet stacks two (``stem_2``: 3 -> 32 at 1/2, ``stem_4``: 32 -> 48 at 1/4); the 1/4 output is
    concatenated to the decoded features and the 1/2 output guides the superpixel upsampling.
    """
    return nn.Sequential(
        BasicConv(in_channels, out_channels, 3, 2, 1),
        nn.Conv2d(out_channels, out_channels, 3, 1, 1, bias=False),
        nn.BatchNorm2d(out_channels),
        nn.ReLU(),
    )
