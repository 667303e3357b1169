"""An exponential moving average of a network's weights (the weights a run validates and ships).

After every optimiser step ``average = decay * average + (1 - decay) * weights`` for the
parameters; buffers (BatchNorm running statistics, counters) are copied, since they are already
running averages of their own. With decay 0.999 the average spans about the last 1,000 steps:
smoother than any single snapshot, which matters when the validation scores of consecutive
snapshots jump by tenths of a pixel.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import Any

import torch
import torch.nn as nn

__all__ = ["WeightAverage", "average_weights"]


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


def average_weights(models: Sequence[nn.Module]) -> nn.Module:
    """The uniform average of networks fine-tuned from one start (a "model soup").

    Fine-tunes of the same weights stay in one basin of the loss, where their mean is a network
    of its own that is often better than any of them; their scores on a small validation set
    also vary less than single runs'. Floating-point parameters and buffers (BatchNorm running
    statistics) are averaged in float32; integer buffers (batch counters) come from the first.

    Args:
        models: two or more networks of one architecture (same state-dict keys and shapes).

    Returns:
        a copy of ``models[0]`` holding the average, in the mode ``models[0]`` is in.

    Raises:
        ValueError: fewer than two models, or their state dicts differ in keys or shapes.
    """
    if len(models) < 2:
        raise ValueError(f"average_weights: needs at least 2 models, got {len(models)}")
    states = [m.state_dict() for m in models]
    first = states[0]
    for i, state in enumerate(states[1:], start=1):
        if state.keys() != first.keys():
            extra = sorted(set(state) ^ set(first))[:3]
            raise ValueError(f"average_weights: model {i} has other state-dict keys than model 0 (e.g. {extra})")
        for key, value in state.items():
            if value.shape != first[key].shape:
                raise ValueError(
                    f"average_weights: {key} is {tuple(value.shape)} in model {i}, {tuple(first[key].shape)} in model 0"
                )
    average = copy.deepcopy(models[0])
    with torch.no_grad():
        for key, value in average.state_dict().items():
            if value.is_floating_point():
                mean = torch.stack([state[key].float() for state in states]).mean(dim=0)
                value.copy_(mean.to(value.dtype))
    return average
