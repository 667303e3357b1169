"""The training commands' parsers and handlers, now in :mod:`ltnet.cli` (one module per command:
:mod:`ltnet.cli.train`, :mod:`~ltnet.cli.evaluate`, :mod:`~ltnet.cli.distill`,
:mod:`~ltnet.cli.teacher_labels`, :mod:`~ltnet.cli.cross_validate`, :mod:`~ltnet.cli.adapt`; their
shared options in :mod:`ltnet.cli.options` and :mod:`ltnet.cli.training`). The names stay
importable from here.
"""

from __future__ import annotations

from ltnet.cli.adapt import add_adapt_parser, run_adapt
from ltnet.cli.cross_validate import add_cross_validate_parser, run_cross_validate
from ltnet.cli.distill import add_distill_parser, run_distill
from ltnet.cli.evaluate import add_evaluate_parser, run_evaluate
from ltnet.cli.teacher_labels import add_teacher_labels_parser, run_teacher_labels
from ltnet.cli.train import add_train_parser, run_train
from ltnet.cli.training import (
    IMAGENET_WEIGHTS_ENV,
    IMAGENET_WEIGHTS_FILE,
    config_from_args,
    resolve_imagenet_weights,
)

__all__ = [
    "add_train_parser",
    "add_evaluate_parser",
    "add_distill_parser",
    "add_teacher_labels_parser",
    "add_cross_validate_parser",
    "add_adapt_parser",
    "run_train",
    "run_evaluate",
    "run_distill",
    "run_teacher_labels",
    "run_cross_validate",
    "run_adapt",
    "config_from_args",
    "resolve_imagenet_weights",
    "IMAGENET_WEIGHTS_ENV",
    "IMAGENET_WEIGHTS_FILE",
]
