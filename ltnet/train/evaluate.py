"""Evaluation over a dataset: a metrics table and JSON.

:func:`evaluate_model` runs a model over every pair of a dataset (padded to the network's size,
cropped back), scores it with :mod:`ltnet.metrics` and returns an :class:`EvaluationResult`:
per-image metrics, their mean, a printable table and a JSON dict. :func:`evaluate` does the
same from a weights file and a dataset name (what ``ltnet evaluate`` calls).

k-fold cross-validation (which trains) is :mod:`ltnet.train.cross_validate`.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn
from torch.utils.data import DataLoader, Dataset, Subset

from ltnet.metrics import TABLE_COLUMNS, MetricAccumulator
from ltnet.model.constants import DEFAULT_MAX_DISP, pad_to_network

__all__ = [
    "EvaluationResult",
    "predict_disparity",
    "evaluate_model",
    "evaluate",
    "build_eval_dataset",
    "format_table",
    "json_safe",
]

# Column titles of the tables.
COLUMN_TITLES = {
    "epe": "EPE px",
    "bad1": ">1px %",
    "bad2": ">2px %",
    "bad3": ">3px %",
    "d1": "D1 %",
    "1px": "1px %",
    "abs": "Abs px",
    "pixels": "pixels",
    "images": "pairs",
}


@torch.no_grad()
def predict_disparity(model: nn.Module, left: torch.Tensor, right: torch.Tensor, max_disp: int) -> torch.Tensor:
    """Eval-mode disparity of normalised images of any size.

    The pair is padded at the bottom / right (replicating the border) to multiples of 32 and
    to at least ``max_disp`` columns, then the output is cropped back.

    Args:
        model: LTNet or alike, in eval mode: (B, 3, H, W) x 2 -> (B, 1, H, W).
        left, right: (B, 3, H, W) ImageNet-normalised images.
        max_disp: the model's disparity range.

    Returns:
        (B, 1, H, W) disparity, pixels.
    """
    H, W = left.shape[-2:]
    disp = model(pad_to_network(left, max_disp), pad_to_network(right, max_disp))
    if disp.dim() == 3:
        disp = disp.unsqueeze(1)
    return disp[..., :H, :W]


def format_table(rows: Sequence[tuple[str, Mapping[str, float]]], columns: Sequence[str]) -> str:
    """A fixed-width text table: one row per (label, metrics) pair."""
    titles = [COLUMN_TITLES.get(c, c) for c in columns]
    label_width = max([len(label) for label, _ in rows] + [4])
    widths = [max(len(t), 8) for t in titles]
    lines = [f"{'':<{label_width}}  " + "  ".join(f"{t:>{w}}" for t, w in zip(titles, widths))]
    for label, metrics in rows:
        cells = []
        for column, width in zip(columns, widths):
            value = metrics.get(column, math.nan)
            if column in ("pixels", "images"):
                cells.append(
                    f"{int(value):>{width}d}"
                    if isinstance(value, (int, float)) and math.isfinite(value)
                    else f"{'-':>{width}}"
                )
            else:
                decimals = 3 if column in ("epe", "abs") else 2
                cells.append(f"{value:>{width}.{decimals}f}")
        lines.append(f"{label:<{label_width}}  " + "  ".join(cells))
    return "\n".join(lines)


@dataclass
class EvaluationResult:
    """Metrics of a model on a dataset.

    Attributes:
        per_image: one dict per pair (``name``, the metrics of :mod:`ltnet.metrics`, ``pixels``).
        mean: the per-image mean (``images``: pairs with ground truth, ``pixels``: their total).
        columns: the metrics :meth:`table` shows.
        info: what was evaluated (weights, dataset, max_disp...).
    """

    per_image: list[dict[str, Any]]
    mean: dict[str, float]
    columns: tuple[str, ...] = TABLE_COLUMNS["default"]
    info: dict[str, Any] = field(default_factory=dict)

    def table(self, per_image: bool = False) -> str:
        """The metrics table: the mean row, after one row per pair when ``per_image``."""
        columns = (*self.columns, "pixels")
        rows = [(str(m["name"]), m) for m in self.per_image] if per_image else []
        rows.append((f"mean ({self.mean['images']} pairs)", self.mean))
        return format_table(rows, columns)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``info``, ``mean``, ``per_image`` (NaN becomes null)."""
        return json_safe({"info": self.info, "mean": self.mean, "per_image": self.per_image})

    def save_json(self, path: str | os.PathLike) -> None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")


def json_safe(obj: Any) -> Any:
    """``obj`` with non-finite floats as None and paths as strings (what JSON can hold)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, Mapping):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    return obj


def evaluate_model(
    model: nn.Module,
    dataset: Dataset,
    *,
    max_disp: int | None = None,
    mask_max_disp: bool = True,
    exclude_water: bool = True,
    device: torch.device | str | None = None,
    limit: int | None = None,
    workers: int = 0,
    progress: bool = False,
    columns: Sequence[str] = TABLE_COLUMNS["default"],
) -> EvaluationResult:
    """Evaluate ``model`` on every pair of ``dataset``.

    Args:
        model: LTNet or alike (switched to eval mode here; the caller restores train mode).
        dataset: samples with ``left``, ``right`` (normalised, e.g.
            :func:`ltnet.data.transforms.eval_transform`), ``disp``, ``valid``, optional ``water``.
        max_disp: the model's range (default: ``model.max_disp``).
        mask_max_disp: score only ground truth below max_disp (the published protocols).
        exclude_water: do not score water pixels (when the samples have ``water``).
        device: where to run (default: the model's).
        limit: the first N pairs only.
        workers: DataLoader workers.
        progress: show a tqdm bar.
        columns: the metrics of the table.

    Returns:
        The :class:`EvaluationResult`.

    Raises:
        ValueError: the dataset has no ground truth.
    """
    max_disp = int(max_disp if max_disp is not None else model.max_disp)
    device = torch.device(device) if device is not None else next(model.parameters()).device
    if limit is not None:
        dataset = Subset(dataset, range(min(limit, len(dataset))))
    loader = DataLoader(dataset, batch_size=1, shuffle=False, num_workers=workers)
    accumulator = MetricAccumulator(max_disp=max_disp if mask_max_disp else None, exclude_water=exclude_water)
    was_training = model.training
    model.eval()
    iterator = loader
    if progress:
        from tqdm import tqdm

        iterator = tqdm(loader, desc="ltnet evaluate", unit="pair", dynamic_ncols=True)
    try:
        for batch in iterator:
            if "disp" not in batch:
                raise ValueError("evaluate: the dataset has no ground truth (no 'disp' in its samples)")
            disp = predict_disparity(model, batch["left"].to(device), batch["right"].to(device), max_disp).cpu()
            accumulator.update(disp, batch["disp"], batch.get("valid"), batch.get("water"), names=batch.get("name"))
    finally:
        model.train(was_training)
    return EvaluationResult(accumulator.per_image, accumulator.mean(), tuple(columns), {"max_disp": max_disp})


def build_eval_dataset(
    dataset: str,
    data_root: str | None = None,
    list_file: str | None = None,
    dataset_args: Mapping[str, Any] | None = None,
) -> Dataset:
    """A dataset by name with the evaluation transform (full frames, ImageNet normalisation)."""
    from ltnet.data.datasets import build_dataset
    from ltnet.data.transforms import eval_transform

    from .data import dataset_kwargs

    return build_dataset(
        dataset, transform=eval_transform(), **dataset_kwargs(dataset, data_root, list_file, dataset_args or {})
    )


def evaluate(
    weights: str | os.PathLike,
    dataset: str,
    *,
    data_root: str | None = None,
    list_file: str | None = None,
    dataset_args: Mapping[str, Any] | None = None,
    max_disp: int = DEFAULT_MAX_DISP,
    device: str = "auto",
    **kwargs: Any,
) -> EvaluationResult:
    """Evaluate a weights file (ours: ``final.pt``, ``last.pt``...; or a published one) on a dataset.

    Args:
        weights: the checkpoint (see :func:`ltnet.inference.load_model`).
        dataset: dataset name (see :func:`ltnet.data.datasets.build_dataset`).
        data_root, list_file, dataset_args: as in :class:`~ltnet.train.config.TrainConfig`.
        max_disp: the disparity range, a multiple of 32.
        device: "auto", "cpu" or "cuda".
        **kwargs: :func:`evaluate_model` options.
    """
    from ltnet.inference import load_model

    model = load_model(os.fspath(weights), max_disp=max_disp)
    if device == "cuda" or (device == "auto" and torch.cuda.is_available()):
        model = model.cuda()
    data = build_eval_dataset(dataset, data_root, list_file, dataset_args)
    if dataset.lower() == "spring" and "columns" not in kwargs:
        kwargs["columns"] = TABLE_COLUMNS["spring"]
    result = evaluate_model(model, data, max_disp=max_disp, **kwargs)
    result.info.update(
        weights=os.fspath(weights), dataset=dataset, data_root=data_root, list=list_file, pairs=len(data)
    )
    return result
