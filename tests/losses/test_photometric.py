"""Self-supervised losses (ltnet.losses.photometric): hand-computed cases, masks against the
synthetic generator's exact occlusions, gradients and argument errors."""

from __future__ import annotations

import doctest
import math

import numpy as np
import pytest
import torch

import ltnet.losses.photometric as photometric
from ltnet.data.synthetic import SyntheticConfig, SyntheticStereo
from ltnet.losses.photometric import (
    SSIM_C1,
    SelfSupervisedLoss,
    anchor_loss,
    auto_mask,
    background_fill,
    consistent_mask,
    edge_aware_smoothness,
    left_right_consistency,
    masked_mean,
    non_occluded_mask,
    photometric_error,
    reconstruct,
    ssim_dissimilarity,
    window_inside,
)

TRUE_DISP = 4


# Small cases: one thread runs them faster than two (conftest.one_thread).
pytestmark = pytest.mark.usefixtures("one_thread")


def shifted_pair(height: int = 24, width: int = 48, disp: int = TRUE_DISP, seed: int = 0):
    """A random scene seen with a constant disparity: left(x) = right(x - disp) exactly, and
    right(x) = left(x + disp). Returns (left, right), each (1, 3, H, W) in [0, 1]."""
    g = torch.Generator().manual_seed(seed)
    scene = torch.rand(1, 3, height, width + disp, generator=g)
    return scene[..., :width], scene[..., disp:]


def ramp_pair(width: int = 32, height: int = 8, disp: float = 2.0, slope: float = 1 / 40, offset: float = 0.1):
    """left(x) = offset + slope x (every channel and row), right(x) = left(x + disp)."""
    x = torch.arange(width, dtype=torch.float32)
    left = (offset + slope * x).view(1, 1, 1, width).expand(1, 3, height, width).contiguous()
    right = (offset + slope * (x + disp)).view(1, 1, 1, width).expand(1, 3, height, width).contiguous()
    return left, right


def constant_disp(value: float, like: torch.Tensor) -> torch.Tensor:
    return torch.full((like.shape[0], 1) + tuple(like.shape[-2:]), float(value))


def row(values, dtype=torch.float32) -> torch.Tensor:
    """A (1, 1, 1, W) map from a list."""
    return torch.tensor(values, dtype=dtype).view(1, 1, 1, -1)


def test_module_examples_run():
    assert doctest.testmod(photometric).failed == 0


# ------------------------------------------------------------------------------ reconstruct


class TestReconstruct:
    def test_integer_shift_gives_the_other_view_back_where_the_match_is_inside(self):
        left, right = shifted_pair()
        image, inside = reconstruct(right, constant_disp(TRUE_DISP, left), to="left")
        torch.testing.assert_close(image[..., TRUE_DISP:], left[..., TRUE_DISP:], atol=1e-5, rtol=0)
        assert not inside[..., :TRUE_DISP].any() and inside[..., TRUE_DISP:].all()

    def test_right_view_is_sampled_at_x_plus_d(self):
        left, right = shifted_pair()
        width = left.shape[-1]
        image, inside = reconstruct(left, constant_disp(TRUE_DISP, left), to="right")
        torch.testing.assert_close(image[..., : width - TRUE_DISP], right[..., : width - TRUE_DISP], atol=1e-5, rtol=0)
        assert inside[..., : width - TRUE_DISP].all() and not inside[..., width - TRUE_DISP :].any()

    def test_literal_row_with_per_pixel_disparities(self):
        source = row([10.0, 20.0, 30.0, 40.0])
        disp = row([0.0, 1.0, 0.5, 3.0])  # positions 0, 0, 1.5, 0
        image, inside = reconstruct(source, disp, to="left")
        torch.testing.assert_close(image, row([10.0, 10.0, 25.0, 10.0]), atol=1e-4, rtol=0)
        assert inside.flatten().tolist() == [True, True, True, True]
        # to="right" samples at x + d: positions 1, 1.5, 4, 3.25; the last two leave the image.
        image, inside = reconstruct(source, row([1.0, 0.5, 2.0, 0.25]), to="right")
        torch.testing.assert_close(image[..., :2], row([20.0, 25.0]), atol=1e-4, rtol=0)
        assert inside.flatten().tolist() == [True, True, False, False]

    def test_subpixel_shift_of_a_ramp_is_exact(self):
        left, right = ramp_pair(disp=2.0)
        image, inside = reconstruct(right, constant_disp(2.25, left), to="left")
        # right(x - 2.25) = left(x - 0.25) = left(x) - 0.25 slope.
        expected = left - 0.25 / 40
        torch.testing.assert_close(image[..., 3:], expected[..., 3:], atol=1e-6, rtol=0)
        assert inside[..., 3:].all() and not inside[..., :2].any()

    def test_gradient_reaches_disp_and_source(self):
        left, right = ramp_pair()
        disp = constant_disp(2.5, left).requires_grad_()
        source = right.clone().requires_grad_()
        image, _ = reconstruct(source, disp, to="left")
        image[..., 4:].sum().backward()
        # d right(x - d) / d d = -slope, for each of the 3 channels.
        torch.testing.assert_close(disp.grad[..., 4:], torch.full_like(disp.grad[..., 4:], -3 / 40), atol=1e-5, rtol=0)
        assert source.grad.abs().sum() > 0

    def test_a_nan_disparity_backpropagates_without_crashing(self):
        # torch's CPU grid_sample backward segfaulted on NaN positions (an AVX2 machine, adaptation
        # at lr 1); the finite pixels keep their gradient, the NaN ones get none.
        left, right = ramp_pair()
        disp = constant_disp(2.5, left)
        disp[..., 0, 5:9] = float("nan")
        disp.requires_grad_()
        image, _ = reconstruct(right, disp, to="left")
        image[..., 10:].sum().backward()
        torch.testing.assert_close(
            disp.grad[..., 10:], torch.full_like(disp.grad[..., 10:], -3 / 40), atol=1e-5, rtol=0
        )
        assert (disp.grad[..., 0, 5:9] == 0).all()


# ------------------------------------------------------------------------ appearance terms


class TestPhotometricError:
    # float32 moments (E[x^2] - E[x]^2 next to C2 = 9e-4) are good to ~1e-4 of the SSIM.
    @pytest.mark.parametrize("dtype, atol", [(torch.float64, 1e-12), (torch.float32, 1e-4)])
    def test_constant_images_match_the_formulas(self, dtype, atol):
        a = torch.full((1, 3, 4, 4), 0.5, dtype=dtype)
        b = torch.full((1, 3, 4, 4), 0.7, dtype=dtype)
        # Constant windows: variances and covariance are 0, so SSIM is the luminance term only.
        ssim = (2 * 0.5 * 0.7 + SSIM_C1) / (0.5**2 + 0.7**2 + SSIM_C1)
        expected_dssim = (1 - ssim) / 2  # 0.02702...
        torch.testing.assert_close(ssim_dissimilarity(a, b), torch.full_like(a, expected_dssim), atol=atol, rtol=0)
        expected = 0.85 * expected_dssim + 0.15 * 0.2
        error = photometric_error(a, b)
        assert error.dtype == dtype
        torch.testing.assert_close(error, torch.full((1, 1, 4, 4), expected, dtype=dtype), atol=atol, rtol=0)

    def test_l1_only_is_the_channel_mean(self):
        target = torch.full((1, 3, 2, 2), 0.5)
        reconstruction = torch.tensor([0.7, 0.5, 0.2]).view(1, 3, 1, 1).expand(1, 3, 2, 2)
        error = photometric_error(target, reconstruction, alpha=0.0)
        torch.testing.assert_close(error, torch.full((1, 1, 2, 2), 0.5 / 3), atol=1e-6, rtol=0)

    def test_identical_images_have_zero_error(self):
        left, _ = shifted_pair()
        assert float(photometric_error(left, left).abs().max()) < 1e-6

    # The ramp itself is built in float32: float64 agrees to its rounding (~1e-8).
    @pytest.mark.parametrize("dtype, atol", [(torch.float64, 1e-8), (torch.float32, 1e-4)])
    def test_ramp_off_by_delta_matches_the_hand_computed_ssim_and_l1(self, dtype, atol):
        slope, delta = 1 / 40, 0.75
        left, right = (image.to(dtype) for image in ramp_pair(disp=2.0, slope=slope))
        image, _ = reconstruct(right, constant_disp(2.0 + delta, left).to(dtype), to="left")
        error = photometric_error(left, image)[0, 0, :, 4:-1]
        # Windows of a ramp and of the ramp lowered by slope * delta: equal variances, full
        # correlation: the contrast-structure factor is exactly 1 and
        # 1 - SSIM = (mu_x - mu_y)^2 / (mu_x^2 + mu_y^2 + C1).
        mu_x = 0.1 + slope * np.arange(left.shape[-1], dtype=np.float64)
        mu_y = mu_x - slope * delta
        dssim = (mu_x - mu_y) ** 2 / (mu_x**2 + mu_y**2 + SSIM_C1) / 2
        expected = torch.tensor(0.85 * dssim + 0.15 * slope * delta, dtype=dtype)[4:-1]
        torch.testing.assert_close(error, expected.expand_as(error), atol=atol, rtol=0)


class TestLossAtTrueAndWrongDisparities:
    @pytest.mark.parametrize("auto", [False, True])
    def test_zero_at_the_true_disparity_of_a_shifted_random_image(self, auto):
        left, right = shifted_pair()
        loss = SelfSupervisedLoss(auto_mask=auto)
        total, parts = loss(left, right, constant_disp(TRUE_DISP, left), constant_disp(TRUE_DISP, left))
        assert parts["photometric"] < 1e-6 and parts["photometric_right"] < 1e-6
        assert parts["smoothness"] == 0.0
        assert float(total) < 1e-6
        # Kept: everything but the first TRUE_DISP + 1 columns (match outside, and the window
        # next to it); the random image never matches better unwarped.
        width = left.shape[-1]
        assert parts["kept"] == pytest.approx((width - TRUE_DISP - 1) / width)

    @pytest.mark.parametrize("wrong", [3.0, 3.5, 4.5, 5.0, 6.0])
    def test_larger_at_wrong_disparities(self, wrong):
        left, right = shifted_pair()
        loss = SelfSupervisedLoss(photometric_right=0.0)
        at_true, _ = loss(left, right, constant_disp(TRUE_DISP, left))
        at_wrong, _ = loss(left, right, constant_disp(wrong, left))
        # Neighbouring pixels of a uniform random image differ by 1/3 on average: a wrong
        # disparity costs far more than float noise.
        assert float(at_wrong) > 0.05 > 1e-6 > float(at_true)

    def test_ramp_loss_equals_the_l1_offset_when_alpha_is_0(self):
        slope = 1 / 40
        left, right = ramp_pair(disp=2.0, slope=slope)
        loss = SelfSupervisedLoss(alpha=0.0, photometric_right=0.0, smoothness=0.0, occlusion="none")
        for delta in (-1.0, -0.5, 0.5, 1.5):
            total, _ = loss(left, right, constant_disp(2.0 + delta, left))
            assert float(total) == pytest.approx(slope * abs(delta), abs=1e-6)

    def test_gradient_of_l1_term_is_the_ramp_slope_over_the_kept_pixels(self):
        slope, delta = 1 / 40, 0.5
        left, right = ramp_pair(disp=2.0, slope=slope)
        disp = constant_disp(2.0 + delta, left).requires_grad_()
        loss = SelfSupervisedLoss(alpha=0.0, photometric_right=0.0, smoothness=0.0, occlusion="none")
        total, parts = loss(left, right, disp)
        total.backward()
        kept = round(parts["kept"] * disp.numel())
        # Increasing d lowers the reconstruction by slope per pixel: the error |slope delta| grows.
        inside = disp.grad[..., 3:]
        torch.testing.assert_close(inside, torch.full_like(inside, slope / kept), atol=1e-7, rtol=1e-4)
        assert float(disp.grad[..., :2].abs().max()) == 0.0


# ----------------------------------------------------------------------------------- masks


class TestNonOccludedMask:
    # A background at disparity 2 with a foreground block at 5 on columns 6..9 (worked by hand):
    # background pixels 3..5 land on right columns 1..3, which the foreground (6..8 -> 1..3)
    # covers: occluded; pixels 0 and 1 match outside the image.
    DISP_LEFT = [2, 2, 2, 2, 2, 2, 5, 5, 5, 5, 2, 2]
    VISIBLE_LEFT = [False, False, True, False, False, False, True, True, True, True, True, True]
    # The right view: background at 0, the foreground on 1..4, background that the left view
    # does not show on 5..7 (behind the block there), then background; 10, 11 match outside.
    DISP_RIGHT = [2, 5, 5, 5, 5, 2, 2, 2, 2, 2, 2, 2]
    VISIBLE_RIGHT = [True, True, True, True, True, False, False, False, True, True, False, False]

    def test_hand_worked_row_from_the_left_disparity_alone(self):
        mask = non_occluded_mask(row(self.DISP_LEFT))
        assert mask.flatten().tolist() == self.VISIBLE_LEFT

    def test_hand_worked_row_with_the_right_disparity(self):
        mask = non_occluded_mask(row(self.DISP_LEFT), row(self.DISP_RIGHT))
        assert mask.flatten().tolist() == self.VISIBLE_LEFT

    def test_hand_worked_row_of_the_right_view(self):
        assert non_occluded_mask(row(self.DISP_RIGHT), view="right").flatten().tolist() == self.VISIBLE_RIGHT
        mask = non_occluded_mask(row(self.DISP_RIGHT), row(self.DISP_LEFT), view="right")
        assert mask.flatten().tolist() == self.VISIBLE_RIGHT

    def test_slanted_surface_within_tolerance_is_not_occluded(self):
        # Slope 0.4 px per pixel: targets 0.6 columns apart, so pairs of neighbours share a
        # column, 0.4 px apart in disparity (below the 1 px tolerance).
        disp = row([2 + 0.4 * x for x in range(20)])
        mask = non_occluded_mask(disp)
        position = torch.arange(20) - disp.flatten()
        assert mask.flatten().tolist() == (position >= 0).tolist()

    @pytest.mark.parametrize("seed", [0, 1, 2, 3])
    def test_agrees_with_the_synthetic_ground_truth_nocc(self, seed):
        """Measured on these 128 x 256 scenes (tolerance 1 px): from the left disparity alone
        96.0 / 97.0 / 97.2 / 97.7 % of the pixels agree with ``nocc`` (every disagreement is a
        pixel kept that ``nocc`` drops: matches straddling a layer edge, which ``nocc`` excludes
        for exact bilinear sampling, and surfaces the left view does not show, outside its frame
        or behind a nearer one); with the right disparity 99.1 / 99.1 / 99.2 / 98.4 %; the right
        view from its own disparity 97.8 / 93.5 / 97.1 / 95.7 %."""
        pair = SyntheticStereo(SyntheticConfig(height=128, width=256, max_disp=64)).generate(seed)
        disp = torch.from_numpy(pair["disp"])[None, None]
        disp_right = torch.from_numpy(pair["disp_right"])[None, None]
        nocc = torch.from_numpy(pair["nocc"])[None, None]
        nocc_right = torch.from_numpy(pair["nocc_right"])[None, None]
        own = non_occluded_mask(disp)
        assert float((own == nocc).float().mean()) > 0.95
        assert float((~own & nocc).float().mean()) < 0.002  # visible pixels are almost never dropped
        assert float((non_occluded_mask(disp, disp_right) == nocc).float().mean()) > 0.975
        assert float((non_occluded_mask(disp_right, view="right") == nocc_right).float().mean()) > 0.92

    def test_carries_no_gradient(self):
        disp = row(self.DISP_LEFT).requires_grad_()
        assert not non_occluded_mask(disp).requires_grad


class TestConsistentMask:
    def test_flags_a_foreground_spread_over_the_occluded_background(self):
        rows = TestNonOccludedMask
        # The left disparity spreads the foreground (5) over the background columns 3..5 it
        # hides in the right view; those columns map to right columns -2..0 (3, 4 outside) and
        # 5 maps to 0, where the right view sees the background (2): 3 px apart.
        fattened = list(rows.DISP_LEFT)
        fattened[3:6] = [5, 5, 5]
        mask = consistent_mask(row(fattened), row(rows.DISP_RIGHT))
        assert mask.flatten().tolist() == [False, False, True, False, False, False] + [True] * 6
        # The one-sided test of non_occluded_mask does not catch it (the right view's 2 is not nearer).
        assert non_occluded_mask(row(fattened), row(rows.DISP_RIGHT))[..., 5].item()

    def test_tolerance_bounds_the_difference_both_ways(self):
        disp = torch.full((1, 1, 2, 16), 4.0)
        for other, expected in ((5.5, True), (2.5, True), (6.5, False), (1.5, False)):
            mask = consistent_mask(disp, torch.full_like(disp, other), tolerance=2.0)
            assert bool(mask[..., 4:].all()) is expected and not mask[..., :4].any()


class TestWindowInside:
    def test_erodes_next_to_outside_pixels_only(self):
        inside = torch.tensor([[False, True, True, True, True]]).view(1, 1, 1, 5)
        assert window_inside(inside).flatten().tolist() == [False, False, True, True, True]


class TestAutoMask:
    def test_textureless_region_is_dropped_and_textured_region_kept(self):
        # A scene textured on its first 32 columns and flat grey after them, seen at disparity 4.
        scene = torch.rand(1, 3, 24, 64 + TRUE_DISP, generator=torch.Generator().manual_seed(0))
        scene[..., 32:] = 0.5
        left, right = scene[..., :64], scene[..., TRUE_DISP:]
        reconstruction, _ = reconstruct(right, constant_disp(TRUE_DISP, left), to="left")
        mask = auto_mask(left, reconstruction, right)
        # Flat: warped and unwarped errors are both 0, and ties are dropped.
        assert not mask[..., 34:].any()
        # Textured, away from the match border and the flat edge: the warp is exact, no warp is not.
        assert mask[..., TRUE_DISP + 1 : 32 - TRUE_DISP - 1].all()


# ------------------------------------------------------------------------------ regularisers


class TestSmoothness:
    def test_zero_on_a_constant_disparity(self):
        left, _ = shifted_pair()
        assert float(edge_aware_smoothness(constant_disp(7.5, left), left)) == 0.0

    def test_step_on_a_flat_and_on_an_edged_image(self):
        disp = torch.tensor([[1.0, 1.0, 3.0, 3.0]] * 2).view(1, 1, 2, 4)
        # Mean 2: the normalised step is 0.5 -> 1.5, one of the 2 x 3 horizontal differences
        # per row is 1, the vertical ones are 0.
        flat = torch.zeros(1, 3, 2, 4)
        assert float(edge_aware_smoothness(disp, flat)) == pytest.approx(1 / 3, abs=1e-6)
        edged = torch.tensor([0.0, 0.0, 1.0, 1.0]).view(1, 1, 1, 4).expand(1, 3, 2, 4)
        assert float(edge_aware_smoothness(disp, edged)) == pytest.approx(math.exp(-1) / 3, abs=1e-6)

    def test_does_not_depend_on_the_disparity_scale(self):
        left, _ = shifted_pair()
        disp = torch.rand(1, 1, 24, 48, generator=torch.Generator().manual_seed(3)) * 10
        torch.testing.assert_close(edge_aware_smoothness(disp, left), edge_aware_smoothness(disp * 4, left))


class TestConsistencyAndAnchors:
    def test_consistency_is_the_disparity_difference(self):
        left = torch.zeros(1, 3, 6, 16)
        assert float(left_right_consistency(constant_disp(3, left), constant_disp(3, left))) == 0.0
        assert float(left_right_consistency(constant_disp(3, left), constant_disp(4, left))) == pytest.approx(1.0)

    def test_consistency_is_zero_on_the_hand_worked_rows_where_visible(self):
        rows = TestNonOccludedMask
        mask = row(rows.VISIBLE_LEFT, dtype=torch.bool)
        value = left_right_consistency(row(rows.DISP_LEFT), row(rows.DISP_RIGHT), mask)
        assert float(value) == pytest.approx(0.0, abs=1e-6)

    def test_anchor_loss_is_smooth_l1_over_finite_anchors(self):
        disp = row([2.0, 2.0, 2.0])
        anchor = row([2.5, math.inf, 5.0])
        # 0.5 * 0.5^2 = 0.125 and 3 - 0.5 = 2.5, averaged over the two anchors.
        assert float(anchor_loss(disp, anchor)) == pytest.approx((0.125 + 2.5) / 2)

    def test_anchor_loss_without_anchors_is_zero_and_differentiable(self):
        disp = row([2.0, 2.0]).requires_grad_()
        value = anchor_loss(disp, row([math.inf, math.nan]))
        value.backward()
        assert float(value.detach()) == 0.0 and disp.grad is not None

    def test_background_fill_takes_the_smaller_nearest_visible_disparity(self):
        disp = torch.tensor([[9.0, 2.0, 9.0, 9.0, 5.0, 9.0], [1.0, 1.0, 1.0, 1.0, 1.0, 1.0]]).view(1, 1, 2, 6)
        visible = torch.tensor([[False, True, False, False, True, False], [False] * 6]).view(1, 1, 2, 6)
        filled = background_fill(disp, visible)
        # Row 0: the ends have one side only; between 2 and 5 the smaller wins.
        assert filled[0, 0, 0].tolist() == [2.0, 2.0, 2.0, 2.0, 5.0, 5.0]
        assert bool(torch.isnan(filled[0, 0, 1]).all())  # nothing visible on row 1

    def test_fill_term_pulls_dropped_pixels_to_the_background(self):
        # Columns 0..2 match outside the image (x - d < 0) and are dropped; their fill is the
        # first kept disparity to their right, 1.
        disp = row([2.5, 3.0, 3.0, 1.0, 1.0, 1.0, 1.0, 1.0]).repeat(1, 1, 4, 1).requires_grad_()
        image = torch.rand(1, 3, 4, 8, generator=torch.Generator().manual_seed(0))
        loss = SelfSupervisedLoss(
            photometric=0.0, photometric_right=0.0, smoothness=0.0, fill=1.0, alpha=0.0, occlusion="none"
        )
        total, parts = loss(image, image, disp)
        # Smooth-L1 of 1.5 (-> 1.0) and twice 2 (-> 1.5), averaged over the dropped pixels.
        assert parts["fill"] == pytest.approx((1.0 + 1.5 + 1.5) / 3)
        total.backward()
        assert bool((disp.grad[..., :3] > 0).all())
        assert float(disp.grad[..., 3:].abs().max()) == 0.0

    def test_masked_mean_of_an_empty_mask_is_zero(self):
        value = torch.ones(1, 1, 2, 2, requires_grad=True)
        mean = masked_mean(value, torch.zeros(1, 1, 2, 2, dtype=torch.bool))
        mean.backward()
        assert float(mean.detach()) == 0.0 and value.grad is not None


# ----------------------------------------------------------------------------- the combined loss


class TestSelfSupervisedLoss:
    def test_total_is_the_weighted_sum_of_the_parts(self):
        left, right = shifted_pair()
        g = torch.Generator().manual_seed(5)
        disp = 2 + 4 * torch.rand(1, 1, 24, 48, generator=g)
        disp_right = 2 + 4 * torch.rand(1, 1, 24, 48, generator=g)
        anchor = torch.where(torch.rand(1, 1, 24, 48, generator=g) < 0.2, torch.tensor(4.0), torch.tensor(math.inf))
        loss = SelfSupervisedLoss(photometric_right=0.5, smoothness=0.1, consistency=0.2, anchors=0.3, auto_mask=True)
        total, parts = loss(left, right, disp, disp_right, anchor)
        expected = (
            parts["photometric"]
            + 0.5 * parts["photometric_right"]
            + 0.1 * parts["smoothness"]
            + 0.2 * parts["consistency"]
            + 0.3 * parts["anchors"]
        )
        assert float(total) == pytest.approx(expected, rel=1e-6)
        assert parts["total"] == pytest.approx(float(total))
        assert all(isinstance(v, float) for v in parts.values())

    def test_terms_without_inputs_are_skipped(self):
        left, right = shifted_pair()
        _, parts = SelfSupervisedLoss(consistency=1.0, anchors=1.0)(left, right, constant_disp(4, left))
        assert set(parts) == {"photometric", "kept", "smoothness", "total"}

    def test_gradients_flow_to_both_disparities_and_not_through_the_masks(self):
        left, right = shifted_pair()
        # Off the true 4 px, within the occlusion tolerance of each other.
        disp = constant_disp(3.6, left).requires_grad_()
        disp_right = constant_disp(4.3, left).requires_grad_()
        loss = SelfSupervisedLoss(consistency=0.1, auto_mask=True, occlusion="other_view")
        total, _ = loss(left, right, disp, disp_right)
        total.backward()
        for grad in (disp.grad, disp_right.grad):
            assert grad is not None and bool(torch.isfinite(grad).all()) and float(grad.abs().sum()) > 0

    def test_bfloat16_inputs_and_autocast_are_computed_in_float32(self):
        left, right = shifted_pair()
        disp = constant_disp(3.5, left)
        reference, _ = SelfSupervisedLoss()(left, right, disp)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            total, _ = SelfSupervisedLoss()(left, right, disp)
        assert total.dtype == torch.float32 and float(total) == pytest.approx(float(reference), rel=1e-6)


# ------------------------------------------------------------------------------ bad input


class TestBadInput:
    def test_reconstruct_rejects_unknown_view(self):
        left, right = shifted_pair()
        with pytest.raises(ValueError, match="reconstruct: to must be 'left' or 'right'"):
            reconstruct(right, constant_disp(1, left), to="up")

    def test_reconstruct_rejects_wrong_disp_shape(self):
        left, right = shifted_pair()
        with pytest.raises(ValueError, match=r"reconstruct: disp must be \(B, 1, H, W\), got \(1, 2, 24, 48\)"):
            reconstruct(right, torch.zeros(1, 2, 24, 48), to="left")
        with pytest.raises(ValueError, match="reconstruct: disp must be"):
            reconstruct(right, torch.zeros(24, 48), to="left")

    def test_reconstruct_rejects_mismatched_sizes(self):
        left, right = shifted_pair()
        with pytest.raises(ValueError, match="reconstruct: disp must have the batch and size of source"):
            reconstruct(right, torch.zeros(1, 1, 24, 40), to="left")

    def test_reconstruct_rejects_a_one_column_image(self):
        with pytest.raises(ValueError, match="source must be at least 2 pixels wide"):
            reconstruct(torch.zeros(1, 3, 4, 1), torch.zeros(1, 1, 4, 1), to="left")

    def test_photometric_error_rejects_mismatched_images_and_alpha(self):
        with pytest.raises(ValueError, match="photometric_error: reconstruction must have the shape of target"):
            photometric_error(torch.zeros(1, 3, 8, 8), torch.zeros(1, 3, 8, 9))
        with pytest.raises(ValueError, match="photometric_error: alpha must be in"):
            photometric_error(torch.zeros(1, 3, 8, 8), torch.zeros(1, 3, 8, 8), alpha=1.5)

    def test_masks_reject_bad_arguments(self):
        disp = torch.zeros(1, 1, 8, 8)
        with pytest.raises(ValueError, match="non_occluded_mask: view must be 'left' or 'right'"):
            non_occluded_mask(disp, view="middle")
        with pytest.raises(ValueError, match="non_occluded_mask: disp_other must have the batch and size of disp"):
            non_occluded_mask(disp, torch.zeros(1, 1, 8, 4))
        with pytest.raises(ValueError, match="non_occluded_mask: tolerance must be >= 0"):
            non_occluded_mask(disp, tolerance=-1.0)
        with pytest.raises(ValueError, match="consistent_mask: disp_other must have the batch and size of disp"):
            consistent_mask(disp, torch.zeros(1, 1, 4, 8))
        with pytest.raises(ValueError, match="auto_mask: source must have the shape of target"):
            auto_mask(torch.zeros(1, 3, 8, 8), torch.zeros(1, 3, 8, 8), torch.zeros(1, 3, 4, 8))

    def test_regularisers_reject_bad_shapes(self):
        with pytest.raises(ValueError, match="edge_aware_smoothness: image must have the batch and size of disp"):
            edge_aware_smoothness(torch.zeros(1, 1, 8, 8), torch.zeros(1, 3, 8, 6))
        with pytest.raises(ValueError, match=r"edge_aware_smoothness: disp must be \(B, 1, H, W\)"):
            edge_aware_smoothness(torch.zeros(1, 3, 8, 8), torch.zeros(1, 3, 8, 8))
        with pytest.raises(ValueError, match="left_right_consistency: disp_right must have the batch and size"):
            left_right_consistency(torch.zeros(1, 1, 8, 8), torch.zeros(2, 1, 8, 8))
        with pytest.raises(ValueError, match="background_fill: visible must have the shape of disp"):
            background_fill(torch.zeros(1, 1, 8, 8), torch.zeros(1, 1, 8, 4, dtype=torch.bool))
        with pytest.raises(ValueError, match="anchor_loss: anchor must have the batch and size of disp"):
            anchor_loss(torch.zeros(1, 1, 8, 8), torch.zeros(1, 1, 9, 8))

    def test_loss_rejects_bad_inputs_and_settings(self):
        left, right = shifted_pair()
        loss = SelfSupervisedLoss()
        with pytest.raises(ValueError, match=r"SelfSupervisedLoss: left must be \(B, 3, H, W\)"):
            loss(left[:, :1], right, constant_disp(1, left))
        with pytest.raises(ValueError, match="SelfSupervisedLoss: right must have the shape of left"):
            loss(left, right[..., :40], constant_disp(1, left))
        with pytest.raises(ValueError, match="SelfSupervisedLoss: disp_right must have the batch and size of left"):
            loss(left, right, constant_disp(1, left), torch.zeros(1, 1, 24, 40))
        with pytest.raises(ValueError, match="SelfSupervisedLoss: occlusion must be one of"):
            SelfSupervisedLoss(occlusion="maybe")
        with pytest.raises(ValueError, match="SelfSupervisedLoss: smoothness must be a finite weight >= 0"):
            SelfSupervisedLoss(smoothness=-1.0)
        with pytest.raises(TypeError, match="SelfSupervisedLoss: disp must be a tensor"):
            loss(left, right, np.zeros((1, 1, 24, 48)))
