"""The validation set and its score, now :mod:`ltnet.train.validation` (the pairs, SGBM's
references, the score that chooses the shipped weights); this module keeps the names the
benchmarks imported from here. ``python -m bench.checkpoints`` scores weights files with it.
"""

from __future__ import annotations

from ltnet.train.validation import (
    OAKD_SGBM_RANGE,
    PAIR_NAMES,
    SCENEFLOW_MAX_DISP,
    ValidationPair,
    default_oakd_dir,
    default_shared_dir,
    fill_from_background,
    load_pairs,
    oakd_pairs,
    oakd_sgbm,
    pair_metrics,
    photometric_error,
    sgbm_reference,
)

__all__ = [
    "ValidationPair",
    "fill_from_background",
    "load_pairs",
    "oakd_pairs",
    "oakd_sgbm",
    "photometric_error",
    "sgbm_reference",
    "score",
    "PAIR_NAMES",
    "OAKD_SGBM_RANGE",
    "SCENEFLOW_MAX_DISP",
    "SHARED",
    "OAKD_DEFAULT",
]

# The old names: ``score`` is the per-pair metrics (the validation score is
# ltnet.train.validation.validation_score); the folders as they were read at import.
score = pair_metrics
SHARED = default_shared_dir()
OAKD_DEFAULT = default_oakd_dir()
