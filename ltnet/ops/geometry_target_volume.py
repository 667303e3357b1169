"""geometry_target_volume: the paper's GTV, attention times shifted target features."""

from __future__ import annotations

import torch

from . import _checks, _limits, reference

__all__ = ["geometry_target_volume"]


def geometry_target_volume(attn: torch.Tensor, target: torch.Tensor, side: str) -> torch.Tensor:
    """Attention times the other view's features shifted by each disparity.

    side="left":  out[b, c, d, y, x] = attn[b, c, d, y, x] * target[b, c, y, x - d] (0 where x < d),
    with target the right-view features. side="right": target[b, c, y, x + d] (0 where x + d >= W),
    with target the left-view features. Differentiable in attn and target.

    Args:
        attn: (B, C, D, H, W) attention; float32, float64 or bfloat16.
        target: (B, C, H, W) features of the other view, same dtype and device.
        side: "left" or "right", the view the volume is built for.

    Returns:
        (B, C, D, H, W).

    Example:
        >>> attn, target = torch.rand(1, 8, 4, 4, 16), torch.randn(1, 8, 4, 16)
        >>> geometry_target_volume(attn, target, "left").shape
        torch.Size([1, 8, 4, 4, 16])
    """
    _checks.geometry_target_volume(attn, target, side)
    if attn.device.type != "cpu":
        return reference.geometry_target_volume(attn, target, side)
    _limits.check_output_bytes("geometry_target_volume", _limits.geometry_target_volume_bytes(attn, target, side))
    return torch.ops.ltnet.geometry_target_volume(attn, target, side)


@torch.library.register_fake("ltnet::geometry_target_volume")
def _fake(attn, target, side):
    _checks.geometry_target_volume(attn, target, side)
    return torch.empty_like(attn, memory_format=torch.contiguous_format)


@torch.library.register_fake("ltnet::_geometry_target_volume_backward")
def _fake_backward(grad_out, attn, target, side):
    return torch.empty_like(attn, memory_format=torch.contiguous_format), torch.empty_like(
        target, memory_format=torch.contiguous_format
    )


def _setup_context(ctx, inputs, output):
    attn, target, side = inputs
    ctx.save_for_backward(attn, target)
    ctx.side = side


def _backward(ctx, grad_out):
    attn, target = ctx.saved_tensors
    grad_attn, grad_target = torch.ops.ltnet._geometry_target_volume_backward(grad_out, attn, target, ctx.side)
    return grad_attn, grad_target, None


torch.library.register_autograd("ltnet::geometry_target_volume", _backward, setup_context=_setup_context)
