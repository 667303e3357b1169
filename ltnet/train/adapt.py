"""Test-time adaptation: a few self-supervised Adam steps on one stereo pair, then its disparity.

The network adapts to the camera and scene in front of it (MADNet's online adaptation, with
Monodepth's photometric loss, :mod:`ltnet.train.photometric`): for ``steps`` iterations the
disparity of the current weights is scored by how well it rebuilds each view from the other, and
Adam moves the chosen weights to lower that score. The model runs in eval mode throughout, so
BatchNorm keeps its trained statistics (one pair is far too little to estimate new ones), with
gradients on. The caller's model is never modified: the steps run on a copy.

A guard rail keeps the result from drifting: the weights of every step are scored on a fixed
check, the photometric error on the pixels the starting prediction keeps (inside the image,
not occluded, as the loss masks them), and the best weights seen are returned; the start is
one of the candidates, so the result is never worse than the start by that measure.

Shape letters: B batch, H x W image (any size: padding to the network's multiples of 32 is done
here, as :meth:`ltnet.inference.StereoMatcher.compute` does).

Example:
    >>> from ltnet.inference import load_model
    >>> model = load_model()                                   # doctest: +SKIP
    >>> result = adapt_to_pair(model, left, right, steps=30)   # doctest: +SKIP
    >>> result.disp.shape, result.record.best_step             # doctest: +SKIP
    (torch.Size([1, 1, 375, 450]), 30)
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn
import torch.nn.functional as F

from ltnet.model.constants import COST_SCALE, IMAGENET_MEAN, IMAGENET_STD, pad_to_network
from ltnet.precision import PRECISION_CHOICES, autocast_precision

from .config import AdaptConfig
from .photometric import SelfSupervisedLoss, masked_mean, photometric_error, reconstruct

__all__ = [
    "PARAMETER_SETS",
    "DEFAULT_STEPS",
    "DEFAULT_LR",
    "DEFAULT_PRECISION",
    "DEFAULT_PARAMETERS",
    "default_loss",
    "AdaptationRecord",
    "AdaptationResult",
    "adapt_to_pair",
    "prepare_pair",
    "sgbm_anchors",
    "adapt_to_folder",
    "START_WEIGHTS",
    "ADAPTED_WEIGHTS",
]

# Which LTNet modules adapt, by name (the state_dict prefixes). Frozen modules before the first
# adapted one need no backward: the later the set starts, the cheaper a step.
PARAMETER_SETS: dict[str, tuple[str, ...] | None] = {
    # Every parameter.
    "all": None,
    # Everything after the feature extractor (MobileNetV2, its decoder and the image stems).
    "after_backbone": (
        "conv",
        "desc",
        "corr_stem",
        "semantic",
        "agg",
        "hourglass_fusion",
        "consis_refinement",
        "spx",
        "spx_2",
        "spx_4",
        "refinement",
    ),
    # The 1/4 left-right refinement, the superpixel upsampling and the full-resolution refinement.
    "after_cost": ("consis_refinement", "spx", "spx_2", "spx_4", "refinement"),
    # The full-resolution refinement only.
    "final_refinement": ("refinement",),
}
# The defaults, chosen by `python -m bench.adapt --choices` (README, "Test-time adaptation").
DEFAULT_STEPS = 30
DEFAULT_LR = 5e-5
DEFAULT_PRECISION = "auto"  # bf16 where the hardware runs it natively
DEFAULT_PARAMETERS = "all"
# Weight of the SGBM anchors in the default loss (smooth-L1 per anchored pixel).
DEFAULT_ANCHOR_WEIGHT = 0.1
# Weight of the pull of the pixels the photometric term drops (occluded, outside the other view)
# towards the background fill of their row: the one choice of bench.adapt's table that lowered
# EPE and bad-3 on both pairs (docs/adaptation.md).
DEFAULT_FILL_WEIGHT = 0.01
# anchor="sgbm": SGBM's search range is this quantile of the starting prediction times the
# margin, rounded up to SGBM's multiple.
SGBM_ANCHOR = "sgbm"
DEFAULT_ANCHOR = SGBM_ANCHOR
ANCHOR_RANGE_QUANTILE = 0.995
ANCHOR_RANGE_MARGIN = 1.2
SGBM_RANGE_MULTIPLE = 16
# Right-view disparities come at 1/4 resolution; upsampled like this to full resolution.
_RIGHT_UPSAMPLE_MODE = "bilinear"
# Inputs may exceed [0, 1] by float rounding of a conversion, not more.
_RANGE_SLACK = 1e-3


def default_loss() -> SelfSupervisedLoss:
    """The loss :func:`adapt_to_pair` uses when none is given (chosen by ``bench.adapt``)."""
    return SelfSupervisedLoss(anchors=DEFAULT_ANCHOR_WEIGHT, fill=DEFAULT_FILL_WEIGHT)


@dataclass
class AdaptationRecord:
    """What happened during :func:`adapt_to_pair`.

    Attributes:
        loss: total loss of each step (of the weights before that step's update).
        parts: each step's loss components (see :class:`SelfSupervisedLoss`).
        check: the guard's measure (mean photometric error on the fixed pixels) of the weights
            after 0, 1, ..., steps updates (steps + 1 values; the first is the start).
        best_step: the number of updates of the weights the result comes from (0 = the start).
        seconds_per_step: wall time of each step (forward, loss, backward, update).
        setup_seconds: copying the model and preparing the inputs.
        final_seconds: the last forward (the weights after the last update).
        diverged_at: the step whose loss was not finite (adaptation stopped there; the guard's
            choice comes from the steps before), or None.
        parameters: the parameter set that adapted (a :data:`PARAMETER_SETS` key).
        trainable: how many scalars adapted.
        precision: "fp32" or "bf16" (what ran; "auto" resolved).
        lr: the learning rate.
    """

    loss: list[float] = field(default_factory=list)
    parts: list[dict[str, float]] = field(default_factory=list)
    check: list[float] = field(default_factory=list)
    best_step: int = 0
    seconds_per_step: list[float] = field(default_factory=list)
    setup_seconds: float = 0.0
    final_seconds: float = 0.0
    diverged_at: int | None = None
    parameters: str = DEFAULT_PARAMETERS
    trainable: int = 0
    precision: str = DEFAULT_PRECISION
    lr: float = DEFAULT_LR

    @property
    def total_seconds(self) -> float:
        """Setup, every step and the final forward."""
        return self.setup_seconds + sum(self.seconds_per_step) + self.final_seconds


@dataclass
class AdaptationResult:
    """The output of :func:`adapt_to_pair`.

    Attributes:
        disp: (B, 1, H, W) float32 left disparity in pixels, >= 0, of the chosen weights, at the
            input size.
        record: the :class:`AdaptationRecord`.
        model: the adapted copy (eval mode, gradients off), holding the chosen weights; use it
            for further frames of the same camera. With ``optimize`` its BatchNorms are folded
            (``nn.Identity``), so its state_dict is not a plain LTNet checkpoint.
    """

    disp: torch.Tensor
    record: AdaptationRecord
    model: nn.Module


# ------------------------------------------------------------------------------------ inputs


def _check_images(left: object, right: object) -> None:
    fn = "adapt_to_pair"
    for name, image in (("left", left), ("right", right)):
        if not isinstance(image, torch.Tensor):
            raise TypeError(f"{fn}: {name} must be a tensor (B, 3, H, W) in [0, 1], got {type(image).__name__}")
        if image.dim() != 4 or image.shape[1] != 3:
            raise ValueError(f"{fn}: {name} must be (B, 3, H, W) RGB in [0, 1], got {tuple(image.shape)}")
        if not image.is_floating_point():
            raise TypeError(
                f"{fn}: {name} must be a floating tensor in [0, 1] (divide uint8 by 255), got {image.dtype}"
            )
        if image.shape[0] < 1 or min(image.shape[-2:]) < 2:
            raise ValueError(f"{fn}: {name} must hold at least one 2 x 2 image, got {tuple(image.shape)}")
        if not bool(torch.isfinite(image).all()):
            raise ValueError(f"{fn}: {name} contains NaN or infinite values")
        low, high = float(image.min()), float(image.max())
        if low < -_RANGE_SLACK or high > 1 + _RANGE_SLACK:
            raise ValueError(f"{fn}: {name} must be in [0, 1], got values in [{low:g}, {high:g}]")
    if right.shape != left.shape:
        raise ValueError(f"{fn}: right must have the shape of left {tuple(left.shape)}, got {tuple(right.shape)}")


def prepare_pair(left: torch.Tensor, right: torch.Tensor, max_disp: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The network's input for a pair: ImageNet-normalised, padded right and bottom by
    replicating the border (what :meth:`ltnet.inference.StereoMatcher.compute` feeds it).

    Args:
        left: (B, 3, H, W) RGB in [0, 1].
        right: (B, 3, H, W) RGB in [0, 1].
        max_disp: the network's range, pixels (the padded width is at least this).

    Returns:
        (left, right), each (B, 3, Hp, Wp) float32, Hp and Wp multiples of 32.
    """
    mean = torch.tensor(IMAGENET_MEAN, device=left.device).view(1, 3, 1, 1)
    std = torch.tensor(IMAGENET_STD, device=left.device).view(1, 3, 1, 1)
    return tuple(pad_to_network((image.float() - mean) / std, max_disp) for image in (left, right))


# -------------------------------------------------------------------------------- parameters


def sgbm_anchors(left: torch.Tensor, right: torch.Tensor, start: torch.Tensor) -> torch.Tensor:
    """Sparse anchors from OpenCV StereoSGBM: its disparities that pass a left-right check.

    The search range comes from the network's own starting prediction (its high percentile,
    with a margin, rounded up to SGBM's multiple of 16): SGBM leaves the first ``range``
    columns empty, so a range far above the scene's disparities costs anchors.

    Args:
        left: (B, 3, H, W) RGB in [0, 1].
        right: (B, 3, H, W) RGB in [0, 1].
        start: (B, 1, H, W) the starting disparity estimate, pixels.

    Returns:
        (B, 1, H, W) float32 anchors in pixels, inf where SGBM or its check fails.
    """
    from .distill import sgbm_disparity

    anchors = []
    for b in range(left.shape[0]):
        high = float(torch.quantile(start[b].float().flatten(), ANCHOR_RANGE_QUANTILE))
        search = max(
            SGBM_RANGE_MULTIPLE, math.ceil(high * ANCHOR_RANGE_MARGIN / SGBM_RANGE_MULTIPLE) * SGBM_RANGE_MULTIPLE
        )
        images = [
            (image[b].permute(1, 2, 0).clamp(0, 1) * 255).round().to(torch.uint8).cpu().numpy()
            for image in (left, right)
        ]
        anchors.append(torch.from_numpy(sgbm_disparity(images[0], images[1], search)))
    return torch.stack(anchors)[:, None].to(left.device)


def _select_parameters(model: nn.Module, parameters: str) -> list[nn.Parameter]:
    """Turn gradients on for the set's parameters and off for the others; return the former."""
    if parameters not in PARAMETER_SETS:
        raise ValueError(f"adapt_to_pair: parameters must be one of {tuple(PARAMETER_SETS)}, got {parameters!r}")
    modules = PARAMETER_SETS[parameters]
    chosen = []
    for name, parameter in model.named_parameters():
        adapt = modules is None or name.split(".", 1)[0] in modules
        parameter.requires_grad_(adapt)
        if adapt:
            chosen.append(parameter)
    if not chosen:
        raise ValueError(f"adapt_to_pair: the model has no parameters in the set {parameters!r}")
    return chosen


# ------------------------------------------------------------------------------- adaptation


def adapt_to_pair(
    model: nn.Module,
    left: torch.Tensor,
    right: torch.Tensor,
    *,
    steps: int = DEFAULT_STEPS,
    lr: float = DEFAULT_LR,
    precision: str = DEFAULT_PRECISION,
    loss: SelfSupervisedLoss | None = None,
    parameters: str = DEFAULT_PARAMETERS,
    weight_change_penalty: float = 0.0,
    guard: bool = True,
    anchor: torch.Tensor | str | None = DEFAULT_ANCHOR,
    optimize: bool = True,
    callback: Callable[[int, torch.Tensor, float], None] | None = None,
) -> AdaptationResult:
    """Adapt a copy of ``model`` to one pair by self-supervised Adam steps; return its disparity.

    Each step: the network's disparities of both views (:meth:`ltnet.model.LTNet.forward_views`;
    the right one at 1/4 resolution, upsampled bilinearly), the loss of the pair, one Adam step
    on the chosen parameters. Then one more forward gives the disparity of the last weights.

    Args:
        model: an :class:`ltnet.model.LTNet` (any mode; it is copied, and the copy runs in eval
            mode so BatchNorm statistics stay frozen). Not modified.
        left: (B, 3, H, W) left image, RGB in [0, 1] (not normalised), any H, W >= 2.
        right: (B, 3, H, W) right image, same kind.
        steps: Adam steps, >= 0 (0: the model's own prediction). Default: 30.
        lr: Adam's learning rate, > 0. Default: 5e-5.
        precision: "fp32", "bf16" for the forward and backward under bfloat16 autocast (the
            weights, Adam and the loss stay float32), or "auto": bf16 where the images' device
            runs it natively (:func:`ltnet.precision.autocast_precision`). Default: "auto".
        loss: the self-supervised loss. Default: :func:`default_loss`.
        parameters: which modules adapt, a :data:`PARAMETER_SETS` key: "all",
            "after_backbone", "after_cost" or "final_refinement". Default: "all".
        weight_change_penalty: lambda of the L2 pull towards the starting weights,
            ``lambda * sum((w - w_start)^2)`` over the adapted parameters, >= 0. Default: 0.
        guard: return the weights with the lowest check measure among all steps (see the module
            docstring); False returns the last weights. Default: True.
        anchor: sparse anchor disparities for the loss's ``anchors`` term: a (B, 1, H, W)
            tensor in pixels at the input size, non-finite where there is none; "sgbm" for
            :func:`sgbm_anchors` of the pair (computed once, from the starting prediction's
            range); or None. Default: "sgbm".
        optimize: adapt a copy with the BatchNorms folded into the convolutions and
            channels-last weights (:func:`ltnet.model.optimize.optimize_for_inference`, fp32
            weights): the same function of the input, about 1.5x faster per step, but the
            adapted parameters are the folded convolutions (a BatchNorm's scale and shift are
            no longer parameters of their own). False adapts a plain copy. Default: True.
        callback: called as ``callback(step, disp, check)`` for the weights after each number of
            updates 0 .. steps, with their (B, 1, H, W) disparity (detached) and check measure;
            for monitoring. Default: None.

    Returns:
        :class:`AdaptationResult`: the disparity (B, 1, H, W) float32 pixels at the input size,
        the record, and the adapted model copy.

    Raises:
        TypeError / ValueError: an argument is invalid (the message names it).
    """
    fn = "adapt_to_pair"
    start_time = time.perf_counter()
    _check_images(left, right)
    if isinstance(steps, bool) or not isinstance(steps, int) or steps < 0:
        raise ValueError(f"{fn}: steps must be an int >= 0, got {steps!r}")
    if not (isinstance(lr, (int, float)) and math.isfinite(lr) and lr > 0):
        raise ValueError(f"{fn}: lr must be a finite number > 0, got {lr!r}")
    if precision not in PRECISION_CHOICES:
        raise ValueError(f"{fn}: precision must be one of {PRECISION_CHOICES}, got {precision!r}")
    precision = autocast_precision(precision, left.device)
    if not (
        isinstance(weight_change_penalty, (int, float))
        and math.isfinite(weight_change_penalty)
        and weight_change_penalty >= 0
    ):
        raise ValueError(f"{fn}: weight_change_penalty must be a finite number >= 0, got {weight_change_penalty!r}")
    if not hasattr(model, "forward_views") or not hasattr(model, "max_disp"):
        raise TypeError(f"{fn}: model must be an LTNet (with forward_views and max_disp), got {type(model).__name__}")
    loss = default_loss() if loss is None else loss
    if not isinstance(loss, SelfSupervisedLoss):
        raise TypeError(f"{fn}: loss must be a SelfSupervisedLoss, got {type(loss).__name__}")
    batch, _, height, width = left.shape
    if isinstance(anchor, str):
        if anchor != SGBM_ANCHOR:
            raise ValueError(f"{fn}: anchor must be a tensor, {SGBM_ANCHOR!r} or None, got {anchor!r}")
        if loss.anchors == 0:
            anchor = None  # the loss would not use them: skip SGBM
    elif anchor is not None:
        if not isinstance(anchor, torch.Tensor) or anchor.shape != (batch, 1, height, width):
            shape = tuple(anchor.shape) if isinstance(anchor, torch.Tensor) else type(anchor).__name__
            raise ValueError(f"{fn}: anchor must be (B, 1, H, W) = {(batch, 1, height, width)}, got {shape}")
        anchor = anchor.float()

    if not isinstance(optimize, bool):
        raise TypeError(f"{fn}: optimize must be a bool, got {type(optimize).__name__}")
    if optimize:
        from ltnet.model.optimize import optimize_for_inference

        network = optimize_for_inference(model, precision="fp32", fuse=False)  # trained: plain ops
    else:
        network = copy.deepcopy(model).eval()
    trainable = _select_parameters(network, parameters)
    start_weights = [p.detach().clone() for p in trainable] if weight_change_penalty > 0 else None
    optimizer = torch.optim.Adam(trainable, lr=lr)
    left, right = left.float(), right.float()
    net_left, net_right = prepare_pair(left, right, network.max_disp)
    record = AdaptationRecord(
        parameters=parameters, trainable=sum(p.numel() for p in trainable), precision=precision, lr=float(lr)
    )

    def autocast() -> contextlib.AbstractContextManager:
        if precision == "bf16":
            return torch.autocast(left.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    record.setup_seconds = time.perf_counter() - start_time

    def predict() -> tuple[torch.Tensor, torch.Tensor]:
        """The current weights' (left, upsampled right) disparities at the input size, float32."""
        with autocast():
            views = network.forward_views(net_left, net_right)
        disp = views["disp"].float()[..., :height, :width]
        disp_right = F.interpolate(
            views["disp_right_low"].float(), scale_factor=COST_SCALE, mode=_RIGHT_UPSAMPLE_MODE, align_corners=False
        )[..., :height, :width]
        return disp, disp_right

    check_mask: torch.Tensor | None = None

    def check(disp: torch.Tensor, disp_right: torch.Tensor) -> float:
        """The guard's measure: photometric error on the pixels the start keeps."""
        nonlocal check_mask
        with torch.no_grad():
            reconstruction, in_bounds = reconstruct(right, disp, to="left")
            if check_mask is None:
                check_mask = loss.view_mask(left, right, disp, reconstruction, in_bounds, "left", disp_right)
            return float(masked_mean(photometric_error(left, reconstruction, loss.alpha), check_mask))

    best = {"check": math.inf, "step": 0, "disp": None, "weights": None}

    def consider(step: int, disp: torch.Tensor, disp_right: torch.Tensor) -> None:
        value = check(disp.detach(), disp_right.detach())
        record.check.append(value)
        if callback is not None:
            callback(step, disp.detach(), value)
        if step == 0 or not guard or value < best["check"]:
            # Without the guard the last weights win anyway: nothing to keep.
            keep = guard and step < steps
            best.update(
                check=value,
                step=step,
                disp=disp.detach().clone(),
                weights=[p.detach().clone() for p in trainable] if keep else None,
            )

    for step in range(steps):
        step_start = time.perf_counter()
        disp, disp_right = predict()
        consider(step, disp, disp_right)
        if isinstance(anchor, str):
            anchor = sgbm_anchors(left, right, disp.detach())
        total, parts = loss(left, right, disp, disp_right, anchor)
        if start_weights is not None:
            change = sum(((p - p0) ** 2).sum() for p, p0 in zip(trainable, start_weights))
            total = total + weight_change_penalty * change
            parts["weight_change"] = float(change.detach())
        record.loss.append(float(total.detach()))
        record.parts.append(parts)
        if not math.isfinite(record.loss[-1]):
            # The weights diverged: further steps would only spread NaN. The guard keeps the best.
            record.diverged_at = step
            record.seconds_per_step.append(time.perf_counter() - step_start)
            break
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        optimizer.step()
        record.seconds_per_step.append(time.perf_counter() - step_start)

    final_start = time.perf_counter()
    if record.diverged_at is None:
        with torch.no_grad():
            disp, disp_right = predict()
            consider(steps, disp, disp_right)
    if best["weights"] is not None:  # an earlier step won: put its weights back
        with torch.no_grad():
            for parameter, value in zip(trainable, best["weights"]):
                parameter.copy_(value)
    for parameter in network.parameters():
        parameter.requires_grad_(False)
    record.best_step = best["step"]
    record.final_seconds = time.perf_counter() - final_start
    return AdaptationResult(disp=best["disp"], record=record, model=network)


# ---------------------------------------------------------------------- a folder of pairs

# What an adaptation run writes in its folder, beside the trainer's files.
START_WEIGHTS = "start.pt"
ADAPTED_WEIGHTS = "adapted.pt"
ADAPT_SUMMARY = "adapt_summary.json"
# The run's options, read back on resume to refuse a run resumed with other weights or pairs.
ADAPT_OPTIONS = "adapt_options.json"
_FOLDER = AdaptConfig()


def _split(count: int, held_out: float, seed: int) -> tuple[list[int], list[int]]:
    """(train, held-out) indices: a seeded shuffle, at least one pair on each side."""
    if count < 2:
        raise ValueError(f"adapt_to_folder: needs at least 2 pairs (one held out), got {count}")
    order = torch.randperm(count, generator=torch.Generator().manual_seed(seed)).tolist()
    held = min(count - 1, max(1, round(count * held_out)))
    return sorted(order[held:]), sorted(order[:held])


def _crop_for(first_left: str, crop: tuple[int, int], max_disp: int) -> tuple[int, int]:
    """The training crop: ``crop`` shrunk to the first pair's image (multiples of 32, at least
    max_disp wide). Every pair must be at least that large (the crop says which is not)."""
    from ltnet.data.formats import read_image
    from ltnet.model.constants import SIZE_MULTIPLE

    height, width = read_image(first_left).shape[:2]
    h = min(crop[0], height // SIZE_MULTIPLE * SIZE_MULTIPLE)
    w = min(crop[1], width // SIZE_MULTIPLE * SIZE_MULTIPLE)
    if h < SIZE_MULTIPLE or w < max(SIZE_MULTIPLE, max_disp):
        raise ValueError(
            f"adapt_to_folder: the images ({width} x {height}) are too small for crops of at least "
            f"{SIZE_MULTIPLE} x {max(SIZE_MULTIPLE, max_disp)} (max_disp {max_disp}); pass a smaller max_disp"
        )
    return h, w


def _weights_label(weights: Any) -> str | None:
    """How the starting weights were named, for the resume check (None: the shipped weights)."""
    if weights is None:
        return None
    if isinstance(weights, (str, os.PathLike)):
        return str(Path(weights).resolve())
    return f"<{type(weights).__name__}>"


def _check_resumed_options(path: Path, options: dict[str, Any]) -> None:
    """A run folder holds one adaptation: resuming it with other weights or pairs is refused."""
    recorded = json.loads(path.read_text())
    changed = [key for key in ("weights", "left_dir", "right_dir", "max_disp") if recorded.get(key) != options[key]]
    if changed:
        details = "; ".join(f"{key}: {recorded.get(key)!r} in the run, {options[key]!r} now" for key in changed)
        raise ValueError(
            f"adapt_to_folder: {path.parent} holds an adaptation of other inputs ({details}); "
            "pass the same ones to resume, or another out folder (or resume=False / --restart to start it over)"
        )


def adapt_to_folder(
    left_dir: str | os.PathLike,
    right_dir: str | os.PathLike | None,
    out: str | os.PathLike,
    *,
    weights: Any = None,
    steps: int = _FOLDER.steps,
    lr: float = _FOLDER.lr,
    batch_size: int = _FOLDER.batch_size,
    crop: tuple[int, int] = _FOLDER.crop,
    max_disp: int = _FOLDER.max_disp,
    held_out: float = _FOLDER.held_out,
    val_every: int = _FOLDER.val_every,
    patience: int = _FOLDER.patience,
    weight_change_penalty: float = _FOLDER.weight_change_penalty,
    precision: str = _FOLDER.precision,
    seed: int = _FOLDER.seed,
    resume: bool = True,
    progress: bool = True,
    threads: int | None = None,
) -> dict[str, Any]:
    """Self-supervised fine-tuning on a folder of unlabelled rectified pairs (``ltnet adapt``).

    The pairs (``left_dir/x.png`` with ``right_dir/x.png``, :func:`ltnet.io.pairs.pair_folders`;
    with ``right_dir=None`` the pairs of the one folder ``left_dir`` found by their names,
    :func:`ltnet.io.pairs.find_pairs`) are split into a training part and a held-out part
    (``held_out``, at least one pair). The trainer (:class:`~ltnet.train.trainer.Trainer`:
    checkpoints, resume, logs, progress, signals) minimises
    :class:`~ltnet.train.objectives.SelfSupervisedObjective` on random crops of the training
    pairs, the network in eval mode, and scores the held-out pairs with
    :class:`~ltnet.train.scorers.PhotometricScorer` every ``val_every`` steps, keeping the best
    weights and stopping after ``patience`` scores without a better one.

    The guard rail: the starting weights are scored on the held-out pairs first; if no
    adaptation step beats them, ``adapted.pt`` is the starting weights and the summary says so.

    Writes in ``out``: ``start.pt`` (the starting weights), ``adapted.pt`` (the weights to use:
    an ``LTNet.save`` file for ``ltnet predict --weights`` and ``StereoMatcher(weights=...)``),
    ``adapt_summary.json``, ``adapt_options.json`` and the trainer's ``last.pt``, ``best.pt``,
    ``log.csv``, ``val.csv``, ``summary.json``.

    Args:
        left_dir, right_dir: the two folders of the pairs, or one folder and None.
        out: the run folder.
        weights: the starting weights (see :func:`ltnet.model.load_model`). Default: the shipped ones.
        steps, lr, batch_size, crop, max_disp, held_out, val_every, patience,
            weight_change_penalty, precision, seed: see :class:`~ltnet.train.config.AdaptConfig`,
            which holds their defaults.
        resume: continue the run found in ``out`` (it must be of the same weights and folders);
            False starts it over. Default: True.
        progress: show the progress bar. Default: True.
        threads: torch threads (None: torch's default).

    Returns:
        the summary: the trainer's (steps, best, ...) and ``held_out_before`` / ``held_out_after``
        (the held-out photometric error of the starting and the adapted weights),
        ``kept_start`` (True when adaptation did not beat the start), ``adapted_weights``.

    Raises:
        ValueError: an option out of range, fewer than two pairs, images too small for the
            range, or ``out`` holding the run of other inputs.
        OSError: a folder or an image that cannot be read.
    """
    # The trainer and the data code are imported here: adapt_to_pair (StereoMatcher) needs neither.
    from ltnet.data.datasets import StereoDataset, StereoPair
    from ltnet.data.transforms import RandomCrop
    from ltnet.io.pairs import find_pairs, pair_folders
    from ltnet.model import load_model
    from ltnet.model.checkpoint import load_file
    from ltnet.model.optimize import to_channels_last

    from .checkpoints import BEST_WEIGHTS, save_weights_atomically
    from .config import make_config
    from .distributed import resolve_device
    from .objectives import SelfSupervisedObjective
    from .run_log import write_json
    from .scorers import PhotometricScorer
    from .trainer import TRAIN_CHANNELS_LAST_DIMS, TRAIN_CHANNELS_LAST_MIN_CHANNELS, Trainer

    options = AdaptConfig(
        steps=steps,
        lr=lr,
        batch_size=batch_size,
        crop=tuple(crop),
        max_disp=max_disp,
        held_out=held_out,
        val_every=val_every,
        patience=patience,
        weight_change_penalty=weight_change_penalty,
        precision=precision,
        seed=seed,
    )
    options.validate()
    if threads is not None:
        torch.set_num_threads(threads)
    pairs = find_pairs(left_dir) if right_dir is None else pair_folders(left_dir, right_dir)
    train_index, held_index = _split(len(pairs), held_out, seed)
    crop = _crop_for(pairs[0].left, options.crop, max_disp)
    stereo = [StereoPair(left=p.left, right=p.right, name=p.name) for p in pairs]
    train_set = StereoDataset([stereo[i] for i in train_index], transform=RandomCrop(crop))
    held_set = StereoDataset([stereo[i] for i in held_index])

    out_path = Path(out)
    out_path.mkdir(parents=True, exist_ok=True)
    inputs = {
        "weights": _weights_label(weights),
        "left_dir": str(Path(left_dir).resolve()),
        "right_dir": None if right_dir is None else str(Path(right_dir).resolve()),
        "max_disp": max_disp,
    }
    options_file, start_file = out_path / ADAPT_OPTIONS, out_path / START_WEIGHTS
    resuming = resume and start_file.is_file()
    if resuming and options_file.is_file():
        _check_resumed_options(options_file, inputs)
    if resuming:
        model = load_model(str(start_file), max_disp=max_disp, what="adapt_to_folder")
    else:
        model = load_model(weights, max_disp=max_disp, what="adapt_to_folder")
        save_weights_atomically(model, start_file)
    write_json(options_file, {**inputs, **dataclasses.asdict(options)})

    config = make_config(
        overrides={
            "dataset": "folders",
            "data_root": str(left_dir),
            "steps": steps,
            "batch_size": batch_size,
            "crop": crop,
            "max_disp": max_disp,
            "lr": lr,
            "val_every": val_every,
            "patience": patience,
            "precision": precision,
            "out": str(out_path),
            "resume": "auto" if resume else None,
            "progress": progress,
            "seed": seed,
            "checkpoint_every": val_every,
            "snapshot_every": 0,
            "log_every": min(10, val_every),
            "threads": threads,
            "jitter": False,
        }
    )
    start = [p.detach().clone() for p in model.parameters()]
    objective = SelfSupervisedObjective(
        max_disp,
        loss=default_loss_without_anchors(),
        precision=precision,
        start=start,
        weight_change_penalty=weight_change_penalty,
    )
    scorer = PhotometricScorer(objective)
    # The start is scored as the trainer scores every later step (its device, its layout: the
    # weights channels-last on the CPU, which the trainer would apply anyway), so that the guard
    # compares like with like. In bf16 the layout alone moves the score (other kernels, other
    # rounding: 5e-4 relative with emulated bf16 on an AVX2 EPYC; a re-score of best.pt in the
    # other layout was 1.1 % off on a Zen 4 EPYC), which can exceed a short run's gain.
    device = resolve_device(config.device, 0)
    model.to(device)
    if config.channels_last and device.type == "cpu":
        to_channels_last(model, TRAIN_CHANNELS_LAST_MIN_CHANNELS, TRAIN_CHANNELS_LAST_DIMS)
    before = scorer(model, held_set, device)["photometric"]
    trainer = Trainer(
        config, model=model, train_dataset=train_set, val_dataset=held_set, objective=objective, scorer=scorer
    )
    try:
        summary = trainer.fit()
    finally:
        trainer.close()
    best = summary.get("best") or {}
    after = best.get("photometric", math.inf)
    kept_start = not after < before
    adapted = out_path / ADAPTED_WEIGHTS
    source = start_file if kept_start else out_path / BEST_WEIGHTS
    adapted.write_bytes(source.read_bytes())
    load_file(adapted, "adapt_to_folder")  # what was written loads
    summary.update(
        held_out_before=before,
        held_out_after=min(before, after),
        kept_start=kept_start,
        adapted_weights=str(adapted),
        train_pairs=len(train_index),
        held_out_pairs=len(held_index),
        held_out_names=[pairs[i].name for i in held_index],
    )
    write_json(out_path / ADAPT_SUMMARY, summary)
    return summary


def default_loss_without_anchors() -> SelfSupervisedLoss:
    """The folder run's loss: :func:`default_loss` without the SGBM anchors (each crop would need
    its own SGBM run)."""
    loss = default_loss()
    loss.anchors = 0.0
    return loss
