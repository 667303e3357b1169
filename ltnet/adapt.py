"""Test-time adaptation: a few self-supervised Adam steps on one stereo pair, then its disparity.

The network adapts to the camera and scene in front of it (MADNet's online adaptation, with
Monodepth's photometric loss, :mod:`ltnet.losses.photometric`): for ``steps`` iterations the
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
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
import torch.nn as nn
import torch.nn.functional as F

from .losses.photometric import SelfSupervisedLoss, masked_mean, photometric_error, reconstruct
from .model.constants import COST_SCALE
from .model.inputs import prepare_pair
from .precision import PRECISION_CHOICES, autocast_precision
from .sgbm import sgbm_anchors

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
# anchor="sgbm": anchors from :func:`ltnet.sgbm.sgbm_anchors` (its search range follows the
# starting prediction).
SGBM_ANCHOR = "sgbm"
DEFAULT_ANCHOR = SGBM_ANCHOR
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


# -------------------------------------------------------------------------------- parameters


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
