"""``FastLTNet``: the real-time member of the LTNet family (``StereoMatcher(model="fast")``).

What it keeps of LTNet: the MobileNetV2 features (its first three blocks, down to 1/8, with the
default model's weights as the starting point), the cosine correlation and the Geometry Target
Volume at 1/4 resolution (the native operators ``correlation_volumes`` and
``geometry_target_volume``), top-k soft-argmin regression (``topk_soft_argmin``) and
superpixel-style upsampling of the 1/4 disparity. What it drops, because it is where the
default model's time goes on a CPU (docs/realtime.md): the 1/16 and 1/32 backbone stages and
their decoder, the 3-D hourglass (replaced by a 2-D hourglass over the volume with its
disparities as channels, as LightStereo and MobileStereoNet-2D do), the left-right refinement and
the full-resolution StereoDRNet refinement (replaced by upsampling weights predicted at 1/4 from
the features, the 1/2 MobileNetV2 map and the image, folded into channels by pixel-unshuffle,
and optionally a narrow residual refinement at 1/2 resolution, :class:`HalfResolutionRefinement`).

Shape letters: B batch, C channels, D disparity bins (max_disp / 4), H x W image,
h x w = H/4 x W/4.
"""

from __future__ import annotations

import os
from typing import Any

import torch
import torch.nn as nn
import torch.nn.functional as F

from .._version import __version__
from . import checkpoint as _ckpt
from .backbone import FEATURE_CHANNELS, MobileNetV2Backbone
from .constants import COST_SCALE, DEFAULT_MAX_DISP, DISP_MULTIPLE, TOP_K
from .inputs import OperatorChoice, check_pair, peak_mass
from .layers import BasicConv, leaky_relu
from .upsampling import NEIGHBOURS, context_upsample_from_logits

__all__ = [
    "FastLTNet",
    "PlainFeatures",
    "StackedInputConv",
    "CONTEXT_CHANNELS",
    "HOURGLASS_CHANNELS",
    "HalfResolutionRefinement",
    "warp_from_right",
    "narrow_range",
    "FEATURES",
    "FAST_MODEL",
    "FAST_OUTPUT_NAMES",
    "FAST_LOSS_WEIGHTS",
    "FAST_LOSS_TARGETS",
]

# The name a checkpoint's metadata gives this network ("model": "fast").
FAST_MODEL = "fast"
# The feature extractors: "mobilenet", MobileNetV2 blocks 0-2 (1/2 16 ch, 1/4 24, 1/8 32; the
# default model's layout, so its weights are the start), decoded by a 3x3 convolution; "plain",
# five 3x3 convolutions (1/2 16 ch, 1/4 32, 1/8 48), decoded by a 1x1 one: 2.3x less time for
# the whole network at 320x640 on a 2-core AVX2 EPYC (docs/realtime.md), trained from scratch.
FEATURES = ("mobilenet", "plain")
BACKBONE_BLOCKS = 3
PLAIN_CHANNELS = (16, 32, 48)
FEATURE_CHANNELS_4 = 32  # the decoded 1/4 feature
MATCH_CHANNELS = 32  # the matching descriptor fed to the correlation
TARGET_CHANNELS = 4  # GTV channels: target features per disparity
# The 2-D hourglass over the volume: channels at 1/4, 1/8, 1/16 (the default; ``hourglass_channels``
# sets others). Its 1/4 width is the bottleneck every bin's cost passes: at 48 bins (192 px) through
# 32 channels the cost's winner was right (within a bin) for 78 % of textured pixels below 64 px
# and 19 % beyond 128, where the raw correlation's was right for 46 % (docs/realtime.md).
HOURGLASS_CHANNELS = (32, 48, 64)
# Context levels below 1/16 (``context=1``: 1/32, ``2``: 1/32 and 1/64): the receptive field of
# three levels is about 130 px, less than a near textureless surface (the SceneFlow frame's box
# face, 600 px wide, came out at disparity 0); at 1/32 and 1/64 they cost under 1 % of the FLOPs.
CONTEXT_CHANNELS = (96, 128)
GUIDE_CHANNELS = 32  # the upsampling-weight head
# The half-resolution refinement (``refine_channels``): 3x3 layers at these dilations after its
# 1x1 input layer, a receptive field of 15 half-resolution pixels (30 px of the image).
REFINE_DILATIONS = (1, 2, 4)
# Train-mode outputs, their loss weights and the ground truth each is compared with (see
# ltnet.losses.LTNetLoss): the final disparity, both views' 1/4 top-k disparities x4, and
# both views' soft-argmin over all bins x4. Top-k passes gradient to two bins only, which from a
# random start cannot raise the right bin; the full soft-argmin reaches every bin (docs/realtime.md).
FAST_OUTPUT_NAMES = ("final", "left_low", "right_low", "left_soft", "right_soft")
FAST_LOSS_WEIGHTS = (1.0, 0.3, 0.3, 0.5, 0.5)
FAST_LOSS_TARGETS = ("left_full", "left_low", "right_low", "left_low", "right_low")


def _conv(in_channels: int, out_channels: int, kernel: int = 3, stride: int = 1) -> BasicConv:
    return BasicConv(in_channels, out_channels, kernel, stride, kernel // 2)


class StackedInputConv(nn.Module):
    """A 1x1 BasicConv (conv, BN, LeakyReLU) over the channel concatenation of several inputs,
    computed as one matrix product per input without building the concatenation.

    The cost volume arrives channels-first from the operators and the features channels-last
    from oneDNN: concatenating them and handing the result to a convolution made two copies of
    the widest tensor of the network (272 channels at 1/4), 26 of the 86 ms of a 320x640 forward
    on a 2-core AVX2 EPYC. Each input is read here in its own layout (a transposed operand costs
    BLAS nothing) and the output is written channels-last. Same parameters as a BasicConv, so
    ``optimize_for_inference`` folds the BatchNorm into ``conv`` as usual.

    Args:
        in_channels: the channels of all inputs together.
        out_channels: C_out.
    """

    conv_bn_pairs = (("conv", "bn"),)

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, 1, bias=False)
        self.bn = nn.BatchNorm2d(out_channels)

    def forward(self, *parts: torch.Tensor) -> torch.Tensor:
        """(B, C_i, h, w) each, channels summing to ``in_channels`` -> (B, C_out, h, w) channels-last."""
        B, _, h, w = parts[0].shape
        weight = self.conv.weight.reshape(self.conv.out_channels, self.conv.in_channels)
        out = None
        start = 0
        for part in parts:
            channels = part.shape[1]
            if part.is_contiguous(memory_format=torch.channels_last) and not part.is_contiguous():
                rows = part.permute(0, 2, 3, 1).reshape(B, h * w, channels)  # (B, hw, C) as stored
            else:
                rows = part.reshape(B, channels, h * w).transpose(1, 2)  # a transposed view
            term = torch.matmul(rows, weight[:, start : start + channels].t().to(rows.dtype))
            out = term if out is None else out + term
            start += channels
        if start != self.conv.in_channels:
            raise ValueError(f"StackedInputConv: the inputs have {start} channels, expected {self.conv.in_channels}")
        if self.conv.bias is not None:  # the folded BatchNorm
            out = out + self.conv.bias.to(out.dtype)
        out = out.reshape(B, h, w, -1).permute(0, 3, 1, 2)  # channels-last (B, C_out, h, w)
        return leaky_relu(self.bn(out))


class PlainFeatures(nn.Module):
    """Five 3x3 BasicConvs: 3 -> 16 at 1/2, 32 at 1/4 (two), 48 at 1/8 (two); :meth:`levels` gives
    the three maps like :meth:`MobileNetV2Backbone.levels` does."""

    def __init__(self) -> None:
        super().__init__()
        c2, c4, c8 = PLAIN_CHANNELS
        self.level2 = _conv(3, c2, stride=2)
        self.level4 = nn.Sequential(_conv(c2, c4, stride=2), _conv(c4, c4))
        self.level8 = nn.Sequential(_conv(c4, c8, stride=2), _conv(c8, c8))

    def levels(self, image: torch.Tensor) -> list[torch.Tensor]:
        """(B, 3, H, W) -> [(B, 16, H/2, W/2), (B, 32, H/4, W/4), (B, 48, H/8, W/8)]."""
        x2 = self.level2(image)
        x4 = self.level4(x2)
        return [x2, x4, self.level8(x4)]


def warp_from_right(features: torch.Tensor, disp: torch.Tensor) -> torch.Tensor:
    """Backward warp: the right view's ``features`` (B, C, h, w) sampled at x - ``disp`` (B, 1, h,
    w; pixels of this resolution), linearly along the row, clamped to the border columns.

    Two gathers along the row and one ``lerp`` instead of ``grid_sample`` (5.5 ms at 160x320 x 16
    channels on 2 cores: a horizontal shift needs no vertical interpolation), done on the
    features as they are stored: channels-last ones are gathered as (B, h, w, C) rows without a
    copy, and the result keeps their layout."""
    B, C, h, w = features.shape
    columns = torch.arange(w, dtype=disp.dtype, device=disp.device).view(1, 1, 1, w)
    x = (columns - disp).clamp(0, w - 1)
    x0 = x.floor()
    frac = (x - x0).to(features.dtype)
    x0 = x0.long()
    x1 = (x0 + 1).clamp(max=w - 1)
    if features.is_contiguous(memory_format=torch.channels_last) and not features.is_contiguous():
        rows = features.permute(0, 2, 3, 1)  # (B, h, w, C), contiguous
        index0, index1 = (i.permute(0, 2, 3, 1).expand(B, h, w, C) for i in (x0, x1))
        warped = torch.lerp(rows.gather(2, index0), rows.gather(2, index1), frac.permute(0, 2, 3, 1))
        return warped.permute(0, 3, 1, 2)
    features = features.contiguous()
    warped = torch.lerp(features.gather(3, x0.expand(B, C, h, w)), features.gather(3, x1.expand(B, C, h, w)), frac)
    return warped


class HalfResolutionRefinement(nn.Module):
    """A residual on the upsampled disparity, computed at 1/2 resolution from the left view's
    1/2 feature map and the right one's warped by the disparity; the residual is upsampled
    bilinearly and added.

    The fast model's upsampled disparity was right within 1 px for only 53-61 % of the interior
    pixels of Motorcycle and Teddy (the default model: 76-88 %; docs/realtime.md): errors of
    1-3 px, what a check of the match at a finer scale corrects. At 1/2 resolution it costs a
    quarter of a full-resolution one: alone, at 320x640 on 2 AVX2 cores, 6.2 ms 8 channels wide,
    17.5 ms 16 wide (the warp of 16 channels alone 4.3 ms). The output convolution starts at
    zero, so a network gaining the refinement (``--init-weights`` a checkpoint without it)
    starts with the checkpoint's disparities.

    Args:
        feature_channels: C of each view's 1/2 map.
        channels: the refinement's width.
    """

    def __init__(self, feature_channels: int, channels: int) -> None:
        super().__init__()
        # A 1x1 BasicConv over (left, warped right); run as its two halves (:meth:`_stem`).
        self.stem = BasicConv(2 * feature_channels, channels, 1)
        self.layers = nn.Sequential(
            *(BasicConv(channels, channels, 3, 1, dilation, dilation=dilation) for dilation in REFINE_DILATIONS)
        )
        self.residual = nn.Conv2d(channels, 1, 3, 1, 1)
        nn.init.zeros_(self.residual.weight)
        nn.init.zeros_(self.residual.bias)

    def _stem(self, left: torch.Tensor, right: torch.Tensor, half: torch.Tensor) -> torch.Tensor:
        """The stem over (left, right warped by ``half``). The warp is linear and the same for
        every channel, so it commutes with the 1x1 convolution: the right view is projected to
        the stem's channels first and the projection warped (fewer channels to gather when the
        stem is narrower than the features)."""
        # The convolution itself, also inside optimize_for_inference's FusedConv (BatchNorm folded).
        conv = getattr(self.stem.conv, "conv", self.stem.conv)
        weight = conv.weight
        channels = left.shape[1]
        projected = F.conv2d(right.to(weight.dtype), weight[:, channels:])
        out = F.conv2d(left.to(weight.dtype), weight[:, :channels], conv.bias)
        out = out + warp_from_right(projected, half.to(weight.dtype))
        return leaky_relu(self.stem.bn(out))

    def forward(self, disp: torch.Tensor, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        """disp (B, 1, H, W) pixels, left / right (B, C, H/2, W/2) -> refined (B, 1, H, W) pixels, >= 0."""
        # The refinement corrects the disparity it is given; its own gradient does not reach
        # that disparity through the warp, which the 1/4 losses train.
        half = F.avg_pool2d(disp.detach(), 2) / 2
        x = self.layers(self._stem(left, right, half))
        residual = F.interpolate(self.residual(x), size=disp.shape[-2:], mode="bilinear", align_corners=False)
        return (disp + 2 * residual.to(disp.dtype)).clamp_min(0)


class VolumeHourglass(nn.Module):
    """2-D hourglass over a cost volume whose disparities are channels: 1/4 -> 1/8 -> 1/16 (and
    with ``context`` on to 1/32, 1/64) and back, skip connections added, then a 3x3 convolution to
    D cost channels (higher = more likely).

    Args:
        in_channels: channels of the stacked volume and guide features.
        num_bins: D, the cost channels out.
        context: context levels below 1/16, 0 to ``len(CONTEXT_CHANNELS)``.
        channels: the channels at 1/4, 1/8, 1/16.
    """

    def __init__(
        self, in_channels: int, num_bins: int, context: int = 0, channels: tuple[int, int, int] = HOURGLASS_CHANNELS
    ) -> None:
        super().__init__()
        c4, c8, c16 = channels
        self.stem = nn.Sequential(StackedInputConv(in_channels, c4), _conv(c4, c4))
        self.down8 = nn.Sequential(_conv(c4, c8, stride=2), _conv(c8, c8))
        self.down16 = nn.Sequential(_conv(c8, c16, stride=2), _conv(c16, c16))
        self.up8 = _conv(c16, c8, 1)
        self.fuse8 = _conv(c8, c8)
        self.up4 = _conv(c8, c4, 1)
        self.fuse4 = _conv(c4, c4)
        self.cost = nn.Conv2d(c4, num_bins, 3, 1, 1)
        channels = (c16,) + CONTEXT_CHANNELS[:context]
        self.context_down = nn.ModuleList(
            nn.Sequential(_conv(a, b, stride=2), _conv(b, b)) for a, b in zip(channels, channels[1:])
        )
        # Back up, level by level: a 1x1 BasicConv and a 3x3 fusion above each level but the last,
        # and into 1/16 a plain 1x1 convolution that starts at zero, so that a network with context
        # starts as the one without it (``--init-weights`` a checkpoint without context).
        self.context_up = nn.ModuleList(_conv(b, a, 1) for a, b in zip(channels[1:-1], channels[2:]))
        self.context_fuse = nn.ModuleList(_conv(a, a) for a in channels[1:-1])
        self.context_out = nn.Conv2d(channels[1], c16, 1) if context else None
        if self.context_out is not None:
            nn.init.zeros_(self.context_out.weight)
            nn.init.zeros_(self.context_out.bias)

    def _context(self, x16: torch.Tensor) -> torch.Tensor:
        """x16 plus what the coarser levels add (x16 itself without context levels)."""
        if self.context_out is None:
            return x16
        levels = [x16]
        for down in self.context_down:
            levels.append(down(levels[-1]))
        y = levels[-1]
        for level in range(len(levels) - 2, 0, -1):
            up = F.interpolate(
                self.context_up[level - 1](y), size=levels[level].shape[-2:], mode="bilinear", align_corners=False
            )
            y = self.context_fuse[level - 1](levels[level] + up)
        return x16 + F.interpolate(self.context_out(y), size=x16.shape[-2:], mode="bilinear", align_corners=False)

    def forward(self, *volume: torch.Tensor) -> torch.Tensor:
        """The parts of the stacked volume, (B, C_i, h, w) each, C_in in all -> (B, D, h, w)."""
        x4 = self.stem[1](self.stem[0](*volume))
        x8 = self.down8(x4)
        x16 = self._context(self.down16(x8))
        # 1x1 convolutions at the coarse level, then bilinear upsampling: a quarter of the
        # multiply-adds of a transposed convolution, and no checkerboard.
        up = F.interpolate(self.up8(x16), size=x8.shape[-2:], mode="bilinear", align_corners=False)
        x8 = self.fuse8(x8 + up)
        up = F.interpolate(self.up4(x8), size=x4.shape[-2:], mode="bilinear", align_corners=False)
        x4 = self.fuse4(x4 + up)
        return self.cost(x4)


class FastLTNet(OperatorChoice, nn.Module):
    """The real-time LTNet: about 3 GFLOP at 320x640 / 64 against the default model's 77.6.

    Args:
        max_disp: D_max in full-resolution pixels, a positive multiple of 32 (D = max_disp / 4
            bins at 1/4 resolution; the cost head has D outputs, so unlike :class:`LTNet` the
            weights depend on it: a checkpoint loads only at the max_disp it was trained with,
            and :func:`ltnet.model.loading.load_model` runs it there and clips). Default: 192.
        reference_ops: call the plain-torch operators (``ltnet.ops.reference``) instead of the
            native kernels. Default: False.
        features: the feature extractor, one of :data:`FEATURES`: "mobilenet" (the shipped
            weights) or "plain" (faster, docs/realtime.md). Default: "mobilenet".
        context: hourglass levels below 1/16 (:data:`CONTEXT_CHANNELS`), 0, 1 or 2: a receptive
            field for near textureless surfaces. Default: 0.
        hourglass_channels: the hourglass's channels at 1/4, 1/8, 1/16. Default:
            :data:`HOURGLASS_CHANNELS`.
        refine_channels: width of the :class:`HalfResolutionRefinement` after the upsampling,
            0 for none. Default: 0.

    Eval-mode ``forward`` returns the (B, 1, H, W) disparity; :meth:`forward_views` adds the
    1/4 disparities of both views and the peak mass (the same keys as :class:`LTNet`'s, so
    confidence and test-time adaptation work unchanged). Train-mode ``forward`` returns
    [final (B, H, W), left and right 1/4 top-k disparities, left and right 1/4 soft-argmin
    disparities (each (B, h, w))] in full-resolution pixels (:data:`FAST_OUTPUT_NAMES`).

    Example:
        >>> model = FastLTNet(max_disp=64, reference_ops=True).eval()
        >>> left = right = torch.randn(1, 3, 64, 128)
        >>> model(left, right).shape
        torch.Size([1, 1, 64, 128])
    """

    model_name = FAST_MODEL
    output_names = FAST_OUTPUT_NAMES
    loss_weights = FAST_LOSS_WEIGHTS
    loss_targets = FAST_LOSS_TARGETS

    def __init__(
        self,
        max_disp: int = DEFAULT_MAX_DISP,
        reference_ops: bool = False,
        features: str = FEATURES[0],
        context: int = 0,
        hourglass_channels: tuple[int, int, int] = HOURGLASS_CHANNELS,
        refine_channels: int = 0,
    ) -> None:
        super().__init__()
        if not isinstance(max_disp, int) or max_disp < DISP_MULTIPLE or max_disp % DISP_MULTIPLE:
            raise ValueError(f"FastLTNet: max_disp must be a positive multiple of {DISP_MULTIPLE}, got {max_disp!r}")
        if features not in FEATURES:
            raise ValueError(f"FastLTNet: features must be one of {FEATURES}, got {features!r}")
        if not isinstance(context, int) or isinstance(context, bool) or not 0 <= context <= len(CONTEXT_CHANNELS):
            raise ValueError(f"FastLTNet: context must be an int from 0 to {len(CONTEXT_CHANNELS)}, got {context!r}")
        hourglass_channels = tuple(hourglass_channels)
        if len(hourglass_channels) != 3 or not all(
            isinstance(c, int) and not isinstance(c, bool) and c > 0 for c in hourglass_channels
        ):
            raise ValueError(
                f"FastLTNet: hourglass_channels must be 3 positive ints (1/4, 1/8, 1/16), got {hourglass_channels!r}"
            )
        if not isinstance(refine_channels, int) or isinstance(refine_channels, bool) or refine_channels < 0:
            raise ValueError(f"FastLTNet: refine_channels must be an int >= 0, got {refine_channels!r}")
        self.max_disp = max_disp
        self.features = features
        self.refine_channels = refine_channels
        self.context = context
        self.hourglass_channels = hourglass_channels
        self.reference_ops = reference_ops
        if features == "mobilenet":
            c2, c4, c8 = FEATURE_CHANNELS[:BACKBONE_BLOCKS]
            # Named as in LTNet, so the default model's backbone weights load into it.
            self.feature = MobileNetV2Backbone(blocks=BACKBONE_BLOCKS)
            self.decode = _conv(c4 + c8, FEATURE_CHANNELS_4)
        else:
            c2, c4, c8 = PLAIN_CHANNELS
            self.feature = PlainFeatures()
            self.decode = StackedInputConv(c4 + c8, FEATURE_CHANNELS_4)
        self.match = nn.Conv2d(FEATURE_CHANNELS_4, MATCH_CHANNELS, 1)
        self.target = nn.Conv2d(FEATURE_CHANNELS_4, TARGET_CHANNELS, 1, bias=False)
        volume_channels = self.num_bins * (1 + TARGET_CHANNELS) + FEATURE_CHANNELS_4
        self.hourglass = VolumeHourglass(volume_channels, self.num_bins, context, hourglass_channels)
        # Upsampling weights: 1/4 feature + 1/2 map (unshuffled by 2) + image (unshuffled by 4) +
        # the 1/4 disparity -> 9 weights for each of the 4x4 full-resolution pixels.
        guide_in = FEATURE_CHANNELS_4 + 4 * c2 + COST_SCALE * COST_SCALE * 3 + 1
        self.guide = nn.Sequential(StackedInputConv(guide_in, GUIDE_CHANNELS), _conv(GUIDE_CHANNELS, GUIDE_CHANNELS))
        self.upsample_weights = nn.Conv2d(GUIDE_CHANNELS, NEIGHBOURS * COST_SCALE * COST_SCALE, 1)
        self.refine = HalfResolutionRefinement(c2, refine_channels) if refine_channels else None

    # -- configuration -------------------------------------------------------------------------

    @property
    def num_bins(self) -> int:
        """D, the disparity bins of the 1/4 cost volume."""
        return self.max_disp // COST_SCALE

    # -- forward -------------------------------------------------------------------------------

    def _features(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Image -> (1/4 feature (B, 32, h, w), 1/2 MobileNetV2 map (B, 16, H/2, W/2))."""
        x2, x4, x8 = self.feature.levels(image)
        up = F.interpolate(x8, size=x4.shape[-2:], mode="bilinear", align_corners=False)
        if isinstance(self.decode, StackedInputConv):
            return self.decode(x4, up), x2
        return self.decode(torch.cat((x4, up), dim=1)), x2

    def _cost(self, corr: torch.Tensor, target: torch.Tensor, side: str, feature: torch.Tensor) -> torch.Tensor:
        """Correlation (B, 1, D, h, w), the other view's target features, the own feature -> cost (B, D, h, w)."""
        B, _, D, h, w = corr.shape
        # The correlation is the attention of every target channel: the GTV's A_corr without
        # its 3-D stem, which would cost more than the whole 2-D hourglass.
        attention = corr.expand(B, TARGET_CHANNELS, D, h, w)
        volume = self.ops.geometry_target_volume(attention, target, side)
        return self.hourglass(corr.reshape(B, D, h, w), volume.reshape(B, TARGET_CHANNELS * D, h, w), feature)

    def _regress(self, cost: torch.Tensor) -> torch.Tensor:
        # In float32: bfloat16 would round a disparity of 40 bins to a quarter bin.
        return self.ops.topk_soft_argmin(cost.float(), TOP_K)

    def _upsample(self, disp_low: torch.Tensor, feature: torch.Tensor, x2: torch.Tensor, image: torch.Tensor):
        """1/4 disparity (bins) -> full-resolution disparity (pixels), weights from the guides."""
        guide = self.guide[0](
            feature,
            F.pixel_unshuffle(x2, 2),
            F.pixel_unshuffle(image, COST_SCALE),
            disp_low.to(feature.dtype) / self.num_bins,
        )
        logits = self.upsample_weights(self.guide[1](guide))  # (B, 9 x 4 x 4, h, w)
        return context_upsample_from_logits(disp_low, logits) * COST_SCALE

    def _run(self, left: torch.Tensor, right: torch.Tensor, right_view: bool) -> dict[str, torch.Tensor]:
        check_pair("FastLTNet", left, right, self.max_disp)
        feature_left, x2_left = self._features(left)
        feature_right, x2_right = self._features(right)
        corr_left, corr_right = self.ops.correlation_volumes(
            self.match(feature_left), self.match(feature_right), self.num_bins
        )
        cost_left = self._cost(corr_left, self.target(feature_right), "left", feature_left)
        disp_left = self._regress(cost_left)
        disp = self._upsample(disp_left, feature_left, x2_left, left)
        if self.refine is not None:
            disp = self.refine(disp, x2_left, x2_right)
        out = {
            "disp": disp,
            "disp_left": disp_left,
            "cost_left": cost_left,
        }
        if right_view:
            cost_right = self._cost(corr_right, self.target(feature_left), "right", feature_right)
            out["disp_right"] = self._regress(cost_right)
            out["cost_right"] = cost_right
        return out

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor | list[torch.Tensor]:
        """Estimate the left view's disparity.

        Args:
            left: (B, 3, H, W) left image, RGB normalised with the ImageNet mean / std; H and W
                multiples of 32.
            right: (B, 3, H, W) right image, same normalisation.

        Returns:
            eval mode: (B, 1, H, W) disparity in pixels of the left view, >= 0.
            train mode: [final (B, H, W), left / right 1/4 top-k, left / right 1/4 soft-argmin
            (each (B, h, w))], pixels.
        """
        out = self._run(left, right, right_view=self.training)
        if not self.training:
            return out["disp"]
        return [
            out["disp"].squeeze(1),
            out["disp_left"].squeeze(1) * COST_SCALE,
            out["disp_right"].squeeze(1) * COST_SCALE,
            _soft_argmin(out["cost_left"]) * COST_SCALE,
            _soft_argmin(out["cost_right"]) * COST_SCALE,
        ]

    def forward_views(self, left: torch.Tensor, right: torch.Tensor) -> dict[str, torch.Tensor]:
        """The final left disparity with the 1/4 disparities of both views and the peak mass, in
        the keys of :meth:`LTNet.forward_views` (``disp_lrr_low`` is the left 1/4 disparity: this
        network has no left-right refinement). Costs one more hourglass pass than :meth:`forward`
        (the right view's)."""
        out = self._run(left, right, right_view=True)
        return {
            "disp": out["disp"],
            "disp_left_low": out["disp_left"] * COST_SCALE,
            "disp_lrr_low": out["disp_left"] * COST_SCALE,
            "disp_right_low": out["disp_right"] * COST_SCALE,
            "topk_mass": peak_mass(out["cost_left"]),
        }

    # -- checkpoints ---------------------------------------------------------------------------

    def metadata(self) -> dict[str, Any]:
        """What :func:`ltnet.model.loading.load_model` needs to rebuild this model."""
        return {
            "model": FAST_MODEL,
            "max_disp": self.max_disp,
            "features": self.features,
            "context": self.context,
            "hourglass_channels": list(self.hourglass_channels),
            "refine_channels": self.refine_channels,
            "ltnet_version": __version__,
        }

    def save(self, path: str | os.PathLike) -> None:
        """Write ``{"state_dict": ..., "metadata": ...}`` (see :mod:`ltnet.model.checkpoint`)."""
        _ckpt.write_checkpoint(path, self.state_dict(), self.metadata())


def narrow_range(state_dict: dict[str, torch.Tensor], max_disp: int) -> dict[str, torch.Tensor]:
    """A fast network's weights for a narrower search: the start of a network trained for
    ``max_disp`` from one trained for a wider range (``--init-weights`` does it).

    The cost head and the hourglass's first layer are the only tensors whose shape depends on
    the range: the head keeps its first D outputs, the first layer the columns of the first D
    correlation bins and of the first D bins of each target channel (the volume is stacked
    correlation (D), then target channel by channel (TARGET_CHANNELS x D), then the feature).
    The result computes what the wide network would with its volume zero beyond D.

    Args:
        state_dict: a FastLTNet's weights (any range of at least ``max_disp``).
        max_disp: the narrower range, px, a multiple of 32.

    Raises:
        ValueError: ``max_disp`` is wider than the weights' range.
    """
    head = state_dict["hourglass.cost.weight"]
    wide, narrow = head.shape[0], max_disp // COST_SCALE
    if narrow > wide:
        raise ValueError(f"narrow_range: the weights search {wide * COST_SCALE} px, cannot widen them to {max_disp}")
    first = state_dict["hourglass.stem.0.conv.weight"]  # (C_out, D + TARGET_CHANNELS x D + feature, 1, 1)
    columns = list(range(narrow))
    for channel in range(TARGET_CHANNELS):
        columns += range(wide + channel * wide, wide + channel * wide + narrow)
    columns += range(wide * (1 + TARGET_CHANNELS), first.shape[1])
    out = dict(state_dict)
    out["hourglass.stem.0.conv.weight"] = first[:, columns].clone()
    out["hourglass.cost.weight"] = head[:narrow].clone()
    out["hourglass.cost.bias"] = state_dict["hourglass.cost.bias"][:narrow].clone()
    return out


def _soft_argmin(cost: torch.Tensor) -> torch.Tensor:
    """(B, D, h, w) cost -> (B, h, w) expected bin under the softmax over all D bins."""
    probability = torch.softmax(cost.float(), dim=1)
    bins = torch.arange(cost.shape[1], dtype=probability.dtype, device=cost.device).view(1, -1, 1, 1)
    return (probability * bins).sum(dim=1)
