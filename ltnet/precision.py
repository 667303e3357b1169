"""``precision="auto"``: the fastest precision the hardware runs within its accuracy bound, for
inference (:func:`resolve_precision`) and for training and adaptation steps (:func:`autocast_precision`).

bf16 autocast is only fast where the CPU multiplies bfloat16 in hardware: AMX tiles (Sapphire
Rapids and later) or AVX512-BF16 (Cooper Lake, Zen 4). Elsewhere oneDNN emulates it and bf16 is
slower than fp32. Its accuracy bound (within 0.05 px EPE of fp32 on the validation pairs) is
checked by ``tests/model/test_default_weights.py``; int8 is not offered yet.

Every decision follows the instruction set oneDNN will actually run, not only the CPU's flags: a
cap set with ``ONEDNN_MAX_CPU_ISA`` (or the older ``DNNL_MAX_CPU_ISA``) below AVX512_CORE_BF16
makes bf16 emulated (``auto`` picks fp32), below AVX512_CORE refuses bf16 inference
(:func:`onednn_isa_cap`). ``make test-isa`` runs the tests under each cap this CPU allows.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

__all__ = [
    "PRECISION_CHOICES",
    "autocast_precision",
    "bf16_hardware",
    "bf16_inference_supported",
    "bf16_refusal",
    "onednn_isa_cap",
    "parse_cpuinfo",
    "read_cpuinfo",
    "resolve_precision",
]

# What StereoMatcher, `ltnet predict`, training and adaptation accept; "auto" resolves to one of
# the others.
PRECISION_CHOICES = ("auto", "fp32", "bf16")


# ------------------------------------------------------------------------------ CPU flags


def parse_cpuinfo(text: str) -> tuple[str, set[str]]:
    """(CPU model name, feature flags) from the text of Linux's ``/proc/cpuinfo``.

    x86 lists the features on ``flags`` lines ("avx2", "avx512_bf16", "amx_bf16", ...) and names
    the CPU on ``model name``; ARM (aarch64) lists them on ``Features`` lines ("asimd", "bf16",
    "i8mm", "sve", ...) and names the core by ``CPU implementer`` / ``CPU part`` numbers only
    (:data:`ARM_CORES` names the common ones). The first processor's block is read; "" and an
    empty set where the text has neither.
    """
    model, flags = "", set()
    implementer = part = ""
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key, value = key.strip().lower(), value.strip()
        if key in ("flags", "features") and not flags:
            flags = set(value.split())
        elif key in ("model name", "hardware", "cpu model") and not model:
            model = value
        elif key == "cpu implementer" and not implementer:
            implementer = value.lower()
        elif key == "cpu part" and not part:
            part = value.lower()
    if not model and implementer:
        name = ARM_CORES.get((implementer, part))
        model = name or f"ARM implementer {implementer} part {part or '?'}"
    return model, flags


# (CPU implementer, CPU part) of /proc/cpuinfo on ARM -> the core's name (the ones users run).
ARM_CORES = {
    ("0x41", "0xd08"): "ARM Cortex-A72",
    ("0x41", "0xd0b"): "ARM Cortex-A76",
    ("0x41", "0xd0c"): "ARM Neoverse-N1 (e.g. AWS Graviton2)",
    ("0x41", "0xd40"): "ARM Neoverse-V1 (e.g. AWS Graviton3)",
    ("0x41", "0xd42"): "ARM Cortex-A78AE (e.g. NVIDIA Jetson Orin)",
    ("0x41", "0xd49"): "ARM Neoverse-N2",
    ("0x41", "0xd4f"): "ARM Neoverse-V2 (e.g. AWS Graviton4, NVIDIA Grace)",
    ("0x61", "0x022"): "Apple M1 Icestorm",
    ("0x61", "0x023"): "Apple M1 Firestorm",
}


def read_cpuinfo() -> tuple[str, set[str]]:
    """:func:`parse_cpuinfo` of this machine's ``/proc/cpuinfo``; ("", set()) where there is none."""
    try:
        with open("/proc/cpuinfo") as file:
            return parse_cpuinfo(file.read())
    except OSError:  # not Linux
        return "", set()


def _cpu_flags() -> set[str]:
    return read_cpuinfo()[1]


# ---------------------------------------------------------------------- oneDNN's ISA cap

# The environment variables that cap the instruction set oneDNN uses (the first one set and
# non-empty wins, as in oneDNN); their value is case-insensitive, an unknown one is ignored.
ONEDNN_ISA_ENV = ("ONEDNN_MAX_CPU_ISA", "DNNL_MAX_CPU_ISA")
# What each cap lets oneDNN use of what matters here (oneDNN's CPU dispatcher control,
# docs/performance_considerations/dispatcher_control.md; its order: SSE41 < AVX < AVX2 <
# AVX2_VNNI < AVX2_VNNI_2 and AVX2 < AVX512_CORE < AVX512_CORE_VNNI < AVX512_CORE_BF16 <
# AVX10_1_512 < AVX10_1_512_AMX < AVX10_1_512_AMX_FP16):
#   "avx512_core": AVX512 BW/VL/DQ, on which oneDNN runs bf16 convolutions (emulated);
#   "avx2_vnni_2": AVX-NE-CONVERT, the other ISA oneDNN runs bf16 convolutions on;
#   "avx512_bf16": AVX512-BF16 dot products (bf16 natively); "amx_bf16": AMX tiles.
_ONEDNN_CAPS: dict[str, frozenset[str]] = {
    "SSE41": frozenset(),
    "AVX": frozenset(),
    "AVX2": frozenset(),
    "AVX2_VNNI": frozenset(),
    "AVX2_VNNI_2": frozenset({"avx2_vnni_2"}),
    "AVX512_CORE": frozenset({"avx512_core"}),
    "AVX512_CORE_VNNI": frozenset({"avx512_core"}),
    "AVX512_CORE_BF16": frozenset({"avx512_core", "avx512_bf16"}),
    "AVX10_1_512": frozenset({"avx512_core", "avx512_bf16"}),
    "AVX512_CORE_FP16": frozenset({"avx512_core", "avx512_bf16"}),
    "AVX10_1_512_AMX": frozenset({"avx512_core", "avx512_bf16", "amx_bf16"}),
    "AVX512_CORE_AMX": frozenset({"avx512_core", "avx512_bf16", "amx_bf16"}),
    "AVX10_1_512_AMX_FP16": frozenset({"avx512_core", "avx512_bf16", "amx_bf16"}),
    "AVX512_CORE_AMX_FP16": frozenset({"avx512_core", "avx512_bf16", "amx_bf16"}),
    # Newer oneDNN releases: AVX10.2 (bf16, no AMX) and AVX10.2 with AMX-2.
    "AVX10_2_512": frozenset({"avx512_core", "avx512_bf16"}),
    "AVX10_2_512_AMX_2": frozenset({"avx512_core", "avx512_bf16", "amx_bf16"}),
}


def onednn_isa_cap() -> str | None:
    """The cap on oneDNN's instruction set in force (``ONEDNN_MAX_CPU_ISA``, or the older
    ``DNNL_MAX_CPU_ISA``), upper-case, e.g. "AVX2"; None without one ("DEFAULT", unset, or a
    value oneDNN does not know and so ignores).

    oneDNN reads the variable once, at its first use in the process: set it before starting
    Python (``ONEDNN_MAX_CPU_ISA=AVX2 ltnet info``), not from inside a running program.
    """
    for name in ONEDNN_ISA_ENV:
        value = os.environ.get(name, "")
        if value:
            value = value.upper()
            return value if value in _ONEDNN_CAPS else None
    return None


def _cap_allows(feature: str) -> bool:
    """Whether the oneDNN cap in force leaves ``feature`` (a key of :data:`_ONEDNN_CAPS`' sets) usable."""
    cap = onednn_isa_cap()
    return cap is None or feature in _ONEDNN_CAPS[cap]


def _cap_note() -> str:
    cap = onednn_isa_cap()
    name = next((n for n in ONEDNN_ISA_ENV if os.environ.get(n)), ONEDNN_ISA_ENV[0])
    return f"{name}={cap}" if cap else ""


# ----------------------------------------------------------------------------- decisions


def bf16_hardware() -> str | None:
    """The CPU feature that runs bf16 natively ("amx_bf16" or "avx512_bf16") and that oneDNN may
    use under its cap (:func:`onednn_isa_cap`), or None.

    torch's own probes (the CPU's features) come first; /proc/cpuinfo where they are missing.
    An AMX CPU capped at AVX512_CORE_BF16 has "avx512_bf16"; capped below it, None.
    """
    return _bf16_feature(respect_cap=True)


def _bf16_feature(respect_cap: bool) -> str | None:
    import torch

    probes = (("amx_bf16", "_is_amx_tile_supported"), ("avx512_bf16", "_is_avx512_bf16_supported"))
    flags = None
    for feature, probe in probes:
        if respect_cap and not _cap_allows(feature):
            continue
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
BF16_CAPPED = (
    "precision 'bf16' needs a CPU on which oneDNN runs bf16 convolutions (AVX512 BW/VL/DQ or "
    "AVX-NE-CONVERT); {cap} keeps oneDNN below both: use 'auto' or 'fp32', or raise the cap"
)


def bf16_inference_supported() -> bool:
    """Whether bf16 inference can run here at all (natively or emulated): oneDNN refuses bf16
    convolutions on CPUs without AVX512 BW/VL/DQ or AVX-NE-CONVERT (an AVX2-only CPU, say), and
    under a cap below AVX512_CORE (and other than AVX2_VNNI_2) (:func:`onednn_isa_cap`).

    torch's own probe first; /proc/cpuinfo where it is missing.
    """
    import torch

    if not (_cap_allows("avx512_core") or _cap_allows("avx2_vnni_2")):
        return False
    try:
        supported = bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        flags = _cpu_flags()
        supported = any(needed <= flags for needed in _ONEDNN_BF16_FLAGS)
    if supported and not _cap_allows("avx512_core"):
        # Capped at AVX2_VNNI_2: only AVX-NE-CONVERT is left to run bf16 on.
        supported = "avx_ne_convert" in _cpu_flags()
    return supported


def bf16_refusal() -> str:
    """Why bf16 inference is refused (:func:`bf16_inference_supported` False): the oneDNN cap
    where it keeps oneDNN below AVX512_CORE (:data:`BF16_CAPPED`), else the CPU (:data:`BF16_UNSUPPORTED`)."""
    capped = onednn_isa_cap() is not None and not _cap_allows("avx512_core")
    return BF16_CAPPED.format(cap=_cap_note()) if capped else BF16_UNSUPPORTED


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
        raise ValueError(bf16_refusal())
    if precision != "auto":
        return precision, "asked for"
    feature = bf16_hardware()
    if feature is not None:
        return "bf16", f"this CPU has {feature}: bf16 runs natively, within 0.05 px EPE of fp32"
    cap = _cap_note()
    if cap and _bf16_feature(respect_cap=False) is not None:
        return "fp32", f"{cap} leaves oneDNN no AMX or AVX512-BF16: bf16 would be emulated, slower than fp32"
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
