"""``ltnet train``: train LTNet or FastLTNet (one process, or each rank of ``torchrun``)."""

from __future__ import annotations

import argparse

from ..exit_codes import EXIT_INTERRUPTED, EXIT_OK
from .training import add_training_options, config_from_args, new_training_parser, print_summary

__all__ = ["add_train_parser", "run_train"]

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
    parser = new_training_parser(
        subparsers,
        "train",
        help="train LTNet on a dataset (CPU or GPU, one process or torchrun)",
        description="Train LTNet with Adam on a dataset; resumable, DDP under torchrun (--batch-size is per process).",
        epilog=_TRAIN_EXAMPLES,
    )
    add_training_options(parser)
    parser.set_defaults(handler=run_train)
    return parser


def run_train(args: argparse.Namespace) -> int:
    """Handler of ``ltnet train``."""
    from ..train.trainer import Trainer

    config = config_from_args(args)
    trainer = Trainer(config)
    try:
        summary = trainer.fit()
    finally:
        trainer.close()
    print_summary("train", summary)
    return EXIT_OK if summary["completed"] else EXIT_INTERRUPTED
