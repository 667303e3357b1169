"""What this CPU (under the oneDNN cap in force) can run, for the suite's bf16 markers: a plain
module (not a conftest), so that a test can import it by a name no other file of tests/ has."""

from __future__ import annotations

import functools

import torch


def bf16_inference_skip_reason() -> str | None:
    """Why a ``bf16_inference`` test cannot run here, or None: what
    :func:`ltnet.precision.bf16_inference_supported` says, under the oneDNN cap in force
    (``ONEDNN_MAX_CPU_ISA``, as ``make test-isa`` sets it), not only the CPU's flags."""
    import ltnet.precision

    if ltnet.precision.bf16_inference_supported():
        return None
    cap = ltnet.precision.onednn_isa_cap()
    if cap is not None:
        return f"bf16 inference: ONEDNN_MAX_CPU_ISA={cap} keeps oneDNN below AVX512_CORE (oneDNN refuses it)"
    return "bf16 inference: this CPU has neither AVX512 BW/VL/DQ nor AVX-NE-CONVERT (oneDNN refuses it)"


@functools.cache
def bf16_training_skip_reason() -> str | None:
    """Why a ``bf16_training`` test cannot run here, or None: one convolution's forward and
    backward under CPU bf16 autocast, tried. It runs wherever bf16 inference does and, emulated,
    on AVX2-only CPUs too; oneDNN builds that run bf16 forward only (AVX2-VNNI-2 CPUs in some
    torch releases) raise, and so would a cap that oneDNN and torch disagree about."""
    try:
        conv = torch.nn.Conv2d(3, 4, 3)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = conv(torch.rand(1, 3, 8, 8))
        out.float().sum().backward()
    except RuntimeError as error:
        return f"bf16 training: bf16 autocast's backward does not run here ({error})"
    if out.dtype != torch.bfloat16:
        return "bf16 training: CPU autocast does not run convolutions in bfloat16 here"
    return None
