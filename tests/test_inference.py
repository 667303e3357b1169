"""StereoMatcher: input handling, padding and cropping, precision, threads, weights."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn as nn

import ltnet
import ltnet.inference
import ltnet.model.loading
from ltnet.inference import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    NoDefaultWeightsWarning,
    StereoMatcher,
    load_model,
)
from ltnet.io.demo import load_demo_pair
from ltnet.model import LTNet
from ltnet.model.loading import NO_DEFAULT_WEIGHTS_MESSAGE

REPO = Path(__file__).resolve().parents[1]
GOLDEN_CANDIDATES = [REPO / "shared/reference/golden", REPO.parent / "shared/reference/golden"]
GOLDEN = next((path for path in GOLDEN_CANDIDATES if (path / "io_128x256.pt").is_file()), None)

H, W = 40, 70  # not multiples of 32 on purpose
MAX_DISP = 32


class Probe(nn.Module):
    """Stand-in with LTNet's eval interface that records what it was given.

    Returns the column index of every pixel as the disparity (so a crop from the wrong corner
    shows), or the left image's first channel when ``echo`` is set.
    """

    def __init__(self, max_disp: int = MAX_DISP, echo: bool = False, fail: bool = False) -> None:
        super().__init__()
        self.max_disp = max_disp
        self.echo = echo
        self.fail = fail
        self.calls: list[dict] = []

    def forward(self, left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
        B, _, height, width = left.shape
        self.calls.append(
            {
                "left": left.clone(),
                "right": right.clone(),
                "threads": torch.get_num_threads(),
                "inference_mode": torch.is_inference_mode_enabled(),
                "autocast": torch.is_autocast_enabled("cpu"),
                "autocast_dtype": torch.get_autocast_dtype("cpu"),
            }
        )
        if self.fail:
            raise RuntimeError("probe failure")
        assert height % 32 == 0 and width % 32 == 0
        if self.echo:
            return left[:, :1]
        columns = torch.arange(width, dtype=torch.float32).expand(B, 1, height, width)
        # Like a bf16 network would: the matcher must hand back float32 anyway.
        return columns.to(torch.bfloat16) if torch.is_autocast_enabled("cpu") else columns


def rgb_pair(height: int = H, width: int = W, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    left = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    # The right view sees the same texture 3 px further left.
    right = np.roll(left, -3, axis=1)
    return left, right


@pytest.fixture
def probe_matcher() -> StereoMatcher:
    return StereoMatcher.from_model(Probe(), precision="fp32")  # "auto" would be bf16 on AMX CPUs


@pytest.fixture(scope="module")
def real_matcher() -> StereoMatcher:
    with warnings.catch_warnings():  # the default weights, or the seeded random init if none ship
        warnings.simplefilter("ignore", NoDefaultWeightsWarning)
        return StereoMatcher(max_disp=MAX_DISP, threads=1, precision="fp32")  # tiny images: 1 thread is fastest


class TestCompute:
    @pytest.mark.parametrize(
        "kind",
        ["uint8_rgb", "uint8_grey", "uint8_grey_hw1", "uint16_rgb", "float32_rgb", "float64_grey"],
    )
    def test_returns_hw_float32_finite(self, probe_matcher, kind):
        left, right = rgb_pair()
        if "grey" in kind:
            left, right = left[..., 0], right[..., 0]
        if "hw1" in kind:
            left, right = left[..., None], right[..., None]
        if kind.startswith("uint16"):
            left, right = left.astype(np.uint16) * 257, right.astype(np.uint16) * 257
        if kind.startswith("float"):
            dtype = np.float32 if "32" in kind else np.float64
            left, right = (left / 255).astype(dtype), (right / 255).astype(dtype)
        disp = probe_matcher.compute(left, right)
        assert disp.shape == (H, W)
        assert disp.dtype == np.float32
        assert np.isfinite(disp).all()

    def test_real_model_returns_hw_float32_finite(self, real_matcher):
        left, right = rgb_pair()
        disp = real_matcher.compute(left, right)
        assert disp.shape == (H, W) and disp.dtype == np.float32
        assert np.isfinite(disp).all() and (disp >= 0).all()

    def test_pads_to_multiple_of_32_and_crops_top_left(self, probe_matcher):
        left, right = rgb_pair()
        disp = probe_matcher.compute(left, right)
        call = probe_matcher.model.calls[-1]
        assert tuple(call["left"].shape) == (1, 3, 64, 96)
        # Padding only on the right / bottom: pixel columns keep their index.
        np.testing.assert_array_equal(disp, np.broadcast_to(np.arange(W, dtype=np.float32), (H, W)))

    def test_pads_at_least_to_max_disp_wide(self):
        matcher = StereoMatcher.from_model(Probe(max_disp=128))
        left, right = rgb_pair(10, 33)
        assert matcher.compute(left, right).shape == (10, 33)
        assert tuple(matcher.model.calls[-1]["left"].shape) == (1, 3, 32, 128)

    def test_normalises_with_imagenet_stats_and_replicates_borders(self):
        matcher = StereoMatcher.from_model(Probe(echo=True))
        left, right = rgb_pair()
        disp = matcher.compute(left, right)
        expected = (left[..., 0] / 255.0 - IMAGENET_MEAN[0]) / IMAGENET_STD[0]
        np.testing.assert_allclose(disp, expected, rtol=1e-5, atol=1e-5)
        padded = matcher.model.calls[-1]["left"][0]
        torch.testing.assert_close(padded[:, :H, W:], padded[:, :H, W - 1 : W].expand(-1, -1, 96 - W))
        torch.testing.assert_close(padded[:, H:, :], padded[:, H - 1 : H, :].expand(-1, 64 - H, -1))

    def test_left_and_right_padded_alike(self, probe_matcher):
        left, _ = rgb_pair()
        probe_matcher.compute(left, left.copy())
        call = probe_matcher.model.calls[-1]
        torch.testing.assert_close(call["left"], call["right"], rtol=0, atol=0)

    def test_runs_under_inference_mode(self, probe_matcher):
        probe_matcher.compute(*rgb_pair())
        assert probe_matcher.model.calls[-1]["inference_mode"]
        assert not probe_matcher.model.calls[-1]["autocast"]

    @pytest.mark.bf16_inference
    def test_bf16_runs_under_cpu_autocast_and_returns_float32(self):
        matcher = StereoMatcher.from_model(Probe(), precision="bf16")
        disp = matcher.compute(*rgb_pair())
        call = matcher.model.calls[-1]
        assert call["autocast"] and call["autocast_dtype"] == torch.bfloat16
        assert disp.dtype == np.float32
        assert not torch.is_autocast_enabled("cpu")

    @pytest.mark.bf16_inference
    def test_bf16_real_model_runs(self, real_matcher):
        matcher = StereoMatcher.from_model(real_matcher.model, precision="bf16", threads=1)
        disp = matcher.compute(*rgb_pair())
        assert disp.shape == (H, W) and disp.dtype == np.float32 and np.isfinite(disp).all()


class TestThreads:
    @pytest.fixture(autouse=True)
    def keep_threads(self):
        before = torch.get_num_threads()
        yield
        torch.set_num_threads(before)

    def test_sets_threads_for_the_call_and_restores_them(self):
        torch.set_num_threads(2)
        matcher = StereoMatcher.from_model(Probe(), threads=1)
        matcher.compute(*rgb_pair())
        assert matcher.model.calls[-1]["threads"] == 1
        assert torch.get_num_threads() == 2

    def test_restores_threads_when_the_model_raises(self):
        torch.set_num_threads(2)
        matcher = StereoMatcher.from_model(Probe(fail=True), threads=1)
        with pytest.raises(RuntimeError, match="probe failure"):
            matcher.compute(*rgb_pair())
        assert torch.get_num_threads() == 2

    def test_leaves_threads_alone_by_default(self):
        torch.set_num_threads(1)
        matcher = StereoMatcher.from_model(Probe())
        matcher.compute(*rgb_pair())
        assert matcher.model.calls[-1]["threads"] == 1 and torch.get_num_threads() == 1


def _bad_inputs():
    left, right = rgb_pair()
    floats = left / 255.0
    nan = floats.copy()
    nan[3, 4, 1] = np.nan
    inf = floats.copy()
    inf[0, 0, 0] = np.inf
    return [
        ("mismatched_sizes", left, right[:, :-1], ValueError, r"same shape.*\(40, 70, 3\).*\(40, 69, 3\)"),
        ("grey_vs_colour", left, right[..., 0], ValueError, "same shape"),
        ("empty", left[:0], right[:0], ValueError, "left must be at least 2 x 2 pixels, got 0 x 70"),
        ("one_pixel", left[:1, :1], right[:1, :1], ValueError, "left must be at least 2 x 2"),
        ("one_pixel_right", left, right[:1, :1], ValueError, "right must be at least 2 x 2"),
        ("int64", left.astype(np.int64), right, TypeError, "left must be uint8.*got dtype int64"),
        ("bool", left, right > 0, TypeError, "right must be uint8.*got dtype bool"),
        ("float_above_1", left.astype(np.float32), right, ValueError, r"left must be in \[0, 1\].*255"),
        ("float_negative", floats, floats - 0.5, ValueError, r"right must be in \[0, 1\]"),
        ("nan", nan, floats, ValueError, "left contains NaN or infinite"),
        ("inf", floats, inf, ValueError, "right contains NaN or infinite"),
        (
            "four_channels",
            np.dstack([left, left[..., :1]]),
            right,
            ValueError,
            r"left must be .*got shape \(40, 70, 4\)",
        ),
        ("rank_4", left[None], right[None], ValueError, "left must be"),
        ("list", left.tolist(), right, TypeError, "left must be a numpy array, got list"),
        ("tensor", torch.from_numpy(left), right, TypeError, "left must be a numpy array, got Tensor"),
    ]


class TestComputeErrors:
    @pytest.mark.parametrize(
        "left, right, error, match",
        [case[1:] for case in _bad_inputs()],
        ids=[case[0] for case in _bad_inputs()],
    )
    def test_raises_naming_the_argument(self, probe_matcher, left, right, error, match):
        with pytest.raises(error, match=match):
            probe_matcher.compute(left, right)
        assert not probe_matcher.model.calls  # checked before any work

    @pytest.mark.parametrize("max_disp", [0, -32])
    def test_raises_when_max_disp_is_not_positive(self, max_disp):
        with pytest.raises(ValueError, match=f"max_disp must be a positive int \\(pixels\\), got {max_disp}"):
            StereoMatcher(max_disp=max_disp)

    @pytest.mark.parametrize("max_disp, network", [(40, 64), (16, 32), (1, 32), (64, 64)])
    def test_any_range_runs_the_network_at_the_next_multiple_and_clips_to_it(self, max_disp, network):
        matcher = StereoMatcher(max_disp=max_disp)
        assert (matcher.max_disp, matcher.network_max_disp, matcher.model.max_disp) == (max_disp, network, network)
        rng = np.random.default_rng(0)
        scene = rng.integers(0, 256, (32, 140, 3), dtype=np.uint8)
        disparity = matcher.compute(scene[:, :100], scene[:, 30:130])  # a true disparity of 30 px
        assert disparity.max() <= max_disp
        assert matcher.padded_size(32, 20) == (32, network)

    @pytest.mark.parametrize("max_disp", [32.0, "64", True])
    def test_raises_when_max_disp_is_not_an_int(self, max_disp):
        with pytest.raises(TypeError, match="max_disp must be an int"):
            StereoMatcher(max_disp=max_disp)

    def test_raises_on_unknown_precision(self):
        with pytest.raises(ValueError, match=r"precision must be one of \('auto', 'fp32', 'bf16'\), got 'fp16'"):
            StereoMatcher.from_model(Probe(), precision="fp16")

    @pytest.mark.parametrize("threads, error", [(0, ValueError), (-1, ValueError), ("2", TypeError), (1.5, TypeError)])
    def test_raises_on_bad_threads(self, threads, error):
        with pytest.raises(error, match="threads must be"):
            StereoMatcher.from_model(Probe(), threads=threads)


@pytest.fixture(scope="module")
def source_model() -> LTNet:
    torch.manual_seed(3)
    return LTNet(max_disp=64, warp_rounding="nearest")


class TestWeights:
    def test_default_weights_missing_warns_and_uses_seeded_init(self, tmp_path, monkeypatch):
        absent = tmp_path / "absent.pt"
        monkeypatch.setattr(ltnet.model.loading, "_default_weights", lambda model="default", max_disp=None: absent)
        rng_before = torch.random.get_rng_state()
        with pytest.warns(NoDefaultWeightsWarning, match="no trained default weights are shipped yet"):
            first = StereoMatcher(max_disp=MAX_DISP)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NoDefaultWeightsWarning)
            second = StereoMatcher(max_disp=MAX_DISP)
        assert not first.trained
        assert "disparities are meaningless" in NO_DEFAULT_WEIGHTS_MESSAGE
        for a, b in zip(first.model.state_dict().values(), second.model.state_dict().values()):
            torch.testing.assert_close(a, b, rtol=0, atol=0)
        # The seeded init must not disturb the caller's random stream.
        torch.testing.assert_close(torch.random.get_rng_state(), rng_before, rtol=0, atol=0)

    def test_uses_packaged_default_weights_when_present(self, tmp_path, source_model, monkeypatch):
        source_model.save(tmp_path / "ltnet_default.pt")
        packaged = tmp_path / "ltnet_default.pt"
        monkeypatch.setattr(ltnet.model.loading, "_default_weights", lambda model="default", max_disp=None: packaged)
        with warnings.catch_warnings():
            warnings.simplefilter("error", NoDefaultWeightsWarning)
            matcher = StereoMatcher(max_disp=MAX_DISP)
        assert matcher.trained
        self._assert_same_weights(matcher.model, source_model)

    @staticmethod
    def _assert_same_weights(model: nn.Module, source: nn.Module) -> None:
        state = model.state_dict()
        for key, value in source.state_dict().items():
            torch.testing.assert_close(state[key], value, rtol=0, atol=0)

    def test_loads_our_checkpoint_with_its_warp_rounding(self, tmp_path, source_model):
        source_model.save(tmp_path / "ours.pt")
        matcher = StereoMatcher(tmp_path / "ours.pt", max_disp=MAX_DISP)
        assert matcher.trained and matcher.model.warp_rounding == "nearest"
        assert matcher.model.max_disp == MAX_DISP and not matcher.model.training
        self._assert_same_weights(matcher.model, source_model)

    @pytest.mark.parametrize("wrapping", ["bare", "model", "state_dict", "module_prefix"])
    def test_loads_published_state_dict_with_floor_warp(self, source_model, wrapping):
        state = source_model.state_dict()
        published = {
            "bare": state,
            "model": {"model": state, "epoch": 7},
            "state_dict": {"state_dict": state},
            "module_prefix": {"state_dict": {"module." + k: v for k, v in state.items()}},
        }[wrapping]
        matcher = StereoMatcher(published, max_disp=MAX_DISP)
        assert matcher.trained and matcher.model.warp_rounding == "floor"
        self._assert_same_weights(matcher.model, source_model)

    def test_loads_published_checkpoint_file(self, tmp_path, source_model):
        torch.save({"model": source_model.state_dict()}, tmp_path / "published.ckpt")
        matcher = StereoMatcher(tmp_path / "published.ckpt", max_disp=MAX_DISP)
        assert matcher.model.warp_rounding == "floor"
        self._assert_same_weights(matcher.model, source_model)

    def test_raises_on_missing_weights_file(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="weights file not found: .*nope.pt"):
            StereoMatcher(tmp_path / "nope.pt")

    def test_raises_on_file_that_is_no_checkpoint(self, tmp_path):
        (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
        with pytest.raises(ValueError, match="cannot read weights file .*junk.pt"):
            StereoMatcher(tmp_path / "junk.pt")

    def test_raises_on_dict_that_is_no_checkpoint(self):
        with pytest.raises(ValueError, match="weights dict is not an LTNet checkpoint.*'lr'"):
            StereoMatcher({"lr": 0.1, "epochs": 3})

    def test_raises_on_state_dict_of_another_network(self):
        with pytest.raises(KeyError, match="does not fit LTNet"):
            StereoMatcher({"conv.weight": torch.zeros(1)})

    def test_load_model_is_eval(self):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NoDefaultWeightsWarning)
            assert not load_model(max_disp=MAX_DISP).training

    @pytest.mark.skipif(GOLDEN is None, reason="reference/golden not available")
    def test_feeds_the_published_normalisation_on_the_golden_pair(self):
        # The golden inputs are ImageNet-normalised crops of an 8-bit image, as the published
        # code feeds them: from the uint8 image the matcher must make the same tensors.
        # (Whether the model then gives the published output is the model tests' claim; with
        # random weights, 1e-6 input changes can flip its top-k choices, so it is no test here.)
        io = torch.load(GOLDEN / "io_128x256.pt", weights_only=True)
        mean = torch.tensor(IMAGENET_MEAN).view(3, 1, 1)
        std = torch.tensor(IMAGENET_STD).view(3, 1, 1)

        def image(x: torch.Tensor) -> np.ndarray:
            rgb = (x[0] * std + mean).permute(1, 2, 0).numpy()
            return np.round(np.clip(rgb, 0, 1) * 255).astype(np.uint8)

        matcher = StereoMatcher.from_model(Probe(max_disp=io["max_disp"]))
        matcher.compute(image(io["left"]), image(io["right"]))
        call = matcher.model.calls[-1]
        torch.testing.assert_close(call["left"], io["left"], rtol=0, atol=1e-4)
        torch.testing.assert_close(call["right"], io["right"], rtol=0, atol=1e-4)


class TestDemo:
    def test_demo_pair_has_ground_truth_with_nan_as_unknown(self):
        left, right, gt = load_demo_pair()
        assert left.shape == right.shape == gt.shape + (3,) and left.dtype == np.uint8
        assert gt.dtype == np.float32
        known = np.isfinite(gt)
        assert 0.5 < known.mean() < 1.0 and (gt[known] > 0).all()


class TestOptimizedRuntime:
    """optimize=True (the default), reused input buffers, warmup."""

    @pytest.fixture(autouse=True)
    def keep_threads(self):
        before = torch.get_num_threads()
        yield
        torch.set_num_threads(before)

    def test_runs_an_optimised_copy_and_keeps_the_model(self, real_matcher):
        from torch.nn.modules.batchnorm import _BatchNorm

        network = real_matcher.network
        assert network is not real_matcher.model and real_matcher.optimize
        applied = [m for m in network.modules() if isinstance(m, _BatchNorm)]
        assert len(applied) == 3  # the BNs LTNet holds but never applies
        assert all(p.requires_grad for p in real_matcher.model.parameters())
        assert network is real_matcher.network  # built once

    def test_optimised_and_plain_give_the_same_disparity(self, real_matcher):
        plain = StereoMatcher.from_model(real_matcher.model, threads=1, optimize=False, precision="fp32")
        assert plain.network is plain.model
        left, right = rgb_pair()
        np.testing.assert_allclose(real_matcher.compute(left, right), plain.compute(left, right), rtol=0, atol=1e-3)

    @pytest.mark.bf16_inference
    def test_rebuilds_the_network_when_its_sources_change(self):
        from ltnet.model.layers import BasicConv

        matcher = StereoMatcher.from_model(BasicConv(16, 16, 3, 1, 1), max_disp=MAX_DISP, precision="fp32")
        fp32 = matcher.network
        assert fp32 is not matcher.model and not fp32.use_bn and matcher.model.use_bn
        matcher.precision = "bf16"
        bf16 = matcher.network
        assert bf16 is not fp32 and bf16.conv.conv.weight.dtype == torch.bfloat16  # fused with its LeakyReLU
        matcher.optimize = False
        assert matcher.network is matcher.model
        matcher.model = BasicConv(16, 8, 1)
        assert matcher.network is matcher.model
        matcher.reset()
        assert matcher._network is None and matcher._inputs is None

    def test_stand_in_without_convolutions_runs_as_given(self, probe_matcher):
        assert probe_matcher.network is probe_matcher.model

    def test_reuses_input_buffers_while_the_size_stays(self):
        matcher = StereoMatcher.from_model(Probe(echo=True))
        first_left, first_right = rgb_pair(seed=1)
        second_left, second_right = rgb_pair(seed=2)
        first = matcher.compute(first_left, first_right)
        buffer = matcher._inputs.data_ptr()
        second = matcher.compute(second_left, second_right)
        assert matcher._inputs.data_ptr() == buffer
        # Each call sees its own images, and an earlier result is not overwritten by a later call.
        for disp, left in ((first, first_left), (second, second_left)):
            expected = (left[..., 0] / 255.0 - IMAGENET_MEAN[0]) / IMAGENET_STD[0]
            np.testing.assert_allclose(disp, expected, rtol=1e-5, atol=1e-5)
        matcher.compute(*rgb_pair(H + 40, W))
        assert tuple(matcher._inputs.shape) == (2, 1, 3, 96, 96)

    def test_refilled_buffers_are_padded_like_fresh_ones(self):
        matcher = StereoMatcher.from_model(Probe())
        matcher.compute(*rgb_pair(seed=3))
        left, right = rgb_pair(seed=4)
        matcher.compute(left, right)
        reused = matcher.model.calls[-1]
        fresh = StereoMatcher.from_model(Probe())
        fresh.compute(left, right)
        for side in ("left", "right"):
            assert torch.equal(reused[side], fresh.model.calls[-1][side]), side

    def test_warmup_prepares_the_size_with_the_matcher_threads(self):
        torch.set_num_threads(2)
        matcher = StereoMatcher.from_model(Probe(), threads=1)
        matcher.warmup(H, W)
        call = matcher.model.calls[-1]
        assert tuple(call["left"].shape) == (1, 3, 64, 96) and call["threads"] == 1
        assert tuple(matcher._inputs.shape[-2:]) == (64, 96)
        assert torch.get_num_threads() == 2

    @pytest.mark.parametrize("height, width, error", [(1, 70, ValueError), (40, 70.0, TypeError)])
    def test_warmup_raises_on_bad_size(self, probe_matcher, height, width, error):
        with pytest.raises(error, match="warmup: (height|width) must be"):
            probe_matcher.warmup(height, width)

    def test_raises_on_bad_optimize(self):
        with pytest.raises(TypeError, match="optimize must be a bool, got str"):
            StereoMatcher.from_model(Probe(), optimize="yes")

    def test_matcher_survives_deepcopy(self, probe_matcher):
        import copy

        probe_matcher.compute(*rgb_pair())
        clone = copy.deepcopy(probe_matcher)
        assert clone._inputs is None
        assert clone.compute(*rgb_pair()).shape == (H, W)


class TestScale:
    """StereoMatcher(scale=S): the network sees the pair resized by S; disparities come back in
    the input's pixels, on its grid."""

    @staticmethod
    def _shifted_pair(shift: int) -> tuple[np.ndarray, np.ndarray]:
        # A texture of 4x4-pixel grains (still 2x2 at scale 0.5: resized 1-px noise aliases, and
        # how well weights match it is not what this tests); the right view is the left one
        # moved by `shift` px.
        rng = np.random.default_rng(0)
        grains = (rng.random((48, 80)) * 255).astype(np.uint8)
        base = np.repeat(np.repeat(grains, 4, axis=0), 4, axis=1)
        left, right = base[:, :256], base[:, shift : shift + 256]
        return np.ascontiguousarray(np.dstack([left] * 3)), np.ascontiguousarray(np.dstack([right] * 3))

    @pytest.mark.parametrize("scale", [0.5, 2.0])
    def test_disparities_come_back_in_the_inputs_pixels(self, scale):
        # The network sees a 16 px shift as 16 * scale px; the answer must be 16 again, not
        # 16 * scale (or 16 / scale): a unit mistake is off by 8 px or more.
        left, right = self._shifted_pair(16)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", NoDefaultWeightsWarning)
            matcher = StereoMatcher(max_disp=64, scale=scale, threads=1)
        disp, confidence = matcher.compute(left, right, return_confidence=True)
        assert disp.shape == confidence.shape == left.shape[:2]
        assert disp.dtype == np.float32 and 0 <= confidence.min() and confidence.max() <= 1
        assert abs(float(np.median(disp[:, 64:])) - 16) < 2

    @pytest.mark.parametrize("max_disp, scale, network", [(100, 1.5, 160), (192, 1.25, 256), (64, 0.5, 32)])
    def test_the_network_searches_max_disp_times_scale_and_the_answer_is_clipped_to_max_disp(
        self, max_disp, scale, network
    ):
        matcher = StereoMatcher(max_disp=max_disp, scale=scale)
        assert (matcher.network_max_disp, matcher.model.max_disp) == (network, network)
        rng = np.random.default_rng(1)
        scene = rng.integers(0, 256, (40, 300, 3), dtype=np.uint8)
        disparity = matcher.compute(scene[:, :200], scene[:, 90:290])  # 90 px, past max_disp 64
        assert disparity.max() <= max_disp

    def test_scale_1_is_the_plain_path(self, real_matcher):
        left, right = rgb_pair()
        plain = real_matcher.compute(left, right)
        scaled = StereoMatcher(max_disp=MAX_DISP, threads=1, scale=1.0, precision="fp32")
        scaled.model = real_matcher.model
        np.testing.assert_array_equal(scaled.compute(left, right), plain)

    @pytest.mark.parametrize(
        "scale, error, match",
        [
            ("2", TypeError, "scale must be a number, got str"),
            (True, TypeError, "scale must be a number"),
            (0.1, ValueError, r"scale must be in \[0.25, 4.0\], got 0.1"),
            (5, ValueError, "scale must be in"),
            (float("nan"), ValueError, "scale must be in"),
        ],
    )
    def test_raises_on_a_bad_scale(self, scale, error, match):
        with pytest.raises(error, match=match):
            StereoMatcher(max_disp=32, scale=scale)


def _grain_pair(shift: int, width: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """A texture of 4x4-pixel grains seen by a rectified pair: the right view shows it ``shift`` px
    further left (a true disparity of ``shift``)."""
    grains = (np.random.default_rng(3).random((24, (width + shift) // 4 + 1)) * 255).astype(np.uint8)
    base = np.dstack([np.repeat(np.repeat(grains, 4, axis=0), 4, axis=1)] * 3)
    return np.ascontiguousarray(base[:, :width]), np.ascontiguousarray(base[:, shift : shift + width])


class TestPairOrder:
    """compute checks that left and right are not swapped (ltnet.pair_order) and warns when they are."""

    def test_a_swapped_pair_warns_at_the_callers_line_and_the_right_order_does_not(self):
        from ltnet.pair_order import SwappedPairWarning

        probe_matcher = StereoMatcher.from_model(Probe(), precision="fp32", check_order=True)
        left, right = _grain_pair(12)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            probe_matcher.compute(left, right)
            assert not probe_matcher.last_pair_order.swapped
            probe_matcher.compute(right, left)
        (warning,) = caught
        assert warning.category is SwappedPairWarning and warning.filename == __file__
        assert str(warning.message).startswith("left and right look swapped: 100% of the points matched")
        assert "in the other order 100% would" in str(warning.message)
        assert probe_matcher.last_pair_order.swapped and probe_matcher.last_pair_order.wrong_way > 0.9

    def test_check_order_off_for_the_matcher_or_the_call(self):
        left, right = _grain_pair(12)
        quiet = StereoMatcher.from_model(Probe(), check_order=False)
        checking = StereoMatcher.from_model(Probe())
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # any warning fails
            quiet.compute(right, left)
            checking.compute(right, left, check_order=False)
        assert quiet.last_pair_order is None and checking.last_pair_order is None
        with pytest.warns(ltnet.SwappedPairWarning):
            quiet.compute(right, left, check_order=True)

    def test_first_checks_only_the_first_pair_and_true_every_pair(self):
        left, right = _grain_pair(12)
        first = StereoMatcher.from_model(Probe())  # the default: "first"
        every = StereoMatcher.from_model(Probe(), check_order=True)
        with pytest.warns(ltnet.SwappedPairWarning):
            first.compute(right, left)
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            first.compute(right, left)  # not checked again
        for _ in range(2):
            with pytest.warns(ltnet.SwappedPairWarning):
                every.compute(right, left)

    def test_warmup_does_not_check_its_blank_pair(self, probe_matcher):
        probe_matcher.warmup(40, 70)
        assert probe_matcher.last_pair_order is None

    def test_check_order_must_be_a_bool(self, probe_matcher):
        with pytest.raises(TypeError, match="StereoMatcher: check_order must be True, False or 'first', got 1"):
            StereoMatcher.from_model(Probe(), check_order=1)
        with pytest.raises(TypeError, match="StereoMatcher.compute: check_order must be a bool or None, got str"):
            probe_matcher.compute(*rgb_pair(), check_order="yes")


class TestSearchRange:
    @pytest.mark.parametrize(
        "max_disp, width, ok",
        [(192, 100, True), (193, 100, False), (640, 640, True), (641, 640, False), (100000, 640, False)],
    )
    def test_a_range_may_not_pass_the_image_width_beyond_the_default(self, max_disp, width, ok):
        if ok:
            ltnet.inference.check_search_range("f", max_disp, width)
            return
        limit = max(width, 192)
        message = (
            rf"^f: max_disp {max_disp} is wider than the image \({width} px wide: .*give max_disp {limit} or less$"
        )
        with pytest.raises(ValueError, match=message):
            ltnet.inference.check_search_range("f", max_disp, width)

    def test_a_range_wider_than_the_image_is_refused_before_the_network_runs(self):
        matcher = StereoMatcher.from_model(Probe(max_disp=1024))
        with pytest.raises(ValueError, match=r"StereoMatcher.compute: max_disp 1024 is wider than the image \(300 px"):
            matcher.compute(*rgb_pair(40, 300))
        assert matcher.model.calls == []

    def test_the_memory_estimate_is_checked_before_the_network_runs_naming_public_functions(self):
        from ltnet.ops import OpMemoryLimitError, memory_limit

        matcher = StereoMatcher.from_model(Probe(max_disp=64), check_order=False)
        # 8 channels x 16 bins x (64 / 4) x (96 / 4) x 4 bytes for the padded 64 x 96 input
        expected = 8 * 16 * 16 * 24 * 4
        with memory_limit(expected - 1), pytest.raises(OpMemoryLimitError) as raised:
            matcher.compute(*rgb_pair(40, 70))
        message = str(raised.value)
        what = "StereoMatcher.compute: the cost volume of 96 x 64 at max_disp 64"
        assert message.startswith(f"{what}: this call would allocate {expected} bytes")
        assert "ltnet.ops.set_memory_limit()" in message and "_limits" not in message
        assert matcher.model.calls == []
        with memory_limit(expected):
            matcher.compute(*rgb_pair(40, 70))
        assert len(matcher.model.calls) == 1
