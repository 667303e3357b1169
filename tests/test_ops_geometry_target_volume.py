"""Tests of ltnet.ops.geometry_target_volume (DESIGN.md section 2, op 2)."""

from __future__ import annotations

import re

import pytest
import torch

import ltnet.ops
from ltnet.ops import reference

OP = "geometry_target_volume"
FORWARD = ltnet.ops.geometry_target_volume

IMPLEMENTATIONS = [
    pytest.param(ltnet.ops.geometry_target_volume, id="native"),
    pytest.param(reference.geometry_target_volume, id="reference"),
]


def sample_inputs(dtype: torch.dtype = torch.float64, requires_grad: bool = False) -> list[tuple[str, tuple]]:
    """(name, (attn, target, side)) cases shared by correctness, gradient and opcheck tests."""
    generator = torch.Generator().manual_seed(0)

    def randn(*shape: int) -> torch.Tensor:
        return torch.randn(shape, generator=generator, dtype=torch.float64).to(dtype)

    samples = [
        ("random_left", (randn(2, 2, 3, 2, 5), randn(2, 2, 2, 5), "left")),
        ("random_right", (randn(2, 2, 3, 2, 5), randn(2, 2, 2, 5), "right")),
        ("max_disp_equals_width_left", (randn(1, 2, 5, 2, 5), randn(1, 2, 2, 5), "left")),
        ("max_disp_equals_width_right", (randn(1, 2, 5, 2, 5), randn(1, 2, 2, 5), "right")),
        ("more_bins_than_width_left", (randn(1, 2, 5, 2, 3), randn(1, 2, 2, 3), "left")),
        ("more_bins_than_width_right", (randn(1, 2, 5, 2, 3), randn(1, 2, 2, 3), "right")),
        ("width_1", (randn(1, 2, 1, 3, 1), randn(1, 2, 3, 1), "right")),
        # attn from a permuted (B, C, H, W, D) block, target transposed
        ("noncontiguous", (randn(2, 2, 2, 5, 3).permute(0, 1, 4, 2, 3), randn(2, 2, 5, 2).transpose(2, 3), "left")),
        (
            "channels_last",
            (
                randn(2, 2, 3, 2, 5).to(memory_format=torch.channels_last_3d),
                randn(2, 2, 2, 5).to(memory_format=torch.channels_last),
                "right",
            ),
        ),
        ("empty_batch", (randn(0, 3, 4, 2, 6), randn(0, 3, 2, 6), "left")),
    ]
    return [(name, tuple(_leaf(a, requires_grad) for a in args)) for name, args in samples]


def _leaf(value, requires_grad: bool):
    return value.requires_grad_(requires_grad) if isinstance(value, torch.Tensor) else value


SAMPLE_NAMES = [name for name, _ in sample_inputs()]


def sample(name: str, dtype: torch.dtype = torch.float64, requires_grad: bool = False) -> tuple:
    return dict(sample_inputs(dtype, requires_grad))[name]


def backward_sample_inputs(dtype: torch.dtype = torch.float64) -> list[tuple[str, tuple]]:
    """(name, args of torch.ops.ltnet._geometry_target_volume_backward) for every sample input."""
    generator = torch.Generator().manual_seed(1)
    cases = []
    for name, (attn, target, side) in sample_inputs(dtype):
        grad_out = torch.randn(attn.shape, generator=generator, dtype=torch.float64).to(dtype)
        cases.append((name, (grad_out, attn, target, side)))
    return cases


def thread_inputs() -> tuple:
    """Inputs big enough that at::parallel_for splits them over two threads."""
    generator = torch.Generator().manual_seed(2)
    attn = torch.randn(2, 8, 8, 16, 32, generator=generator)
    target = torch.randn(2, 8, 16, 32, generator=generator)
    return attn.requires_grad_(), target.requires_grad_(), "right"


def _ones(*shape: int, dtype=torch.float32) -> torch.Tensor:
    return torch.ones(shape, dtype=dtype)


TARGET_MISMATCH = re.escape(
    "geometry_target_volume: target must be (B, C, H, W) = (1, 3, 2, 6) to match attn (1, 3, 4, 2, 6), got"
)
# (id, make_args, exception, message): one wrong argument each; wrapper and C++ kernel both raise it.
BAD_INPUTS = [
    ("attn_rank_4", lambda: (_ones(1, 3, 2, 6), _ones(1, 3, 2, 6), "left"), ValueError,
     re.escape("geometry_target_volume: attn must be (B, C, D, H, W), got (1, 3, 2, 6)")),
    ("target_rank_5", lambda: (_ones(1, 3, 4, 2, 6), _ones(1, 3, 4, 2, 6), "left"), ValueError,
     re.escape("geometry_target_volume: target must be (B, C, H, W), got (1, 3, 4, 2, 6)")),
    ("mismatched_batch", lambda: (_ones(1, 3, 4, 2, 6), _ones(2, 3, 2, 6), "left"), ValueError,
     TARGET_MISMATCH + re.escape(" (2, 3, 2, 6)")),
    ("mismatched_channels", lambda: (_ones(1, 3, 4, 2, 6), _ones(1, 4, 2, 6), "left"), ValueError,
     TARGET_MISMATCH + re.escape(" (1, 4, 2, 6)")),
    ("mismatched_height", lambda: (_ones(1, 3, 4, 2, 6), _ones(1, 3, 3, 6), "right"), ValueError,
     TARGET_MISMATCH + re.escape(" (1, 3, 3, 6)")),
    ("mismatched_width", lambda: (_ones(1, 3, 4, 2, 6), _ones(1, 3, 2, 5), "right"), ValueError,
     TARGET_MISMATCH + re.escape(" (1, 3, 2, 5)")),
    ("mismatched_dtype", lambda: (_ones(1, 3, 4, 2, 6), _ones(1, 3, 2, 6, dtype=torch.bfloat16), "left"), TypeError,
     r"geometry_target_volume: target must have the dtype of attn \((torch\.float32|Float)\)"),
    ("mismatched_device", lambda: (_ones(1, 3, 4, 2, 6), torch.ones(1, 3, 2, 6, device="meta"), "left"), ValueError,
     re.escape("geometry_target_volume: target must be on the device of attn (cpu), got meta")),
    ("integer_dtype", lambda: (torch.ones(1, 3, 4, 2, 6, dtype=torch.int32), torch.ones(1, 3, 2, 6, dtype=torch.int32),
                               "left"), TypeError,
     "geometry_target_volume: attn must be float32, float64 or bfloat16, got"),
    ("unknown_side", lambda: (_ones(1, 3, 4, 2, 6), _ones(1, 3, 2, 6), "up"), ValueError,
     re.escape('geometry_target_volume: side must be "left" or "right", got "up"')),
    ("side_is_case_sensitive", lambda: (_ones(1, 3, 4, 2, 6), _ones(1, 3, 2, 6), "Left"), ValueError,
     re.escape('geometry_target_volume: side must be "left" or "right", got "Left"')),
    ("empty_side", lambda: (_ones(1, 3, 4, 2, 6), _ones(1, 3, 2, 6), ""), ValueError,
     re.escape('geometry_target_volume: side must be "left" or "right", got ""')),
]

BACKWARD_BAD_INPUTS = [
    ("grad_out_wrong_shape", lambda: (_ones(1, 3, 3, 2, 6), _ones(1, 3, 4, 2, 6), _ones(1, 3, 2, 6), "left"),
     ValueError, re.escape("_geometry_target_volume_backward: grad_out must be (1, 3, 4, 2, 6), got (1, 3, 3, 2, 6)")),
    ("grad_out_rank_4", lambda: (_ones(1, 3, 2, 6), _ones(1, 3, 4, 2, 6), _ones(1, 3, 2, 6), "right"),
     ValueError, re.escape("_geometry_target_volume_backward: grad_out must be (1, 3, 4, 2, 6), got (1, 3, 2, 6)")),
    ("unknown_side", lambda: (_ones(1, 3, 4, 2, 6), _ones(1, 3, 4, 2, 6), _ones(1, 3, 2, 6), "up"),
     ValueError, re.escape('geometry_target_volume: side must be "left" or "right", got "up"')),
]


def naive_geometry_target_volume(attn: torch.Tensor, target: torch.Tensor, side: str) -> torch.Tensor:
    """DESIGN.md section 2, op 2, as loops over Python floats (tiny shapes only), in float64."""
    B, C, D, H, W = attn.shape
    A, T = attn.double().tolist(), target.double().tolist()

    def value(b, c, d, y, x):
        source = x - d if side == "left" else x + d
        return A[b][c][d][y][x] * T[b][c][y][source] if 0 <= source < W else 0.0

    rows = [[value(b, c, d, y, x) for x in range(W)]
            for b in range(B) for c in range(C) for d in range(D) for y in range(H)]
    return torch.tensor(rows, dtype=torch.float64).reshape(B, C, D, H, W)


# (id, attn [d][x] with B = C = H = 1, target [x], side, expected [d][x])
LITERAL_TABLE = [
    ("left_shifts_target_right_with_zero_fill", [[1] * 4] * 3, [1, 2, 3, 4], "left",
     [[1, 2, 3, 4], [0, 1, 2, 3], [0, 0, 1, 2]]),
    ("right_shifts_target_left_with_zero_fill", [[1] * 4] * 3, [1, 2, 3, 4], "right",
     [[1, 2, 3, 4], [2, 3, 4, 0], [3, 4, 0, 0]]),
    ("attention_scales_each_bin", [[1, 1, 1], [2, 2, 2], [-1, 0, 0.5]], [4, 5, 6], "left",
     [[4, 5, 6], [0, 8, 10], [0, 0, 2]]),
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
        torch.testing.assert_close(impl(*args), naive_geometry_target_volume(*args), rtol=1e-12, atol=1e-12)

    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    def test_bfloat16_matches_float32_result(self, name):
        attn, target, side = sample(name, torch.bfloat16)
        got = FORWARD(attn, target, side)
        assert got.dtype == torch.bfloat16
        torch.testing.assert_close(got.float(), FORWARD(attn.float(), target.float(), side), rtol=1.6e-2, atol=1e-2)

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
        inside = (torch.arange(3).view(1, 3) >= torch.arange(3).view(3, 1)) if side == "left" else (
            torch.arange(3).view(1, 3) + torch.arange(3).view(3, 1) < 3)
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
        with pytest.raises(error, match=message):
            call(*make_args())

    @pytest.mark.parametrize("side", [None, 0, "left "])
    def test_raises_when_side_is_not_left_or_right(self, side):
        with pytest.raises(ValueError, match='geometry_target_volume: side must be "left" or "right"'):
            FORWARD(_ones(1, 3, 4, 2, 6), _ones(1, 3, 2, 6), side)

    @pytest.mark.parametrize("case", BACKWARD_BAD_INPUTS, ids=[c[0] for c in BACKWARD_BAD_INPUTS])
    def test_backward_op_raises_on_gradients_that_do_not_fit(self, case):
        _, make_args, error, message = case
        with pytest.raises(error, match=message):
            torch.ops.ltnet._geometry_target_volume_backward(*make_args())
