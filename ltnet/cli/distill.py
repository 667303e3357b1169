"""``ltnet distill``: the paper's two-stage distillation (teacher labels, then ground truth)."""

from __future__ import annotations

import argparse

from ..exit_codes import EXIT_INTERRUPTED, EXIT_OK
from .training import (
    add_distill_options,
    add_training_options,
    config_from_args,
    distill_config,
    new_training_parser,
    print_summary,
)

__all__ = ["add_distill_parser", "run_distill"]


def add_distill_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``ltnet distill``: the paper's two-stage distillation."""
    parser = new_training_parser(
        subparsers,
        "distill",
        help="two-stage distillation: teacher labels, then ground truth at lr 1e-4",
        description="Stage 1 trains on dense teacher labels (water removed) into OUT/stage1; stage 2 fine-tunes\n"
        "its best (with validation) or final weights on the ground truth at --stage2-lr into OUT/stage2.\n"
        "All training options apply to both stages (stage 2 replaces lr, length and init).",
        epilog="example:\n  ltnet teacher-labels --dataset list --list train.txt --data-root data \\\n"
        "      --teacher sgbm --out labels\n"
        "  ltnet distill --dataset list --list train.txt --data-root data --teacher-labels labels \\\n"
        "      --init-weights sceneflow.pt --crop 320 640 --stage1-epochs 300 --stage2-epochs 50 --out runs/distill",
    )
    add_training_options(parser)
    add_distill_options(parser, required=False)
    parser.set_defaults(handler=run_distill)
    return parser


def run_distill(args: argparse.Namespace) -> int:
    """Handler of ``ltnet distill``."""
    from ..train.distill import run_distillation

    config = config_from_args(args, require_length=False)
    distill = distill_config(args)
    result = run_distillation(config, distill)
    for stage in ("stage1", "stage2"):
        if result[stage] is not None:
            print_summary(f"distill {stage}", result[stage])
    return EXIT_OK if result["weights"] is not None else EXIT_INTERRUPTED
