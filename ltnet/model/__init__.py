"""The LTNet network, its building blocks, its facts (:mod:`~ltnet.model.constants`) and the one
checkpoint loader (:func:`~ltnet.model.loading.load_model`).

The names below are imported on first use, so ``ltnet.model.constants`` can be read without
importing torch (the command line builds its parsers from it).
"""

from __future__ import annotations

from .._lazy import lazy_exports

# name -> submodule that defines it
_EXPORTS = {
    "LTNet": ".ltnet",
    "load_model": ".loading",
    "load_published": ".loading",
    "load_saved": ".loading",
    "load_weights_into": ".loading",
    "default_weights_available": ".loading",
    "NoDefaultWeightsWarning": ".loading",
    "PreliminaryWeightsWarning": ".loading",
    "MobileNetV2Backbone": ".backbone",
    "imagenet_state_dict_to_backbone": ".backbone",
    "load_imagenet_weights": ".backbone",
    "optimize_for_inference": ".optimize",
    "SIZE_MULTIPLE": ".constants",
    "DISP_MULTIPLE": ".constants",
    "DEFAULT_MAX_DISP": ".constants",
    "WARP_ROUNDINGS": ".constants",
    "PRECISIONS": ".constants",
    "IMAGENET_MEAN": ".constants",
    "IMAGENET_STD": ".constants",
}

__all__ = list(_EXPORTS)

__getattr__, __dir__ = lazy_exports(globals(), _EXPORTS)
