"""``precision="auto"``: the fastest inference precision this CPU runs within its accuracy bound.

bf16 autocast is only fast where the CPU multiplies bfloat16 in hardware: AMX tiles (Sapphire
Rapids and later) or AVX512-BF16 (Cooper Lake, Zen 4). Elsewhere oneDNN emulates it and bf16 is
slower than fp32. Its accuracy bound (within 0.05 px EPE of fp32 on the validation pairs) is
checked by ``tests/test_default_weights.py``; int8 is not offered yet.
"""

from __future__ import annotations

__all__ = ["INFERENCE_PRECISIONS", "bf16_hardware", "resolve_precision"]

# What StereoMatcher and `ltnet predict` accept; "auto" resolves to one of the others.
INFERENCE_PRECISIONS = ("auto", "fp32", "bf16")


def _cpu_flags() -> set[str]:
    try:
        with open("/proc/cpuinfo") as file:
            for line in file:
                key, _, value = line.partition(":")
                if key.strip() == "flags":
                    return set(value.split())
    except OSError:  # not Linux
        pass
    return set()


def bf16_hardware() -> str | None:
    """The CPU feature that runs bf16 natively ("amx_bf16" or "avx512_bf16"), or None.

    torch's own probes (what oneDNN will use) come first; /proc/cpuinfo where they are missing.
    """
    import torch

    probes = (("amx_bf16", "_is_amx_tile_supported"), ("avx512_bf16", "_is_avx512_bf16_supported"))
    flags = None
    for feature, probe in probes:
        check = getattr(torch.cpu, probe, None)
        if check is not None:
            if check():
                return feature
            continue
        flags = _cpu_flags() if flags is None else flags
        if feature in flags:
            return feature
    return None


def resolve_precision(precision: str) -> tuple[str, str]:
    """(precision to run, why): "auto" becomes "bf16" on bf16 hardware, else "fp32"; an explicit
    precision is returned as given.

    Raises:
        ValueError: precision is not one of :data:`INFERENCE_PRECISIONS`.
    """
    if precision not in INFERENCE_PRECISIONS:
        raise ValueError(f"precision must be one of {INFERENCE_PRECISIONS}, got {precision!r}")
    if precision != "auto":
        return precision, "asked for"
    feature = bf16_hardware()
    if feature is not None:
        return "bf16", f"this CPU has {feature}: bf16 runs natively, within 0.05 px EPE of fp32"
    return "fp32", "no AMX or AVX512-BF16 on this CPU: bf16 would be emulated, slower than fp32"
