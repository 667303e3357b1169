"""``ltnet adapt``: self-supervised fine-tuning on a folder of unlabelled pairs.

Its options are the fields of :class:`~ltnet.train.config.AdaptConfig` (their defaults come from
there, and the handler passes the parsed fields on by name, :func:`~ltnet.cli.options.fields_from_args`),
plus the run's own: the folders, ``--out``, ``--weights``, ``--restart``, ``--threads``, ``--no-progress``.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from ..exit_codes import EXIT_INTERRUPTED, EXIT_OK
from ..model.constants import SIZE_MULTIPLE
from ..train.config import AdaptConfig
from .options import (
    add_max_disp,
    add_no_progress,
    add_precision,
    add_threads,
    add_weights,
    fields_from_args,
    new_parser,
    option_name,
)

__all__ = ["add_adapt_parser", "run_adapt"]

# The help of each AdaptConfig field's option (metavar, text); --max-disp and --precision are the
# shared options (ltnet.cli.options). A field without an entry fails at parser build.
_FIELD_HELP = {
    "steps": ("N", "the most Adam steps"),
    "lr": ("LR", "Adam's learning rate"),
    "batch_size": ("B", "pairs per step"),
    "crop": (("H", "W"), f"training crop, multiples of {SIZE_MULTIPLE} (shrunk to the images)"),
    "held_out": ("F", "fraction of the pairs held out (>= 1 pair)"),
    "val_every": ("N", "score the held-out pairs every N steps"),
    "patience": ("N", "stop after N scores without a better one (0: never)"),
    "weight_change_penalty": ("W", "weight of the L2 pull towards the starting weights"),
    "seed": ("SEED", "the split, the crops and their order"),
}
_ADAPT_EXAMPLES = """examples:
  ltnet adapt rig/left rig/right --out runs/my_rig
  ltnet adapt rig/left rig/right --out runs/my_rig --steps 600 --max-disp 128
  ltnet predict rig/left rig/right -o depth --weights runs/my_rig/adapted.pt

files in OUT: adapted.pt (the weights to use), start.pt (the starting weights), adapt_summary.json
(held-out photometric error before and after), adapt_options.json, and the trainer's last.pt
(resumable state), best.pt, log.csv, val.csv, summary.json"""


def add_adapt_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``ltnet adapt``: self-supervised fine-tuning on a folder of unlabelled pairs."""
    parser = new_parser(
        subparsers,
        "adapt",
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
    add_weights(parser, type=None, help="starting weights: an LTNet checkpoint (omitted: the packaged weights)")
    _add_config_options(parser)
    parser.add_argument("--restart", action="store_true", help="start over a run found in OUT instead of resuming it")
    add_threads(parser)
    add_no_progress(parser)
    parser.set_defaults(handler=run_adapt)
    return parser


def _add_config_options(parser: argparse.ArgumentParser) -> None:
    """One option per :class:`~ltnet.train.config.AdaptConfig` field, its default the field's."""
    for field in dataclasses.fields(AdaptConfig):
        if field.name == "max_disp":
            add_max_disp(parser, field.default, any_value=True, clipped=False)
        elif field.name == "precision":
            add_precision(parser, field.default, training=True)
        else:
            metavar, text = _FIELD_HELP[field.name]
            kind = (
                {"nargs": len(field.default), "type": int}
                if isinstance(field.default, tuple)
                else {"type": type(field.default)}
            )
            parser.add_argument(option_name(field.name), **kind, default=field.default, metavar=metavar, help=text)


def run_adapt(args: argparse.Namespace) -> int:
    """Handler of ``ltnet adapt``."""
    from ..train.adapt_folder import adapt_to_folder

    if args.weights is not None and not Path(args.weights).is_file():
        raise FileNotFoundError(f"--weights: no such file: {args.weights}")
    options = fields_from_args(AdaptConfig, args)
    options["crop"] = tuple(options["crop"])
    summary = adapt_to_folder(
        args.left_dir,
        args.right_dir,
        args.out,
        weights=args.weights,
        **options,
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
