"""correlation_volumes: cosine correlation of left and right features (native kernel + autograd)."""

from __future__ import annotations

import torch

from . import _checks, _limits, reference

__all__ = ["correlation_volumes"]


def correlation_volumes(
    feat_left: torch.Tensor, feat_right: torch.Tensor, max_disp: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cosine correlation volumes of two feature maps, indexed from each view.

    With n(v) = v / (||v||_2 + 1e-5) over channels and c(d, y, x) = mean_c n(L)[:, y, x] * n(R)[:, y, x - d]:
    corr_left[b, 0, d, y, x] = c(d, y, x) where x >= d, and corr_right[b, 0, d, y, x] = c(d, y, x + d)
    where x + d < W; 0 elsewhere. Differentiable in both features.

    Args:
        feat_left: (B, C, H, W) left-view features; float32, float64 or bfloat16.
        feat_right: (B, C, H, W) right-view features, same dtype and device.
        max_disp: D, the number of disparity bins, 1 <= D <= W.

    Returns:
        (corr_left, corr_right), each (B, 1, D, H, W).

    Example:
        >>> left, right = torch.randn(1, 8, 4, 16), torch.randn(1, 8, 4, 16)
        >>> corr_left, corr_right = correlation_volumes(left, right, 4)
        >>> corr_left.shape
        torch.Size([1, 1, 4, 4, 16])
    """
    _checks.correlation_volumes(feat_left, feat_right, max_disp)
    if feat_left.device.type != "cpu":
        return reference.correlation_volumes(feat_left, feat_right, max_disp)
    _limits.check_output_bytes(
        "correlation_volumes", _limits.correlation_volumes_bytes(feat_left, feat_right, max_disp)
    )
    return torch.ops.ltnet.correlation_volumes(feat_left, feat_right, max_disp)


@torch.library.register_fake("ltnet::correlation_volumes")
def _fake(feat_left, feat_right, max_disp):
    _checks.correlation_volumes(feat_left, feat_right, max_disp)
    B, _, H, W = feat_left.shape
    shape = (B, 1, max_disp, H, W)
    return feat_left.new_empty(shape), feat_left.new_empty(shape)


@torch.library.register_fake("ltnet::_correlation_volumes_backward")
def _fake_backward(grad_left, grad_right, feat_left, feat_right, max_disp):
    return torch.empty_like(feat_left, memory_format=torch.contiguous_format), torch.empty_like(
        feat_right, memory_format=torch.contiguous_format
    )


def _setup_context(ctx, inputs, output):
    feat_left, feat_right, max_disp = inputs
    ctx.save_for_backward(feat_left, feat_right)
    ctx.max_disp = max_disp


def _backward(ctx, grad_left, grad_right):
    feat_left, feat_right = ctx.saved_tensors
    grad_feat_left, grad_feat_right = torch.ops.ltnet._correlation_volumes_backward(
        grad_left, grad_right, feat_left, feat_right, ctx.max_disp
    )
    return grad_feat_left, grad_feat_right, None


torch.library.register_autograd("ltnet::correlation_volumes", _backward, setup_context=_setup_context)
