"""ltnet: the LTNet stereo network on native CPU cost-volume kernels.

The front door::

    import ltnet
    matcher = ltnet.StereoMatcher()                  # the shipped default weights
    disparity = matcher.compute(left, right)         # (H, W) float32, pixels of the left view
    ltnet.predict_folder("lefts/", "rights/", "out/", matcher, outputs=("png", "npy"))
    ltnet.adapt_to_folder("lefts/", "rights/", "runs/rig")   # fine-tune on them, no ground truth

Names are imported on first use (``import ltnet`` alone does not import torch, so the command
line starts quickly). ``import ltnet`` does check that the installed torch is new enough for the
native kernels (they use torch's stable ABI, so any torch from the oldest release they target on
loads them), and raises an ImportError naming both versions when it is older; the kernels
themselves load with :mod:`ltnet.ops`.
"""

from __future__ import annotations

from ._extension import check_torch_version as _check_torch_version
from ._lazy import lazy_exports
from ._version import __version__

_check_torch_version()

# public name -> the module that defines it (imported when the name is first used)
_EXPORTS = {
    # inference
    "StereoMatcher": "ltnet.inference",
    "predict_folder": "ltnet.predict",
    "runtime_info": "ltnet.info",
    "check_pair_order": "ltnet.pair_order",
    "SwappedPairWarning": "ltnet.pair_order",
    # prediction I/O
    "read_pair": "ltnet.io.pairs",
    "pair_folders": "ltnet.io.pairs",
    "find_pairs": "ltnet.io.pairs",
    "read_pair_list": "ltnet.io.pairs",
    "Calibration": "ltnet.io.calibration",
    "read_calibration": "ltnet.io.calibration",
    "depth_from_disparity": "ltnet.io.calibration",
    "write_outputs": "ltnet.io.outputs",
    "predict_video": "ltnet.io.video",
    "load_demo_pair": "ltnet.io.demo",
    # the network and its weights
    "LTNet": "ltnet.model.ltnet",
    "load_model": "ltnet.model.loading",
    "default_weights_available": "ltnet.model.loading",
    "NoDefaultWeightsWarning": "ltnet.model.loading",
    "PreliminaryWeightsWarning": "ltnet.model.loading",
    "optimize_for_inference": "ltnet.model.optimize",
    # self-supervised adaptation to the user's camera (no ground truth)
    "adapt_to_folder": "ltnet.train.adapt_folder",
    "adapt_to_pair": "ltnet.adapt",
    # results
    "disparity_metrics": "ltnet.metrics",
    "colorize_disparity": "ltnet.visualize",
    "export_onnx": "ltnet.export",
}
_SUBMODULES = (
    "ops",
    "model",
    "data",
    "train",
    "inference",
    "predict",
    "io",
    "info",
    "metrics",
    "visualize",
    "export",
    "cli",
)

__all__ = ["__version__", *_EXPORTS, *_SUBMODULES]

__getattr__, __dir__ = lazy_exports(globals(), _EXPORTS, _SUBMODULES)
