"""What decides whether and how fast ltnet runs here (``ltnet info``): :func:`runtime_info`."""

from __future__ import annotations

import platform

import torch

from .model.loading import default_weights_available
from .precision import resolve_precision

__all__ = ["runtime_info"]

# The public ops whose native kernels `runtime_info` reports.
_NATIVE_OPS = ("correlation_volumes", "geometry_target_volume", "topk_soft_argmin", "forward_warp")
# CPU flags (from /proc/cpuinfo) that decide which fp32 / bf16 kernels oneDNN can use.
_CPU_FLAGS = (
    "avx2",
    "avx512f",
    "avx512bw",
    "avx512vl",
    "avx512_vnni",
    "avx512_bf16",
    "avx512_fp16",
    "amx_tile",
    "amx_bf16",
    "amx_int8",
    "amx_fp16",
)


def _cpuinfo() -> tuple[str, list[str]]:
    """(CPU model name, the flags of _CPU_FLAGS it has) from /proc/cpuinfo; ("", []) elsewhere."""
    model, present = "", set()
    try:
        with open("/proc/cpuinfo") as file:
            for line in file:
                key, _, value = line.partition(":")
                if key.strip() == "model name" and not model:
                    model = value.strip()
                elif key.strip() == "flags":
                    present = set(value.split())
                    break
    except OSError:  # not Linux
        pass
    return model, [flag for flag in _CPU_FLAGS if flag in present]


def runtime_info() -> dict[str, str]:
    """What decides speed and correctness here: versions, kernels, weights, threads, CPU.

    Returns:
        dict of printable values: ``ltnet``, ``torch``, ``built_with_torch``, ``native_kernels``,
        ``default_weights``, ``threads``, ``cpu``, ``cpu_capability``, ``cpu_flags``,
        ``auto_precision`` (what ``precision="auto"`` runs here, and why).
    """
    import ltnet

    from . import _extension

    try:
        from . import ops  # noqa: F401  (loads the kernels)

        present = [name for name in _NATIVE_OPS if hasattr(torch.ops.ltnet, name)]
        missing = [name for name in _NATIVE_OPS if name not in present]
        kernels = "loaded" if not missing else f"missing {', '.join(missing)}"
    except ImportError as error:
        kernels = f"not loaded ({error})"
    cpu_model, flags = _cpuinfo()
    return {
        "ltnet": ltnet.__version__,
        "torch": torch.__version__,
        "built_with_torch": str(_extension.BUILT_WITH_TORCH),
        "native_kernels": kernels,
        "default_weights": "shipped" if default_weights_available() else "not shipped (random init)",
        "threads": str(torch.get_num_threads()),
        "cpu": cpu_model or platform.processor() or platform.machine(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "cpu_flags": " ".join(flags) if flags else "unknown",
        "auto_precision": "{} ({})".format(*resolve_precision("auto")),
    }
