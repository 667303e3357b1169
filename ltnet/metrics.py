"""Disparity error metrics: EPE, bad-N, D1 and the Spring benchmark's 1px / Abs.

Every metric is computed over the evaluated pixels of one image: those with ground truth
(``valid``, and finite), optionally below ``max_disp`` (the network cannot represent larger
disparities; the published evaluations mask them out) and optionally off the water surface
(USVInland: the paper does not score water). Rates are percentages of those pixels.

==========  =====================================================================
``epe``     mean |d - d_gt|, pixels (end-point error)
``bad1``    % of pixels with |d - d_gt| > 1 px (``bad2``, ``bad3`` likewise)
``d1``      % of pixels with |d - d_gt| > 3 px **and** > 5 % of d_gt (KITTI / Spring D1)
``1px``     Spring's 1px outlier rate, % with |d - d_gt| > 1 px (= ``bad1``)
``abs``     Spring's Abs, mean absolute error, pixels (= ``epe``)
==========  =====================================================================

A dataset's result is the mean of its images' metrics (each image weighs the same, as the
published evaluation scripts average them), over the images with at least one evaluated pixel.

Example:
    >>> import torch
    >>> gt = torch.tensor([[1.0, 2.0, 3.0, 40.0]])
    >>> pred = torch.tensor([[1.5, 2.0, 6.0, 40.0]])
    >>> m = disparity_metrics(pred, gt)
    >>> round(m["epe"], 3), m["bad1"], m["d1"]
    (0.875, 25.0, 0.0)
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import torch

__all__ = [
    "METRIC_NAMES",
    "TABLE_COLUMNS",
    "BAD_THRESHOLDS",
    "D1_PIXELS",
    "D1_RELATIVE",
    "evaluation_mask",
    "disparity_metrics",
    "batch_metrics",
    "mean_metrics",
    "MetricAccumulator",
]

# bad-N thresholds in pixels: bad1, bad2, bad3 (the paper's USVInland table).
BAD_THRESHOLDS = (1.0, 2.0, 3.0)
# D1 outlier: error above 3 px and above 5 % of the ground truth (KITTI 2015, Spring).
D1_PIXELS = 3.0
D1_RELATIVE = 0.05
# Spring's "1px" outlier threshold.
SPRING_1PX = 1.0

METRIC_NAMES = ("epe", "bad1", "bad2", "bad3", "d1", "1px", "abs")
# Columns of the printed tables, by benchmark.
TABLE_COLUMNS: dict[str, tuple[str, ...]] = {
    "default": ("epe", "bad1", "bad2", "bad3", "d1"),
    "spring": ("1px", "d1", "abs"),
}


def _tensor(value: Any, name: str) -> torch.Tensor:
    if isinstance(value, np.ndarray):
        value = torch.from_numpy(value)
    if not torch.is_tensor(value):
        raise TypeError(f"disparity_metrics: {name} must be a tensor or numpy array, got {type(value).__name__}")
    return value.detach()


def _squeeze_image(value: torch.Tensor, name: str) -> torch.Tensor:
    """(H, W), (1, H, W) or (1, 1, H, W) -> (H, W)."""
    while value.dim() > 2 and value.shape[0] == 1:
        value = value[0]
    if value.dim() != 2:
        raise ValueError(
            f"disparity_metrics: {name} must be (H, W), (1, H, W) or (1, 1, H, W), got {tuple(value.shape)}"
        )
    return value


def evaluation_mask(
    gt: torch.Tensor,
    valid: torch.Tensor | None = None,
    water: torch.Tensor | None = None,
    max_disp: float | None = None,
    exclude_water: bool = True,
) -> torch.Tensor:
    """The pixels a metric is computed on.

    Args:
        gt: (..., H, W) ground-truth disparity, pixels.
        valid: (..., H, W) bool, where ``gt`` is known. Default: where ``gt`` is finite.
        water: (..., H, W) bool water surface, or None.
        max_disp: keep only ``gt < max_disp`` (None: keep all).
        exclude_water: drop the ``water`` pixels (when given).

    Returns:
        (..., H, W) bool.
    """
    mask = torch.isfinite(gt)
    if valid is not None:
        mask &= valid.bool()
    if max_disp is not None:
        mask &= gt < max_disp
    if water is not None and exclude_water:
        mask &= ~water.bool()
    return mask


def disparity_metrics(
    pred: Any,
    gt: Any,
    valid: Any = None,
    water: Any = None,
    max_disp: float | None = None,
    exclude_water: bool = True,
) -> dict[str, float]:
    """Metrics of one image.

    Args:
        pred: (H, W) estimated disparity, pixels (also (1, H, W) or (1, 1, H, W); tensor or numpy).
        gt: ground truth of the same shape, pixels.
        valid: bool, where ``gt`` is known. Default: where ``gt`` is finite.
        water: bool water surface, or None.
        max_disp: evaluate only ``gt < max_disp`` (None: every valid pixel).
        exclude_water: leave the ``water`` pixels out (when given). Default: True.

    Returns:
        ``{name: value}`` for :data:`METRIC_NAMES` (NaN when no pixel is evaluated) and
        ``pixels``, the number of evaluated pixels.
    """
    pred = _squeeze_image(_tensor(pred, "pred"), "pred")
    gt = _squeeze_image(_tensor(gt, "gt"), "gt")
    if pred.shape != gt.shape:
        raise ValueError(f"disparity_metrics: pred {tuple(pred.shape)} and gt {tuple(gt.shape)} must have one shape")
    masks = {}
    for name, value in (("valid", valid), ("water", water)):
        if value is not None:
            masks[name] = _squeeze_image(_tensor(value, name), name)
            if masks[name].shape != gt.shape:
                raise ValueError(
                    f"disparity_metrics: {name} {tuple(masks[name].shape)} must have gt's shape {tuple(gt.shape)}"
                )
    mask = evaluation_mask(gt, masks.get("valid"), masks.get("water"), max_disp, exclude_water)
    # float64: sums over millions of pixels keep their digits.
    target = gt[mask].double()
    error = (pred.to(gt.device)[mask].double() - target).abs()
    count = int(error.numel())
    if count == 0:
        return {**{name: math.nan for name in METRIC_NAMES}, "pixels": 0}
    epe = float(error.mean())
    result = {"epe": epe}
    for threshold in BAD_THRESHOLDS:
        result[f"bad{threshold:g}"] = 100.0 * float((error > threshold).double().mean())
    outlier = (error > D1_PIXELS) & (error > D1_RELATIVE * target.abs())
    result["d1"] = 100.0 * float(outlier.double().mean())
    result["1px"] = 100.0 * float((error > SPRING_1PX).double().mean())
    result["abs"] = epe
    result["pixels"] = count
    return result


def batch_metrics(
    pred: torch.Tensor,
    gt: torch.Tensor,
    valid: torch.Tensor | None = None,
    water: torch.Tensor | None = None,
    max_disp: float | None = None,
    exclude_water: bool = True,
) -> list[dict[str, float]]:
    """:func:`disparity_metrics` of every image of a batch.

    Args:
        pred, gt: (B, 1, H, W) or (B, H, W) disparities, pixels.
        valid, water: bool of the same shape, or None.
        max_disp, exclude_water: as in :func:`disparity_metrics`.

    Returns:
        B dicts.
    """
    if pred.dim() not in (3, 4) or pred.shape[0] != gt.shape[0]:
        raise ValueError(
            f"batch_metrics: pred must be (B, 1, H, W) or (B, H, W) with gt's batch, "
            f"got {tuple(pred.shape)} and {tuple(gt.shape)}"
        )
    return [
        disparity_metrics(
            pred[b],
            gt[b],
            None if valid is None else valid[b],
            None if water is None else water[b],
            max_disp,
            exclude_water,
        )
        for b in range(pred.shape[0])
    ]


def mean_metrics(per_image: Iterable[dict[str, float]], names: Sequence[str] = METRIC_NAMES) -> dict[str, float]:
    """Average per-image metrics over the images with at least one evaluated pixel.

    Args:
        per_image: dicts from :func:`disparity_metrics`.
        names: the metrics to average.

    Returns:
        ``{name: mean}`` (NaN when no image counts), ``images`` (how many counted) and
        ``pixels`` (their total).
    """
    counted = [m for m in per_image if m.get("pixels", 0) > 0]
    result: dict[str, float] = {}
    for name in names:
        values = [m[name] for m in counted if name in m]
        result[name] = float(np.mean(values)) if values else math.nan
    result["images"] = len(counted)
    result["pixels"] = int(sum(m["pixels"] for m in counted))
    return result


class MetricAccumulator:
    """Collect per-image metrics while iterating over a dataset.

    Example:
        >>> acc = MetricAccumulator()
        >>> rows = acc.update(torch.zeros(1, 1, 2, 2), torch.ones(1, 1, 2, 2), names=["a"])
        >>> acc.mean()["epe"]
        1.0
    """

    def __init__(self, max_disp: float | None = None, exclude_water: bool = True) -> None:
        self.max_disp = max_disp
        self.exclude_water = exclude_water
        self.per_image: list[dict[str, Any]] = []

    def update(
        self,
        pred: torch.Tensor,
        gt: torch.Tensor,
        valid: torch.Tensor | None = None,
        water: torch.Tensor | None = None,
        names: Sequence[str] | None = None,
    ) -> list[dict[str, Any]]:
        """Add a batch ((B, 1, H, W) tensors); returns its per-image dicts (with ``name``)."""
        rows = batch_metrics(pred, gt, valid, water, self.max_disp, self.exclude_water)
        for b, row in enumerate(rows):
            row["name"] = names[b] if names is not None else str(len(self.per_image))
            self.per_image.append(row)
        return rows

    def mean(self) -> dict[str, float]:
        """The per-image mean (see :func:`mean_metrics`)."""
        return mean_metrics(self.per_image)
