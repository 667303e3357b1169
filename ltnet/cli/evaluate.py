"""``ltnet evaluate``: the metrics of a weights file on a dataset."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..exit_codes import EXIT_OK
from ..train.config import DEVICES
from .options import (
    add_data_options,
    add_device,
    add_max_disp,
    add_no_progress,
    add_threads,
    add_weights,
    new_parser,
    set_threads,
)
from .training import CONFIG_DEFAULTS

__all__ = ["add_evaluate_parser", "run_evaluate"]

# The tables of ltnet.metrics.TABLE_COLUMNS (that module imports numpy; tests check the two agree).
_METRIC_TABLES = ("default", "spring")


def add_evaluate_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``ltnet evaluate``: metrics of a weights file on a dataset."""
    parser = new_parser(
        subparsers,
        "evaluate",
        help="EPE, bad-1/2/3, D1 (Spring: 1px, D1, Abs) of weights on a dataset",
        description="Evaluate weights (ltnet's final.pt / last.pt / best.pt, or a published checkpoint) on full\n"
        "frames: prints the metrics table; --json writes per-image and mean metrics.",
        epilog="example:\n  ltnet evaluate --dataset list --list val.txt --data-root data \\\n"
        "      --weights runs/mine/final.pt --max-disp 192",
    )
    add_data_options(parser, required=True)
    add_weights(parser, required=True, type=None, help="the checkpoint, ltnet's or a published one")
    add_max_disp(parser, CONFIG_DEFAULTS["max_disp"])
    parser.add_argument("--json", type=Path, metavar="PATH", help="write per-image and mean metrics as JSON")
    parser.add_argument("--per-image", action="store_true", help="a table row per pair")
    parser.add_argument(
        "--include-water", action="store_true", help="score water pixels too (they are excluded otherwise)"
    )
    parser.add_argument("--all-disparities", action="store_true", help="score ground truth >= max-disp too")
    parser.add_argument("--metrics", choices=_METRIC_TABLES, help="table columns (omitted: by dataset)")
    parser.add_argument("--limit", type=int, metavar="N", help="the first N pairs only")
    parser.add_argument(
        "--workers", type=int, default=CONFIG_DEFAULTS["workers"], metavar="N", help="DataLoader workers"
    )
    add_threads(parser)
    add_device(parser, DEVICES, CONFIG_DEFAULTS["device"])
    add_no_progress(parser)
    parser.set_defaults(handler=run_evaluate)
    return parser


def run_evaluate(args: argparse.Namespace) -> int:
    """Handler of ``ltnet evaluate``."""
    from ltnet.metrics import TABLE_COLUMNS

    set_threads(args.threads)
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
    from ..train.evaluate import evaluate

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
