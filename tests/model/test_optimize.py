"""optimize_for_inference: BatchNorm folding, channels-last weights, bf16; the caller's model kept.

The network claims run on the golden published checkpoint (random weights with randomised BN
running statistics, so every fold matters) and the golden 128 x 256 pair, with the "nearest"
warp: "floor" is discontinuous at integer positions, where 1-ulp changes move the output by
pixels (see tests/model/test_model.py). The layer claims run on small modules.
"""

from __future__ import annotations

import copy

import pytest
import torch
import torch.nn as nn
from op_cases import native_ops_available
from torch.nn.modules.batchnorm import _BatchNorm
from torch.nn.modules.conv import _ConvNd

from ltnet.model import LTNet
from ltnet.model.backbone import DepthwiseSeparable, InvertedResidual
from ltnet.model.layers import BasicConv
from ltnet.model.loading import load_published
from ltnet.model.optimize import (
    CHANNELS_LAST_MIN_CHANNELS,
    FusedConv,
    FusedInvertedResidual,
    FusedResidualBlock,
    conv_bn_pairs,
    optimize_for_inference,
)
from ltnet.model.refinement import ResidualBlock, ResidualBranch

# Optimised fp32 output against the unoptimised model, pixels.
FP32_ATOL_PX = 1e-3
# bf16 against fp32 on the golden pair, mean |difference| in pixels. These random weights with
# randomised BN statistics amplify rounding (the 1/4 cost is ~12 % off in bf16, and top-2 choices
# flip): plain autocast drifts ~2.7 px here, the optimised bf16 model ~2.5 px. Disparities
# average ~15 px, so a broken bf16 path (wrong weights, lost folds) lands far above the bound.
BF16_MEAN_BOUND_PX = 4.0
# The optimised bf16 model may not drift much more than plain autocast does.
BF16_VS_AUTOCAST_RATIO = 1.25
# BatchNorms the published model holds but never applies: folding must leave them alone.
UNAPPLIED_BATCHNORMS = ("hourglass_fusion.conv1_up.bn", "mid_8x.bn", "mid_16x.0.bn")
MEMORY_FORMATS = {4: torch.channels_last, 5: torch.channels_last_3d}


# Small cases: one thread runs them faster than two (conftest.one_thread).
pytestmark = pytest.mark.usefixtures("one_thread")


def _batchnorm_calls(model: nn.Module) -> tuple[list[str], list]:
    """(names of BatchNorms called so far, hook handles): records every BN that forward applies."""
    called: list[str] = []
    handles = [
        module.register_forward_hook(lambda m, args, out, name=name: called.append(name))
        for name, module in model.named_modules()
        if isinstance(module, _BatchNorm)
    ]
    return called, handles


@pytest.fixture(scope="module")
def golden(golden_dir):
    """The golden model, its input, snapshots of its state, its output, and the fp32 optimised
    copy with its output and the BatchNorms it applied."""
    io = torch.load(golden_dir / "io_128x256.pt", weights_only=True)
    model = load_published(
        golden_dir / "published_seed7_maxdisp64.pt",
        max_disp=io["max_disp"],
        warp_rounding="nearest",
        reference_ops=not native_ops_available(),
    ).eval()
    state = {key: value.clone() for key, value in model.state_dict().items()}
    module_types = {name: type(module) for name, module in model.named_modules()}
    optimized = optimize_for_inference(model)
    called, handles = _batchnorm_calls(optimized)
    with torch.inference_mode():
        plain = model(io["left"], io["right"])
        fast = optimized(io["left"], io["right"])
    for handle in handles:
        handle.remove()
    return {
        "io": io,
        "model": model,
        "state": state,
        "module_types": module_types,
        "plain": plain,
        "optimized": optimized,
        "fast": fast,
        "bn_called": called,
    }


class TestGoldenModel:
    def test_fp32_output_matches_unoptimised_within_1e3_px(self, golden):
        difference = (golden["fast"] - golden["plain"]).abs().max().item()
        print(f"\nfp32 optimised vs plain on the golden pair: max |diff| = {difference:.2e} px")
        assert golden["fast"].shape == golden["plain"].shape == (1, 1, 128, 256)
        torch.testing.assert_close(golden["fast"], golden["plain"], atol=FP32_ATOL_PX, rtol=0)

    def test_every_residual_block_and_leaky_basic_conv_is_fused(self, golden):
        model, optimized = golden["model"], golden["optimized"]
        blocks = [m for m in model.modules() if isinstance(m, (ResidualBlock, ResidualBranch))]
        assert len(blocks) == 15  # six refinement blocks, three LRR blocks of three branches
        assert sum(isinstance(m, FusedResidualBlock) for m in optimized.modules()) == len(blocks)
        plain_convs = (nn.Conv2d, nn.Conv3d)
        leaky = [
            n
            for n, m in model.named_modules()
            if isinstance(m, BasicConv) and m.use_relu and type(m.conv) in plain_convs
        ]
        assert any(type(model.get_submodule(n).conv) is nn.Conv3d for n in leaky)  # the hourglass
        assert leaky and all(isinstance(optimized.get_submodule(n).conv, FusedConv) for n in leaky)
        transposed = [
            n for n, m in model.named_modules() if isinstance(m, BasicConv) and type(m.conv) not in plain_convs
        ]
        assert transposed and all(isinstance(optimized.get_submodule(n).conv, _ConvNd) for n in transposed)
        mobilenet = [m for m in model.modules() if isinstance(m, (InvertedResidual, DepthwiseSeparable))]
        assert len(mobilenet) > 10
        assert sum(isinstance(m, FusedInvertedResidual) for m in optimized.modules()) == len(mobilenet)

    def test_no_applied_batchnorm_remains(self, golden):
        assert golden["bn_called"] == []
        assert conv_bn_pairs(golden["optimized"]) == []
        remaining = [n for n, m in golden["optimized"].named_modules() if isinstance(m, _BatchNorm)]
        assert sorted(remaining) == sorted(UNAPPLIED_BATCHNORMS)

    def test_every_applied_batchnorm_was_declared(self, golden):
        # The BNs the plain model applies are exactly the declared pairs' BNs: nothing is missed.
        called, handles = _batchnorm_calls(golden["model"])
        try:
            with torch.inference_mode():
                golden["model"](golden["io"]["left"], golden["io"]["right"])
        finally:
            for handle in handles:
                handle.remove()
        declared = {bn for _, bn in conv_bn_pairs(golden["model"])}
        assert set(called) <= declared
        assert not declared & set(UNAPPLIED_BATCHNORMS)

    def test_unapplied_batchnorms_are_untouched(self, golden):
        optimized = dict(golden["optimized"].named_modules())
        for name in UNAPPLIED_BATCHNORMS:
            bn = optimized[name]
            assert isinstance(bn, nn.BatchNorm3d), name
            for key, value in bn.state_dict().items():
                torch.testing.assert_close(value, golden["state"][f"{name}.{key}"], rtol=0, atol=0)
            owner = optimized[name.rpartition(".")[0]]
            assert isinstance(owner, BasicConv) and not owner.use_bn
            conv_key = name.rpartition(".")[0] + ".conv.weight"
            torch.testing.assert_close(owner.conv.weight, golden["state"][conv_key], rtol=0, atol=0)

    def test_callers_model_is_unchanged(self, golden):
        model = golden["model"]
        assert not model.training and not model.reference_ops
        state = model.state_dict()
        assert state.keys() == golden["state"].keys()
        for key, value in golden["state"].items():
            torch.testing.assert_close(state[key], value, rtol=0, atol=0, msg=key)
            assert state[key].is_contiguous(), key
        assert {n: type(m) for n, m in model.named_modules()} == golden["module_types"]
        assert all(p.requires_grad for p in model.parameters())
        assert all(not m._forward_pre_hooks for m in model.modules())

    def test_copy_is_eval_mode_without_gradients(self, golden):
        optimized = golden["optimized"]
        assert optimized is not golden["model"] and isinstance(optimized, LTNet)
        assert not any(m.training for m in optimized.modules())
        assert not any(p.requires_grad for p in optimized.parameters())

    def test_wide_convolutions_are_channels_last(self, golden):
        converted = 0
        for name, conv in golden["optimized"].named_modules():
            if not isinstance(conv, _ConvNd):
                continue
            wide = min(conv.in_channels, conv.out_channels) >= CHANNELS_LAST_MIN_CHANNELS
            fmt = MEMORY_FORMATS[conv.weight.dim()]
            assert conv.weight.is_contiguous(memory_format=fmt if wide else torch.contiguous_format), name
            converted += wide
        assert converted > 0

    @pytest.mark.bf16_inference
    def test_bf16_drift_from_fp32_is_bounded(self, golden):
        io, model = golden["io"], golden["model"]
        optimized = optimize_for_inference(model, precision="bf16")
        assert all(c.weight.dtype == torch.bfloat16 for c in optimized.modules() if isinstance(c, _ConvNd))
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
            fast = optimized(io["left"], io["right"]).float()
            autocast = model(io["left"], io["right"]).float()
        drift = (fast - golden["plain"]).abs()
        autocast_drift = (autocast - golden["plain"]).abs().mean().item()
        print(
            f"\nbf16 vs fp32 on the golden pair: optimised mean {drift.mean().item():.3f} px, "
            f"max {drift.max().item():.2f} px; plain autocast mean {autocast_drift:.3f} px"
        )
        assert torch.isfinite(fast).all() and (fast >= 0).all()
        assert drift.mean().item() < BF16_MEAN_BOUND_PX
        assert drift.mean().item() <= BF16_VS_AUTOCAST_RATIO * autocast_drift


# -- layers ----------------------------------------------------------------------------------


def _randomise_batchnorms(module: nn.Module, seed: int = 0) -> nn.Module:
    g = torch.Generator().manual_seed(seed)
    for bn in module.modules():
        if isinstance(bn, _BatchNorm):
            n = bn.num_features
            bn.running_mean.copy_(torch.randn(n, generator=g))
            bn.running_var.copy_(torch.rand(n, generator=g) + 0.5)
            bn.weight.data.copy_(torch.randn(n, generator=g))
            bn.bias.data.copy_(torch.randn(n, generator=g))
    return module.eval()


@pytest.mark.parametrize(
    "make, shape",
    [
        (lambda: BasicConv(16, 16, 3, 1, 1), (1, 16, 8, 8)),
        (lambda: BasicConv(16, 8, 4, 2, 1, deconv=True), (1, 16, 4, 4)),
        (lambda: BasicConv(16, 16, 3, 1, 1, is_3d=True), (1, 16, 4, 4, 4)),
        (lambda: BasicConv(16, 16, 4, 2, 1, deconv=True, is_3d=True), (1, 16, 2, 4, 4)),
        (lambda: nn.Sequential(nn.Conv2d(4, 16, 3, padding=1, bias=True), nn.BatchNorm2d(16), nn.ReLU()), (2, 4, 8, 8)),
    ],
    ids=["conv2d", "deconv2d", "conv3d", "deconv3d", "sequential"],
)
@pytest.mark.parametrize("channels_last", [False, True], ids=["contiguous", "channels_last"])
def test_folded_layer_matches_and_applies_no_batchnorm(make, shape, channels_last):
    torch.manual_seed(0)
    layer = _randomise_batchnorms(make())
    x = torch.randn(shape)
    optimized = optimize_for_inference(layer, channels_last=channels_last)
    called, _ = _batchnorm_calls(optimized)
    with torch.no_grad():
        torch.testing.assert_close(optimized(x), layer(x), rtol=1e-5, atol=1e-5)
    assert called == [] and conv_bn_pairs(optimized) == []


def test_leaves_unapplied_batchnorm_and_sequential_subclasses_alone():
    class Custom(nn.Sequential):  # its own forward: adjacency says nothing
        def forward(self, x):
            return self[0](x)

    model = nn.Sequential(BasicConv(4, 4, 1, bn=False), Custom(nn.Conv2d(4, 4, 1), nn.BatchNorm2d(4)))
    assert conv_bn_pairs(model) == []
    optimized = optimize_for_inference(model)
    assert isinstance(optimized[0].bn, nn.BatchNorm2d) and isinstance(optimized[1][1], nn.BatchNorm2d)


def test_optimizing_twice_changes_nothing_more():
    from ltnet.model.backbone import InvertedResidual

    torch.manual_seed(0)
    layer = _randomise_batchnorms(nn.Sequential(BasicConv(16, 16, 3, 1, 1), InvertedResidual(16, 16, 1, 2)))
    once = optimize_for_inference(layer)
    twice = optimize_for_inference(once)
    for a, b in zip(once.state_dict().values(), twice.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_caller_in_train_mode_stays_in_train_mode():
    layer = BasicConv(4, 4, 3, 1, 1).train()
    optimized = optimize_for_inference(layer)
    assert layer.training and layer.use_bn and isinstance(layer.bn, nn.BatchNorm2d)
    assert not optimized.training and not optimized.use_bn


@pytest.mark.bf16_inference
def test_bf16_model_also_runs_outside_autocast():
    torch.manual_seed(0)
    layer = _randomise_batchnorms(nn.Sequential(BasicConv(16, 16, 3, 1, 1), nn.Conv2d(16, 1, 1)))
    optimized = optimize_for_inference(layer, precision="bf16")
    x = torch.randn(1, 16, 8, 8)
    with torch.no_grad():
        out = optimized(x)
        expected = layer(x)
    assert out.dtype == torch.bfloat16
    torch.testing.assert_close(out.float(), expected, rtol=0.05, atol=0.1)


@pytest.mark.bf16_inference
def test_deep_copy_of_optimised_model_keeps_working():
    layer = _randomise_batchnorms(BasicConv(16, 16, 3, 1, 1))
    optimized = optimize_for_inference(layer, precision="bf16")
    x = torch.randn(1, 16, 8, 8)
    with torch.no_grad():
        torch.testing.assert_close(copy.deepcopy(optimized)(x), optimized(x), rtol=0, atol=0)


def test_raises_on_unknown_precision():
    with pytest.raises(ValueError, match=r"precision must be one of \('fp32', 'bf16'\), got 'fp16'"):
        optimize_for_inference(nn.Conv2d(1, 1, 1), precision="fp16")


def test_raises_when_a_declared_pair_does_not_fit():
    class Wrong(nn.Module):
        conv_bn_pairs = (("conv", "bn"),)

        def __init__(self):
            super().__init__()
            self.conv = nn.Conv2d(4, 8, 1)
            self.bn = nn.BatchNorm2d(4)

    with pytest.raises(ValueError, match=r"BatchNorm has 4 features, the convolution 8 output channels"):
        optimize_for_inference(Wrong())


FUSABLE_LAYERS = [
    # Inside a container: the copy keeps the class of the module given, so a block given alone stays unfused.
    (lambda: nn.Sequential(ResidualBlock(32, 2)), (1, 32, 24, 40)),
    (lambda: nn.Sequential(ResidualBranch(8, 5)), (1, 8, 16, 16)),
    (lambda: nn.Sequential(InvertedResidual(16, 16, 1, 6)), (1, 16, 12, 12)),
    (lambda: nn.Sequential(InvertedResidual(16, 24, 2, 6)), (1, 16, 13, 13)),
    (lambda: nn.Sequential(DepthwiseSeparable(16, 16)), (1, 16, 10, 10)),
    (lambda: BasicConv(16, 16, 3, 2, 1), (1, 16, 9, 9)),
    (lambda: BasicConv(8, 16, 3, 1, 1, is_3d=True), (1, 8, 4, 6, 10)),
    (lambda: nn.Sequential(nn.Conv2d(4, 16, 3, padding=1), nn.BatchNorm2d(16), nn.LeakyReLU(0.2)), (1, 4, 8, 8)),
]
FUSABLE_IDS = [
    "residual_block",
    "residual_branch",
    "inverted_residual_skip",
    "inverted_residual_stride2",
    "depthwise_separable_skip",
    "basic_conv",
    "basic_conv_3d",
    "sequential",
]


@pytest.mark.parametrize("make, shape", FUSABLE_LAYERS, ids=FUSABLE_IDS)
def test_fused_fp32_layer_matches_the_original(make, shape):
    torch.manual_seed(0)
    layer = _randomise_batchnorms(make())
    fused = optimize_for_inference(layer)
    assert any(isinstance(m, FusedConv) for m in fused.modules())
    x = torch.randn(shape)
    with torch.inference_mode():
        torch.testing.assert_close(fused(x), layer(x), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("make, shape", FUSABLE_LAYERS, ids=FUSABLE_IDS)
@pytest.mark.bf16_inference
def test_fused_bf16_layer_stays_within_bf16_rounding_of_fp32(make, shape):
    # bf16 keeps 8 significant bits (0.4 % relative rounding per value): the fused layer and the
    # unfused one both stay within 1 % of the fp32 output on average. (The fused add takes the
    # residual in bf16 where autocast adds a float32 one in float32: in the network the residual
    # is already bf16; the real-pair bound is tests/model/test_default_weights.py's.)
    torch.manual_seed(0)
    layer = _randomise_batchnorms(make())
    x = torch.randn(shape)
    with torch.inference_mode():
        expected = layer(x)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            fused = optimize_for_inference(layer, precision="bf16")(x).float()
            plain = optimize_for_inference(layer, precision="bf16", fuse=False)(x).float()
    scale = expected.abs().mean()
    assert (fused - expected).abs().mean() < 0.01 * scale
    assert (plain - expected).abs().mean() < 0.01 * scale


def test_fused_layers_run_the_plain_ops_with_gradients():
    torch.manual_seed(0)
    layer = _randomise_batchnorms(nn.Sequential(ResidualBlock(8, 1)))
    fused = optimize_for_inference(layer).requires_grad_(True)
    x = torch.randn(1, 8, 12, 12, requires_grad=True)
    out = fused(x)
    out.sum().backward()
    assert x.grad is not None and fused[0].conv1.conv.weight.grad is not None
    with torch.no_grad():
        torch.testing.assert_close(out.detach(), layer(x), rtol=1e-5, atol=1e-5)


def test_fp32_fused_copy_under_bf16_autocast_computes_in_bf16_like_the_unfused_copy():
    # oneDNN's fused call would run in the weights' float32; the fallback lets autocast decide.
    torch.manual_seed(0)
    layer = _randomise_batchnorms(BasicConv(16, 16, 3, 1, 1))
    x = torch.randn(1, 16, 8, 8)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        fused = optimize_for_inference(layer)(x)
        plain = optimize_for_inference(layer, fuse=False)(x)
    assert fused.dtype == plain.dtype == torch.bfloat16
    torch.testing.assert_close(fused, plain, rtol=0, atol=0)


def test_fuse_false_keeps_the_plain_modules():
    layer = _randomise_batchnorms(nn.Sequential(ResidualBlock(8, 1), BasicConv(8, 8, 3, 1, 1)))
    plain = optimize_for_inference(layer, fuse=False)
    assert not any(isinstance(m, (FusedConv, FusedResidualBlock)) for m in plain.modules())
    assert isinstance(plain[0], ResidualBlock) and plain[1].use_relu


def test_fused_conv_refuses_an_unknown_activation():
    with pytest.raises(ValueError, match="activation must be one of"):
        FusedConv(nn.Conv2d(2, 2, 1), "gelu")


def test_channels_last_min_channels_leaves_narrower_convolutions_contiguous():
    layer = nn.Sequential(nn.Conv2d(3, 16, 3, padding=1), nn.Conv2d(16, 16, 3, padding=1))
    optimized = optimize_for_inference(layer, channels_last_min_channels=16)
    assert optimized[0].weight.is_contiguous() and not optimized[0].weight.is_contiguous(
        memory_format=torch.channels_last
    )
    assert optimized[1].weight.is_contiguous(memory_format=torch.channels_last)
    every = optimize_for_inference(layer)
    assert every[0].weight.is_contiguous(memory_format=torch.channels_last)


_ONE_WIDE_3D_CHECK = """
import torch
from ltnet.model.layers import BasicConv
from ltnet.model.optimize import optimize_for_inference
torch.manual_seed(0)
layer = BasicConv(32, 48, 3, 2, 1, is_3d=True).eval()
x = torch.randn(1, 32, 2, 40, 2)
with torch.inference_mode():
    expected = layer(x)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = optimize_for_inference(layer, precision="bf16")(x).float()
assert out.shape == expected.shape == (1, 48, 1, 20, 1), out.shape
assert torch.isfinite(out).all(), "non-finite output"
torch.testing.assert_close(out, expected, rtol=0.05, atol=0.1)
"""


@pytest.mark.bf16_inference
def test_bf16_strided_3d_convolution_with_a_1_wide_output_is_right():
    # oneDNN's bf16 kernel leaves rows of such an output unwritten (the hourglass of a 32-px-wide
    # pair); MALLOC_PERTURB_ fills fresh memory with garbage so that unwritten rows cannot pass.
    import os
    import subprocess
    import sys

    env = {**os.environ, "MALLOC_PERTURB_": "1"}
    result = subprocess.run([sys.executable, "-c", _ONE_WIDE_3D_CHECK], env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]
