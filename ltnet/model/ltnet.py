"""The LTNet stereo network (Zhou et al.), laid out as the published implementation.

Submodules carry the published names, so a published state_dict loads 1:1
(:func:`ltnet.model.loading.load_published`). The four cost-volume operators are called through a namespace
chosen at construction: ``ltnet.ops`` (native kernels) or ``ltnet.ops.reference`` (plain torch).

Shape letters: B batch, C channels, D disparity bins, H x W image; h x w = H/4 x W/4.
"""

from __future__ import annotations

import os
from typing import Any

import torch
import torch.nn as nn

from .._version import __version__
from . import checkpoint as _ckpt
from .aggregation import HourglassFusion
from .backbone import UP_CHANNELS, FeatureUp, LTNetFeature, make_image_stem
from .constants import COST_SCALE, DEFAULT_MAX_DISP, DISP_MULTIPLE, SIZE_MULTIPLE, TOP_K, WARP_ROUNDINGS
from .cost_volume import (
    VOLUME_CHANNELS,
    geometry_target_volumes,
    make_corr_stem,
    make_matching_layers,
    make_target_layers,
    make_volume_agg,
)
from .inputs import OperatorChoice, check_pair, peak_mass
from .layers import UP_KERNEL, UP_PADDING, UP_STRIDE, BasicConv
from .refinement import LeftRightRefinement, StereoDRNetRefinement
from .upsampling import context_upsample, make_spx, make_spx_2, make_spx_4

__all__ = ["LTNet", "TOP_K", "SIZE_MULTIPLE", "DISP_MULTIPLE", "WARP_ROUNDINGS"]

# Channels of the image stems: 1/2 and 1/4.
STEM_2_CHANNELS, STEM_4_CHANNELS = 32, 48
# Channels of the 1/4 feature: decoded backbone (48) + image stem (48).
FEATURE_4_CHANNELS = UP_CHANNELS[0] + STEM_4_CHANNELS
# Channels of the hourglass volumes feeding the training heads: 1/8 and 1/16.
HEAD_8_CHANNELS, HEAD_16_CHANNELS = 2 * VOLUME_CHANNELS, 4 * VOLUME_CHANNELS


class LTNet(OperatorChoice, nn.Module):
    """LTNet: MobileNetV2 features, Geometry Target Volumes, shared hourglass, LRR, superpixel
    upsampling and StereoDRNet refinement.

    Args:
        max_disp: D_max in full-resolution pixels, a positive multiple of 32 (D = max_disp / 4
            bins at 1/4 resolution). Default: 192.
        warp_rounding: how the LRR's forward warp picks its target column: "nearest" (ours) or
            "floor" (the published code, use it to reproduce published checkpoints).
            Default: "nearest".
        reference_ops: call the plain-torch operators (``ltnet.ops.reference``) instead of the
            native kernels (``ltnet.ops``). Default: False.

    "floor" is discontinuous exactly where x + d is an integer, and a saturated top-2 soft-argmin
    gives integer disparities: a 1-ulp change (thread count, BLAS) can move a warp target and the
    output by pixels in a neighbourhood. "nearest" switches at half-integers, which such
    disparities do not hit; prefer it for new training.

    Eval-mode ``forward`` returns the (B, 1, H, W) disparity; :meth:`forward_views` adds the
    1/4-resolution disparities of both views. Train-mode ``forward`` returns the six
    predictions of the published model, with its shapes (no channel dimension), all in
    full-resolution pixels: [final (B, H, W), LRR x4 (B, h, w), left 1/8 head x4, left 1/16 head x4,
    right 1/8 head x4, right 1/16 head x4 (each (B, h, w))].

    Example:
        >>> model = LTNet(max_disp=64, reference_ops=True).eval()
        >>> left = right = torch.randn(1, 3, 64, 128)
        >>> model(left, right).shape
        torch.Size([1, 1, 64, 128])
    """

    def __init__(
        self, max_disp: int = DEFAULT_MAX_DISP, warp_rounding: str = "nearest", reference_ops: bool = False
    ) -> None:
        super().__init__()
        if not isinstance(max_disp, int) or max_disp < DISP_MULTIPLE or max_disp % DISP_MULTIPLE:
            raise ValueError(f"LTNet: max_disp must be a positive multiple of {DISP_MULTIPLE}, got {max_disp!r}")
        if warp_rounding not in WARP_ROUNDINGS:
            raise ValueError(f"LTNet: warp_rounding must be one of {WARP_ROUNDINGS}, got {warp_rounding!r}")
        self.max_disp = max_disp
        self.reference_ops = reference_ops  # imports the namespace: fails here, not at the first forward

        # Registration order = the published state_dict order.
        self.feature = LTNetFeature()
        self.feature_up = FeatureUp()
        self.stem_2 = make_image_stem(3, STEM_2_CHANNELS)
        self.stem_4 = make_image_stem(STEM_2_CHANNELS, STEM_4_CHANNELS)
        self.conv, self.desc = make_matching_layers(FEATURE_4_CHANNELS)
        self.corr_stem = make_corr_stem()
        self.semantic = make_target_layers(FEATURE_4_CHANNELS)
        self.agg = make_volume_agg()
        self.hourglass_fusion = HourglassFusion(VOLUME_CHANNELS, (UP_CHANNELS[1], UP_CHANNELS[2], UP_CHANNELS[3]))
        self.consis_refinement = LeftRightRefinement(warp_rounding)
        self.spx = make_spx()
        self.spx_2 = make_spx_2()
        self.spx_4 = make_spx_4(FEATURE_4_CHANNELS)
        self.refinement = StereoDRNetRefinement()
        # Training heads: transposed 3-D convs bring the 1/8 and 1/16 volumes to a 1/4 cost.
        up = dict(kernel_size=UP_KERNEL, stride=UP_STRIDE, padding=UP_PADDING, deconv=True, is_3d=True)
        # Both heads are linear (their BN modules exist in the checkpoints but are not applied).
        self.mid_8x = BasicConv(HEAD_8_CHANNELS, 1, bn=False, relu=False, **up)
        self.mid_16x = nn.Sequential(
            BasicConv(HEAD_16_CHANNELS, HEAD_8_CHANNELS, bn=False, relu=False, **up),
            nn.ConvTranspose3d(HEAD_8_CHANNELS, 1, UP_KERNEL, UP_STRIDE, UP_PADDING, bias=False),
        )

    # -- configuration -------------------------------------------------------------------------

    @property
    def warp_rounding(self) -> str:
        """The LRR forward-warp rounding, "nearest" or "floor"."""
        return self.consis_refinement.rounding

    @warp_rounding.setter
    def warp_rounding(self, value: str) -> None:
        if value not in WARP_ROUNDINGS:
            raise ValueError(f"LTNet: warp_rounding must be one of {WARP_ROUNDINGS}, got {value!r}")
        self.consis_refinement.rounding = value

    @property
    def num_bins(self) -> int:
        """D, the disparity bins of the 1/4 cost volume."""
        return self.max_disp // COST_SCALE

    # -- forward -------------------------------------------------------------------------------

    def _features(self, image: torch.Tensor) -> tuple[list[torch.Tensor], torch.Tensor]:
        """Image (B, 3, H, W) -> (decoded features [1/4 (96), 1/8 (64), 1/16 (192), 1/32 (160)],
        1/2 image stem (B, 32, H/2, W/2))."""
        features = self.feature_up(self.feature(image))
        stem_2 = self.stem_2(image)
        features[0] = torch.cat((features[0], self.stem_4(stem_2)), dim=1)
        return features, stem_2

    def _regress(self, cost: torch.Tensor) -> torch.Tensor:
        """Cost (B, 1, D, h, w) -> disparity (B, 1, h, w) in bins (1/4-scale pixels).

        Under bf16 autocast the cost arrives in bfloat16; the disparity is regressed in float32,
        since bfloat16's 8-bit mantissa would round a disparity of 40 bins to a quarter bin (1 px at
        full resolution), and every later stage adds to it.
        """
        cost = cost.squeeze(1)
        if cost.dtype == torch.bfloat16:
            cost = cost.float()
        return self.ops.topk_soft_argmin(cost, TOP_K)

    def _run(self, left: torch.Tensor, right: torch.Tensor, heads: bool) -> dict[str, Any]:
        """The body shared by :meth:`forward` and :meth:`forward_views`.

        Returns:
            dict: ``disp`` (B, 1, H, W) final left disparity, pixels; ``disp_left``,
            ``disp_right`` (B, 1, h, w) regressed 1/4 disparities and ``disp_lrr`` (B, 1, h, w)
            the LRR output, all in 1/4-scale pixels (bins); ``cost_left`` (B, 1, D, h, w) the
            left 1/4 cost; with ``heads``, ``heads`` the four training-head disparities
            (B, 1, h, w) in bins: left 1/8, left 1/16, right 1/8, right 1/16.
        """
        check_pair("LTNet", left, right, self.max_disp)
        ops = self.ops
        features_left, stem_2_left = self._features(left)
        features_right, _ = self._features(right)

        match_left = self.desc(self.conv(features_left[0]))
        match_right = self.desc(self.conv(features_right[0]))
        volume_left, volume_right = geometry_target_volumes(
            ops,
            match_left,
            match_right,
            self.semantic(features_left[0]),
            self.semantic(features_right[0]),
            self.num_bins,
            self.corr_stem,
            self.agg,
        )
        cost_left, volume_8_left, volume_16_left = self.hourglass_fusion(volume_left, features_left)
        cost_right, volume_8_right, volume_16_right = self.hourglass_fusion(volume_right, features_right)

        disp_left = self._regress(cost_left)
        disp_right = self._regress(cost_right)
        disp_lrr = self.consis_refinement(ops, disp_left, disp_right)

        spx = self.spx_2(self.spx_4(features_left[0]), stem_2_left)
        weights = torch.softmax(self.spx(spx), dim=1)
        disp_up = context_upsample(disp_lrr, weights) * COST_SCALE
        disp = self.refinement(disp_up, left, right)
        out: dict[str, Any] = {
            "disp": disp,
            "disp_left": disp_left,
            "disp_right": disp_right,
            "disp_lrr": disp_lrr,
            "cost_left": cost_left,
        }
        if heads:
            out["heads"] = [
                self._regress(self.mid_8x(volume_8_left)),
                self._regress(self.mid_16x(volume_16_left)),
                self._regress(self.mid_8x(volume_8_right)),
                self._regress(self.mid_16x(volume_16_right)),
            ]
        return out

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor | list[torch.Tensor]:
        """Estimate the left view's disparity.

        Args:
            left: (B, 3, H, W) left image, RGB normalised with the ImageNet mean / std; H and W
                multiples of 32.
            right: (B, 3, H, W) right image, same normalisation.

        Returns:
            eval mode: (B, 1, H, W) disparity in pixels of the left view, >= 0.
            train mode: [final (B, H, W), LRR (B, h, w), left 1/8, left 1/16, right 1/8,
            right 1/16 heads (each (B, h, w))], all in full-resolution pixels.
        """
        out = self._run(left, right, heads=self.training)
        if not self.training:
            return out["disp"]
        # The published training outputs carry no channel dimension.
        return [out["disp"].squeeze(1), out["disp_lrr"].squeeze(1) * COST_SCALE] + [
            h.squeeze(1) * COST_SCALE for h in out["heads"]
        ]

    def forward_views(self, left: torch.Tensor, right: torch.Tensor) -> dict[str, torch.Tensor]:
        """The final left disparity together with the 1/4-resolution disparities of both views.

        For self-supervised losses that need the right view's disparity too (test-time
        adaptation, :mod:`ltnet.adapt`). Runs the same computation as :meth:`forward`
        (``disp`` is bit-identical to its eval output) without the training heads, in either
        mode; in train mode BatchNorm updates its running statistics as usual.

        Args:
            left: (B, 3, H, W) left image, as for :meth:`forward`.
            right: (B, 3, H, W) right image, as for :meth:`forward`.

        Returns:
            dict of tensors, all disparities in full-resolution pixels of their own view, >= 0:

            - ``disp``: (B, 1, H, W) final left disparity (what eval-mode ``forward`` returns);
            - ``disp_left_low``: (B, 1, H/4, W/4) left disparity regressed from the 1/4 cost;
            - ``disp_lrr_low``: (B, 1, H/4, W/4) the same after the left-right refinement;
            - ``disp_right_low``: (B, 1, H/4, W/4) right view's disparity (a right pixel at x
              sees the point the left image shows at x + d);
            - ``topk_mass``: (B, 1, H/4, W/4) in [0, 1], the softmax probability of the left
              cost over all D bins that falls on the top-k bins the regression uses (a
              confidence cue: near 1 where the cost has one clear peak).
        """
        out = self._run(left, right, heads=False)
        return {
            "disp": out["disp"],
            "disp_left_low": out["disp_left"] * COST_SCALE,
            "disp_lrr_low": out["disp_lrr"] * COST_SCALE,
            "disp_right_low": out["disp_right"] * COST_SCALE,
            "topk_mass": peak_mass(out["cost_left"].squeeze(1)),
        }

    # -- checkpoints ---------------------------------------------------------------------------

    def metadata(self) -> dict[str, Any]:
        """What :func:`~ltnet.model.loading.load_saved` needs to rebuild this model: max_disp,
        warp_rounding, ltnet version."""
        return {"max_disp": self.max_disp, "warp_rounding": self.warp_rounding, "ltnet_version": __version__}

    def save(self, path: str | os.PathLike) -> None:
        """Write ``{"state_dict": ..., "metadata": ...}`` (see :mod:`ltnet.model.checkpoint`)."""
        _ckpt.write_checkpoint(path, self.state_dict(), self.metadata())
