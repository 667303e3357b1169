"""The training loop: Adam, an lr schedule, resumable checkpoints, logs, signals, DDP.

One :class:`Trainer` serves one process and many: under ``torchrun`` (``WORLD_SIZE`` > 1 in the
environment) it joins the process group (:mod:`~ltnet.train.distributed`), wraps the model in
DistributedDataParallel and shards the data with an :class:`~ltnet.train.data.EpochSampler`.
``batch_size`` is per process; only rank 0 writes files.

What it minimises is an objective (:mod:`~ltnet.train.objectives`; default: LTNet's supervised
loss) and how it validates is a scorer (:mod:`~ltnet.train.scorers`; default: EPE / bad-x,
``best.pt`` the lowest EPE's): both are arguments, so another training mode reuses the
checkpoints (:mod:`~ltnet.train.checkpoints`), resume, logs and progress bar
(:mod:`~ltnet.train.run_log`), signal handling and DDP of this loop.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn
from torch.utils.data import DataLoader, Dataset

from ltnet._version import __version__
from ltnet.model.optimize import to_channels_last

from . import checkpoints as ckpt
from .averaging import WeightAverage
from .config import ADAM_BETAS, TrainConfig
from .data import EpochSampler, ItemSeededDataset, build_train_dataset, build_val_dataset
from .distributed import DistributedContext, device_type, resolve_device, threads_per_process, unused_parameters
from .objectives import Objective, SupervisedObjective
from .run_log import RunLog, StepWindow, log_columns, write_json
from .schedules import make_lr_lambda
from .scorers import DisparityScorer, Scorer

__all__ = ["Trainer", "build_model", "MAX_CONSECUTIVE_SKIPS"]

# Give up after this many consecutive steps with a non-finite gradient (diverged, or bad data).
MAX_CONSECUTIVE_SKIPS = 20
# The fast path's layout (config.channels_last): every 2-D convolution channels-last; the 3-D
# hourglass stays channels-first. Chosen by bench.train (docs/training_speed.md).
TRAIN_CHANNELS_LAST_MIN_CHANNELS = 1
TRAIN_CHANNELS_LAST_DIMS = (2,)
# The attributes the trainer reads from its objective and its scorer.
_OBJECTIVE_ATTRIBUTES = ("train_mode", "components", "progress")
_SCORER_ATTRIBUTES = ("name", "columns", "scalars")


def build_model(config: TrainConfig) -> nn.Module:
    """A fresh LTNet for ``config``: seeded, optionally from ImageNet or a checkpoint.

    ``init_weights`` (ours or published) is loaded into a model built with the config's
    ``warp_rounding``; ``init_imagenet`` fills the backbone (torchvision's MobileNetV2 file).
    """
    from ltnet.model import LTNet, load_imagenet_weights, load_weights_into

    torch.manual_seed(config.seed)
    if config.model == "fast":
        from ltnet.model.fast import FastLTNet

        model = FastLTNet(
            max_disp=config.max_disp,
            reference_ops=config.reference_ops,
            features=config.fast_features,
            context=config.fast_context,
            refine_channels=config.fast_refine,
            **({"hourglass_channels": config.fast_hourglass} if config.fast_hourglass else {}),
        )
    else:
        model = LTNet(max_disp=config.max_disp, warp_rounding=config.warp_rounding, reference_ops=config.reference_ops)
    if config.init_imagenet:
        load_imagenet_weights(model.feature, config.init_imagenet)
    if config.init_weights:
        load_weights_into(model, config.init_weights, "--init-weights")
    return model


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
        print(
            f"\nltnet train: signal {signum}: saving a checkpoint after this step (again to stop now)", file=sys.stderr
        )

    @contextmanager
    def installed(self) -> Iterator[_StopRequest]:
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


def _check_interface(value: Any, what: str, attributes: tuple[str, ...], call: str) -> None:
    if not callable(value):
        raise TypeError(f"Trainer: {what} must be callable as {call}, got {type(value).__name__}")
    missing = [name for name in attributes if not hasattr(value, name)]
    if missing:
        raise TypeError(f"Trainer: {what} {type(value).__name__} has no attribute {', '.join(map(repr, missing))}")


class Trainer:
    """Train LTNet with one config, in one process or as one rank of a torchrun job.

    Args:
        config: the run (see :class:`~ltnet.train.config.TrainConfig`).
        model: the network (default: :func:`build_model`); anything with LTNet's interface
            (what the objective calls) and ``save(path)``.
        train_dataset: the training set (default: :func:`~ltnet.train.data.build_train_dataset`).
        val_dataset: the validation set (default: :func:`~ltnet.train.data.build_val_dataset`,
            possibly None).
        objective: what each step minimises, ``objective(model, batch) -> (loss, components)``
            (see :mod:`~ltnet.train.objectives`). Default: the supervised
            :class:`~ltnet.train.objectives.SupervisedObjective` of ``config``.
        scorer: how a validation scores the model, ``scorer(model, dataset, device) -> dict``;
            its ``name`` picks ``best.pt`` (see :mod:`~ltnet.train.scorers`). Default: the
            EPE / bad-x :class:`~ltnet.train.scorers.DisparityScorer` of ``config``.

    Raises:
        TypeError: ``objective`` or ``scorer`` lacks the interface (the message names it).
        ValueError: the training set is smaller than one batch, or ``--device cuda`` without CUDA.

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
        *,
        objective: Objective | None = None,
        scorer: Scorer | None = None,
    ) -> None:
        self.config = config
        self.objective = objective if objective is not None else SupervisedObjective.from_config(config)
        self.scorer = scorer if scorer is not None else DisparityScorer.from_config(config)
        _check_interface(
            self.objective, "objective", _OBJECTIVE_ATTRIBUTES, "objective(model, batch) -> (loss, components)"
        )
        _check_interface(self.scorer, "scorer", _SCORER_ATTRIBUTES, "scorer(model, dataset, device) -> dict")
        threads = config.threads if config.threads is not None else threads_per_process()
        if threads is not None:
            torch.set_num_threads(threads)
        self.dist = DistributedContext.from_env(device_type(config.device))
        self.device = resolve_device(config.device, self.dist.local_rank)
        if self.device.type == "cuda":
            torch.backends.cudnn.benchmark = True  # fixed crop size: let cuDNN pick its kernels once
        self.out = Path(config.out)

        self.model = (model if model is not None else build_model(config)).to(self.device)
        if config.channels_last and self.device.type == "cpu":
            # The fast path on CPUs: oneDNN's channels-last convolutions, forward and backward
            # (measured in bench.train); layout only, the values stay.
            to_channels_last(self.model, TRAIN_CHANNELS_LAST_MIN_CHANNELS, TRAIN_CHANNELS_LAST_DIMS)
        self.network: nn.Module = self.model
        # The weights validated and written to best.pt / final.pt: the average when there is one.
        self.average = WeightAverage(self.model, config.ema_decay) if config.ema_decay else None
        if self.dist.distributed:
            from torch.nn.parallel import DistributedDataParallel

            for name in unused_parameters(self.model, config.max_disp, self.device, self.objective.train_mode):
                self.model.get_parameter(name).requires_grad_(False)
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.network = DistributedDataParallel(self.model, device_ids=ids)
        # Every parameter goes to Adam (frozen ones get no gradient and stay put), so one- and
        # many-process checkpoints share a layout.
        self.optimizer = torch.optim.Adam(
            self.model.parameters(), lr=config.lr, betas=ADAM_BETAS, weight_decay=config.weight_decay
        )

        dataset = (
            train_dataset if train_dataset is not None else build_train_dataset(config, world_size=self.dist.world_size)
        )
        self.train_dataset = dataset
        self.sampler = EpochSampler(dataset, self.dist.world_size, self.dist.rank, config.seed)
        self.steps_per_epoch = len(self.sampler) // config.batch_size
        if self.steps_per_epoch < 1:
            raise ValueError(
                f"the training set has {len(dataset)} pairs, fewer than one batch ({config.batch_size} per process x "
                f"{self.dist.world_size} processes)"
            )
        self.total_steps = (
            config.steps if config.steps is not None else config.schedule_value("epochs") * self.steps_per_epoch
        )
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
        self.stopped_early = False
        self._validated_at: int | None = None
        self._last_row: dict[str, Any] = {}
        self.run_log = RunLog(
            self.out, log_columns(self.objective.components), ("step", *self.scorer.columns), self.dist.is_main
        )
        if config.resume:
            self._resume(config.resume)

    # -- state -----------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        """The full training state (what ``last.pt`` holds: :func:`~ltnet.train.checkpoints.training_state`)."""
        return ckpt.training_state(
            self.model,
            self.optimizer,
            self.scheduler,
            step=self.step,
            elapsed_s=self.elapsed_s,
            best=self.best,
            world_size=self.dist.world_size,
            config=self.config,
            average=self.average,
        )

    @property
    def weights(self) -> nn.Module:
        """The network that is validated and written to ``best.pt`` / ``final.pt``: the weight
        average with ``ema_decay``, else the trained model itself."""
        return self.average.model if self.average is not None else self.model

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore a state written by :meth:`state_dict`."""
        progress = ckpt.restore_training_state(state, self.model, self.optimizer, self.scheduler, self.average)
        self.step, self.elapsed_s, self.best = progress["step"], progress["elapsed_s"], progress["best"]

    def save_checkpoint(self, path: str | os.PathLike | None = None) -> Path:
        """Write the training state atomically (rank 0 only); default ``out/last.pt``."""
        path = Path(path) if path is not None else self.out / ckpt.LAST_CHECKPOINT
        if self.dist.is_main:
            path.parent.mkdir(parents=True, exist_ok=True)
            ckpt.atomic_torch_save(self.state_dict(), path)
        return path

    def _save_snapshot(self) -> None:
        """``step_<N>.pt``; the oldest go beyond ``keep_snapshots`` (disk stays bounded)."""
        self.save_checkpoint(self.out / ckpt.SNAPSHOT_PATTERN.format(self.step))
        if self.dist.is_main and self.average is not None and hasattr(self.average.model, "save"):
            ckpt.save_weights_atomically(self.average.model, self.out / ckpt.AVERAGE_SNAPSHOT_PATTERN.format(self.step))
        if self.dist.is_main:
            ckpt.prune_snapshots(self.out, self.config.keep_snapshots)

    def _resume(self, resume: str) -> None:
        found = ckpt.resume_checkpoint(resume, self.out)
        if found is None:
            return  # nothing to resume: a fresh start
        path, state = found
        changed = ckpt.config_changes(state.get("config", {}), self.config)
        if changed and self.dist.is_main:
            warnings.warn(f"resume: the config differs from the checkpoint's: {'; '.join(changed)}", stacklevel=3)
        self.load_state_dict(state)
        self.resumed_from = path
        # Steps after the checkpoint will be run again: drop their log rows.
        self.run_log.truncate_after(self.step)

    # -- training --------------------------------------------------------------------------

    def _set_training_mode(self) -> None:
        """Train or eval mode, as the objective asks (eval keeps BatchNorm statistics frozen)."""
        self.network.train(self.objective.train_mode)

    def _due(self, every: int) -> bool:
        """Whether a periodic action of period ``every`` steps falls on this step (0: never)."""
        return bool(every) and self.step % every == 0

    def fit(self) -> dict[str, Any]:
        """Train to ``total_steps`` (or until SIGTERM / SIGINT, after a checkpoint).

        Returns:
            The summary (also ``out/summary.json``): steps, completed, elapsed time, the last
            logged row, the best validation and the weights files.
        """
        config = self.config
        if self.dist.is_main:
            self.out.mkdir(parents=True, exist_ok=True)
            write_json(self.out / "config.json", self._run_info())
        if self.step >= self.total_steps:
            return self._finish(completed=True)

        stop, window = _StopRequest(), StepWindow()
        self._last_row = {}
        self.run_log.open(self.total_steps, self.step, progress=config.progress, tensorboard=config.tensorboard)
        self._set_training_mode()
        try:
            with stop.installed():
                stopped = False
                while self.step < self.total_steps and not stopped:
                    stopped = self._run_epoch(stop, window)
        finally:
            self.run_log.close()
        if window.steps:
            self.elapsed_s += window.seconds()
        return self._finish(completed=self.step >= self.total_steps or self.stopped_early, last_row=self._last_row)

    def _run_epoch(self, stop: _StopRequest, window: StepWindow) -> bool:
        """The rest of the current epoch (from where the step count puts it); True when a stop
        was requested, False at the end of the epoch or of the run."""
        epoch, offset = divmod(self.step, self.steps_per_epoch)
        self.sampler.set_position(epoch, offset * self.config.batch_size)
        for batch in self.loader:
            lr = self.optimizer.param_groups[0]["lr"]
            window.add(self._train_step(batch))
            self.step += 1
            stopped = self._after_step(epoch, lr, stop, window)
            if stopped or self.step >= self.total_steps:
                return stopped
        return False

    def _train_step(self, batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        """One optimiser step on ``batch``: the objective's loss, backward, clipping, Adam, the
        schedule. A step with a non-finite gradient norm is skipped (too many in a row raise)."""
        loss, parts = self.objective(self.network, batch)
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
            if self.average is not None:
                self.average.update(self.model)
            self._consecutive_skips = 0
        else:
            self._consecutive_skips += 1
            if self._consecutive_skips >= MAX_CONSECUTIVE_SKIPS:
                raise FloatingPointError(
                    f"ltnet train: {MAX_CONSECUTIVE_SKIPS} steps in a row with a non-finite gradient (step "
                    f"{self.step + 1}); lower --lr or check the data"
                )
        self.scheduler.step()
        return {
            "loss": loss.detach(),
            **parts,
            "grad_norm": norm.detach(),
            "skipped": norm.new_tensor(0.0 if finite else 1.0),
        }

    def _after_step(self, epoch: int, lr: float, stop: _StopRequest, window: StepWindow) -> bool:
        """The periodic actions after a step: log row, stop agreement, checkpoint, snapshot,
        validation. Returns whether every rank stops here."""
        config = self.config
        at_end = self.step >= self.total_steps
        if self._due(config.log_every) or at_end:
            self._log_row(window, epoch, lr)
        stopped = self._stop_agreed(stop)
        self.run_log.advance()
        if self._due(config.checkpoint_every) and not at_end:
            self.save_checkpoint()
        if self._due(config.snapshot_every):
            self._save_snapshot()
        if self.validating and self._due(config.val_every) and not at_end:
            started = time.perf_counter()
            self.validate()
            window.pause(time.perf_counter() - started)  # throughput counts training only
            if self.dist.any(self._no_progress_for(config.patience), self.device):
                self.stopped_early = stopped = True
        return stopped

    def _no_progress_for(self, patience: int) -> bool:
        """Whether ``patience`` validations (> 0) have passed since the best one (rank 0 knows)."""
        if not patience or self.best is None:
            return False
        return self.step - int(self.best["step"]) >= patience * self.config.val_every

    def _stop_agreed(self, stop: _StopRequest) -> bool:
        """Whether any rank was asked to stop. Every rank must stop at the same step (the next
        one would wait forever in DDP's all-reduce): agree on it, a one-number all-reduce per step."""
        return self.dist.any(stop.requested, self.device)

    def _log_row(self, window: StepWindow, epoch: int, lr: float) -> None:
        """A row of ``log.csv`` (the window's means over the ranks), the progress bar, TensorBoard."""
        seconds = window.seconds()
        self.elapsed_s += seconds
        steps = window.steps
        keys = sorted(window.sums)
        values = self.dist.mean(torch.stack([window.sums[k] / steps for k in keys])).cpu()
        row: dict[str, Any] = {k: float(v) for k, v in zip(keys, values)}
        row["skipped"] = row.get("skipped", 0.0) * steps
        row.update(
            step=self.step,
            epoch=epoch,
            lr=lr,
            pairs_per_s=steps * self.config.batch_size * self.dist.world_size / max(seconds, 1e-9),
            s_per_step=seconds / steps,
            elapsed_s=self.elapsed_s,
        )
        progress = self.objective.progress
        postfix = {
            "loss": f"{row['loss']:.3f}",
            **{k: f"{row[k]:.2f}" for k in progress},
            "pairs_s": f"{row['pairs_per_s']:.2f}",
        }
        others = [k for k in self.objective.components if k not in progress]
        self.run_log.train_row(row, postfix, ("loss", *progress, "lr", "pairs_per_s", *others))
        self._last_row = row
        window.reset()

    def validate(self) -> dict[str, float] | None:
        """Score the model on the validation set (rank 0; the others wait); keeps ``best.pt``,
        the weights of the lowest score ``scorer.name``."""
        result = None
        if self.dist.is_main and self.val_dataset is not None:
            result = self.scorer(self.weights, self.val_dataset, self.device)
            self._set_training_mode()
            self.run_log.val_row(self.step, result, self.scorer.scalars)
            self._keep_if_best(result[self.scorer.name])
        self._validated_at = self.step
        self.dist.barrier()
        return result

    def _keep_if_best(self, score: float) -> None:
        name = self.scorer.name
        if math.isfinite(score) and (self.best is None or score < self.best[name]):
            self.best = {name: score, "step": self.step}
            if hasattr(self.weights, "save"):
                ckpt.save_weights_atomically(self.weights, self.out / ckpt.BEST_WEIGHTS)

    def _finish(self, completed: bool, last_row: Mapping[str, Any] | None = None) -> dict[str, Any]:
        self.dist.broadcast_buffers(self.model)
        if completed and self.validating and self._validated_at != self.step:
            self.validate()
        self.save_checkpoint()
        final = self.out / ckpt.FINAL_WEIGHTS
        if completed and self.dist.is_main and hasattr(self.weights, "save"):
            ckpt.save_weights_atomically(self.weights, final)
        summary = {
            "completed": completed,
            "stopped_early": self.stopped_early,
            "step": self.step,
            "total_steps": self.total_steps,
            "steps_per_epoch": self.steps_per_epoch,
            "elapsed_s": round(self.elapsed_s, 3),
            "world_size": self.dist.world_size,
            "resumed_from": None if self.resumed_from is None else str(self.resumed_from),
            "last": dict(last_row or {}),
            "best": self.best,
            "last_checkpoint": str(self.out / ckpt.LAST_CHECKPOINT),
            "final_weights": str(final) if completed else None,
            "best_weights": str(self.out / ckpt.BEST_WEIGHTS) if self.best else None,
        }
        if self.dist.is_main:
            write_json(self.out / "summary.json", summary)
        self.dist.barrier()
        return summary

    def _run_info(self) -> dict[str, Any]:
        return {
            "config": self.config.to_dict(),
            "world_size": self.dist.world_size,
            "device": str(self.device),
            "threads": torch.get_num_threads(),
            "train_pairs": len(self.train_dataset),
            "steps_per_epoch": self.steps_per_epoch,
            "total_steps": self.total_steps,
            "torch": torch.__version__,
            "ltnet": __version__,
        }

    def close(self) -> None:
        """Leave the process group if this trainer joined it."""
        self.dist.close()
