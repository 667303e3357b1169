"""Inference optimisation of a trained network: BatchNorm folding, channels-last, bf16 weights.

:func:`optimize_for_inference` returns an eval-mode copy of a model in which

- every BatchNorm that forward applies right after a convolution is folded into that
  convolution (``torch.nn.utils.fuse_conv_bn_eval``) and replaced by ``nn.Identity``;
- the convolutions (by default all of them) keep their weights channels-last (``channels_last`` for 2-D,
  ``channels_last_3d`` for 3-D); oneDNN then produces channels-last activations, which the
  following convolutions consume without reordering;
- for ``precision="bf16"`` the convolution weights are stored in bfloat16, so CPU autocast does
  not cast them again on every call;
- with ``fuse_activations`` the 2-D and 3-D convolutions whose LeakyReLU (or residual add) follows them
  run as one oneDNN call with that post-op (:class:`FusedConv`): the activation and the add
  are otherwise one more pass over a large full-resolution map each, which cost as much as the
  convolution itself (docs/latency.md). Fused: ``BasicConv`` (conv, LeakyReLU), plain
  ``nn.Sequential`` runs of (conv, LeakyReLU), the residual blocks ``ResidualBlock`` and
  ``ResidualBranch`` (conv1 with its LeakyReLU, conv2 with the add of the block's input), and
  the MobileNetV2 blocks ``InvertedResidual`` and ``DepthwiseSeparable`` (ReLU6s, skip add). The
  fused modules have no autograd of their own: with gradients enabled they run the plain ops.

Which (conv, BN) pairs are applied is declared, not guessed from names: a module lists them in
its ``conv_bn_pairs`` attribute (``BasicConv``, the MobileNetV2 blocks, the refinement blocks),
and in a plain ``nn.Sequential`` a convolution directly followed by a BatchNorm is a pair by the
definition of ``Sequential.forward``. A BatchNorm that forward does not apply (``BasicConv`` with
``bn=False``) is declared by no one and left as it is.

Shape letters: B batch, C channels, D disparity bins, H x W map.

Example (bf16: ``precision="bf16"``, then run under ``torch.autocast("cpu", dtype=torch.bfloat16)``;
refused with a ValueError where oneDNN cannot run bf16 convolutions):
    >>> from ltnet.model import LTNet
    >>> _ = torch.manual_seed(0)
    >>> model = LTNet(max_disp=64).eval()
    >>> fast = optimize_for_inference(model)          # fp32, folded, channels-last
    >>> left, right = torch.randn(2, 1, 3, 64, 128).unbind(0)
    >>> with torch.inference_mode():
    ...     difference = (fast(left, right) - model(left, right)).abs()
    >>> bool(difference.median() < 1e-3)              # the same disparities up to float rounding
    True

(The median: random weights leave near-ties between the soft argmin's top-2 bins, and float
rounding flips some of them: with seed 2, 19 % of the pixels moved by up to 0.93 px, the median
by 1.6e-4; unseeded, the maximum failed a 1e-2 bound in 2 runs of 3 on an AVX2 EPYC.)
"""

from __future__ import annotations

import copy
from collections.abc import Iterator
from typing import Any

import torch
import torch.nn as nn
import torch.nn.functional as F
from torch.nn.modules.batchnorm import _BatchNorm
from torch.nn.modules.conv import _ConvNd, _ConvTransposeNd
from torch.nn.utils import fuse_conv_bn_eval

from .backbone import DepthwiseSeparable, InvertedResidual
from .constants import PRECISIONS
from .layers import LEAKY_SLOPE, BasicConv
from .refinement import LRR_LEAKY_SLOPE, REFINE_LEAKY_SLOPE, ResidualBlock, ResidualBranch

__all__ = [
    "PRECISIONS",
    "CHANNELS_LAST_MIN_CHANNELS",
    "FusedConv",
    "FusedInvertedResidual",
    "FusedResidualBlock",
    "conv_bn_pairs",
    "fuse_activations",
    "optimize_for_inference",
    "to_channels_last",
]

# A convolution is made channels-last only when its input and output both have at least this many
# channels. 1: all of them. A narrow convolution left NCHW next to wide channels-last ones makes
# oneDNN reorder the wide map on its way in or out (the image and disparity stems of the
# full-resolution refinement, the backbone's stem): with 16 here the bf16 network at 320x640 / 64
# spent ~28 ms a forward in such copies, and min 1 measured 187 / 205 ms against 215 / 235 ms for
# 16 (two interleaved runs, 2 threads; fp32 566 against 571 ms). Training uses 1 as well.
CHANNELS_LAST_MIN_CHANNELS = 1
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


def _fusable(conv: Any) -> bool:
    return (
        type(conv) in (nn.Conv2d, nn.Conv3d)
        and conv.padding_mode == "zeros"
        and isinstance(conv.padding, tuple)
        and _fused_conv_available()
    )


def _fused_conv_available() -> bool:
    return torch.backends.mkldnn.is_available() and hasattr(torch.ops.mkldnn, "_convolution_pointwise")


# The activations oneDNN can apply inside a convolution: name -> the plain op with its scalars.
_POST_OPS = {
    "leaky_relu": lambda out, scalars: F.leaky_relu(out, *scalars),
    "hardtanh": lambda out, scalars: F.hardtanh(out, *scalars),
}
RELU6 = ("hardtanh", (0.0, 6.0))


class FusedConv(nn.Module):
    """A 2-D or 3-D convolution and the activation or residual add after it, as one oneDNN call.

    ``forward(x)`` is ``activation(conv(x))`` (LeakyReLU or hardtanh / ReLU6; just ``conv(x)``
    with no activation); ``forward(x, residual)`` is ``conv(x) + residual``. The input (and
    residual) are cast to the weight's dtype first, as autocast would. Where oneDNN cannot take
    the call (gradients enabled, a non-CPU tensor, a dtype other than float32 / bfloat16, or
    autocast to a dtype the weights are not in), it runs the same operations one by one.

    Args:
        conv: the convolution (BatchNorm already folded into it), ``padding_mode="zeros"``.
        activation: "leaky_relu" (scalars: the slope), "hardtanh" (scalars: min, max), or None.
        scalars: the activation's parameters.
    """

    def __init__(
        self, conv: nn.Conv2d | nn.Conv3d, activation: str | None = None, scalars: tuple[float, ...] = ()
    ) -> None:
        super().__init__()
        if activation is not None and activation not in _POST_OPS:
            raise ValueError(f"FusedConv: activation must be one of {sorted(_POST_OPS)} or None, got {activation!r}")
        self.conv = conv
        self.activation = activation
        self.scalars = [float(value) for value in scalars]

    def _plain(self, x: torch.Tensor, residual: torch.Tensor | None) -> torch.Tensor:
        out = self.conv(x)
        if residual is not None:
            return out + residual
        return out if self.activation is None else _POST_OPS[self.activation](out, self.scalars)

    def _onednn_can_run(self, x: torch.Tensor) -> bool:
        weight = self.conv.weight
        if torch.is_grad_enabled() or x.device.type != "cpu" or weight.dtype not in (torch.float32, torch.bfloat16):
            return False
        return not torch.is_autocast_enabled("cpu") or torch.get_autocast_dtype("cpu") == weight.dtype

    def _hits_onednn_bf16_3d_bug(self, x: torch.Tensor) -> bool:
        # oneDNN (torch 2.13) leaves output rows unwritten in a strided bf16 3-D convolution whose
        # output is 1 wide (a 32-px-wide pair at max_disp 32 reaches it in the hourglass); 1 high
        # is refused too, untested. Such maps are tiny: run them in float32.
        conv = self.conv
        if x.dim() != 5 or conv.weight.dtype != torch.bfloat16 or max(conv.stride) == 1:
            return False
        out = [
            (size + 2 * pad - dil * (k - 1) - 1) // stride + 1
            for size, pad, dil, k, stride in zip(
                x.shape[3:], conv.padding[1:], conv.dilation[1:], conv.kernel_size[1:], conv.stride[1:]
            )
        ]
        return min(out) == 1

    def _float32(self, x: torch.Tensor, residual: torch.Tensor | None) -> torch.Tensor:
        conv = self.conv
        bias = None if conv.bias is None else conv.bias.float()
        with torch.autocast("cpu", enabled=False):
            out = conv._conv_forward(x.float(), conv.weight.float(), bias)
            if residual is not None:
                out = out + residual.float()
            elif self.activation is not None:
                out = _POST_OPS[self.activation](out, self.scalars)
        return out.to(conv.weight.dtype)

    def forward(self, x: torch.Tensor, residual: torch.Tensor | None = None) -> torch.Tensor:
        """(B, C_in, [D,] H, W) [, residual (B, C_out, [D',] H', W')] -> (B, C_out, [D',] H', W')."""
        if self._hits_onednn_bf16_3d_bug(x):
            return self._float32(x, residual)
        if not self._onednn_can_run(x):
            return self._plain(x, residual)
        conv = self.conv
        x = x.to(conv.weight.dtype)
        geometry = (list(conv.padding), list(conv.stride), list(conv.dilation), conv.groups)
        if residual is not None:
            residual = residual.to(conv.weight.dtype)
            return torch.ops.mkldnn._convolution_pointwise.binary(
                x, residual, conv.weight, conv.bias, *geometry, "add", 1.0, None, [], ""
            )
        return torch.ops.mkldnn._convolution_pointwise(
            x, conv.weight, conv.bias, *geometry, self.activation or "none", self.scalars, ""
        )


class FusedInvertedResidual(nn.Module):
    """A MobileNetV2 block with its BatchNorms folded and its ReLU6s and skip add fused:
    ``InvertedResidual`` (1x1 expand + ReLU6, 3x3 depthwise + ReLU6, 1x1 project [+ x]) or
    ``DepthwiseSeparable`` (3x3 depthwise + ReLU6, 1x1 pointwise [+ x]).

    Args:
        convs: the block's (folded) convolutions in order; all but the last are followed by ReLU6.
        has_skip: add the block's input to the last convolution's output.
    """

    def __init__(self, convs: list[nn.Conv2d], has_skip: bool) -> None:
        super().__init__()
        self.convs = nn.ModuleList([FusedConv(conv, *RELU6) for conv in convs[:-1]] + [FusedConv(convs[-1])])
        self.has_skip = has_skip

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C_in, H, W) -> (B, C_out, H', W')."""
        out = x
        for conv in self.convs[:-1]:
            out = conv(out)
        return self.convs[-1](out, x) if self.has_skip else self.convs[-1](out)


class FusedResidualBlock(nn.Module):
    """act(x + conv2(act(conv1(x)))), act = LeakyReLU: a ``ResidualBlock`` / ``ResidualBranch``
    with its BatchNorms folded, conv1 fused with its activation and conv2 with the add.

    Args:
        conv1: the first (folded) convolution.
        conv2: the second (folded) convolution.
        negative_slope: the LeakyReLU's slope.
    """

    def __init__(self, conv1: nn.Conv2d, conv2: nn.Conv2d, negative_slope: float) -> None:
        super().__init__()
        self.conv1 = FusedConv(conv1, "leaky_relu", (negative_slope,))
        self.conv2 = FusedConv(conv2)
        self.negative_slope = negative_slope

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C, H, W) -> (B, C, H, W)."""
        out = self.conv2(self.conv1(x), x)
        # In place where it is safe: ``out`` is a new tensor made here and needs no gradient.
        if torch.is_grad_enabled():
            return F.leaky_relu(out, self.negative_slope)
        return F.leaky_relu_(out, self.negative_slope)


# MobileNetV2 blocks: relu6 after every (conv, BN) but the last, the input added when has_skip.
_MOBILENET_BLOCKS = {
    InvertedResidual: InvertedResidual.conv_bn_pairs,
    DepthwiseSeparable: DepthwiseSeparable.conv_bn_pairs,
}
# Residual blocks whose forward is act(x + BN(conv2(act(BN(conv1(x)))))), and their slope.
_RESIDUAL_BLOCKS = {ResidualBlock: REFINE_LEAKY_SLOPE, ResidualBranch: LRR_LEAKY_SLOPE}


def fuse_activations(model: nn.Module) -> nn.Module:
    """Fuse LeakyReLUs and residual adds into the convolutions before them, in place.

    Run it after the BatchNorms are folded (:func:`optimize_for_inference` does both); a block
    whose BatchNorms are still there is left as it is. Nothing changes where oneDNN's fused
    convolution is not available in this torch build.

    Args:
        model: the network.

    Returns:
        ``model``.
    """
    for module in list(model.modules()):
        for name, child in list(module.named_children()):
            slope = _RESIDUAL_BLOCKS.get(type(child))
            folded = slope is not None and isinstance(child.bn1, nn.Identity) and isinstance(child.bn2, nn.Identity)
            if folded and _fusable(child.conv1) and _fusable(child.conv2):
                setattr(module, name, FusedResidualBlock(child.conv1, child.conv2, slope))
            pairs = _MOBILENET_BLOCKS.get(type(child))
            if pairs is not None:
                convs = [getattr(child, conv) for conv, _ in pairs]
                if all(isinstance(getattr(child, bn), nn.Identity) for _, bn in pairs) and all(map(_fusable, convs)):
                    setattr(module, name, FusedInvertedResidual(convs, child.has_skip))
        if isinstance(module, BasicConv) and not module.use_bn and module.use_relu and _fusable(module.conv):
            module.conv = FusedConv(module.conv, "leaky_relu", (LEAKY_SLOPE,))
            module.use_relu = False
        elif type(module) is nn.Sequential:
            _fuse_sequential(module)
    return model


def _fuse_sequential(sequential: nn.Sequential) -> None:
    """(conv, Identity..., LeakyReLU) runs of a plain Sequential: the conv fused, the rest Identity."""
    children = list(sequential.named_children())
    for i, (name, conv) in enumerate(children):
        if not _fusable(conv):
            continue
        j = i + 1
        while j < len(children) and isinstance(children[j][1], nn.Identity):
            j += 1
        if j < len(children) and type(children[j][1]) is nn.LeakyReLU:
            setattr(sequential, name, FusedConv(conv, "leaky_relu", (children[j][1].negative_slope,)))
            setattr(sequential, children[j][0], nn.Identity())


def optimize_for_inference(
    model: nn.Module,
    precision: str = "fp32",
    channels_last: bool = True,
    *,
    channels_last_min_channels: int = CHANNELS_LAST_MIN_CHANNELS,
    fuse: bool = True,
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
            :data:`CHANNELS_LAST_MIN_CHANNELS` (1: every convolution).
        fuse: fuse LeakyReLUs and residual adds into the convolutions before them
            (:func:`fuse_activations`). The fused modules call oneDNN directly: leave it off for
            a copy that is to be trained or exported. Default: True.

    Returns:
        the optimised copy, in eval mode, same class as ``model``.

    Raises:
        ValueError: ``precision`` is unknown or is "bf16" on a CPU that cannot run it
            (:func:`ltnet.precision.bf16_inference_supported`), or a declared (conv, BN) pair
            cannot be folded.
        TypeError: a declared pair names a module that is not a convolution / BatchNorm.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"optimize_for_inference: precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "bf16":
        from ltnet.precision import bf16_inference_supported, bf16_refusal

        if not bf16_inference_supported():
            raise ValueError(f"optimize_for_inference: {bf16_refusal()}")
    optimized = copy.deepcopy(model).eval()
    optimized.requires_grad_(False)
    with torch.no_grad():
        _fold_batchnorms(optimized)
        if channels_last:
            to_channels_last(optimized, channels_last_min_channels)
        if precision == "bf16":
            _to_bf16(optimized)
        if fuse:
            fuse_activations(optimized)
    return optimized.eval()  # again: the Identity modules that replace the BNs start in train mode
