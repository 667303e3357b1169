"""An exponential moving average of a network's weights (the weights a run validates and ships).

After every optimiser step ``average = decay * average + (1 - decay) * weights`` for the
parameters; buffers (BatchNorm running statistics, counters) are copied, since they are already
running averages of their own. With decay 0.999 the average spans about the last 1,000 steps:
smoother than any single snapshot, which matters when the validation scores of consecutive
snapshots jump by tenths of a pixel.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping
from typing import Any

import torch
import torch.nn as nn

__all__ = ["WeightAverage"]


class WeightAverage:
    """The exponential moving average of ``model``'s weights, in a copy of ``model``.

    Args:
        model: the trained network (not its DDP wrapper); the copy starts at its weights.
        decay: in (0, 1), the weight of the old average at each update.

    Attributes:
        model: the averaged network, in eval mode, without gradients.
        updates: how many updates it has seen.
    """

    def __init__(self, model: nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"WeightAverage: decay must be in (0, 1), got {decay!r}")
        self.decay = float(decay)
        self.model = copy.deepcopy(model).eval()
        self.model.requires_grad_(False)
        self.updates = 0

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        """Move the average towards ``model``'s current weights (one optimiser step's worth)."""
        averaged = list(self.model.parameters())
        current = [p.detach() for p in model.parameters()]
        torch._foreach_lerp_(averaged, current, 1.0 - self.decay)
        for mine, theirs in zip(self.model.buffers(), model.buffers(), strict=True):
            mine.copy_(theirs)
        self.updates += 1

    def state_dict(self) -> dict[str, Any]:
        """What a training checkpoint keeps: the averaged weights and the update count."""
        return {"state_dict": self.model.state_dict(), "decay": self.decay, "updates": self.updates}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore a :meth:`state_dict`."""
        self.model.load_state_dict(state["state_dict"])
        self.updates = int(state["updates"])
