"""The training loop: Adam, lr schedules, resumable checkpoints, logs, DDP.

One :class:`Trainer` serves one process and many: under ``torchrun`` (``WORLD_SIZE`` > 1 in the
environment) it joins the process group (gloo on CPU, nccl on CUDA), wraps the model in
DistributedDataParallel and shards the data with a DistributedSampler. ``batch_size`` is per
process; only rank 0 writes files.

Files in ``config.out``:

- ``last.pt``: the full training state every ``checkpoint_every`` steps and at the end (weights,
  optimiser, scheduler, step, RNG states, config), written atomically (temporary file, fsync,
  rename), so a run killed at any moment resumes from the previous one. It is also a valid
  weights file for ``ltnet evaluate --weights`` / :class:`~ltnet.inference.StereoMatcher`.
- ``step_<N>.pt``: the same, every ``snapshot_every`` steps (the newest ``keep_snapshots``).
- ``final.pt``: the final weights alone (:meth:`LTNet.save`); ``best.pt`` the best validation EPE's.
- ``log.csv``: one row every ``log_every`` steps (losses, EPE, lr, gradient norm, throughput);
  ``val.csv`` the validations; ``config.json`` the resolved configuration; ``summary.json``.

Data order and augmentation are functions of (seed, epoch, index) only: every sample is drawn
with the global RNGs seeded from those three numbers. A resumed run therefore sees exactly the
batches the interrupted one would have, with any number of DataLoader workers.
"""

from __future__ import annotations

import csv
import json
import math
import os
import random
import signal
import sys
import threading
import time
import warnings
from collections.abc import Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import torch
import torch.distributed as dist
import torch.nn as nn
from torch.utils.data import DataLoader, Dataset
from torch.utils.data.distributed import DistributedSampler

from .config import TrainConfig
from .losses import OUTPUT_NAMES, LTNetLoss

__all__ = [
    "Trainer",
    "DistributedContext",
    "TRAIN_CHECKPOINT_FORMAT",
    "ADAM_BETAS",
    "LOG_COLUMNS",
    "build_model",
    "build_train_dataset",
    "build_val_dataset",
    "make_train_transform",
    "make_lr_lambda",
    "atomic_torch_save",
    "find_resume_checkpoint",
    "ItemSeededDataset",
    "EpochSampler",
]

TRAIN_CHECKPOINT_FORMAT = "ltnet-train-v1"
# The paper's optimiser: Adam with beta1 = 0.9, beta2 = 0.999.
ADAM_BETAS = (0.9, 0.999)
LAST_CHECKPOINT = "last.pt"
FINAL_WEIGHTS = "final.pt"
BEST_WEIGHTS = "best.pt"
SNAPSHOT_PATTERN = "step_{:08d}.pt"
LOG_COLUMNS = (
    "step", "epoch", "lr", "loss", *OUTPUT_NAMES, "epe", "grad_norm", "skipped", "pairs_per_s", "s_per_step", "elapsed_s",
)
VAL_COLUMNS = ("step", "epe", "bad1", "bad2", "bad3", "d1", "images")
# Give up after this many consecutive steps with a non-finite gradient (diverged, or bad data).
MAX_CONSECUTIVE_SKIPS = 20
# Validation scenes of the synthetic dataset come from another seed than the training scenes.
SYNTHETIC_VAL_SEED_OFFSET = 1_000_003
SYNTHETIC_VAL_LENGTH = 32
# The tqdm bar redraws at most this often (seconds): cheap in a log file too.
PROGRESS_INTERVAL_S = 1.0


# ---------------------------------------------------------------------------- distributed


@dataclass
class DistributedContext:
    """This process's place in a torchrun job (world_size 1 when not launched by torchrun).

    Attributes:
        rank, world_size, local_rank: as torchrun sets them.
        owns_group: this object initialised the process group (and destroys it in :meth:`close`).
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    owns_group: bool = False

    @classmethod
    def from_env(cls, device_type: str) -> "DistributedContext":
        """Join the process group torchrun describes (gloo on CPU, nccl on CUDA), if any."""
        world_size = int(os.environ.get("WORLD_SIZE", "1"))
        if world_size <= 1:
            return cls()
        rank, local_rank = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
        owns = False
        if not dist.is_initialized():
            backend = "nccl" if device_type == "cuda" else "gloo"
            if device_type == "cuda":
                torch.cuda.set_device(local_rank)
            dist.init_process_group(backend=backend, init_method="env://")
            owns = True
        return cls(rank=dist.get_rank(), world_size=dist.get_world_size(), local_rank=local_rank, owns_group=owns)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    def barrier(self) -> None:
        if self.distributed:
            dist.barrier()

    def mean(self, values: torch.Tensor) -> torch.Tensor:
        """The mean of ``values`` over the processes (identity in one process)."""
        if self.distributed:
            values = values.clone()
            dist.all_reduce(values, op=dist.ReduceOp.SUM)
            values /= self.world_size
        return values

    def any(self, flag: bool, device: torch.device) -> bool:
        """True on every process when ``flag`` is True on any."""
        if not self.distributed:
            return flag
        value = torch.tensor([1.0 if flag else 0.0], device=device)
        dist.all_reduce(value, op=dist.ReduceOp.MAX)
        return bool(value.item() > 0)

    def close(self) -> None:
        if self.owns_group and dist.is_initialized():
            dist.destroy_process_group()
            self.owns_group = False


def _resolve_device(name: str, local_rank: int) -> torch.device:
    if name == "cuda" or (name == "auto" and torch.cuda.is_available()):
        if not torch.cuda.is_available():
            raise ValueError("--device cuda: CUDA is not available")
        return torch.device("cuda", local_rank)
    return torch.device("cpu")


# ---------------------------------------------------------------------------- data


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


def _dataset_kwargs(name: str, root: str | None, list_file: str | None, args: Mapping[str, Any]) -> dict[str, Any]:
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
                length = 10_000
        kwargs = {
            "length": length, "seed": config.seed, "height": config.crop[0], "width": config.crop[1],
            "max_disp": float(config.max_disp), **config.dataset_args,
        }
        return build_dataset("synthetic", transform=transform, **kwargs)
    return build_dataset(name, transform=transform, **_dataset_kwargs(name, config.data_root, config.list_file, config.dataset_args))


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
            "length": config.val_limit or SYNTHETIC_VAL_LENGTH, "seed": config.seed + SYNTHETIC_VAL_SEED_OFFSET,
            "height": config.crop[0], "width": config.crop[1], "max_disp": float(config.max_disp), **args,
        }
        return build_dataset("synthetic", transform=eval_transform(), **kwargs)
    root = config.val_data_root or config.data_root
    list_file = config.val_list or config.list_file
    return build_dataset(name, transform=eval_transform(), **_dataset_kwargs(name, root, list_file, args))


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


# ---------------------------------------------------------------------------- model


def build_model(config: TrainConfig) -> nn.Module:
    """A fresh LTNet for ``config``: seeded, optionally from ImageNet or a checkpoint.

    ``init_weights`` (ours or published) is loaded into a model built with the config's
    ``warp_rounding``; ``init_imagenet`` fills the backbone (torchvision's MobileNetV2 file).
    """
    from ltnet.model import LTNet, load_imagenet_weights, load_weights_into

    torch.manual_seed(config.seed)
    model = LTNet(max_disp=config.max_disp, warp_rounding=config.warp_rounding, reference_ops=config.reference_ops)
    if config.init_imagenet:
        load_imagenet_weights(model.feature, config.init_imagenet)
    if config.init_weights:
        load_weights_into(model, config.init_weights, "--init-weights")
    return model


def _probe_unused_parameters(model: nn.Module, max_disp: int, device: torch.device) -> list[str]:
    """Names of the parameters a train-mode forward/backward leaves without gradient.

    DDP would wait for their gradients forever; LTNet has some (the published model's unused
    ``feature.deconv32_16`` and the BN modules its heads skip). Runs on a copy, so the model's
    BN statistics are untouched.
    """
    import copy

    probe = copy.deepcopy(model).to(device).train()
    width = max(2 * 32, max_disp)
    generator = torch.Generator().manual_seed(0)
    image = torch.randn(2, 1, 3, 32, width, generator=generator).to(device)
    outputs = probe(image[0], image[1])
    outputs = outputs if isinstance(outputs, (list, tuple)) else [outputs]
    sum(o.float().mean() for o in outputs).backward()
    return [name for name, p in probe.named_parameters() if p.requires_grad and p.grad is None]


# ---------------------------------------------------------------------------- schedules


def make_lr_lambda(config: TrainConfig, steps_per_epoch: int, total_steps: int):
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
            progress = min(step / max(total_steps, 1), 1.0)
            value = floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))
        else:
            value = gamma ** sum(step >= m for m in milestones)
        if warmup and step < warmup:
            value *= (step + 1) / warmup
        return value

    return factor


# ---------------------------------------------------------------------------- checkpoints


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save`` to a temporary file in the same folder, fsync, then rename over ``path``:
    readers see the old file or the new one, never a partial one."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as file:
            torch.save(obj, file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    try:  # make the rename itself durable
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def _save_weights_atomically(model: nn.Module, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        model.save(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _load_training_checkpoint(path: Path) -> dict[str, Any]:
    from ltnet.model.checkpoint import load_file

    state = load_file(path, "--resume")
    if not isinstance(state, Mapping) or state.get("format") != TRAIN_CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a training checkpoint (no optimiser state): resume needs last.pt or step_*.pt")
    return dict(state)


def find_resume_checkpoint(out: str | os.PathLike) -> tuple[Path, dict[str, Any]] | None:
    """The newest loadable training checkpoint in ``out``: ``last.pt`` or the newest snapshot
    ``step_*.pt`` that loads, whichever is further; None when there is none. Unreadable files
    (truncated by a full disk, say) are skipped with a warning."""
    out = Path(out)

    def load(path: Path) -> dict[str, Any] | None:
        try:
            return _load_training_checkpoint(path)
        except Exception as error:  # a truncated or foreign file: fall back to an older one
            warnings.warn(f"resume: skipping {path}: {str(error).splitlines()[0]}", stacklevel=3)
            return None

    found = []
    last = out / LAST_CHECKPOINT
    if last.is_file() and (state := load(last)) is not None:
        found.append((last, state))
    for path in sorted(out.glob("step_*.pt"), reverse=True):
        if (state := load(path)) is not None:
            found.append((path, state))
            break
    if not found:
        return None
    return max(found, key=lambda item: item[1]["step"])


def _rng_state() -> dict[str, Any]:
    np_state = np.random.get_state()
    state = {
        "torch": torch.get_rng_state(),
        # numpy's key as a tensor: checkpoints stay loadable with weights_only=True.
        "numpy": [np_state[0], torch.from_numpy(np_state[1].astype(np.int64)), int(np_state[2]), int(np_state[3]), float(np_state[4])],
        "python": random.getstate(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: Mapping[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    name, key, pos, has_gauss, gauss = state["numpy"]
    np.random.set_state((name, key.numpy().astype(np.uint32), pos, has_gauss, gauss))
    version, internal, gauss_next = state["python"]
    random.setstate((version, tuple(internal), gauss_next))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


# ---------------------------------------------------------------------------- logging


class _CsvLog:
    """Append-only CSV with a fixed header; rows past a step can be dropped (resume)."""

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.path, self.columns = path, tuple(columns)

    def truncate_after(self, step: int) -> None:
        if not self.path.is_file():
            return
        with open(self.path, newline="") as file:
            rows = [row for row in csv.DictReader(file) if int(float(row.get("step") or 0)) <= step]
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        with open(tmp, "w", newline="") as file:
            writer = csv.DictWriter(file, self.columns, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, self.path)

    def append(self, row: Mapping[str, Any]) -> None:
        new = not self.path.is_file() or self.path.stat().st_size == 0
        with open(self.path, "a", newline="") as file:
            writer = csv.DictWriter(file, self.columns, extrasaction="ignore")
            if new:
                writer.writeheader()
            writer.writerow({k: _fmt(v) for k, v in row.items()})


def _fmt(value: Any) -> Any:
    if isinstance(value, float):
        return f"{value:.6g}"
    return value


def _write_json(path: Path, obj: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=str) + "\n")
    os.replace(tmp, path)


class _StopRequest:
    """SIGTERM / SIGINT ask the loop to checkpoint and stop after the current step; a second
    signal stops at once (KeyboardInterrupt)."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: dict[int, Any] = {}
        self._pid = os.getpid()

    def _handle(self, signum: int, frame: Any) -> None:
        if os.getpid() != self._pid:
            return  # a forked DataLoader worker inherited the handler: the main process decides
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print(f"\nltnet train: signal {signum}: saving a checkpoint after this step (again to stop now)", file=sys.stderr)

    @contextmanager
    def installed(self) -> Iterator["_StopRequest"]:
        if threading.current_thread() is not threading.main_thread():
            yield self  # signals can only be handled in the main thread
            return
        for signum in (signal.SIGTERM, signal.SIGINT):
            self._previous[signum] = signal.signal(signum, self._handle)
        try:
            yield self
        finally:
            for signum, handler in self._previous.items():
                signal.signal(signum, handler)


# ---------------------------------------------------------------------------- trainer


# Batch entries the loss reads (moved to the device); the rest stays on the CPU.
_LOSS_KEYS = ("disp", "valid", "disp_low", "valid_low", "disp_right", "valid_right", "disp_right_low", "valid_right_low")


class Trainer:
    """Train LTNet with one config, in one process or as one rank of a torchrun job.

    Args:
        config: the run (see :class:`~ltnet.train.config.TrainConfig`).
        model: the network (default: :func:`build_model`); anything with LTNet's train-mode
            interface and ``save(path)``.
        train_dataset: the training set (default: :func:`build_train_dataset`).
        val_dataset: the validation set (default: :func:`build_val_dataset`, possibly None).

    Example:
        >>> trainer = Trainer(make_config(overrides={"dataset": "synthetic", "steps": 2,
        ...     "batch_size": 1, "crop": (64, 128), "max_disp": 32, "out": "runs/tiny"}))  # doctest: +SKIP
        >>> summary = trainer.fit()  # doctest: +SKIP
    """

    def __init__(
        self,
        config: TrainConfig,
        model: nn.Module | None = None,
        train_dataset: Dataset | None = None,
        val_dataset: Dataset | None = None,
    ) -> None:
        self.config = config
        if config.threads is not None:
            torch.set_num_threads(config.threads)
        device_type = "cuda" if config.device == "cuda" or (config.device == "auto" and torch.cuda.is_available()) else "cpu"
        self.dist = DistributedContext.from_env(device_type)
        self.device = _resolve_device(config.device, self.dist.local_rank)
        if self.device.type == "cuda":
            torch.backends.cudnn.benchmark = True  # fixed crop size: let cuDNN pick its kernels once
        self.out = Path(config.out)

        self.model = (model if model is not None else build_model(config)).to(self.device)
        self.network: nn.Module = self.model
        if self.dist.distributed:
            from torch.nn.parallel import DistributedDataParallel

            for name in _probe_unused_parameters(self.model, config.max_disp, self.device):
                self.model.get_parameter(name).requires_grad_(False)
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.network = DistributedDataParallel(self.model, device_ids=ids)
        # Every parameter goes to Adam (frozen ones get no gradient and stay put), so one- and
        # many-process checkpoints share a layout.
        self.optimizer = torch.optim.Adam(
            self.model.parameters(), lr=config.lr, betas=ADAM_BETAS, weight_decay=config.weight_decay
        )

        dataset = train_dataset if train_dataset is not None else build_train_dataset(config, world_size=self.dist.world_size)
        self.train_dataset = dataset
        self.sampler = EpochSampler(dataset, self.dist.world_size, self.dist.rank, config.seed)
        self.steps_per_epoch = len(self.sampler) // config.batch_size
        if self.steps_per_epoch < 1:
            raise ValueError(
                f"the training set has {len(dataset)} pairs, fewer than one batch ({config.batch_size} per process x "
                f"{self.dist.world_size} processes)"
            )
        self.total_steps = config.steps if config.steps is not None else config.schedule_value("epochs") * self.steps_per_epoch
        self.loader = DataLoader(
            ItemSeededDataset(dataset, config.seed),
            batch_size=config.batch_size,
            sampler=self.sampler,
            num_workers=config.workers,
            persistent_workers=config.workers > 0,
            pin_memory=self.device.type == "cuda",
            drop_last=True,
        )
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, make_lr_lambda(config, self.steps_per_epoch, self.total_steps)
        )
        self.loss_fn = LTNetLoss(config.max_disp, rounding=config.warp_rounding)
        # Validation runs on rank 0 alone; the other ranks wait for it.
        self.validating = val_dataset is not None or config.has_validation
        if val_dataset is None and self.dist.is_main:
            val_dataset = build_val_dataset(config)
        self.val_dataset = val_dataset

        self.step = 0
        self.elapsed_s = 0.0
        self.best: dict[str, Any] | None = None
        self.resumed_from: Path | None = None
        self._consecutive_skips = 0
        self.log = _CsvLog(self.out / "log.csv", LOG_COLUMNS)
        self.val_log = _CsvLog(self.out / "val.csv", VAL_COLUMNS)
        if config.resume:
            self._resume(config.resume)

    # -- state -----------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """The full training state (what ``last.pt`` holds)."""
        metadata = self.model.metadata() if hasattr(self.model, "metadata") else {}
        return {
            "format": TRAIN_CHECKPOINT_FORMAT,
            "state_dict": self.model.state_dict(),
            "metadata": metadata,
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "step": self.step,
            "elapsed_s": self.elapsed_s,
            "best": self.best,
            "world_size": self.dist.world_size,
            "rng": _rng_state(),
            "config": self.config.to_dict(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore a state written by :meth:`state_dict`."""
        self.model.load_state_dict(state["state_dict"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        self.step = int(state["step"])
        self.elapsed_s = float(state.get("elapsed_s", 0.0))
        self.best = state.get("best")
        _set_rng_state(state["rng"])

    def save_checkpoint(self, path: str | os.PathLike | None = None) -> Path:
        """Write the training state atomically (rank 0 only); default ``out/last.pt``."""
        path = Path(path) if path is not None else self.out / LAST_CHECKPOINT
        if self.dist.is_main:
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_torch_save(self.state_dict(), path)
        return path

    def _save_snapshot(self) -> None:
        """``step_<N>.pt``; the oldest go beyond ``keep_snapshots`` (disk stays bounded)."""
        self.save_checkpoint(self.out / SNAPSHOT_PATTERN.format(self.step))
        if self.dist.is_main and self.config.keep_snapshots:
            for old in sorted(self.out.glob("step_*.pt"))[: -self.config.keep_snapshots]:
                old.unlink()

    def _resume(self, resume: str) -> None:
        if resume == "auto":
            found = find_resume_checkpoint(self.out)
            if found is None:
                return  # nothing to resume: a fresh start
            path, state = found
        else:
            path = Path(resume)
            if not path.is_file():
                raise FileNotFoundError(f"--resume: no such checkpoint: {path}")
            state = _load_training_checkpoint(path)
        previous = state.get("config", {})
        changed = [
            f"{key} {previous[key]!r} -> {getattr(self.config, key)!r}"
            for key in ("dataset", "max_disp", "batch_size", "crop", "lr", "schedule", "seed")
            if key in previous and previous[key] != self.config.to_dict()[key]
        ]
        if changed and self.dist.is_main:
            warnings.warn(f"resume: the config differs from the checkpoint's: {'; '.join(changed)}", stacklevel=3)
        self.load_state_dict(state)
        self.resumed_from = path
        if self.dist.is_main:
            # Steps after the checkpoint will be run again: drop their log rows.
            self.log.truncate_after(self.step)
            self.val_log.truncate_after(self.step)

    # -- training --------------------------------------------------------------------------

    def _train_step(self, batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        device = self.device
        left = batch["left"].to(device, non_blocking=True)
        right = batch["right"].to(device, non_blocking=True)
        targets = {k: batch[k].to(device, non_blocking=True) for k in _LOSS_KEYS if k in batch}
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=self.config.precision == "bf16"):
            outputs = self.network(left, right)
        loss, parts = self.loss_fn([o.float() for o in outputs], targets)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        params = [p for p in self.model.parameters() if p.grad is not None]
        if self.config.grad_clip is not None:
            norm = torch.nn.utils.clip_grad_norm_(params, self.config.grad_clip)
        else:
            norm = torch.nn.utils.get_total_norm([p.grad for p in params])
        # The gradients are the same on every rank after DDP's all-reduce: so is this decision.
        finite = bool(torch.isfinite(norm))
        if finite:
            self.optimizer.step()
            self._consecutive_skips = 0
        else:
            self._consecutive_skips += 1
            if self._consecutive_skips >= MAX_CONSECUTIVE_SKIPS:
                raise FloatingPointError(
                    f"ltnet train: {MAX_CONSECUTIVE_SKIPS} steps in a row with a non-finite gradient (step "
                    f"{self.step + 1}); lower --lr or check the data"
                )
        self.scheduler.step()
        return {"loss": loss.detach(), **parts, "grad_norm": norm.detach(), "skipped": norm.new_tensor(0.0 if finite else 1.0)}

    def fit(self) -> dict[str, Any]:
        """Train to ``total_steps`` (or until SIGTERM / SIGINT, after a checkpoint).

        Returns:
            The summary (also ``out/summary.json``): steps, completed, elapsed time, the last
            logged row, the best validation and the weights files.
        """
        config = self.config
        if self.dist.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
            _write_json(self.out / "config.json", self._run_info())
        if self.step >= self.total_steps:
            return self._finish(completed=True)

        from tqdm import tqdm

        writer = self._tensorboard()
        bar = tqdm(
            total=self.total_steps, initial=self.step, desc="ltnet train", unit="step", dynamic_ncols=True,
            mininterval=PROGRESS_INTERVAL_S, disable=not (config.progress and self.dist.is_main), file=sys.stderr,
        )
        stop = _StopRequest()
        window: dict[str, torch.Tensor] = {}
        window_steps, window_start = 0, time.perf_counter()
        last_row: dict[str, Any] = {}
        self.network.train()
        stopped = False
        try:
            with stop.installed():
                while self.step < self.total_steps and not stopped:
                    epoch, offset = divmod(self.step, self.steps_per_epoch)
                    self.sampler.set_position(epoch, offset * config.batch_size)
                    for batch in self.loader:
                        lr = self.optimizer.param_groups[0]["lr"]
                        parts = self._train_step(batch)
                        self.step += 1
                        window_steps += 1
                        for key, value in parts.items():
                            window[key] = window.get(key, 0.0) + value.float()
                        at_end = self.step >= self.total_steps
                        if self.step % config.log_every == 0 or at_end:
                            now = time.perf_counter()
                            self.elapsed_s += now - window_start
                            last_row = self._log_window(window, window_steps, now - window_start, epoch, lr)
                            bar.set_postfix(loss=f"{last_row['loss']:.3f}", epe=f"{last_row['epe']:.2f}", pairs_s=f"{last_row['pairs_per_s']:.2f}", refresh=False)
                            if writer is not None:
                                for key in ("loss", "epe", "lr", "pairs_per_s", *OUTPUT_NAMES):
                                    writer.add_scalar(f"train/{key}", last_row[key], self.step)
                            window, window_steps, window_start = {}, 0, time.perf_counter()
                        # Every rank must stop at the same step (the next one would wait forever
                        # in DDP's all-reduce): agree on it, a one-number all-reduce per step.
                        stopped = self.dist.any(stop.requested, self.device)
                        bar.update(1)
                        if self.step % config.checkpoint_every == 0 and not at_end:
                            self.save_checkpoint()
                        if config.snapshot_every and self.step % config.snapshot_every == 0:
                            self._save_snapshot()
                        if self.validating and config.val_every and self.step % config.val_every == 0 and not at_end:
                            started = time.perf_counter()
                            self.validate(writer)
                            window_start += time.perf_counter() - started  # throughput counts training only
                        if stopped or at_end:
                            break
        finally:
            bar.close()
            if writer is not None:
                writer.close()
        if window_steps:
            self.elapsed_s += time.perf_counter() - window_start
        return self._finish(completed=self.step >= self.total_steps, last_row=last_row)

    def _log_window(self, window: Mapping[str, torch.Tensor], steps: int, seconds: float, epoch: int, lr: float) -> dict[str, Any]:
        keys = sorted(window)
        values = self.dist.mean(torch.stack([window[k] / steps for k in keys])).cpu()
        row: dict[str, Any] = {k: float(v) for k, v in zip(keys, values)}
        row["skipped"] = row.get("skipped", 0.0) * steps
        row.update(
            step=self.step, epoch=epoch, lr=lr,
            pairs_per_s=steps * self.config.batch_size * self.dist.world_size / max(seconds, 1e-9),
            s_per_step=seconds / steps, elapsed_s=self.elapsed_s,
        )
        if self.dist.is_main:
            self.log.append(row)
        return row

    def _tensorboard(self):
        if not (self.config.tensorboard and self.dist.is_main):
            return None
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            warnings.warn("--tensorboard: the tensorboard package is not installed; logging to log.csv only", stacklevel=2)
            return None
        return SummaryWriter(str(self.out / "tensorboard"))

    def validate(self, writer: Any = None) -> dict[str, float] | None:
        """Evaluate on the validation set (rank 0; the others wait); keeps ``best.pt``."""
        result = None
        if self.dist.is_main and self.val_dataset is not None:
            from .evaluate import evaluate_model

            evaluation = evaluate_model(
                self.model, self.val_dataset, max_disp=self.config.max_disp, device=self.device, limit=self.config.val_limit
            )
            self.network.train()
            result = evaluation.mean
            self.val_log.append({"step": self.step, **result})
            if writer is not None:
                for key in ("epe", "bad1", "bad3", "d1"):
                    writer.add_scalar(f"val/{key}", result[key], self.step)
            if math.isfinite(result["epe"]) and (self.best is None or result["epe"] < self.best["epe"]):
                self.best = {"epe": result["epe"], "step": self.step}
                if hasattr(self.model, "save"):
                    _save_weights_atomically(self.model, self.out / BEST_WEIGHTS)
        self.dist.barrier()
        return result

    def _sync_buffers(self) -> None:
        """Give every rank rank 0's buffers (BN statistics). DDP broadcasts them at the start of
        each forward, so after the last step each rank still holds its own batch's update."""
        if self.dist.distributed:
            for buffer in self.model.buffers():
                dist.broadcast(buffer, src=0)

    def _finish(self, completed: bool, last_row: Mapping[str, Any] | None = None) -> dict[str, Any]:
        self._sync_buffers()
        if completed and self.validating:
            self.validate()
        self.save_checkpoint()
        final = self.out / FINAL_WEIGHTS
        if completed and self.dist.is_main and hasattr(self.model, "save"):
            _save_weights_atomically(self.model, final)
        summary = {
            "completed": completed,
            "step": self.step,
            "total_steps": self.total_steps,
            "steps_per_epoch": self.steps_per_epoch,
            "elapsed_s": round(self.elapsed_s, 3),
            "world_size": self.dist.world_size,
            "resumed_from": None if self.resumed_from is None else str(self.resumed_from),
            "last": dict(last_row or {}),
            "best": self.best,
            "last_checkpoint": str(self.out / LAST_CHECKPOINT),
            "final_weights": str(final) if completed else None,
            "best_weights": str(self.out / BEST_WEIGHTS) if self.best else None,
        }
        if self.dist.is_main:
            _write_json(self.out / "summary.json", summary)
        self.dist.barrier()
        return summary

    def _run_info(self) -> dict[str, Any]:
        import ltnet

        return {
            "config": self.config.to_dict(),
            "world_size": self.dist.world_size,
            "device": str(self.device),
            "threads": torch.get_num_threads(),
            "train_pairs": len(self.train_dataset),
            "steps_per_epoch": self.steps_per_epoch,
            "total_steps": self.total_steps,
            "torch": torch.__version__,
            "ltnet": getattr(ltnet, "__version__", "unknown"),
        }

    def close(self) -> None:
        """Leave the process group if this trainer joined it."""
        self.dist.close()
