"""``precision="auto"``: the fastest precision the hardware runs within its accuracy bound, for
inference (:func:`resolve_precision`) and for training and adaptation steps (:func:`autocast_precision`).

bf16 autocast is only fast where the CPU multiplies bfloat16 in hardware: AMX tiles (Sapphire
Rapids and later) or AVX512-BF16 (Cooper Lake, Zen 4). Elsewhere oneDNN emulates it and bf16 is
slower than fp32. Its accuracy bound (within 0.05 px EPE of fp32 on the validation pairs) is
checked by ``tests/test_default_weights.py``; int8 is not offered yet.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

__all__ = [
    "PRECISION_CHOICES",
    "autocast_precision",
    "bf16_hardware",
    "bf16_inference_supported",
    "resolve_precision",
]

# What StereoMatcher, `ltnet predict`, training and adaptation accept; "auto" resolves to one of
# the others.
PRECISION_CHOICES = ("auto", "fp32", "bf16")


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


# What oneDNN's bf16 convolutions need (its own check; emulated where there is no bf16 hardware).
_ONEDNN_BF16_FLAGS = ({"avx512bw", "avx512vl", "avx512dq"}, {"avx_ne_convert"})
BF16_UNSUPPORTED = (
    "precision 'bf16' needs a CPU on which oneDNN runs bf16 convolutions (AVX512 BW/VL/DQ or "
    "AVX-NE-CONVERT); this one has neither: use 'auto' or 'fp32'"
)


def bf16_inference_supported() -> bool:
    """Whether bf16 inference can run here at all (natively or emulated): oneDNN refuses bf16
    convolutions on CPUs without AVX512 BW/VL/DQ or AVX-NE-CONVERT (an AVX2-only CPU, say).

    torch's own probe (what oneDNN checks) first; /proc/cpuinfo where it is missing.
    """
    import torch

    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        flags = _cpu_flags()
        return any(needed <= flags for needed in _ONEDNN_BF16_FLAGS)


def resolve_precision(precision: str) -> tuple[str, str]:
    """(precision to run, why): "auto" becomes "bf16" on bf16 hardware, else "fp32"; an explicit
    precision is returned as given.

    Raises:
        ValueError: precision is not one of :data:`PRECISION_CHOICES`, or is "bf16" on a CPU that
            cannot run it (:func:`bf16_inference_supported`).
    """
    if precision not in PRECISION_CHOICES:
        raise ValueError(f"precision must be one of {PRECISION_CHOICES}, got {precision!r}")
    if precision == "bf16" and not bf16_inference_supported():
        raise ValueError(BF16_UNSUPPORTED)
    if precision != "auto":
        return precision, "asked for"
    feature = bf16_hardware()
    if feature is not None:
        return "bf16", f"this CPU has {feature}: bf16 runs natively, within 0.05 px EPE of fp32"
    return "fp32", "no AMX or AVX512-BF16 on this CPU: bf16 would be emulated, slower than fp32"


def autocast_precision(precision: str, device: torch.device | str) -> str:
    """The autocast precision a training or adaptation step on ``device`` runs: "auto" is bf16 on
    a CUDA device that supports it and on a CPU with bf16 hardware (:func:`resolve_precision`),
    fp32 elsewhere. Emulated bf16 is far slower in training: on an AVX2-only AMD EPYC its first
    3 steps (batch 2 of 256x512) took 540 s, fp32's 10-15 s each.

    Raises:
        ValueError: precision is not one of :data:`PRECISION_CHOICES`.
    """
    import torch

    if precision not in PRECISION_CHOICES:
        raise ValueError(f"precision must be one of {PRECISION_CHOICES}, got {precision!r}")
    if precision != "auto":
        return precision
    if torch.device(device).type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    return resolve_precision("auto")[0]
