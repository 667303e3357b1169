"""Synthetic pairs as a torch dataset: :class:`SyntheticStereoDataset`."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from .config import SyntheticConfig
from .generator import SyntheticStereo

__all__ = ["SyntheticStereoDataset"]


def _chw(image: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))


def _map(array: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(array)).unsqueeze(0)


class SyntheticStereoDataset(Dataset):
    """Synthetic pairs as a dataset, in the sample format of the real datasets (see :mod:`ltnet.data`).

    Item i is ``SyntheticStereo(config).generate((seed, i))``: the same seed gives the same items
    in any order, process or DataLoader worker.

    Sample keys: ``left``, ``right`` ((3, H, W) float32 in [0, 1]), ``disp``, ``disp_right``
    ((1, H, W) float32 pixels, exact), ``valid``, ``valid_right`` ((1, H, W) bool, all True),
    ``nocc``, ``nocc_right`` ((1, H, W) bool), ``name``; with ``clean=True`` also
    ``left_clean``, ``right_clean``.

    Args:
        length: number of items.
        seed: the dataset's seed.
        config: scene parameters (a :class:`SyntheticConfig`) or None for the default.
        transform: applied to each sample (e.g. :func:`~ltnet.data.transforms.train_transform`).
        clean: include the pair before the photometric step.
        textures: natural-image pool (see :class:`SyntheticStereo`).
        **config_overrides: :class:`SyntheticConfig` fields (``height=128, max_disp=64``...).
    """

    def __init__(
        self,
        length: int = 10_000,
        seed: int = 0,
        config: SyntheticConfig | None = None,
        transform: Any = None,
        clean: bool = False,
        textures: Sequence[np.ndarray] | None = None,
        **config_overrides: Any,
    ) -> None:
        if not isinstance(length, int) or length < 0:
            raise ValueError(f"SyntheticStereoDataset: length must be an int >= 0, got {length!r}")
        if config is not None and config_overrides:
            raise ValueError("SyntheticStereoDataset: give config or config fields, not both")
        config = config or SyntheticConfig(**config_overrides)
        self.length = length
        self.seed = int(seed)
        self.generator = SyntheticStereo(config, textures)
        self.transform = transform
        self.clean = clean

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not -self.length <= index < self.length:
            raise IndexError(f"SyntheticStereoDataset: index {index} out of range for {self.length} items")
        index %= self.length
        pair = self.generator.generate((self.seed, index))
        sample: dict[str, Any] = {"left": _chw(pair["left"]), "right": _chw(pair["right"])}
        for view in ("", "_right"):
            sample["disp" + view] = _map(pair["disp" + view])
            sample["valid" + view] = torch.ones_like(sample["disp" + view], dtype=torch.bool)
            sample["nocc" + view] = _map(pair["nocc" + view])
        if self.clean:
            sample["left_clean"] = _chw(pair["left_clean"])
            sample["right_clean"] = _chw(pair["right_clean"])
        sample["name"] = f"synthetic/{self.seed}/{index:06d}"
        return self.transform(sample) if self.transform is not None else sample
