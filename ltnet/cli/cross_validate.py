"""``ltnet cross-validate``: k-fold training and evaluation (the paper's USVInland protocol)."""

from __future__ import annotations

import argparse

from ..exit_codes import EXIT_OK
from ..train.config import CROSS_VALIDATION_FOLDS, CROSS_VALIDATION_SEED, load_toml
from .training import (
    add_distill_options,
    add_training_options,
    config_from_args,
    distill_config,
    is_main,
    new_training_parser,
)

__all__ = ["add_cross_validate_parser", "run_cross_validate"]


def add_cross_validate_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``ltnet cross-validate``: k-fold training and evaluation (the paper's USVInland protocol)."""
    parser = new_training_parser(
        subparsers,
        "cross-validate",
        help="k-fold cross-validation: train on k-1 folds, evaluate the held-out one, average",
        description="Split the dataset into --folds random folds (or use --fold-lists), train each fold into\n"
        "OUT/fold_<i> (with --teacher-labels: the two-stage distillation), evaluate on the held-out pairs,\n"
        "print one row per fold and the mean; OUT/cross_validation.json holds everything.",
        epilog="example:\n  ltnet cross-validate --dataset usvinland --data-root USVInland \\\n"
        "      --init-weights sceneflow.pt \\\n"
        "      --crop 320 640 --schedule usvinland --batch-size 8 --folds 5 --out runs/usv_cv",
    )
    add_training_options(parser)
    folds = parser.add_argument_group("folds")
    folds.add_argument("--folds", type=int, default=CROSS_VALIDATION_FOLDS, metavar="K", help="number of folds")
    folds.add_argument("--fold-seed", type=int, default=CROSS_VALIDATION_SEED, help="seed of the random split")
    folds.add_argument(
        "--fold-lists",
        nargs=2,
        metavar=("TRAIN", "VAL"),
        help="list-file patterns with {k} (1..K) instead of the random split, e.g. train_{k}.txt val_{k}.txt",
    )
    add_distill_options(parser, required=False)
    parser.set_defaults(handler=run_cross_validate)
    return parser


def run_cross_validate(args: argparse.Namespace) -> int:
    """Handler of ``ltnet cross-validate``."""
    from ..train.cross_validate import cross_validate

    file_distill = load_toml(args.config).get("distill", {}) if getattr(args, "config", None) else {}
    wants_distill = bool(
        getattr(args, "teacher_labels", None) or (isinstance(file_distill, dict) and file_distill.get("teacher_labels"))
    )
    config = config_from_args(args, require_length=not wants_distill)
    distill = distill_config(args) if wants_distill else None
    if args.folds < 2:
        raise ValueError(f"--folds must be >= 2, got {args.folds}")
    result = cross_validate(
        config,
        folds=args.folds,
        fold_seed=args.fold_seed,
        distill=distill,
        fold_lists=tuple(args.fold_lists) if getattr(args, "fold_lists", None) else None,
    )
    if is_main():
        print(result.table())
    return EXIT_OK
