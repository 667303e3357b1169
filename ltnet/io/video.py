"""Stereo video: frames from two videos (or one side-by-side video) through a matcher, written
as a colour-mapped disparity video (and, optionally, one ``.npy`` disparity per frame).

Frames stream: one pair is decoded, predicted and written at a time, so a video of any length
runs in the memory of one frame; the matcher reuses its buffers from frame to frame (one size).
Videos are read and written with OpenCV (FFmpeg inside opencv-python-headless); the disparity
video is MPEG-4 (``mp4v``) at the input's frame rate.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .._types import PathLike
from .atomic import atomic_write, commit, partial_path

__all__ = ["VideoResult", "video_frames", "predict_video"]


# The frame rate written when the input does not say one.
FALLBACK_FPS = 10.0
# Video containers OpenCV writes with the mp4v codec.
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv")
# A clip's colour scale: the COLOR_PERCENTILE of its first COLOR_FRAMES frames' disparities, then
# fixed for the rest of the clip (a scale per frame would flicker; max_disp left indoor OAK-D
# frames, at 10-60 px against 192, almost all blue).
COLOR_FRAMES = 5


@dataclass
class VideoResult:
    """What :func:`predict_video` did.

    Attributes:
        frames: frame pairs predicted.
        seconds: wall time of the whole run (decoding, inference, writing).
        inference_seconds: time in :meth:`StereoMatcher.compute` alone.
        video: the disparity video written.
        npy_dir: the folder of per-frame disparities, or None.
        vmax: the disparity drawn with the last colour throughout the video.
    """

    frames: int
    seconds: float
    inference_seconds: float
    video: Path
    npy_dir: Path | None
    vmax: float | None = None

    @property
    def fps(self) -> float:
        """Frame pairs per second, end to end."""
        return self.frames / self.seconds if self.seconds > 0 else float("nan")


def _open(fn: str, path: PathLike) -> Any:
    import cv2

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{fn}: no such video: {path}")
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise ValueError(f"{fn}: OpenCV cannot decode {path} as a video")
    return capture


def video_frames(
    left: PathLike, right: PathLike | None = None, *, side_by_side: bool = False
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Yield ``(left, right)`` RGB uint8 frames: of two videos frame by frame (they must have the
    same size; the shorter one ends the stream), or of one side-by-side video split in halves.

    Raises:
        FileNotFoundError / ValueError: a video is missing or cannot be decoded, the two sizes
            differ, or a side-by-side frame has an odd width.
    """
    import cv2

    fn = "video_frames"
    if side_by_side == (right is not None):
        raise ValueError(f"{fn}: give two videos, or one video with side_by_side=True")
    captures = [_open(fn, left)] + ([] if right is None else [_open(fn, right)])
    try:
        index = 0
        while True:
            frames = []
            for capture in captures:
                ok, frame = capture.read()
                if not ok:
                    return
                frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
            if side_by_side:
                width = frames[0].shape[1]
                if width % 2:
                    raise ValueError(f"{fn}: a side-by-side frame must have an even width, got {width}")
                frames = [frames[0][:, : width // 2], frames[0][:, width // 2 :]]
            if frames[0].shape != frames[1].shape:
                raise ValueError(
                    f"{fn}: frame {index}: the left frame is {frames[0].shape[1]}x{frames[0].shape[0]}, the right "
                    f"{frames[1].shape[1]}x{frames[1].shape[0]}"
                )
            yield np.ascontiguousarray(frames[0]), np.ascontiguousarray(frames[1])
            index += 1
    finally:
        for capture in captures:
            capture.release()


def predict_video(
    left: PathLike,
    right: PathLike | None,
    out: PathLike,
    matcher: Any = None,
    *,
    side_by_side: bool = False,
    npy_dir: PathLike | None = None,
    vmax: float | None = None,
    progress: bool = False,
) -> VideoResult:
    """Predict every frame pair of a stereo video and write the colour-mapped disparity video.

    Args:
        left: the left video, or the side-by-side video.
        right: the right video, or None with ``side_by_side``.
        out: the disparity video (``.mp4``, ``.avi``, ``.mov`` or ``.mkv``; mp4v codec), written
            to a temporary name and renamed when complete (an interrupted run leaves none, and a
            video cannot be appended to: a new run starts from the first frame).
        matcher: the :class:`~ltnet.inference.StereoMatcher`. Default: None, ``StereoMatcher()``.
        side_by_side: ``left`` holds both views, left half and right half.
        npy_dir: also write ``npy_dir/000000.npy``, ... (float32 disparity per frame).
        vmax: the disparity of the last colour, the same for every frame. Default: None, the
            99th percentile of the first :data:`COLOR_FRAMES` frames' disparities, then fixed
            for the clip (colours mean the same disparity throughout, and span the scene's).
        progress: show a progress bar with the frame rate on stderr.

    Returns:
        the :class:`VideoResult`.

    Raises:
        ValueError / FileNotFoundError: a bad argument or video (checked before any frame runs).
        OSError: the output video cannot be written.
    """
    import cv2

    from ..inference import StereoMatcher
    from ..visualize import colorize_disparity

    fn = "predict_video"
    out = Path(out)
    if out.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"{fn}: out must end in {', '.join(VIDEO_SUFFIXES)}, got {out}")
    if side_by_side == (right is not None):
        raise ValueError(f"{fn}: give two videos, or one video with side_by_side=True")
    rates = []
    for path in (left,) if right is None else (left, right):  # both readable before any work
        capture = _open(fn, path)
        rates.append(capture.get(cv2.CAP_PROP_FPS))
        capture.release()
    fps = rates[0] or FALLBACK_FPS
    frames = video_frames(left, right, side_by_side=side_by_side)
    matcher = StereoMatcher() if matcher is None else matcher
    scale = None if vmax is None else float(vmax)
    pending: list[np.ndarray] = []  # the first frames' disparities, until the scale is fixed
    out.parent.mkdir(parents=True, exist_ok=True)
    if npy_dir is not None:
        npy_dir = Path(npy_dir)
        npy_dir.mkdir(parents=True, exist_ok=True)
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, desc="ltnet predict --video", unit="frame", file=sys.stderr)
    writer = None
    partial = partial_path(out)  # renamed to out once every frame is in: a video cannot be resumed

    def write(disparities: list[np.ndarray]) -> None:
        nonlocal writer
        for disparity in disparities:
            if writer is None:
                height, width = disparity.shape
                writer = cv2.VideoWriter(str(partial), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
                if not writer.isOpened():
                    raise OSError(f"{fn}: cannot write the video {out}")
            writer.write(cv2.cvtColor(colorize_disparity(disparity, vmax=scale), cv2.COLOR_RGB2BGR))

    # One rig: the first frame's order holds for the clip, so only it is checked for swapped views.
    first, later = ({"check_order": True}, {"check_order": False}) if isinstance(matcher, StereoMatcher) else ({}, {})
    start, inference, count = time.perf_counter(), 0.0, 0
    try:
        for left_frame, right_frame in frames:
            t0 = time.perf_counter()
            disparity = matcher.compute(left_frame, right_frame, **(later if count else first))
            inference += time.perf_counter() - t0
            if npy_dir is not None:
                with atomic_write(npy_dir / f"{count:06d}.npy") as temporary:
                    np.save(temporary, disparity)
            count += 1
            if scale is None:
                pending.append(disparity)
                if len(pending) < COLOR_FRAMES:
                    continue
                scale = _clip_color_scale(pending, matcher.max_disp)
                disparity, pending = pending, []
                write(disparity)
            else:
                write([disparity])
        if pending:  # a clip shorter than COLOR_FRAMES
            scale = _clip_color_scale(pending, matcher.max_disp)
            write(pending)
    except BaseException:
        if writer is not None:
            writer.release()
            writer = None
        partial.unlink(missing_ok=True)  # no partial video under any name
        raise
    finally:
        if writer is not None:
            writer.release()
    if count == 0:
        raise ValueError(f"{fn}: {left} has no frames")
    commit(partial, out)
    return VideoResult(count, time.perf_counter() - start, inference, out, npy_dir, scale)


def _clip_color_scale(disparities: list[np.ndarray], fallback: float) -> float:
    """The COLOR_PERCENTILE of the disparities' finite values; ``fallback`` where that is not > 0."""
    from ..visualize import COLOR_PERCENTILE

    values = np.concatenate([d[np.isfinite(d)].ravel() for d in disparities])
    scale = float(np.percentile(values, COLOR_PERCENTILE)) if values.size else 0.0
    return scale if scale > 0 else float(fallback)
