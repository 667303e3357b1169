"""The losses: supervised (:mod:`~ltnet.losses.supervised`, the paper's smooth-L1 over the
network's outputs) and self-supervised (:mod:`~ltnet.losses.photometric`, each view rebuilt from
the other), used by training (:mod:`ltnet.train`) and by test-time adaptation (:mod:`ltnet.adapt`).
"""

from __future__ import annotations

from .photometric import SelfSupervisedLoss, masked_mean, photometric_error, reconstruct
from .supervised import LOSS_WEIGHTS, OUTPUT_NAMES, SMOOTH_L1_BETA, LTNetLoss, smooth_l1

__all__ = [
    "LTNetLoss",
    "OUTPUT_NAMES",
    "LOSS_WEIGHTS",
    "SMOOTH_L1_BETA",
    "smooth_l1",
    "SelfSupervisedLoss",
    "photometric_error",
    "reconstruct",
    "masked_mean",
]
