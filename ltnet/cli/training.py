"""What the commands that train share (``ltnet train``, ``distill``, ``cross-validate``): their
options, the :class:`~ltnet.train.config.TrainConfig` / :class:`~ltnet.train.config.DistillConfig`
built from the parsed options, and the summary line.

Training options may also come from a TOML file (``--config FILE``, see
:mod:`ltnet.train.config`); options given on the command line win: these commands' parsers
(:func:`new_training_parser`) leave an option that is not given out of the parsed args, and the
help shows the config field's default. The configs are built from the parsed options named like
their fields (:func:`~ltnet.cli.options.fields_from_args`), no field written again here.
Choices come from their homes (:mod:`ltnet.model.constants`, :mod:`ltnet.train.config`).

Importing this module imports :mod:`ltnet.train.config` (no torch).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path
from typing import Any

from ..model.constants import SIZE_MULTIPLE, WARP_ROUNDINGS
from ..train.config import (
    ADAM_BETAS,
    DEVICES,
    SCHEDULES,
    DistillConfig,
    TrainConfig,
    make_config,
    make_distill_config,
)
from .options import (
    add_data_options,
    add_device,
    add_max_disp,
    add_model,
    add_no_progress,
    add_precision,
    add_threads,
    add_water_options,
    fields_from_args,
    key_value,
    new_parser,
    shown,
)

__all__ = [
    "CONFIG_DEFAULTS",
    "IMAGENET_WEIGHTS_ENV",
    "IMAGENET_WEIGHTS_FILE",
    "new_training_parser",
    "add_training_options",
    "add_distill_options",
    "config_from_args",
    "distill_config",
    "resolve_imagenet_weights",
    "print_summary",
    "is_main",
]

# --init-imagenet without a path: $LTNET_IMAGENET_WEIGHTS, else where torchvision caches the file.
IMAGENET_WEIGHTS_ENV = "LTNET_IMAGENET_WEIGHTS"
IMAGENET_WEIGHTS_FILE = "mobilenet_v2-b0353104.pth"
DEFAULT_IMAGENET = "default"

# The defaults of the options that set a TrainConfig / DistillConfig field, by field name.
CONFIG_DEFAULTS: dict[str, Any] = {
    f.name: f.default
    for config in (TrainConfig, DistillConfig)
    for f in dataclasses.fields(config)
    if f.default is not dataclasses.MISSING
}


def new_training_parser(subparsers: argparse._SubParsersAction, name: str, **kwargs: Any) -> argparse.ArgumentParser:
    """The subcommand ``name`` of a command that reads ``--config``: options left out stay
    absent from the parsed args, their help shows the config fields' defaults."""
    return new_parser(subparsers, name, config_defaults=CONFIG_DEFAULTS, **kwargs)


def resolve_imagenet_weights(value: str) -> str:
    """The ImageNet MobileNetV2 file for ``--init-imagenet [PATH]``.

    Without a PATH: ``$LTNET_IMAGENET_WEIGHTS``, else torchvision's cache
    (``<torch hub dir>/checkpoints/mobilenet_v2-b0353104.pth``).

    Raises:
        FileNotFoundError: the file does not exist.
    """
    if value != DEFAULT_IMAGENET:
        path = Path(value)
    elif os.environ.get(IMAGENET_WEIGHTS_ENV):
        path = Path(os.environ[IMAGENET_WEIGHTS_ENV])
    else:
        import torch

        path = Path(torch.hub.get_dir()) / "checkpoints" / IMAGENET_WEIGHTS_FILE
    if not path.is_file():
        raise FileNotFoundError(
            f"--init-imagenet: no such file: {path} (give the path of torchvision's {IMAGENET_WEIGHTS_FILE}, or set "
            f"{IMAGENET_WEIGHTS_ENV})"
        )
    return str(path)


def _schedule_help() -> str:
    """``--schedule``'s help, the presets' lengths and decays read from SCHEDULES."""
    presets = [
        f"{name}: {preset['epochs']} epochs, lr x {shown(preset['gamma'])} after epochs {shown(preset['milestones'])}"
        for name, preset in SCHEDULES.items()
        if "epochs" in preset
    ]
    return "constant / cosine (step-based); multistep (--milestones, --gamma); " + "; ".join(presets)


def add_training_options(parser: argparse.ArgumentParser) -> None:
    """The options of every command that trains (train, distill, cross-validate)."""
    parser.add_argument("--config", metavar="FILE", help="TOML file of options (command-line options win)")
    add_data_options(parser)
    data = parser.add_argument_group("augmentation")
    data.add_argument(
        "--crop", nargs=2, type=int, metavar=("H", "W"), help=f"training crop, multiples of {SIZE_MULTIPLE}"
    )
    data.add_argument("--occlusion-prob", type=float, metavar="P", help="right-image occlusion patch probability")
    data.add_argument("--no-jitter", dest="jitter", action="store_false", help="no colour jitter")
    data.add_argument(
        "--synthetic-length", type=int, metavar="N", help="distinct synthetic scenes (omitted: one per training sample)"
    )

    val = parser.add_argument_group("validation (best.pt = the best EPE)")
    val.add_argument("--val-dataset", metavar="NAME", help="validation dataset (omitted: --dataset)")
    val.add_argument("--val-data-root", metavar="DIR", help="its folder (omitted: --data-root)")
    val.add_argument("--val-list", metavar="FILE", help="its list file")
    val.add_argument(
        "--val-dataset-arg",
        dest="val_dataset_args",
        action="append",
        type=key_value,
        metavar="KEY=VALUE",
        help="its constructor arguments (e.g. split=val)",
    )
    val.add_argument("--val-every", type=int, metavar="N", help="validate every N steps, 0: only at the end")
    val.add_argument("--val-limit", type=int, metavar="N", help="validate on the first N pairs")
    val.add_argument(
        "--patience", type=int, metavar="N", help="stop once N validations in a row did not beat the best (0: never)"
    )

    model = parser.add_argument_group("model")
    add_max_disp(model)
    add_model(model, training=True)
    model.add_argument(
        "--fast-features",
        choices=("mobilenet", "plain"),
        help="the fast model's features: mobilenet (starts from the default weights' backbone) or plain (faster)",
    )
    model.add_argument(
        "--fast-context",
        type=int,
        choices=(0, 1, 2),
        help="the fast model's hourglass levels below 1/16 (1/32, 1/64): reach across large textureless surfaces",
    )
    model.add_argument(
        "--fast-hourglass",
        type=int,
        nargs=3,
        metavar=("C4", "C8", "C16"),
        help="the fast model's hourglass channels at 1/4, 1/8, 1/16 (omitted: 32 48 64)",
    )
    model.add_argument(
        "--fast-refine",
        type=int,
        metavar="C",
        help="the fast model's half-resolution refinement, C channels wide (omitted: 0, none)",
    )
    model.add_argument(
        "--init-imagenet",
        nargs="?",
        const=DEFAULT_IMAGENET,
        metavar="PATH",
        help=f"initialise the backbone from torchvision's ImageNet {IMAGENET_WEIGHTS_FILE} (no PATH: "
        f"${IMAGENET_WEIGHTS_ENV} or torchvision's cache)",
    )
    model.add_argument("--init-weights", metavar="PATH", help="start from a checkpoint (ltnet's or a published one)")
    model.add_argument("--warp-rounding", choices=WARP_ROUNDINGS, help="LRR forward-warp rounding")
    model.add_argument(
        "--reference-ops", action="store_true", help="plain-torch operators instead of the native kernels"
    )

    opt = parser.add_argument_group(f"optimisation (Adam, betas {' / '.join(map(str, ADAM_BETAS))})")
    opt.add_argument("--steps", type=int, metavar="N", help="optimiser steps (wins over --epochs)")
    opt.add_argument("--epochs", type=int, metavar="N", help="epochs (omitted: the schedule preset's)")
    opt.add_argument("--batch-size", type=int, metavar="B", help="pairs per step and process")
    opt.add_argument("--lr", type=float, metavar="LR", help="initial learning rate")
    opt.add_argument("--schedule", choices=tuple(SCHEDULES), help=_schedule_help())
    opt.add_argument(
        "--milestones",
        nargs="+",
        type=float,
        metavar="EPOCH",
        help="epochs after which lr *= gamma (omitted: the preset's)",
    )
    opt.add_argument("--gamma", type=float, help="lr decay factor at each milestone (omitted: the preset's)")
    opt.add_argument("--warmup-steps", type=int, metavar="N", help="linear warm-up steps")
    opt.add_argument("--min-lr", type=float, metavar="LR", help="final lr of the cosine schedule")
    opt.add_argument(
        "--cycle-steps", type=int, metavar="N", help="restart the cosine schedule every N steps (0: no restarts)"
    )
    opt.add_argument("--weight-decay", type=float, metavar="W", help="Adam weight decay")
    opt.add_argument("--grad-clip", type=float, metavar="NORM", help="clip the gradient norm (omitted: no clipping)")
    opt.add_argument(
        "--loss-beta",
        type=float,
        metavar="PX",
        help="where the smooth-L1 loss turns linear, pixels (the paper's 1; smaller: closer to L1)",
    )
    opt.add_argument(
        "--ema-decay",
        type=float,
        metavar="DECAY",
        help="validate and write the exponential moving average of the weights (e.g. 0.999; 0: none)",
    )

    run = parser.add_argument_group("run")
    run.add_argument("--out", metavar="DIR", help="output folder")
    run.add_argument("--checkpoint-every", type=int, metavar="N", help="write OUT/last.pt every N steps")
    run.add_argument(
        "--snapshot-every", type=int, metavar="N", help="also write OUT/step_<N>.pt every N steps, 0: never"
    )
    run.add_argument("--keep-snapshots", type=int, metavar="K", help="keep the newest K snapshots, 0: all")
    run.add_argument("--log-every", type=int, metavar="N", help="a row of OUT/log.csv every N steps")
    run.add_argument(
        "--resume",
        nargs="?",
        const="auto",
        metavar="CKPT",
        help="resume from CKPT, or without it from OUT/last.pt or the newest snapshot (fresh start if none)",
    )
    run.add_argument("--workers", type=int, metavar="N", help="DataLoader worker processes")
    add_threads(run)
    run.add_argument("--seed", type=int, help="seed of initialisation, data order and augmentation")
    add_device(run, DEVICES)
    add_precision(run, training=True)
    run.add_argument(
        "--no-channels-last",
        dest="channels_last",
        action="store_false",
        help="keep the convolutions channels-first (the plain path; the fast path is channels-last)",
    )
    add_no_progress(run)
    run.add_argument("--tensorboard", action="store_true", help="also log to OUT/tensorboard (needs tensorboard)")


def add_distill_options(parser: argparse.ArgumentParser, required: bool) -> None:
    group = parser.add_argument_group("distillation (stage 1: teacher labels, stage 2: ground truth)")
    group.add_argument(
        "--teacher-labels", metavar="DIR", required=required, help="folder of <sample name>.pfm teacher labels"
    )
    add_water_options(group)
    group.add_argument(
        "--label-png-scale", type=float, metavar="S", help="pixels per unit of PNG labels (omitted: by bit depth)"
    )
    group.add_argument("--stage1-steps", type=int, metavar="N", help="stage 1 steps")
    group.add_argument(
        "--stage1-epochs",
        type=int,
        metavar="N",
        help=f"stage 1 epochs (omitted, and no --stage1-steps: {DistillConfig.PAPER_STAGE1_EPOCHS}, the paper's)",
    )
    group.add_argument("--stage2-steps", type=int, metavar="N", help="stage 2 steps")
    group.add_argument(
        "--stage2-epochs",
        type=int,
        metavar="N",
        help=f"stage 2 epochs (omitted, and no --stage2-steps: {DistillConfig.PAPER_STAGE2_EPOCHS}, the paper's)",
    )
    group.add_argument("--stage2-lr", type=float, metavar="LR", help="stage 2 learning rate")


def _train_overrides(args: argparse.Namespace) -> dict[str, Any]:
    overrides = fields_from_args(TrainConfig, args)
    for key in ("dataset_args", "val_dataset_args"):
        if key in overrides:
            overrides[key] = dict(overrides[key])
    if "crop" in overrides:
        overrides["crop"] = tuple(overrides["crop"])
    if "init_imagenet" in overrides:
        overrides["init_imagenet"] = resolve_imagenet_weights(overrides["init_imagenet"])
    return overrides


def config_from_args(args: argparse.Namespace, require_length: bool = True) -> TrainConfig:
    """The :class:`~ltnet.train.config.TrainConfig` of parsed training options (``--config``
    file first, then the options given)."""
    return make_config(getattr(args, "config", None), _train_overrides(args), require_length)


def distill_config(args: argparse.Namespace) -> DistillConfig:
    """The :class:`~ltnet.train.config.DistillConfig` of parsed distillation options (``--config``
    file first, then the options given)."""
    return make_distill_config(getattr(args, "config", None), fields_from_args(DistillConfig, args))


def is_main() -> bool:
    return int(os.environ.get("RANK", "0")) == 0


def print_summary(command: str, summary: dict[str, Any]) -> None:
    if not is_main():
        return
    if summary["completed"]:
        weights = summary["final_weights"]
        best = summary.get("best")
        extra = ""
        if best:  # {<the scorer's name>: value, "step": N}
            name = next(key for key in best if key != "step")
            extra = (
                f"; best validation {name.upper()} {best[name]:.3f} at step {best['step']} ({summary['best_weights']})"
            )
        print(f"ltnet {command}: {summary['step']} steps in {summary['elapsed_s']:.1f} s; weights {weights}{extra}")
    else:
        print(
            f"ltnet {command}: stopped at step {summary['step']} of {summary['total_steps']}; resume with --resume "
            f"({summary['last_checkpoint']})",
            file=sys.stderr,
        )
