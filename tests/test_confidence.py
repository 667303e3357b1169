"""The confidence map (ltnet.confidence, StereoMatcher.compute(return_confidence=True)) and its
outputs (write_outputs' confidence kinds, min_confidence, ltnet predict --save-confidence)."""

from __future__ import annotations

import math
import warnings

import cv2
import numpy as np
import pytest
import torch

from ltnet.cli import main
from ltnet.confidence import confidence_from_views, left_right_agreement
from ltnet.data.formats import read_kitti_disparity
from ltnet.inference import PreliminaryWeightsWarning, StereoMatcher
from ltnet.io.outputs import write_outputs
from ltnet.model import LTNet

pytestmark = pytest.mark.usefixtures("one_thread")

HEIGHT, WIDTH, MAX_DISP = 40, 70, 32


class TestLeftRightAgreement:
    def test_a_consistent_constant_disparity_agrees_where_the_match_is_inside(self):
        disp = torch.full((1, 1, 3, 10), 2.0)
        agreement = left_right_agreement(disp, disp.clone())
        # a left pixel at x matches x - 2 in the right view: inside for x >= 2
        expected = torch.tensor([0.0, 0.0] + [1.0] * 8).expand(1, 1, 3, 10)
        assert torch.equal(agreement, expected)

    def test_a_disagreement_of_one_scale_gives_one_over_e(self):
        disp = torch.full((1, 1, 2, 12), 3.0)
        agreement = left_right_agreement(disp, disp + 2.0, scale=2.0)
        assert agreement[..., 3:].allclose(torch.tensor(math.exp(-1.0)))

    def test_bad_arguments(self):
        with pytest.raises(ValueError, match="disp and disp_right"):
            left_right_agreement(torch.zeros(1, 1, 4, 4), torch.zeros(1, 1, 4, 5))
        with pytest.raises(ValueError, match="scale"):
            left_right_agreement(torch.zeros(1, 1, 4, 4), torch.zeros(1, 1, 4, 4), scale=0)


def _views(mass: float, disp: float = 4.0) -> dict[str, torch.Tensor]:
    return {
        "disp": torch.full((1, 1, 16, 32), disp),
        "topk_mass": torch.full((1, 1, 4, 8), mass),
        "disp_right_low": torch.full((1, 1, 4, 8), disp),
    }


def test_the_confidence_is_the_peak_mass_at_full_resolution():
    confidence = confidence_from_views(_views(0.7))
    assert confidence.shape == (1, 1, 16, 32)
    assert confidence.allclose(torch.tensor(0.7))
    product = confidence_from_views(_views(0.7), "product")
    assert product[..., :4].eq(0).all() and product[..., 4:].allclose(torch.tensor(0.7))
    with pytest.raises(ValueError, match="cue"):
        confidence_from_views(_views(0.7), "entropy")


def test_a_period_two_pattern_of_the_peak_mass_becomes_its_mean():
    # One 1/4-resolution cell in four darker (what the shipped weights' peak mass shows): without
    # smoothing the bilinear upsampling draws it as a grid of dots every 8 px.
    mass = torch.full((1, 1, 12, 16), 0.9)
    mass[..., ::2, 1::2] = 0.5
    views = {"disp": torch.zeros(1, 1, 48, 64), "topk_mass": mass, "disp_right_low": torch.zeros(1, 1, 12, 16)}
    confidence = confidence_from_views(views)[0, 0]
    inner = confidence[8:-8, 8:-8]  # away from the replicated borders
    assert torch.allclose(inner, torch.tensor(0.8), atol=1e-6)


def _roughness(confidence: np.ndarray) -> float:
    """Mean |second difference| along x and y: how much the map wiggles from pixel to pixel."""
    return float(np.abs(np.diff(confidence, 2, axis=1)).mean() + np.abs(np.diff(confidence, 2, axis=0)).mean())


def test_the_confidence_of_an_oakd_pair_is_smooth(oakd_dir):
    left, right = (
        cv2.resize(cv2.imread(str(oakd_dir / f"desk_{side}.png"))[..., ::-1], (320, 240), interpolation=cv2.INTER_AREA)
        for side in ("left", "right")
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PreliminaryWeightsWarning)
        _, confidence = StereoMatcher(threads=1).compute(left, right, return_confidence=True)
    # measured with the shipped weights: 0.0010, against 0.0115 with the period-2 pattern left in
    assert _roughness(confidence) < 0.003


@pytest.fixture(scope="module")
def random_matcher() -> StereoMatcher:
    torch.manual_seed(0)
    return StereoMatcher.from_model(LTNet(max_disp=MAX_DISP), max_disp=MAX_DISP)


def _pair(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    scene = cv2.resize(rng.random((10, 20, 3)).astype(np.float32), (WIDTH + 3, HEIGHT))
    return scene[:, :WIDTH].copy(), scene[:, 3 : 3 + WIDTH].copy()


class TestMatcher:
    @pytest.mark.parametrize("precision", ["fp32", pytest.param("bf16", marks=pytest.mark.bf16_inference)])
    def test_the_disparity_is_the_plain_computes_and_the_confidence_a_map_in_0_1(self, random_matcher, precision):
        random_matcher.precision = precision
        left, right = _pair()
        disparity, confidence = random_matcher.compute(left, right, return_confidence=True)
        np.testing.assert_array_equal(disparity, random_matcher.compute(left, right))
        assert confidence.shape == (HEIGHT, WIDTH) and confidence.dtype == np.float32
        assert confidence.min() >= 0 and confidence.max() <= 1
        random_matcher.precision = "fp32"

    def test_return_confidence_must_be_a_bool(self, random_matcher):
        with pytest.raises(TypeError, match="return_confidence"):
            random_matcher.compute(*_pair(), return_confidence=1)

    def test_a_model_without_two_views_says_so(self):
        class Flat(torch.nn.Module):
            def forward(self, left, right):
                return torch.zeros(left.shape[0], 1, *left.shape[-2:])

        matcher = StereoMatcher.from_model(Flat(), max_disp=MAX_DISP)
        with pytest.raises(TypeError, match="forward_views"):
            matcher.compute(*_pair(), return_confidence=True)

    def test_with_test_time_adaptation(self, tmp_path):
        torch.manual_seed(0)
        LTNet(max_disp=MAX_DISP).save(tmp_path / "w.pt")
        matcher = StereoMatcher(tmp_path / "w.pt", max_disp=MAX_DISP, adapt_steps=1)
        disparity, confidence = matcher.compute(*_pair(), return_confidence=True)
        assert disparity.shape == confidence.shape == (HEIGHT, WIDTH)
        assert 0 <= confidence.min() and confidence.max() <= 1


def test_the_confident_half_of_the_shipped_weights_has_a_much_lower_error():
    from ltnet.io.demo import load_demo_pair

    left, right, gt = load_demo_pair()
    valid = np.isfinite(gt) & (np.nan_to_num(gt) > 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PreliminaryWeightsWarning)
        disparity, confidence = StereoMatcher(max_disp=192).compute(left, right, return_confidence=True)
    error, conf = np.abs(disparity - np.nan_to_num(gt))[valid], confidence[valid]
    confident = conf >= np.median(conf)
    # measured 3.9x (bf16) for the weights shipped in run 2; "auto" is bf16 on AMX CPUs, fp32
    # elsewhere; python -m bench.confidence has the table
    assert error[~confident].mean() > 2 * error[confident].mean()


class TestOutputs:
    def test_confidence_files_and_min_confidence_mark_invalid_pixels(self, tmp_path):
        disparity = np.full((4, 6), 10.0, np.float32)
        confidence = np.linspace(0, 1, 24, dtype=np.float32).reshape(4, 6)
        files = write_outputs(
            disparity,
            tmp_path / "pair",
            ("png", "npy", "png16", "confidence", "confidence_npy"),
            confidence=confidence,
            min_confidence=0.5,
        )
        low = confidence < 0.5
        stored = np.load(files["npy"])
        assert np.isnan(stored[low]).all() and (stored[~low] == 10).all()
        assert (read_kitti_disparity(files["png16"])[0][low] == 0).all()
        np.testing.assert_array_equal(np.load(files["confidence_npy"]), confidence)
        grey = cv2.imread(str(files["confidence"]), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(grey, np.round(confidence * 255).astype(np.uint8))

    def test_confidence_kinds_need_the_map(self, tmp_path):
        with pytest.raises(ValueError, match="need confidence="):
            write_outputs(np.ones((4, 6), np.float32), tmp_path / "p", ("png", "confidence"))
        with pytest.raises(ValueError, match="min_confidence must be in"):
            write_outputs(
                np.ones((4, 6), np.float32), tmp_path / "p", "png", confidence=np.ones((4, 6)), min_confidence=2
            )
        assert not list(tmp_path.iterdir())


class TestCommandLine:
    def test_save_confidence_writes_the_png_and_the_npy(self, tmp_path, random_matcher, monkeypatch):
        left, right = _pair()
        for name, image in (("l.png", left), ("r.png", right)):
            cv2.imwrite(str(tmp_path / name), (image * 255).astype(np.uint8))
        monkeypatch.setattr("ltnet.cli.predict._make_matcher", lambda args: random_matcher)
        argv = ["predict", str(tmp_path / "l.png"), str(tmp_path / "r.png"), "-o", str(tmp_path / "out.png")]
        assert main([*argv, "--save-confidence", "--min-confidence", "0.2", "--save-npy"]) == 0
        confidence = np.load(tmp_path / "out_confidence.npy")
        assert (tmp_path / "out_confidence.png").is_file() and confidence.shape == (HEIGHT, WIDTH)
        disparity = np.load(tmp_path / "out.npy")
        assert np.array_equal(np.isnan(disparity), confidence < 0.2)

    def test_min_confidence_out_of_range_is_a_usage_error(self, tmp_path, capsys):
        image = np.zeros((32, 64, 3), np.uint8)
        for name in ("l.png", "r.png"):
            cv2.imwrite(str(tmp_path / name), image)
        argv = ["predict", str(tmp_path / "l.png"), str(tmp_path / "r.png"), "-o", str(tmp_path / "o.png")]
        argv += ["--min-confidence", "1.5"]
        assert main(argv) == 2
        assert "--min-confidence must be in [0, 1]" in capsys.readouterr().err
