"""What both networks share: the choice of operator namespace, the network's input for a pair
(normalised and padded), the pair check, the peak mass.

Shape letters: B batch, D disparity bins, H x W image, h x w the cost volume's map.
"""

from __future__ import annotations

import importlib
from types import ModuleType
from typing import Any

import torch

from .constants import IMAGENET_MEAN, IMAGENET_STD, SIZE_MULTIPLE, TOP_K, pad_to_network

__all__ = ["OperatorChoice", "import_ops", "prepare_pair", "check_pair", "peak_mass"]


_OPS_MODULES = {False: "ltnet.ops", True: "ltnet.ops.reference"}


def import_ops(reference: bool, who: str = "LTNet") -> ModuleType:
    """``ltnet.ops`` (native kernels) or ``ltnet.ops.reference`` (plain torch), with a message
    that says what to do when the kernels are not built."""
    name = _OPS_MODULES[bool(reference)]
    try:
        return importlib.import_module(name)
    except ImportError as error:
        raise ImportError(
            f"{who}: cannot import {name} ({error}); build the native kernels or pass reference_ops=True"
        ) from error


class OperatorChoice:
    """Mixin of a network whose cost-volume operators are called through a namespace chosen at
    construction (``self.reference_ops = ...``): :attr:`ops` and :attr:`reference_ops`, and
    pickling / deep copies, which a module object does not survive (its name is kept instead)."""

    @property
    def ops(self) -> ModuleType:
        """The operator namespace: ``ltnet.ops`` or ``ltnet.ops.reference``."""
        return self._ops

    @property
    def reference_ops(self) -> bool:
        """Whether the plain-torch operators are used instead of the native kernels."""
        return self._reference_ops

    @reference_ops.setter
    def reference_ops(self, value: bool) -> None:
        # Resolved once here rather than per call, so forward has no import machinery to trace.
        self._ops = import_ops(bool(value), type(self).__name__)
        self._reference_ops = bool(value)

    def __getstate__(self) -> dict[str, Any]:
        state = dict(super().__getstate__() if hasattr(super(), "__getstate__") else self.__dict__)
        state.pop("_ops", None)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        super().__setstate__(state)
        self._ops = import_ops(self._reference_ops, type(self).__name__)


def prepare_pair(left: torch.Tensor, right: torch.Tensor, max_disp: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The network's input for a pair: ImageNet-normalised, padded right and bottom by
    replicating the border (what :meth:`ltnet.inference.StereoMatcher.compute` feeds it).

    Args:
        left: (B, 3, H, W) RGB in [0, 1].
        right: (B, 3, H, W) RGB in [0, 1].
        max_disp: the network's range, pixels (the padded width is at least this).

    Returns:
        (left, right), each (B, 3, Hp, Wp) float32, Hp and Wp multiples of 32.
    """
    mean = torch.tensor(IMAGENET_MEAN, device=left.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=left.device).view(1, 3, 1, 1)
    return tuple(pad_to_network((image.float() - mean) / std, max_disp) for image in (left, right))


def check_pair(who: str, left: torch.Tensor, right: torch.Tensor, max_disp: int) -> None:
    """Raise a ValueError naming ``who`` unless left and right are (B, 3, H, W) of one floating
    dtype, H and W multiples of 32, W >= max_disp."""
    if left.dim() != 4 or left.shape[1] != 3:
        raise ValueError(f"{who}: left must be (B, 3, H, W), got {tuple(left.shape)}")
    if right.shape != left.shape:
        raise ValueError(f"{who}: right must have the shape of left {tuple(left.shape)}, got {tuple(right.shape)}")
    if not left.is_floating_point() or right.dtype != left.dtype:
        raise ValueError(f"{who}: left and right must share a floating dtype, got {left.dtype} and {right.dtype}")
    H, W = left.shape[-2:]
    if H % SIZE_MULTIPLE or W % SIZE_MULTIPLE:
        raise ValueError(f"{who}: H and W must be multiples of {SIZE_MULTIPLE} (pad the images), got {H} x {W}")
    if max_disp > W:
        raise ValueError(f"{who}: max_disp ({max_disp}) must not exceed the image width ({W})")


def peak_mass(cost: torch.Tensor) -> torch.Tensor:
    """(B, D, h, w) cost -> (B, 1, h, w) in [0, 1]: the softmax probability over all D bins that
    falls on the top-k bins the regression uses (near 1 where the cost has one clear peak)."""
    probability = torch.softmax(cost.float(), dim=1)
    return probability.topk(TOP_K, dim=1).values.sum(dim=1, keepdim=True)
