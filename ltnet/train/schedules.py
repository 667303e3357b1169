"""Learning-rate schedules: the factor of each optimiser step, for ``torch.optim.lr_scheduler.LambdaLR``.

The presets and their epochs, milestones and decay live in :data:`ltnet.train.config.SCHEDULES`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from .config import TrainConfig

__all__ = ["make_lr_lambda"]


def make_lr_lambda(config: TrainConfig, steps_per_epoch: int, total_steps: int) -> Callable[[int], float]:
    """lr factor of each step (for ``LambdaLR``): the schedule, times a linear warm-up.

    Epoch milestones become steps with ``steps_per_epoch``: the lr changes after the last step
    of each milestone epoch, as the published epoch-based scripts do.
    """
    kind = config.schedule
    milestones = [int(round(m * steps_per_epoch)) for m in (config.schedule_value("milestones") or ())]
    gamma = config.schedule_value("gamma") or 1.0
    warmup = config.warmup_steps
    floor = config.min_lr / config.lr

    def factor(step: int) -> float:
        if kind == "constant":
            value = 1.0
        elif kind == "cosine":
            cycle = config.cycle_steps
            progress = (step % cycle) / cycle if cycle else min(step / max(total_steps, 1), 1.0)
            value = floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))
        else:
            value = gamma ** sum(step >= m for m in milestones)
        if warmup and step < warmup:
            value *= (step + 1) / warmup
        return value

    return factor
