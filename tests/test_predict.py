"""ltnet.predict: predict_folder / predict_pairs with a stand-in network (files in, files out)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
import torch.nn as nn

import ltnet
from ltnet.inference import StereoMatcher
from ltnet.io.calibration import Calibration
from ltnet.io.pairs import ImagePair
from ltnet.predict import Prediction, predict_folder, predict_pairs

H, W = 20, 36
MAX_DISP = 32
RAMP_PERIOD = 8


class Ramp(nn.Module):
    """Stand-in with LTNet's eval interface: disparity = column index % 8; counts its calls."""

    def __init__(self) -> None:
        super().__init__()
        self.max_disp = MAX_DISP
        self.calls = 0

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        self.calls += 1
        batch, _, height, width = left.shape
        return (torch.arange(width, dtype=torch.float32) % RAMP_PERIOD).expand(batch, 1, height, width).clone()


def expected_disparity() -> np.ndarray:
    return np.broadcast_to(np.arange(W, dtype=np.float32) % RAMP_PERIOD, (H, W))


@pytest.fixture
def matcher() -> StereoMatcher:
    return StereoMatcher.from_model(Ramp())


@pytest.fixture
def folders(tmp_path) -> tuple[Path, Path]:
    rng = np.random.default_rng(0)
    for side in ("left", "right"):
        (tmp_path / side).mkdir()
        for name in ("a.png", "b.png"):
            assert cv2.imwrite(str(tmp_path / side / name), rng.integers(0, 256, (H, W, 3), dtype=np.uint8))
    return tmp_path / "left", tmp_path / "right"


class TestPredictFolder:
    def test_writes_the_outputs_of_every_pair_and_says_what_it_wrote(self, folders, matcher, tmp_path):
        out = tmp_path / "out"
        done = predict_folder(*folders, out, matcher, outputs=("png", "npy", "png16"))
        assert [prediction.pair.name for prediction in done] == ["a", "b"]
        assert all(isinstance(prediction, Prediction) for prediction in done)
        assert done[0].files == {"png": out / "a.png", "npy": out / "a.npy", "png16": out / "a_disp16.png"}
        assert done[0].size == (H, W) and done[0].seconds >= 0
        assert sorted(p.name for p in out.iterdir()) == [
            "a.npy",
            "a.png",
            "a_disp16.png",
            "b.npy",
            "b.png",
            "b_disp16.png",
            "ltnet-predict.json",
        ]
        np.testing.assert_array_equal(np.load(out / "b.npy"), expected_disparity())

    def test_default_output_is_the_colour_png(self, folders, matcher, tmp_path):
        done = predict_folder(*folders, tmp_path / "out", matcher)
        assert [set(prediction.files) for prediction in done] == [{"png"}, {"png"}]

    def test_depth_and_point_cloud_with_a_calibration(self, folders, matcher, tmp_path):
        calib = Calibration(focal=100.0, baseline_m=0.1, doffs=1.0)
        done = predict_folder(*folders, tmp_path / "out", matcher, outputs=("depth", "ply"), calibration=calib)
        np.testing.assert_allclose(np.load(done[0].files["depth"]), 10.0 / (expected_disparity() + 1.0), rtol=1e-6)
        assert done[0].files["ply"].read_bytes().startswith(b"ply\n")

    def test_is_the_top_level_name(self):
        assert ltnet.predict_folder is predict_folder

    def test_builds_the_matcher_from_a_function_after_the_checks(self, folders, tmp_path):
        made = []

        def make() -> StereoMatcher:
            made.append(StereoMatcher.from_model(Ramp()))
            return made[-1]

        with pytest.raises(ValueError, match="same folder"):
            predict_folder(folders[0], folders[0], tmp_path / "out", make)
        assert made == []
        predict_folder(*folders, tmp_path / "out", make)
        assert len(made) == 1 and made[0].model.calls == 2


class TestChecksBeforeAnyWork:
    """Bad arguments raise before the network runs and before anything is written."""

    def test_refuses_an_input_folder_as_out_dir(self, folders, matcher):
        with pytest.raises(ValueError, match="out_dir must not be an input folder"):
            predict_folder(*folders, folders[1], matcher)
        assert matcher.model.calls == 0 and sorted(p.name for p in folders[1].iterdir()) == ["a.png", "b.png"]

    def test_depth_without_calibration(self, folders, matcher, tmp_path):
        with pytest.raises(ValueError, match="predict_pairs: depth needs a calibration"):
            predict_folder(*folders, tmp_path / "out", matcher, outputs=("png", "depth"))
        assert not (tmp_path / "out").exists()

    def test_unknown_output_kind(self, folders, matcher, tmp_path):
        with pytest.raises(ValueError, match="unknown output kind 'jpeg'"):
            predict_folder(*folders, tmp_path / "out", matcher, outputs=("jpeg",))

    def test_calibration_of_another_size_fails_before_the_first_pair_runs(self, folders, matcher, tmp_path):
        calib = Calibration(focal=100.0, baseline_m=0.1, width=W, height=H + 1, source="cam.txt")
        message = f"cam.txt is for {W} x {H + 1} images, got {W} x {H}"
        with pytest.raises(ValueError, match=message):
            predict_folder(*folders, tmp_path / "out", matcher, outputs=("ply",), calibration=calib, fail_fast=True)
        assert matcher.model.calls == 0
        # Without fail_fast each pair fails on it, before inference, and the run goes on.
        report = predict_folder(*folders, tmp_path / "out", matcher, outputs=("ply",), calibration=calib)
        assert [failure.pair.name for failure in report.failed] == ["a", "b"]
        assert all(message in failure.error for failure in report.failed)
        assert matcher.model.calls == 0 and len(report) == 0

    def test_a_matcher_of_the_wrong_type(self, folders, tmp_path):
        message = "matcher must be a StereoMatcher, a function returning one, or None, got str"
        with pytest.raises(TypeError, match=message):
            predict_folder(*folders, tmp_path / "out", "weights.pt")


class TestPredictPairs:
    def test_names_the_files_after_the_pairs(self, folders, matcher, tmp_path):
        left, right = folders
        pairs = [
            ImagePair("cam0_0001", left / "a.png", right / "a.png"),
            ImagePair("cam0_0002", left / "b.png", right / "b.png"),
        ]
        done = predict_pairs(pairs, tmp_path / "out", matcher, ("npy",))
        assert [prediction.files["npy"].name for prediction in done] == ["cam0_0001.npy", "cam0_0002.npy"]

    def test_refuses_pairs_whose_outputs_would_clash(self, folders, matcher, tmp_path):
        left, right = folders
        pair = ImagePair("same", left / "a.png", right / "a.png")
        with pytest.raises(ValueError, match="share the name 'same'"):
            predict_pairs([pair, pair], tmp_path / "out", matcher)
        assert matcher.model.calls == 0

    def test_refuses_no_pairs(self, matcher, tmp_path):
        with pytest.raises(ValueError, match="no pairs in predict_pairs"):
            predict_pairs([], tmp_path / "out", matcher)
