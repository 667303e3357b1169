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

from ..exit_codes import EXIT_INTERRUPTED, EXIT_OK, EXIT_SOME_FAILED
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
    plain_warnings,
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
# Why --video takes no --resume.
VIDEO_RESUME = (
    "--resume does not apply to --video: a video file cannot be appended to, so a --video run starts from the "
    "first frame (an interrupted one leaves no partial video: it is written to a temporary name and renamed "
    "when complete)"
)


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
            "  ltnet predict lefts/ rights/ -o out/ --resume      # after a kill: only what is missing\n"
            "  torchrun --standalone --nproc-per-node 4 -m ltnet predict lefts/ rights/ -o out/ --resume\n"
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
        "colour range for the scene; with --video, of the first 5 frames, then fixed for the clip) or "
        "--max-disp (comparable between images)",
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
    calib.add_argument(
        "--depth-range",
        nargs=2,
        type=float,
        metavar=("MIN", "MAX"),
        help="depths in metres that --save-depth and --ply keep (MAX may be inf); the others are NaN in the "
        "depth map and absent from the PLY, and never a point below 1 px of disparity (omitted: the "
        "calibration's depth_range, as in stereodemo's JSON, else any depth)",
    )
    batch = parser.add_argument_group("many pairs (folders, --pairs LIST): resuming, failures, sharding")
    batch.add_argument(
        "--resume",
        action="store_true",
        help="skip the pairs whose outputs (every kind asked for) are all in OUT and predict the rest, as an "
        "uninterrupted run would (one pair: nothing to do when its files are there; not with --video)",
    )
    batch.add_argument(
        "--fail-fast",
        action="store_true",
        help="stop at the first pair that cannot be read, predicted or written (omitted: name it on stderr, go "
        "on, and exit with 1 at the end)",
    )
    batch.add_argument(
        "--shard",
        type=_shard,
        metavar="K/N",
        help="predict only the K-th of N blocks of the pairs (0 <= K < N), e.g. one task of a cluster array; "
        "its report is OUT/ltnet-predict.rank-K.json (omitted: every pair; under torchrun this rank's block)",
    )
    parser.set_defaults(handler=run_predict)
    return parser


def _shard(text: str) -> tuple[int, int]:
    """``--shard K/N`` -> (K, N)."""
    rank, slash, world_size = text.partition("/")
    if slash and rank.strip().isdigit() and world_size.strip().isdigit() and 0 <= int(rank) < int(world_size):
        return int(rank), int(world_size)
    raise argparse.ArgumentTypeError(f"expected K/N with 0 <= K < N (e.g. 0/4), got {text!r}")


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


def _check_inputs_exist(args: argparse.Namespace) -> None:
    """A missing input is named as missing, before any other check (which would otherwise blame
    -o or the folder layout)."""
    inputs = {
        "LEFT": args.left,
        "RIGHT": args.right,
        "--pairs": args.pairs,
        "--calib": args.calib,
        "--weights": args.weights,
    }
    missing = [f"{name} {path} does not exist" for name, path in inputs.items() if path and not path.exists()]
    if missing:
        raise FileNotFoundError("; ".join(missing))


def _check_swallowed_input(args: argparse.Namespace) -> None:
    """An option with an optional PATH written before LEFT RIGHT takes the left image as its PATH
    (``--save-npy L.png R.png``): say so, rather than complain about the one input left."""
    from ..io.pairs import IMAGE_SUFFIXES
    from ..io.video import VIDEO_SUFFIXES

    if args.demo or args.pairs is not None:
        return
    one_input = args.left is None or (args.right is None and not args.side_by_side and not args.left.is_dir())
    input_suffixes = VIDEO_SUFFIXES if args.video else IMAGE_SUFFIXES
    for dest in _FILE_OPTIONS:
        value = getattr(args, dest)
        if value in (None, _DERIVED):
            continue
        an_input = value.is_file() and value.suffix.lower() in input_suffixes and one_input
        a_folder = value.is_dir() and not args.video  # only --video --save-npy takes a folder
        if an_input or a_folder:
            option = option_name(dest)
            rest = [str(path) for path in (args.left, args.right) if path is not None]
            left = f"leaving {' '.join(rest)} as LEFT RIGHT" if rest else "leaving no LEFT"
            meant = " ".join([str(value), *rest])
            raise ValueError(
                f"{option} took {value} as its PATH (an optional PATH takes the word after it), {left}: write "
                f"{option} after LEFT RIGHT (ltnet predict {meant} -o {args.output} {option}) or give it a file "
                f"name ({option} FILE)"
            )


def _check_batch_args(args: argparse.Namespace) -> None:
    if args.resume and args.video:
        raise ValueError(VIDEO_RESUME)
    if args.resume and args.demo:
        raise ValueError("--resume goes with pairs, folders and --pairs LIST, not --demo")
    if args.shard is not None and (args.video or args.demo or not _folder_mode(args)):
        raise ValueError("--shard K/N goes with folders and --pairs LIST: one pair, --video or --demo is one job")


def _pair_outputs_present(args: argparse.Namespace) -> bool:
    """Every file a single pair would write is there and not empty (``--resume``)."""
    from ..io.outputs import output_paths

    paths = output_paths(
        args.output.with_suffix(""), _output_kinds(args), {"png": args.output, **_explicit_paths(args)}
    )
    return all(path.is_file() and path.stat().st_size > 0 for path in paths.values())


def _check_predict_args(args: argparse.Namespace) -> None:
    from ..io.pairs import IMAGE_SUFFIXES

    _check_inputs_exist(args)
    _check_swallowed_input(args)
    _check_batch_args(args)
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
    if args.depth_range is not None:
        near, far = args.depth_range
        if not (0 <= near < far):  # NaN fails too
            raise ValueError(f"--depth-range MIN MAX must be metres with 0 <= MIN < MAX, got {near:g} {far:g}")
        if not _needs_calibration(args):
            raise ValueError("--depth-range goes with --save-depth or --ply (the depths they keep)")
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


def _depth_range(args: argparse.Namespace) -> tuple[float, float] | None:
    """--depth-range as (near, far) metres; None: the calibration's."""
    return None if args.depth_range is None else tuple(args.depth_range)


def _depth_line(
    args: argparse.Namespace, calibration: Any, limits: tuple[float, float], left_out: int, pixels: int
) -> str:
    """One line: the depths that --save-depth / --ply kept, where from, and how many pixels they left out."""
    if args.depth_range is not None:
        source = "--depth-range"
    elif calibration.depth_range is not None:
        source = "the calibration's depth_range"
    else:
        source = "no depth range given: out to 1 px of disparity"
    near, far = limits
    return (
        f"ltnet predict: depth and point cloud keep {near:g}-{far:.3g} m ({source}): {left_out:,} of {pixels:,} "
        "pixels left out"
    )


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
    """Handler of ``ltnet predict`` (see :func:`add_predict_parser`). Ctrl-C ends it with
    :data:`~ltnet.exit_codes.EXIT_INTERRUPTED` and one line saying what was done and how to go on."""
    from ..io.pairs import UnpairedImageWarning
    from ..pair_order import SwappedPairWarning
    from ..predict import PredictionInterrupted

    try:
        with plain_warnings(args.command, SwappedPairWarning, UnpairedImageWarning):
            return _run_predict(args)
    except PredictionInterrupted as stop:
        print(_interrupted_line(args, stop.report), file=sys.stderr)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        print(_interrupted_line(args), file=sys.stderr)
        return EXIT_INTERRUPTED


def _run_predict(args: argparse.Namespace) -> int:
    _check_predict_args(args)
    context = _distributed_context(args)
    try:
        if args.demo:
            return _run_demo(args)
        if args.video:
            return _run_video(args)
        if _folder_mode(args):
            return _run_folders(args, context)
        return _run_pair(args)
    finally:
        context.close()


def _run_pair(args: argparse.Namespace) -> int:
    from ..io.pairs import read_pair

    if args.resume and _pair_outputs_present(args):
        if not args.quiet:
            print(f"ltnet predict: --resume: the pair's outputs are all there ({args.output}, ...); nothing to do")
        return EXIT_OK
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

    from ..inference import check_search_range
    from ..io.outputs import check_writable, needs_confidence, output_paths, write_outputs

    kinds = _output_kinds(args)
    paths = {"png": args.output, **_explicit_paths(args)}
    base = args.output.with_suffix("")
    check_writable(output_paths(base, kinds, paths).values(), "output")  # a bad PATH fails before the work
    if calibration is not None:
        calibration.for_size(*left.shape[:2])  # so does a calibration of another size
    check_search_range("", args.max_disp, left.shape[1], "--max-disp")  # and a range past the image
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
        depth_range=_depth_range(args),
    )
    if args.written.depth_left_out is not None and not args.quiet:
        limits, left_out = args.written.depth_limits, args.written.depth_left_out
        print(_depth_line(args, calibration, limits, left_out, disp.size))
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
        vmax=_vmax(args),
        progress=not args.quiet,
    )
    if not args.quiet:
        where = f" and {result.frames} .npy in {npy_dir}" if npy_dir is not None else ""
        print(
            f"ltnet predict: {result.frames} frames in {result.seconds:.1f} s ({result.fps:.2f} frames/s, "
            f"inference {result.inference_seconds / result.frames:.3f} s/frame); colours 0-{result.vmax:.3g} px; "
            f"wrote {result.video}{where}"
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


def _run_folders(args: argparse.Namespace, context: Any) -> int:
    from ..predict import predict_pairs

    explicit = [dest for dest, kind in _FILE_OPTIONS.items() if kind in _explicit_paths(args)]
    if explicit:
        names = ", ".join(map(option_name, explicit))
        raise ValueError(f"in folder mode {names} take no PATH: files are named after each pair")
    calibration = _calibration(args)
    pairs = _pairs(args)
    shard = (context.rank, context.world_size) if context.distributed else args.shard
    prefix = "ltnet predict" if shard is None else f"ltnet predict: rank {shard[0]} of {shard[1]}"
    # The matcher is built after predict_pairs has checked the pairs and OUT.
    report = predict_pairs(
        pairs,
        args.output,
        lambda: _make_matcher(args),
        _output_kinds(args),
        calibration=calibration,
        vmax=_vmax(args),
        ply_binary=not args.ply_ascii,
        progress=not args.quiet and context.is_main,  # one bar, not one per process
        min_confidence=args.min_confidence,
        resume=args.resume,
        fail_fast=args.fail_fast,
        shard=shard,
        on_failure=lambda failure: _print_line(f"{prefix}: {failure.pair.name}: failed: {failure.error}"),
        options={key: value for key, value in vars(args).items() if key != "handler"},
        depth_range=_depth_range(args),
    )
    job = _merge_rank_reports(context, report)
    if not args.quiet:
        _print_folder_summary(report, prefix, table=not context.distributed)
        counted = [p for p in report.written if p.depth_left_out is not None]
        if counted:
            left_out = sum(p.depth_left_out for p in counted)
            pixels = sum(p.size[0] * p.size[1] for p in counted)
            limits = calibration.depth_limits(_depth_range(args))
            print(_depth_line(args, calibration, limits, left_out, pixels) + f" over {len(counted)} pairs")
        if job is not None:
            print(f"ltnet predict: {job['summary']} over {context.world_size} processes; report {job['path']}")
    failed = job["failed"] if job is not None else report.failed
    if failed:
        names = ", ".join(failure["pair"] if job is not None else failure.pair.name for failure in failed[:5])
        more = f" and {len(failed) - 5} more" if len(failed) > 5 else ""
        where = job["path"] if job is not None else report.path
        total = job["pairs"] if job is not None else report.pairs
        print(
            f"{prefix}: {len(failed)} of {total} pairs failed ({names}{more}); the reasons are in {where}",
            file=sys.stderr,
        )
        return EXIT_SOME_FAILED
    return EXIT_OK


def _print_folder_summary(report: Any, prefix: str, table: bool) -> None:
    """The table of the pairs written (``table``) and the line of counts."""
    written = report.written
    if table and written:
        width = max(4, *(len(prediction.pair.name) for prediction in written))
        depth = any(prediction.depth_left_out is not None for prediction in written)
        left_out = "  left out" if depth else ""  # the pixels depth / PLY dropped (--depth-range)
        print(f"{'pair':<{width}}  {'size':>11}  seconds{left_out}  written")
        for prediction in written:
            height, w = prediction.size
            # Every kind written: the first file in full, the others (in the same folder) by name.
            first, *others = prediction.files.values()
            files = ", ".join([str(first), *(path.name for path in others)])
            count = f"  {prediction.depth_left_out:>8,}" if depth else ""
            print(f"{prediction.pair.name:<{width}}  {f'{height}x{w}':>11}  {prediction.seconds:7.3f}{count}  {files}")
    speed = ""
    if written:
        mean = sum(prediction.seconds for prediction in written) / len(written)
        speed = f", {mean:.3f} s per pair (inference only; the first includes warm-up)"
    print(f"{prefix}: {report.summary()}{speed}; report {report.path}")


def _print_line(line: str) -> None:
    """A line on stderr that does not break a progress bar."""
    from tqdm import tqdm

    tqdm.write(line, file=sys.stderr)


def _distributed_context(args: argparse.Namespace) -> Any:
    """This process's place in a torchrun job (one process without torchrun); under torchrun,
    ``--threads`` defaults to the cores divided by the processes per machine."""
    from ..train.distributed import DistributedContext

    context = DistributedContext.from_env("cpu")
    if not context.distributed:
        return context
    problem = None
    if args.demo or args.video or not _folder_mode(args):
        problem = (
            f"under torchrun ({context.world_size} processes) ltnet predict takes folders or --pairs LIST, whose "
            "pairs the processes share out: every process would write the same single pair, --video or --demo"
        )
    elif args.shard is not None:
        problem = "--shard K/N is for runs without torchrun: under torchrun each process takes its rank's block"
    if problem is not None:
        context.close()
        raise ValueError(problem)
    if args.threads is None:
        from ..train.distributed import threads_per_process

        args.threads = threads_per_process()
    return context


def _merge_rank_reports(context: Any, report: Any) -> dict | None:
    """Under torchrun, on rank 0: the whole job's record (every rank's report), written to
    OUT/ltnet-predict.json, with its ``path``; None elsewhere."""
    if not context.distributed:
        return None
    import torch.distributed as dist

    from ..predict import REPORT_NAME, merge_reports, write_report

    records = [None] * context.world_size if context.is_main else None
    dist.gather_object(report.to_dict(), records, dst=0)
    job = None
    if context.is_main:
        job = merge_reports(records)
        path = report.out_dir / REPORT_NAME
        write_report(path, job)
        job["path"] = path
    context.barrier()  # no process ends (torchrun would stop the others) before the job's report is written
    return job


def _interrupted_line(args: argparse.Namespace, report: Any = None) -> str:
    """What Ctrl-C stopped, what was done, and how to go on."""
    if report is not None:
        done = len(report.written) + len(report.skipped) + len(report.failed)
        counts = f"{len(report.written)} written, {len(report.skipped)} skipped, {len(report.failed)} failed"
        where = f"; report {report.path}" if report.path is not None else ""
        return (
            f"ltnet predict: interrupted after {done} of {report.pairs} pairs ({counts}){where}; run the same "
            "command with --resume to predict only the rest"
        )
    if args.video:
        return "ltnet predict: interrupted; no video was written: run the same command again (--video starts over)"
    if not args.demo and _folder_mode(args):
        return (
            "ltnet predict: interrupted; no file is left half-written: run the same command with --resume to "
            "predict what is missing"
        )
    return "ltnet predict: interrupted; no file is left half-written: run the same command again"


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
