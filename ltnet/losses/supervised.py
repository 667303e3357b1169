"""LTNet's training loss (the paper's L_B + L_I; docs/training.md).

The train-mode network returns six predictions, all in full-resolution pixels::

    0 final      (B, H, W)   full resolution          weight 1.0
    1 lrr        (B, h, w)   1/4 resolution, x4       weight 0.3
    2 left_8     (B, h, w)   left 1/8 head, x4        weight 0.2
    3 left_16    (B, h, w)   left 1/16 head, x4       weight 0.1
    4 right_8    (B, h, w)   right 1/8 head, x4       weight 0.2
    5 right_16   (B, h, w)   right 1/16 head, x4      weight 0.1

Each term is the smooth-L1 loss averaged over the supervised pixels of the whole batch (valid
ground truth below ``max_disp``), as the published training code does. Ground truth at 1/4
resolution is the full one resized by nearest neighbour; its values stay in full-resolution
pixels because the predictions are in those units. The right view's ground truth is the left
one forward-warped to the right view (``ltnet.ops.forward_warp(disp, to="right")``, holes
unsupervised) unless the batch brings its own.

Batches are the sample dicts of :mod:`ltnet.data`: ``disp``, ``valid`` (B, 1, H, W) and, when
the training transform made them, ``disp_low``, ``valid_low``, ``disp_right``, ``valid_right``,
``disp_right_low``, ``valid_right_low``; missing ones are derived here.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn as nn
import torch.nn.functional as F

__all__ = [
    "OUTPUT_NAMES",
    "LOSS_WEIGHTS",
    "SMOOTH_L1_BETA",
    "smooth_l1",
    "supervision_mask",
    "right_view_ground_truth",
    "resize_ground_truth",
    "LTNetLoss",
]

OUTPUT_NAMES = ("final", "lrr", "left_8", "left_16", "right_8", "right_16")
# lambda_0 .. lambda_3 of the paper: final 1.0, LRR 0.3, 1/8 heads 0.2, 1/16 heads 0.1 (each view).
LOSS_WEIGHTS = (1.0, 0.3, 0.2, 0.1, 0.2, 0.1)
# Which ground truth each output is compared with: the left view at full / 1/4 resolution, or the right view.
_TARGETS = ("left_full", "left_low", "left_low", "left_low", "right_low", "right_low")
TARGET_KINDS = ("left_full", "left_low", "right_low")
# The paper's smooth-L1: quadratic below 1 px.
SMOOTH_L1_BETA = 1.0


def smooth_l1(
    pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor, beta: float = SMOOTH_L1_BETA
) -> torch.Tensor:
    """Smooth-L1 loss averaged over the masked pixels.

    Args:
        pred: (B, H, W) prediction, pixels.
        target: (B, H, W) ground truth, pixels.
        mask: (B, H, W) bool, the supervised pixels.
        beta: where the loss turns from quadratic to linear. Default: 1.

    Returns:
        A scalar; 0 (still connected to ``pred``, so backward works) when no pixel is masked.
    """
    if not mask.any():
        return pred.sum() * 0.0
    return F.smooth_l1_loss(pred[mask], target[mask], reduction="mean", beta=beta)


def supervision_mask(disp: torch.Tensor, valid: torch.Tensor | None, max_disp: float) -> torch.Tensor:
    """The supervised pixels: valid, finite ground truth below max_disp.

    Args:
        disp: (B, 1, H, W) ground truth, pixels.
        valid: (B, 1, H, W) bool or None (then every finite pixel).
        max_disp: the network's disparity range, pixels.

    Returns:
        (B, 1, H, W) bool.
    """
    mask = torch.isfinite(disp) & (disp < max_disp) & (disp >= 0)
    if valid is not None:
        mask &= valid.bool()
    return mask


def right_view_ground_truth(
    disp: torch.Tensor, valid: torch.Tensor | None = None, rounding: str = "nearest"
) -> tuple[torch.Tensor, torch.Tensor]:
    """The right view's ground truth: the left one forward-warped to the right view.

    Args:
        disp: (B, 1, H, W) left-view disparity, pixels.
        valid: (B, 1, H, W) bool or None; invalid pixels are not warped.
        rounding: ``forward_warp``'s rounding, "nearest" or "floor". Default: "nearest".

    Returns:
        (disp_right, valid_right), each (B, 1, H, W); valid_right is False in the holes.
    """
    from ltnet.ops import forward_warp  # loads the native kernels only when a batch needs them

    source = disp.detach().float()
    if valid is not None:
        # forward_warp skips negative sources: that drops the invalid pixels.
        source = torch.where(valid.bool(), source, torch.full_like(source, -1.0))
    warped, landed = forward_warp(source, to="right", rounding=rounding)
    return warped.to(disp.dtype), landed > 0


def resize_ground_truth(
    disp: torch.Tensor, valid: torch.Tensor | None, size: Sequence[int]
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Nearest resize of ground truth to ``size``; the values keep their (full-resolution) units.

    Args:
        disp: (B, 1, H, W) disparity, pixels.
        valid: (B, 1, H, W) bool or None.
        size: (h, w).

    Returns:
        (disp, valid) at (B, 1, h, w).
    """
    size = tuple(int(s) for s in size)
    if tuple(disp.shape[-2:]) == size:
        return disp, valid
    low = F.interpolate(disp.float(), size=size, mode="nearest").to(disp.dtype)
    low_valid = None if valid is None else F.interpolate(valid.float(), size=size, mode="nearest") > 0.5
    return low, low_valid


def _as_bhw(value: torch.Tensor, name: str) -> torch.Tensor:
    if value.dim() == 4 and value.shape[1] == 1:
        return value[:, 0]
    if value.dim() != 3:
        raise ValueError(f"LTNetLoss: {name} must be (B, H, W) or (B, 1, H, W), got {tuple(value.shape)}")
    return value


def _as_b1hw(value: torch.Tensor, name: str) -> torch.Tensor:
    if value.dim() == 3:
        return value.unsqueeze(1)
    if value.dim() != 4 or value.shape[1] != 1:
        raise ValueError(f"LTNetLoss: {name} must be (B, 1, H, W) or (B, H, W), got {tuple(value.shape)}")
    return value


class LTNetLoss(nn.Module):
    """Weighted smooth-L1 over LTNet's six training outputs (see the module docstring).

    Args:
        max_disp: ground truth at or above this (pixels) is not supervised.
        weights: the six weights, in :data:`OUTPUT_NAMES` order. Default: :data:`LOSS_WEIGHTS`.
        rounding: forward-warp rounding used when the right view's ground truth must be derived.
        beta: where each term turns from quadratic to linear, pixels. Default: the paper's 1.0.

    Call with ``(outputs, batch)``: ``outputs`` the list of six predictions, ``batch`` a mapping
    with at least ``disp`` and ``valid``. Returns ``(loss, parts)``: the scalar to minimise and a
    dict of detached scalars, one per output name plus ``epe`` (mean |final - gt| over the
    supervised full-resolution pixels, for the progress bar).

    Example:
        >>> loss_fn = LTNetLoss(max_disp=32)
        >>> gt = torch.full((1, 1, 8, 16), 4.0)
        >>> outputs = [gt[:, 0] + 0.5] + [torch.full((1, 2, 4), 4.0)] * 5
        >>> loss, parts = loss_fn(outputs, {"disp": gt, "valid": gt > 0})
        >>> float(loss)  # 1.0 * 0.5 * 0.5**2
        0.125
    """

    def __init__(
        self,
        max_disp: float,
        weights: Sequence[float] = LOSS_WEIGHTS,
        rounding: str = "nearest",
        beta: float = SMOOTH_L1_BETA,
        names: Sequence[str] = OUTPUT_NAMES,
        targets: Sequence[str] = _TARGETS,
    ) -> None:
        super().__init__()
        if not beta > 0:
            raise ValueError(f"LTNetLoss: beta must be > 0 pixels, got {beta}")
        if len(names) != len(targets) or not names or targets[0] != "left_full":
            raise ValueError(
                f"LTNetLoss: names and targets must pair up, the first output full resolution, got {names} / {targets}"
            )
        unknown = set(targets) - set(TARGET_KINDS)
        if unknown:
            raise ValueError(f"LTNetLoss: targets must be among {TARGET_KINDS}, got {sorted(unknown)}")
        if len(weights) != len(names):
            raise ValueError(f"LTNetLoss: weights must have {len(names)} values, got {len(weights)}")
        self.names = tuple(names)
        self.target_kinds = tuple(targets)
        if not max_disp > 0:
            raise ValueError(f"LTNetLoss: max_disp must be > 0, got {max_disp}")
        self.max_disp = float(max_disp)
        self.weights = tuple(float(w) for w in weights)
        self.rounding = rounding
        self.beta = float(beta)

    def _targets(
        self, batch: Mapping[str, Any], low_size: Sequence[int]
    ) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
        """(disp (B, h, w), mask (B, h, w)) for the left view at full and low resolution and
        for the right view at low resolution."""
        if "disp" not in batch:
            raise KeyError("LTNetLoss: the batch has no 'disp' (ground truth)")

        def get(key: str) -> torch.Tensor | None:
            return None if batch.get(key) is None else _as_b1hw(batch[key], key)

        def low(view: str, full: Any) -> tuple[torch.Tensor, torch.Tensor | None]:
            # The transform's 1/4 ground truth when it has the outputs' size, else a resize here.
            key = f"disp{view}_low"
            if key in batch and tuple(batch[key].shape[-2:]) == tuple(low_size):
                return get(key), get(f"valid{view}_low")
            return resize_ground_truth(*full(), low_size)

        def right_full() -> tuple[torch.Tensor, torch.Tensor | None]:
            if "disp_right" in batch:
                return get("disp_right"), get("valid_right")
            return right_view_ground_truth(get("disp"), get("valid"), self.rounding)

        left = (get("disp"), get("valid"))
        targets = {
            "left_full": left,
            "left_low": low("", lambda: left),
            "right_low": low("_right", right_full),
        }
        return {key: (d[:, 0], supervision_mask(d, v, self.max_disp)[:, 0]) for key, (d, v) in targets.items()}

    def forward(
        self, outputs: Sequence[torch.Tensor], batch: Mapping[str, Any]
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        if len(outputs) != len(self.names):
            raise ValueError(
                f"LTNetLoss: expected the {len(self.names)} train-mode outputs {self.names}, got {len(outputs)} "
                "(is the model in train mode?)"
            )
        preds = [_as_bhw(o, name) for o, name in zip(outputs, self.names)]
        low_size = preds[1].shape[-2:] if len(preds) > 1 else preds[0].shape[-2:]
        for pred, name in zip(preds[2:], self.names[2:]):
            if pred.shape[-2:] != low_size:
                raise ValueError(f"LTNetLoss: {name} is {tuple(pred.shape)}, expected lrr's size {tuple(low_size)}")
        targets = self._targets(batch, low_size)
        if targets["left_full"][0].shape != preds[0].shape:
            raise ValueError(
                f"LTNetLoss: final is {tuple(preds[0].shape)}, ground truth is {tuple(targets['left_full'][0].shape)}"
            )
        total = preds[0].new_zeros(())
        parts: dict[str, torch.Tensor] = {}
        for pred, name, weight, target_key in zip(preds, self.names, self.weights, self.target_kinds):
            target, mask = targets[target_key]
            term = smooth_l1(pred, target.to(pred.dtype), mask, self.beta)
            total = total + weight * term
            parts[name] = term.detach()
        with torch.no_grad():
            target, mask = targets["left_full"]
            parts["epe"] = (preds[0] - target)[mask].abs().mean() if mask.any() else preds[0].new_zeros(())
        return total, parts
