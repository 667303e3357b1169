"""Plain-torch implementations of the four cost-volume operators.

These are the specification in executable form (docs/operators.md). They are used by the tests as
the expectation for the native kernels, by every non-CPU device (so a GPU run uses the same model
code), and by ONNX export. They are written to be fast in plain torch (each choice timed on CPU): norms once,
a strided view where it beats a loop over disparities (target volume) and a loop where it beats a
big temporary (correlation), k first-maximum passes for top-k, ``scatter_reduce`` for the warp.

Shape letters: B batch, C channels, D disparity bins, H x W feature map, K selected bins.
bfloat16 inputs are computed in float32 and the result is cast back, as the native kernels do.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

__all__ = [
    "NORM_EPS",
    "correlation_volumes",
    "geometry_target_volume",
    "topk_soft_argmin",
    "forward_warp",
]

# The published model normalises features as v / (||v|| + 1e-5); part of the operator contract.
NORM_EPS = 1e-5


def _compute_dtype(t: torch.Tensor) -> torch.dtype:
    # Accumulate reduced-precision inputs in float32, as the kernels do.
    return torch.float32 if t.dtype in (torch.bfloat16, torch.float16) else t.dtype


def _shifted_views(target: torch.Tensor, max_disp: int, side: str) -> torch.Tensor:
    """(B, C, H, W) -> (B, C, D, H, W) with out[:, :, d, :, x] = target[..., x - d] (left) or
    target[..., x + d] (right), zero outside the image."""
    W = target.shape[-1]
    if max_disp == 0:  # no bins; F.pad below would crop a column (negative padding) instead
        return target.unsqueeze(2)[:, :, :0]
    if side == "left":
        padded = F.pad(target, (max_disp - 1, 0))
        # window s starts at padded column s, i.e. target column s - (D - 1): d = D - 1 - s
        windows = padded.unfold(-1, W, 1).flip(-2)
    else:
        padded = F.pad(target, (0, max_disp - 1))
        windows = padded.unfold(-1, W, 1)  # window s starts at target column s: d = s
    return windows.permute(0, 1, 3, 2, 4)


def _channel_norm(v: torch.Tensor) -> torch.Tensor:
    """||v||_2 over dim 1, (B, 1, H, W), computed as max|v| * ||v / max|v||| so that values up to
    the dtype's maximum do not overflow when squared. The scale is a constant for autograd: the
    gradient is exactly v / ||v||."""
    if v.shape[1] == 0:  # amax has nothing to reduce; the norm of an empty vector is 0
        return torch.linalg.vector_norm(v, dim=1, keepdim=True)
    scale = v.detach().abs().amax(1, keepdim=True)
    scale = torch.where(scale > 0, scale, torch.ones_like(scale))
    return scale * torch.linalg.vector_norm(v / scale, dim=1, keepdim=True)


def correlation_volumes(
    feat_left: torch.Tensor, feat_right: torch.Tensor, max_disp: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cosine correlation of left and right features, indexed from each view.

    Args:
        feat_left: (B, C, H, W) left-view features.
        feat_right: (B, C, H, W) right-view features.
        max_disp: D, the number of disparity bins (1 <= D <= W).

    Returns:
        (corr_left, corr_right), each (B, 1, D, H, W):
        corr_left[b, 0, d, y, x] = mean_c n(L)[c, y, x] * n(R)[c, y, x - d] (0 where x < d),
        corr_right[b, 0, d, y, x] = corr_left[b, 0, d, y, x + d] (0 where x + d >= W),
        with n(v) = v / (||v||_2 + 1e-5) over channels.
    """
    out_dtype = feat_left.dtype
    dtype = _compute_dtype(feat_left)
    left = feat_left.to(dtype)
    right = feat_right.to(dtype)
    left = left / (_channel_norm(left) + NORM_EPS)
    right = right / (_channel_norm(right) + NORM_EPS)
    B, _, H, W = left.shape
    # One product per disparity: a (B, C, D, H, W) temporary is ~8x slower than this loop on CPU.
    corr_left = left.new_zeros(B, 1, max_disp, H, W)
    corr_right = left.new_zeros(B, 1, max_disp, H, W)
    for d in range(max_disp):
        c = (left[..., d:] * right[..., : W - d]).mean(1)
        # corr_right[d, x] = corr_left[d, x + d]: the same numbers seen from the right view.
        corr_left[:, 0, d, :, d:] = c
        corr_right[:, 0, d, :, : W - d] = c
    return corr_left.to(out_dtype), corr_right.to(out_dtype)


def geometry_target_volume(attn: torch.Tensor, target: torch.Tensor, side: str) -> torch.Tensor:
    """The paper's Geometry Target Volume: attention times target features shifted by d.

    Args:
        attn: (B, C, D, H, W) attention (the expanded correlation volume).
        target: (B, C, H, W) features of the other view.
        side: "left" (target = right-view features, shift x - d) or "right" (target = left-view
            features, shift x + d).

    Returns:
        (B, C, D, H, W): attn * target shifted by d, 0 where the shift leaves the image.
    """
    out_dtype = attn.dtype
    dtype = _compute_dtype(attn)
    D, W = attn.shape[2], attn.shape[-1]
    shifted = _shifted_views(target.to(dtype), D, side)
    # Outside the image the contract says 0, also where attn is inf or NaN (inf * 0 would be NaN).
    d = torch.arange(D, device=attn.device).view(D, 1, 1)
    x = torch.arange(W, device=attn.device)
    inside = x >= d if side == "left" else x + d < W
    return torch.where(inside, attn.to(dtype) * shifted, 0.0).to(out_dtype)


def _topk_indices(cost: torch.Tensor, k: int) -> torch.Tensor:
    """(B, D, H, W) -> (B, K, H, W) indices of the k largest costs, ties broken by lower index.

    ``torch.topk`` does not promise an order among equal values, so each of the k passes takes the
    lowest free bin among those holding the largest free value. NaN counts as the largest value,
    as in ``argmax``.
    """
    picked = []
    free = torch.ones_like(cost, dtype=torch.bool)  # bins not picked yet
    bins = torch.arange(cost.shape[1], device=cost.device).view(1, -1, 1, 1)
    for _ in range(k):
        # The first free bin holding the largest free value (NaN largest). Masking picked bins with
        # -inf alone would let a picked bin tie with a genuine -inf cost and be picked again.
        masked = torch.where(free, cost, float("-inf"))
        best = masked.amax(dim=1, keepdim=True)  # NaN if any free bin is NaN
        is_best = free & ((masked == best) | (masked.isnan() & best.isnan()))
        index = torch.where(is_best, bins, cost.shape[1]).amin(dim=1, keepdim=True)
        picked.append(index)
        free = free.scatter(1, index, False)
    return torch.cat(picked, dim=1)


def topk_soft_argmin(cost: torch.Tensor, k: int = 2) -> torch.Tensor:
    """Soft-argmin over the k best disparity bins.

    Args:
        cost: (B, D, H, W), larger is a better match.
        k: how many bins to keep per pixel (1 <= k <= D). Default: 2.

    Returns:
        (B, 1, H, W) disparity in bins (0 .. D - 1): sum_j softmax(top-k costs)_j * index_j.
        The gradient reaches only the k selected costs: d out / d cost[i_j] = p_j (i_j - out).
    """
    out_dtype = cost.dtype
    cost = cost.to(_compute_dtype(cost))
    index = _topk_indices(cost.detach(), k)
    probs = torch.softmax(cost.gather(1, index), dim=1)
    return (probs * index.to(cost.dtype)).sum(1, keepdim=True).to(out_dtype)


def forward_warp(disp: torch.Tensor, to: str, rounding: str = "nearest") -> tuple[torch.Tensor, torch.Tensor]:
    """Scatter a disparity map to the other view (largest disparity wins a collision).

    Args:
        disp: (B, 1, H, W) disparity in pixels of its own view; negative, NaN and infinite
            entries are skipped.
        to: "left" (disp is the right view's; source x lands at x + d) or "right" (disp is the left
            view's; source x lands at x - d).
        rounding: "nearest" (target column floor(p + 0.5)) or "floor" (floor(p), as the published
            code truncates).

    Returns:
        (warped, valid), each (B, 1, H, W): the winning disparity (0 in holes) and 1 where something
        landed (0 in holes). Gradient: the winner's source receives its target's gradient.
    """
    out_dtype = disp.dtype
    # Positions in float32 at least: in bfloat16, 311 + 0.4 rounds to 312 (out of bounds).
    values = disp.to(_compute_dtype(disp))
    W = values.shape[-1]
    columns = torch.arange(W, device=values.device, dtype=values.dtype)
    position = columns + values if to == "left" else columns - values
    if rounding == "nearest":
        position = position + 0.5
    target = torch.floor(position.detach())
    keep = torch.isfinite(values.detach()) & (values.detach() >= 0) & (target >= 0) & (target < W)
    # Dropped sources go to an extra column W that is cut off afterwards.
    target = torch.where(keep, target, torch.full_like(target, W)).long()
    # Start below every kept disparity (they are >= 0): scatter_reduce's backward splits the gradient
    # among the sources *and the start value* equal to the maximum, even with include_self=False, so
    # a start of 0 would halve the gradient of a winning disparity of exactly 0. Holes become 0 after.
    warped = values.new_full(values.shape[:-1] + (W + 1,), -1.0)
    warped = warped.scatter_reduce(-1, target, torch.where(keep, values, 0.0), "amax", include_self=False)
    valid = values.new_zeros(values.shape[:-1] + (W + 1,)).scatter(-1, target, 1.0)
    warped = torch.where(valid > 0, warped, 0.0)
    return warped[..., :W].to(out_dtype), valid[..., :W].to(out_dtype)
