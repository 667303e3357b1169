"""Inference optimisation of a trained network: BatchNorm folding, channels-last, bf16 weights.

:func:`optimize_for_inference` returns an eval-mode copy of a model in which

- every BatchNorm that forward applies right after a convolution is folded into that
  convolution (``torch.nn.utils.fuse_conv_bn_eval``) and replaced by ``nn.Identity``;
- convolutions with enough channels keep their weights channels-last (``channels_last`` for 2-D,
  ``channels_last_3d`` for 3-D); oneDNN then produces channels-last activations, which the
  following convolutions consume without reordering;
- for ``precision="bf16"`` the convolution weights are stored in bfloat16, so CPU autocast does
  not cast them again on every call.

Which (conv, BN) pairs are applied is declared, not guessed from names: a module lists them in
its ``conv_bn_pairs`` attribute (``BasicConv``, the MobileNetV2 blocks, the refinement blocks),
and in a plain ``nn.Sequential`` a convolution directly followed by a BatchNorm is a pair by the
definition of ``Sequential.forward``. A BatchNorm that forward does not apply (``BasicConv`` with
``bn=False``) is declared by no one and left as it is.

Shape letters: B batch, C channels, D disparity bins, H x W map.

Example:
    >>> from ltnet.model import LTNet
    >>> model = LTNet(max_disp=64).eval()
    >>> fast = optimize_for_inference(model)          # fp32, folded, channels-last
    >>> with torch.inference_mode():
    ...     disp = fast(left, right)                   # doctest: +SKIP
    >>> fast_bf16 = optimize_for_inference(model, precision="bf16")
    >>> with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
    ...     disp = fast_bf16(left, right)              # doctest: +SKIP
"""

from __future__ import annotations

import copy
from collections.abc import Iterator
from typing import Any

import torch
import torch.nn as nn
from torch.nn.modules.batchnorm import _BatchNorm
from torch.nn.modules.conv import _ConvNd, _ConvTransposeNd
from torch.nn.utils import fuse_conv_bn_eval

from .constants import PRECISIONS
from .layers import BasicConv

__all__ = [
    "PRECISIONS",
    "CHANNELS_LAST_MIN_CHANNELS",
    "conv_bn_pairs",
    "optimize_for_inference",
    "to_channels_last",
]

# A convolution is made channels-last only when its input and output both have at least this many
# channels. Below that an NHWC pixel is shorter than one AVX-512 vector of float32, so there is
# little to vectorise over channels, and the first/last layers of each path (1-9 channels: the
# image stem, disparity stems, cost and logit outputs) would only add reorders. A tuning knob:
# bench/profile.py compares settings.
CHANNELS_LAST_MIN_CHANNELS = 16
_MEMORY_FORMATS = {4: torch.channels_last, 5: torch.channels_last_3d}


def _declared_pairs(module: nn.Module) -> Iterator[tuple[str, str]]:
    """(conv attribute, BN attribute) pairs that ``module.forward`` applies as bn(conv(x))."""
    if type(module) is nn.Sequential:  # exactly Sequential: a subclass may override forward
        children = list(module.named_children())
        for (conv_name, conv), (bn_name, bn) in zip(children, children[1:]):
            if isinstance(conv, _ConvNd) and isinstance(bn, _BatchNorm):
                yield conv_name, bn_name
        return
    for conv_name, bn_name in getattr(module, "conv_bn_pairs", ()):
        if not isinstance(getattr(module, bn_name, None), nn.Identity):  # Identity: folded before
            yield conv_name, bn_name


def _check_pair(where: str, conv: Any, bn: Any) -> None:
    """Raise unless ``bn`` can be folded into ``conv`` exactly."""
    if not isinstance(conv, _ConvNd):
        raise TypeError(f"optimize_for_inference: {where}: expected a convolution, got {type(conv).__name__}")
    if not isinstance(bn, _BatchNorm):
        raise TypeError(f"optimize_for_inference: {where}: expected a BatchNorm, got {type(bn).__name__}")
    if bn.num_features != conv.out_channels:
        raise ValueError(
            f"optimize_for_inference: {where}: BatchNorm has {bn.num_features} features, the "
            f"convolution {conv.out_channels} output channels"
        )
    if bn.running_mean is None or bn.running_var is None:
        raise ValueError(f"optimize_for_inference: {where}: BatchNorm has no running statistics to fold")
    if isinstance(conv, _ConvTransposeNd) and conv.groups != 1:
        # torch's transposed fold scales weight dim 1, which is C_out / groups, not C_out.
        raise ValueError(f"optimize_for_inference: {where}: cannot fold into a grouped transposed convolution")


def conv_bn_pairs(model: nn.Module) -> list[tuple[str, str]]:
    """The (conv, BN) pairs of ``model`` that its forward applies, as qualified module names.

    Args:
        model: any module; pairs come from ``conv_bn_pairs`` declarations and plain
            ``nn.Sequential`` containers (see the module docstring).

    Returns:
        [(conv name, BN name)], e.g. ``("feature.conv_stem", "feature.bn1")``, in module order.
    """
    pairs = []
    for prefix, module in model.named_modules():
        for conv_name, bn_name in _declared_pairs(module):
            dot = f"{prefix}." if prefix else ""
            pairs.append((dot + conv_name, dot + bn_name))
    return pairs


def _fold_batchnorms(model: nn.Module) -> None:
    """Fold every declared pair of ``model`` (eval mode) in place."""
    for prefix, module in list(model.named_modules()):
        folded = False
        for conv_name, bn_name in list(_declared_pairs(module)):
            conv, bn = getattr(module, conv_name), getattr(module, bn_name)
            _check_pair(f"{prefix or 'model'}.({conv_name}, {bn_name})", conv, bn)
            fused = fuse_conv_bn_eval(conv, bn, transpose=isinstance(conv, _ConvTransposeNd))
            setattr(module, conv_name, fused)
            setattr(module, bn_name, nn.Identity())
            folded = True
        if folded and isinstance(module, BasicConv):
            # Its forward would call the Identity; skip it, and declare no pair any more.
            module.use_bn = False


def _convolutions(model: nn.Module) -> Iterator[_ConvNd]:
    return (m for m in model.modules() if isinstance(m, _ConvNd))


def to_channels_last(
    model: nn.Module, min_channels: int = CHANNELS_LAST_MIN_CHANNELS, spatial_dims: tuple[int, ...] = (2, 3)
) -> nn.Module:
    """Store the weights of ``model``'s convolutions channels-last, in place.

    oneDNN then runs those convolutions channels-last and produces channels-last activations,
    which the following convolutions, BatchNorms and activations consume without reordering.
    The values do not change, only their layout; training keeps it (the optimiser updates the
    weights in place, Adam's state follows their layout).

    Args:
        model: the network.
        min_channels: only convolutions with at least this many input and output channels.
            Default: :data:`CHANNELS_LAST_MIN_CHANNELS`.
        spatial_dims: which convolutions: 2 (``channels_last``) and / or 3 (``channels_last_3d``).

    Returns:
        ``model``.
    """
    for conv in _convolutions(model):
        spatial = conv.weight.dim() - 2
        memory_format = _MEMORY_FORMATS.get(conv.weight.dim())
        if (
            spatial in spatial_dims
            and memory_format is not None
            and min(conv.in_channels, conv.out_channels) >= min_channels
        ):
            conv.to(memory_format=memory_format)
    return model


def _cast_input_to_weight_dtype(module: _ConvNd, args: tuple) -> tuple:
    # What autocast does for a convolution, so that the bf16 model also runs outside autocast.
    x = args[0]
    if isinstance(x, torch.Tensor) and x.is_floating_point() and x.dtype != module.weight.dtype:
        return (x.to(module.weight.dtype),) + tuple(args[1:])
    return args


def _to_bf16(model: nn.Module) -> None:
    for conv in _convolutions(model):
        conv.to(torch.bfloat16)  # keeps the memory format
        conv.register_forward_pre_hook(_cast_input_to_weight_dtype)


def optimize_for_inference(
    model: nn.Module,
    precision: str = "fp32",
    channels_last: bool = True,
    *,
    channels_last_min_channels: int = CHANNELS_LAST_MIN_CHANNELS,
) -> nn.Module:
    """An eval-mode copy of ``model`` prepared for fast CPU inference; ``model`` is not changed.

    The copy gives the same eval-mode output up to float rounding (fp32: ~1e-6 relative); it is
    meant for inference only (no gradients: its parameters do not require grad; train mode would
    no longer use batch statistics).

    Args:
        model: the network, e.g. :class:`ltnet.model.LTNet`; any mode (the copy is in eval mode,
            folding uses the BatchNorm running statistics).
        precision: "fp32", or "bf16": convolution weights and biases (after folding in float32)
            stored in bfloat16. Run the bf16 copy under ``torch.autocast("cpu",
            dtype=torch.bfloat16)`` as :class:`ltnet.inference.StereoMatcher` does; outside
            autocast each convolution casts its input to bfloat16 itself. Default: "fp32".
        channels_last: keep the weights of convolutions with at least
            ``channels_last_min_channels`` input and output channels channels-last
            (``channels_last_3d`` for 3-D). Default: True.
        channels_last_min_channels: see ``channels_last``. Default:
            :data:`CHANNELS_LAST_MIN_CHANNELS` (16).

    Returns:
        the optimised copy, in eval mode, same class as ``model``.

    Raises:
        ValueError: ``precision`` is unknown, or a declared (conv, BN) pair cannot be folded.
        TypeError: a declared pair names a module that is not a convolution / BatchNorm.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"optimize_for_inference: precision must be one of {PRECISIONS}, got {precision!r}")
    optimized = copy.deepcopy(model).eval()
    optimized.requires_grad_(False)
    with torch.no_grad():
        _fold_batchnorms(optimized)
        if channels_last:
            to_channels_last(optimized, channels_last_min_channels)
        if precision == "bf16":
            _to_bf16(optimized)
    return optimized.eval()  # again: the Identity modules that replace the BNs start in train mode
