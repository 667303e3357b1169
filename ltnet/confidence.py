"""A per-pixel confidence in [0, 1] for LTNet's disparity, from what the network already computes.

Two cues, both by-products of one forward pass (:meth:`ltnet.model.LTNet.forward_views`):

- **peak mass** (``topk_mass``): the softmax probability of the 1/4-resolution cost volume that
  falls on the top-k bins the disparity is regressed from. Near 1 where the cost has one clear
  peak; low where several disparities match about as well (textureless or repetitive regions).
- **left-right agreement**: LTNet regresses the right view's disparity too (for its left-right
  refinement). A left pixel at x with disparity d sees the point the right view shows at x - d;
  where the right view's disparity there disagrees with d, or x - d leaves the image, the pixel
  is likely occluded or mismatched (the classic left-right check of SGBM).

The confidence is the peak mass, smoothed at 1/4 resolution by a 3 x 3 binomial filter and
upsampled bilinearly to full resolution. The network's peak mass carries a period-2 pattern at
1/4 resolution (one cell in four darker, left by the hourglass's stride-2 up-convolutions),
which the upsampling alone showed as a grid of dots every 8 px in the confidence PNG; the
binomial filter removes exactly that period (its response there is 0) and keeps the map's
meaning: the sparsification AUC (mean EPE of the most confident 5-100 %) of the shipped weights
went from 0.731 to 0.718 px on Motorcycle and 0.529 to 0.508 on Teddy. ``python -m bench.confidence``
measured the cues: on Motorcycle, Teddy and the SceneFlow frame the peak mass alone ranks the
errors best; multiplying in the left-right agreement (at any scale from 2 to 16 px) made every
sparsification curve worse, so it stays a separate cue ("left_right", "product").

Shape letters: B batch, H x W full resolution, h x w = H/4 x W/4.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ltnet.model.layers import grid_sample_border

__all__ = ["LR_SCALE_PX", "CUES", "left_right_agreement", "confidence_from_views"]

# Pixels of left-right disagreement at which the agreement cue falls to 1/e: about the error
# scale of the 1/4-resolution right disparity upsampled (one bin = 4 px; bilinear halves it).
LR_SCALE_PX = 2.0
# The cues confidence_from_views can return; the first is the confidence.
CUES = ("peak_mass", "left_right", "product")
# The 1-D binomial kernel whose outer product smooths the 1/4-resolution peak mass.
BINOMIAL_3 = (0.25, 0.5, 0.25)


def _smooth_period_two(mass: torch.Tensor) -> torch.Tensor:
    """(B, 1, h, w) -> the same, filtered by the 3 x 3 binomial kernel (replicated borders): a
    pattern of period 2 along either axis becomes its mean, a constant stays itself."""
    kernel = torch.tensor(BINOMIAL_3, dtype=mass.dtype, device=mass.device)
    kernel = (kernel[:, None] * kernel[None, :]).view(1, 1, 3, 3)
    return F.conv2d(F.pad(mass, (1, 1, 1, 1), mode="replicate"), kernel)


def left_right_agreement(disp: torch.Tensor, disp_right: torch.Tensor, scale: float = LR_SCALE_PX) -> torch.Tensor:
    """``exp(-|d(x) - d_right(x - d(x))| / scale)`` per left pixel, 0 where ``x - d`` leaves the image.

    Args:
        disp: (B, 1, H, W) left disparity, pixels.
        disp_right: (B, 1, H, W) right disparity, pixels of the right view.
        scale: pixels of disagreement at which the agreement is 1/e, > 0.

    Returns:
        (B, 1, H, W) float32 in [0, 1].
    """
    if disp.dim() != 4 or disp.shape[1] != 1 or disp_right.shape != disp.shape:
        raise ValueError(
            f"left_right_agreement: disp and disp_right must both be (B, 1, H, W), got {tuple(disp.shape)} "
            f"and {tuple(disp_right.shape)}"
        )
    if not scale > 0:
        raise ValueError(f"left_right_agreement: scale must be > 0, got {scale}")
    disp, disp_right = disp.float(), disp_right.float()
    _, _, height, width = disp.shape
    columns = torch.arange(width, dtype=torch.float32, device=disp.device).view(1, 1, 1, width)
    rows = torch.arange(height, dtype=torch.float32, device=disp.device).view(1, 1, height, 1)
    target = columns - disp  # where each left pixel's match lies in the right view
    # grid_sample's normalised coordinates (align_corners=False: pixel centres at (i + 0.5) / n).
    grid_x = (target + 0.5) / width * 2 - 1
    grid_y = ((rows + 0.5) / height * 2 - 1).expand_as(grid_x)
    grid = torch.stack((grid_x, grid_y), dim=-1).squeeze(1)  # (B, H, W, 2)
    seen = grid_sample_border(disp_right, grid, align_corners=False)
    inside = (target >= 0) & (target <= width - 1)
    return torch.where(inside, torch.exp(-(disp - seen).abs() / scale), torch.zeros_like(disp))


def confidence_from_views(views: dict[str, torch.Tensor], cue: str = CUES[0]) -> torch.Tensor:
    """The confidence of ``views["disp"]`` (the output of :meth:`LTNet.forward_views`).

    Args:
        views: ``disp`` (B, 1, H, W), ``topk_mass`` and ``disp_right_low`` (B, 1, h, w).
        cue: "peak_mass" (the confidence), "left_right" (the agreement alone) or "product"
            (the two multiplied).

    Returns:
        (B, 1, H, W) float32 in [0, 1].
    """
    if cue not in CUES:
        raise ValueError(f"confidence_from_views: cue must be one of {', '.join(CUES)}, got {cue!r}")
    disp = views["disp"].float()
    size = disp.shape[-2:]
    confidence = torch.ones_like(disp)
    if cue in ("product", "peak_mass"):
        mass = _smooth_period_two(views["topk_mass"].float())
        mass = F.interpolate(mass, size=size, mode="bilinear", align_corners=False)
        confidence = confidence * mass.clamp(0, 1)
    if cue in ("product", "left_right"):
        right = F.interpolate(views["disp_right_low"].float(), size=size, mode="bilinear", align_corners=False)
        confidence = confidence * left_right_agreement(disp, right)
    return confidence
