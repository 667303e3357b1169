"""A per-call memory limit for the native kernels: refuse a request the machine cannot hold.

The op wrappers estimate, from the argument shapes and before any allocation, the bytes the native
kernel will hold at its peak (outputs, contiguous copies of strided inputs, per-thread row
buffers; docs/reliability.md gives the formulas) and call ``check_output_bytes``, which raises
``OpMemoryLimitError`` (a ``MemoryError``) naming the op, the request and the limit. Without the
check a volume too big for RAM is allocated lazily and the machine swaps or the OOM killer ends the
process; with it the caller gets an exception it can handle.

The limit is, in this order: the last ``set_memory_limit(n)``; else the environment variable
``LTNET_MAX_OP_BYTES`` read at import (bytes, or with a suffix K, M, G, T = powers of 1024; "none"
or "0" turns the check off); else the machine's physical memory.

Only the CPU path is checked (other devices run the plain-torch reference and raise their own
out-of-memory errors). Under ``torch.compile`` the check runs while tracing, with static shapes.
"""

from __future__ import annotations

import contextlib
import os
import re
from collections.abc import Iterator

import torch

__all__ = [
    "ENV_VAR",
    "OpMemoryLimitError",
    "check_output_bytes",
    "correlation_volumes_bytes",
    "forward_warp_bytes",
    "geometry_target_volume_bytes",
    "get_memory_limit",
    "memory_limit",
    "parse_limit",
    "physical_memory_bytes",
    "set_memory_limit",
    "topk_soft_argmin_bytes",
]

ENV_VAR = "LTNET_MAX_OP_BYTES"
_SUFFIXES = {"": 1, "K": 1024, "M": 1024**2, "G": 1024**3, "T": 1024**4}
_OFF = ("none", "off", "0", "")
_LIMIT_PATTERN = re.compile(r"(\d+(?:\.\d*)?)\s*([kmgtKMGT]?)(?:i?[bB])?")
INT64_BYTES = 8  # the kernels' bin and column indices


class OpMemoryLimitError(MemoryError):
    """An op would allocate more than the configured limit (see ltnet.ops._limits)."""


def physical_memory_bytes() -> int | None:
    """The machine's RAM in bytes, or None where the OS does not say."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def parse_limit(text: str) -> int | None:
    """'1073741824', '512M', '2G', '1.5GiB' -> bytes (K, M, G, T are powers of 1024);
    'none', 'off', '0' or '' -> None (no limit).

    Raises:
        ValueError: text is neither.
    """
    value = text.strip()
    if value.lower() in _OFF:
        return None
    match = _LIMIT_PATTERN.fullmatch(value)
    if match is None:
        raise ValueError(f"{ENV_VAR} must be bytes with an optional K, M, G or T suffix, or 'none'; got {text!r}")
    number, suffix = match.group(1), match.group(2).upper()
    return int(float(number) * _SUFFIXES[suffix]) or None


def _initial_limit() -> int | None:
    configured = os.environ.get(ENV_VAR)
    if configured is not None:
        return parse_limit(configured)
    return physical_memory_bytes()


_limit: int | None = _initial_limit()


def get_memory_limit() -> int | None:
    """The limit in bytes for one op call, or None when there is none."""
    return _limit


def set_memory_limit(nbytes: int | None) -> None:
    """Sets the most bytes one op call may allocate; None turns the check off (process-wide)."""
    global _limit
    if nbytes is not None and (isinstance(nbytes, bool) or not isinstance(nbytes, int) or nbytes <= 0):
        raise ValueError(f"set_memory_limit: nbytes must be a positive int or None, got {nbytes!r}")
    _limit = nbytes


@contextlib.contextmanager
def memory_limit(nbytes: int | None) -> Iterator[None]:
    """``with memory_limit(n):`` sets the limit for the block and puts the previous one back."""
    before = _limit
    set_memory_limit(nbytes)
    try:
        yield
    finally:
        set_memory_limit(before)


def _format(nbytes: int) -> str:
    for unit, size in (("TiB", 1024**4), ("GiB", 1024**3), ("MiB", 1024**2), ("KiB", 1024)):
        if nbytes >= size:
            return f"{nbytes / size:.1f} {unit}"
    return f"{nbytes} B"


def check_output_bytes(op: str, nbytes: int) -> None:
    """Raises OpMemoryLimitError when ``op`` would allocate more than the limit.

    Args:
        op: the op's name, for the message.
        nbytes: the op's peak allocation, from the ``*_bytes`` estimate of that op. A symbolic size
            (torch.compile with dynamic shapes) is not checked.

    Raises:
        OpMemoryLimitError: nbytes exceeds the limit.
    """
    limit = _limit
    if limit is None or not isinstance(nbytes, int) or nbytes <= limit:
        return
    raise OpMemoryLimitError(
        f"{op}: this call would allocate {nbytes} bytes ({_format(nbytes)}), more than the limit of "
        f"{limit} bytes ({_format(limit)}); use smaller inputs (fewer disparities, a smaller image or "
        f"batch), or raise the limit with ltnet.ops.set_memory_limit() or {ENV_VAR}"
    )


# Peak-allocation estimates of the native forward kernels, in bytes, read from csrc/*.cpp. They
# count the outputs, the contiguous copies the kernel makes of strided inputs and, with
# row_buffers=True, the std::vector row buffers each of the (at most torch.get_num_threads())
# parallel tasks holds. s = bytes per element of the dtype, a = bytes of its accumulation type
# (4 for float32 and bfloat16, 8 for float64).


def _sizes(t: torch.Tensor) -> tuple[int, int]:
    element = t.element_size()
    accumulate = 8 if t.dtype == torch.float64 else 4
    return element, accumulate


def _copy_bytes(t: torch.Tensor) -> int:
    # tensor.contiguous() copies a strided input; an input that already is contiguous is reused.
    return 0 if t.is_contiguous() else t.numel() * t.element_size()


def _tasks(rows: int) -> int:
    # Dynamo cannot trace torch.get_num_threads(); while tracing count one task.
    threads = 1 if torch.compiler.is_compiling() else torch.get_num_threads()
    return max(0, min(threads, rows))


def correlation_volumes_bytes(
    feat_left: torch.Tensor, feat_right: torch.Tensor, max_disp: int, row_buffers: bool = True
) -> int:
    """2 B D H W s (corr_left, corr_right) + tasks x (2 C W + 2 W) a. Strided input is read in place."""
    B, C, H, W = feat_left.shape
    s, a = _sizes(feat_left)
    outputs = 2 * B * max_disp * H * W * s
    if not row_buffers or outputs == 0 or C == 0:
        return outputs
    return outputs + _tasks(B * H) * (2 * C * W + 2 * W) * a


def geometry_target_volume_bytes(attn: torch.Tensor, target: torch.Tensor, side: str, row_buffers: bool = True) -> int:
    """B C D H W s (out) + copies of strided attn (B C D H W s) and target (B C H W s); no row buffers."""
    outputs = attn.numel() * attn.element_size()
    if outputs == 0:
        return outputs
    return outputs + _copy_bytes(attn) + _copy_bytes(target)


def topk_soft_argmin_bytes(cost: torch.Tensor, k: int, row_buffers: bool = True) -> int:
    """B H W s (out) + a copy of strided cost (B D H W s) + tasks x row buffers: 4 W a for k = 2
    (the two best values and bins per pixel, while D <= 2^24, or 2^53 for float64, keeps the bins
    exact in the accumulation type), else (k W + k) a + (k W + W) 8."""
    B, D, H, W = cost.shape
    s, a = _sizes(cost)
    outputs = B * H * W * s
    if outputs == 0:
        return outputs
    total = outputs + _copy_bytes(cost)
    if row_buffers:
        top2 = k == 2 and D <= 2 ** (53 if a == 8 else 24)
        per_task = 4 * W * a if top2 else (k * W + k) * a + (k * W + W) * INT64_BYTES
        total += _tasks(B * H) * per_task
    return total


def forward_warp_bytes(disp: torch.Tensor, to: str, rounding: str, row_buffers: bool = True) -> int:
    """2 B H W s (warped, valid) + a copy of strided disp (B H W s) + tasks x (8 W + 2 a (2 W + 1)):
    per source a target column (int64) and a key of 2 a bytes, per target column (and a spare) a key."""
    B, _, H, W = disp.shape
    s, a = _sizes(disp)
    outputs = 2 * B * H * W * s
    if outputs == 0:
        return outputs
    total = outputs + _copy_bytes(disp)
    if row_buffers:
        key = 2 * a  # 64-bit keys for float32 and bfloat16, 128-bit for float64
        total += _tasks(B * H) * (INT64_BYTES * W + key * (2 * W + 1))
    return total
