"""Tests of ltnet.ops.forward_warp (docs/operators.md, op 4).

The warp is exact: values and gradients are copies of input entries, so every comparison is
torch.equal, never a tolerance.
"""

from __future__ import annotations

import math

import op_cases
import pytest
import torch
from op_cases import INF, NAN, native_error, ones

import ltnet.ops
from ltnet.ops import reference

CASES = op_cases.FORWARD_WARP
FORWARD = CASES.forward
SAMPLE_NAMES = CASES.sample_names
sample = CASES.sample
sample_inputs = CASES.sample_inputs
BAD_INPUTS = CASES.bad_inputs
BACKWARD_BAD_INPUTS = CASES.backward_bad_inputs

IMPLEMENTATIONS = [
    pytest.param(ltnet.ops.forward_warp, id="native"),
    pytest.param(reference.forward_warp, id="reference"),
]


def naive_forward_warp(disp: torch.Tensor, to: str, rounding: str) -> tuple[torch.Tensor, torch.Tensor]:
    """docs/operators.md, op 4, as loops over Python floats (tiny shapes only), in float64."""
    B, _, H, W = disp.shape
    values = disp.double().tolist()
    warped, valid = [], []
    for b in range(B):
        for y in range(H):
            best: list[float | None] = [None] * W
            for x, d in enumerate(values[b][0][y]):
                if not math.isfinite(d) or d < 0:
                    continue  # negative, NaN or infinite sources are skipped
                p = x + d if to == "left" else x - d
                t = math.floor(p + 0.5) if rounding == "nearest" else math.floor(p)
                if 0 <= t < W and (best[t] is None or d > best[t]):
                    best[t] = d  # the largest disparity wins
            warped.append([0.0 if v is None else v for v in best])
            valid.append([0.0 if v is None else 1.0 for v in best])
    shape = (B, 1, H, W)
    return (
        torch.tensor(warped, dtype=torch.float64).reshape(shape),
        torch.tensor(valid, dtype=torch.float64).reshape(shape),
    )


# (id, one row of disp, to, rounding, warped, valid); every value is exact in bfloat16.
LITERAL_TABLE = [
    ("collision_largest_disparity_wins", [0, 1, 1, 0], "right", "nearest", [1, 1, 0, 0], [1, 1, 0, 1]),
    ("largest_wins_when_it_comes_first", [2, 1, 0, 0], "left", "nearest", [0, 0, 2, 0], [0, 0, 1, 1]),
    ("largest_wins_when_it_comes_last", [0, 0, 2], "right", "nearest", [2, 0, 0], [1, 1, 0]),
    ("equal_disparities_never_collide", [1, 1, 1, 1], "right", "nearest", [1, 1, 1, 0], [1, 1, 1, 0]),
    ("holes_are_zero_and_invalid", [3, 3, 3, 3], "right", "nearest", [3, 0, 0, 0], [1, 0, 0, 0]),
    ("nearest_rounds_to_the_closer_column", [-1, -1, -1, 1.25], "right", "nearest", [0, 0, 1.25, 0], [0, 0, 1, 0]),
    ("floor_rounds_down", [-1, -1, -1, 1.25], "right", "floor", [0, 1.25, 0, 0], [0, 1, 0, 0]),
    ("nearest_rounds_half_up", [-1, -1, 0.5, -1], "right", "nearest", [0, 0, 0.5, 0], [0, 0, 1, 0]),
    ("floor_rounds_half_down", [-1, -1, 0.5, -1], "right", "floor", [0, 0.5, 0, 0], [0, 1, 0, 0]),
    ("nearest_to_left", [-1, 0.75, -1, -1], "left", "nearest", [0, 0, 0.75, 0], [0, 0, 1, 0]),
    ("floor_to_left", [-1, 0.75, -1, -1], "left", "floor", [0, 0.75, 0, 0], [0, 1, 0, 0]),
    # floor(-0.25) = -1: dropped (truncation towards zero would keep it in column 0)
    ("floor_drops_a_target_just_left_of_the_image", [0.25], "right", "floor", [0], [0]),
    ("nearest_keeps_a_target_just_left_of_the_image", [0.25], "right", "nearest", [0.25], [1]),
    # clamping onto the border (the published code) would put 3 into the last column
    ("targets_beyond_the_right_border_are_dropped", [0, 0, 3, 0.25], "left", "nearest", [0, 0, 0, 0.25], [1, 1, 0, 1]),
    ("targets_beyond_the_left_border_are_dropped", [0, 2, 3, 0], "right", "nearest", [0, 0, 0, 0], [1, 0, 0, 1]),
    # x=2, d=-1 would land in column 3 if negative sources were not skipped
    (
        "nan_inf_and_negative_sources_are_skipped",
        [NAN, INF, -1, 2, -INF, 0],
        "right",
        "nearest",
        [0, 2, 0, 0, 0, 0],
        [0, 1, 0, 0, 0, 1],
    ),
    ("a_skipped_nan_does_not_win_a_collision", [1, NAN, 0], "left", "floor", [0, 1, 0], [0, 1, 1]),
    ("huge_disparities_are_dropped", [1e30, 1e38, 0, 1e30], "left", "nearest", [0, 0, 0, 0], [0, 0, 1, 0]),
]


class TestForwardWarp:
    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    def test_matches_reference_exactly_on_sample_inputs(self, name, any_dtype):
        args = sample(name, any_dtype)
        warped, valid = FORWARD(*args)
        expected_warped, expected_valid = reference.forward_warp(*args)
        assert warped.shape == valid.shape == args[0].shape and warped.dtype == valid.dtype == any_dtype
        assert torch.equal(warped, expected_warped) and torch.equal(valid, expected_valid)

    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    @pytest.mark.parametrize("impl", IMPLEMENTATIONS)
    def test_matches_naive_loops_exactly_on_sample_inputs(self, name, impl, any_dtype):
        args = sample(name, any_dtype)
        for got, expected in zip(impl(*args), naive_forward_warp(*args)):
            assert torch.equal(got.double(), expected)

    @pytest.mark.parametrize("case", LITERAL_TABLE, ids=[c[0] for c in LITERAL_TABLE])
    @pytest.mark.parametrize("impl", IMPLEMENTATIONS)
    def test_matches_literal_table(self, case, impl, any_dtype):
        _, row, to, rounding, warped, valid = case
        W = len(row)
        # two rows, the second reversed, to show that rows do not interact
        disp = torch.tensor([row, row[::-1]], dtype=torch.float64).to(any_dtype).view(1, 1, 2, W)
        got_warped, got_valid = impl(disp, to, rounding)
        expected_warped = torch.tensor(warped, dtype=any_dtype)
        assert torch.equal(got_warped[0, 0, 0], expected_warped)
        assert torch.equal(got_valid[0, 0, 0], torch.tensor(valid, dtype=any_dtype))
        # the second row gives what it gives on its own
        alone = impl(disp[..., 1:, :].contiguous(), to, rounding)
        assert torch.equal(got_warped[..., 1:, :], alone[0]) and torch.equal(got_valid[..., 1:, :], alone[1])

    def test_sample_inputs_exercise_collisions_drops_and_skips(self):
        collisions = dropped = skipped = 0
        for _, (disp, to, rounding) in sample_inputs():
            for row in disp.reshape(-1, disp.shape[-1]).tolist():
                targets = []
                for x, d in enumerate(row):
                    if not math.isfinite(d) or d < 0:
                        skipped += 1
                        continue
                    p = x + d if to == "left" else x - d
                    t = math.floor(p + 0.5) if rounding == "nearest" else math.floor(p)
                    dropped += not 0 <= t < len(row)
                    targets.append(t)
                collisions += len(targets) - len(set(targets))
        assert collisions > 10 and dropped > 10 and skipped > 10

    def test_valid_distinguishes_a_zero_disparity_from_a_hole(self):
        warped, valid = FORWARD(torch.tensor([0.0, 1.0, 1.0, 0.0]).view(1, 1, 1, 4), "right")
        assert warped.flatten().tolist() == [1.0, 1.0, 0.0, 0.0]
        assert valid.flatten().tolist() == [1.0, 1.0, 0.0, 1.0]

    def test_default_rounding_is_nearest(self):
        disp = torch.tensor([-1.0, -1.0, -1.0, 1.25]).view(1, 1, 1, 4)
        assert all(torch.equal(a, b) for a, b in zip(FORWARD(disp, "right"), FORWARD(disp, "right", "nearest")))

    def test_bfloat16_matches_float32_result_exactly(self):
        disp, to, rounding = sample("to_left_nearest", torch.bfloat16)
        for got, expected in zip(FORWARD(disp, to, rounding), FORWARD(disp.float(), to, rounding)):
            assert got.dtype == torch.bfloat16 and torch.equal(got.float(), expected)

    @pytest.mark.parametrize("rounding", ["nearest", "floor"])
    @pytest.mark.parametrize("x", [311, 319])
    def test_bfloat16_positions_index_wide_images_exactly(self, x, rounding):
        # in bfloat16, 311 + 0.4 rounds to 312 (and 319 + 0.4 to 320, out of bounds): positions
        # must be computed in float32 at least
        W = 320
        disp = torch.full((1, 1, 1, W), -1.0, dtype=torch.bfloat16)
        disp[..., x] = 0.4
        warped, valid = FORWARD(disp, "left", rounding)
        assert valid[0, 0, 0].nonzero().flatten().tolist() == [x]
        assert warped[0, 0, 0, x] == disp[0, 0, 0, x]

    def test_returns_empty_outputs_and_gradient_for_empty_batch(self, any_dtype):
        disp, to, rounding = sample("empty_batch", any_dtype, requires_grad=True)
        warped, valid = FORWARD(disp, to, rounding)
        assert warped.shape == valid.shape == (0, 1, 3, 8)
        warped.sum().backward()
        assert disp.grad.shape == disp.shape

    def test_outputs_are_contiguous(self):
        warped, valid = FORWARD(*sample("noncontiguous", torch.float32))
        assert warped.is_contiguous() and valid.is_contiguous()

    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    def test_gradcheck_on_sample_inputs(self, name):
        assert torch.autograd.gradcheck(FORWARD, sample(name, requires_grad=True))

    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    def test_gradient_matches_reference_exactly_on_sample_inputs(self, name, any_dtype):
        disp, to, rounding = sample(name, any_dtype, requires_grad=True)
        grad = torch.randn(disp.shape, generator=torch.Generator().manual_seed(4)).to(any_dtype)
        (got,) = torch.autograd.grad(FORWARD(disp, to, rounding)[0], disp, grad)
        (expected,) = torch.autograd.grad(reference.forward_warp(disp, to, rounding)[0], disp, grad)
        assert torch.equal(got, expected)

    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    def test_winning_source_receives_its_targets_gradient(self, name, dtype):
        disp, to, rounding = sample(name, dtype, requires_grad=True)
        grad = torch.randn(disp.shape, generator=torch.Generator().manual_seed(5)).to(dtype)
        warped, _ = FORWARD(disp, to, rounding)
        (got,) = torch.autograd.grad(warped, disp, grad)
        # expectation from the naive loops: the source whose value sits in a target is its winner
        expected = torch.zeros_like(got)
        values = disp.detach()
        naive_warped, naive_valid = naive_forward_warp(values, to, rounding)
        B, _, H, W = disp.shape
        for b in range(B):
            for y in range(H):
                for t in range(W):
                    if naive_valid[b, 0, y, t]:
                        x = _winner(values[b, 0, y].tolist(), t, to, rounding)
                        assert values[b, 0, y, x].item() == naive_warped[b, 0, y, t].item()
                        expected[b, 0, y, x] = grad[b, 0, y, t]
        assert torch.equal(got, expected)

    @pytest.mark.parametrize("impl", IMPLEMENTATIONS)
    def test_gradient_rule_on_a_literal_row(self, impl):
        disp = torch.tensor([0.0, 1.0, 1.0, 0.0]).view(1, 1, 1, 4).requires_grad_()
        warped, valid = impl(disp, "right")
        (grad,) = torch.autograd.grad(warped, disp, torch.tensor([10.0, 20.0, 30.0, 40.0]).view(1, 1, 1, 4))
        # x=0 loses column 0 to x=1; x=1 -> column 0, x=2 -> column 1, x=3 -> column 3; column 2 is a hole
        assert grad.flatten().tolist() == [0.0, 10.0, 20.0, 40.0]

    @pytest.mark.parametrize("impl", IMPLEMENTATIONS)
    def test_a_winning_zero_disparity_receives_its_whole_gradient(self, impl, any_dtype):
        # torch's scatter_reduce("amax") backward counts a start value equal to the maximum as a
        # tie; a zero disparity (ReLU output, far background) must not get half its gradient
        disp = torch.tensor([0.0, 0.0, 2.0, 0.0], dtype=any_dtype).view(1, 1, 1, 4).requires_grad_()
        warped, _ = impl(disp, "right")
        upstream = torch.tensor([1.0, 2.0, 4.0, 8.0], dtype=any_dtype).view(1, 1, 1, 4)
        (grad,) = torch.autograd.grad(warped, disp, upstream)
        # x=2 (d=2) wins column 0 over x=0 (d=0); x=1 -> 1, x=3 -> 3
        assert grad.flatten().tolist() == [0.0, 2.0, 1.0, 8.0]

    @pytest.mark.parametrize("impl", IMPLEMENTATIONS)
    def test_a_winning_negative_zero_keeps_its_sign(self, impl, any_dtype):
        # warped copies the winner's value bit for bit: -0.0 stays -0.0 (torch.equal would not see it)
        disp = torch.tensor([-0.0, 1.0, -0.0, 0.0], dtype=any_dtype).view(1, 1, 1, 4)
        warped, valid = impl(disp, "right")
        assert warped.flatten().tolist() == [1.0, 0.0, 0.0, 0.0] and valid.flatten().tolist() == [1.0, 0.0, 1.0, 1.0]
        assert torch.signbit(warped).flatten().tolist() == [False, False, True, False]

    def test_valid_has_no_gradient(self):
        disp = torch.tensor([0.0, 1.0, 1.0, 0.0]).view(1, 1, 1, 4).requires_grad_()
        warped, valid = FORWARD(disp, "right")
        assert warped.requires_grad and not valid.requires_grad and valid.grad_fn is None
        (through_mask,) = torch.autograd.grad((warped * valid).sum(), disp)
        (plain,) = torch.autograd.grad(FORWARD(disp, "right")[0].sum(), disp)
        assert torch.equal(through_mask, plain)

    @pytest.mark.parametrize("case", BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
    @pytest.mark.parametrize("call", [FORWARD, torch.ops.ltnet.forward_warp], ids=["wrapper", "torch_ops"])
    def test_raises_naming_the_argument_on_bad_input(self, case, call):
        _, make_args, error, message = case
        with pytest.raises(error if call is FORWARD else native_error(error), match=message):
            call(*make_args())

    @pytest.mark.parametrize("to", [None, 1, "both"])
    def test_raises_when_to_is_not_left_or_right(self, to):
        with pytest.raises(ValueError, match='forward_warp: to must be "left" or "right"'):
            FORWARD(ones(1, 1, 3, 4), to)

    def test_raises_when_disp_is_not_a_tensor(self):
        with pytest.raises(TypeError, match="forward_warp: disp must be a tensor"):
            FORWARD([[0.0, 1.0]], "left")

    @pytest.mark.parametrize("case", BACKWARD_BAD_INPUTS, ids=[c[0] for c in BACKWARD_BAD_INPUTS])
    def test_backward_op_raises_on_gradients_that_do_not_fit(self, case):
        _, make_args, error, message = case
        with pytest.raises(native_error(error), match=message):
            torch.ops.ltnet._forward_warp_backward(*make_args())


def _winner(row: list[float], t: int, to: str, rounding: str) -> int:
    """The source column whose disparity wins target column t (largest disparity landing there)."""
    best_x, best_d = -1, -INF
    for x, d in enumerate(row):
        if not math.isfinite(d) or d < 0:
            continue
        p = x + d if to == "left" else x - d
        if (math.floor(p + 0.5) if rounding == "nearest" else math.floor(p)) == t and d > best_d:
            best_x, best_d = x, d
    return best_x
