"""Tests of ltnet.ops.geometry_target_volume (docs/operators.md, op 2)."""

from __future__ import annotations

import op_cases
import pytest
import torch
from op_cases import BFLOAT16_VS_FLOAT32, NAIVE, native_error, ones

import ltnet.ops
from ltnet.ops import reference

CASES = op_cases.GEOMETRY_TARGET_VOLUME
FORWARD = CASES.forward
SAMPLE_NAMES = CASES.sample_names
sample = CASES.sample
BAD_INPUTS = CASES.bad_inputs
BACKWARD_BAD_INPUTS = CASES.backward_bad_inputs

IMPLEMENTATIONS = [
    pytest.param(ltnet.ops.geometry_target_volume, id="native"),
    pytest.param(reference.geometry_target_volume, id="reference"),
]


def naive_geometry_target_volume(attn: torch.Tensor, target: torch.Tensor, side: str) -> torch.Tensor:
    """docs/operators.md, op 2, as loops over Python floats (tiny shapes only), in float64."""
    B, C, D, H, W = attn.shape
    A, T = attn.double().tolist(), target.double().tolist()

    def value(b, c, d, y, x):
        source = x - d if side == "left" else x + d
        return A[b][c][d][y][x] * T[b][c][y][source] if 0 <= source < W else 0.0

    rows = [
        [value(b, c, d, y, x) for x in range(W)] for b in range(B) for c in range(C) for d in range(D) for y in range(H)
    ]
    return torch.tensor(rows, dtype=torch.float64).reshape(B, C, D, H, W)


# (id, attn [d][x] with B = C = H = 1, target [x], side, expected [d][x])
LITERAL_TABLE = [
    (
        "left_shifts_target_right_with_zero_fill",
        [[1] * 4] * 3,
        [1, 2, 3, 4],
        "left",
        [[1, 2, 3, 4], [0, 1, 2, 3], [0, 0, 1, 2]],
    ),
    (
        "right_shifts_target_left_with_zero_fill",
        [[1] * 4] * 3,
        [1, 2, 3, 4],
        "right",
        [[1, 2, 3, 4], [2, 3, 4, 0], [3, 4, 0, 0]],
    ),
    (
        "attention_scales_each_bin",
        [[1, 1, 1], [2, 2, 2], [-1, 0, 0.5]],
        [4, 5, 6],
        "left",
        [[4, 5, 6], [0, 8, 10], [0, 0, 2]],
    ),
    ("attention_outside_the_image_is_ignored", [[9, 9], [9, 9]], [1, 2], "right", [[9, 18], [18, 0]]),
    ("bins_beyond_the_width_are_zero", [[1, 1]] * 4, [3, 5], "left", [[3, 5], [0, 3], [0, 0], [0, 0]]),
]


class TestGeometryTargetVolume:
    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    def test_matches_reference_on_sample_inputs(self, name, any_dtype, tol):
        args = sample(name, any_dtype)
        got = FORWARD(*args)
        assert got.shape == args[0].shape and got.dtype == any_dtype
        torch.testing.assert_close(got, reference.geometry_target_volume(*args), **tol)

    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    @pytest.mark.parametrize("impl", IMPLEMENTATIONS)
    def test_matches_naive_loops_on_sample_inputs(self, name, impl):
        args = sample(name)
        torch.testing.assert_close(impl(*args), naive_geometry_target_volume(*args), **NAIVE)

    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    def test_bfloat16_matches_float32_result(self, name):
        attn, target, side = sample(name, torch.bfloat16)
        got = FORWARD(attn, target, side)
        assert got.dtype == torch.bfloat16
        torch.testing.assert_close(got.float(), FORWARD(attn.float(), target.float(), side), **BFLOAT16_VS_FLOAT32)

    @pytest.mark.parametrize("case", LITERAL_TABLE, ids=[c[0] for c in LITERAL_TABLE])
    @pytest.mark.parametrize("impl", IMPLEMENTATIONS)
    def test_matches_literal_table(self, case, impl, any_dtype):
        _, attn, target, side, expected = case
        D, W = len(attn), len(target)
        attn = torch.tensor(attn, dtype=any_dtype).reshape(1, 1, D, 1, W)
        target = torch.tensor(target, dtype=any_dtype).reshape(1, 1, 1, W)
        # small integers and halves: exact in every dtype
        assert torch.equal(impl(attn, target, side), torch.tensor(expected, dtype=any_dtype).reshape(1, 1, D, 1, W))

    @pytest.mark.parametrize("side", ["left", "right"])
    def test_zero_fill_ignores_nonfinite_attention_outside_the_image(self, side):
        # out-of-image entries are 0 by definition, not attn * 0 (which would be NaN for inf/NaN attention)
        attn = torch.full((1, 1, 3, 1, 3), float("nan"))
        target = torch.ones(1, 1, 1, 3)
        out = FORWARD(attn, target, side)
        inside = (
            (torch.arange(3).view(1, 3) >= torch.arange(3).view(3, 1))
            if side == "left"
            else (torch.arange(3).view(1, 3) + torch.arange(3).view(3, 1) < 3)
        )
        assert out[0, 0, :, 0][~inside].eq(0).all() and out[0, 0, :, 0][inside].isnan().all()

    def test_matches_reference_on_expanded_zero_stride_input(self, dtype, tol):
        generator = torch.Generator().manual_seed(3)
        attn = torch.randn(2, 3, 1, 2, 6, generator=generator, dtype=dtype).expand(2, 3, 4, 2, 6)
        target = torch.randn(1, 3, 2, 6, generator=generator, dtype=dtype).expand(2, 3, 2, 6)
        expected = reference.geometry_target_volume(attn, target, "left")
        torch.testing.assert_close(FORWARD(attn, target, "left"), expected, **tol)

    def test_returns_empty_volume_and_gradients_for_empty_batch(self, any_dtype):
        attn, target, side = sample("empty_batch", any_dtype, requires_grad=True)
        out = FORWARD(attn, target, side)
        assert out.shape == attn.shape
        out.sum().backward()
        assert attn.grad.shape == attn.shape and target.grad.shape == target.shape

    @pytest.mark.parametrize("impl", IMPLEMENTATIONS)
    def test_returns_an_empty_volume_and_zero_target_gradient_for_no_bins(self, impl):
        attn = torch.zeros(2, 3, 0, 2, 4, requires_grad=True)
        target = torch.randn(2, 3, 2, 4, requires_grad=True)
        out = impl(attn, target, "right")
        assert out.shape == (2, 3, 0, 2, 4)
        (grad_target,) = torch.autograd.grad(out.sum(), target)
        assert torch.equal(grad_target, torch.zeros_like(target))

    def test_output_is_contiguous(self):
        assert FORWARD(*sample("channels_last", torch.float32)).is_contiguous()

    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    def test_gradcheck_on_sample_inputs(self, name):
        assert torch.autograd.gradcheck(FORWARD, sample(name, requires_grad=True))

    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    def test_gradients_match_reference_on_sample_inputs(self, name, any_dtype, tol):
        attn, target, side = sample(name, any_dtype, requires_grad=True)
        grad = torch.randn(attn.shape, generator=torch.Generator().manual_seed(4)).to(any_dtype)
        got = torch.autograd.grad(FORWARD(attn, target, side), (attn, target), grad)
        expected = torch.autograd.grad(reference.geometry_target_volume(attn, target, side), (attn, target), grad)
        for g, e in zip(got, expected):
            torch.testing.assert_close(g, e, **tol)

    @pytest.mark.parametrize("case", BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
    @pytest.mark.parametrize("call", [FORWARD, torch.ops.ltnet.geometry_target_volume], ids=["wrapper", "torch_ops"])
    def test_raises_naming_the_argument_on_bad_input(self, case, call):
        _, make_args, error, message = case
        with pytest.raises(error if call is FORWARD else native_error(error), match=message):
            call(*make_args())

    @pytest.mark.parametrize("side", [None, 0, "left "])
    def test_raises_when_side_is_not_left_or_right(self, side):
        with pytest.raises(ValueError, match='geometry_target_volume: side must be "left" or "right"'):
            FORWARD(ones(1, 3, 4, 2, 6), ones(1, 3, 2, 6), side)

    @pytest.mark.parametrize("case", BACKWARD_BAD_INPUTS, ids=[c[0] for c in BACKWARD_BAD_INPUTS])
    def test_backward_op_raises_on_gradients_that_do_not_fit(self, case):
        _, make_args, error, message = case
        with pytest.raises(native_error(error), match=message):
            torch.ops.ltnet._geometry_target_volume_backward(*make_args())
