"""Training: the loss, the trainer and its parts, configuration, evaluation and cross-validation,
and the two-stage distillation.

Submodules:

- :mod:`~ltnet.train.config`: :class:`TrainConfig` / :class:`DistillConfig`, TOML files;
- :class:`LTNetLoss`, the paper's loss (defined in :mod:`ltnet.losses`);
- :mod:`~ltnet.train.trainer`: :class:`Trainer` (Adam, the loop, DDP, signals) and :func:`build_model`;
- :mod:`~ltnet.train.objectives`: what the trainer minimises (:class:`SupervisedObjective`);
- :mod:`~ltnet.train.scorers`: how it validates and keeps ``best.pt`` (:class:`DisparityScorer`);
- :mod:`~ltnet.train.distributed`: the torchrun process group and the device;
- :mod:`~ltnet.train.data`: the training and validation sets and their seeded order;
- :mod:`~ltnet.train.schedules`: learning-rate schedules;
- :mod:`~ltnet.train.checkpoints`: the checkpoint files, their format, resuming;
- :mod:`~ltnet.train.run_log`: ``log.csv``, ``val.csv``, JSON files, progress bar, TensorBoard;
- :mod:`~ltnet.train.evaluate`: evaluation; :mod:`~ltnet.train.cross_validate`: k-fold cross-validation;
- :mod:`~ltnet.train.validation`: the validation pairs and the score that choose the shipped weights;
- :mod:`~ltnet.train.distill`: teacher labels and the two-stage distillation;
- :mod:`~ltnet.train.adapt_folder`: self-supervised adaptation to a folder of pairs (``ltnet adapt``).

The commands that run these are :mod:`ltnet.cli` (one module per command).

The names below are imported on first use, so the command line can build its parsers (they read
:mod:`~ltnet.train.config`) without importing torch.
"""

from __future__ import annotations

from .._lazy import lazy_exports

# name -> submodule that defines it. The function ``evaluate`` is not among them: the name is
# the submodule :mod:`ltnet.train.evaluate` (use ``ltnet.train.evaluate.evaluate``).
_EXPORTS = {
    "TrainConfig": ".config",
    "DistillConfig": ".config",
    "make_config": ".config",
    "make_distill_config": ".config",
    "LTNetLoss": "ltnet.losses.supervised",
    "LOSS_WEIGHTS": "ltnet.losses.supervised",
    "OUTPUT_NAMES": "ltnet.losses.supervised",
    "Trainer": ".trainer",
    "build_model": ".trainer",
    "Objective": ".objectives",
    "SupervisedObjective": ".objectives",
    "Scorer": ".scorers",
    "DisparityScorer": ".scorers",
    "EvaluationResult": ".evaluate",
    "CrossValidationResult": ".cross_validate",
    "evaluate_model": ".evaluate",
    "cross_validate": ".cross_validate",
    "TeacherLabelDataset": ".distill",
    "generate_teacher_labels": ".distill",
    "make_teacher": ".distill",
    "sgbm_disparity": "ltnet.sgbm",
    "run_distillation": ".distill",
}

__all__ = list(_EXPORTS)

__getattr__, __dir__ = lazy_exports(globals(), _EXPORTS)
