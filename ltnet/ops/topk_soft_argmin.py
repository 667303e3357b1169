"""topk_soft_argmin: disparity regression over the k best bins of a cost volume."""

from __future__ import annotations

import torch

from . import _checks, _limits, reference

__all__ = ["topk_soft_argmin"]


def topk_soft_argmin(cost: torch.Tensor, k: int = 2) -> torch.Tensor:
    """Soft-argmin over the k largest costs of each pixel.

    Per pixel the k largest costs are taken (ties: lower index first; NaN ranks highest), p is the
    softmax of those k values and the output is sum_j p_j * index_j. The gradient reaches only the
    k selected costs: d out / d cost[i_j] = p_j (i_j - out).

    Args:
        cost: (B, D, H, W), larger is a better match; float32, float64 or bfloat16.
        k: bins kept per pixel, 1 <= k <= D. Default: 2 (LTNet's setting).

    Returns:
        (B, 1, H, W) disparity in bins, between 0 and D - 1.

    Example:
        >>> cost = torch.tensor([0.0, 3.0, 3.0, 1.0]).view(1, 4, 1, 1)
        >>> topk_soft_argmin(cost, k=2).item()
        1.5
    """
    _checks.topk_soft_argmin(cost, k)
    if cost.device.type != "cpu":
        return reference.topk_soft_argmin(cost, k)
    _limits.check_output_bytes("topk_soft_argmin", _limits.topk_soft_argmin_bytes(cost, k))
    return torch.ops.ltnet.topk_soft_argmin(cost, k)


@torch.library.register_fake("ltnet::topk_soft_argmin")
def _fake(cost, k):
    _checks.topk_soft_argmin(cost, k)
    B, _, H, W = cost.shape
    return cost.new_empty((B, 1, H, W))


@torch.library.register_fake("ltnet::_topk_soft_argmin_backward")
def _fake_backward(grad_out, cost, k):
    return torch.empty_like(cost, memory_format=torch.contiguous_format)


def _setup_context(ctx, inputs, output):
    cost, k = inputs
    ctx.save_for_backward(cost)
    ctx.k = k


def _backward(ctx, grad_out):
    (cost,) = ctx.saved_tensors
    return torch.ops.ltnet._topk_soft_argmin_backward(grad_out, cost, ctx.k), None


torch.library.register_autograd("ltnet::topk_soft_argmin", _backward, setup_context=_setup_context)
