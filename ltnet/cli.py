"""The ``ltnet`` command line: ``ltnet predict ...``, ``ltnet info``, ``ltnet export ...``.

The CLI only parses arguments and calls library functions (:mod:`ltnet.inference`,
:mod:`ltnet.visualize`, :mod:`ltnet.data.formats`).

Adding a command (``train``, ``evaluate``, ``export``...):

1. write ``add_<name>_parser(subparsers)``: it calls ``subparsers.add_parser("<name>", ...)``,
   adds the arguments and ``set_defaults(handler=<function(args) -> int>)``;
2. append it to :data:`SUBCOMMANDS`.

Handlers import what they need inside the function, so ``ltnet --help`` stays quick, and return
an exit code. For a user error (missing file, bad value) they raise ``OSError`` or
``ValueError`` with a message naming the culprit: :func:`main` prints it as one line,
``ltnet <command>: error: <message>``, and exits with 2, without a traceback.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from .train import commands as train_commands

__all__ = [
    "SUBCOMMANDS",
    "build_parser",
    "main",
    "add_predict_parser",
    "add_info_parser",
    "add_export_parser",
]

# Exit codes: 2 for user errors, as argparse uses for usage errors.
EXIT_OK = 0
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
# Image files considered in folder mode (what cv2.imread decodes).
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")
# Set by an option given without a path: the file is named after the colour PNG.
_DERIVED = True
# The options that name an output file (their argparse dest), each with an optional PATH.
_FILE_OPTIONS = ("save_npy", "save_pfm", "save_png16", "save_depth", "ply")
# ``ltnet export``: the network input size when none is given (VGA, a common robot camera).
EXPORT_HEIGHT, EXPORT_WIDTH = 480, 640


# ------------------------------------------------------------------------------------- predict


def add_predict_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``ltnet predict``: disparity (and depth, point cloud) for one pair or two folders."""
    parser = subparsers.add_parser(
        "predict",
        help="disparity of a rectified stereo pair (or of two folders of pairs)",
        description=(
            "Estimate the left view's disparity and write it as a colour-mapped PNG, optionally\n"
            "also raw (npy / pfm / 16-bit PNG), as depth and as a coloured point cloud.\n\n"
            "LEFT and RIGHT are two image files, or two folders whose same-named images are\n"
            "pairs; OUT is then a folder and every file is named after its pair. Options with\n"
            "an optional PATH derive it from OUT when it is left out (OUT.npy, OUT.pfm,\n"
            "OUT_disp16.png, OUT_depth.npy, OUT.ply): put them after LEFT RIGHT."
        ),
        epilog=(
            "examples:\n"
            "  ltnet predict left.png right.png -o disp.png --save-npy --ply --calib calib.txt\n"
            "  ltnet predict lefts/ rights/ -o out/ --max-disp 128 --threads 4\n"
            "  ltnet predict --demo -o motorcycle.png"
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("left", nargs="?", type=Path, help="left image, or folder of left images")
    parser.add_argument("right", nargs="?", type=Path, help="right image, or folder of right images")
    parser.add_argument(
        "-o", "--output", required=True, type=Path, metavar="OUT",
        help="colour-mapped disparity PNG (a folder in folder mode)",
    )
    parser.add_argument(
        "--demo", action="store_true",
        help="run on the Middlebury Motorcycle pair shipped with scikit-image and print EPE / "
        "bad-3 against its ground truth (no LEFT RIGHT)",
    )

    model = parser.add_argument_group("model")
    model.add_argument(
        "--weights", type=Path, help="checkpoint, ltnet's or a published one (default: packaged weights)"
    )
    model.add_argument(
        "--max-disp", type=int, default=192, metavar="N",
        help="disparity search range in pixels, a multiple of 32 (default: 192)",
    )
    model.add_argument(
        "--precision", choices=("fp32", "bf16"), default="fp32",
        help="bf16 runs under CPU autocast (default: fp32)",
    )
    model.add_argument("--threads", type=int, metavar="N", help="torch threads (default: torch's)")

    out = parser.add_argument_group("outputs")
    out.add_argument(
        "--color-scale", choices=("p99", "max-disp"), default="p99",
        help="disparity drawn with the last colour: the 99th percentile of the image (the whole "
        "colour range for the scene) or --max-disp (comparable between images) (default: p99)",
    )
    optional_path = {"nargs": "?", "const": _DERIVED, "type": Path, "metavar": "PATH"}
    out.add_argument("--save-npy", **optional_path, help="raw float32 disparity in pixels, .npy")
    out.add_argument("--save-pfm", **optional_path, help="raw float32 disparity in pixels, .pfm")
    out.add_argument(
        "--save-png16", **optional_path,
        help="uint16 PNG of disparity x 256, KITTI's format (saturates at 256 px)",
    )
    out.add_argument(
        "--save-depth", **optional_path,
        help="depth in metres, .npy or .pfm by suffix; inf where disparity + doffs <= 0",
    )
    out.add_argument(
        "--ply", **optional_path, help="coloured point cloud in metres, OpenCV camera frame"
    )
    out.add_argument("--ply-ascii", action="store_true", help="PLY as text (default: binary little-endian)")

    calib = parser.add_argument_group("calibration, for --save-depth and --ply")
    calib.add_argument(
        "--calib", type=Path, metavar="FILE", help="Middlebury calib.txt (cam0, doffs, baseline in mm)"
    )
    calib.add_argument("--focal", type=float, metavar="PX", help="focal length in pixels")
    calib.add_argument("--baseline", type=float, metavar="M", help="baseline in metres")
    calib.add_argument(
        "--doffs", type=float, default=0.0, metavar="PX", help="cx_right - cx_left in pixels (default: 0)"
    )
    calib.add_argument("--cx", type=float, metavar="PX", help="principal point column (default: image centre)")
    calib.add_argument("--cy", type=float, metavar="PX", help="principal point row (default: image centre)")
    parser.set_defaults(handler=run_predict)
    return parser


def _derived_paths(args: argparse.Namespace, base: Path) -> dict[str, Path]:
    """Output files of one pair: the explicit PATHs, or names derived from ``base`` (no suffix)."""
    derived = {
        "save_npy": base.with_name(base.name + ".npy"),
        "save_pfm": base.with_name(base.name + ".pfm"),
        "save_png16": base.with_name(base.name + "_disp16.png"),
        "save_depth": base.with_name(base.name + "_depth.npy"),
        "ply": base.with_name(base.name + ".ply"),
    }
    paths = {}
    for key, default in derived.items():
        value = getattr(args, key)
        if value is not None:
            paths[key] = default if value is _DERIVED else value
    return paths


def _calibration(
    args: argparse.Namespace, height: int, width: int, default: dict[str, float] | None = None
) -> dict[str, float] | None:
    """Focal, baseline (m), doffs, cx, cy from --calib or --focal/--baseline, else ``default``."""
    if args.calib is not None:
        from .io.calibration import read_middlebury_calib

        calib = read_middlebury_calib(args.calib)
        size = (calib.get("height"), calib.get("width"))
        if None not in size and size != (height, width):
            raise ValueError(
                f"{args.calib} is for {size[1]} x {size[0]} images, got {width} x {height} "
                "(a calibration of another resolution)"
            )
        return {
            "focal": calib["focal"], "baseline_m": calib["baseline_m"], "doffs": calib["doffs"],
            "cx": calib["cx"], "cy": calib["cy"],
        }
    if args.focal is not None:
        return {
            "focal": args.focal, "baseline_m": args.baseline, "doffs": args.doffs,
            "cx": (width - 1) / 2 if args.cx is None else args.cx,
            "cy": (height - 1) / 2 if args.cy is None else args.cy,
        }
    return default


def _check_predict_args(args: argparse.Namespace) -> None:
    if args.demo and (args.left or args.right):
        raise ValueError("--demo takes no LEFT RIGHT")
    if not args.demo and (args.left is None or args.right is None):
        raise ValueError("give LEFT and RIGHT (two images or two folders), or --demo")
    if args.calib is not None and (args.focal is not None or args.baseline is not None):
        raise ValueError("give either --calib or --focal/--baseline, not both")
    if (args.focal is None) != (args.baseline is None):
        raise ValueError("--focal and --baseline go together")
    for name in ("focal", "baseline"):
        value = getattr(args, name)
        if value is not None and not value > 0:
            raise ValueError(f"--{name} must be > 0, got {value}")
    wants_depth = args.save_depth is not None or args.ply is not None
    if wants_depth and args.calib is None and args.focal is None and not args.demo:
        raise ValueError(
            "--save-depth and --ply need a calibration: --calib FILE or --focal PX --baseline M"
        )
    depth = args.save_depth
    if depth not in (None, _DERIVED) and depth.suffix.lower() not in (".npy", ".pfm"):
        raise ValueError(f"--save-depth must end in .npy or .pfm, got {depth}")
    folders = not args.demo and (args.left.is_dir() or args.right.is_dir())
    if not folders and args.output.suffix.lower() not in IMAGE_SUFFIXES:
        raise ValueError(f"-o must be an image file such as OUT.png, got {args.output}")


def _write_outputs(
    args: argparse.Namespace,
    disp: Any,
    rgb: Any,
    png_path: Path,
    paths: dict[str, Path],
    max_disp: int,
    default_calib: dict[str, float] | None = None,
) -> None:
    """Write the colour PNG and every requested file of one pair."""
    import numpy as np

    from .data.formats import write_kitti_disparity, write_pfm
    from .io.calibration import depth_from_disparity, point_cloud_from_depth
    from .visualize import write_disparity_png, write_ply

    for path in (png_path, *paths.values()):
        path.parent.mkdir(parents=True, exist_ok=True)
    vmax = float(max_disp) if args.color_scale == "max-disp" else None
    write_disparity_png(png_path, disp, vmax=vmax)
    if "save_npy" in paths:
        np.save(paths["save_npy"], disp)
    if "save_pfm" in paths:
        write_pfm(paths["save_pfm"], disp)
    if "save_png16" in paths:
        write_kitti_disparity(paths["save_png16"], disp)
    if "save_depth" in paths or "ply" in paths:
        calib = _calibration(args, *disp.shape, default=default_calib)
        depth = depth_from_disparity(disp, calib["focal"], calib["baseline_m"], calib["doffs"])
        if "save_depth" in paths:
            target = paths["save_depth"]
            if target.suffix.lower() == ".pfm":
                write_pfm(target, depth)
            else:
                np.save(target, depth)
        if "ply" in paths:
            points, colors = point_cloud_from_depth(
                depth, calib["focal"], calib["cx"], calib["cy"], rgb
            )
            write_ply(paths["ply"], points, colors, binary=not args.ply_ascii)


def _list_pairs(left_dir: Path, right_dir: Path) -> list[tuple[Path, Path]]:
    pairs = []
    for left in sorted(left_dir.iterdir()):
        if left.suffix.lower() in IMAGE_SUFFIXES and left.is_file():
            right = right_dir / left.name
            if right.is_file():
                pairs.append((left, right))
    if not pairs:
        raise ValueError(f"no same-named images in {left_dir} and {right_dir}")
    stems = [left.stem for left, _ in pairs]
    clashes = sorted({stem for stem in stems if stems.count(stem) > 1})
    if clashes:
        raise ValueError(
            f"{left_dir}: several images share the name {clashes[0]!r}; their outputs would clash"
        )
    return pairs


def _report_weight_warnings(args: argparse.Namespace, build: Callable[[], Any]) -> Any:
    """Call ``build()``; print a missing-default-weights warning as one plain line."""
    from .inference import NoDefaultWeightsWarning

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", NoDefaultWeightsWarning)
        result = build()
    for warning in caught:
        # One plain line instead of a warnings-module report with file and line.
        print(f"ltnet {args.command}: warning: {warning.message}", file=sys.stderr)
    return result


def _make_matcher(args: argparse.Namespace):
    from .inference import StereoMatcher

    return _report_weight_warnings(
        args,
        lambda: StereoMatcher(
            args.weights, max_disp=args.max_disp, precision=args.precision, threads=args.threads
        ),
    )


def run_predict(args: argparse.Namespace) -> int:
    """Handler of ``ltnet predict`` (see :func:`add_predict_parser`)."""
    _check_predict_args(args)
    from .data.formats import read_image

    if args.demo:
        return _run_demo(args)
    if args.left.is_dir() or args.right.is_dir():
        return _run_folders(args)
    left, right = read_image(args.left), read_image(args.right)
    paths = _derived_paths(args, args.output.with_suffix(""))
    matcher = _make_matcher(args)
    disp = matcher.compute(left, right)
    _write_outputs(args, disp, left, args.output, paths, matcher.max_disp)
    return EXIT_OK


def _run_folders(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from .data.formats import read_image

    if not (args.left.is_dir() and args.right.is_dir()):
        raise ValueError(
            f"LEFT and RIGHT must both be folders or both be files, got {args.left} and {args.right}"
        )
    explicit = [key for key in _FILE_OPTIONS if getattr(args, key) not in (None, _DERIVED)]
    if explicit:
        names = ", ".join("--" + key.replace("_", "-") for key in explicit)
        raise ValueError(f"in folder mode {names} take no PATH: files are named after each pair")
    pairs = _list_pairs(args.left, args.right)
    if args.output.resolve() in (args.left.resolve(), args.right.resolve()):
        raise ValueError(
            f"OUT must not be an input folder (its images would be overwritten): {args.output}"
        )
    args.output.mkdir(parents=True, exist_ok=True)
    matcher = _make_matcher(args)
    timings = []
    for left_path, right_path in tqdm(pairs, desc="ltnet predict", unit="pair", file=sys.stderr):
        left, right = read_image(left_path), read_image(right_path)
        start = time.perf_counter()
        disp = matcher.compute(left, right)
        timings.append((left_path.name, disp.shape, time.perf_counter() - start))
        base = args.output / left_path.stem
        paths = _derived_paths(args, base)
        _write_outputs(args, disp, left, base.with_suffix(".png"), paths, matcher.max_disp)
    width = max(len(name) for name, _, _ in timings)
    print(f"{'pair':<{width}}  {'size':>11}  seconds")
    for name, (height, w), seconds in timings:
        print(f"{name:<{width}}  {f'{height}x{w}':>11}  {seconds:7.3f}")
    total = sum(seconds for _, _, seconds in timings)
    print(
        f"{len(timings)} pairs, {total / len(timings):.3f} s per pair "
        "(inference only; the first includes warm-up)"
    )
    return EXIT_OK


def _run_demo(args: argparse.Namespace) -> int:
    import numpy as np

    from .inference import MOTORCYCLE_CALIB, load_demo_pair
    from .metrics import disparity_metrics

    left, right, gt = load_demo_pair()
    matcher = _make_matcher(args)
    start = time.perf_counter()
    disp = matcher.compute(left, right)
    seconds = time.perf_counter() - start
    # The pair's own calibration serves --save-depth / --ply unless one is given.
    paths = _derived_paths(args, args.output.with_suffix(""))
    _write_outputs(args, disp, left, args.output, paths, matcher.max_disp, MOTORCYCLE_CALIB)
    # skimage marks unknown ground truth with NaN; 0 would be unknown too (no pixel at infinity).
    metrics = disparity_metrics(disp, gt, valid=np.isfinite(gt) & (np.nan_to_num(gt) > 0))
    note = "" if matcher.trained else " (random weights: meaningless)"
    print(
        f"Motorcycle {left.shape[1]}x{left.shape[0]}: EPE {metrics['epe']:.2f} px, bad-3 "
        f"{metrics['bad3']:.1f} % over {metrics['pixels']} pixels with ground truth, "
        f"{seconds:.2f} s{note}; wrote {args.output}"
    )
    return EXIT_OK


# ---------------------------------------------------------------------------------------- info


def add_info_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``ltnet info``: versions, native kernels, weights, threads and CPU features."""
    parser = subparsers.add_parser(
        "info", help="versions, native kernels, threads, CPU features",
        description="Print what decides whether and how fast ltnet runs here (paste it into bug reports).",
    )
    parser.set_defaults(handler=run_info)
    return parser


def run_info(args: argparse.Namespace) -> int:
    """Handler of ``ltnet info``."""
    from .inference import runtime_info

    info = runtime_info()
    labels = {
        "ltnet": "ltnet",
        "torch": "torch",
        "built_with_torch": "built with torch",
        "native_kernels": "native kernels",
        "default_weights": "default weights",
        "threads": "torch threads",
        "cpu": "cpu",
        "cpu_capability": "cpu capability",
        "cpu_flags": "cpu flags",
    }
    width = max(map(len, labels.values()))
    for key, label in labels.items():
        print(f"{label:<{width}}  {info[key]}")
    return EXIT_OK


# -------------------------------------------------------------------------------------- export


def add_export_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``ltnet export``: the network as an ONNX file (dynamic batch, fixed image size)."""
    parser = subparsers.add_parser(
        "export",
        help="write the network as an ONNX file",
        description=(
            "Export LTNet (eval mode, BatchNorms folded, plain-torch operators: standard ONNX ops\n"
            "only) to ONNX. Inputs 'left' and 'right' (B, 3, H, W) float32, ImageNet-normalised\n"
            "RGB; output 'disparity' (B, 1, H, W) in pixels. B is dynamic, H and W are fixed:\n"
            "pad other image sizes to them (right and bottom). Needs onnx and onnxscript."
        ),
        epilog="example:\n  ltnet export --onnx ltnet.onnx --weights ltnet.pt --height 384 --width 1248",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--onnx", required=True, type=Path, metavar="OUT", help="the .onnx file to write")
    parser.add_argument(
        "--weights", type=Path, help="checkpoint, ltnet's or a published one (default: packaged weights)"
    )
    parser.add_argument(
        "--height", type=int, default=EXPORT_HEIGHT, metavar="H",
        help=f"input height, a multiple of 32 (default: {EXPORT_HEIGHT})",
    )
    parser.add_argument(
        "--width", type=int, default=EXPORT_WIDTH, metavar="W",
        help=f"input width, a multiple of 32 and >= --max-disp (default: {EXPORT_WIDTH})",
    )
    parser.add_argument(
        "--max-disp", type=int, default=192, metavar="N",
        help="disparity search range in pixels, a multiple of 32 (default: 192)",
    )
    parser.add_argument("--opset", type=int, default=None, metavar="N", help="ONNX opset, >= 18 (default: 18)")
    parser.set_defaults(handler=run_export)
    return parser


def run_export(args: argparse.Namespace) -> int:
    """Handler of ``ltnet export`` (see :func:`add_export_parser`)."""
    from .export import DEFAULT_OPSET, export_onnx
    from .inference import load_model

    opset = DEFAULT_OPSET if args.opset is None else args.opset
    model = _report_weight_warnings(args, lambda: load_model(args.weights, max_disp=args.max_disp))
    path = export_onnx(model, args.onnx, args.height, args.width, opset=opset)
    megabytes = path.stat().st_size / 2**20
    print(
        f"wrote {path} ({megabytes:.1f} MiB, opset {opset}): left, right (B, 3, {args.height}, "
        f"{args.width}) -> disparity (B, 1, {args.height}, {args.width}), max_disp {args.max_disp}"
    )
    return EXIT_OK


# ---------------------------------------------------------------------------------------- main

# One function per command; append yours (see the module docstring).
SUBCOMMANDS: list[Callable[[argparse._SubParsersAction], argparse.ArgumentParser]] = [
    add_predict_parser,
    add_info_parser,
    add_export_parser,
    train_commands.add_train_parser,
    train_commands.add_evaluate_parser,
    train_commands.add_distill_parser,
    train_commands.add_teacher_labels_parser,
    train_commands.add_cross_validate_parser,
]


def build_parser() -> argparse.ArgumentParser:
    """The ``ltnet`` parser with every command of :data:`SUBCOMMANDS`."""
    from . import __version__

    parser = argparse.ArgumentParser(prog="ltnet", description="LTNet stereo matching on CPUs.")
    parser.add_argument("--version", action="version", version=f"ltnet {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add_parser in SUBCOMMANDS:
        add_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``ltnet`` command line.

    Args:
        argv: the arguments without the program name. Default: ``sys.argv[1:]``.

    Returns:
        the exit code: 0, or 2 for a user error (printed as one line on stderr). Usage errors
        exit through argparse's ``SystemExit(2)``.
    """
    args = build_parser().parse_args(argv)
    try:
        return args.handler(args)
    except (OSError, ValueError, ImportError) as error:
        # User errors: a missing or unreadable file, a bad value. Bugs keep their traceback.
        print(f"ltnet {args.command}: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
