"""ltnet: the LTNet stereo network on native CPU cost-volume kernels.

The front door::

    import ltnet
    matcher = ltnet.StereoMatcher()                  # the shipped default weights
    disparity = matcher.compute(left, right)         # (H, W) float32, pixels of the left view

Names are imported on first use (``import ltnet`` alone does not import torch, so the command
line starts quickly). ``import ltnet`` does check that the native kernels were built against the
installed torch release, and raises an ImportError naming both versions when they differ; the
kernels themselves load with :mod:`ltnet.ops`.
"""

from __future__ import annotations

import importlib
from typing import Any

from ._extension import check_torch_release as _check_torch_release

__version__ = "0.1.0"

_check_torch_release()

# public name -> the module that defines it (imported when the name is first used)
_EXPORTS = {
    # inference
    "StereoMatcher": "ltnet.inference",
    "load_demo_pair": "ltnet.inference",
    "runtime_info": "ltnet.inference",
    # the network and its weights
    "LTNet": "ltnet.model.ltnet",
    "load_model": "ltnet.model.loading",
    "default_weights_available": "ltnet.model.loading",
    "NoDefaultWeightsWarning": "ltnet.model.loading",
    "PreliminaryWeightsWarning": "ltnet.model.loading",
    "optimize_for_inference": "ltnet.model.optimize",
    # results
    "disparity_metrics": "ltnet.metrics",
    "colorize_disparity": "ltnet.visualize",
    "depth_from_disparity": "ltnet.visualize",
    "export_onnx": "ltnet.export",
}
_SUBMODULES = ("ops", "model", "data", "train", "inference", "metrics", "visualize", "export", "cli")

__all__ = ["__version__", *_EXPORTS, *_SUBMODULES]


def __getattr__(name: str) -> Any:
    if name in _SUBMODULES:
        return importlib.import_module(f"{__name__}.{name}")
    if name not in _EXPORTS:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
