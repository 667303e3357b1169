"""Self-supervised stereo losses: photometric reconstruction, masks, smoothness, consistency.

A rectified pair explains itself: the left pixel (y, x) with disparity d sees the point that the
right image shows at (y, x - d), so sampling the right image there must give the left image back
(and the left image sampled at x + d_right gives the right one). The terms follow Monodepth
(Godard et al. 2017: SSIM + L1 appearance, edge-aware smoothness, left-right consistency) and
Monodepth2 (Godard et al. 2019: per-pixel auto-mask) with MADNet's use of them for online
adaptation; the occlusion mask is computed from the network's own disparity by forward warping.

Conventions (shape letters B batch, C channels, H x W image):

- images: (B, 3, H, W) RGB in [0, 1] (not ImageNet-normalised);
- disparities: (B, 1, H, W), pixels of their own view, >= 0;
- masks: (B, 1, H, W) bool, True = the pixel is used; they carry no gradient.

Everything is computed with autocast disabled, in float32 (float64 when an input is float64),
whatever dtype the inputs come in.

Example:
    >>> scene = torch.rand(1, 3, 32, 68)
    >>> left, right = scene[..., :64], scene[..., 4:]   # left(x) = right(x - 4): disparity 4
    >>> disp = torch.full((1, 1, 32, 64), 4.0)
    >>> image, in_bounds = reconstruct(right, disp, to="left")
    >>> float((image - left)[..., 4:].abs().max()) < 1e-5, bool(in_bounds[..., :4].any())
    (True, False)
    >>> total, parts = SelfSupervisedLoss()(left, right, disp)
    >>> parts["photometric"] < 1e-6
    True
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ltnet.model.layers import grid_sample_border

from .supervised import SMOOTH_L1_BETA, smooth_l1

__all__ = [
    "VIEWS",
    "PHOTOMETRIC_ALPHA",
    "OCCLUSION_MODES",
    "reconstruct",
    "ssim_dissimilarity",
    "photometric_error",
    "non_occluded_mask",
    "consistent_mask",
    "window_inside",
    "auto_mask",
    "edge_aware_smoothness",
    "left_right_consistency",
    "background_fill",
    "anchor_loss",
    "masked_mean",
    "SelfSupervisedLoss",
]

# The view a reconstruction is made for (and whose disparity drives it).
VIEWS = ("left", "right")
# Monodepth's mix: 0.85 SSIM + 0.15 L1.
PHOTOMETRIC_ALPHA = 0.85
# SSIM stabilisers for signals in [0, 1] (Wang et al. 2004: (0.01 L)^2, (0.03 L)^2 with L = 1).
SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2
SSIM_WINDOW = 3
# A pixel counts as occluded when a surface this much nearer (pixels of disparity) lands on its
# match: neighbours on one slanted surface can share a target column with a slightly larger
# disparity, a foreground edge is usually far more than a pixel nearer.
OCCLUSION_TOLERANCE_PX = 1.0
# Which occlusion mask the loss applies: none, from the view's own disparity (forward warp), or
# from the other view's disparity (sampled at the match).
OCCLUSION_MODES = ("none", "warp", "other_view", "lr_check")
# Two views' disparities count as consistent within this many pixels: the right one comes from
# the 1/4-resolution cost and is upsampled, so it is off by a pixel or so where both are right.
LR_CHECK_TOLERANCE_PX = 2.0
# Keeps the mean-normalisation of the smoothness term finite on an all-zero disparity.
SMOOTHNESS_EPS = 1e-7


# ------------------------------------------------------------------------------------- checks


def _check_image(fn: str, name: str, value: object, channels: int | None = None) -> None:
    if not isinstance(value, torch.Tensor):
        raise TypeError(f"{fn}: {name} must be a tensor, got {type(value).__name__}")
    if value.dim() != 4 or (channels is not None and value.shape[1] != channels):
        expected = "(B, C, H, W)" if channels is None else f"(B, {channels}, H, W)"
        raise ValueError(f"{fn}: {name} must be {expected}, got {tuple(value.shape)}")
    if not value.is_floating_point():
        raise TypeError(f"{fn}: {name} must be a floating-point tensor, got {value.dtype}")


def _check_same_size(fn: str, name: str, value: torch.Tensor, like_name: str, like: torch.Tensor) -> None:
    if value.shape[0] != like.shape[0] or value.shape[-2:] != like.shape[-2:]:
        raise ValueError(
            f"{fn}: {name} must have the batch and size of {like_name} "
            f"({like.shape[0]}, ., {like.shape[2]}, {like.shape[3]}), got {tuple(value.shape)}"
        )


def _check_view(fn: str, name: str, value: object) -> None:
    if value not in VIEWS:
        raise ValueError(f"{fn}: {name} must be 'left' or 'right', got {value!r}")


def _promote(*tensors: torch.Tensor, like: torch.Tensor | None = None) -> tuple[torch.Tensor, ...]:
    """The tensors in one floating dtype, float32 at least (float64 stays float64)."""
    dtype = torch.float32 if like is None else like.dtype
    for t in tensors:
        dtype = torch.promote_types(dtype, t.dtype)
    return tuple(t.to(dtype) for t in tensors)


@contextlib.contextmanager
def _no_autocast(device: torch.device) -> Iterator[None]:
    """No autocast inside: the losses compare images to 1e-3 and positions to sub-pixels."""
    with torch.autocast(device_type=device.type, enabled=False):
        yield


# ---------------------------------------------------------------------------- reconstruction


def _match_position(disp: torch.Tensor, view: str) -> torch.Tensor:
    """(B, 1, H, W) column in the other view that each pixel of ``view`` matches: x - d for the
    left view, x + d for the right view."""
    width = disp.shape[-1]
    columns = torch.arange(width, device=disp.device, dtype=disp.dtype).view(1, 1, 1, width)
    return columns - disp if view == "left" else columns + disp


def _inside(position: torch.Tensor, width: int) -> torch.Tensor:
    """Where a bilinear sample at ``position`` uses real columns only (0 <= p <= W - 1)."""
    return (position >= 0) & (position <= width - 1)


def reconstruct(source: torch.Tensor, disp: torch.Tensor, to: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Backward warp: the view ``to`` rebuilt from the other view by bilinear sampling.

    to="left": ``source`` is the right image (or any right-view map), ``disp`` the left view's
    disparity, and ``out(y, x) = source(y, x - d(y, x))``. to="right": ``source`` is the left
    image, ``disp`` the right view's, and ``out(y, x) = source(y, x + d(y, x))``. Differentiable
    with respect to ``disp`` and ``source``.

    Args:
        source: (B, C, H, W) the other view's image (any C), W >= 2.
        disp: (B, 1, H, W) disparity of the view ``to``, pixels.
        to: "left" or "right", the view to reconstruct.

    Returns:
        (image, in_bounds): (B, C, H, W) reconstruction, and the (B, 1, H, W) bool mask of
        pixels whose match lies inside the source image (outside, the sample repeats the border
        column and is meaningless).

    Raises:
        ValueError: a shape is wrong, the sizes differ, W < 2, or ``to`` is unknown.
    """
    fn = "reconstruct"
    _check_image(fn, "source", source)
    _check_image(fn, "disp", disp, channels=1)
    _check_same_size(fn, "disp", disp, "source", source)
    _check_view(fn, "to", to)
    height, width = source.shape[-2:]
    if width < 2:
        raise ValueError(f"{fn}: source must be at least 2 pixels wide, got W = {width}")
    with _no_autocast(source.device):
        source, disp = _promote(source, disp)
        position = _match_position(disp, to)
        # align_corners=True: -1 and +1 are the centres of the first and last columns.
        grid_x = position[:, 0] * (2.0 / (width - 1)) - 1.0
        grid_y = torch.linspace(-1.0, 1.0, height, device=source.device).view(1, height, 1).expand_as(grid_x)
        grid = torch.stack((grid_x, grid_y), dim=-1)
        image = grid_sample_border(source, grid, align_corners=True)
        return image, _inside(position.detach(), width)


# ---------------------------------------------------------------------------- appearance


def ssim_dissimilarity(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """(1 - SSIM) / 2 on 3 x 3 windows, per channel, in [0, 1].

    Means, variances and the covariance are box averages over the 3 x 3 neighbourhood; the
    borders are reflection-padded, so the output has the input's size.

    Args:
        x: (B, C, H, W) image in [0, 1].
        y: (B, C, H, W) image in [0, 1].

    Returns:
        (B, C, H, W): 0 where the windows are identical, up to 1.

    Raises:
        ValueError: the shapes differ, or H or W is below 2 (reflection needs 2).
    """
    fn = "ssim_dissimilarity"
    _check_image(fn, "x", x)
    _check_image(fn, "y", y)
    if y.shape != x.shape:
        raise ValueError(f"{fn}: y must have the shape of x {tuple(x.shape)}, got {tuple(y.shape)}")
    if min(x.shape[-2:]) < 2:
        raise ValueError(f"{fn}: x must be at least 2 x 2 pixels, got {tuple(x.shape[-2:])}")
    pad = SSIM_WINDOW // 2
    with _no_autocast(x.device):
        x, y = _promote(x, y)
        x = F.pad(x, (pad,) * 4, mode="reflect")
        y = F.pad(y, (pad,) * 4, mode="reflect")

        def box(t: torch.Tensor) -> torch.Tensor:
            return F.avg_pool2d(t, SSIM_WINDOW, stride=1)

        mu_x, mu_y = box(x), box(y)
        var_x = box(x * x) - mu_x * mu_x
        var_y = box(y * y) - mu_y * mu_y
        cov = box(x * y) - mu_x * mu_y
        numerator = (2 * mu_x * mu_y + SSIM_C1) * (2 * cov + SSIM_C2)
        denominator = (mu_x * mu_x + mu_y * mu_y + SSIM_C1) * (var_x + var_y + SSIM_C2)
        return torch.clamp((1 - numerator / denominator) / 2, 0.0, 1.0)


def photometric_error(
    target: torch.Tensor, reconstruction: torch.Tensor, alpha: float = PHOTOMETRIC_ALPHA
) -> torch.Tensor:
    """Per-pixel appearance error: alpha (1 - SSIM) / 2 + (1 - alpha) |target - reconstruction|.

    Args:
        target: (B, C, H, W) image in [0, 1].
        reconstruction: (B, C, H, W) its reconstruction, in [0, 1].
        alpha: weight of the SSIM term, in [0, 1]. Default: 0.85 (Monodepth).

    Returns:
        (B, 1, H, W), the mean over channels, in [0, 1].

    Raises:
        ValueError: the shapes differ, or alpha is outside [0, 1].
    """
    fn = "photometric_error"
    _check_image(fn, "target", target)
    _check_image(fn, "reconstruction", reconstruction)
    if reconstruction.shape != target.shape:
        raise ValueError(
            f"{fn}: reconstruction must have the shape of target {tuple(target.shape)}, "
            f"got {tuple(reconstruction.shape)}"
        )
    if not 0.0 <= alpha <= 1.0:
        raise ValueError(f"{fn}: alpha must be in [0, 1], got {alpha}")
    with _no_autocast(target.device):
        target, reconstruction = _promote(target, reconstruction)
        l1 = (target - reconstruction).abs()
        if alpha == 0.0:
            error = l1
        else:
            error = alpha * ssim_dissimilarity(target, reconstruction) + (1 - alpha) * l1
        return error.mean(dim=1, keepdim=True)


# ------------------------------------------------------------------------------------- masks


def non_occluded_mask(
    disp: torch.Tensor,
    disp_other: torch.Tensor | None = None,
    view: str = "left",
    tolerance: float = OCCLUSION_TOLERANCE_PX,
) -> torch.Tensor:
    """Pixels of ``view`` that the other view sees: not occluded, and their match inside it.

    Without ``disp_other`` (from the view's own disparity): every pixel is forward-warped to
    the other view (``ltnet.ops.forward_warp``, nearest column, the largest disparity wins),
    which gives per target column the nearest surface landing there; a pixel is occluded when
    that surface is more than ``tolerance`` pixels of disparity nearer than its own. With
    ``disp_other`` (the other view's disparity): occluded when the other view's disparity at the
    match, bilinearly sampled, exceeds the pixel's own by more than ``tolerance`` (the other view
    sees a nearer surface there). Either way pixels whose match leaves the image are excluded.

    Args:
        disp: (B, 1, H, W) disparity of ``view``, pixels, >= 0.
        disp_other: (B, 1, H, W) disparity of the other view, or None.
        view: "left" or "right", whose disparity ``disp`` is. Default: "left".
        tolerance: pixels of disparity, >= 0. Default: 1.

    Returns:
        (B, 1, H, W) bool, True where the pixel is visible in the other view (no gradient).

    Raises:
        ValueError: a shape is wrong, the sizes differ, ``view`` is unknown or tolerance < 0.
    """
    fn = "non_occluded_mask"
    _check_image(fn, "disp", disp, channels=1)
    _check_view(fn, "view", view)
    if disp_other is not None:
        _check_image(fn, "disp_other", disp_other, channels=1)
        _check_same_size(fn, "disp_other", disp_other, "disp", disp)
    if not tolerance >= 0:
        raise ValueError(f"{fn}: tolerance must be >= 0, got {tolerance}")
    width = disp.shape[-1]
    with torch.no_grad(), _no_autocast(disp.device):
        (disp,) = _promote(disp.detach())
        position = _match_position(disp, view)
        inside = _inside(position, width)
        if disp_other is not None:
            seen, _ = reconstruct(disp_other.detach(), disp, to=view)
        else:
            from ltnet.ops import forward_warp  # loads the native kernels only when needed

            other = "right" if view == "left" else "left"
            nearest, _ = forward_warp(disp.contiguous(), to=other, rounding="nearest")
            # Non-finite disparities (diverged weights) match nowhere: column 0, and not inside.
            column = torch.where(inside, torch.floor(position + 0.5), torch.zeros_like(position)).long()
            seen = torch.gather(nearest, 3, column)
        return inside & (seen <= disp + tolerance)


def consistent_mask(
    disp: torch.Tensor,
    disp_other: torch.Tensor,
    view: str = "left",
    tolerance: float = LR_CHECK_TOLERANCE_PX,
) -> torch.Tensor:
    """The left-right check: pixels of ``view`` whose disparity the other view confirms.

    A pixel passes when the other view's disparity at its match (bilinearly sampled) is within
    ``tolerance`` of its own, in either direction. Besides occlusions (the other view sees a
    nearer surface, as in :func:`non_occluded_mask` with ``disp_other``) this catches a
    foreground disparity spread over the occluded background next to it: at the match the other
    view sees that background, farther. Pixels whose match leaves the image fail.

    Args:
        disp: (B, 1, H, W) disparity of ``view``, pixels.
        disp_other: (B, 1, H, W) disparity of the other view, pixels.
        view: "left" or "right", whose disparity ``disp`` is. Default: "left".
        tolerance: pixels, >= 0. Default: 2.

    Returns:
        (B, 1, H, W) bool, no gradient.

    Raises:
        ValueError: a shape is wrong, the sizes differ, ``view`` is unknown or tolerance < 0.
    """
    fn = "consistent_mask"
    _check_image(fn, "disp", disp, channels=1)
    _check_image(fn, "disp_other", disp_other, channels=1)
    _check_same_size(fn, "disp_other", disp_other, "disp", disp)
    _check_view(fn, "view", view)
    if not tolerance >= 0:
        raise ValueError(f"{fn}: tolerance must be >= 0, got {tolerance}")
    with torch.no_grad(), _no_autocast(disp.device):
        (disp,) = _promote(disp.detach())
        seen, inside = reconstruct(disp_other.detach(), disp, to=view)
        return inside & ((seen - disp).abs() <= tolerance)


def window_inside(in_bounds: torch.Tensor) -> torch.Tensor:
    """Pixels whose whole SSIM window (3 x 3) has its match inside the source image.

    Next to a pixel whose match leaves the image, the SSIM window mixes in a border sample
    that belongs to no surface of the scene: its error says nothing about the disparity.

    Args:
        in_bounds: (B, 1, H, W) bool, e.g. the second output of :func:`reconstruct`.

    Returns:
        (B, 1, H, W) bool, ``in_bounds`` eroded by the window (the image's own edges erode
        nothing: the SSIM reflects both images there alike).
    """
    if not isinstance(in_bounds, torch.Tensor) or in_bounds.dim() != 4 or in_bounds.shape[1] != 1:
        shape = tuple(in_bounds.shape) if isinstance(in_bounds, torch.Tensor) else type(in_bounds).__name__
        raise ValueError(f"window_inside: in_bounds must be (B, 1, H, W), got {shape}")
    outside = (~in_bounds.bool()).float()
    # max_pool pads with -inf, so the image's edges count as inside.
    touched = F.max_pool2d(outside, SSIM_WINDOW, stride=1, padding=SSIM_WINDOW // 2)
    return touched == 0


def auto_mask(
    target: torch.Tensor,
    reconstruction: torch.Tensor,
    source: torch.Tensor,
    alpha: float = PHOTOMETRIC_ALPHA,
) -> torch.Tensor:
    """Monodepth2's auto-mask: keep the pixels the warp explains better than no warp at all.

    Where the unwarped source image matches the target at least as well as the reconstruction
    (textureless regions, repeated texture, far background), the photometric error says nothing
    about the disparity; those pixels are dropped (ties too: strict less-than).

    Args:
        target: (B, C, H, W) image of the view being reconstructed, [0, 1].
        reconstruction: (B, C, H, W) its reconstruction from ``source``.
        source: (B, C, H, W) the other view's image, unwarped.
        alpha: as in :func:`photometric_error`.

    Returns:
        (B, 1, H, W) bool, True where the reconstruction's error is strictly lower (no gradient).
    """
    fn = "auto_mask"
    _check_image(fn, "source", source)
    if source.shape != target.shape:
        raise ValueError(f"{fn}: source must have the shape of target {tuple(target.shape)}, got {tuple(source.shape)}")
    with torch.no_grad():
        warped = photometric_error(target, reconstruction.detach(), alpha)
        identity = photometric_error(target, source, alpha)
        return warped < identity


# --------------------------------------------------------------------------------- regularisers


def masked_mean(value: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """Mean of ``value`` over the True pixels of ``mask`` (all when None); 0 when none is True,
    still connected to ``value`` so backward works.

    Args:
        value: (B, 1, H, W) per-pixel term.
        mask: (B, 1, H, W) bool, or None.

    Returns:
        A scalar.
    """
    if mask is None:
        return value.mean()
    weight = mask.to(value.dtype)
    return (value * weight).sum() / weight.sum().clamp(min=1.0)


def edge_aware_smoothness(disp: torch.Tensor, image: torch.Tensor) -> torch.Tensor:
    """Edge-aware first-order smoothness of the mean-normalised disparity (Monodepth2).

    ``d* = d / mean(d)`` per image (so the term does not reward shrinking the disparity), then
    ``mean |dx d*| exp(-mean_c |dx I|) + mean |dy d*| exp(-mean_c |dy I|)`` over the image:
    disparity edges are cheap where the image has edges too.

    Args:
        disp: (B, 1, H, W) disparity, pixels, >= 0; H, W >= 2.
        image: (B, C, H, W) the same view's image in [0, 1].

    Returns:
        A scalar, 0 for a constant disparity.

    Raises:
        ValueError: a shape is wrong, the sizes differ, or H or W is below 2.
    """
    fn = "edge_aware_smoothness"
    _check_image(fn, "disp", disp, channels=1)
    _check_image(fn, "image", image)
    _check_same_size(fn, "image", image, "disp", disp)
    if min(disp.shape[-2:]) < 2:
        raise ValueError(f"{fn}: disp must be at least 2 x 2 pixels, got {tuple(disp.shape[-2:])}")
    with _no_autocast(disp.device):
        disp, image = _promote(disp, image)
        normalised = disp / (disp.mean(dim=(2, 3), keepdim=True) + SMOOTHNESS_EPS)
        grad_x = (normalised[..., :, 1:] - normalised[..., :, :-1]).abs()
        grad_y = (normalised[..., 1:, :] - normalised[..., :-1, :]).abs()
        edge_x = (image[..., :, 1:] - image[..., :, :-1]).abs().mean(dim=1, keepdim=True)
        edge_y = (image[..., 1:, :] - image[..., :-1, :]).abs().mean(dim=1, keepdim=True)
        return (grad_x * torch.exp(-edge_x)).mean() + (grad_y * torch.exp(-edge_y)).mean()


def left_right_consistency(
    disp_left: torch.Tensor, disp_right: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Mean |d_left(x) - d_right(x - d_left(x))| (Monodepth's left-right disparity consistency).

    Args:
        disp_left: (B, 1, H, W) left disparity, pixels.
        disp_right: (B, 1, H, W) right disparity, pixels.
        mask: (B, 1, H, W) bool, the left pixels to average over; the pixels whose match
            leaves the image are always left out. Default: all others.

    Returns:
        A scalar in pixels; gradients reach both disparities.
    """
    fn = "left_right_consistency"
    _check_image(fn, "disp_left", disp_left, channels=1)
    _check_image(fn, "disp_right", disp_right, channels=1)
    _check_same_size(fn, "disp_right", disp_right, "disp_left", disp_left)
    sampled, in_bounds = reconstruct(disp_right, disp_left, to="left")
    if mask is not None:
        _check_same_size(fn, "mask", mask, "disp_left", disp_left)
        in_bounds = in_bounds & mask.bool()
    with _no_autocast(disp_left.device):
        disp_left, sampled = _promote(disp_left, sampled)
        return masked_mean((disp_left - sampled).abs(), in_bounds)


def background_fill(disp: torch.Tensor, visible: torch.Tensor) -> torch.Tensor:
    """Each pixel's disparity as filled from the visible pixels of its row: the smaller of the
    nearest visible disparities to its left and to its right (one side where the other has
    none). Occluded surfaces are the farther ones (smaller disparity), so this is the classic
    background fill of stereo post-processing (the SGBM baseline of ``bench.accuracy`` uses it).

    Args:
        disp: (B, 1, H, W) disparity, pixels.
        visible: (B, 1, H, W) bool, the pixels to fill from.

    Returns:
        (B, 1, H, W), no gradient: ``disp`` itself at visible pixels, the fill elsewhere, and
        NaN on rows with no visible pixel.
    """
    fn = "background_fill"
    _check_image(fn, "disp", disp, channels=1)
    if not isinstance(visible, torch.Tensor) or visible.shape != disp.shape:
        shape = tuple(visible.shape) if isinstance(visible, torch.Tensor) else type(visible).__name__
        raise ValueError(f"{fn}: visible must have the shape of disp {tuple(disp.shape)}, got {shape}")
    with torch.no_grad():
        disp, visible = disp.detach(), visible.bool()
        width = disp.shape[-1]
        columns = torch.arange(width, device=disp.device).expand_as(disp)
        # Index of the nearest visible pixel at or before / at or after each column (-1 / W: none).
        before = torch.where(visible, columns, torch.full_like(columns, -1)).cummax(dim=3).values
        after = torch.where(visible, columns, torch.full_like(columns, width)).flip(3).cummin(dim=3).values.flip(3)
        inf = torch.full_like(disp, math.inf)
        from_left = torch.where(before >= 0, torch.gather(disp, 3, before.clamp(min=0)), inf)
        from_right = torch.where(after < width, torch.gather(disp, 3, after.clamp(max=width - 1)), inf)
        filled = torch.minimum(from_left, from_right)
        return torch.where(torch.isfinite(filled), filled, torch.full_like(disp, math.nan))


def anchor_loss(disp: torch.Tensor, anchor: torch.Tensor, beta: float = SMOOTH_L1_BETA) -> torch.Tensor:
    """Smooth-L1 to sparse anchor disparities (e.g. SGBM's that pass a left-right check).

    Args:
        disp: (B, 1, H, W) predicted disparity, pixels.
        anchor: (B, 1, H, W) anchor disparity, pixels; non-finite = no anchor at that pixel
            (what :func:`ltnet.sgbm.sgbm_disparity` returns where its check fails).
        beta: where smooth-L1 turns linear, pixels. Default: 1.

    Returns:
        A scalar, the mean over the anchored pixels (0 when there are none).
    """
    fn = "anchor_loss"
    _check_image(fn, "disp", disp, channels=1)
    _check_image(fn, "anchor", anchor, channels=1)
    _check_same_size(fn, "anchor", anchor, "disp", disp)
    with _no_autocast(disp.device):
        valid = torch.isfinite(anchor)
        disp, anchor = _promote(disp, anchor)
        target = torch.where(valid, anchor, torch.zeros_like(anchor))
        return smooth_l1(disp, target, valid, beta)


# --------------------------------------------------------------------------------- the loss


@dataclass
class SelfSupervisedLoss:
    """The weighted self-supervised loss of one stereo pair.

    ``total = photometric * P_left + photometric_right * P_right + smoothness * S
    + consistency * LR + anchors * A + fill * F``, where P_view is the photometric error of the
    view's reconstruction averaged over its kept pixels (match inside the image, not occluded
    (``occlusion``), explained better than by no warp (``auto_mask``)), S the edge-aware
    smoothness (of each disparity given), LR the left-right consistency on the kept left
    pixels, A the smooth-L1 to the anchors and F the smooth-L1 of the dropped left pixels to
    the background fill of the kept ones. Terms whose input is missing (no right disparity, no
    anchors) are skipped.

    Attributes:
        photometric: weight of the left view's reconstruction error. Default: 1.
        photometric_right: weight of the right view's (needs ``disp_right``). Default: 1.
        smoothness: weight of the edge-aware smoothness. Default: 0.001 (Monodepth2).
        consistency: weight of the left-right consistency, per pixel (needs ``disp_right``).
            Default: 0.
        anchors: weight of the anchor term, per pixel (needs ``anchor``). Default: 0.
        fill: weight of the smooth-L1 pull of the left pixels the photometric term drops
            (occluded, match outside the image, auto-masked) towards :func:`background_fill`
            of the kept ones, per pixel. Default: 0.
        alpha: SSIM share of the photometric error. Default: 0.85.
        occlusion: "warp" (mask from each view's own disparity), "other_view" (from the
            other view's disparity, needs ``disp_right``), "lr_check" ("warp" and the two-sided
            :func:`consistent_mask` with the other view's disparity) or "none"; without
            ``disp_right`` the last two fall back to "warp". Default: "warp".
        occlusion_tolerance: pixels, see :func:`non_occluded_mask`. Default: 1.
        lr_check_tolerance: pixels, see :func:`consistent_mask`. Default: 2.
        auto_mask: apply :func:`auto_mask`. Default: False.

    Call with ``(left, right, disp, disp_right=None, anchor=None)``: images (B, 3, H, W) in
    [0, 1], disparities (B, 1, H, W) in pixels of their own view, anchor (B, 1, H, W) with
    non-finite values where there is none. Returns ``(total, parts)``: the scalar to minimise
    and a dict of floats (detached, for logging): each weighted term's unweighted value
    (``photometric``, ``photometric_right``, ``smoothness``, ``consistency``, ``anchors``,
    ``fill``),
    ``kept`` (the fraction of left pixels in the photometric term) and ``total``.
    """

    photometric: float = 1.0
    photometric_right: float = 1.0
    smoothness: float = 1e-3
    consistency: float = 0.0
    anchors: float = 0.0
    fill: float = 0.0
    alpha: float = PHOTOMETRIC_ALPHA
    occlusion: str = "warp"
    occlusion_tolerance: float = OCCLUSION_TOLERANCE_PX
    lr_check_tolerance: float = LR_CHECK_TOLERANCE_PX
    auto_mask: bool = False

    def __post_init__(self) -> None:
        for name in ("photometric", "photometric_right", "smoothness", "consistency", "anchors", "fill"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"SelfSupervisedLoss: {name} must be a finite weight >= 0, got {value!r}")
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"SelfSupervisedLoss: alpha must be in [0, 1], got {self.alpha}")
        if self.occlusion not in OCCLUSION_MODES:
            raise ValueError(f"SelfSupervisedLoss: occlusion must be one of {OCCLUSION_MODES}, got {self.occlusion!r}")
        for name in ("occlusion_tolerance", "lr_check_tolerance"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"SelfSupervisedLoss: {name} must be >= 0, got {getattr(self, name)}")

    def view_mask(
        self,
        target: torch.Tensor,
        source: torch.Tensor,
        disp: torch.Tensor,
        reconstruction: torch.Tensor,
        in_bounds: torch.Tensor,
        view: str,
        disp_other: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The pixels of ``view`` that enter its photometric term, as configured.

        Args:
            target: (B, 3, H, W) the view's image; source: the other view's image.
            disp: (B, 1, H, W) the view's disparity; disp_other: the other view's, or None.
            reconstruction, in_bounds: :func:`reconstruct`'s outputs for the view.
            view: "left" or "right".

        Returns:
            (B, 1, H, W) bool, no gradient.
        """
        mask = in_bounds
        if self.alpha > 0:
            mask = mask & window_inside(in_bounds)
        if self.occlusion != "none":
            other = disp_other if self.occlusion == "other_view" else None
            mask = mask & non_occluded_mask(disp, other, view, self.occlusion_tolerance)
            if self.occlusion == "lr_check" and disp_other is not None:
                mask = mask & consistent_mask(disp, disp_other, view, self.lr_check_tolerance)
        if self.auto_mask:
            mask = mask & auto_mask(target, reconstruction, source, self.alpha)
        return mask

    def _view_term(self, target, source, disp, view, disp_other):
        reconstruction, in_bounds = reconstruct(source, disp, to=view)
        mask = self.view_mask(target, source, disp, reconstruction, in_bounds, view, disp_other)
        error = photometric_error(target, reconstruction, self.alpha)
        return masked_mean(error, mask), mask

    def __call__(
        self,
        left: torch.Tensor,
        right: torch.Tensor,
        disp: torch.Tensor,
        disp_right: torch.Tensor | None = None,
        anchor: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        fn = "SelfSupervisedLoss"
        _check_image(fn, "left", left, channels=3)
        _check_image(fn, "right", right, channels=3)
        if right.shape != left.shape:
            raise ValueError(f"{fn}: right must have the shape of left {tuple(left.shape)}, got {tuple(right.shape)}")
        _check_image(fn, "disp", disp, channels=1)
        _check_same_size(fn, "disp", disp, "left", left)
        if disp_right is not None:
            _check_image(fn, "disp_right", disp_right, channels=1)
            _check_same_size(fn, "disp_right", disp_right, "left", left)
        if anchor is not None:
            _check_image(fn, "anchor", anchor, channels=1)
            _check_same_size(fn, "anchor", anchor, "left", left)

        with _no_autocast(left.device):
            left, right, disp = _promote(left, right, disp)
            disp_right = None if disp_right is None else _promote(disp_right, like=disp)[0]
            anchor = None if anchor is None else _promote(anchor, like=disp)[0]
            parts: dict[str, float] = {}
            total = disp.new_zeros(())

            def add(name: str, weight: float, term: torch.Tensor) -> None:
                nonlocal total
                total = total + weight * term
                parts[name] = float(term.detach())

            term, mask_left = self._view_term(left, right, disp, "left", disp_right)
            add("photometric", self.photometric, term)
            parts["kept"] = float(mask_left.float().mean())
            right_term = disp_right is not None and self.photometric_right > 0
            if right_term:
                term, _ = self._view_term(right, left, disp_right, "right", disp)
                add("photometric_right", self.photometric_right, term)
            if self.smoothness > 0:
                smooth = edge_aware_smoothness(disp, left)
                if right_term:
                    smooth = (smooth + edge_aware_smoothness(disp_right, right)) / 2
                add("smoothness", self.smoothness, smooth)
            if disp_right is not None and self.consistency > 0:
                add("consistency", self.consistency, left_right_consistency(disp, disp_right, mask_left))
            if anchor is not None and self.anchors > 0:
                add("anchors", self.anchors, anchor_loss(disp, anchor))
            if self.fill > 0:
                # The pixels the photometric term cannot see, pulled to the background fill.
                target = background_fill(disp, mask_left)
                target = torch.where(mask_left, torch.full_like(target, math.nan), target)
                add("fill", self.fill, anchor_loss(disp, target))
            parts["total"] = float(total.detach())
            return total, parts
