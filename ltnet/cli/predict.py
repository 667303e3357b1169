"""``ltnet predict``: the disparity (and depth, point cloud, confidence) of one pair, two
folders of pairs, a pair list, two videos or the demo pair.

The handler checks the options (a user error raises ValueError naming the option), then calls
:class:`ltnet.inference.StereoMatcher`, :func:`ltnet.predict.predict_pairs`,
:mod:`ltnet.io` (pairs, calibration, outputs, video); all of them imported inside the functions.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from ..exit_codes import EXIT_OK
from ..io.outputs import DEFAULT_OUTPUTS, DEPTH_SUFFIXES, OUTPUT_KINDS
from ..model.constants import DEFAULT_MAX_DISP, DISP_MULTIPLE
from .options import (
    add_max_disp,
    add_model,
    add_precision,
    add_threads,
    add_weights,
    new_parser,
    option_name,
    report_weight_warnings,
)

__all__ = ["add_predict_parser", "run_predict"]

_DERIVED = True
# The options that name an output file (their argparse dest), each with an optional PATH, and the
# output kind (ltnet.io.outputs.OUTPUT_KINDS) each writes; the colour PNG (-o) is always written.
_FILE_OPTIONS = {
    "save_npy": "npy",
    "save_pfm": "pfm",
    "save_png16": "png16",
    "save_depth": "depth",
    "ply": "ply",
    "save_confidence": "confidence",
}
# --save-confidence writes the confidence as a PNG and, beside it, as .npy.
_COMPANIONS = {"confidence": ("confidence_npy", ".npy")}
# ``ltnet export``: the network input size when none is given (VGA, a common robot camera).
EXPORT_HEIGHT, EXPORT_WIDTH = 480, 640


def add_predict_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``ltnet predict``: disparity (and depth, point cloud) for one pair or two folders."""
    derived = ", ".join("OUT" + OUTPUT_KINDS[kind].suffix for kind in _FILE_OPTIONS.values())
    parser = new_parser(
        subparsers,
        "predict",
        help="disparity of a rectified stereo pair (or of two folders of pairs)",
        description=(
            "Estimate the left view's disparity and write it as a colour-mapped PNG, optionally\n"
            "also raw (npy / pfm / 16-bit PNG), as depth and as a coloured point cloud.\n\n"
            "LEFT and RIGHT are two image files, or two folders whose same-named images are\n"
            "pairs; OUT is then a folder and every file is named after its pair. Options with\n"
            "an optional PATH derive it from OUT when it is left out\n"
            f"({derived}): put them after LEFT RIGHT."
        ),
        epilog=(
            "examples:\n"
            "  ltnet predict left.png right.png -o disp.png --save-npy --ply --calib calib.txt\n"
            "  ltnet predict lefts/ rights/ -o out/ --max-disp 128 --threads 4\n"
            "  ltnet predict --demo -o motorcycle.png"
        ),
    )
    parser.add_argument(
        "left",
        nargs="?",
        type=Path,
        help="left image, folder of left images, or one folder of pairs found by their names "
        "(x_left/x_right, x_L/x_R, left_x/right_x, KITTI image_2/ + image_3/, Middlebury im0/im1)",
    )
    parser.add_argument("right", nargs="?", type=Path, help="right image, or folder of right images")
    parser.add_argument(
        "--pairs", type=Path, metavar="LIST", help="text file of pairs, 'LEFT RIGHT' per line (no LEFT RIGHT then)"
    )
    parser.add_argument(
        "--video",
        action="store_true",
        help="LEFT and RIGHT are videos: -o OUT.mp4 gets the colour-mapped disparity video (--save-npy "
        "[DIR]: one .npy per frame, default OUT_frames/)",
    )
    parser.add_argument("--side-by-side", action="store_true", help="with --video: one video, left half | right half")
    parser.add_argument(
        "-o",
        "--output",
        required=True,
        type=Path,
        metavar="OUT",
        help="colour-mapped disparity PNG (a folder in folder mode)",
    )
    parser.add_argument(
        "--demo",
        action="store_true",
        help="run on the Middlebury Motorcycle pair shipped with scikit-image and print EPE / "
        "bad-3 against its ground truth (no LEFT RIGHT)",
    )

    model = parser.add_argument_group("model")
    add_weights(model)
    add_model(model)
    add_max_disp(model, DEFAULT_MAX_DISP, any_value=True)
    add_precision(model, "auto")
    add_threads(model)
    model.add_argument(
        "--scale",
        type=float,
        default=1.0,
        metavar="S",
        help="run the network on the pair resized by S (0.25-4) and bring the disparity back: 1.25 helps "
        "indoor pairs whose disparities are small against --max-disp, at S*S the time",
    )
    model.add_argument(
        "--adapt",
        dest="adapt_steps",
        type=int,
        default=0,
        metavar="N",
        help="test-time adaptation: N self-supervised steps on each pair before predicting it "
        "(slow: each step costs about two forward passes; see docs/adaptation.md)",
    )
    model.add_argument(
        "--adapt-carry",
        action="store_true",
        help="with --adapt, for a sequence: start each pair from the weights the previous pair ended with",
    )

    out = parser.add_argument_group("outputs")
    out.add_argument(
        "--color-scale",
        choices=("p99", "max-disp"),
        default="p99",
        help="disparity drawn with the last colour: the 99th percentile of the image (the whole "
        "colour range for the scene) or --max-disp (comparable between images)",
    )
    optional_path = {"nargs": "?", "const": _DERIVED, "type": Path, "metavar": "PATH"}
    for dest, kind in _FILE_OPTIONS.items():
        out.add_argument(option_name(dest), **optional_path, help=OUTPUT_KINDS[kind].description)
    out.add_argument("--ply-ascii", action="store_true", help="PLY as text (omitted: binary little-endian)")
    out.add_argument("-q", "--quiet", action="store_true", help="print nothing on success (errors still go to stderr)")
    out.add_argument(
        "--min-confidence",
        type=float,
        metavar="C",
        help="pixels of confidence below C (0-1) are invalid in every output: NaN in npy / pfm / depth, 0 in "
        "the 16-bit PNG, black in the colour PNG, no point in the PLY (omitted: every pixel valid)",
    )

    calib = parser.add_argument_group("calibration, for --save-depth and --ply")
    calib.add_argument(
        "--calib",
        type=Path,
        metavar="FILE",
        help="calibration file: Middlebury calib.txt, stereodemo JSON, OpenCV YAML / XML (Q or P1, P2), KITTI "
        "calib_cam_to_cam.txt (recognised by content)",
    )
    calib.add_argument("--focal", type=float, metavar="PX", help="focal length in pixels")
    calib.add_argument("--baseline", type=float, metavar="M", help="baseline in metres")
    calib.add_argument("--doffs", type=float, default=0.0, metavar="PX", help="cx_right - cx_left in pixels")
    calib.add_argument("--cx", type=float, metavar="PX", help="principal point column (omitted: image centre)")
    calib.add_argument("--cy", type=float, metavar="PX", help="principal point row (omitted: image centre)")
    parser.set_defaults(handler=run_predict)
    return parser


def _check_video_args(args: argparse.Namespace) -> None:
    from ..io.video import VIDEO_SUFFIXES

    if args.demo or args.pairs is not None:
        raise ValueError("--video takes LEFT RIGHT videos (or one with --side-by-side), not --demo or --pairs")
    if args.left is None or (args.right is None) != args.side_by_side:
        raise ValueError("--video needs LEFT.mp4 RIGHT.mp4, or one video with --side-by-side")
    if args.output.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"with --video, -o must be a video ({', '.join(VIDEO_SUFFIXES)}), got {args.output}")
    others = [option_name(dest) for dest in _FILE_OPTIONS if dest != "save_npy" and getattr(args, dest) is not None]
    if others or args.min_confidence is not None:
        extra = ", ".join(others + (["--min-confidence"] if args.min_confidence is not None else []))
        raise ValueError(f"--video writes the disparity video and --save-npy frames only, not {extra}")


def _check_predict_args(args: argparse.Namespace) -> None:
    from ..io.pairs import IMAGE_SUFFIXES

    if args.side_by_side and not args.video:
        raise ValueError("--side-by-side goes with --video")
    if args.video:
        _check_video_args(args)
        return

    if args.demo and (args.left or args.right or args.pairs):
        raise ValueError("--demo takes no LEFT RIGHT and no --pairs")
    if args.pairs is not None and (args.left or args.right):
        raise ValueError("--pairs LIST takes no LEFT RIGHT")
    if not args.demo and args.pairs is None and args.left is None:
        raise ValueError("give LEFT and RIGHT (two images or two folders), one folder of pairs, --pairs LIST or --demo")
    if args.left is not None and args.right is None and not args.left.is_dir():
        raise ValueError(f"with one LEFT it must be a folder of pairs, got {args.left} (or give LEFT RIGHT)")
    if args.calib is not None and (args.focal is not None or args.baseline is not None):
        raise ValueError("give either --calib or --focal/--baseline, not both")
    if (args.focal is None) != (args.baseline is None):
        raise ValueError("--focal and --baseline go together")
    for name in ("focal", "baseline"):
        value = getattr(args, name)
        if value is not None and not value > 0:
            raise ValueError(f"--{name} must be > 0, got {value}")
    if _needs_calibration(args) and args.calib is None and args.focal is None and not args.demo:
        raise ValueError("--save-depth and --ply need a calibration: --calib FILE or --focal PX --baseline M")
    if args.min_confidence is not None and not 0 <= args.min_confidence <= 1:
        raise ValueError(f"--min-confidence must be in [0, 1], got {args.min_confidence}")
    if args.adapt_steps < 0:
        raise ValueError(f"--adapt must be >= 0, got {args.adapt_steps}")
    if args.adapt_carry and not args.adapt_steps:
        raise ValueError("--adapt-carry needs --adapt N (N > 0)")
    depth = args.save_depth
    if depth not in (None, _DERIVED) and depth.suffix.lower() not in DEPTH_SUFFIXES:
        raise ValueError(f"--save-depth must end in {' or '.join(DEPTH_SUFFIXES)}, got {depth}")
    folders = _folder_mode(args)
    if not folders and args.output.suffix.lower() not in IMAGE_SUFFIXES:
        raise ValueError(f"-o must be an image file such as OUT.png, got {args.output}")


def _output_kinds(args: argparse.Namespace) -> tuple[str, ...]:
    """The output kinds asked for: the colour PNG and one per file option given."""
    asked = [kind for dest, kind in _FILE_OPTIONS.items() if getattr(args, dest) is not None]
    companions = [_COMPANIONS[kind][0] for kind in asked if kind in _COMPANIONS]
    return (*DEFAULT_OUTPUTS, *asked, *companions)


def _explicit_paths(args: argparse.Namespace) -> dict[str, Path]:
    """Output kind -> the PATH given to its option (options given without one are left out)."""
    paths = {
        kind: getattr(args, dest) for dest, kind in _FILE_OPTIONS.items() if getattr(args, dest) not in (None, _DERIVED)
    }
    for kind, (companion, suffix) in _COMPANIONS.items():
        if kind in paths:
            paths[companion] = paths[kind].with_suffix(suffix)
    return paths


def _needs_calibration(args: argparse.Namespace) -> bool:
    return any(OUTPUT_KINDS[kind].needs_calibration for kind in _output_kinds(args))


def _calibration(args: argparse.Namespace, default: Any = None) -> Any:
    """The Calibration from --calib or --focal/--baseline/--doffs/--cx/--cy, else ``default``;
    None when no output needs one."""
    from ..io.calibration import Calibration, read_calibration

    if not _needs_calibration(args):
        return None
    if args.calib is not None:
        return read_calibration(args.calib)
    if args.focal is not None:
        return Calibration(focal=args.focal, baseline_m=args.baseline, doffs=args.doffs, cx=args.cx, cy=args.cy)
    return default


def _vmax(args: argparse.Namespace) -> float | None:
    """The disparity of the colour map's last colour (--color-scale); None: the image's p99."""
    return float(args.max_disp) if args.color_scale == "max-disp" else None


def _make_matcher(args: argparse.Namespace):
    from ..inference import StereoMatcher

    if args.max_disp >= 1 and args.max_disp % DISP_MULTIPLE:
        network = -(-args.max_disp // DISP_MULTIPLE) * DISP_MULTIPLE
        print(
            f"ltnet {args.command}: --max-disp {args.max_disp}: the network searches {network} px (a multiple of "
            f"{DISP_MULTIPLE}); disparities are clipped to {args.max_disp}",
            file=sys.stderr,
        )

    return report_weight_warnings(
        args,
        lambda: StereoMatcher(
            args.weights,
            max_disp=args.max_disp,
            precision=args.precision,
            threads=args.threads,
            adapt_steps=args.adapt_steps,
            adapt_carry=args.adapt_carry,
            scale=args.scale,
            model=args.model,
        ),
    )


def run_predict(args: argparse.Namespace) -> int:
    """Handler of ``ltnet predict`` (see :func:`add_predict_parser`)."""
    _check_predict_args(args)
    if args.demo:
        return _run_demo(args)
    if args.video:
        return _run_video(args)
    if _folder_mode(args):
        return _run_folders(args)
    from ..io.pairs import read_pair

    calibration = _calibration(args)
    left, right = read_pair(args.left, args.right)
    _, seconds, _ = _predict_and_write(args, left, right, calibration)
    if not args.quiet:
        written = ", ".join(str(path) for path in args.written.values())
        print(f"ltnet predict: {left.shape[1]}x{left.shape[0]} pair in {seconds:.2f} s; wrote {written}")
    return EXIT_OK


def _predict_and_write(args: argparse.Namespace, left: Any, right: Any, calibration: Any) -> tuple[Any, float, Any]:
    """Run one pair and write ``-o`` and the files asked for; (disparity, inference seconds,
    the matcher). ``args.written`` gets the files (kind -> path)."""
    import time

    from ..io.outputs import check_writable, needs_confidence, output_paths, write_outputs

    kinds = _output_kinds(args)
    paths = {"png": args.output, **_explicit_paths(args)}
    base = args.output.with_suffix("")
    check_writable(output_paths(base, kinds, paths).values(), "output")  # a bad PATH fails before the work
    if calibration is not None:
        calibration.for_size(*left.shape[:2])  # so does a calibration of another size
    matcher = _make_matcher(args)
    start = time.perf_counter()
    confidence = None
    if needs_confidence(kinds, args.min_confidence):
        disp, confidence = matcher.compute(left, right, return_confidence=True)
    else:
        disp = matcher.compute(left, right)
    seconds = time.perf_counter() - start
    args.written = write_outputs(
        disp,
        base,
        kinds,
        calibration=calibration,
        image=left,
        vmax=_vmax(args),
        ply_binary=not args.ply_ascii,
        paths=paths,
        confidence=confidence,
        min_confidence=args.min_confidence,
    )
    return disp, seconds, matcher


def _run_video(args: argparse.Namespace) -> int:
    from ..io.video import predict_video

    npy_dir = None
    if args.save_npy is not None:
        npy_dir = args.output.with_name(args.output.stem + "_frames") if args.save_npy is _DERIVED else args.save_npy
    matcher = _make_matcher(args)
    result = predict_video(
        args.left,
        args.right,
        args.output,
        matcher,
        side_by_side=args.side_by_side,
        npy_dir=npy_dir,
        vmax=float(args.max_disp),
        progress=not args.quiet,
    )
    if not args.quiet:
        where = f" and {result.frames} .npy in {npy_dir}" if npy_dir is not None else ""
        print(
            f"ltnet predict: {result.frames} frames in {result.seconds:.1f} s ({result.fps:.2f} frames/s, "
            f"inference {result.inference_seconds / result.frames:.3f} s/frame); wrote {result.video}{where}"
        )
    return EXIT_OK


def _folder_mode(args: argparse.Namespace) -> bool:
    """Many pairs: a --pairs list, one folder of pairs, or two folders (not --demo)."""
    if args.demo:
        return False
    return args.pairs is not None or args.right is None or args.left.is_dir() or args.right.is_dir()


def _pairs(args: argparse.Namespace) -> list:
    """The pairs of folder mode: --pairs LIST, LEFT_DIR RIGHT_DIR, or one folder found by names."""
    from ..io.pairs import find_pairs, pair_folders, read_pair_list

    if args.pairs is not None:
        return read_pair_list(args.pairs)
    if args.right is None:
        return find_pairs(args.left)
    if not (args.left.is_dir() and args.right.is_dir()):
        raise ValueError(f"LEFT and RIGHT must both be folders or both be files, got {args.left} and {args.right}")
    return pair_folders(args.left, args.right)


def _run_folders(args: argparse.Namespace) -> int:
    from ..predict import predict_pairs

    explicit = [dest for dest, kind in _FILE_OPTIONS.items() if kind in _explicit_paths(args)]
    if explicit:
        names = ", ".join(map(option_name, explicit))
        raise ValueError(f"in folder mode {names} take no PATH: files are named after each pair")
    calibration = _calibration(args)
    pairs = _pairs(args)
    # The matcher is built after predict_pairs has checked the pairs and OUT.
    done = predict_pairs(
        pairs,
        args.output,
        lambda: _make_matcher(args),
        _output_kinds(args),
        calibration=calibration,
        vmax=_vmax(args),
        ply_binary=not args.ply_ascii,
        progress=not args.quiet,
        min_confidence=args.min_confidence,
    )
    if args.quiet:
        return EXIT_OK
    width = max(4, *(len(prediction.pair.name) for prediction in done))
    print(f"{'pair':<{width}}  {'size':>11}  seconds  written")
    for prediction in done:
        height, w = prediction.size
        written = prediction.files["png"]
        print(f"{prediction.pair.name:<{width}}  {f'{height}x{w}':>11}  {prediction.seconds:7.3f}  {written}")
    total = sum(prediction.seconds for prediction in done)
    print(f"{len(done)} pairs, {total / len(done):.3f} s per pair (inference only; the first includes warm-up)")
    return EXIT_OK


def _run_demo(args: argparse.Namespace) -> int:
    import numpy as np

    from ..io.demo import MOTORCYCLE_CALIBRATION, load_demo_pair
    from ..metrics import disparity_metrics

    # The pair's own calibration serves --save-depth / --ply unless one is given.
    calibration = _calibration(args, default=MOTORCYCLE_CALIBRATION)
    left, right, gt = load_demo_pair()
    disp, seconds, matcher = _predict_and_write(args, left, right, calibration)
    # skimage marks unknown ground truth with NaN; 0 would be unknown too (no pixel at infinity).
    metrics = disparity_metrics(disp, gt, valid=np.isfinite(gt) & (np.nan_to_num(gt) > 0))
    note = "" if matcher.trained else " (random weights: meaningless)"
    if args.quiet:
        return EXIT_OK
    print(
        f"Motorcycle {left.shape[1]}x{left.shape[0]}: EPE {metrics['epe']:.2f} px, bad-3 "
        f"{metrics['bad3']:.1f} % over {metrics['pixels']} pixels with ground truth, "
        f"{seconds:.2f} s{note}; wrote {args.output}"
    )
    return EXIT_OK
