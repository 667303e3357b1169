"""Files in, files out: the disparity of every pair of a folder layout, written as the output kinds
asked for (what ``ltnet predict LEFT_DIR RIGHT_DIR -o OUT`` does).

Example:
    >>> import ltnet
    >>> written = ltnet.predict_folder("lefts/", "rights/", "out/", outputs=("png", "npy"))  # doctest: +SKIP
    >>> written[0].files  # doctest: +SKIP
    {'png': PosixPath('out/0001.png'), 'npy': PosixPath('out/0001.npy')}

Shape letters: H x W image size.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from ._types import PathLike
from .inference import StereoMatcher
from .io.calibration import Calibration
from .io.outputs import (
    DEFAULT_OUTPUTS,
    check_min_confidence,
    check_outputs,
    check_writable,
    needs_confidence,
    write_outputs,
)
from .io.pairs import ImagePair, check_pairs, pair_folders, read_pair

__all__ = ["Prediction", "predict_pairs", "predict_folder"]

# A matcher, a function that builds one (called once the inputs are checked), or None for
# StereoMatcher() with the shipped weights.
MatcherLike = StereoMatcher | Callable[[], StereoMatcher] | None


@dataclass(frozen=True)
class Prediction:
    """What was done for one pair.

    Attributes:
        pair: the pair's files and name.
        files: output kind -> the file written (``{"png": out/<name>.png, ...}``).
        size: (H, W) of the pair.
        seconds: wall time of :meth:`StereoMatcher.compute` alone (the first pair of a size
            includes the warm-up).
    """

    pair: ImagePair
    files: dict[str, Path]
    size: tuple[int, int]
    seconds: float


def _check(
    fn: str,
    pairs: Iterable[ImagePair],
    out_dir: PathLike,
    outputs: str | Iterable[str],
    calibration: Calibration | None,
) -> tuple[list[ImagePair], tuple[str, ...], Path]:
    """(pairs, output kinds, out_dir) checked, before any work."""
    pairs = check_pairs(pairs, fn)
    kinds = check_outputs(outputs, calibration, fn=fn)
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise NotADirectoryError(f"{fn}: out_dir {out_dir} is a file, expected a folder")
    check_writable([out_dir / "probe"], fn)
    inputs = {path.parent.resolve() for pair in pairs for path in (pair.left, pair.right)}
    if out_dir.resolve() in inputs:
        raise ValueError(f"{fn}: out_dir must not be an input folder (its images would be overwritten): {out_dir}")
    return pairs, kinds, out_dir


def _matcher(fn: str, matcher: MatcherLike) -> StereoMatcher:
    if matcher is None:
        return StereoMatcher()
    if not callable(getattr(matcher, "compute", None)) and callable(matcher):
        matcher = matcher()  # a factory, called now that the inputs are checked
    if not callable(getattr(matcher, "compute", None)):
        raise TypeError(
            f"{fn}: matcher must be a StereoMatcher, a function returning one, or None, got "
            f"{type(matcher).__name__} (for a weights file, pass StereoMatcher(weights))"
        )
    return matcher


def predict_pairs(
    pairs: Iterable[ImagePair],
    out_dir: PathLike,
    matcher: MatcherLike = None,
    outputs: str | Iterable[str] = DEFAULT_OUTPUTS,
    *,
    calibration: Calibration | None = None,
    vmax: float | None = None,
    ply_binary: bool = True,
    progress: bool = False,
    min_confidence: float | None = None,
) -> list[Prediction]:
    """Predict every pair and write its outputs to ``out_dir/<pair name><suffix>``.

    The pairs, outputs and calibration are checked before the first pair runs; ``out_dir`` is
    created if needed.

    Args:
        pairs: the pairs, e.g. from :func:`ltnet.io.pairs.pair_folders`; names must be unique.
        out_dir: the output folder; not a folder that holds input images.
        matcher: the :class:`StereoMatcher` that runs them, or a function without arguments
            that builds one (called after the checks: a bad argument fails before the weights
            load). Default: None, ``StereoMatcher()`` (the shipped weights, max_disp 192).
        outputs: names of :data:`ltnet.io.outputs.OUTPUT_KINDS`. Default: ``("png",)``.
        calibration: the cameras' :class:`~ltnet.io.calibration.Calibration`, needed for
            ``depth`` and ``ply`` (the same for every pair). Default: None.
        vmax: the disparity drawn with the last colour in ``png``; default: each image's 99th
            percentile.
        ply_binary: binary PLY, else ASCII. Default: True.
        progress: show a progress bar on stderr. Default: False.
        min_confidence: pixels whose confidence is below this are invalid in every output
            (see :mod:`ltnet.io.outputs`). Default: None.

    Returns:
        one :class:`Prediction` per pair, in order.

    Raises:
        ValueError / TypeError: an argument is invalid (the message names it).
        OSError, DataFormatError: an image cannot be read or a file cannot be written (the
            pairs before it are written).
    """
    fn = "predict_pairs"
    pairs, kinds, out_dir = _check(fn, pairs, out_dir, outputs, calibration)
    check_min_confidence(fn, min_confidence)
    matcher = _matcher(fn, matcher)
    if progress:
        from tqdm import tqdm

        pairs = tqdm(pairs, desc="ltnet predict", unit="pair", file=sys.stderr)
    with_confidence = needs_confidence(kinds, min_confidence)
    out_dir.mkdir(parents=True, exist_ok=True)
    done = []
    for pair in pairs:
        left, right = read_pair(pair.left, pair.right)
        if calibration is not None:
            calibration.for_size(*left.shape[:2])  # a calibration of another size fails first
        start = time.perf_counter()
        confidence = None
        if with_confidence:
            disparity, confidence = matcher.compute(left, right, return_confidence=True)
        else:
            disparity = matcher.compute(left, right)
        seconds = time.perf_counter() - start
        files = write_outputs(
            disparity,
            out_dir / pair.name,
            kinds,
            calibration=calibration,
            image=left,
            vmax=vmax,
            ply_binary=ply_binary,
            confidence=confidence,
            min_confidence=min_confidence,
        )
        done.append(Prediction(pair, files, disparity.shape, seconds))
    return done


def predict_folder(
    left_dir: PathLike,
    right_dir: PathLike,
    out_dir: PathLike,
    matcher: MatcherLike = None,
    outputs: str | Iterable[str] = DEFAULT_OUTPUTS,
    *,
    calibration: Calibration | None = None,
    vmax: float | None = None,
    ply_binary: bool = True,
    progress: bool = False,
    min_confidence: float | None = None,
) -> list[Prediction]:
    """Predict the same-named image pairs of two folders (``left_dir/x.png`` with
    ``right_dir/x.png``) and write ``out_dir/x.png`` and the other outputs asked for.

    Args:
        left_dir: the folder of left images.
        right_dir: the folder of right images (another folder); see
            :func:`ltnet.io.pairs.pair_folders`.
        out_dir: the output folder, created if needed; not ``left_dir`` or ``right_dir``.
        matcher: the :class:`StereoMatcher` to run, or a function without arguments that
            builds one. Default: None, ``StereoMatcher()`` (the shipped weights, max_disp 192).
            Either is built after the folders are checked.
        outputs: names of :data:`ltnet.io.outputs.OUTPUT_KINDS`: ``png``, ``npy``, ``pfm``,
            ``png16``, ``depth``, ``ply``, ``confidence``, ``confidence_npy``. Default: ``("png",)``.
        calibration: needed for ``depth`` and ``ply``, e.g.
            ``ltnet.io.calibration.read_calibration("calib.txt")``. Default: None.
        vmax: the disparity drawn with the last colour in ``png`` (e.g. ``matcher.max_disp``
            for colours comparable between images); default: each image's 99th percentile.
        ply_binary: binary PLY, else ASCII. Default: True.
        progress: show a progress bar on stderr. Default: False.
        min_confidence: pixels of lower confidence are invalid in every output. Default: None.

    Returns:
        one :class:`Prediction` per pair (its files, size and inference time), in file-name order.

    Raises:
        NotADirectoryError: a folder does not exist.
        ValueError / TypeError: an argument is invalid, the folders are the same, or no image
            has a partner (the message names it).
        OSError, DataFormatError: an image cannot be read or a file cannot be written.
    """
    return predict_pairs(
        pair_folders(left_dir, right_dir),
        out_dir,
        matcher,
        outputs,
        calibration=calibration,
        vmax=vmax,
        ply_binary=ply_binary,
        progress=progress,
        min_confidence=min_confidence,
    )
