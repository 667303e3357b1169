"""Training: the loss, the trainer (Adam, the loop, DDP) and its parts, configuration,
evaluation and cross-validation, and the two-stage distillation.

Submodules: :mod:`~ltnet.train.losses`, :mod:`~ltnet.train.trainer`, :mod:`~ltnet.train.objectives`,
:mod:`~ltnet.train.scorers`, :mod:`~ltnet.train.distributed`, :mod:`~ltnet.train.data`,
:mod:`~ltnet.train.schedules`, :mod:`~ltnet.train.checkpoints`, :mod:`~ltnet.train.run_log`,
:mod:`~ltnet.train.config`, :mod:`~ltnet.train.evaluate`, :mod:`~ltnet.train.distill`,
:mod:`~ltnet.train.commands` (the ``ltnet train / evaluate / distill / teacher-labels /
cross-validate`` commands).
"""

from .config import DistillConfig, TrainConfig, make_config, make_distill_config
from .distill import TeacherLabelDataset, generate_teacher_labels, make_teacher, run_distillation, sgbm_disparity
from .evaluate import CrossValidationResult, EvaluationResult, cross_validate, evaluate, evaluate_model
from .losses import LOSS_WEIGHTS, OUTPUT_NAMES, LTNetLoss
from .objectives import Objective, SupervisedObjective
from .scorers import DisparityScorer, Scorer
from .trainer import Trainer, build_model

__all__ = [
    "TrainConfig",
    "DistillConfig",
    "make_config",
    "make_distill_config",
    "LTNetLoss",
    "LOSS_WEIGHTS",
    "OUTPUT_NAMES",
    "Trainer",
    "build_model",
    "Objective",
    "SupervisedObjective",
    "Scorer",
    "DisparityScorer",
    "EvaluationResult",
    "CrossValidationResult",
    "evaluate",
    "evaluate_model",
    "cross_validate",
    "TeacherLabelDataset",
    "generate_teacher_labels",
    "make_teacher",
    "sgbm_disparity",
    "run_distillation",
]
