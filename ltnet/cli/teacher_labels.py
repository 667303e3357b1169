"""``ltnet teacher-labels``: one teacher disparity per training image."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..exit_codes import EXIT_OK
from ..train.config import DEVICES
from .options import (
    add_data_options,
    add_device,
    add_max_disp,
    add_no_progress,
    add_threads,
    add_water_options,
    new_parser,
    set_threads,
)
from .training import CONFIG_DEFAULTS

__all__ = ["add_teacher_labels_parser", "run_teacher_labels"]


def add_teacher_labels_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``ltnet teacher-labels``: write one teacher disparity per training image."""
    parser = new_parser(
        subparsers,
        "teacher-labels",
        help="write teacher disparities (LTNet checkpoint, StereoSGBM or a Python function)",
        description="Write OUT/<sample name>.pfm for every pair of a dataset (inf = no label; water removed).\n"
        "--teacher: 'sgbm' (OpenCV StereoSGBM with a left-right check), an LTNet checkpoint file, or\n"
        "module:function taking (left, right) (H, W, 3) float32 RGB in [0, 1] and returning (H, W) disparity.",
        epilog="example:\n  ltnet teacher-labels --dataset usvinland --data-root USVInland \\\n"
        "      --teacher runs/big/final.pt --out labels",
    )
    add_data_options(parser, required=True)
    parser.add_argument("--teacher", required=True, metavar="SPEC", help="sgbm | CHECKPOINT | module:function")
    parser.add_argument("--out", required=True, type=Path, metavar="DIR", help="the label folder")
    add_max_disp(parser, CONFIG_DEFAULTS["max_disp"], multiple=False)
    add_water_options(parser)
    parser.add_argument("--overwrite", action="store_true", help="replace existing labels (they are skipped otherwise)")
    add_threads(parser)
    add_device(parser, DEVICES, CONFIG_DEFAULTS["device"], what="an LTNet teacher")
    add_no_progress(parser)
    parser.set_defaults(handler=run_teacher_labels)
    return parser


def run_teacher_labels(args: argparse.Namespace) -> int:
    """Handler of ``ltnet teacher-labels``."""
    from ltnet.data.datasets import build_dataset

    from ..train.data import dataset_kwargs
    from ..train.distill import generate_teacher_labels, make_teacher

    set_threads(args.threads)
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
