"""ltnet.io.video and ltnet predict --video: frames of two videos or one side-by-side video through a
matcher, the disparity video and the per-frame npy files."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from ltnet.cli import main
from ltnet.io.video import predict_video, video_frames

H, W, FRAMES = 48, 64, 4


class Brightness:
    """A stand-in matcher: the disparity is the left frame's red channel / 8 (checkable exactly)."""

    max_disp = 32

    def __init__(self) -> None:
        self.calls = 0

    def compute(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        assert left.shape == right.shape and left.dtype == np.uint8
        self.calls += 1
        return left[..., 0].astype(np.float32) / 8


def _write_video(path: Path, frames: list[np.ndarray], fps: float = 12.0) -> Path:
    height, width = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    assert writer.isOpened()
    for frame in frames:
        writer.write(frame[..., ::-1].copy())
    writer.release()
    return path


def _frames(seed: int, count: int = FRAMES, width: int = W) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    coarse = [rng.integers(0, 256, (H // 8, width // 8, 3), dtype=np.uint8) for _ in range(count)]
    return [cv2.resize(c, (width, H), interpolation=cv2.INTER_NEAREST) for c in coarse]


def _decoded(path: Path) -> list[np.ndarray]:
    capture = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, frame = capture.read()
        if not ok:
            return frames
        frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))


@pytest.fixture
def videos(tmp_path) -> tuple[Path, Path]:
    return _write_video(tmp_path / "l.mp4", _frames(0)), _write_video(tmp_path / "r.mp4", _frames(1))


def test_two_videos_frame_by_frame(tmp_path, videos):
    matcher = Brightness()
    result = predict_video(*videos, tmp_path / "out" / "disp.mp4", matcher, npy_dir=tmp_path / "npy")
    assert (result.frames, matcher.calls) == (FRAMES, FRAMES) and result.fps > 0
    decoded_left = _decoded(videos[0])
    for i, left in enumerate(decoded_left):
        np.testing.assert_array_equal(np.load(tmp_path / "npy" / f"{i:06d}.npy"), left[..., 0] / np.float32(8))
    written = _decoded(tmp_path / "out" / "disp.mp4")
    assert len(written) == FRAMES and written[0].shape == (H, W, 3)


def test_one_side_by_side_video_is_split_in_halves(tmp_path):
    both = [np.hstack([a, b]) for a, b in zip(_frames(0), _frames(1))]
    video = _write_video(tmp_path / "sbs.mp4", both)
    pairs = list(video_frames(video, side_by_side=True))
    decoded = _decoded(video)
    assert len(pairs) == FRAMES
    np.testing.assert_array_equal(pairs[2][0], decoded[2][:, :W])
    np.testing.assert_array_equal(pairs[2][1], decoded[2][:, W:])


def test_bad_videos_are_refused_before_any_frame(tmp_path, videos):
    matcher = Brightness()
    with pytest.raises(FileNotFoundError, match="no such video"):
        predict_video(videos[0], tmp_path / "nope.mp4", tmp_path / "o.mp4", matcher)
    not_video = tmp_path / "notes.mp4"
    not_video.write_bytes(b"not a video at all")
    with pytest.raises(ValueError, match="cannot decode"):
        predict_video(videos[0], not_video, tmp_path / "o.mp4", matcher)
    with pytest.raises(ValueError, match="out must end in"):
        predict_video(*videos, tmp_path / "o.png", matcher)
    with pytest.raises(ValueError, match="two videos, or one video with side_by_side"):
        predict_video(videos[0], None, tmp_path / "o.mp4", matcher)
    assert matcher.calls == 0


def test_two_sizes_are_an_error_naming_the_frame(tmp_path):
    left = _write_video(tmp_path / "l.mp4", _frames(0))
    right = _write_video(tmp_path / "r.mp4", _frames(1, width=2 * W))
    with pytest.raises(ValueError, match="frame 0: the left frame is 64x48, the right 128x48"):
        list(video_frames(left, right))


def test_the_command_line(tmp_path, videos, monkeypatch, capsys):
    monkeypatch.setattr("ltnet.cli.predict._make_matcher", lambda args: Brightness())
    out = tmp_path / "disp.mp4"
    assert main(["predict", "--video", *map(str, videos), "-o", str(out), "--save-npy"]) == 0
    printed = capsys.readouterr().out
    assert f"{FRAMES} frames" in printed and "frames/s" in printed
    frames = sorted((tmp_path / "disp_frames").glob("*.npy"))
    assert len(frames) == FRAMES
    scale = np.percentile(np.concatenate([np.load(path) for path in frames]), 99)  # --color-scale p99: the clip's
    assert f"colours 0-{scale:.3g} px" in printed
    assert main(["predict", "--video", *map(str, videos), "-o", str(out), "--color-scale", "max-disp", "-q"]) == 0
    assert main(["predict", "--video", *map(str, videos), "-o", str(tmp_path / "d.mp4"), "--ply"]) == 2
    assert "--video writes the disparity video and --save-npy frames only, not --ply" in capsys.readouterr().err
    assert main(["predict", "--side-by-side", *map(str, videos), "-o", str(out)]) == 2
    assert "--side-by-side goes with --video" in capsys.readouterr().err


def _colour_error(frame: np.ndarray, disparity: np.ndarray, vmax: float) -> float:
    from ltnet.visualize import colorize_disparity

    return float(np.abs(frame.astype(np.float32) - colorize_disparity(disparity, vmax=vmax)).mean())


def test_the_colour_scale_is_the_first_frames_99th_percentile_for_the_whole_clip(tmp_path):
    from ltnet.io.video import COLOR_FRAMES

    count = COLOR_FRAMES + 2
    left = _write_video(tmp_path / "l.mp4", _frames(0, count))
    right = _write_video(tmp_path / "r.mp4", _frames(1, count))
    result = predict_video(left, right, tmp_path / "d.mp4", Brightness(), npy_dir=tmp_path / "npy")
    disparities = [np.load(tmp_path / "npy" / f"{i:06d}.npy") for i in range(count)]
    assert result.vmax == pytest.approx(np.percentile(np.concatenate(disparities[:COLOR_FRAMES]), 99))
    assert result.vmax < Brightness.max_disp * 0.999  # not max_disp: red / 8 stays below 32
    # Every frame, the last ones too, is drawn with that scale (closer than with max_disp; mp4 is lossy).
    for frame, disparity in zip(_decoded(tmp_path / "d.mp4"), disparities):
        assert _colour_error(frame, disparity, result.vmax) < _colour_error(frame, disparity, Brightness.max_disp)
    given = predict_video(left, right, tmp_path / "d2.mp4", Brightness(), vmax=12.0)
    assert given.vmax == 12.0


def test_a_clip_shorter_than_the_colour_frames_is_scaled_from_all_of_them(tmp_path, videos):
    result = predict_video(*videos, tmp_path / "d.mp4", Brightness(), npy_dir=tmp_path / "npy")
    disparities = [np.load(path) for path in sorted((tmp_path / "npy").glob("*.npy"))]
    assert len(disparities) == FRAMES and result.vmax == pytest.approx(np.percentile(np.concatenate(disparities), 99))
    assert len(_decoded(tmp_path / "d.mp4")) == FRAMES


class _Zeros(torch.nn.Module):
    """A stand-in network: zero disparity (the order check does not look at it)."""

    max_disp = 192

    def forward(self, left, right):
        return torch.zeros(left.shape[0], 1, *left.shape[-2:])


def test_a_swapped_stereo_video_warns_once_for_the_clip(tmp_path, oakd_dir):
    import warnings

    from ltnet.inference import StereoMatcher
    from ltnet.pair_order import SwappedPairWarning

    # Three frames of the OAK-D desk: the right camera's images given as the left video.
    views = [
        cv2.cvtColor(cv2.imread(str(oakd_dir / f"desk_{side}.png")), cv2.COLOR_BGR2RGB) for side in ("left", "right")
    ]
    left, right = (_write_video(tmp_path / f"{side}.mp4", [view] * 3) for side, view in zip("lr", views))
    matcher = StereoMatcher.from_model(_Zeros(), threads=1)
    for videos, expected in (((left, right), 0), ((right, left), 1)):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            result = predict_video(*videos, tmp_path / "d.mp4", matcher)
        assert result.frames == 3
        assert [w.category for w in caught if issubclass(w.category, SwappedPairWarning)] == [
            SwappedPairWarning
        ] * expected
