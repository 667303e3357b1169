"""forward_warp: scatter a disparity map to the other view (the LRR's occlusion-aware warp)."""

from __future__ import annotations

import torch

from . import _checks, _limits, reference

__all__ = ["forward_warp"]


def forward_warp(disp: torch.Tensor, to: str, rounding: str = "nearest") -> tuple[torch.Tensor, torch.Tensor]:
    """Move each pixel's disparity along its row to where it lands in the other view.

    A source pixel at column x with disparity d lands at p = x + d (to="left", disp is the right
    view's) or p = x - d (to="right", disp is the left view's), in column floor(p + 0.5)
    (rounding="nearest") or floor(p) (rounding="floor", what the published code does). Targets
    outside [0, W) are dropped; negative, NaN and infinite disparities are skipped. Where several
    sources land on one column the largest disparity wins (the nearer surface occludes). The
    result does not depend on the thread count.

    Args:
        disp: (B, 1, H, W) disparity in pixels of its own view; float32, float64 or bfloat16
            (positions are computed in float32 at least).
        to: "left" or "right", the view to warp to.
        rounding: "nearest" or "floor". Default: "nearest".

    Returns:
        (warped, valid), each (B, 1, H, W): the winning disparity (0 in holes) and 1 where something
        landed (0 in holes). The winner's source receives its target's gradient; valid has none.

    Example:
        >>> disp = torch.tensor([0.0, 1.0, 1.0, 0.0]).view(1, 1, 1, 4)
        >>> forward_warp(disp, to="right")[0].flatten().tolist()
        [1.0, 1.0, 0.0, 0.0]
    """
    _checks.forward_warp(disp, to, rounding)
    if disp.device.type != "cpu":
        return reference.forward_warp(disp, to, rounding)
    _limits.check_output_bytes("forward_warp", _limits.forward_warp_bytes(disp, to, rounding))
    return torch.ops.ltnet.forward_warp(disp, to, rounding)


@torch.library.register_fake("ltnet::forward_warp")
def _fake(disp, to, rounding):
    _checks.forward_warp(disp, to, rounding)
    return (
        torch.empty_like(disp, memory_format=torch.contiguous_format),
        torch.empty_like(disp, memory_format=torch.contiguous_format),
    )


@torch.library.register_fake("ltnet::_forward_warp_backward")
def _fake_backward(grad_warped, disp, to, rounding):
    return torch.empty_like(disp, memory_format=torch.contiguous_format)


def _setup_context(ctx, inputs, output):
    disp, to, rounding = inputs
    ctx.save_for_backward(disp)
    ctx.to, ctx.rounding = to, rounding
    ctx.mark_non_differentiable(output[1])


def _backward(ctx, grad_warped, grad_valid):
    (disp,) = ctx.saved_tensors
    return torch.ops.ltnet._forward_warp_backward(grad_warped, disp, ctx.to, ctx.rounding), None, None


torch.library.register_autograd("ltnet::forward_warp", _backward, setup_context=_setup_context)
