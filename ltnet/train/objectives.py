"""Training objectives: what the :class:`~ltnet.train.trainer.Trainer` minimises.

An objective is called once per step as ``objective(model, batch) -> (loss, components)``:

- ``model``: the network to run. Under DDP it is the ``DistributedDataParallel`` wrapper: call
  it (that all-reduces the gradients), do not reach into it. The trainer has put it in train
  mode or eval mode as the objective's ``train_mode`` says.
- ``batch``: the DataLoader's batch, CPU tensors; the objective moves what it reads to the
  model's device.
- ``loss``: the float32 scalar tensor the trainer back-propagates and steps on.
- ``components``: detached scalar tensors by name, the objective's ``components``: averaged over
  the steps of each ``log.csv`` row.

Attributes the trainer reads (defaults on :class:`Objective`):

- ``train_mode``: True (the default) runs the model in train mode (BatchNorm statistics update,
  LTNet returns its six training outputs); False in eval mode (BatchNorm frozen, one disparity),
  as a self-supervised adaptation on unlabelled pairs needs.
- ``components``: the names of the logged components, in ``log.csv`` column order.
- ``progress``: the components the progress bar shows after the loss.

Example: a (toy) objective that pulls every disparity towards 10 px, BatchNorm frozen::

    class TowardsTen(Objective):
        train_mode = False
        components = ("mean_disp",)

        def __call__(self, model, batch):
            device = next(model.parameters()).device
            disp = model(batch["left"].to(device), batch["right"].to(device))
            return (disp - 10).abs().mean(), {"mean_disp": disp.detach().mean()}

    Trainer(config, objective=TowardsTen()).fit()
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
import torch.nn as nn

from ltnet.model.constants import PRECISIONS

from .config import TrainConfig
from .losses import OUTPUT_NAMES, LTNetLoss

__all__ = ["Objective", "SupervisedObjective", "SUPERVISION_KEYS", "model_device"]

# Batch entries LTNetLoss reads (moved to the device); the rest stays on the CPU.
SUPERVISION_KEYS = ("disp", "valid", "disp_low", "valid_low", "disp_right", "valid_right", "disp_right_low", "valid_right_low")


def model_device(model: nn.Module) -> torch.device:
    """The device of ``model``'s parameters (a DDP wrapper's: its module's)."""
    return next(model.parameters()).device


class Objective:
    """Base of the training objectives: the attributes' defaults (see the module docstring).

    Subclasses implement ``__call__(model, batch) -> (loss, components)``.
    """

    train_mode: bool = True
    components: tuple[str, ...] = ()
    progress: tuple[str, ...] = ()

    def __call__(self, model: nn.Module, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        raise NotImplementedError(f"{type(self).__name__} must implement __call__(model, batch) -> (loss, components)")


class SupervisedObjective(Objective):
    """LTNet's supervised training loss (:class:`~ltnet.train.losses.LTNetLoss`) on the batch's
    ground truth: the trainer's default.

    The model runs in train mode on ``batch["left"]``, ``batch["right"]`` ((B, 3, H, W),
    normalised); its six outputs are compared with ``disp`` / ``valid`` and the other ground
    truth the training transform made (:data:`SUPERVISION_KEYS`).

    Args:
        max_disp: the network's disparity range; ground truth at or above it is not supervised.
        rounding: forward-warp rounding of the derived right-view ground truth.
        precision: "fp32", or "bf16" for the forward pass under bfloat16 autocast (the loss is
            computed in float32 either way).

    Components: the six weighted terms (:data:`~ltnet.train.losses.OUTPUT_NAMES`) and ``epe``
    of the final output (also on the progress bar).
    """

    train_mode = True
    components = (*OUTPUT_NAMES, "epe")
    progress = ("epe",)

    def __init__(self, max_disp: int, rounding: str = "nearest", precision: str = "fp32") -> None:
        if precision not in PRECISIONS:
            raise ValueError(f"SupervisedObjective: precision must be one of {PRECISIONS}, got {precision!r}")
        self.loss = LTNetLoss(max_disp, rounding=rounding)
        self.precision = precision

    @classmethod
    def from_config(cls, config: TrainConfig) -> "SupervisedObjective":
        """The objective of a :class:`~ltnet.train.config.TrainConfig` (max_disp, warp rounding, precision)."""
        return cls(config.max_disp, rounding=config.warp_rounding, precision=config.precision)

    def __call__(self, model: nn.Module, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        device = model_device(model)
        left = batch["left"].to(device, non_blocking=True)
        right = batch["right"].to(device, non_blocking=True)
        targets = {k: batch[k].to(device, non_blocking=True) for k in SUPERVISION_KEYS if k in batch}
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=self.precision == "bf16"):
            outputs = model(left, right)
        return self.loss([o.float() for o in outputs], targets)
