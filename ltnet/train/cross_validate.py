"""k-fold cross-validation, the paper's USVInland protocol: split the pairs into k random folds
(5 in the paper), train on k - 1 of them (optionally with the two-stage distillation), evaluate
on the held-out one (:func:`ltnet.train.evaluate.evaluate_model`), and average the k results.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torch.utils.data import Dataset, Subset

from ltnet.data.datasets import make_usvinland_folds
from ltnet.metrics import TABLE_COLUMNS, mean_metrics
from ltnet.model.loading import load_model

from .config import CROSS_VALIDATION_FOLDS, CROSS_VALIDATION_SEED
from .data import build_train_dataset, make_train_transform
from .distill import TeacherLabelDataset, run_distillation
from .distributed import DistributedContext
from .evaluate import EvaluationResult, build_eval_dataset, evaluate_model, format_table, json_safe
from .trainer import Trainer

__all__ = ["CrossValidationResult", "cross_validate"]


@dataclass
class CrossValidationResult:
    """Results of k-fold cross-validation.

    Attributes:
        folds: each fold's :class:`EvaluationResult` (on its held-out pairs).
        mean: the mean of the folds' means.
        columns: the table's metrics.
    """

    folds: list[EvaluationResult]
    mean: dict[str, float]
    columns: tuple[str, ...] = TABLE_COLUMNS["default"]

    def table(self) -> str:
        rows = [(f"fold {i}", r.mean) for i, r in enumerate(self.folds, start=1)]
        rows.append((f"mean ({len(self.folds)} folds)", self.mean))
        return format_table(rows, (*self.columns, "images"))

    def to_dict(self) -> dict[str, Any]:
        return json_safe({"mean": self.mean, "folds": [r.to_dict() for r in self.folds]})


def _fold_indices(n: int, k: int, seed: int) -> list[list[int]]:
    return make_usvinland_folds(list(range(n)), k, seed)


def cross_validate(
    config: Any,
    folds: int = CROSS_VALIDATION_FOLDS,
    fold_seed: int = CROSS_VALIDATION_SEED,
    distill: Any = None,
    fold_lists: tuple[str, str] | None = None,
    progress: bool = False,
) -> CrossValidationResult:
    """k-fold cross-validation: train on k - 1 folds, evaluate on the held-out one, average.

    Each fold trains into ``config.out/fold_<i>`` (a finished fold is not trained again, so an
    interrupted run picks up where it stopped) and writes ``evaluation.json`` there; the
    averaged result goes to ``config.out/cross_validation.json``.

    Args:
        config: the training :class:`~ltnet.train.config.TrainConfig` (its dataset is split).
        folds: k (the paper: 5).
        fold_seed: the seed of the random split.
        distill: a :class:`~ltnet.train.config.DistillConfig` to train each fold with the
            two-stage distillation (teacher labels, then ground truth), or None.
        fold_lists: for list-file datasets with published splits: (train, val) list-file
            patterns with ``{k}`` for the fold number (1..k), instead of the random split.
        progress: show the evaluation bar.

    Returns:
        The :class:`CrossValidationResult`.
    """
    out = Path(config.out)
    results: list[EvaluationResult] = []
    if fold_lists is None:
        train_full = build_train_dataset(config, transform=None)
        eval_full = build_eval_dataset(config.dataset, config.data_root, config.list_file, config.dataset_args)
        splits = _fold_indices(len(eval_full), folds, fold_seed)
    for i in range(1, folds + 1):
        fold_out = out / f"fold_{i}"
        fold_config = config.replace(out=str(fold_out), resume="auto")
        if fold_lists is None:
            held = set(splits[i - 1])
            train_idx = [j for j in range(len(eval_full)) if j not in held]
            base = Subset(train_full, train_idx)
            val_data = Subset(eval_full, sorted(held))
        else:
            train_list, val_list = (pattern.format(k=i) for pattern in fold_lists)
            fold_config = fold_config.replace(list_file=train_list)
            base = build_train_dataset(fold_config, transform=None)
            val_data = build_eval_dataset(config.dataset, config.data_root, val_list, config.dataset_args)
        transform = make_train_transform(config)
        if distill is not None:
            weights = run_distillation(
                fold_config,
                distill,
                stage1_dataset=TeacherLabelDataset(
                    base,
                    distill.teacher_labels,
                    transform=transform,
                    water_masks=distill.water_masks,
                    exclude_water=distill.exclude_water,
                    png_scale=distill.label_png_scale,
                ),
                stage2_dataset=_Transformed(base, transform),
            )["weights"]
        else:
            trainer = Trainer(fold_config, train_dataset=_Transformed(base, transform))
            trainer.fit()
            weights = fold_out / "final.pt"
        context = DistributedContext(rank=int(os.environ.get("RANK", "0")))
        if context.is_main:
            model = load_model(os.fspath(weights), max_disp=config.max_disp)
            result = evaluate_model(model, val_data, max_disp=config.max_disp, progress=progress)
            result.info.update(fold=i, folds=folds, weights=os.fspath(weights), pairs=len(val_data))
            result.save_json(fold_out / "evaluation.json")
            results.append(result)
    mean = mean_metrics([r.mean for r in results], names=tuple(TABLE_COLUMNS["default"]) + ("1px", "abs"))
    mean["images"] = sum(r.mean["images"] for r in results)
    cv = CrossValidationResult(results, mean)
    if results:
        (out / "cross_validation.json").write_text(json.dumps(cv.to_dict(), indent=2) + "\n")
    return cv


class _Transformed(Dataset):
    """Apply a transform to another dataset's raw samples."""

    def __init__(self, dataset: Dataset, transform: Any) -> None:
        self.dataset, self.transform = dataset, transform

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, index: int) -> Any:
        sample = self.dataset[index]
        return self.transform(sample) if self.transform is not None else sample
