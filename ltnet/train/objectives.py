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

from ltnet.losses.supervised import OUTPUT_NAMES, SMOOTH_L1_BETA, LTNetLoss
from ltnet.precision import PRECISION_CHOICES, autocast_precision

from .config import TrainConfig

__all__ = ["Objective", "SupervisedObjective", "SelfSupervisedObjective", "SUPERVISION_KEYS", "model_device"]

# Batch entries LTNetLoss reads (moved to the device); the rest stays on the CPU.
SUPERVISION_KEYS = (
    "disp",
    "valid",
    "disp_low",
    "valid_low",
    "disp_right",
    "valid_right",
    "disp_right_low",
    "valid_right_low",
)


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
    """LTNet's supervised training loss (:class:`~ltnet.losses.supervised.LTNetLoss`) on the batch's
    ground truth: the trainer's default.

    The model runs in train mode on ``batch["left"]``, ``batch["right"]`` ((B, 3, H, W),
    normalised); its six outputs are compared with ``disp`` / ``valid`` and the other ground
    truth the training transform made (:data:`SUPERVISION_KEYS`).

    Args:
        max_disp: the network's disparity range; ground truth at or above it is not supervised.
        rounding: forward-warp rounding of the derived right-view ground truth.
        precision: "fp32", "bf16" for the forward pass under bfloat16 autocast (the loss is
            computed in float32 either way), or "auto": bf16 where the device runs it natively
            (:func:`ltnet.precision.autocast_precision`).
        beta: the smooth-L1 loss's quadratic-to-linear point, pixels (the paper's 1.0).

    Components: the six weighted terms (:data:`~ltnet.losses.supervised.OUTPUT_NAMES`) and ``epe``
    of the final output (also on the progress bar).
    """

    train_mode = True
    components = (*OUTPUT_NAMES, "epe")
    progress = ("epe",)

    def __init__(
        self,
        max_disp: int,
        rounding: str = "nearest",
        precision: str = "fp32",
        beta: float = SMOOTH_L1_BETA,
        model: str = "default",
    ) -> None:
        if precision not in PRECISION_CHOICES:
            raise ValueError(f"SupervisedObjective: precision must be one of {PRECISION_CHOICES}, got {precision!r}")
        if model == "fast":
            from ltnet.model.fast import FAST_LOSS_TARGETS, FAST_LOSS_WEIGHTS, FAST_OUTPUT_NAMES

            spec = {"weights": FAST_LOSS_WEIGHTS, "names": FAST_OUTPUT_NAMES, "targets": FAST_LOSS_TARGETS}
        elif model == "default":
            spec = {}
        else:
            raise ValueError(f"SupervisedObjective: model must be 'default' or 'fast', got {model!r}")
        self.loss = LTNetLoss(max_disp, rounding=rounding, beta=beta, **spec)
        self.components = (*self.loss.names, "epe")
        self.precision = precision

    @classmethod
    def from_config(cls, config: TrainConfig) -> SupervisedObjective:
        """The objective of a :class:`~ltnet.train.config.TrainConfig` (max_disp, warp rounding, precision,
        loss beta, model)."""
        return cls(
            config.max_disp,
            rounding=config.warp_rounding,
            precision=config.precision,
            beta=config.loss_beta,
            model=config.model,
        )

    def __call__(self, model: nn.Module, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        device = model_device(model)
        left = batch["left"].to(device, non_blocking=True)
        right = batch["right"].to(device, non_blocking=True)
        targets = {k: batch[k].to(device, non_blocking=True) for k in SUPERVISION_KEYS if k in batch}
        with torch.autocast(
            device.type, dtype=torch.bfloat16, enabled=autocast_precision(self.precision, device) == "bf16"
        ):
            outputs = model(left, right)
        return self.loss([o.float() for o in outputs], targets)


class SelfSupervisedObjective(Objective):
    """Self-supervised adaptation on unlabelled pairs: the photometric loss of
    :class:`~ltnet.losses.photometric.SelfSupervisedLoss` (each view rebuilt from the other at
    the network's disparities), optionally pulled towards the starting weights.

    The model runs in eval mode (BatchNorm statistics frozen: a few hundred real pairs are too few
    to estimate new ones) on ``batch["left"]``, ``batch["right"]``: (B, 3, H, W) RGB in [0, 1],
    not normalised (the loss needs the images themselves; the objective normalises for the
    network). The right view's disparity comes from the network's 1/4-resolution right branch
    (:meth:`~ltnet.model.LTNet.forward_views`), upsampled bilinearly. Single-process only: the
    two-view forward bypasses a DDP wrapper.

    Args:
        max_disp: the network's disparity range (the padded width is at least this).
        loss: the loss. Default: :func:`ltnet.adapt.default_loss` without anchors.
        precision: "fp32", "bf16" for the forward pass under bfloat16 autocast, or "auto" (bf16
            where the device runs it natively).
        start: the parameters to pull towards (``weight_change_penalty * sum((w - w0)^2)``),
            e.g. ``[p.detach().clone() for p in model.parameters()]``; None: no pull.
        weight_change_penalty: lambda of that pull, >= 0.

    Components: ``photometric``, ``photometric_right``, ``smoothness``, ``kept`` (the fraction of
    left pixels in the photometric term) and ``weight_change`` (0 without ``start``).
    """

    train_mode = False
    components = ("photometric", "photometric_right", "smoothness", "kept", "weight_change")
    progress = ("photometric",)

    def __init__(
        self,
        max_disp: int,
        loss: Any = None,
        precision: str = "fp32",
        start: list[torch.Tensor] | None = None,
        weight_change_penalty: float = 0.0,
    ) -> None:
        from ltnet.losses.photometric import SelfSupervisedLoss

        if precision not in PRECISION_CHOICES:
            raise ValueError(
                f"SelfSupervisedObjective: precision must be one of {PRECISION_CHOICES}, got {precision!r}"
            )
        if not weight_change_penalty >= 0:
            raise ValueError(
                f"SelfSupervisedObjective: weight_change_penalty must be >= 0, got {weight_change_penalty}"
            )
        self.max_disp = max_disp
        self.loss = loss if loss is not None else SelfSupervisedLoss()
        self.precision = precision
        self.start = start
        self.weight_change_penalty = float(weight_change_penalty)

    def disparities(
        self, model: nn.Module, left: torch.Tensor, right: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(left, right) disparities (B, 1, H, W), float32, of [0, 1] images of any size."""
        import torch.nn.functional as F

        from ltnet.model.constants import COST_SCALE
        from ltnet.model.inputs import prepare_pair

        network = getattr(model, "module", model)
        height, width = left.shape[-2:]
        net_left, net_right = prepare_pair(left, right, self.max_disp)
        bf16 = autocast_precision(self.precision, left.device) == "bf16"
        with torch.autocast(left.device.type, dtype=torch.bfloat16, enabled=bf16):
            views = network.forward_views(net_left, net_right)
        disp = views["disp"].float()[..., :height, :width]
        disp_right = F.interpolate(
            views["disp_right_low"].float(), scale_factor=COST_SCALE, mode="bilinear", align_corners=False
        )[..., :height, :width]
        return disp, disp_right

    def __call__(self, model: nn.Module, batch: Mapping[str, Any]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        device = model_device(model)
        left = batch["left"].to(device, non_blocking=True).float()
        right = batch["right"].to(device, non_blocking=True).float()
        disp, disp_right = self.disparities(model, left, right)
        total, parts = self.loss(left, right, disp, disp_right)
        change = total.new_zeros(())
        if self.start is not None and self.weight_change_penalty > 0:
            change = sum(((p - p0) ** 2).sum() for p, p0 in zip(model.parameters(), self.start))
            total = total + self.weight_change_penalty * change
        logged = {name: total.new_tensor(float(parts.get(name, 0.0))) for name in self.components[:-1]}
        logged["weight_change"] = change.detach()
        return total, logged
