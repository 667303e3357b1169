"""Operator test cases and tolerances, shared by every tests/ops/test_*.py module.

One home for what the op tests have in common (the contract is docs/operators.md):

- per op, an OpCases: the sample inputs that correctness, gradient and opcheck
  tests all run (sample_inputs), the matching arguments of the backward op, inputs big enough to
  split over two threads, and the bad arguments with the exception and message each must raise
  (from the wrapper and from the C++ kernel alike);
- valid but extreme inputs (extreme_inputs) and run_with_gradients, used in-process and by the
  crash-safety subprocess of test_ops_common.py;
- dtypes and assert_close tolerances.

Imported as ``import op_cases``: pytest's default (prepend) import mode puts tests/ on sys.path
because tests/ has no __init__.py, as it does for conftest.py; a subprocess started with
cwd=tests/ finds it the same way.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass

import torch

OPS = ("correlation_volumes", "geometry_target_volume", "topk_soft_argmin", "forward_warp")
NAN, INF = float("nan"), float("inf")

# Dtypes every op accepts (docs/operators.md); float64 is the gradcheck dtype.
FULL_PRECISION_DTYPES = (torch.float32, torch.float64)
DTYPES = (torch.float32, torch.float64, torch.bfloat16)

# assert_close tolerances per dtype for results computed in a different order than the expectation.
TOLERANCES = {
    torch.float32: {"rtol": 1.3e-6, "atol": 1e-5},
    torch.float64: {"rtol": 1e-12, "atol": 1e-12},
    # bfloat16 keeps 8 significant bits: one rounding step is 2^-8 relative.
    torch.bfloat16: {"rtol": 1.6e-2, "atol": 1e-2},
}
# A bfloat16 result against the float32 result of the same inputs: one bfloat16 rounding apart.
BFLOAT16_VS_FLOAT32 = TOLERANCES[torch.bfloat16]
# float64 results against the naive Python-float loops of the contract.
NAIVE = {"rtol": 1e-12, "atol": 1e-12}

# Property tests (test_ops_properties.py) draw huge, tiny and quantised values, so their forward
# tolerances are looser in float32/float64; bfloat16: both sides compute in float32 and round once,
# so one bfloat16 step apart at most (the largest relative gap, 8 significant bits) plus float32 error.
BF16_STEP = 2.0**-7
PROPERTY_TOLERANCES = {
    torch.float32: {"rtol": 1e-5, "atol": 1e-5},
    torch.float64: {"rtol": 1e-10, "atol": 1e-12},
    torch.bfloat16: {"rtol": BF16_STEP, "atol": 1e-5},
}
# Gradient tolerances, relative to the largest gradient (the reference's autograd sums differently).
PROPERTY_GRAD_TOLERANCES = {torch.float32: 1e-4, torch.float64: 1e-9}


def dtype_id(dtype: torch.dtype) -> str:
    return str(dtype).removeprefix("torch.")


def ones(*shape: int, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    return torch.ones(shape, dtype=dtype)


def leaf(value, requires_grad: bool):
    """A sample argument as a leaf that does (or does not) require grad; non-tensors pass through."""
    return value.requires_grad_(requires_grad) if isinstance(value, torch.Tensor) else value


def detached_leaf(t: torch.Tensor) -> torch.Tensor:
    """A new leaf requiring grad with t's values and strides."""
    return t.detach().requires_grad_()


def outputs_of(result) -> tuple[torch.Tensor, ...]:
    return result if isinstance(result, tuple) else (result,)


def _seeded_randn(seed: int, dtype: torch.dtype) -> Callable[..., torch.Tensor]:
    """randn(*shape) drawing float64 normals from one generator, cast to dtype (so every dtype
    sees the same numbers)."""
    generator = torch.Generator().manual_seed(seed)

    def randn(*shape: int) -> torch.Tensor:
        return torch.randn(shape, generator=generator, dtype=torch.float64).to(dtype)

    return randn


def _as_leaves(samples: list[tuple[str, tuple]], requires_grad: bool) -> list[tuple[str, tuple]]:
    return [(name, tuple(leaf(a, requires_grad) for a in args)) for name, args in samples]


def native_error(error: type[Exception]) -> type[Exception]:
    """The exception torch.ops.ltnet.* (the C++ kernel, no wrapper) raises where the wrapper raises
    `error`, with the same message. The kernels use torch's stable ABI, which has no TypeError of its
    own: a ValueError arrives as ValueError (std::invalid_argument, which pybind11 translates), a
    TypeError (a dtype error) as RuntimeError."""
    return RuntimeError if error is TypeError else error


@dataclass(frozen=True)
class OpCases:
    """The shared cases of one op, and its three entry points (forward, native, backward).
    bad_inputs / backward_bad_inputs rows are (id, make_args, exception, message regex): one wrong
    argument each."""

    op: str
    sample_inputs: Callable[..., list[tuple[str, tuple]]]
    backward_sample_inputs: Callable[..., list[tuple[str, tuple]]]
    thread_inputs: Callable[[], tuple]
    bad_inputs: list
    backward_bad_inputs: list

    @property
    def sample_names(self) -> list[str]:
        return [name for name, _ in self.sample_inputs()]

    def sample(self, name: str, dtype: torch.dtype = torch.float64, requires_grad: bool = False) -> tuple:
        return dict(self.sample_inputs(dtype, requires_grad))[name]

    @property
    def forward(self) -> Callable:
        """ltnet.ops.<op>, the public wrapper."""
        # Imported here, not at the top: conftest.py imports this module, and loading the kernels
        # stays the business of the tests that use them.
        import ltnet.ops

        return getattr(ltnet.ops, self.op)

    @property
    def native(self):
        """torch.ops.ltnet.<op>, the C++ kernel without the Python wrapper."""
        return getattr(torch.ops.ltnet, self.op)

    @property
    def backward(self):
        """torch.ops.ltnet._<op>_backward, the private backward op."""
        return getattr(torch.ops.ltnet, f"_{self.op}_backward")


# ---------------------------------------------------------------------------------------------
# correlation_volumes


def _correlation_volumes_samples(dtype: torch.dtype = torch.float64, requires_grad: bool = False) -> list:
    """(name, (feat_left, feat_right, max_disp)) cases shared by correctness, gradient and opcheck tests."""
    randn = _seeded_randn(0, dtype)

    samples = [
        ("random", (randn(2, 3, 2, 7), randn(2, 3, 2, 7), 5)),
        ("max_disp_equals_width", (randn(1, 3, 2, 5), randn(1, 3, 2, 5), 5)),
        ("max_disp_1", (randn(1, 3, 2, 5), randn(1, 3, 2, 5), 1)),
        ("width_1", (randn(1, 3, 2, 1), randn(1, 3, 2, 1), 1)),
        ("single_channel", (randn(2, 1, 2, 6), randn(2, 1, 2, 6), 3)),
        # a transposed left map and a right map that skips every other channel
        ("noncontiguous", (randn(2, 3, 7, 3).transpose(2, 3), randn(2, 6, 3, 7)[:, ::2], 4)),
        (
            "channels_last",
            (
                randn(2, 4, 3, 6).to(memory_format=torch.channels_last),
                randn(2, 4, 3, 6).to(memory_format=torch.channels_last),
                3,
            ),
        ),
        ("empty_batch", (randn(0, 4, 3, 6), randn(0, 4, 3, 6), 3)),
    ]
    return _as_leaves(samples, requires_grad)


def _correlation_volumes_backward_samples(dtype: torch.dtype = torch.float64) -> list[tuple[str, tuple]]:
    """(name, args of torch.ops.ltnet._correlation_volumes_backward) for every sample input."""
    generator = torch.Generator().manual_seed(1)
    cases = []
    for name, (left, right, max_disp) in _correlation_volumes_samples(dtype):
        B, _, H, W = left.shape
        grad_left, grad_right = (
            torch.randn((B, 1, max_disp, H, W), generator=generator, dtype=torch.float64).to(dtype) for _ in range(2)
        )
        cases.append((name, (grad_left, grad_right, left, right, max_disp)))
    return cases


def _correlation_volumes_thread_inputs() -> tuple:
    """Inputs big enough that at::parallel_for splits them over two threads."""
    generator = torch.Generator().manual_seed(2)
    left, right = (torch.randn(2, 8, 32, 32, generator=generator) for _ in range(2))
    return left.requires_grad_(), right.requires_grad_(), 8


# (id, make_args, exception, message) for one wrong argument each; the wrapper must raise it and the
# C++ kernel the same message as native_error(exception) (the C++ text uses "Float" where Python says
# "torch.float32", hence the regexes).
_CORRELATION_VOLUMES_BAD_INPUTS = [
    (
        "feat_left_rank_3",
        lambda: (ones(4, 3, 8), ones(1, 4, 3, 8), 2),
        ValueError,
        re.escape("correlation_volumes: feat_left must be (B, C, H, W), got (4, 3, 8)"),
    ),
    (
        "feat_right_rank_5",
        lambda: (ones(1, 4, 3, 8), ones(1, 1, 4, 3, 8), 2),
        ValueError,
        re.escape("correlation_volumes: feat_right must be (B, C, H, W), got (1, 1, 4, 3, 8)"),
    ),
    (
        "mismatched_batch",
        lambda: (ones(1, 4, 3, 8), ones(2, 4, 3, 8), 2),
        ValueError,
        re.escape("correlation_volumes: feat_right must have the shape of feat_left (1, 4, 3, 8), got (2, 4, 3, 8)"),
    ),
    (
        "mismatched_channels",
        lambda: (ones(1, 4, 3, 8), ones(1, 5, 3, 8), 2),
        ValueError,
        re.escape("feat_right must have the shape of feat_left"),
    ),
    (
        "mismatched_width",
        lambda: (ones(1, 4, 3, 8), ones(1, 4, 3, 7), 2),
        ValueError,
        re.escape("feat_right must have the shape of feat_left"),
    ),
    (
        "mismatched_dtype",
        lambda: (ones(1, 4, 3, 8), ones(1, 4, 3, 8, dtype=torch.float64), 2),
        TypeError,
        r"correlation_volumes: feat_right must have the dtype of feat_left \((torch\.float32|Float)\)",
    ),
    (
        "mismatched_device",
        lambda: (ones(1, 4, 3, 8), torch.ones(1, 4, 3, 8, device="meta"), 2),
        ValueError,
        re.escape("correlation_volumes: feat_right must be on the device of feat_left (cpu), got meta"),
    ),
    (
        "integer_dtype",
        lambda: (torch.ones(1, 4, 3, 8, dtype=torch.int64),) * 2 + (2,),
        TypeError,
        "correlation_volumes: feat_left must be float32, float64 or bfloat16, got",
    ),
    (
        "float16_dtype",
        lambda: (torch.ones(1, 4, 3, 8, dtype=torch.float16),) * 2 + (2,),
        TypeError,
        "correlation_volumes: feat_left must be float32, float64 or bfloat16, got",
    ),
    (
        "max_disp_0",
        lambda: (ones(1, 4, 3, 8), ones(1, 4, 3, 8), 0),
        ValueError,
        re.escape("correlation_volumes: max_disp must be in [1, W] = [1, 8], got 0"),
    ),
    (
        "max_disp_negative",
        lambda: (ones(1, 4, 3, 8), ones(1, 4, 3, 8), -3),
        ValueError,
        re.escape("correlation_volumes: max_disp must be in [1, W] = [1, 8], got -3"),
    ),
    (
        "max_disp_above_width",
        lambda: (ones(1, 4, 3, 8), ones(1, 4, 3, 8), 9),
        ValueError,
        re.escape("correlation_volumes: max_disp must be in [1, W] = [1, 8], got 9"),
    ),
    (
        "max_disp_huge",
        lambda: (ones(1, 4, 3, 8), ones(1, 4, 3, 8), 2**62),
        ValueError,
        re.escape("correlation_volumes: max_disp must be in [1, W] = [1, 8], got"),
    ),
    (
        "width_0",
        lambda: (ones(1, 4, 3, 0), ones(1, 4, 3, 0), 1),
        ValueError,
        re.escape("correlation_volumes: max_disp must be in [1, W] = [1, 0], got 1"),
    ),
]

# Calls of the backward op with gradients that do not fit (only reachable through torch.ops).
_CORRELATION_VOLUMES_BACKWARD_BAD_INPUTS = [
    (
        "grad_left_wrong_shape",
        lambda: (ones(1, 1, 2, 3, 7), ones(1, 1, 2, 3, 8), ones(1, 4, 3, 8), ones(1, 4, 3, 8), 2),
        ValueError,
        re.escape("_correlation_volumes_backward: grad_left and grad_right must be (1, 1, 2, 3, 8)"),
    ),
    (
        "grad_right_wrong_max_disp",
        lambda: (ones(1, 1, 2, 3, 8), ones(1, 1, 3, 3, 8), ones(1, 4, 3, 8), ones(1, 4, 3, 8), 2),
        ValueError,
        re.escape("_correlation_volumes_backward: grad_left and grad_right must be (1, 1, 2, 3, 8)"),
    ),
    (
        "grad_rank_4",
        lambda: (ones(1, 2, 3, 8), ones(1, 2, 3, 8), ones(1, 4, 3, 8), ones(1, 4, 3, 8), 2),
        ValueError,
        re.escape("_correlation_volumes_backward: grad_left and grad_right must be"),
    ),
    (
        "max_disp_above_width",
        lambda: (ones(1, 1, 9, 3, 8), ones(1, 1, 9, 3, 8), ones(1, 4, 3, 8), ones(1, 4, 3, 8), 9),
        ValueError,
        re.escape("correlation_volumes: max_disp must be in [1, W] = [1, 8], got 9"),
    ),
]


CORRELATION_VOLUMES = OpCases(
    op="correlation_volumes",
    sample_inputs=_correlation_volumes_samples,
    backward_sample_inputs=_correlation_volumes_backward_samples,
    thread_inputs=_correlation_volumes_thread_inputs,
    bad_inputs=_CORRELATION_VOLUMES_BAD_INPUTS,
    backward_bad_inputs=_CORRELATION_VOLUMES_BACKWARD_BAD_INPUTS,
)


# ---------------------------------------------------------------------------------------------
# geometry_target_volume


def _geometry_target_volume_samples(dtype: torch.dtype = torch.float64, requires_grad: bool = False) -> list:
    """(name, (attn, target, side)) cases shared by correctness, gradient and opcheck tests."""
    randn = _seeded_randn(0, dtype)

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
    return _as_leaves(samples, requires_grad)


def _geometry_target_volume_backward_samples(dtype: torch.dtype = torch.float64) -> list[tuple[str, tuple]]:
    """(name, args of torch.ops.ltnet._geometry_target_volume_backward) for every sample input."""
    generator = torch.Generator().manual_seed(1)
    cases = []
    for name, (attn, target, side) in _geometry_target_volume_samples(dtype):
        grad_out = torch.randn(attn.shape, generator=generator, dtype=torch.float64).to(dtype)
        cases.append((name, (grad_out, attn, target, side)))
    return cases


def _geometry_target_volume_thread_inputs() -> tuple:
    """Inputs big enough that at::parallel_for splits them over two threads."""
    generator = torch.Generator().manual_seed(2)
    attn = torch.randn(2, 8, 8, 16, 32, generator=generator)
    target = torch.randn(2, 8, 16, 32, generator=generator)
    return attn.requires_grad_(), target.requires_grad_(), "right"


_TARGET_MISMATCH = re.escape(
    "geometry_target_volume: target must be (B, C, H, W) = (1, 3, 2, 6) to match attn (1, 3, 4, 2, 6), got"
)
# (id, make_args, exception, message): one wrong argument each; wrapper and C++ kernel both raise it.
_GEOMETRY_TARGET_VOLUME_BAD_INPUTS = [
    (
        "attn_rank_4",
        lambda: (ones(1, 3, 2, 6), ones(1, 3, 2, 6), "left"),
        ValueError,
        re.escape("geometry_target_volume: attn must be (B, C, D, H, W), got (1, 3, 2, 6)"),
    ),
    (
        "target_rank_5",
        lambda: (ones(1, 3, 4, 2, 6), ones(1, 3, 4, 2, 6), "left"),
        ValueError,
        re.escape("geometry_target_volume: target must be (B, C, H, W), got (1, 3, 4, 2, 6)"),
    ),
    (
        "mismatched_batch",
        lambda: (ones(1, 3, 4, 2, 6), ones(2, 3, 2, 6), "left"),
        ValueError,
        _TARGET_MISMATCH + re.escape(" (2, 3, 2, 6)"),
    ),
    (
        "mismatched_channels",
        lambda: (ones(1, 3, 4, 2, 6), ones(1, 4, 2, 6), "left"),
        ValueError,
        _TARGET_MISMATCH + re.escape(" (1, 4, 2, 6)"),
    ),
    (
        "mismatched_height",
        lambda: (ones(1, 3, 4, 2, 6), ones(1, 3, 3, 6), "right"),
        ValueError,
        _TARGET_MISMATCH + re.escape(" (1, 3, 3, 6)"),
    ),
    (
        "mismatched_width",
        lambda: (ones(1, 3, 4, 2, 6), ones(1, 3, 2, 5), "right"),
        ValueError,
        _TARGET_MISMATCH + re.escape(" (1, 3, 2, 5)"),
    ),
    (
        "mismatched_dtype",
        lambda: (ones(1, 3, 4, 2, 6), ones(1, 3, 2, 6, dtype=torch.bfloat16), "left"),
        TypeError,
        r"geometry_target_volume: target must have the dtype of attn \((torch\.float32|Float)\)",
    ),
    (
        "mismatched_device",
        lambda: (ones(1, 3, 4, 2, 6), torch.ones(1, 3, 2, 6, device="meta"), "left"),
        ValueError,
        re.escape("geometry_target_volume: target must be on the device of attn (cpu), got meta"),
    ),
    (
        "integer_dtype",
        lambda: (torch.ones(1, 3, 4, 2, 6, dtype=torch.int32), torch.ones(1, 3, 2, 6, dtype=torch.int32), "left"),
        TypeError,
        "geometry_target_volume: attn must be float32, float64 or bfloat16, got",
    ),
    (
        "unknown_side",
        lambda: (ones(1, 3, 4, 2, 6), ones(1, 3, 2, 6), "up"),
        ValueError,
        re.escape('geometry_target_volume: side must be "left" or "right", got "up"'),
    ),
    (
        "side_is_case_sensitive",
        lambda: (ones(1, 3, 4, 2, 6), ones(1, 3, 2, 6), "Left"),
        ValueError,
        re.escape('geometry_target_volume: side must be "left" or "right", got "Left"'),
    ),
    (
        "empty_side",
        lambda: (ones(1, 3, 4, 2, 6), ones(1, 3, 2, 6), ""),
        ValueError,
        re.escape('geometry_target_volume: side must be "left" or "right", got ""'),
    ),
]

_GEOMETRY_TARGET_VOLUME_BACKWARD_BAD_INPUTS = [
    (
        "grad_out_wrong_shape",
        lambda: (ones(1, 3, 3, 2, 6), ones(1, 3, 4, 2, 6), ones(1, 3, 2, 6), "left"),
        ValueError,
        re.escape("_geometry_target_volume_backward: grad_out must be (1, 3, 4, 2, 6), got (1, 3, 3, 2, 6)"),
    ),
    (
        "grad_out_rank_4",
        lambda: (ones(1, 3, 2, 6), ones(1, 3, 4, 2, 6), ones(1, 3, 2, 6), "right"),
        ValueError,
        re.escape("_geometry_target_volume_backward: grad_out must be (1, 3, 4, 2, 6), got (1, 3, 2, 6)"),
    ),
    (
        "unknown_side",
        lambda: (ones(1, 3, 4, 2, 6), ones(1, 3, 4, 2, 6), ones(1, 3, 2, 6), "up"),
        ValueError,
        re.escape('geometry_target_volume: side must be "left" or "right", got "up"'),
    ),
]


GEOMETRY_TARGET_VOLUME = OpCases(
    op="geometry_target_volume",
    sample_inputs=_geometry_target_volume_samples,
    backward_sample_inputs=_geometry_target_volume_backward_samples,
    thread_inputs=_geometry_target_volume_thread_inputs,
    bad_inputs=_GEOMETRY_TARGET_VOLUME_BAD_INPUTS,
    backward_bad_inputs=_GEOMETRY_TARGET_VOLUME_BACKWARD_BAD_INPUTS,
)


# ---------------------------------------------------------------------------------------------
# topk_soft_argmin


def _topk_soft_argmin_samples(dtype: torch.dtype = torch.float64, requires_grad: bool = False) -> list:
    """(name, (cost, k)) cases shared by correctness, gradient and opcheck tests."""
    randn = _seeded_randn(0, dtype)

    samples = [
        ("random_k2", (randn(2, 6, 3, 4), 2)),
        ("k1", (randn(1, 5, 2, 3), 1)),
        ("k3", (randn(1, 7, 2, 3), 3)),
        ("k_equals_d", (randn(1, 4, 2, 3), 4)),
        ("single_bin", (randn(1, 1, 2, 3), 1)),
        ("width_1", (randn(2, 5, 3, 1), 2)),
        # (B, H, W, D) laid out, viewed as (B, D, H, W)
        ("noncontiguous", (randn(2, 3, 4, 6).permute(0, 3, 1, 2), 2)),
        ("channels_last", (randn(2, 6, 3, 4).to(memory_format=torch.channels_last), 3)),
        ("empty_batch", (randn(0, 6, 3, 4), 2)),
    ]
    return _as_leaves(samples, requires_grad)


def _topk_soft_argmin_backward_samples(dtype: torch.dtype = torch.float64) -> list[tuple[str, tuple]]:
    """(name, args of torch.ops.ltnet._topk_soft_argmin_backward) for every sample input."""
    generator = torch.Generator().manual_seed(1)
    cases = []
    for name, (cost, k) in _topk_soft_argmin_samples(dtype):
        B, _, H, W = cost.shape
        grad_out = torch.randn((B, 1, H, W), generator=generator, dtype=torch.float64).to(dtype)
        cases.append((name, (grad_out, cost, k)))
    return cases


def _topk_soft_argmin_thread_inputs() -> tuple:
    """Inputs big enough that at::parallel_for splits them over two threads."""
    generator = torch.Generator().manual_seed(2)
    return torch.randn(2, 16, 64, 32, generator=generator).requires_grad_(), 2


# (id, make_args, exception, message): one wrong argument each; wrapper and C++ kernel both raise it.
_TOPK_SOFT_ARGMIN_BAD_INPUTS = [
    (
        "cost_rank_3",
        lambda: (ones(6, 3, 4), 2),
        ValueError,
        re.escape("topk_soft_argmin: cost must be (B, D, H, W), got (6, 3, 4)"),
    ),
    (
        "cost_rank_5",
        lambda: (ones(1, 1, 6, 3, 4), 2),
        ValueError,
        re.escape("topk_soft_argmin: cost must be (B, D, H, W), got (1, 1, 6, 3, 4)"),
    ),
    (
        "integer_dtype",
        lambda: (torch.ones(1, 6, 3, 4, dtype=torch.int64), 2),
        TypeError,
        "topk_soft_argmin: cost must be float32, float64 or bfloat16, got",
    ),
    (
        "bool_dtype",
        lambda: (torch.ones(1, 6, 3, 4, dtype=torch.bool), 2),
        TypeError,
        "topk_soft_argmin: cost must be float32, float64 or bfloat16, got",
    ),
    (
        "float16_dtype",
        lambda: (torch.ones(1, 6, 3, 4, dtype=torch.float16), 2),
        TypeError,
        "topk_soft_argmin: cost must be float32, float64 or bfloat16, got",
    ),
    (
        "k_0",
        lambda: (ones(1, 6, 3, 4), 0),
        ValueError,
        re.escape("topk_soft_argmin: k must be in [1, D] = [1, 6], got 0"),
    ),
    (
        "k_negative",
        lambda: (ones(1, 6, 3, 4), -1),
        ValueError,
        re.escape("topk_soft_argmin: k must be in [1, D] = [1, 6], got -1"),
    ),
    (
        "k_exceeds_disparities",
        lambda: (ones(1, 6, 3, 4), 7),
        ValueError,
        re.escape("topk_soft_argmin: k must be in [1, D] = [1, 6], got 7"),
    ),
    (
        "k_huge",
        lambda: (ones(1, 6, 3, 4), 2**62),
        ValueError,
        re.escape("topk_soft_argmin: k must be in [1, D] = [1, 6], got"),
    ),
    (
        "no_disparities",
        lambda: (ones(1, 0, 3, 4), 1),
        ValueError,
        re.escape("topk_soft_argmin: k must be in [1, D] = [1, 0], got 1"),
    ),
]

_TOPK_SOFT_ARGMIN_BACKWARD_BAD_INPUTS = [
    (
        "grad_out_wrong_channels",
        lambda: (ones(1, 2, 3, 4), ones(1, 6, 3, 4), 2),
        ValueError,
        re.escape("_topk_soft_argmin_backward: grad_out must be (1, 1, 3, 4), got (1, 2, 3, 4)"),
    ),
    (
        "grad_out_wrong_width",
        lambda: (ones(1, 1, 3, 5), ones(1, 6, 3, 4), 2),
        ValueError,
        re.escape("_topk_soft_argmin_backward: grad_out must be (1, 1, 3, 4), got (1, 1, 3, 5)"),
    ),
    (
        "grad_out_rank_3",
        lambda: (ones(1, 3, 4), ones(1, 6, 3, 4), 2),
        ValueError,
        re.escape("_topk_soft_argmin_backward: grad_out must be (1, 1, 3, 4), got (1, 3, 4)"),
    ),
    (
        "k_exceeds_disparities",
        lambda: (ones(1, 1, 3, 4), ones(1, 6, 3, 4), 7),
        ValueError,
        re.escape("topk_soft_argmin: k must be in [1, D] = [1, 6], got 7"),
    ),
]


TOPK_SOFT_ARGMIN = OpCases(
    op="topk_soft_argmin",
    sample_inputs=_topk_soft_argmin_samples,
    backward_sample_inputs=_topk_soft_argmin_backward_samples,
    thread_inputs=_topk_soft_argmin_thread_inputs,
    bad_inputs=_TOPK_SOFT_ARGMIN_BAD_INPUTS,
    backward_bad_inputs=_TOPK_SOFT_ARGMIN_BACKWARD_BAD_INPUTS,
)


# ---------------------------------------------------------------------------------------------
# forward_warp


def _disparities(generator: torch.Generator, shape: tuple[int, ...], high: int, dtype: torch.dtype) -> torch.Tensor:
    """Whole pixels in [0, high) plus a fraction kept away from the rounding boundaries (0 and 0.5),
    so a gradcheck perturbation never moves a target and no two sources tie."""
    whole = torch.randint(0, high, shape, generator=generator)
    fraction = torch.tensor([0.2, 0.3, 0.7, 0.8], dtype=torch.float64)[torch.randint(0, 4, shape, generator=generator)]
    return (whole + fraction).to(dtype)


def _forward_warp_samples(dtype: torch.dtype = torch.float64, requires_grad: bool = False) -> list:
    """(name, (disp, to, rounding)) cases shared by correctness, gradient and opcheck tests."""
    generator = torch.Generator().manual_seed(0)

    def disp(*shape: int, high: int = 5) -> torch.Tensor:
        return _disparities(generator, shape, high, dtype)

    invalid = disp(2, 1, 3, 8)
    invalid[0, 0, 0, ::2] = NAN
    invalid[0, 0, 1, 1::3] = INF
    invalid[0, 0, 2, :3] = -INF
    invalid[1, 0, 0, ::2] = -0.3
    invalid[1, 0, 1, 1::2] = -2.7
    invalid[1, 0, 2, :4] = torch.tensor([1e30, -1e30, 3e38, -3e38], dtype=torch.float64).to(dtype)
    samples = [
        ("to_left_nearest", (disp(2, 1, 3, 8), "left", "nearest")),
        ("to_right_nearest", (disp(2, 1, 3, 8), "right", "nearest")),
        ("to_left_floor", (disp(2, 1, 3, 8), "left", "floor")),
        ("to_right_floor", (disp(2, 1, 3, 8), "right", "floor")),
        ("nan_inf_negative_and_huge_to_right", (invalid, "right", "nearest")),
        ("nan_inf_negative_and_huge_to_left", (invalid.clone(), "left", "floor")),
        ("out_of_image", (disp(1, 1, 3, 6, high=18), "left", "nearest")),
        ("width_1", (disp(2, 1, 3, 1, high=2), "right", "nearest")),
        ("noncontiguous", (disp(2, 1, 8, 3).transpose(2, 3), "right", "nearest")),
        ("channels_last", (disp(2, 1, 3, 8).to(memory_format=torch.channels_last), "left", "floor")),
        ("empty_batch", (disp(0, 1, 3, 8), "left", "nearest")),
    ]
    return _as_leaves(samples, requires_grad)


def _forward_warp_backward_samples(dtype: torch.dtype = torch.float64) -> list[tuple[str, tuple]]:
    """(name, args of torch.ops.ltnet._forward_warp_backward) for every sample input."""
    generator = torch.Generator().manual_seed(1)
    cases = []
    for name, (disp, to, rounding) in _forward_warp_samples(dtype):
        grad_warped = torch.randn(disp.shape, generator=generator, dtype=torch.float64).to(dtype)
        cases.append((name, (grad_warped, disp, to, rounding)))
    return cases


def _forward_warp_thread_inputs() -> tuple:
    """Inputs big enough that at::parallel_for splits them over two threads."""
    generator = torch.Generator().manual_seed(2)
    return _disparities(generator, (2, 1, 256, 64), 32, torch.float32).requires_grad_(), "right", "nearest"


# (id, make_args, exception, message): one wrong argument each; wrapper and C++ kernel both raise it.
_FORWARD_WARP_BAD_INPUTS = [
    (
        "disp_rank_3",
        lambda: (ones(1, 3, 4), "left", "nearest"),
        ValueError,
        re.escape("forward_warp: disp must be (B, 1, H, W), got (1, 3, 4)"),
    ),
    (
        "disp_rank_5",
        lambda: (ones(1, 1, 1, 3, 4), "left", "nearest"),
        ValueError,
        re.escape("forward_warp: disp must be (B, 1, H, W), got (1, 1, 1, 3, 4)"),
    ),
    (
        "disp_two_channels",
        lambda: (ones(1, 2, 3, 4), "left", "nearest"),
        ValueError,
        re.escape("forward_warp: disp must be (B, 1, H, W), got (1, 2, 3, 4)"),
    ),
    (
        "integer_dtype",
        lambda: (torch.ones(1, 1, 3, 4, dtype=torch.int64), "left", "nearest"),
        TypeError,
        "forward_warp: disp must be float32, float64 or bfloat16, got",
    ),
    (
        "uint8_dtype",
        lambda: (torch.ones(1, 1, 3, 4, dtype=torch.uint8), "right", "floor"),
        TypeError,
        "forward_warp: disp must be float32, float64 or bfloat16, got",
    ),
    (
        "unknown_to",
        lambda: (ones(1, 1, 3, 4), "up", "nearest"),
        ValueError,
        re.escape('forward_warp: to must be "left" or "right", got "up"'),
    ),
    (
        "to_is_case_sensitive",
        lambda: (ones(1, 1, 3, 4), "Right", "nearest"),
        ValueError,
        re.escape('forward_warp: to must be "left" or "right", got "Right"'),
    ),
    (
        "unknown_rounding",
        lambda: (ones(1, 1, 3, 4), "left", "round"),
        ValueError,
        re.escape('forward_warp: rounding must be "nearest" or "floor", got "round"'),
    ),
    (
        "empty_rounding",
        lambda: (ones(1, 1, 3, 4), "left", ""),
        ValueError,
        re.escape('forward_warp: rounding must be "nearest" or "floor", got ""'),
    ),
    # zero strides: refused before anything is allocated or read
    (
        "disp_wider_than_2_32_minus_1",
        lambda: (ones(1, 1, 1, 1).expand(1, 1, 2, 2**32), "left", "nearest"),
        ValueError,
        re.escape("forward_warp: disp must be at most 4294967295 columns wide (W), got (1, 1, 2, 4294967296)"),
    ),
]

_FORWARD_WARP_BACKWARD_BAD_INPUTS = [
    (
        "grad_warped_wrong_width",
        lambda: (ones(1, 1, 3, 5), ones(1, 1, 3, 4), "left", "nearest"),
        ValueError,
        re.escape("_forward_warp_backward: grad_warped must be (1, 1, 3, 4), got (1, 1, 3, 5)"),
    ),
    (
        "grad_warped_rank_3",
        lambda: (ones(1, 3, 4), ones(1, 1, 3, 4), "left", "nearest"),
        ValueError,
        re.escape("_forward_warp_backward: grad_warped must be (1, 1, 3, 4), got (1, 3, 4)"),
    ),
    (
        "unknown_to",
        lambda: (ones(1, 1, 3, 4), ones(1, 1, 3, 4), "up", "nearest"),
        ValueError,
        re.escape('forward_warp: to must be "left" or "right", got "up"'),
    ),
]


FORWARD_WARP = OpCases(
    op="forward_warp",
    sample_inputs=_forward_warp_samples,
    backward_sample_inputs=_forward_warp_backward_samples,
    thread_inputs=_forward_warp_thread_inputs,
    bad_inputs=_FORWARD_WARP_BAD_INPUTS,
    backward_bad_inputs=_FORWARD_WARP_BACKWARD_BAD_INPUTS,
)


# ---------------------------------------------------------------------------------------------
# All ops

CASES = {cases.op: cases for cases in (CORRELATION_VOLUMES, GEOMETRY_TARGET_VOLUME, TOPK_SOFT_ARGMIN, FORWARD_WARP)}
assert tuple(CASES) == OPS


def run_with_gradients(op: str, args: tuple) -> tuple[torch.Tensor, ...]:
    """The op's outputs followed by the gradients of its differentiable inputs (seeded upstream grads)."""
    outputs = outputs_of(CASES[op].forward(*args))
    inputs = [a for a in args if isinstance(a, torch.Tensor) and a.requires_grad]
    differentiable = [o for o in outputs if o.requires_grad]
    generator = torch.Generator().manual_seed(0)
    upstream = [torch.randn(o.shape, generator=generator, dtype=o.dtype) for o in differentiable]
    return outputs + torch.autograd.grad(differentiable, inputs, upstream)


def extreme_inputs(op: str) -> list[tuple[str, tuple]]:
    """Valid but extreme arguments (non-finite and huge values, zero strides, empty and degenerate
    sizes), as (id, args) with differentiable inputs requiring grad."""
    g = torch.Generator().manual_seed(0)
    nan, inf = float("nan"), float("inf")

    def randn(*shape: int, dtype=torch.float32) -> torch.Tensor:
        return torch.randn(shape, generator=g, dtype=dtype).requires_grad_()

    def full(shape: tuple[int, ...], value: float) -> torch.Tensor:
        return torch.full(shape, value).requires_grad_()

    if op == "correlation_volumes":
        huge = (torch.randn(1, 3, 2, 5, generator=g) * 1e30).requires_grad_()
        nonfinite = torch.randn(1, 3, 2, 5, generator=g)
        nonfinite[0, 0, 0, :2] = torch.tensor([nan, inf])
        return [
            ("huge_features", (huge, huge.detach().clone().requires_grad_(), 5)),
            ("nonfinite_features", (nonfinite.requires_grad_(), randn(1, 3, 2, 5), 3)),
            ("zero_features", (full((1, 3, 2, 5), 0.0), full((1, 3, 2, 5), 0.0), 2)),
            ("expanded", (randn(1, 3, 1, 1).expand(2, 3, 4, 6), randn(2, 3, 4, 6), 6)),
            ("no_channels", (full((1, 0, 2, 5), 0.0), full((1, 0, 2, 5), 0.0), 5)),
            ("no_rows", (full((1, 3, 0, 5), 0.0), full((1, 3, 0, 5), 0.0), 5)),
            ("width_1", (randn(3, 2, 1, 1, dtype=torch.float64), randn(3, 2, 1, 1, dtype=torch.float64), 1)),
            (
                "bfloat16_max_disp_w",
                (randn(1, 4, 2, 40, dtype=torch.bfloat16), randn(1, 4, 2, 40, dtype=torch.bfloat16), 40),
            ),
        ]
    if op == "geometry_target_volume":
        return [
            ("far_more_bins_than_width_left", (randn(1, 2, 64, 2, 2), randn(1, 2, 2, 2), "left")),
            ("far_more_bins_than_width_right", (randn(1, 2, 64, 2, 2), randn(1, 2, 2, 2), "right")),
            ("nonfinite", (full((1, 1, 3, 1, 4), inf), full((1, 1, 1, 4), nan), "left")),
            ("no_bins", (full((1, 2, 0, 2, 4), 0.0), full((1, 2, 2, 4), 0.0), "right")),
            ("no_channels", (full((1, 0, 3, 2, 4), 0.0), full((1, 0, 2, 4), 0.0), "left")),
            ("width_0", (full((1, 2, 3, 2, 0), 0.0), full((1, 2, 2, 0), 0.0), "left")),
            ("expanded", (randn(1, 1, 1, 1, 1).expand(2, 3, 4, 2, 5), randn(1, 3, 1, 1).expand(2, 3, 2, 5), "right")),
        ]
    if op == "topk_soft_argmin":
        special = torch.tensor([nan, inf, -inf, 1e38, -1e38, 0.0, nan, inf]).view(1, 8, 1, 1).repeat(1, 1, 2, 2)
        return [
            ("nonfinite_and_huge", (special.requires_grad_(), 8)),
            ("all_minus_inf", (full((1, 4, 2, 2), -inf), 2)),
            ("all_equal", (full((1, 9, 2, 2), 0.0), 5)),
            ("k_equals_many_bins", (randn(1, 300, 1, 2), 300)),
            ("no_rows", (full((2, 4, 0, 3), 0.0), 4)),
            ("expanded", (randn(1, 5, 1, 1).expand(2, 5, 3, 4), 3)),
        ]
    if op == "forward_warp":
        row64 = [1e300, -1e300, 2.0**63, -(2.0**63), 2.0**53 + 1, 5e-324, nan, inf, -inf, 3.5, 8.5, 0.0]
        row32 = [3e38, -3e38, 2.0**31, 2.0**63, 1e-45, nan, inf, -inf, 3.5, 11.5, 12.0, 0.0]

        def row(values: list[float], dtype) -> torch.Tensor:
            return torch.tensor(values, dtype=dtype).view(1, 1, 1, 12).requires_grad_()

        cases = [
            (f"extreme_float64_{to}_{rounding}", (row(row64, torch.float64), to, rounding))
            for to in ("left", "right")
            for rounding in ("nearest", "floor")
        ]
        cases += [(f"extreme_float32_{to}", (row(row32, torch.float32), to, "nearest")) for to in ("left", "right")]
        return cases + [
            ("extreme_bfloat16", (row(row32, torch.bfloat16), "left", "floor")),
            (
                "expanded",
                ((torch.rand(1, 1, 1, 7, generator=g) * 3).requires_grad_().expand(2, 1, 3, 7), "right", "nearest"),
            ),
            ("no_rows", (full((2, 1, 0, 3), 0.0), "left", "nearest")),
            ("width_0", (full((2, 1, 3, 0), 0.0), "right", "floor")),
        ]
    raise KeyError(op)


def native_ops_available() -> bool:
    """Whether ltnet's compiled kernels load (the tests that compare native and reference
    networks run the reference ops alone where they do not)."""
    try:
        import ltnet.ops  # noqa: F401

        return hasattr(torch.ops.ltnet, "correlation_volumes")
    except (ImportError, AttributeError, RuntimeError):
        return False
