"""LTNetLoss: the paper's weighted smooth-L1 over the six training outputs."""

from __future__ import annotations

import pytest
import torch

from ltnet.losses.supervised import (
    LOSS_WEIGHTS,
    OUTPUT_NAMES,
    LTNetLoss,
    resize_ground_truth,
    right_view_ground_truth,
    smooth_l1,
    supervision_mask,
)

MAX_DISP = 32


def hand_case():
    """A 4 x 8 image (1/4 resolution: 1 x 2) whose loss is worked out by hand below."""
    gt = torch.full((1, 1, 4, 8), 2.0)
    gt[..., 4:] = 6.0
    gt[0, 0, 1, 1] = 3.0  # not a block's top-left pixel: invisible at 1/4 resolution
    gt[0, 0, 3, 3] = 40.0  # >= max_disp: unsupervised
    valid = torch.ones_like(gt, dtype=torch.bool)
    valid[0, 0, 2, 2] = False
    final = gt[:, 0] + 0.5  # error 0.5 -> 0.5 * 0.5^2 = 0.125
    final[0, 1, 0] += 1.5  # error 2 -> 2 - 0.5 = 1.5
    final[0, 2, 5] += 1.5
    final[0, 3, 3] = 0.0  # unsupervised pixels: any value
    final[0, 2, 2] = 100.0
    low = lambda a, b: torch.tensor([[[a, b]]])  # noqa: E731  (B, h, w) = (1, 1, 2)
    outputs = [
        final,
        low(2.5, 6.0),  # lrr vs left low GT [2, 6]: (0.125 + 0) / 2
        low(4.0, 6.0),  # left_8: (1.5 + 0) / 2
        low(2.0, 5.0),  # left_16: (0 + 0.5) / 2
        low(3.0, 100.0),  # right_8 vs right low GT [1, invalid]: 1.5
        low(1.0, 0.0),  # right_16: 0
    ]
    disp_right = torch.ones_like(gt)
    valid_right = torch.ones_like(valid)
    valid_right[..., 4:] = False
    batch = {"disp": gt, "valid": valid, "disp_right": disp_right, "valid_right": valid_right}
    # 30 supervised full-resolution pixels: 28 x 0.125 + 2 x 1.5 = 6.5.
    expected = {
        "final": 6.5 / 30,
        "lrr": 0.0625,
        "left_8": 0.75,
        "left_16": 0.25,
        "right_8": 1.5,
        "right_16": 0.0,
    }
    return outputs, batch, expected


class TestLTNetLoss:
    def test_matches_the_hand_computed_case(self):
        outputs, batch, expected = hand_case()
        loss, parts = LTNetLoss(MAX_DISP)(outputs, batch)
        total = 1.0 * 6.5 / 30 + 0.3 * 0.0625 + 0.2 * 0.75 + 0.1 * 0.25 + 0.2 * 1.5 + 0.1 * 0.0
        assert loss.item() == pytest.approx(total, rel=1e-6)
        for name, value in expected.items():
            assert parts[name].item() == pytest.approx(value, rel=1e-6), name

    def test_beta_moves_the_quadratic_zone(self):
        """beta 0.25: an error of 0.5 px is linear (0.5 - 0.125 = 0.375), 2 px gives 1.875."""
        outputs, batch, _ = hand_case()
        _, parts = LTNetLoss(MAX_DISP, beta=0.25)(outputs, batch)
        assert parts["final"].item() == pytest.approx((28 * 0.375 + 2 * 1.875) / 30, rel=1e-6)
        assert parts["lrr"].item() == pytest.approx(0.375 / 2, rel=1e-6)
        with pytest.raises(ValueError, match="beta must be > 0"):
            LTNetLoss(MAX_DISP, beta=0.0)

    def test_weights_are_the_papers(self):
        assert OUTPUT_NAMES == ("final", "lrr", "left_8", "left_16", "right_8", "right_16")
        assert LOSS_WEIGHTS == (1.0, 0.3, 0.2, 0.1, 0.2, 0.1)

    def test_accepts_outputs_with_a_channel_dimension(self):
        outputs, batch, _ = hand_case()
        expected, _ = LTNetLoss(MAX_DISP)(outputs, batch)
        loss, _ = LTNetLoss(MAX_DISP)([o.unsqueeze(1) for o in outputs], batch)
        torch.testing.assert_close(loss, expected)

    def test_uses_the_batch_low_resolution_ground_truth_when_given(self):
        outputs, batch, _ = hand_case()
        batch["disp_low"] = torch.tensor([[[[2.5, 6.0]]]])  # now lrr is exact
        batch["valid_low"] = torch.ones(1, 1, 1, 2, dtype=torch.bool)
        _, parts = LTNetLoss(MAX_DISP)(outputs, batch)
        assert parts["lrr"].item() == 0.0

    def test_derives_the_right_ground_truth_by_forward_warping(self):
        outputs, batch, _ = hand_case()
        del batch["disp_right"], batch["valid_right"]
        warped, landed = right_view_ground_truth(batch["disp"], batch["valid"])
        loss, _ = LTNetLoss(MAX_DISP)(outputs, batch)
        expected, _ = LTNetLoss(MAX_DISP)(outputs, {**batch, "disp_right": warped, "valid_right": landed})
        torch.testing.assert_close(loss, expected)

    def test_gradient_reaches_every_output(self):
        outputs, batch, _ = hand_case()
        outputs = [o.clone().requires_grad_(True) for o in outputs]
        loss, _ = LTNetLoss(MAX_DISP)(outputs, batch)
        loss.backward()
        assert all(o.grad is not None for o in outputs)
        assert outputs[0].grad[0, 3, 3] == 0 and outputs[0].grad[0, 2, 2] == 0  # unsupervised pixels

    def test_is_zero_with_gradient_when_nothing_is_supervised(self):
        outputs, batch, _ = hand_case()
        outputs = [o.clone().requires_grad_(True) for o in outputs]
        batch = {"disp": batch["disp"], "valid": torch.zeros_like(batch["valid"])}
        loss, _ = LTNetLoss(MAX_DISP)(outputs, batch)
        loss.backward()
        assert loss.item() == 0.0 and outputs[0].grad is not None

    def test_raises_on_eval_mode_output(self):
        with pytest.raises(ValueError, match="expected the 6 train-mode outputs"):
            LTNetLoss(MAX_DISP)([torch.zeros(1, 1, 4, 8)], {"disp": torch.zeros(1, 1, 4, 8)})


class TestHelpers:
    def test_right_view_ground_truth_skips_invalid_pixels_and_keeps_the_nearer(self):
        disp = torch.tensor([0.0, 1.0, 1.0, 0.0]).view(1, 1, 1, 4)
        valid = torch.tensor([True, True, False, True]).view(1, 1, 1, 4)
        warped, landed = right_view_ground_truth(disp, valid)
        # x=0 (d 0) and x=1 (d 1) both land on column 0: the larger disparity wins.
        assert warped.flatten().tolist() == [1.0, 0.0, 0.0, 0.0]
        assert landed.flatten().tolist() == [True, False, False, True]

    def test_resize_ground_truth_keeps_each_blocks_top_left_pixel_and_units(self):
        disp = torch.arange(32.0).view(1, 1, 4, 8)
        low, low_valid = resize_ground_truth(disp, disp > 3.5, (1, 2))
        assert low.flatten().tolist() == [0.0, 4.0]
        assert low_valid.flatten().tolist() == [False, True]

    def test_supervision_mask_drops_invalid_nonfinite_and_large(self):
        disp = torch.tensor([1.0, float("inf"), 31.9, 32.0, 5.0]).view(1, 1, 1, 5)
        valid = torch.tensor([True, True, True, True, False]).view(1, 1, 1, 5)
        assert supervision_mask(disp, valid, 32).flatten().tolist() == [True, False, True, False, False]

    def test_smooth_l1_is_quadratic_below_one_pixel(self):
        pred = torch.tensor([[0.5, 3.0]])
        mask = torch.tensor([[True, True]])
        assert smooth_l1(pred, torch.zeros(1, 2), mask).item() == pytest.approx((0.125 + 2.5) / 2)
