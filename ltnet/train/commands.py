"""Command-line parsers and handlers: ``ltnet train``, ``evaluate``, ``distill``,
``teacher-labels``, ``cross-validate``, ``adapt``.

Each ``add_<name>_parser(subparsers)`` adds its subcommand and sets ``handler=`` the function
that runs it (``handler(args) -> exit code``), as :mod:`ltnet.cli` expects. Handlers only turn
options into library calls (:mod:`~ltnet.train.trainer`, :mod:`~ltnet.train.evaluate`,
:mod:`~ltnet.train.distill`) and import them inside the function, so building the parsers
imports no torch; user errors are raised as ValueError / OSError.

Training options may also come from a TOML file (``--config FILE``, see
:mod:`ltnet.train.config`); options given on the command line win.

One help convention for every command (:class:`_HelpFormatter`): an option's default is never
written in its help text but appended from where it is defined (the config dataclasses, or the
``default=`` of the option); options whose default is None say what happens when they are
omitted. Choices come from their homes (:mod:`ltnet.model.constants`, :mod:`ltnet.train.config`).
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path
from typing import Any

from ltnet.exit_codes import EXIT_INTERRUPTED, EXIT_OK
from ltnet.model.constants import DISP_MULTIPLE, MODELS, SIZE_MULTIPLE, WARP_ROUNDINGS
from ltnet.precision import PRECISION_CHOICES

from .config import (
    ADAM_BETAS,
    CROSS_VALIDATION_FOLDS,
    CROSS_VALIDATION_SEED,
    DEVICES,
    SCHEDULES,
    AdaptConfig,
    DistillConfig,
    TrainConfig,
    load_toml,
    make_config,
    make_distill_config,
    parse_key_value,
)

__all__ = [
    "add_train_parser",
    "add_evaluate_parser",
    "add_distill_parser",
    "add_teacher_labels_parser",
    "add_cross_validate_parser",
    "add_adapt_parser",
    "run_train",
    "run_evaluate",
    "run_distill",
    "run_teacher_labels",
    "run_cross_validate",
    "run_adapt",
    "config_from_args",
    "resolve_imagenet_weights",
]

# --init-imagenet without a path: $LTNET_IMAGENET_WEIGHTS, else where torchvision caches the file.
IMAGENET_WEIGHTS_ENV = "LTNET_IMAGENET_WEIGHTS"
IMAGENET_WEIGHTS_FILE = "mobilenet_v2-b0353104.pth"
_DEFAULT_IMAGENET = "default"
# The datasets of ltnet.data.datasets.DATASETS, for the help text (that module imports torch;
# tests check the two agree). The metrics tables likewise: ltnet.metrics.TABLE_COLUMNS.
_DATASET_NAMES = (
    "list",
    "synthetic",
    "sceneflow",
    "flyingthings3d",
    "driving",
    "monkaa",
    "usvinland",
    "spring",
    "kitti2012",
    "kitti2015",
    "middlebury2014",
    "eth3d",
)
_METRIC_TABLES = ("default", "spring")
# The defaults of the options that set a TrainConfig / DistillConfig field, by field name.
_CONFIG_DEFAULTS: dict[str, Any] = {
    f.name: f.default
    for config in (TrainConfig, DistillConfig)
    for f in dataclasses.fields(config)
    if f.default is not dataclasses.MISSING
}


def _shown(value: Any) -> str:
    """A default as the user would type it (``256 512``, ``0.001``)."""
    if isinstance(value, (tuple, list)):
        return " ".join(_shown(v) for v in value)
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions and epilogs keep their line breaks; every option that takes a value ends its
    help with ``(default: X)``: its ``default=``, or, for the options of the commands that read
    ``--config`` (their argparse default is SUPPRESS, so that a file's value stands), the config
    dataclass field's. None defaults are left to the help text ("omitted: ...")."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.nargs == 0 or not action.option_strings or "%(default)" in text:
            return text  # flags and positionals: nothing to show
        default = _CONFIG_DEFAULTS.get(action.dest) if action.default is argparse.SUPPRESS else action.default
        if default is None:
            return text
        return f"{text} (default: {_shown(default).replace('%', '%%')})"  # the help is %-formatted next


def _new_parser(
    subparsers: argparse._SubParsersAction, name: str, *, reads_config: bool, **kwargs: Any
) -> argparse.ArgumentParser:
    """The subcommand ``name`` with the one help convention.

    Args:
        reads_config: the command takes ``--config FILE``: an option left out is then absent
            from the parsed args (SUPPRESS), so the file's value stands.
    """
    if reads_config:
        kwargs["argument_default"] = argparse.SUPPRESS
    return subparsers.add_parser(name, formatter_class=_HelpFormatter, **kwargs)


def resolve_imagenet_weights(value: str) -> str:
    """The ImageNet MobileNetV2 file for ``--init-imagenet [PATH]``.

    Without a PATH: ``$LTNET_IMAGENET_WEIGHTS``, else torchvision's cache
    (``<torch hub dir>/checkpoints/mobilenet_v2-b0353104.pth``).

    Raises:
        FileNotFoundError: the file does not exist.
    """
    if value != _DEFAULT_IMAGENET:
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


def _key_value(text: str) -> tuple[str, Any]:
    try:
        return parse_key_value(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def _schedule_help() -> str:
    """``--schedule``'s help, the presets' lengths and decays read from SCHEDULES."""
    presets = [
        f"{name}: {preset['epochs']} epochs, lr x {_shown(preset['gamma'])} after epochs {_shown(preset['milestones'])}"
        for name, preset in SCHEDULES.items()
        if "epochs" in preset
    ]
    return "constant / cosine (step-based); multistep (--milestones, --gamma); " + "; ".join(presets)


def _add_data_options(parser: argparse.ArgumentParser, required: bool = False) -> None:
    data = parser.add_argument_group("data")
    data.add_argument("--dataset", metavar="NAME", required=required, help=", ".join(_DATASET_NAMES))
    data.add_argument(
        "--data-root", metavar="DIR", help="the dataset's folder (list files: what their paths are relative to)"
    )
    data.add_argument(
        "--list", dest="list_file", metavar="FILE", help="list file of --dataset list: lines 'left right disparity'"
    )
    data.add_argument(
        "--dataset-arg",
        dest="dataset_args",
        action="append",
        type=_key_value,
        metavar="KEY=VALUE",
        help="a dataset constructor argument, repeatable (e.g. split=train fold=2 png_scale=0.196)",
    )


def _add_training_options(parser: argparse.ArgumentParser) -> None:
    """The options of every command that trains (train, distill, cross-validate)."""
    parser.add_argument("--config", metavar="FILE", help="TOML file of options (command-line options win)")
    _add_data_options(parser)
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
        type=_key_value,
        metavar="KEY=VALUE",
        help="its constructor arguments (e.g. split=val)",
    )
    val.add_argument("--val-every", type=int, metavar="N", help="validate every N steps, 0: only at the end")
    val.add_argument("--val-limit", type=int, metavar="N", help="validate on the first N pairs")
    val.add_argument(
        "--patience", type=int, metavar="N", help="stop once N validations in a row did not beat the best (0: never)"
    )

    model = parser.add_argument_group("model")
    model.add_argument("--max-disp", type=int, metavar="D", help=f"disparity range, a multiple of {DISP_MULTIPLE}")
    model.add_argument(
        "--model",
        choices=MODELS,
        help="the network: default (LTNet as published) or fast (the real-time FastLTNet, docs/realtime.md)",
    )
    model.add_argument(
        "--fast-features",
        choices=("mobilenet", "plain"),
        help="the fast model's features: mobilenet (starts from the default weights' backbone) or plain (faster)",
    )
    model.add_argument(
        "--init-imagenet",
        nargs="?",
        const=_DEFAULT_IMAGENET,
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
    run.add_argument("--threads", type=int, metavar="N", help="torch threads per process (omitted: torch's default)")
    run.add_argument("--seed", type=int, help="seed of initialisation, data order and augmentation")
    run.add_argument("--device", choices=DEVICES, help="auto: CUDA when available")
    run.add_argument(
        "--precision",
        choices=PRECISION_CHOICES,
        help="bf16: forward pass under bfloat16 autocast, losses and optimiser in float32; auto: bf16 where native",
    )
    run.add_argument(
        "--no-channels-last",
        dest="channels_last",
        action="store_false",
        help="keep the convolutions channels-first (the plain path; the fast path is channels-last)",
    )
    run.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    run.add_argument("--tensorboard", action="store_true", help="also log to OUT/tensorboard (needs tensorboard)")


def _add_distill_options(parser: argparse.ArgumentParser, required: bool) -> None:
    group = parser.add_argument_group("distillation (stage 1: teacher labels, stage 2: ground truth)")
    group.add_argument(
        "--teacher-labels", metavar="DIR", required=required, help="folder of <sample name>.pfm teacher labels"
    )
    group.add_argument(
        "--water-masks", metavar="DIR", help="folder of <sample name>.png water masks (non-zero = water)"
    )
    group.add_argument(
        "--keep-water-labels",
        dest="exclude_water",
        action="store_false",
        help="supervise water pixels too (the paper removes them)",
    )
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
    fields = set(TrainConfig.__dataclass_fields__)
    overrides = {k: v for k, v in vars(args).items() if k in fields}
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


def _distill_config(args: argparse.Namespace) -> DistillConfig:
    fields = set(DistillConfig.__dataclass_fields__)
    return make_distill_config(getattr(args, "config", None), {k: v for k, v in vars(args).items() if k in fields})


def _set_threads(threads: int | None) -> None:
    if threads is not None:
        import torch

        if threads < 1:
            raise ValueError(f"--threads must be >= 1, got {threads}")
        torch.set_num_threads(threads)


def _is_main() -> bool:
    return int(os.environ.get("RANK", "0")) == 0


# ---------------------------------------------------------------------------- train


_TRAIN_EXAMPLES = """\
examples:
  ltnet train --dataset list --list train.txt --data-root data --steps 3000 --batch-size 2 \\
      --crop 256 512 --max-disp 192 --out runs/mine --init-imagenet mobilenet_v2-b0353104.pth
  ltnet train --dataset synthetic --steps 100000 --batch-size 2 --crop 256 512 --schedule cosine \\
      --workers 1 --threads 2 --checkpoint-every 200 --out runs/synthetic --resume
  torchrun --nproc_per_node 2 -m ltnet train ...the same options...
  ltnet train --config sceneflow.toml --resume

files in OUT: last.pt (resumable state; also loads as weights), step_<N>.pt, final.pt (weights),
best.pt (best validation EPE), log.csv, val.csv, config.json, summary.json"""


def add_train_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``ltnet train``: train LTNet (one process, or each rank of ``torchrun``)."""
    parser = _new_parser(
        subparsers,
        "train",
        reads_config=True,
        help="train LTNet on a dataset (CPU or GPU, one process or torchrun)",
        description="Train LTNet with Adam on a dataset; resumable, DDP under torchrun (--batch-size is per process).",
        epilog=_TRAIN_EXAMPLES,
    )
    _add_training_options(parser)
    parser.set_defaults(handler=run_train)
    return parser


def _print_summary(command: str, summary: dict[str, Any]) -> None:
    if not _is_main():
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


def run_train(args: argparse.Namespace) -> int:
    """Handler of ``ltnet train``."""
    from .trainer import Trainer

    config = config_from_args(args)
    trainer = Trainer(config)
    try:
        summary = trainer.fit()
    finally:
        trainer.close()
    _print_summary("train", summary)
    return EXIT_OK if summary["completed"] else EXIT_INTERRUPTED


# ---------------------------------------------------------------------------- evaluate


def add_evaluate_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``ltnet evaluate``: metrics of a weights file on a dataset."""
    parser = _new_parser(
        subparsers,
        "evaluate",
        reads_config=False,
        help="EPE, bad-1/2/3, D1 (Spring: 1px, D1, Abs) of weights on a dataset",
        description="Evaluate weights (ltnet's final.pt / last.pt / best.pt, or a published checkpoint) on full\n"
        "frames: prints the metrics table; --json writes per-image and mean metrics.",
        epilog="example:\n  ltnet evaluate --dataset list --list val.txt --data-root data \\\n"
        "      --weights runs/mine/final.pt --max-disp 192",
    )
    _add_data_options(parser, required=True)
    parser.add_argument("--weights", required=True, metavar="PATH", help="the checkpoint")
    parser.add_argument(
        "--max-disp",
        type=int,
        default=_CONFIG_DEFAULTS["max_disp"],
        metavar="D",
        help=f"disparity range, a multiple of {DISP_MULTIPLE}",
    )
    parser.add_argument("--json", type=Path, metavar="PATH", help="write per-image and mean metrics as JSON")
    parser.add_argument("--per-image", action="store_true", help="a table row per pair")
    parser.add_argument(
        "--include-water", action="store_true", help="score water pixels too (they are excluded otherwise)"
    )
    parser.add_argument("--all-disparities", action="store_true", help="score ground truth >= max-disp too")
    parser.add_argument("--metrics", choices=_METRIC_TABLES, help="table columns (omitted: by dataset)")
    parser.add_argument("--limit", type=int, metavar="N", help="the first N pairs only")
    parser.add_argument(
        "--workers", type=int, default=_CONFIG_DEFAULTS["workers"], metavar="N", help="DataLoader workers"
    )
    parser.add_argument("--threads", type=int, metavar="N", help="torch threads (omitted: torch's default)")
    parser.add_argument(
        "--device", choices=DEVICES, default=_CONFIG_DEFAULTS["device"], help="auto: CUDA when available"
    )
    parser.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    parser.set_defaults(handler=run_evaluate)
    return parser


def run_evaluate(args: argparse.Namespace) -> int:
    """Handler of ``ltnet evaluate``."""
    from ltnet.metrics import TABLE_COLUMNS

    _set_threads(args.threads)
    if not Path(args.weights).is_file():
        raise FileNotFoundError(f"--weights: no such file: {args.weights}")
    kwargs: dict[str, Any] = {}
    if args.metrics:
        kwargs["columns"] = TABLE_COLUMNS[args.metrics]
    try:
        result = _evaluate(args, kwargs)
    except KeyError as error:  # the weights do not fit LTNet: a user error
        raise ValueError(str(error).strip("'\"")) from None
    print(result.table(per_image=args.per_image))
    if args.json is not None:
        result.save_json(args.json)
    return EXIT_OK


def _evaluate(args: argparse.Namespace, kwargs: dict[str, Any]):
    from .evaluate import evaluate

    return evaluate(
        args.weights,
        args.dataset,
        data_root=args.data_root,
        list_file=args.list_file,
        dataset_args=dict(args.dataset_args or []),
        max_disp=args.max_disp,
        device=args.device,
        mask_max_disp=not args.all_disparities,
        exclude_water=not args.include_water,
        limit=args.limit,
        workers=args.workers,
        progress=args.progress and sys.stderr.isatty(),
        **kwargs,
    )


# ---------------------------------------------------------------------------- distill


def add_distill_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``ltnet distill``: the paper's two-stage distillation."""
    parser = _new_parser(
        subparsers,
        "distill",
        reads_config=True,
        help="two-stage distillation: teacher labels, then ground truth at lr 1e-4",
        description="Stage 1 trains on dense teacher labels (water removed) into OUT/stage1; stage 2 fine-tunes\n"
        "its best (with validation) or final weights on the ground truth at --stage2-lr into OUT/stage2.\n"
        "All training options apply to both stages (stage 2 replaces lr, length and init).",
        epilog="example:\n  ltnet teacher-labels --dataset list --list train.txt --data-root data \\\n"
        "      --teacher sgbm --out labels\n"
        "  ltnet distill --dataset list --list train.txt --data-root data --teacher-labels labels \\\n"
        "      --init-weights sceneflow.pt --crop 320 640 --stage1-epochs 300 --stage2-epochs 50 --out runs/distill",
    )
    _add_training_options(parser)
    _add_distill_options(parser, required=False)
    parser.set_defaults(handler=run_distill)
    return parser


def run_distill(args: argparse.Namespace) -> int:
    """Handler of ``ltnet distill``."""
    from .distill import run_distillation

    config = config_from_args(args, require_length=False)
    distill = _distill_config(args)
    result = run_distillation(config, distill)
    for stage in ("stage1", "stage2"):
        if result[stage] is not None:
            _print_summary(f"distill {stage}", result[stage])
    return EXIT_OK if result["weights"] is not None else EXIT_INTERRUPTED


# ---------------------------------------------------------------------------- teacher-labels


def add_teacher_labels_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``ltnet teacher-labels``: write one teacher disparity per training image."""
    parser = _new_parser(
        subparsers,
        "teacher-labels",
        reads_config=False,
        help="write teacher disparities (LTNet checkpoint, StereoSGBM or a Python function)",
        description="Write OUT/<sample name>.pfm for every pair of a dataset (inf = no label; water removed).\n"
        "--teacher: 'sgbm' (OpenCV StereoSGBM with a left-right check), an LTNet checkpoint file, or\n"
        "module:function taking (left, right) (H, W, 3) float32 RGB in [0, 1] and returning (H, W) disparity.",
        epilog="example:\n  ltnet teacher-labels --dataset usvinland --data-root USVInland \\\n"
        "      --teacher runs/big/final.pt --out labels",
    )
    _add_data_options(parser, required=True)
    parser.add_argument("--teacher", required=True, metavar="SPEC", help="sgbm | CHECKPOINT | module:function")
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="the label folder")
    parser.add_argument(
        "--max-disp", type=int, default=_CONFIG_DEFAULTS["max_disp"], metavar="D", help="disparity range"
    )
    parser.add_argument(
        "--water-masks", metavar="DIR", help="folder of <sample name>.png water masks (non-zero = water)"
    )
    parser.add_argument("--keep-water-labels", dest="exclude_water", action="store_false", help="do not remove water")
    parser.add_argument("--overwrite", action="store_true", help="replace existing labels (they are skipped otherwise)")
    parser.add_argument("--threads", type=int, metavar="N", help="torch threads (omitted: torch's default)")
    parser.add_argument(
        "--device",
        choices=DEVICES,
        default=_CONFIG_DEFAULTS["device"],
        help="where an LTNet teacher runs (auto: CUDA when available)",
    )
    parser.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    parser.set_defaults(handler=run_teacher_labels)
    return parser


def run_teacher_labels(args: argparse.Namespace) -> int:
    """Handler of ``ltnet teacher-labels``."""
    from ltnet.data.datasets import build_dataset

    from .data import dataset_kwargs
    from .distill import generate_teacher_labels, make_teacher

    _set_threads(args.threads)
    dataset = build_dataset(
        args.dataset, **dataset_kwargs(args.dataset, args.data_root, args.list_file, dict(args.dataset_args or []))
    )
    teacher = make_teacher(args.teacher, max_disp=args.max_disp, device=args.device)
    counts = generate_teacher_labels(
        dataset,
        args.out,
        teacher,
        exclude_water=args.exclude_water,
        water_masks=args.water_masks,
        overwrite=args.overwrite,
        progress=args.progress and sys.stderr.isatty(),
    )
    print(f"ltnet teacher-labels: wrote {counts['written']} labels to {args.out} ({counts['skipped']} existed)")
    return EXIT_OK


# ---------------------------------------------------------------------------- cross-validate


def add_cross_validate_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``ltnet cross-validate``: k-fold training and evaluation (the paper's USVInland protocol)."""
    parser = _new_parser(
        subparsers,
        "cross-validate",
        reads_config=True,
        help="k-fold cross-validation: train on k-1 folds, evaluate the held-out one, average",
        description="Split the dataset into --folds random folds (or use --fold-lists), train each fold into\n"
        "OUT/fold_<i> (with --teacher-labels: the two-stage distillation), evaluate on the held-out pairs,\n"
        "print one row per fold and the mean; OUT/cross_validation.json holds everything.",
        epilog="example:\n  ltnet cross-validate --dataset usvinland --data-root USVInland \\\n"
        "      --init-weights sceneflow.pt \\\n"
        "      --crop 320 640 --schedule usvinland --batch-size 8 --folds 5 --out runs/usv_cv",
    )
    _add_training_options(parser)
    folds = parser.add_argument_group("folds")
    folds.add_argument("--folds", type=int, default=CROSS_VALIDATION_FOLDS, metavar="K", help="number of folds")
    folds.add_argument("--fold-seed", type=int, default=CROSS_VALIDATION_SEED, help="seed of the random split")
    folds.add_argument(
        "--fold-lists",
        nargs=2,
        metavar=("TRAIN", "VAL"),
        help="list-file patterns with {k} (1..K) instead of the random split, e.g. train_{k}.txt val_{k}.txt",
    )
    _add_distill_options(parser, required=False)
    parser.set_defaults(handler=run_cross_validate)
    return parser


def run_cross_validate(args: argparse.Namespace) -> int:
    """Handler of ``ltnet cross-validate``."""
    from .evaluate import cross_validate

    file_distill = load_toml(args.config).get("distill", {}) if getattr(args, "config", None) else {}
    wants_distill = bool(
        getattr(args, "teacher_labels", None) or (isinstance(file_distill, dict) and file_distill.get("teacher_labels"))
    )
    config = config_from_args(args, require_length=not wants_distill)
    distill = _distill_config(args) if wants_distill else None
    if args.folds < 2:
        raise ValueError(f"--folds must be >= 2, got {args.folds}")
    result = cross_validate(
        config,
        folds=args.folds,
        fold_seed=args.fold_seed,
        distill=distill,
        fold_lists=tuple(args.fold_lists) if getattr(args, "fold_lists", None) else None,
    )
    if _is_main():
        print(result.table())
    return EXIT_OK


# ---------------------------------------------------------------------------- adapt

_ADAPT_DEFAULTS = AdaptConfig()
_ADAPT_EXAMPLES = """examples:
  ltnet adapt rig/left rig/right --out runs/my_rig
  ltnet adapt rig/left rig/right --out runs/my_rig --steps 600 --max-disp 128
  ltnet predict rig/left rig/right -o depth --weights runs/my_rig/adapted.pt

files in OUT: adapted.pt (the weights to use), start.pt (the starting weights), adapt_summary.json
(held-out photometric error before and after), adapt_options.json, and the trainer's last.pt
(resumable state), best.pt, log.csv, val.csv, summary.json"""


def add_adapt_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``ltnet adapt``: self-supervised fine-tuning on a folder of unlabelled pairs."""
    parser = _new_parser(
        subparsers,
        "adapt",
        reads_config=False,
        help="fine-tune on your own unlabelled pairs (self-supervised: no ground truth)",
        description="Adapt LTNet to a camera without ground truth: Adam on the photometric reconstruction of each\n"
        "view from the other (SSIM + L1, occlusions and static pixels masked, edge-aware smoothness,\n"
        "left-right consistency), BatchNorm statistics frozen. A part of the pairs is held out: the\n"
        "weights with the lowest held-out photometric error are kept, and the starting weights when\n"
        "no step beats them. A run found in OUT is resumed.",
        epilog=_ADAPT_EXAMPLES,
    )
    parser.add_argument(
        "left_dir", metavar="LEFT_DIR", help="folder of left images, or one folder of pairs found by their names"
    )
    parser.add_argument(
        "right_dir", nargs="?", metavar="RIGHT_DIR", help="folder of right images, the same names (omitted: one folder)"
    )
    parser.add_argument("--out", required=True, type=Path, metavar="RUN", help="the run folder")
    parser.add_argument(
        "--weights", metavar="FILE", help="starting weights: an LTNet checkpoint (omitted: the shipped weights)"
    )
    d = _ADAPT_DEFAULTS
    parser.add_argument("--steps", type=int, default=d.steps, metavar="N", help="the most Adam steps")
    parser.add_argument("--lr", type=float, default=d.lr, help="Adam's learning rate")
    parser.add_argument("--batch-size", type=int, default=d.batch_size, metavar="B", help="pairs per step")
    parser.add_argument(
        "--crop",
        nargs=2,
        type=int,
        default=d.crop,
        metavar=("H", "W"),
        help=f"training crop, multiples of {SIZE_MULTIPLE} (shrunk to the images)",
    )
    parser.add_argument(
        "--max-disp", type=int, default=d.max_disp, metavar="D", help=f"disparity range, a multiple of {DISP_MULTIPLE}"
    )
    parser.add_argument(
        "--held-out", type=float, default=d.held_out, metavar="F", help="fraction of the pairs held out (>= 1 pair)"
    )
    parser.add_argument(
        "--val-every", type=int, default=d.val_every, metavar="N", help="score the held-out pairs every N steps"
    )
    parser.add_argument(
        "--patience",
        type=int,
        default=d.patience,
        metavar="N",
        help="stop after N scores without a better one (0: never)",
    )
    parser.add_argument(
        "--weight-change-penalty",
        type=float,
        default=d.weight_change_penalty,
        metavar="W",
        help="weight of the L2 pull towards the starting weights",
    )
    parser.add_argument(
        "--precision",
        choices=PRECISION_CHOICES,
        default=d.precision,
        help="autocast precision (auto: bf16 where native)",
    )
    parser.add_argument("--seed", type=int, default=d.seed, help="the split, the crops and their order")
    parser.add_argument("--restart", action="store_true", help="start over a run found in OUT instead of resuming it")
    parser.add_argument("--threads", type=int, metavar="N", help="torch threads (omitted: torch's default)")
    parser.add_argument("--no-progress", dest="progress", action="store_false", help="no progress bar")
    parser.set_defaults(handler=run_adapt)
    return parser


def run_adapt(args: argparse.Namespace) -> int:
    """Handler of ``ltnet adapt``."""
    from .adapt import adapt_to_folder

    if args.weights is not None and not Path(args.weights).is_file():
        raise FileNotFoundError(f"--weights: no such file: {args.weights}")
    summary = adapt_to_folder(
        args.left_dir,
        args.right_dir,
        args.out,
        weights=args.weights,
        steps=args.steps,
        lr=args.lr,
        batch_size=args.batch_size,
        crop=tuple(args.crop),
        max_disp=args.max_disp,
        held_out=args.held_out,
        val_every=args.val_every,
        patience=args.patience,
        weight_change_penalty=args.weight_change_penalty,
        precision=args.precision,
        seed=args.seed,
        resume=not args.restart,
        progress=args.progress and sys.stderr.isatty(),
        threads=args.threads,
    )
    if not summary["completed"]:
        print(
            f"ltnet adapt: stopped at step {summary['step']} of {summary['total_steps']}; run the same command "
            f"again to resume ({summary['last_checkpoint']})",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    before, after = summary["held_out_before"], summary["held_out_after"]
    verdict = (
        "no step beat the starting weights: adapted.pt is the start"
        if summary["kept_start"]
        else f"best at step {summary['best']['step']}"
    )
    print(
        f"ltnet adapt: {summary['step']} steps on {summary['train_pairs']} pairs in {summary['elapsed_s']:.1f} s; "
        f"held-out photometric error {before:.4f} -> {after:.4f} ({summary['held_out_pairs']} pairs, {verdict}); "
        f"weights {summary['adapted_weights']}"
    )
    return EXIT_OK
