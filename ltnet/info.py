"""What decides whether and how fast ltnet runs here (``ltnet info``): :func:`runtime_info`."""

from __future__ import annotations

import platform

import torch

from .model.loading import default_weights_available, packaged_fast_ranges, packaged_metadata
from .precision import onednn_isa_cap, read_cpuinfo, resolve_precision

__all__ = ["model_summary", "runtime_info"]

# The public ops whose native kernels `runtime_info` reports.
_NATIVE_OPS = ("correlation_volumes", "geometry_target_volume", "topk_soft_argmin", "forward_warp")
# CPU flags (from /proc/cpuinfo) that decide which fp32 / bf16 kernels oneDNN can use: x86's,
# then ARM's (aarch64 "Features": NEON, SVE, bf16 and int8 matrix multiply).
CPU_FLAGS = (
    "avx2",
    "fma",
    "avx512f",
    "avx512bw",
    "avx512vl",
    "avx512dq",
    "avx512_vnni",
    "avx512_bf16",
    "avx512_fp16",
    "avx_vnni",
    "avx_ne_convert",
    "amx_tile",
    "amx_bf16",
    "amx_int8",
    "amx_fp16",
    "asimd",
    "asimddp",
    "sve",
    "sve2",
    "bf16",
    "i8mm",
)


def _cpuinfo() -> tuple[str, list[str]]:
    """(CPU model name, the flags of CPU_FLAGS it has) from /proc/cpuinfo; ("", []) elsewhere."""
    model, present = read_cpuinfo()
    return model, [flag for flag in CPU_FLAGS if flag in present]


def model_summary(model: str) -> str:
    """What the packaged weights of ``model`` ("default" or "fast") were measured to give and cost,
    from their release record (the checkpoint's metadata), or that none are shipped. The fast
    model ships one file per search range: each gets its own summary, the widest range first."""
    if model == "fast" and len(ranges := packaged_fast_ranges()) > 1:
        return " | ".join(f"{trained} px: {_summary(packaged_metadata(model, trained))}" for trained in ranges[::-1])
    return _summary(packaged_metadata(model))


def _summary(meta: dict | None) -> str:
    if meta is None:
        return "not shipped (random init)"
    parts = ["shipped" + (" (preliminary)" if meta.get("preliminary") else "")]
    if "validation_score" in meta:
        parts.append(f"validation score {meta['validation_score']} (error against StereoSGBM's, below 1 beats it)")
    if "motorcycle_epe" in meta:
        parts.append(f"Motorcycle EPE {meta['motorcycle_epe']} px (SGBM {meta.get('sgbm_motorcycle_epe', '?')})")
    if "speed" in meta:
        parts.append(str(meta["speed"]))
    return "; ".join(parts)


def runtime_info() -> dict[str, str]:
    """What decides speed and correctness here: versions, kernels, weights, threads, CPU.

    Returns:
        dict of printable values: ``ltnet``, ``torch``, ``built_with_torch``, ``native_kernels``,
        ``default_weights``, ``default_model``, ``fast_model`` (:func:`model_summary`),
        ``threads``, ``cpu``, ``cpu_capability`` (ATen's kernels' level, and
        oneDNN's cap where one is set), ``onednn_isa`` (that cap, or "no cap"), ``cpu_flags``,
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
    cap = onednn_isa_cap()
    return {
        "ltnet": ltnet.__version__,
        "torch": torch.__version__,
        "built_with_torch": str(_extension.BUILT_WITH_TORCH),
        "native_kernels": kernels,
        "default_weights": "shipped" if default_weights_available() else "not shipped (random init)",
        "default_model": model_summary("default"),
        "fast_model": model_summary("fast"),
        "threads": str(torch.get_num_threads()),
        "cpu": cpu_model or platform.processor() or platform.machine(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability() + (f", oneDNN capped at {cap}" if cap else ""),
        "onednn_isa": f"capped at {cap}" if cap else "no cap",
        "cpu_flags": " ".join(flags) if flags else "unknown",
        "auto_precision": "{} ({})".format(*resolve_precision("auto")),
    }
