"""Tests of ltnet.ops.topk_soft_argmin (docs/operators.md, op 3)."""

from __future__ import annotations

import math

import op_cases
import pytest
import torch
from op_cases import BFLOAT16_VS_FLOAT32, NAIVE, native_error, ones

import ltnet.ops
from ltnet.ops import reference

CASES = op_cases.TOPK_SOFT_ARGMIN
FORWARD = CASES.forward
SAMPLE_NAMES = CASES.sample_names
sample = CASES.sample
BAD_INPUTS = CASES.bad_inputs
BACKWARD_BAD_INPUTS = CASES.backward_bad_inputs

IMPLEMENTATIONS = [
    pytest.param(ltnet.ops.topk_soft_argmin, id="native"),
    pytest.param(reference.topk_soft_argmin, id="reference"),
]


def _selected(values: list[float], k: int) -> list[int]:
    """Indices of the k largest values, ties broken by the lower index."""
    return sorted(range(len(values)), key=lambda i: (-values[i], i))[:k]


def naive_topk_soft_argmin(cost: torch.Tensor, k: int) -> torch.Tensor:
    """docs/operators.md, op 3, as loops over Python floats (tiny shapes, finite costs), in float64."""
    B, D, H, W = cost.shape
    values = cost.double().tolist()
    out = []
    for b in range(B):
        for y in range(H):
            for x in range(W):
                column = [values[b][d][y][x] for d in range(D)]
                picked = _selected(column, k)
                top = max(column[i] for i in picked)
                weights = [math.exp(column[i] - top) for i in picked]
                out.append(sum(w * i for w, i in zip(weights, picked)) / sum(weights))
    return torch.tensor(out, dtype=torch.float64).reshape(B, 1, H, W)


def expected_gradient(cost: torch.Tensor, k: int, grad_out: torch.Tensor) -> torch.Tensor:
    """d out / d cost[i_j] = p_j (i_j - out) at the k selected bins, 0 elsewhere (docs/operators.md)."""
    values, index = cost.detach().sort(dim=1, descending=True, stable=True)
    values, index = values[:, :k], index[:, :k]
    probs = torch.softmax(values, dim=1)
    out = (probs * index.to(cost.dtype)).sum(1, keepdim=True)
    return torch.zeros_like(cost).scatter(1, index, grad_out * probs * (index.to(cost.dtype) - out))


# (id, costs of one pixel [d], k, expected disparity in bins)
LITERAL_TABLE = [
    ("ties_pick_the_lower_index", [0, 3, 3, 1], 2, 1.5),
    ("a_tie_at_the_kth_place_keeps_the_lower_index", [3, 1, 1, 0], 2, 1 / (1 + math.e**2)),
    ("a_three_way_tie_keeps_the_first_two", [0, 5, 5, 5], 2, 1.5),
    ("k1_is_the_argmax", [1, 4, 2], 1, 1.0),
    ("k1_with_ties_is_the_first_maximum", [2, 2, 2], 1, 0.0),
    ("k_equals_d_is_the_full_soft_argmax", [0, 0, 0, 0], 4, 1.5),
    ("softmax_weights_the_bins", [0, math.log(3)], 2, 0.75),
    ("bins_are_weighted_by_index_not_rank", [1, 0, 2, 0.5], 2, 2 * math.e / (1 + math.e)),
    ("a_single_bin_is_disparity_0", [7], 1, 0.0),
    ("large_costs_do_not_overflow", [1000, 999], 2, 1 / (1 + math.e)),
    ("negative_infinity_gets_weight_0", [5, float("-inf"), float("-inf")], 2, 0.0),
]


class TestTopkSoftArgmin:
    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    def test_matches_reference_on_sample_inputs(self, name, any_dtype, tol):
        cost, k = sample(name, any_dtype)
        got = FORWARD(cost, k)
        B, _, H, W = cost.shape
        assert got.shape == (B, 1, H, W) and got.dtype == any_dtype
        torch.testing.assert_close(got, reference.topk_soft_argmin(cost, k), **tol)

    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    @pytest.mark.parametrize("impl", IMPLEMENTATIONS)
    def test_matches_naive_loops_on_sample_inputs(self, name, impl):
        cost, k = sample(name)
        torch.testing.assert_close(impl(cost, k), naive_topk_soft_argmin(cost, k), **NAIVE)

    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    def test_bfloat16_matches_float32_result(self, name):
        cost, k = sample(name, torch.bfloat16)
        got = FORWARD(cost, k)
        assert got.dtype == torch.bfloat16
        torch.testing.assert_close(got.float(), FORWARD(cost.float(), k), **BFLOAT16_VS_FLOAT32)

    @pytest.mark.parametrize("case", LITERAL_TABLE, ids=[c[0] for c in LITERAL_TABLE])
    @pytest.mark.parametrize("impl", IMPLEMENTATIONS)
    def test_matches_literal_table(self, case, impl, dtype, tol):
        _, costs, k, expected = case
        cost = torch.tensor(costs, dtype=dtype).view(1, len(costs), 1, 1)
        torch.testing.assert_close(impl(cost, k), torch.full((1, 1, 1, 1), expected, dtype=dtype), **tol)

    def test_default_k_is_2(self):
        cost = torch.tensor([0.0, 3.0, 3.0, 1.0]).view(1, 4, 1, 1)
        assert FORWARD(cost).item() == 1.5

    def test_pixels_are_independent(self, dtype):
        cost, k = sample("random_k2", dtype)
        full = FORWARD(cost, k)
        for b, y, x in [(0, 0, 0), (1, 2, 3), (0, 1, 2)]:
            one = FORWARD(cost[b : b + 1, :, y : y + 1, x : x + 1].contiguous(), k)
            assert torch.equal(one.flatten(), full[b, :, y, x])

    def test_matches_reference_where_costs_are_nan_or_infinite(self, any_dtype, tol):
        cost, k = sample("random_k2", any_dtype)
        cost = cost.clone()
        cost[0, 2, 0, 0] = float("nan")
        cost[0, :, 1, 1] = float("nan")
        cost[1, 3, 2, 2] = float("inf")
        cost[1, :, 0, 3] = float("-inf")
        cost[1, 1:, 1, 0] = float("-inf")
        got = FORWARD(cost, k)
        torch.testing.assert_close(got, reference.topk_soft_argmin(cost, k), equal_nan=True, **tol)
        # a NaN cost is never hidden: it ranks highest, so the pixel's disparity is NaN
        assert got[0, 0, 0, 0].isnan() and got[0, 0, 1, 1].isnan()
        # other pixels are unaffected
        clean = FORWARD(sample("random_k2", any_dtype)[0], k)
        assert torch.equal(got[0, 0, 2], clean[0, 0, 2])

    def test_k2_keeps_bins_exact_beyond_2_24_bins_in_float32(self):
        # float32 holds whole numbers exactly only up to 2^24: kept as floats, bin 2^24 + 1 would
        # round down to 2^24 (a wrong bin) and bin 2^24 + 3 up to 2^24 + 4 = D (out of range)
        D = 2**24 + 4
        cost = torch.zeros(1, D, 1, 1)
        cost[0, D - 1], cost[0, D - 3] = 1.0, 0.5
        cost.requires_grad_()
        out = FORWARD(cost, 2)
        p = torch.softmax(torch.tensor([1.0, 0.5], dtype=torch.float64), 0)
        assert out.item() == pytest.approx((p[0] * (D - 1) + p[1] * (D - 3)).item(), rel=1e-6)
        (grad,) = torch.autograd.grad(out, cost)
        assert grad.count_nonzero().item() == 2 and grad[0, D - 1].item() != 0 and grad[0, D - 3].item() != 0

    def test_returns_empty_output_and_gradient_for_empty_batch(self, any_dtype):
        cost, k = sample("empty_batch", any_dtype, requires_grad=True)
        out = FORWARD(cost, k)
        assert out.shape == (0, 1, 3, 4)
        out.sum().backward()
        assert cost.grad.shape == cost.shape

    def test_output_is_contiguous(self):
        assert FORWARD(*sample("channels_last", torch.float32)).is_contiguous()

    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    def test_gradcheck_on_sample_inputs(self, name):
        assert torch.autograd.gradcheck(FORWARD, sample(name, requires_grad=True))

    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    def test_gradients_match_reference_on_sample_inputs(self, name, any_dtype, tol):
        cost, k = sample(name, any_dtype, requires_grad=True)
        B, _, H, W = cost.shape
        grad = torch.randn((B, 1, H, W), generator=torch.Generator().manual_seed(4)).to(any_dtype)
        (got,) = torch.autograd.grad(FORWARD(cost, k), cost, grad)
        (expected,) = torch.autograd.grad(reference.topk_soft_argmin(cost, k), cost, grad)
        torch.testing.assert_close(got, expected, **tol)

    @pytest.mark.parametrize("name", SAMPLE_NAMES)
    def test_gradient_is_p_times_index_minus_output_at_the_k_selected_bins(self, name, dtype, tol):
        cost, k = sample(name, dtype, requires_grad=True)
        B, _, H, W = cost.shape
        grad = torch.randn((B, 1, H, W), generator=torch.Generator().manual_seed(5)).to(dtype)
        (got,) = torch.autograd.grad(FORWARD(cost, k), cost, grad)
        torch.testing.assert_close(got, expected_gradient(cost, k, grad), **tol)
        assert (got != 0).sum(1).le(k).all()

    def test_gradient_rule_on_a_literal_pixel(self, dtype, tol):
        # picks bin 1 (p = 3/4) and bin 0 (p = 1/4): out = 0.75; bin 2 gets nothing
        cost = torch.tensor([0.0, math.log(3), -1.0], dtype=dtype).view(1, 3, 1, 1).requires_grad_()
        out = FORWARD(cost, 2)
        (grad,) = torch.autograd.grad(out, cost)
        expected = torch.tensor([0.25 * (0 - 0.75), 0.75 * (1 - 0.75), 0.0], dtype=dtype).view(1, 3, 1, 1)
        torch.testing.assert_close(grad, expected, **tol)
        assert grad[0, 2].item() == 0.0

    @pytest.mark.parametrize("case", BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
    @pytest.mark.parametrize("call", [FORWARD, torch.ops.ltnet.topk_soft_argmin], ids=["wrapper", "torch_ops"])
    def test_raises_naming_the_argument_on_bad_input(self, case, call):
        _, make_args, error, message = case
        with pytest.raises(error if call is FORWARD else native_error(error), match=message):
            call(*make_args())

    @pytest.mark.parametrize("k", [2.0, "2", None, True])
    def test_raises_when_k_is_not_an_int(self, k):
        with pytest.raises(TypeError, match="topk_soft_argmin: k must be an int"):
            FORWARD(ones(1, 6, 3, 4), k)

    def test_raises_when_cost_is_not_a_tensor(self):
        with pytest.raises(TypeError, match="topk_soft_argmin: cost must be a tensor"):
            FORWARD([[1.0, 2.0]], 1)

    @pytest.mark.parametrize("case", BACKWARD_BAD_INPUTS, ids=[c[0] for c in BACKWARD_BAD_INPUTS])
    def test_backward_op_raises_on_gradients_that_do_not_fit(self, case):
        _, make_args, error, message = case
        with pytest.raises(native_error(error), match=message):
            torch.ops.ltnet._topk_soft_argmin_backward(*make_args())
