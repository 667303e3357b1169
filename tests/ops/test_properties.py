"""Property-based tests of the four operators: native kernel against the plain-torch reference.

Hypothesis draws the sizes (B, C, D, H, W, including 0 and 1 where legal), the layout of every
tensor (contiguous, permuted, sliced out of a NaN-filled buffer, expanded with stride 0), the dtype
(float32, float64, bfloat16) and the values (random, quantised so that ties happen, and a few
huge, tiny, denormal, signed-zero, NaN and infinite entries). The reference (ltnet.ops.reference)
is the specification: results must be NaN exactly where it gives NaN, equal to it bit for bit for
the target volume and the warp, and within float error elsewhere (one bfloat16 step for bfloat16,
which both compute in float32 and round once). Illegal arguments must raise ValueError or
TypeError naming the op and the argument from the wrapper, and the same message from
torch.ops.ltnet.* (a RuntimeError where the wrapper's is a TypeError: op_cases.native_error).

Profiles (HYPOTHESIS_PROFILE=<name>, default "ci"):
    ci    derandomized (a fixed seed per test), 30 examples per test, no deadline: what CI runs;
    dev   100 random examples per test;
    long  2,000 random examples per test, for a local soak: HYPOTHESIS_PROFILE=long pytest tests/ops/test_properties.py
"""

from __future__ import annotations

import math
import os
import re

import pytest
import torch
from hypothesis import HealthCheck, given, note, settings
from hypothesis import strategies as st
from op_cases import (
    DTYPES,
    INF,
    NAN,
    PROPERTY_GRAD_TOLERANCES,
    PROPERTY_TOLERANCES,
    detached_leaf,
    native_error,
    ones,
)

import ltnet.ops
from ltnet.ops import reference

_QUIET = [HealthCheck.too_slow, HealthCheck.data_too_large]
settings.register_profile(
    "ci",
    max_examples=30,
    derandomize=True,
    database=None,
    deadline=None,
    print_blob=True,
    suppress_health_check=_QUIET,
)
settings.register_profile("dev", max_examples=100, deadline=None, print_blob=True, suppress_health_check=_QUIET)
settings.register_profile("long", max_examples=2000, deadline=None, print_blob=True, suppress_health_check=_QUIET)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

# Entries that break naive arithmetic: overflow of a square in float32 (1e20) and in float64 (1e300),
# underflow (1e-30), denormals (1e-40 in float32, 5e-324 in float64), signed zeros, NaN and infinities.
SPECIALS = (NAN, INF, -INF, 0.0, -0.0, 1e20, -1e20, 1e30, -1e30, 3e38, 1e300, 1e-30, -1e-30, 1e-40, 5e-324)


# ---------------------------------------------------------------------------------------------
# Strategies


def _numel(shape: tuple[int, ...]) -> int:
    return math.prod(shape)


@st.composite
def values(draw, shape: tuple[int, ...], scales=(1.0, 1e-3, 1e3), specials: bool = True, low=None, high=None):
    """A float64 tensor of `shape`: normal (or uniform in [low, high)) noise times a drawn scale,
    quantised to halves of the scale half of the time (ties), with up to 4 special entries."""
    seed = draw(st.integers(0, 2**32 - 1))
    generator = torch.Generator().manual_seed(seed)
    if low is None:
        scale = draw(st.sampled_from(scales))
        base = torch.randn(shape, generator=generator, dtype=torch.float64) * scale
    else:
        scale = 1.0
        base = low + (high - low) * torch.rand(shape, generator=generator, dtype=torch.float64)
    if draw(st.booleans()):
        base = torch.round(base / scale * 2) / 2 * scale
    numel = _numel(shape)
    flat = base.view(-1)
    if specials and numel:
        for _ in range(draw(st.integers(0, min(numel, 4)))):
            flat[draw(st.integers(0, numel - 1))] = draw(st.sampled_from(SPECIALS))
    return base


@st.composite
def laid_out(draw, logical: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    """`logical` cast to dtype, with drawn strides: contiguous, permuted, sliced (with NaN between
    the elements, so a kernel that ignores strides reads NaN) or expanded from size 1 (stride 0)."""
    x = logical.to(dtype)
    kind = draw(st.sampled_from(["contiguous", "permuted", "sliced", "expanded"]))
    if kind == "permuted":
        order = draw(st.permutations(range(x.dim())))
        inverse = sorted(range(x.dim()), key=lambda i: order[i])
        x = x.permute(*order).contiguous().permute(*inverse)
    elif kind == "sliced":
        steps = [draw(st.integers(1, 3)) for _ in range(x.dim())]
        starts = [draw(st.integers(0, 1)) for _ in range(x.dim())]
        buffer = torch.full([s + n * k for n, k, s in zip(x.shape, steps, starts)], NAN, dtype=dtype)
        window = tuple(slice(s, s + n * k, k) for n, k, s in zip(x.shape, steps, starts))
        buffer[window] = x
        x = buffer[window]
    elif kind == "expanded":
        dims = draw(st.sets(st.sampled_from(range(x.dim())), min_size=1))
        for d in dims:
            if x.shape[d] > 0:
                x = x.narrow(d, 0, 1)
        x = x.expand(logical.shape)
    note(f"{kind} {tuple(x.shape)} strides {x.stride()} {dtype}")
    return x


def _assert_matches(got: torch.Tensor, expected: torch.Tensor, exact: bool = False) -> None:
    assert got.shape == expected.shape and got.dtype == expected.dtype
    # NaN exactly where the reference has NaN, infinities equal, the rest within tolerance
    assert torch.equal(torch.isnan(got), torch.isnan(expected)), "NaN in other places than the reference's"
    tolerance = {"rtol": 0.0, "atol": 0.0} if exact else PROPERTY_TOLERANCES[got.dtype]
    torch.testing.assert_close(got, expected, equal_nan=True, **tolerance)


def _assert_gradients_match(got, expected, dtype) -> None:
    for g, e in zip(got, expected):
        assert g.shape == e.shape
        scale = max(1.0, e.abs().max().item()) if e.numel() else 1.0
        tolerance = PROPERTY_GRAD_TOLERANCES[dtype]
        torch.testing.assert_close(g, e, rtol=tolerance, atol=tolerance * scale)


def _gradients(outputs, inputs, grads):
    got = torch.autograd.grad(outputs, inputs, grads, allow_unused=True)
    return [torch.zeros_like(t) if g is None else g for g, t in zip(got, inputs)]


# ---------------------------------------------------------------------------------------------
# correlation_volumes


@st.composite
def correlation_case(draw, dtypes=DTYPES, specials=True):
    B, C, H = draw(st.integers(0, 2)), draw(st.integers(0, 5)), draw(st.integers(0, 3))
    W = draw(st.integers(1, 10))
    D = draw(st.integers(1, W))
    dtype = draw(st.sampled_from(dtypes))
    scales = (1.0, 1e-3, 1e3, 1e-20, 1e20) if specials else (1.0, 1e-3, 1e3)
    left = draw(laid_out(draw(values((B, C, H, W), scales, specials)), dtype))
    right = draw(laid_out(draw(values((B, C, H, W), scales, specials)), dtype))
    return left, right, D


class TestCorrelationVolumesProperties:
    @given(correlation_case())
    def test_matches_reference(self, case):
        left, right, D = case
        got = ltnet.ops.correlation_volumes(left, right, D)
        expected = reference.correlation_volumes(left, right, D)
        for g, e in zip(got, expected):
            _assert_matches(g, e)

    @given(correlation_case())
    def test_is_zero_outside_the_image_and_the_same_numbers_from_both_views(self, case):
        left, right, D = case
        corr_left, corr_right = ltnet.ops.correlation_volumes(left, right, D)
        W = left.shape[-1]
        for d in range(D):
            assert not corr_left[:, :, d, :, :d].any() and not corr_right[:, :, d, :, W - d :].any()
            a, b = corr_right[:, :, d, :, : W - d], corr_left[:, :, d, :, d:]
            assert torch.equal(torch.isnan(a), torch.isnan(b)) and torch.equal(a.nan_to_num(), b.nan_to_num())

    @given(correlation_case(dtypes=(torch.float32, torch.float64), specials=False), st.data())
    def test_gradients_match_reference(self, case, data):
        left, right, D = case
        B, _, H, W = left.shape
        grads = [data.draw(laid_out(data.draw(values((B, 1, D, H, W), specials=False)), left.dtype)) for _ in "lr"]
        inputs = (detached_leaf(left), detached_leaf(right))
        got = _gradients(ltnet.ops.correlation_volumes(*inputs, D), inputs, grads)
        if left.dtype == torch.float64:
            expected = _gradients(reference.correlation_volumes(*inputs, D), inputs, grads)
            _assert_gradients_match(got, expected, left.dtype)
            return
        # float32: the gradient through v / (|v| + eps) is the difference of two terms of size up to
        # |g_unit| / (|v| + eps) that cancel (for C = 1 almost entirely), so float32 error is relative
        # to those terms, not to the result: compare with the reference in float64 within a few float32
        # steps of the largest term, summed over the C + D products that make each entry.
        exact = [detached_leaf(t.double()) for t in inputs]
        truth = _gradients(reference.correlation_volumes(*exact, D), exact, [g.double() for g in grads])
        C = left.shape[1]
        g_unit = sum(g.double().abs().sum(dim=2).max().item() for g in grads if g.numel()) / max(C, 1)
        for g, t, feature in zip(got, truth, exact):
            if not t.numel():
                continue
            norm = torch.linalg.vector_norm(feature.detach(), dim=1).min().item()
            term = g_unit / (norm + reference.NORM_EPS)
            torch.testing.assert_close(g.double(), t, rtol=1e-4, atol=4 * (C + D) * 2.0**-24 * term + 1e-30)

    def test_float32_correlation_of_huge_features_is_their_cosine(self):
        # |v| = 1e20 squares past float32's range: the norm is scaled by max|v| first, in kernel and reference.
        left = torch.tensor([1e20, 2e20, -1e20]).view(1, 3, 1, 1)
        right = torch.tensor([1e20, 1e20, 1e20]).view(1, 3, 1, 1)
        as_float64 = ltnet.ops.correlation_volumes(left.double(), right.double(), 1)[0].item()
        assert as_float64 == pytest.approx(2 / (3 * math.sqrt(18)))
        assert ltnet.ops.correlation_volumes(left, right, 1)[0].item() == pytest.approx(as_float64, rel=1e-5)
        assert reference.correlation_volumes(left, right, 1)[0].item() == pytest.approx(as_float64, rel=1e-5)

    @pytest.mark.parametrize("dtype", DTYPES, ids=str)
    def test_single_channel_huge_features_match_reference(self, dtype):
        # Regression: the kernel's sqrt(v * v) used to overflow here and give 0 instead of ~1/C.
        huge = 1e300 if dtype == torch.float64 else 1e20
        left = torch.tensor([1.5, 2.0], dtype=torch.float64).view(1, 1, 1, 2).to(dtype)
        right = torch.tensor([huge, -huge], dtype=torch.float64).view(1, 1, 1, 2).to(dtype)
        for g, e in zip(ltnet.ops.correlation_volumes(left, right, 2), reference.correlation_volumes(left, right, 2)):
            _assert_matches(g, e)

    def test_no_channels_gives_nan_inside_and_zero_outside_the_image(self):
        # C = 0 passes the argument checks; the reference gives mean() over no channels = NaN inside
        # the image and 0 outside it, as docs/operators.md says ("Out-of-image entries are 0").
        left = torch.ones(1, 0, 2, 4)
        got = ltnet.ops.correlation_volumes(left, left, 3)
        expected = reference.correlation_volumes(left, left, 3)
        for g, e in zip(got, expected):
            _assert_matches(g, e)


# ---------------------------------------------------------------------------------------------
# geometry_target_volume


@st.composite
def target_volume_case(draw, dtypes=DTYPES, specials=True):
    B, C, D = draw(st.integers(0, 2)), draw(st.integers(0, 3)), draw(st.integers(0, 5))
    H, W = draw(st.integers(0, 3)), draw(st.integers(0, 7))
    dtype = draw(st.sampled_from(dtypes))
    attn = draw(laid_out(draw(values((B, C, D, H, W), specials=specials)), dtype))
    target = draw(laid_out(draw(values((B, C, H, W), specials=specials)), dtype))
    return attn, target, draw(st.sampled_from(["left", "right"]))


def _inside_image(D: int, W: int, side: str) -> torch.Tensor:
    """(D, 1, W) mask of the entries whose shifted target column exists."""
    d = torch.arange(D).view(D, 1, 1)
    x = torch.arange(W).view(1, 1, W)
    return x >= d if side == "left" else x + d < W


class TestGeometryTargetVolumeProperties:
    @given(target_volume_case())
    def test_matches_reference_exactly_and_is_zero_outside_the_image(self, case):
        attn, target, side = case
        got = ltnet.ops.geometry_target_volume(attn, target, side)
        # one product per entry, rounded once: bit for bit, every dtype
        _assert_matches(got, reference.geometry_target_volume(attn, target, side), exact=True)
        inside = _inside_image(attn.shape[2], attn.shape[4], side).expand(got.shape)
        assert not got[~inside].any()
        assert got.shape == attn.shape and got.is_contiguous()

    @given(target_volume_case(dtypes=(torch.float32, torch.float64), specials=False), st.data())
    def test_gradients_match_reference(self, case, data):
        attn, target, side = case
        grad = data.draw(laid_out(data.draw(values(tuple(attn.shape), specials=False)), attn.dtype))
        inputs = (detached_leaf(attn), detached_leaf(target))
        got = _gradients(ltnet.ops.geometry_target_volume(*inputs, side), inputs, grad)
        expected = _gradients(reference.geometry_target_volume(*inputs, side), inputs, grad)
        _assert_gradients_match(got, expected, attn.dtype)

    @pytest.mark.parametrize("side", ["left", "right"])
    @pytest.mark.parametrize("bad", [NAN, INF])
    def test_reference_is_zero_outside_the_image_for_nonfinite_attention(self, bad, side):
        attn, target = torch.full((1, 1, 2, 1, 3), bad), torch.ones(1, 1, 1, 3)
        expected = reference.geometry_target_volume(attn, target, side)
        inside = _inside_image(2, 3, side).expand(expected.shape)
        assert not expected[~inside].any()


# ---------------------------------------------------------------------------------------------
# topk_soft_argmin


@st.composite
def topk_case(draw, dtypes=DTYPES, specials=True):
    B, D = draw(st.integers(0, 2)), draw(st.integers(1, 8))
    H, W = draw(st.integers(0, 3)), draw(st.integers(0, 6))
    k = draw(st.integers(1, D) | st.just(min(2, D)))
    dtype = draw(st.sampled_from(dtypes))
    scales = (1.0, 1e-3, 1e3, 1e30) if specials else (1.0, 1e-3, 1e3)
    cost = draw(laid_out(draw(values((B, D, H, W), scales, specials)), dtype))
    return cost, k


class TestTopkSoftArgminProperties:
    @given(topk_case())
    def test_matches_reference(self, case):
        cost, k = case
        _assert_matches(ltnet.ops.topk_soft_argmin(cost, k), reference.topk_soft_argmin(cost, k))

    def test_reference_picks_each_bin_once_when_a_cost_is_minus_infinity(self):
        # k = 3 of (1.5, -inf, -2): the contract picks bins 0, 2, 1 (values 1.5, -2, -inf), so the
        # output is 2 p(-2) with p = softmax(1.5, -2, -inf). Regression: masking picked bins with -inf
        # alone let the third pass pick bin 0 again.
        cost = torch.tensor([1.5, -INF, -2.0], dtype=torch.float64).view(1, 3, 1, 1)
        p = torch.softmax(torch.tensor([1.5, -2.0, -INF], dtype=torch.float64), 0)
        expected = 2 * p[1].item()
        assert ltnet.ops.topk_soft_argmin(cost, 3).item() == pytest.approx(expected, rel=1e-12)
        assert reference.topk_soft_argmin(cost, 3).item() == pytest.approx(expected, rel=1e-12)

    @given(topk_case(dtypes=(torch.float32, torch.float64), specials=False), st.data())
    def test_gradients_match_reference(self, case, data):
        cost, k = case
        B, _, H, W = cost.shape
        grad = data.draw(laid_out(data.draw(values((B, 1, H, W), specials=False)), cost.dtype))
        inputs = (detached_leaf(cost),)
        got = _gradients(ltnet.ops.topk_soft_argmin(*inputs, k), inputs, grad)
        expected = _gradients(reference.topk_soft_argmin(*inputs, k), inputs, grad)
        _assert_gradients_match(got, expected, cost.dtype)


# ---------------------------------------------------------------------------------------------
# forward_warp

DISPARITY_SPECIALS = (NAN, INF, -INF, -0.0, 0.5, 1.5, -0.5, 1e30, -1e30, 3e38, 1e-40, 5e-324)


@st.composite
def warp_case(draw, dtypes=DTYPES):
    B, H, W = draw(st.integers(0, 2)), draw(st.integers(0, 3)), draw(st.integers(0, 10))
    dtype = draw(st.sampled_from(dtypes))
    disp = draw(values((B, 1, H, W), specials=False, low=-1.0, high=W + 2.0))
    flat = disp.view(-1)
    for _ in range(draw(st.integers(0, min(flat.numel(), 4)))):
        flat[draw(st.integers(0, flat.numel() - 1))] = draw(st.sampled_from(DISPARITY_SPECIALS))
    disp = draw(laid_out(disp, dtype))
    return disp, draw(st.sampled_from(["left", "right"])), draw(st.sampled_from(["nearest", "floor"]))


class TestForwardWarpProperties:
    @given(warp_case())
    def test_matches_reference_exactly(self, case):
        disp, to, rounding = case
        warped, valid = ltnet.ops.forward_warp(disp, to, rounding)
        expected_warped, expected_valid = reference.forward_warp(disp, to, rounding)
        _assert_matches(warped, expected_warped, exact=True)
        _assert_matches(valid, expected_valid, exact=True)
        assert torch.isin(valid, torch.tensor([0.0, 1.0], dtype=valid.dtype)).all()
        assert not warped[valid == 0].any() and torch.isfinite(warped).all()

    @given(warp_case(), st.data())
    def test_gradients_match_reference_exactly(self, case, data):
        disp, to, rounding = case
        grad = data.draw(laid_out(data.draw(values(tuple(disp.shape), specials=False)), disp.dtype))
        inputs = (detached_leaf(disp),)
        got = _gradients(ltnet.ops.forward_warp(*inputs, to, rounding)[0], inputs, grad)
        expected = _gradients(reference.forward_warp(*inputs, to, rounding)[0], inputs, grad)
        for g, e in zip(got, expected):
            torch.testing.assert_close(g, e, rtol=0.0, atol=0.0)


# ---------------------------------------------------------------------------------------------
# Illegal arguments: one wrong argument per example, a ValueError or TypeError that names it.

BAD_DTYPES = (torch.float16, torch.int32, torch.int64, torch.bool, torch.complex64, torch.uint8)
WRONG_STRINGS = ("", "Left", "up", "left ", "nearest", "floor", "round", "right\0")


def _other_rank(draw, shape: tuple[int, ...]) -> tuple[int, ...]:
    rank = draw(st.sampled_from([r for r in range(0, 7) if r != len(shape)]))
    return tuple(draw(st.integers(1, 3)) for _ in range(rank))


def _check_raises(op: str, argument: str, error: type, call, args, native: bool = True) -> None:
    pattern = re.escape(f"{op}: {argument} must")
    with pytest.raises(error, match=pattern):
        call(*args)
    if native:  # the C++ checks, reached without the Python wrapper
        with pytest.raises(native_error(error), match=pattern):
            getattr(torch.ops.ltnet, op)(*args)


@st.composite
def _base_shape(draw, rank: int) -> tuple[int, ...]:
    return tuple(draw(st.integers(1, 4)) for _ in range(rank))


class TestIllegalArguments:
    @given(st.data())
    def test_correlation_volumes_raises_naming_the_argument(self, data):
        op, call = "correlation_volumes", ltnet.ops.correlation_volumes
        shape = data.draw(_base_shape(4))
        W = shape[3]
        kind = data.draw(st.sampled_from(["rank", "shape", "dtype", "dtype_mismatch", "max_disp", "max_disp_type"]))
        note(kind)
        left, right, max_disp = ones(*shape), ones(*shape), data.draw(st.integers(1, W))
        if kind == "rank":
            which = data.draw(st.sampled_from(["feat_left", "feat_right"]))
            bad = ones(*_other_rank(data.draw, shape))
            args = (bad, right, max_disp) if which == "feat_left" else (left, bad, max_disp)
            _check_raises(op, which, ValueError, call, args)
        elif kind == "shape":
            dim = data.draw(st.integers(0, 3))
            other = list(shape)
            other[dim] = data.draw(st.integers(0, 6).filter(lambda n: n != shape[dim]))
            _check_raises(op, "feat_right", ValueError, call, (left, ones(*other), max_disp))
        elif kind == "dtype":
            dtype = data.draw(st.sampled_from(BAD_DTYPES))
            bad = ones(*shape, dtype=dtype)
            _check_raises(op, "feat_left", TypeError, call, (bad, bad.clone(), max_disp))
        elif kind == "dtype_mismatch":
            a, b = data.draw(st.permutations(DTYPES).map(lambda p: p[:2]))
            _check_raises(op, "feat_right", TypeError, call, (ones(*shape, dtype=a), ones(*shape, dtype=b), max_disp))
        elif kind == "max_disp":
            bad = data.draw(st.integers(-(2**63), 0) | st.integers(W + 1, 2**63 - 1))
            _check_raises(op, "max_disp", ValueError, call, (left, right, bad))
        else:
            bad = data.draw(st.sampled_from([2.0, "2", None, True, [2]]))
            _check_raises(op, "max_disp", TypeError, call, (left, right, bad), native=False)

    @given(st.data())
    def test_geometry_target_volume_raises_naming_the_argument(self, data):
        op, call = "geometry_target_volume", ltnet.ops.geometry_target_volume
        B, C, D, H, W = data.draw(_base_shape(5))
        attn, target, side = ones(B, C, D, H, W), ones(B, C, H, W), data.draw(st.sampled_from(["left", "right"]))
        kind = data.draw(
            st.sampled_from(["rank_attn", "rank_target", "target_shape", "dtype", "dtype_mismatch", "side"])
        )
        note(kind)
        if kind == "rank_attn":
            _check_raises(op, "attn", ValueError, call, (ones(*_other_rank(data.draw, attn.shape)), target, side))
        elif kind == "rank_target":
            _check_raises(op, "target", ValueError, call, (attn, ones(*_other_rank(data.draw, target.shape)), side))
        elif kind == "target_shape":
            dim = data.draw(st.integers(0, 3))
            other = list(target.shape)
            other[dim] = data.draw(st.integers(0, 6).filter(lambda n: n != target.shape[dim]))
            _check_raises(op, "target", ValueError, call, (attn, ones(*other), side))
        elif kind == "dtype":
            dtype = data.draw(st.sampled_from(BAD_DTYPES))
            _check_raises(op, "attn", TypeError, call, (attn.to(dtype), target.to(dtype), side))
        elif kind == "dtype_mismatch":
            a, b = data.draw(st.permutations(DTYPES).map(lambda p: p[:2]))
            _check_raises(op, "target", TypeError, call, (attn.to(a), target.to(b), side))
        else:
            _check_raises(
                op,
                "side",
                ValueError,
                call,
                (attn, target, data.draw(st.sampled_from(WRONG_STRINGS).filter(lambda s: s not in ("left", "right")))),
            )

    @given(st.data())
    def test_topk_soft_argmin_raises_naming_the_argument(self, data):
        op, call = "topk_soft_argmin", ltnet.ops.topk_soft_argmin
        shape = data.draw(_base_shape(4))
        D = shape[1]
        kind = data.draw(st.sampled_from(["rank", "dtype", "k", "k_type", "no_bins"]))
        note(kind)
        if kind == "rank":
            _check_raises(op, "cost", ValueError, call, (ones(*_other_rank(data.draw, shape)), 1))
        elif kind == "dtype":
            bad = ones(*shape, dtype=data.draw(st.sampled_from(BAD_DTYPES)))
            _check_raises(op, "cost", TypeError, call, (bad, 1))
        elif kind == "k":
            bad = data.draw(st.integers(-(2**63), 0) | st.integers(D + 1, 2**63 - 1))
            _check_raises(op, "k", ValueError, call, (ones(*shape), bad))
        elif kind == "k_type":
            bad = data.draw(st.sampled_from([1.0, "1", None, True]))
            _check_raises(op, "k", TypeError, call, (ones(*shape), bad), native=False)
        else:  # D = 0: no k is legal
            _check_raises(op, "k", ValueError, call, (ones(shape[0], 0, shape[2], shape[3]), 1))

    @given(st.data())
    def test_forward_warp_raises_naming_the_argument(self, data):
        op, call = "forward_warp", ltnet.ops.forward_warp
        B, _, H, W = data.draw(_base_shape(4))
        disp = ones(B, 1, H, W)
        to, rounding = data.draw(st.sampled_from(["left", "right"])), data.draw(st.sampled_from(["nearest", "floor"]))
        kind = data.draw(st.sampled_from(["rank", "channels", "dtype", "to", "rounding"]))
        note(kind)
        if kind == "rank":
            _check_raises(op, "disp", ValueError, call, (ones(*_other_rank(data.draw, disp.shape)), to, rounding))
        elif kind == "channels":
            channels = data.draw(st.integers(0, 4).filter(lambda n: n != 1))
            _check_raises(op, "disp", ValueError, call, (ones(B, channels, H, W), to, rounding))
        elif kind == "dtype":
            _check_raises(op, "disp", TypeError, call, (disp.to(data.draw(st.sampled_from(BAD_DTYPES))), to, rounding))
        elif kind == "to":
            bad = data.draw(st.sampled_from(WRONG_STRINGS).filter(lambda s: s not in ("left", "right")))
            _check_raises(op, "to", ValueError, call, (disp, bad, rounding))
        else:
            bad = data.draw(st.sampled_from(WRONG_STRINGS).filter(lambda s: s not in ("nearest", "floor")))
            _check_raises(op, "rounding", ValueError, call, (disp, to, bad))
