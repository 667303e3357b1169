"""Training configuration: defaults, a TOML file, then command-line options, in that order.

A TOML file holds the :class:`TrainConfig` fields by name (``-`` or ``_``), with the tables
``[dataset_args]`` / ``[val_dataset_args]`` for dataset constructor arguments and ``[distill]``
for :class:`DistillConfig`::

    dataset = "list"
    list = "lists/train.txt"          # or list_file
    data_root = "/data/usvinland"
    crop = [320, 640]
    max_disp = 192
    batch_size = 4
    schedule = "usvinland"            # 600 epochs, lr / 10 at epoch 300
    out = "runs/usv"

    [dataset_args]
    png_scale = 0.19607843            # 50 / 255

    [distill]
    teacher_labels = "labels/croco"
    stage2_lr = 1e-4

Options given on the command line override the file. Paths stay as written (relative to the
working directory).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomllib

from ltnet.model.constants import DEFAULT_MAX_DISP, DISP_MULTIPLE, MODELS, SIZE_MULTIPLE, WARP_ROUNDINGS
from ltnet.precision import PRECISION_CHOICES

__all__ = [
    "TrainConfig",
    "DistillConfig",
    "AdaptConfig",
    "SCHEDULES",
    "ADAM_BETAS",
    "DEVICES",
    "CROSS_VALIDATION_FOLDS",
    "CROSS_VALIDATION_SEED",
    "load_toml",
    "make_config",
    "make_distill_config",
    "parse_key_value",
]

# Learning-rate schedules. The paper's presets decay at epoch boundaries ("after 10 epochs"):
# SceneFlow (and Spring) 32 epochs, lr halved after epochs 10, 14, 18, 22, 26; USVInland
# 600 epochs, lr / 10 after epoch 300. "constant" and "cosine" are step-based (synthetic data).
SCHEDULES: dict[str, dict[str, Any]] = {
    "constant": {},
    "cosine": {},
    "multistep": {"milestones": (), "gamma": 0.5},
    "sceneflow": {"epochs": 32, "milestones": (10, 14, 18, 22, 26), "gamma": 0.5},
    "spring": {"epochs": 32, "milestones": (10, 14, 18, 22, 26), "gamma": 0.5},
    "usvinland": {"epochs": 600, "milestones": (300,), "gamma": 0.1},
}

# The paper's optimiser: Adam with beta1 = 0.9, beta2 = 0.999.
ADAM_BETAS = (0.9, 0.999)
# Where training runs: "auto" is CUDA when available.
DEVICES = ("auto", "cpu", "cuda")
# k-fold cross-validation: the paper's USVInland protocol uses 5 random folds.
CROSS_VALIDATION_FOLDS = 5
CROSS_VALIDATION_SEED = 0


@dataclass
class TrainConfig:
    """Everything a training run needs (see :class:`ltnet.train.trainer.Trainer`).

    Attributes:
        dataset: dataset name for :func:`ltnet.data.datasets.build_dataset` ("list",
            "synthetic", "sceneflow", "usvinland", "spring", "kitti2015", ...).
        data_root: the dataset's root folder (list files: the folder paths are relative to).
        list_file: the list file of ``dataset="list"`` (lines ``left right disparity``).
        dataset_args: further dataset constructor arguments (``split``, ``fold``, ``png_scale``...).
        val_dataset, val_list, val_data_root, val_dataset_args: an optional validation set
            (each defaults to its training counterpart; one of them must be given to validate).
        val_every: validate every N steps and at the end (0: only when a validation set is
            given, at the end). The best EPE's weights go to ``best.pt``.
        val_limit: validate on the first N pairs only.
        patience: stop early once this many validations in a row brought no better score than
            the best (0: never); the run then counts as completed.
        crop: (h, w) training crop, multiples of 32, w >= max_disp.
        occlusion_prob: probability of the right-image occlusion patch.
        jitter: asymmetric colour jitter.
        synthetic_length: number of distinct synthetic scenes (default: one per training sample).
        max_disp: disparity range in pixels, a multiple of 32.
        model: the network: "default" (LTNet as published) or "fast" (the
            real-time :class:`~ltnet.model.fast.FastLTNet`, whose weights are tied to max_disp).
        fast_features: the fast model's feature extractor, "mobilenet" or "plain"
            (:data:`ltnet.model.fast.FEATURES`).
        fast_context: the fast model's hourglass levels below 1/16, 0, 1 or 2.
        fast_hourglass: the fast model's hourglass channels at 1/4, 1/8, 1/16 (None:
            :data:`ltnet.model.fast.HOURGLASS_CHANNELS`).
        fast_refine: the fast model's half-resolution refinement width, 0 for none.
        warp_rounding: the LRR forward warp's rounding, "nearest" or "floor".
        reference_ops: use the plain-torch operators instead of the native kernels.
        init_imagenet: torchvision's ImageNet MobileNetV2 file to initialise the backbone.
        init_weights: a checkpoint (ltnet's or published) to start from (fine-tuning).
        steps: optimiser steps (takes precedence over epochs).
        epochs: passes over the training set (default: the schedule preset's).
        batch_size: pairs per step and process (DDP: the global batch is world_size times it).
        lr: initial learning rate.
        schedule: one of :data:`SCHEDULES`.
        milestones: epochs after which the lr is multiplied by ``gamma`` (default: the preset's).
        gamma: the decay factor (default: the preset's).
        warmup_steps: linear warm-up steps.
        min_lr: the cosine schedule's final lr.
        cycle_steps: the cosine schedule restarts from ``lr`` every N steps (warm restarts,
            SGDR); 0: one cosine over the whole run.
        weight_decay: Adam's L2 penalty.
        grad_clip: clip the gradient norm to this (None: no clipping).
        loss_beta: where the supervised smooth-L1 loss turns from quadratic to linear, in pixels
            (the paper's 1.0; smaller weighs sub-pixel errors more, towards a plain L1).
        out: output folder (checkpoints, log.csv, config.json, summary.json).
        checkpoint_every: write ``last.pt`` every N steps (and at the end).
        snapshot_every: also keep ``step_<N>.pt`` every N steps (0: never).
        keep_snapshots: keep only the newest N snapshots (0: all).
        log_every: log a row of ``log.csv`` every N steps.
        resume: a checkpoint to resume from, or "auto" (``out/last.pt`` or the newest snapshot
            that loads; a fresh start when there is none).
        workers: DataLoader worker processes (0: load in the training process).
        threads: torch intra-op threads (None: torch's default).
        seed: seeds the initialisation, the data order and the augmentations.
        device: "auto" (CUDA when available), "cpu" or "cuda".
        precision: "fp32", "bf16" for the forward pass under bfloat16 autocast (the losses,
            the disparity regressions and the optimiser stay float32), or "auto": bf16 where the
            device runs it natively, fp32 elsewhere (:func:`ltnet.precision.autocast_precision`).
            bf16 is about 1.5x faster on CPUs with AMX (1.98 vs 3.08 s per step at 2x192x384)
            and far slower where it is emulated.
        ema_decay: keep an exponential moving average of the weights with this decay (e.g.
            0.999; 0: none). The average is what validation scores and what ``best.pt``,
            ``final.pt`` and ``ema_step_<N>.pt`` (beside each snapshot) hold.
        channels_last: on the CPU, keep the 2-D convolutions' weights, and so the activations
            they make, channels-last (:func:`ltnet.model.optimize.to_channels_last`): the same
            numbers to float rounding, faster steps (``python -m bench.train``).
        progress: show the tqdm bar.
        tensorboard: also log to TensorBoard (``out/tensorboard``) when it is installed.
    """

    dataset: str | None = None
    data_root: str | None = None
    list_file: str | None = None
    dataset_args: dict[str, Any] = field(default_factory=dict)
    val_dataset: str | None = None
    val_list: str | None = None
    val_data_root: str | None = None
    val_dataset_args: dict[str, Any] = field(default_factory=dict)
    val_every: int = 0
    val_limit: int | None = None
    patience: int = 0
    crop: tuple[int, int] = (256, 512)
    occlusion_prob: float = 0.5
    jitter: bool = True
    synthetic_length: int | None = None
    max_disp: int = DEFAULT_MAX_DISP
    model: str = "default"
    fast_features: str = "mobilenet"
    fast_context: int = 0
    fast_hourglass: tuple[int, int, int] | None = None
    fast_refine: int = 0
    warp_rounding: str = "nearest"
    reference_ops: bool = False
    init_imagenet: str | None = None
    init_weights: str | None = None
    steps: int | None = None
    epochs: int | None = None
    batch_size: int = 8
    lr: float = 1e-3
    schedule: str = "constant"
    milestones: tuple[float, ...] | None = None
    gamma: float | None = None
    warmup_steps: int = 0
    min_lr: float = 0.0
    cycle_steps: int = 0
    weight_decay: float = 0.0
    grad_clip: float | None = None
    loss_beta: float = 1.0
    out: str = "runs/train"
    checkpoint_every: int = 500
    snapshot_every: int = 5000
    keep_snapshots: int = 5
    log_every: int = 10
    resume: str | None = None
    workers: int = 0
    threads: int | None = None
    seed: int = 0
    device: str = "auto"
    precision: str = "fp32"
    ema_decay: float = 0.0
    channels_last: bool = True
    progress: bool = True
    tensorboard: bool = False

    @property
    def has_validation(self) -> bool:
        """Whether a validation set is configured."""
        return bool(self.val_dataset or self.val_list or self.val_data_root or self.val_dataset_args)

    def schedule_value(self, key: str) -> Any:
        """``milestones`` / ``gamma`` / ``epochs``: this config's value or the schedule preset's."""
        value = getattr(self, key)
        return SCHEDULES[self.schedule].get(key) if value is None else value

    def replace(self, require_length: bool = True, **changes: Any) -> TrainConfig:
        """A validated copy with some fields changed."""
        return make_config(None, {**self.to_dict(), **changes}, require_length)

    def to_dict(self) -> dict[str, Any]:
        """JSON- and TOML-friendly dict of every field (tuples become lists)."""
        out = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            out[f.name] = (
                list(value) if isinstance(value, tuple) else (dict(value) if isinstance(value, dict) else value)
            )
        return out

    def validate(self, require_length: bool = True) -> None:
        """Raise ValueError naming the first bad option.

        Args:
            require_length: steps or epochs must be known (distillation sets them per stage).
        """
        if not self.dataset:
            raise ValueError("no dataset: give --dataset (e.g. list, synthetic, sceneflow, usvinland)")
        if self.dataset.lower() == "list" and not self.list_file:
            raise ValueError("--dataset list needs --list FILE")
        if self.dataset.lower() not in ("list", "synthetic") and not self.data_root:
            raise ValueError(f"--dataset {self.dataset} needs --data-root DIR")
        _positive_multiple("max-disp", self.max_disp, DISP_MULTIPLE)
        if len(self.crop) != 2:
            raise ValueError(f"--crop must be H W, got {self.crop}")
        for name, side in zip(("height", "width"), self.crop):
            _positive_multiple(f"crop {name}", side, SIZE_MULTIPLE)
        if self.crop[1] < self.max_disp:
            raise ValueError(f"--crop width ({self.crop[1]}) must be >= --max-disp ({self.max_disp})")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"--schedule must be one of {sorted(SCHEDULES)}, got {self.schedule!r}")
        if self.warp_rounding not in WARP_ROUNDINGS:
            raise ValueError(f"--warp-rounding must be one of {WARP_ROUNDINGS}, got {self.warp_rounding!r}")
        if self.model not in MODELS:
            raise ValueError(f"--model must be one of {MODELS}, got {self.model!r}")
        if self.fast_features not in ("mobilenet", "plain"):
            raise ValueError(f"--fast-features must be 'mobilenet' or 'plain', got {self.fast_features!r}")
        if self.fast_context not in (0, 1, 2):
            raise ValueError(f"--fast-context must be 0, 1 or 2, got {self.fast_context!r}")
        if self.fast_hourglass is not None and (
            len(self.fast_hourglass) != 3 or not all(c > 0 for c in self.fast_hourglass)
        ):
            raise ValueError(f"--fast-hourglass must be 3 positive channel counts, got {self.fast_hourglass!r}")
        if self.fast_refine < 0:
            raise ValueError(f"--fast-refine must be 0 (none) or a positive channel count, got {self.fast_refine!r}")
        if self.device not in DEVICES:
            raise ValueError(f"--device must be one of {DEVICES}, got {self.device!r}")
        if self.precision not in PRECISION_CHOICES:
            raise ValueError(f"--precision must be one of {PRECISION_CHOICES}, got {self.precision!r}")
        for name in (
            "steps",
            "epochs",
            "batch_size",
            "checkpoint_every",
            "log_every",
            "threads",
            "val_limit",
            "synthetic_length",
        ):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
        for name in ("snapshot_every", "keep_snapshots", "warmup_steps", "workers", "val_every"):
            if getattr(self, name) < 0:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 0, got {getattr(self, name)}")
        if require_length and self.steps is None and self.schedule_value("epochs") is None:
            raise ValueError(f"give --steps or --epochs (the {self.schedule!r} schedule has no preset length)")
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError(f"--lr must be > 0, got {self.lr}")
        if not 0 <= self.min_lr <= self.lr:
            raise ValueError(f"--min-lr must be in [0, lr={self.lr}], got {self.min_lr}")
        if not 0 <= self.occlusion_prob <= 1:
            raise ValueError(f"--occlusion-prob must be in [0, 1], got {self.occlusion_prob}")
        gamma = self.schedule_value("gamma")
        if gamma is not None and not gamma > 0:
            raise ValueError(f"--gamma must be > 0, got {gamma}")
        if self.grad_clip is not None and not self.grad_clip > 0:
            raise ValueError(f"--grad-clip must be > 0, got {self.grad_clip}")
        if not (self.loss_beta > 0 and math.isfinite(self.loss_beta)):
            raise ValueError(f"--loss-beta must be > 0 (pixels), got {self.loss_beta}")
        if self.weight_decay < 0:
            raise ValueError(f"--weight-decay must be >= 0, got {self.weight_decay}")
        if self.patience < 0:
            raise ValueError(f"--patience must be >= 0 (0: never stop early), got {self.patience}")
        if self.patience and not self.val_every:
            raise ValueError("--patience needs --val-every N (validations to count)")
        if self.cycle_steps < 0:
            raise ValueError(f"--cycle-steps must be >= 0 (0: no restarts), got {self.cycle_steps}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ValueError(f"--ema-decay must be in [0, 1) (0: no average), got {self.ema_decay}")
        for name in ("init_imagenet", "init_weights"):
            path = getattr(self, name)
            if path is not None and not Path(path).is_file():
                raise FileNotFoundError(f"--{name.replace('_', '-')}: no such file: {path}")


@dataclass
class DistillConfig:
    """The paper's two-stage distillation (see :mod:`ltnet.train.distill`).

    Attributes:
        teacher_labels: folder of teacher disparities, one per training image, named
            ``<sample name>.pfm`` (or ``.npy`` / ``.png``); ``ltnet teacher-labels`` writes them.
        water_masks: optional folder of water masks ``<sample name>.png`` (non-zero = water),
            for datasets whose samples carry no ``water`` map.
        exclude_water: leave water pixels unsupervised in stage 1 (the paper removes them).
        label_png_scale: pixels per unit of PNG labels (default: by bit depth).
        stage1_steps, stage1_epochs: length of stage 1 (default: 300 epochs, the paper's).
        stage2_steps, stage2_epochs: length of stage 2 (default: 50 epochs).
        stage2_lr: stage 2's learning rate (the paper: 1e-4). Stage 1 uses the training lr.
    """

    teacher_labels: str | None = None
    water_masks: str | None = None
    exclude_water: bool = True
    label_png_scale: float | None = None
    stage1_steps: int | None = None
    stage1_epochs: int | None = None
    stage2_steps: int | None = None
    stage2_epochs: int | None = None
    stage2_lr: float = 1e-4

    # The paper: 300 epochs on teacher labels, then 50 on ground truth.
    PAPER_STAGE1_EPOCHS = 300
    PAPER_STAGE2_EPOCHS = 50

    def stage_length(self, stage: int) -> dict[str, int | None]:
        """``{"steps": ..., "epochs": ...}`` of stage 1 or 2 (the paper's epochs by default)."""
        steps, epochs = (
            (self.stage1_steps, self.stage1_epochs) if stage == 1 else (self.stage2_steps, self.stage2_epochs)
        )
        if steps is None and epochs is None:
            epochs = self.PAPER_STAGE1_EPOCHS if stage == 1 else self.PAPER_STAGE2_EPOCHS
        return {"steps": steps, "epochs": None if steps is not None else epochs}

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def validate(self) -> None:
        if not self.teacher_labels:
            raise ValueError("distillation needs --teacher-labels DIR")
        if not Path(self.teacher_labels).is_dir():
            raise FileNotFoundError(f"--teacher-labels: no such folder: {self.teacher_labels}")
        if self.water_masks is not None and not Path(self.water_masks).is_dir():
            raise FileNotFoundError(f"--water-masks: no such folder: {self.water_masks}")
        for name in ("stage1_steps", "stage1_epochs", "stage2_steps", "stage2_epochs"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {value}")
        if not self.stage2_lr > 0:
            raise ValueError(f"--stage2-lr must be > 0, got {self.stage2_lr}")


@dataclass(frozen=True)
class AdaptConfig:
    """The options of ``ltnet adapt`` (:func:`ltnet.train.adapt_folder.adapt_to_folder`): self-supervised
    fine-tuning on a folder of unlabelled pairs. Their one home (the CLI's defaults and the
    function's come from here).

    Attributes:
        steps: the most Adam steps.
        lr: Adam's learning rate (the network in eval mode: BatchNorm statistics stay).
        batch_size: pairs per step.
        crop: (h, w) training crop, shrunk to the images when they are smaller.
        max_disp: the disparity range, any N >= 1 (as ``ltnet predict`` takes it); the network
            adapts at the next multiple of 32, its weights do not depend on the range.
        held_out: the fraction of the pairs held out to choose the weights (at least one pair).
        val_every: score the held-out pairs every N steps.
        patience: stop after N scores in a row without a better one (0: never).
        weight_change_penalty: weight of the L2 pull towards the starting weights.
        precision: "fp32", "bf16" autocast, or "auto" (bf16 where the device runs it natively).
        seed: the split, the crops and their order.
    """

    steps: int = 300
    lr: float = 5e-5
    batch_size: int = 1
    crop: tuple[int, int] = (256, 512)
    max_disp: int = DEFAULT_MAX_DISP
    held_out: float = 0.25
    val_every: int = 25
    patience: int = 4
    weight_change_penalty: float = 1e-3
    precision: str = "auto"
    seed: int = 0

    def validate(self) -> None:
        """Raise ValueError naming the option that is out of range."""
        for name in ("steps", "batch_size", "val_every"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if self.patience < 0:
            raise ValueError(f"--patience must be >= 0, got {self.patience}")
        if not self.lr > 0:
            raise ValueError(f"--lr must be > 0, got {self.lr}")
        if not 0 < self.held_out < 1:
            raise ValueError(f"--held-out must be in (0, 1), got {self.held_out}")
        if not self.weight_change_penalty >= 0:
            raise ValueError(f"--weight-change-penalty must be >= 0, got {self.weight_change_penalty}")
        if self.precision not in PRECISION_CHOICES:
            raise ValueError(f"--precision must be one of {', '.join(PRECISION_CHOICES)}, got {self.precision!r}")
        if isinstance(self.max_disp, bool) or not isinstance(self.max_disp, int) or self.max_disp < 1:
            raise ValueError(f"--max-disp must be a positive int (pixels), got {self.max_disp!r}")
        for value in self.crop:
            _positive_multiple("crop", value, SIZE_MULTIPLE)


def _positive_multiple(name: str, value: Any, multiple: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < multiple or value % multiple:
        raise ValueError(f"--{name} must be a positive multiple of {multiple}, got {value!r}")


# Field converters: TOML and argparse give the right kinds mostly; these normalise the rest.
_INT = {
    "val_every",
    "val_limit",
    "synthetic_length",
    "max_disp",
    "fast_context",
    "fast_refine",
    "steps",
    "epochs",
    "batch_size",
    "warmup_steps",
    "cycle_steps",
    "patience",
    "checkpoint_every",
    "snapshot_every",
    "keep_snapshots",
    "log_every",
    "workers",
    "threads",
    "seed",
    "stage1_steps",
    "stage1_epochs",
    "stage2_steps",
    "stage2_epochs",
}
_FLOAT = {
    "occlusion_prob",
    "lr",
    "gamma",
    "min_lr",
    "weight_decay",
    "grad_clip",
    "loss_beta",
    "ema_decay",
    "stage2_lr",
    "label_png_scale",
}
_BOOL = {"jitter", "reference_ops", "progress", "tensorboard", "exclude_water", "channels_last"}
_DICT = {"dataset_args", "val_dataset_args"}
_ALIASES = {"list": "list_file", "val_list_file": "val_list"}


def _convert(name: str, value: Any) -> Any:
    if value is None:
        return None
    try:
        if name in _INT:
            if isinstance(value, bool) or (isinstance(value, float) and not value.is_integer()):
                raise TypeError
            return int(value)
        if name in _FLOAT:
            return float(value)
        if name in _BOOL:
            if not isinstance(value, bool):
                raise TypeError
            return value
        if name in _DICT:
            if not isinstance(value, Mapping):
                raise TypeError
            return dict(value)
        if name in ("crop", "fast_hourglass"):
            return tuple(int(v) for v in value)
        if name == "milestones":
            return tuple(float(v) for v in value)
        return str(value)
    except (TypeError, ValueError):
        raise ValueError(f"config: {name} has a value of the wrong kind: {value!r}") from None


def _normalise(raw: Mapping[str, Any], known: set[str], where: str) -> dict[str, Any]:
    out = {}
    for key, value in raw.items():
        name = _ALIASES.get(key.replace("-", "_"), key.replace("-", "_"))
        if name not in known:
            raise ValueError(f"{where}: unknown option {key!r} (known: {', '.join(sorted(known))})")
        out[name] = _convert(name, value)
    return out


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML config file into a dict (the ``[distill]`` table stays nested).

    Raises:
        FileNotFoundError: no such file.
        ValueError: the file is not valid TOML.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"config: no such file: {path}")
    try:
        with open(path, "rb") as file:
            return tomllib.load(file)
    except tomllib.TOMLDecodeError as error:
        raise ValueError(f"config: {path} is not valid TOML: {error}") from None


_TRAIN_FIELDS = {f.name for f in dataclasses.fields(TrainConfig)}
_DISTILL_FIELDS = {f.name for f in dataclasses.fields(DistillConfig)}


def make_config(
    toml: str | Path | Mapping[str, Any] | None = None,
    overrides: Mapping[str, Any] | None = None,
    require_length: bool = True,
) -> TrainConfig:
    """Build and validate a :class:`TrainConfig`.

    Args:
        toml: a TOML file, an already loaded dict, or None.
        overrides: fields that win over the file (the command-line options that were given).
        require_length: steps or epochs must be known (False for distillation's base config).

    Returns:
        The validated config.

    Raises:
        ValueError: an unknown option or a bad value (the message names it).
    """
    raw = dict(load_toml(toml) if isinstance(toml, (str, Path)) else (toml or {}))
    raw.pop("distill", None)
    values = _normalise(raw, _TRAIN_FIELDS, "config file")
    values.update(_normalise(dict(overrides or {}), _TRAIN_FIELDS, "options"))
    # None means "not given": every field that may be None defaults to None.
    config = TrainConfig(**{k: v for k, v in values.items() if v is not None})
    config.validate(require_length)
    return config


def make_distill_config(
    toml: str | Path | Mapping[str, Any] | None = None, overrides: Mapping[str, Any] | None = None
) -> DistillConfig:
    """Build and validate a :class:`DistillConfig` from a TOML file's ``[distill]`` table and options."""
    raw = dict(load_toml(toml) if isinstance(toml, (str, Path)) else (toml or {}))
    table = raw.get("distill", {})
    if not isinstance(table, Mapping):
        raise ValueError("config file: [distill] must be a table")
    values = _normalise(table, _DISTILL_FIELDS, "config file [distill]")
    values.update(_normalise(dict(overrides or {}), _DISTILL_FIELDS, "options"))
    config = DistillConfig(**{k: v for k, v in values.items() if v is not None})
    config.validate()
    return config


def parse_key_value(text: str) -> tuple[str, Any]:
    """Parse ``KEY=VALUE`` (``--dataset-arg``): VALUE is read as a TOML value when it is one
    (``fold=2``, ``water=false``, ``subset=["driving"]``), else kept as a string.

    Raises:
        ValueError: no ``=``.
    """
    key, sep, value = text.partition("=")
    if not sep or not key.strip():
        raise ValueError(f"expected KEY=VALUE, got {text!r}")
    try:
        parsed = tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value
    return key.strip().replace("-", "_"), parsed
