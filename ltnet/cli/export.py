"""``ltnet export``: the network as an ONNX file (dynamic batch, fixed image size)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..exit_codes import EXIT_OK
from ..model.constants import DEFAULT_MAX_DISP, SIZE_MULTIPLE
from .options import add_max_disp, add_model, add_weights, new_parser, report_weight_warnings

__all__ = ["add_export_parser", "run_export", "EXPORT_HEIGHT", "EXPORT_WIDTH"]

# ``ltnet export``: the network input size when none is given (VGA, a common robot camera).
EXPORT_HEIGHT, EXPORT_WIDTH = 480, 640


def add_export_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``ltnet export``: the network as an ONNX file (dynamic batch, fixed image size)."""
    parser = new_parser(
        subparsers,
        "export",
        help="write the network as an ONNX file",
        description=(
            "Export LTNet (eval mode, BatchNorms folded, plain-torch operators: standard ONNX ops\n"
            "only) to ONNX. Inputs 'left' and 'right' (B, 3, H, W) float32, ImageNet-normalised\n"
            "RGB; output 'disparity' (B, 1, H, W) in pixels. B is dynamic, H and W are fixed:\n"
            "pad other image sizes to them (right and bottom). Needs onnx and onnxscript."
        ),
        epilog="example:\n  ltnet export --onnx ltnet.onnx --weights ltnet.pt --height 384 --width 1248",
    )
    parser.add_argument("--onnx", required=True, type=Path, metavar="OUT", help="the .onnx file to write")
    add_weights(parser)
    parser.add_argument(
        "--height",
        type=int,
        default=EXPORT_HEIGHT,
        metavar="H",
        help=f"input height, a multiple of {SIZE_MULTIPLE}",
    )
    parser.add_argument(
        "--width",
        type=int,
        default=EXPORT_WIDTH,
        metavar="W",
        help=f"input width, a multiple of {SIZE_MULTIPLE} and >= --max-disp",
    )
    add_max_disp(parser, DEFAULT_MAX_DISP, any_value=True)
    add_model(parser)
    parser.add_argument("--opset", type=int, default=None, metavar="N", help="ONNX opset, >= 18 (omitted: 18)")
    parser.set_defaults(handler=run_export)
    return parser


def run_export(args: argparse.Namespace) -> int:
    """Handler of ``ltnet export`` (see :func:`add_export_parser`)."""
    from ..export import DEFAULT_OPSET, export_onnx
    from ..model.loading import load_model

    opset = DEFAULT_OPSET if args.opset is None else args.opset
    model = report_weight_warnings(args, lambda: load_model(args.weights, max_disp=args.max_disp, model=args.model))
    path = export_onnx(model, args.onnx, args.height, args.width, opset=opset)
    megabytes = path.stat().st_size / 2**20
    print(
        f"wrote {path} ({megabytes:.1f} MiB, opset {opset}): left, right (B, 3, {args.height}, "
        f"{args.width}) -> disparity (B, 1, {args.height}, {args.width}), max_disp {args.max_disp}"
    )
    return EXIT_OK
