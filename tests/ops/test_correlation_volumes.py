"""Tests of ltnet.ops.correlation_volumes (docs/operators.md, op 1)."""

from __future__ import annotations

import math

import op_cases
import pytest
import torch
from op_cases import BFLOAT16_VS_FLOAT32, NAIVE, native_error, ones

import ltnet.ops
from ltnet.ops import reference

CASES = op_cases.CORRELATION_VOLUMES
FORWARD = CASES.forward
SAMPLE_NAMES = CASES.sample_names
sample = CASES.sample
BAD_INPUTS = CASES.bad_inputs
BACKWARD_BAD_INPUTS = CASES.backward_bad_inputs
# Written down from docs/operators.md, not imported from the code under test:
# n(v) = v / (||v||_2 + 1e-5).
NORM_EPS = 1e-5
ZERO_FEATURE_GRAD_RTOL = 1e-5

IMPLEMENTATIONS = [
    pytest.param(ltnet.ops.correlation_volumes, id="native"),
    pytest.param(reference.correlation_volumes, id="reference"),
]


def naive_correlation_volumes(feat_left: torch.Tensor, feat_right: torch.Tensor, max_disp: int):
    """docs/operators.md, op 1, as loops over Python floats (tiny shapes only), in float64."""
    B, C, H, W = feat_left.shape
    L, R = feat_left.double().tolist(), feat_right.double().tolist()

    def unit(f, b, y, x):
        v = [f[b][c][y][x] for c in range(C)]
        norm = math.sqrt(sum(a * a for a in v))
        return [a / (norm + NORM_EPS) for a in v]

    def c(b, d, y, x):
        return sum(l * r for l, r in zip(unit(L, b, y, x), unit(R, b, y, x - d))) / C

    D = max_disp
    left = [[c(b, d, y, x) if x >= d else 0.0 for x in range(W)] for b in range(B) for d in range(D) for y in range(H)]
    right = [
        [c(b, d, y, x + d) if x + d < W else 0.0 for x in range(W)]
        for b in range(B)
        for d in range(D)
        for y in range(H)
    ]
    shape = (B, 1, D, H, W)
    return (
        torch.tensor(left, dtype=torch.float64).reshape(shape),
        torch.tensor(right, dtype=torch.float64).reshape(shape),
    )


def _pixels(vectors: list[list[float]], dtype) -> torch.Tensor:
    """One row of feature vectors [x][c] -> (1, C, 1, W)."""
    return torch.tensor(vectors, dtype=dtype).t().reshape(1, len(vectors[0]), 1, len(vectors))


# s = |n(e)|^2 for a unit vector e: n(e) = e / (1 + 1e-5).
S = 1.0 / (1.0 + NORM_EPS) ** 2
# (id, left vectors [x][c], right vectors [x][c], max_disp, corr_left [d][x], corr_right [d][x])
LITERAL_TABLE = [
    ("identical_unit_features_give_1_over_C", [[1, 0, 0, 0]], [[1, 0, 0, 0]], 1, [[S / 4]], [[S / 4]]),
    ("opposite_features_give_minus_1_over_C", [[0, 1]], [[0, -1]], 1, [[-S / 2]], [[-S / 2]]),
    ("orthogonal_features_give_0", [[1, 0]], [[0, 1]], 1, [[0.0]], [[0.0]]),
    ("zero_features_give_0", [[0, 0]], [[3, 4]], 1, [[0.0]], [[0.0]]),
    (
        "scale_is_normalised_away",
        [[3, 4]],
        [[6, 8]],
        1,
        [[25 / ((5 + NORM_EPS) * (10 + NORM_EPS))]],
        [[25 / ((5 + NORM_EPS) * (10 + NORM_EPS))]],
    ),
    # left e0 e1 e0, right e0 e0 e1: d=1 matches left x=2 with right x=1
    (
        "shift_of_one_column",
        [[1, 0], [0, 1], [1, 0]],
        [[1, 0], [1, 0], [0, 1]],
        2,
        [[S / 2, 0, 0], [0, 0, S / 2]],
        [[S / 2, 0, 0], [0, S / 2, 0]],
    ),
    # every pixel equal: c = S / 2 wherever the shifted pixel exists, 0 outside the image
    (
        "zero_outside_the_image",
        [[1, 0]] * 3,
        [[1, 0]] * 3,
        3,
        [[S / 2] * 3, [0, S / 2, S / 2], [0, 0, S / 2]],
        [[S / 2] * 3, [S / 2, S / 2, 0], [S / 2, 0, 0]],
    ),
]


class TestCorrelationVolumes:
    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    def test_matches_reference_on_sample_inputs(self, name, any_dtype, tol):
        args = sample(name, any_dtype)
        got = FORWARD(*args)
        expected = reference.correlation_volumes(*args)
        for g, e in zip(got, expected):
            assert g.shape == e.shape and g.dtype == any_dtype
            torch.testing.assert_close(g, e, **tol)

    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    @pytest.mark.parametrize("impl", IMPLEMENTATIONS)
    def test_matches_naive_loops_on_sample_inputs(self, name, impl):
        args = sample(name)
        for got, expected in zip(impl(*args), naive_correlation_volumes(*args)):
            torch.testing.assert_close(got, expected, **NAIVE)

    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    def test_bfloat16_matches_float32_result(self, name):
        args = sample(name, torch.bfloat16)
        as_float32 = [a.float() if isinstance(a, torch.Tensor) else a for a in args]
        for got, expected in zip(FORWARD(*args), FORWARD(*as_float32)):
            assert got.dtype == torch.bfloat16
            torch.testing.assert_close(got.float(), expected, **BFLOAT16_VS_FLOAT32)

    @pytest.mark.parametrize("case", LITERAL_TABLE, ids=[c[0] for c in LITERAL_TABLE])
    @pytest.mark.parametrize("impl", IMPLEMENTATIONS)
    def test_matches_literal_table(self, case, impl, dtype, tol):
        _, left, right, max_disp, corr_left, corr_right = case
        got_left, got_right = impl(_pixels(left, dtype), _pixels(right, dtype), max_disp)
        shape = (1, 1, max_disp, 1, len(left))
        torch.testing.assert_close(got_left, torch.tensor(corr_left, dtype=dtype).reshape(shape), **tol)
        torch.testing.assert_close(got_right, torch.tensor(corr_right, dtype=dtype).reshape(shape), **tol)

    def test_corr_right_holds_the_numbers_of_corr_left_seen_from_the_right(self, any_dtype):
        left, right, max_disp = sample("random", any_dtype)
        corr_left, corr_right = FORWARD(left, right, max_disp)
        W = left.shape[-1]
        for d in range(max_disp):
            assert torch.equal(corr_right[:, :, d, :, : W - d], corr_left[:, :, d, :, d:])
            assert not corr_left[:, :, d, :, :d].any() and not corr_right[:, :, d, :, W - d :].any()

    def test_matches_reference_on_expanded_zero_stride_input(self, dtype, tol):
        generator = torch.Generator().manual_seed(3)
        left = torch.randn(1, 4, 1, 6, generator=generator, dtype=dtype).expand(2, 4, 3, 6)
        right = torch.randn(2, 4, 3, 1, generator=generator, dtype=dtype).expand(2, 4, 3, 6)
        for got, expected in zip(FORWARD(left, right, 4), reference.correlation_volumes(left, right, 4)):
            torch.testing.assert_close(got, expected, **tol)

    def test_returns_empty_volumes_and_gradients_for_empty_batch(self, any_dtype):
        left, right, max_disp = sample("empty_batch", any_dtype, requires_grad=True)
        corr_left, corr_right = FORWARD(left, right, max_disp)
        assert corr_left.shape == corr_right.shape == (0, 1, max_disp, 3, 6)
        (corr_left.sum() + corr_right.sum()).backward()
        assert left.grad.shape == left.shape and right.grad.shape == right.shape

    def test_no_channels_gives_nan_inside_and_zero_outside_the_image(self):
        left, right = torch.zeros(1, 0, 2, 4), torch.zeros(1, 0, 2, 4)
        d, x = torch.arange(3).view(3, 1, 1), torch.arange(4)
        inside = {"left": (x >= d).expand(3, 2, 4), "right": (x + d < 4).expand(3, 2, 4)}
        for impl in (reference.correlation_volumes, FORWARD):
            for volume, side in zip(impl(left, right, 3), ("left", "right")):
                assert volume[0, 0][inside[side]].isnan().all()  # mean over no channels: 0 / 0
                assert volume[0, 0][~inside[side]].eq(0).all(), f"{impl.__module__} {side}"

    def test_outputs_are_contiguous(self):
        corr_left, corr_right = FORWARD(*sample("channels_last", torch.float32))
        assert corr_left.is_contiguous() and corr_right.is_contiguous()

    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    def test_gradcheck_on_sample_inputs(self, name):
        assert torch.autograd.gradcheck(FORWARD, sample(name, requires_grad=True))

    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    def test_gradients_match_reference_on_sample_inputs(self, name, any_dtype, tol):
        left, right, max_disp = sample(name, any_dtype, requires_grad=True)
        generator = torch.Generator().manual_seed(4)
        shape = (left.shape[0], 1, max_disp) + tuple(left.shape[2:])
        grads = [torch.randn(shape, generator=generator).to(any_dtype) for _ in range(2)]
        got = torch.autograd.grad(FORWARD(left, right, max_disp), (left, right), grads)
        expected = torch.autograd.grad(reference.correlation_volumes(left, right, max_disp), (left, right), grads)
        for g, e in zip(got, expected):
            torch.testing.assert_close(g, e, **tol)

    @pytest.mark.parametrize("used", [0, 1], ids=["only_corr_left", "only_corr_right"])
    def test_gradients_match_reference_when_one_volume_is_unused(self, used, dtype, tol):
        left, right, max_disp = sample("random", dtype, requires_grad=True)
        got = torch.autograd.grad(FORWARD(left, right, max_disp)[used].sum(), (left, right))
        expected = torch.autograd.grad(reference.correlation_volumes(left, right, max_disp)[used].sum(), (left, right))
        for g, e in zip(got, expected):
            torch.testing.assert_close(g, e, **tol)

    def test_gradient_at_a_zero_feature_matches_reference(self, dtype, tol):
        left, right, max_disp = sample("random", dtype)
        left, right = left.clone(), right.clone()
        left[0, :, 1, 2] = 0
        right[1, :, 0, 3] = 0
        left.requires_grad_(), right.requires_grad_()
        got = torch.autograd.grad(sum(o.sum() for o in FORWARD(left, right, max_disp)), (left, right))
        expected = torch.autograd.grad(
            sum(o.sum() for o in reference.correlation_volumes(left, right, max_disp)), (left, right)
        )
        # there the gradient is a sum of terms scaled by 1 / eps = 1e5, so float32's summation
        # order shows in the 6th digit
        rtol = max(tol["rtol"], ZERO_FEATURE_GRAD_RTOL)
        for g, e in zip(got, expected):
            assert torch.isfinite(g).all()
            torch.testing.assert_close(g, e, rtol=rtol, atol=tol["atol"])

    @pytest.mark.parametrize("case", BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
    @pytest.mark.parametrize("call", [FORWARD, torch.ops.ltnet.correlation_volumes], ids=["wrapper", "torch_ops"])
    def test_raises_naming_the_argument_on_bad_input(self, case, call):
        _, make_args, error, message = case
        with pytest.raises(error if call is FORWARD else native_error(error), match=message):
            call(*make_args())

    @pytest.mark.parametrize("max_disp", [2.0, "2", None, True])
    def test_raises_when_max_disp_is_not_an_int(self, max_disp):
        with pytest.raises(TypeError, match="correlation_volumes: max_disp must be an int"):
            FORWARD(ones(1, 4, 3, 8), ones(1, 4, 3, 8), max_disp)

    def test_raises_when_a_feature_is_not_a_tensor(self):
        with pytest.raises(TypeError, match="correlation_volumes: feat_right must be a tensor"):
            FORWARD(ones(1, 4, 3, 8), [[1.0]], 2)

    @pytest.mark.parametrize("case", BACKWARD_BAD_INPUTS, ids=[c[0] for c in BACKWARD_BAD_INPUTS])
    def test_backward_op_raises_on_gradients_that_do_not_fit(self, case):
        _, make_args, error, message = case
        with pytest.raises(native_error(error), match=message):
            torch.ops.ltnet._correlation_volumes_backward(*make_args())
