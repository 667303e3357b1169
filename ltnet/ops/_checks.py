"""Argument checks shared by the op wrappers and the fake (meta) kernels.

The messages follow the C++ kernels' wording: "<op>: <argument> must be <expected>, got <actual>".
Shape errors raise ValueError, dtype errors TypeError (as TORCH_CHECK_VALUE / TORCH_CHECK_TYPE do).
"""

from __future__ import annotations

import torch

from ..model.constants import WARP_ROUNDINGS

FLOATING_DTYPES = (torch.float32, torch.float64, torch.bfloat16)
WARP_TARGETS = ("left", "right")
# The warp kernel keys each source by ~x in 32 bits, so a row may hold at most 2^32 - 1 columns.
WARP_MAX_WIDTH = 2**32 - 1
SIDES = ("left", "right")


def shape_string(t: torch.Tensor) -> str:
    return str(tuple(t.shape))


def tensor(op: str, name: str, t: object, rank: int, expected: str) -> None:
    if not isinstance(t, torch.Tensor):
        raise TypeError(f"{op}: {name} must be a tensor {expected}, got {type(t).__name__}")
    if t.dim() != rank:
        raise ValueError(f"{op}: {name} must be {expected}, got {shape_string(t)}")
    if t.dtype not in FLOATING_DTYPES:
        raise TypeError(f"{op}: {name} must be float32, float64 or bfloat16, got {t.dtype}")


def same_dtype_device(op: str, name: str, t: torch.Tensor, like_name: str, like: torch.Tensor) -> None:
    if t.dtype != like.dtype:
        raise TypeError(f"{op}: {name} must have the dtype of {like_name} ({like.dtype}), got {t.dtype}")
    if t.device != like.device:
        raise ValueError(f"{op}: {name} must be on the device of {like_name} ({like.device}), got {t.device}")


def choice(op: str, name: str, value: object, allowed: tuple[str, ...]) -> None:
    if value not in allowed:
        options = " or ".join(f'"{a}"' for a in allowed)
        raise ValueError(f'{op}: {name} must be {options}, got "{value}"')


def integer(op: str, name: str, value: object, low: int, high: int, bounds: str) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{op}: {name} must be an int, got {type(value).__name__}")
    if not low <= value <= high:
        raise ValueError(f"{op}: {name} must be in {bounds} = [{low}, {high}], got {value}")


def correlation_volumes(feat_left, feat_right, max_disp) -> None:
    op = "correlation_volumes"
    tensor(op, "feat_left", feat_left, 4, "(B, C, H, W)")
    tensor(op, "feat_right", feat_right, 4, "(B, C, H, W)")
    if feat_right.shape != feat_left.shape:
        raise ValueError(
            f"{op}: feat_right must have the shape of feat_left {shape_string(feat_left)}, "
            f"got {shape_string(feat_right)}"
        )
    same_dtype_device(op, "feat_right", feat_right, "feat_left", feat_left)
    integer(op, "max_disp", max_disp, 1, feat_left.shape[3], "[1, W]")


def geometry_target_volume(attn, target, side) -> None:
    op = "geometry_target_volume"
    tensor(op, "attn", attn, 5, "(B, C, D, H, W)")
    tensor(op, "target", target, 4, "(B, C, H, W)")
    B, C, _, H, W = attn.shape
    if tuple(target.shape) != (B, C, H, W):
        raise ValueError(
            f"{op}: target must be (B, C, H, W) = {(B, C, H, W)} to match attn {shape_string(attn)}, "
            f"got {shape_string(target)}"
        )
    same_dtype_device(op, "target", target, "attn", attn)
    choice(op, "side", side, SIDES)


def topk_soft_argmin(cost, k) -> None:
    op = "topk_soft_argmin"
    tensor(op, "cost", cost, 4, "(B, D, H, W)")
    integer(op, "k", k, 1, cost.shape[1], "[1, D]")


def forward_warp(disp, to, rounding) -> None:
    op = "forward_warp"
    tensor(op, "disp", disp, 4, "(B, 1, H, W)")
    if disp.shape[1] != 1:
        raise ValueError(f"{op}: disp must be (B, 1, H, W), got {shape_string(disp)}")
    if disp.shape[3] > WARP_MAX_WIDTH:
        raise ValueError(f"{op}: disp must be at most {WARP_MAX_WIDTH} columns wide (W), got {shape_string(disp)}")
    choice(op, "to", to, WARP_TARGETS)
    choice(op, "rounding", rounding, WARP_ROUNDINGS)
