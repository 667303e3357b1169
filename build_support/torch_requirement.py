"""scikit-build-core metadata provider: the wheel requires torch >= MINIMUM_TORCH.

The kernels use only torch's stable ABI (torch/csrc/stable, torch/headeronly) and are compiled with
TORCH_TARGET_VERSION set to MINIMUM_TORCH (CMakeLists.txt reads both from here), so one build loads
into every torch release from MINIMUM_TORCH on, whichever torch compiled it. MINIMUM_TORCH is the
oldest release whose stable API has everything the kernels call (typed data pointers,
parallel_for, new_empty, contiguous and to, string arguments: all new in 2.10).
"""

from __future__ import annotations

import re
from typing import Any

MINIMUM_TORCH = "2.10"


def _major_minor(version: str) -> tuple[int, int]:
    match = re.match(r"(\d+)\.(\d+)", version)
    if match is None:
        raise ValueError(f"not a torch version: {version!r}")
    return int(match.group(1)), int(match.group(2))


def satisfies(version: str, minimum: str = MINIMUM_TORCH) -> bool:
    """Whether torch ``version`` (e.g. "2.14.1+cu128", "2.15.0a0") is at least ``minimum``'s release."""
    return _major_minor(version) >= _major_minor(minimum)


def target_version_hex(minimum: str = MINIMUM_TORCH) -> str:
    """TORCH_TARGET_VERSION for ``minimum``: major and minor in the top two bytes (torch/csrc/stable/version.h)."""
    major, minor = _major_minor(minimum)
    return f"0x{major:02x}{minor:02x}000000000000"


def requirement(minimum: str = MINIMUM_TORCH) -> str:
    return f"torch>={minimum}"


def dynamic_metadata(settings: dict[str, Any], project: dict[str, Any]) -> dict[str, list[str]]:
    field = settings.get("field", "dependencies")
    return {field: [requirement(), *settings.get("requires", [])]}
