"""The data a training run sees: its training and validation sets, and their order.

Data order and augmentation are functions of (seed, epoch, index) only: :class:`EpochSampler`
yields ``(epoch, index)`` and :class:`ItemSeededDataset` draws each sample with the global RNGs
seeded from (seed, epoch, index). A resumed run therefore sees exactly the batches the
interrupted one would have, with any number of DataLoader workers.
"""

from __future__ import annotations

import random
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset
from torch.utils.data.distributed import DistributedSampler

from .config import TrainConfig

__all__ = [
    "SYNTHETIC_VAL_SEED_OFFSET",
    "SYNTHETIC_VAL_LENGTH",
    "make_train_transform",
    "dataset_kwargs",
    "build_train_dataset",
    "build_val_dataset",
    "ItemSeededDataset",
    "EpochSampler",
]

# Validation scenes of the synthetic dataset come from another seed than the training scenes.
SYNTHETIC_VAL_SEED_OFFSET = 1_000_003
SYNTHETIC_VAL_LENGTH = 32
# Synthetic scenes when neither synthetic_length nor steps sizes the set (an epoch-based run).
SYNTHETIC_DEFAULT_LENGTH = 10_000


def make_train_transform(config: TrainConfig):
    """The training pipeline of ``config`` (:func:`ltnet.data.transforms.train_transform`)."""
    from ltnet.data.transforms import train_transform

    return train_transform(
        crop_size=config.crop,
        occlusion_prob=config.occlusion_prob,
        jitter=config.jitter,
        max_disp=config.max_disp,
        rounding=config.warp_rounding,
    )


def dataset_kwargs(name: str, root: str | None, list_file: str | None, args: Mapping[str, Any]) -> dict[str, Any]:
    """The :func:`ltnet.data.datasets.build_dataset` keyword arguments of a dataset named on the
    command line: ``root`` (list files: relative to it, default "."), ``list_file`` for "list",
    no root for "synthetic", then ``args`` (``--dataset-arg``), which win."""
    kwargs: dict[str, Any] = {}
    if name.lower() == "list":
        kwargs.update(root=root or ".", list_file=list_file)
    elif name.lower() != "synthetic":
        kwargs["root"] = root
    kwargs.update(args)
    return kwargs


def build_train_dataset(config: TrainConfig, transform: Any = "default", world_size: int = 1) -> Dataset:
    """The training set of ``config``.

    Synthetic scenes are generated at the crop size with disparities below ``max_disp``,
    ``synthetic_length`` of them (default: as many as the run draws, so none repeats);
    ``dataset_args`` override any of these.

    Args:
        config: the run's config.
        transform: the sample transform; "default" for :func:`make_train_transform`, None for
            the raw samples (images in [0, 1], full frames).
        world_size: processes sharing the run (sizes the default synthetic length).
    """
    from ltnet.data.datasets import build_dataset

    transform = make_train_transform(config) if transform == "default" else transform
    name = config.dataset
    if name.lower() == "synthetic":
        length = config.synthetic_length
        if length is None:
            if config.steps is not None:
                length = config.steps * config.batch_size * world_size
            else:
                length = SYNTHETIC_DEFAULT_LENGTH
        kwargs = {
            "length": length,
            "seed": config.seed,
            "height": config.crop[0],
            "width": config.crop[1],
            "max_disp": float(config.max_disp),
            **config.dataset_args,
        }
        return build_dataset("synthetic", transform=transform, **kwargs)
    return build_dataset(
        name, transform=transform, **dataset_kwargs(name, config.data_root, config.list_file, config.dataset_args)
    )


def build_val_dataset(config: TrainConfig) -> Dataset | None:
    """The validation set of ``config`` with the evaluation transform, or None when there is none."""
    if not config.has_validation:
        return None
    from ltnet.data.datasets import build_dataset
    from ltnet.data.transforms import eval_transform

    name = config.val_dataset or config.dataset
    args = config.val_dataset_args or ({} if config.val_dataset else config.dataset_args)
    if name.lower() == "synthetic":
        kwargs = {
            "length": config.val_limit or SYNTHETIC_VAL_LENGTH,
            "seed": config.seed + SYNTHETIC_VAL_SEED_OFFSET,
            "height": config.crop[0],
            "width": config.crop[1],
            "max_disp": float(config.max_disp),
            **args,
        }
        return build_dataset("synthetic", transform=eval_transform(), **kwargs)
    root = config.val_data_root or config.data_root
    list_file = config.val_list or config.list_file
    return build_dataset(name, transform=eval_transform(), **dataset_kwargs(name, root, list_file, args))


def _item_seed(seed: int, epoch: int, index: int) -> int:
    return int(np.random.SeedSequence([seed, epoch, index]).generate_state(1)[0])


class ItemSeededDataset(Dataset):
    """Makes augmentation a function of (seed, epoch, index) alone.

    Indexed with ``(epoch, index)`` (what :class:`EpochSampler` yields), it seeds torch's,
    numpy's and Python's global RNGs from the three numbers, reads ``dataset[index]`` and puts
    the RNGs back as they were.
    """

    def __init__(self, dataset: Dataset, seed: int) -> None:
        self.dataset = dataset
        self.seed = int(seed)

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, key: tuple[int, int] | int) -> Any:
        epoch, index = key if isinstance(key, tuple) else (0, key)
        seed = _item_seed(self.seed, epoch, index)
        np_state, py_state = np.random.get_state(), random.getstate()
        try:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                np.random.seed(seed)
                random.seed(seed)
                return self.dataset[index]
        finally:
            np.random.set_state(np_state)
            random.setstate(py_state)


class EpochSampler(DistributedSampler):
    """DistributedSampler that yields ``(epoch, index)`` and can start inside an epoch (resume).

    Args:
        dataset: the dataset.
        num_replicas, rank: the process's share (1, 0 without DDP).
        seed: the shuffling seed (the order of epoch e is a function of seed + e).
    """

    def __init__(self, dataset: Dataset, num_replicas: int, rank: int, seed: int) -> None:
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=True, seed=seed, drop_last=False)
        self.start = 0

    def set_position(self, epoch: int, start: int) -> None:
        """Iterate epoch ``epoch`` from its ``start``-th index (of this process's share)."""
        self.set_epoch(epoch)
        self.start = int(start)

    def __iter__(self) -> Iterator[tuple[int, int]]:
        indices = list(super().__iter__())
        start, self.start = self.start, 0  # the offset applies to one pass only
        epoch = self.epoch
        return iter([(epoch, i) for i in indices[start:]])
