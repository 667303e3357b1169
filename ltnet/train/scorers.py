"""Validation scorers: how the :class:`~ltnet.train.trainer.Trainer` scores the model on its
validation set, and which value picks ``best.pt``.

A scorer is called as ``scorer(model, dataset, device) -> result``, on the main process only
(the others wait): ``model`` is the network itself (never a DDP wrapper), ``dataset`` the
validation set, ``device`` where to run; ``result`` is a dict of floats. It may switch the model
to eval mode; the trainer puts it back in its training mode afterwards.

Attributes the trainer reads:

- ``name``: the key of ``result`` that picks ``best.pt``; lower is better, non-finite never wins.
- ``columns``: the keys written to ``val.csv`` (after ``step``), in order.
- ``scalars``: the keys plotted on TensorBoard (``val/<key>``).

Example: score by a held-out loss (what a self-supervised adaptation keeps its best weights by)::

    from torch.utils.data import default_collate

    class HeldOutLoss(Scorer):
        name = "loss"
        columns = scalars = ("loss",)

        def __init__(self, objective):
            self.objective = objective

        @torch.no_grad()
        def __call__(self, model, dataset, device):
            model.train(self.objective.train_mode)
            losses = [float(self.objective(model, default_collate([dataset[i]]))[0]) for i in range(len(dataset))]
            return {"loss": sum(losses) / len(losses)}
"""

from __future__ import annotations

import math
from typing import Any

import torch
import torch.nn as nn
from torch.utils.data import Dataset

from ltnet.metrics import TABLE_COLUMNS

from .config import TrainConfig
from .evaluate import evaluate_model

__all__ = ["Scorer", "DisparityScorer", "PhotometricScorer"]


class Scorer:
    """Base of the validation scorers (see the module docstring).

    Subclasses set ``name``, ``columns``, ``scalars`` and implement
    ``__call__(model, dataset, device) -> dict[str, float]``.
    """

    name: str = "score"
    columns: tuple[str, ...] = ("score",)
    scalars: tuple[str, ...] = ("score",)

    def __call__(self, model: nn.Module, dataset: Dataset, device: torch.device) -> dict[str, float]:
        raise NotImplementedError(f"{type(self).__name__} must implement __call__(model, dataset, device) -> dict")


class DisparityScorer(Scorer):
    """End-point error and bad-x of the eval-mode disparity against the ground truth
    (:func:`~ltnet.train.evaluate.evaluate_model`): the trainer's default; ``best.pt`` is the
    lowest EPE's.

    Args:
        max_disp: the model's disparity range (ground truth at or above it is not scored).
        limit: score the first N pairs only (None: all).

    Result: the per-image means of ``epe``, ``bad1``, ``bad2``, ``bad3``, ``d1`` (and the other
    metrics of :mod:`ltnet.metrics`), ``images`` the pairs with ground truth.
    """

    name = "epe"
    columns = (*TABLE_COLUMNS["default"], "images")
    scalars = ("epe", "bad1", "bad3", "d1")

    def __init__(self, max_disp: int, limit: int | None = None) -> None:
        self.max_disp = max_disp
        self.limit = limit

    @classmethod
    def from_config(cls, config: TrainConfig) -> DisparityScorer:
        """The scorer of a :class:`~ltnet.train.config.TrainConfig` (max_disp, val_limit)."""
        return cls(config.max_disp, limit=config.val_limit)

    def __call__(self, model: nn.Module, dataset: Dataset, device: torch.device) -> dict[str, Any]:
        return evaluate_model(model, dataset, max_disp=self.max_disp, device=device, limit=self.limit).mean


class PhotometricScorer(Scorer):
    """The held-out photometric error of self-supervised adaptation: for each held-out pair (full
    size, RGB in [0, 1]), the mean error of the left image rebuilt from the right one at the
    network's disparity, on the pixels the loss keeps (inside the image, not occluded), averaged
    over the pairs. Lower is better: ``best.pt`` holds the weights that explain the held-out
    pairs best. A pair whose disparity is not finite, or that keeps no pixel, scores infinity.

    Args:
        objective: the :class:`~ltnet.train.objectives.SelfSupervisedObjective` of the run (its
            network call, precision and loss masks).
    """

    name = "photometric"
    columns = ("photometric", "kept", "pairs")
    scalars = ("photometric",)

    def __init__(self, objective: Any) -> None:
        self.objective = objective

    @torch.no_grad()
    def __call__(self, model: nn.Module, dataset: Dataset, device: torch.device) -> dict[str, Any]:
        from ltnet.losses.photometric import masked_mean, photometric_error, reconstruct

        loss = self.objective.loss
        model.eval()
        errors, kept = [], []
        for index in range(len(dataset)):
            sample = dataset[index]
            left = sample["left"].unsqueeze(0).to(device).float()
            right = sample["right"].unsqueeze(0).to(device).float()
            disp, disp_right = self.objective.disparities(model, left, right)
            rebuilt, inside = reconstruct(right, disp, to="left")
            mask = loss.view_mask(left, right, disp, rebuilt, inside, "left", disp_right)
            if not bool(torch.isfinite(disp).all()) or not bool(mask.any()):
                # Diverged weights keep no pixel, and a mean over none is 0: score them worst
                # so that they can never become best.pt.
                errors.append(math.inf)
            else:
                errors.append(float(masked_mean(photometric_error(left, rebuilt, loss.alpha), mask)))
            kept.append(float(mask.float().mean()))
        return {
            "photometric": sum(errors) / max(len(errors), 1),
            "kept": sum(kept) / max(len(kept), 1),
            "pairs": len(errors),
        }
