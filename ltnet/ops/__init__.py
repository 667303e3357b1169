"""LTNet's cost-volume operators: native ATen CPU kernels with autograd, plain-torch elsewhere.

Each op checks its arguments, runs the native kernel (torch.ops.ltnet.*) on CPU tensors and its
plain-torch reference (``ltnet.ops.reference``) on any other device, so GPU training uses the
same model code. The contract of each op (shapes, zero fill, ties, rounding, gradients, errors,
the memory limit) is docs/operators.md.
"""

from .._extension import load as _load

_load()

from . import reference  # noqa: E402
from ._limits import (  # noqa: E402
    OpMemoryLimitError,
    check_output_bytes,
    geometry_target_volume_bytes,
    get_memory_limit,
    memory_limit,
    set_memory_limit,
)
from .correlation_volumes import correlation_volumes  # noqa: E402
from .forward_warp import forward_warp  # noqa: E402
from .geometry_target_volume import geometry_target_volume  # noqa: E402
from .topk_soft_argmin import topk_soft_argmin  # noqa: E402

__all__ = [
    "OpMemoryLimitError",
    "check_output_bytes",
    "correlation_volumes",
    "forward_warp",
    "geometry_target_volume",
    "geometry_target_volume_bytes",
    "get_memory_limit",
    "memory_limit",
    "reference",
    "set_memory_limit",
    "topk_soft_argmin",
]
