"""FastLTNet, the real-time network: its operators against the plain-torch references, its
training outputs and loss, its checkpoints and their refusals, and StereoMatcher(model="fast")."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from ltnet.inference import StereoMatcher
from ltnet.losses import LTNetLoss
from ltnet.model import LTNet, load_model
from ltnet.model.backbone import MobileNetV2Backbone
from ltnet.model.fast import FAST_OUTPUT_NAMES, FastLTNet, StackedInputConv, warp_from_right
from ltnet.model.layers import BasicConv
from ltnet.model.loading import load_weights_into
from ltnet.model.optimize import optimize_for_inference
from ltnet.train.objectives import SupervisedObjective


def _pair(height=64, width=128, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(1, 3, height, width, generator=g), torch.randn(1, 3, height, width, generator=g)


@pytest.fixture(scope="module")
def trained_like() -> FastLTNet:
    """A seeded FastLTNet with non-trivial BatchNorm statistics (one train-mode pass)."""
    torch.manual_seed(0)
    model = FastLTNet(max_disp=64)
    with torch.no_grad():
        model.train()(*_pair(seed=5))
    return model.eval()


def test_backbone_blocks_give_the_first_levels_of_the_whole_backbone():
    torch.manual_seed(0)
    whole = MobileNetV2Backbone().eval()
    trunk = MobileNetV2Backbone(blocks=3).eval()
    trunk.load_state_dict({k: v for k, v in whole.state_dict().items() if k in trunk.state_dict()})
    image = torch.randn(1, 3, 64, 64)
    with torch.no_grad():
        levels = whole.levels(image)
        x4, x8, *_ = whole(image)
        ours = trunk.levels(image)
    assert [tuple(t.shape) for t in ours] == [(1, 16, 32, 32), (1, 24, 16, 16), (1, 32, 8, 8)]
    for a, b in zip(ours, levels):
        torch.testing.assert_close(a, b)
    torch.testing.assert_close(ours[1], x4)
    torch.testing.assert_close(ours[2], x8)
    with pytest.raises(ValueError, match="blocks must be in"):
        MobileNetV2Backbone(blocks=0)


@pytest.mark.parametrize("mode", ["train", "eval", "folded"])
def test_stacked_input_conv_is_a_1x1_basic_conv_over_the_concatenation(mode):
    torch.manual_seed(0)
    stacked = StackedInputConv(7, 5)
    plain = BasicConv(7, 5, 1)
    with torch.no_grad():
        stacked.bn.running_mean.uniform_(-1, 1)
        stacked.bn.running_var.uniform_(0.5, 2)
        stacked.bn.weight.uniform_(0.5, 2)
    plain.load_state_dict(stacked.state_dict())
    channels_first = torch.randn(2, 3, 4, 6)
    channels_last = torch.randn(2, 4, 4, 6).contiguous(memory_format=torch.channels_last)
    stacked.train(mode == "train")
    plain.train(mode == "train")
    if mode == "folded":
        stacked, plain = optimize_for_inference(stacked), optimize_for_inference(plain)
    with torch.no_grad():
        ours = stacked(channels_first, channels_last)
        theirs = plain(torch.cat((channels_first, channels_last), dim=1))
    torch.testing.assert_close(ours, theirs, atol=1e-5, rtol=1e-5)
    assert ours.is_contiguous(memory_format=torch.channels_last)
    with pytest.raises(ValueError, match="6 channels, expected 7"):
        stacked(channels_first, channels_first)


def test_native_operators_match_the_reference_ones(trained_like):
    reference = FastLTNet(max_disp=64, reference_ops=True).eval()
    reference.load_state_dict(trained_like.state_dict())
    left, right = _pair()
    with torch.no_grad():
        ours = trained_like.forward_views(left, right)
        theirs = reference.forward_views(left, right)
    for key in theirs:
        torch.testing.assert_close(ours[key], theirs[key], atol=1e-4, rtol=1e-4)


def test_eval_output_is_the_views_disparity_and_in_range(trained_like):
    left, right = _pair()
    with torch.no_grad():
        disp = trained_like(left, right)
        views = trained_like.forward_views(left, right)
    assert disp.shape == (1, 1, 64, 128)
    torch.testing.assert_close(disp, views["disp"])
    # A convex combination of soft-argmin values in [0, D - 1] bins, times 4.
    assert float(disp.min()) >= 0 and float(disp.max()) <= 4 * (64 // 4 - 1) + 1e-4
    for key in ("disp_left_low", "disp_lrr_low", "disp_right_low", "topk_mass"):
        assert views[key].shape == (1, 1, 16, 32), key
    assert float(views["topk_mass"].min()) >= 0 and float(views["topk_mass"].max()) <= 1 + 1e-6


def test_train_mode_outputs_feed_the_loss_and_reach_every_parameter():
    torch.manual_seed(0)
    model = FastLTNet(max_disp=64).train()
    left, right = _pair()
    outputs = model(left, right)
    assert [tuple(o.shape) for o in outputs] == [(1, 64, 128)] + [(1, 16, 32)] * 4
    gt = torch.full((1, 1, 64, 128), 10.0)
    objective = SupervisedObjective(64, model="fast")
    assert objective.components == (*FAST_OUTPUT_NAMES, "epe")
    loss, parts = objective(model, {"left": left, "right": right, "disp": gt, "valid": gt > 0})
    loss.backward()
    assert set(parts) == {*FAST_OUTPUT_NAMES, "epe"}
    # Hand check of the weighted sum: 1.0 final, 0.3 each top-k 1/4 output, 0.5 each soft-argmin one.
    expected = (
        parts["final"]
        + 0.3 * (parts["left_low"] + parts["right_low"])
        + 0.5 * (parts["left_soft"] + parts["right_soft"])
    )
    torch.testing.assert_close(loss.detach(), expected)
    missing = [name for name, p in model.named_parameters() if p.grad is None]
    assert missing == []


def test_loss_refuses_outputs_that_do_not_pair_with_targets():
    with pytest.raises(ValueError, match="names and targets"):
        LTNetLoss(64, weights=(1.0,), names=("final",), targets=("left_low",))
    with pytest.raises(ValueError, match="targets must be among"):
        LTNetLoss(64, weights=(1.0, 1.0), names=("final", "x"), targets=("left_full", "middle"))


def test_checkpoint_round_trip_rebuilds_the_fast_network(tmp_path, trained_like):
    path = tmp_path / "fast.pt"
    trained_like.save(path)
    loaded = load_model(path, max_disp=32)  # a smaller range runs at the trained one
    assert isinstance(loaded, FastLTNet) and loaded.max_disp == 64
    left, right = _pair()
    with torch.no_grad():
        torch.testing.assert_close(loaded(left, right), trained_like(left, right))
    with pytest.raises(ValueError, match="at most 64 px"):
        load_model(path, max_disp=96)
    with pytest.raises(ValueError, match="holds the 'fast' model"):
        load_model(path, max_disp=64, model="default")
    with pytest.raises(ValueError, match="not a published LTNet"):
        load_model(path, max_disp=64, kind="published")


def test_starts_from_an_ltnet_checkpoint_with_the_shared_backbone(tmp_path):
    torch.manual_seed(1)
    teacher = LTNet(max_disp=64)
    path = tmp_path / "ltnet.pt"
    teacher.save(path)
    torch.manual_seed(2)
    student = FastLTNet(max_disp=64)
    decode_before = student.decode.conv.weight.clone()
    load_weights_into(student, path, "--init-weights")
    for key, value in student.feature.state_dict().items():
        torch.testing.assert_close(value, teacher.feature.state_dict()[key])
    torch.testing.assert_close(student.decode.conv.weight, decode_before)
    with pytest.raises(ValueError, match="not a checkpoint the fast network can start from"):
        load_weights_into(student, {"state_dict": {"x": torch.zeros(1)}, "metadata": {}}, "--init-weights")
    with pytest.raises(ValueError, match="holds the 'default' model"):
        load_model(path, max_disp=64, model="fast")


def test_rejects_bad_shapes_with_named_arguments(trained_like):
    with pytest.raises(ValueError, match="multiple of 32"):
        FastLTNet(max_disp=40)
    left, right = _pair()
    with pytest.raises(ValueError, match="right must have the shape"):
        trained_like(left, right[..., :64])
    with pytest.raises(ValueError, match="multiples of 32"):
        trained_like(left[..., :60], right[..., :60])


def test_stereo_matcher_runs_the_fast_model_and_clips_to_max_disp(trained_like, tmp_path):
    path = tmp_path / "fast.pt"
    trained_like.save(path)
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (50, 90, 3), dtype=np.uint8)
    right = np.roll(left, -4, axis=1)
    matcher = StereoMatcher(path, max_disp=20)
    assert matcher.model_name == "fast" and matcher.network_max_disp == 64
    disp, confidence = matcher.compute(left, right, return_confidence=True)
    assert disp.shape == confidence.shape == (50, 90) and disp.dtype == np.float32
    assert float(disp.max()) <= 20 and float(disp.min()) >= 0
    plain = StereoMatcher(path, max_disp=20, optimize=False).compute(left, right)
    np.testing.assert_allclose(disp, plain, atol=1e-3)
    with pytest.raises(ValueError, match="at most 64 px"):
        StereoMatcher(path, max_disp=100)
    with pytest.raises(ValueError, match="model must be one of"):
        StereoMatcher(model="quick")


def test_packaged_fast_model_is_chosen_by_name():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # no weights shipped: a seeded random network
        matcher = StereoMatcher(model="fast", max_disp=64)
    assert isinstance(matcher.model, FastLTNet)
    assert matcher.model_name == "fast"


def test_plain_features_variant_runs_saves_and_warm_starts_from_the_mobilenet_one(tmp_path, trained_like):
    torch.manual_seed(3)
    plain = FastLTNet(max_disp=64, features="plain").eval()
    left, right = _pair()
    with torch.no_grad():
        assert plain(left, right).shape == (1, 1, 64, 128)
    path = tmp_path / "plain.pt"
    plain.save(path)
    loaded = load_model(path, max_disp=64)
    assert loaded.features == "plain"
    with torch.no_grad():
        torch.testing.assert_close(loaded(left, right), plain(left, right))
    # From the mobilenet variant: everything after the features is shared, the features are not.
    source = tmp_path / "mobilenet.pt"
    trained_like.save(source)
    load_weights_into(plain, source, "--init-weights")
    torch.testing.assert_close(plain.hourglass.cost.weight, trained_like.hourglass.cost.weight)
    assert not torch.equal(plain.feature.level2.conv.weight[:, :3], trained_like.feature.conv_stem.weight[:16])
    with pytest.raises(ValueError, match="features must be one of"):
        FastLTNet(max_disp=64, features="resnet")


def test_context_levels_start_as_the_checkpoint_without_them_then_learn(tmp_path, trained_like):
    source = tmp_path / "no_context.pt"
    trained_like.save(source)
    left, right = _pair(height=128, width=256, seed=7)
    for context in (1, 2):
        torch.manual_seed(4)
        deep = FastLTNet(max_disp=64, context=context)
        load_weights_into(deep, source, "--init-weights")
        with torch.no_grad():
            # The new levels' output convolution starts at zero: the same function as the source.
            torch.testing.assert_close(deep.eval()(left, right), trained_like(left, right))
        # ... yet it is not stuck there: the loss reaches the zero convolution and the levels below it.
        outputs = deep.train()(left, right)
        sum(o.mean() for o in outputs).backward()
        assert deep.hourglass.context_out.weight.grad.abs().sum() > 0
        assert len(deep.hourglass.context_down) == context
        path = tmp_path / f"context{context}.pt"
        deep.eval().save(path)
        loaded = load_model(path, max_disp=64)
        assert loaded.context == context and loaded.metadata()["context"] == context
        with torch.no_grad():
            torch.testing.assert_close(loaded(left, right), deep(left, right))
    # Checkpoints written before context levels existed load as context 0.
    assert load_model(source, max_disp=64).context == 0
    for bad in (3, -1, True, 1.0):
        with pytest.raises(ValueError, match="context must be an int from 0 to 2"):
            FastLTNet(max_disp=64, context=bad)


@pytest.mark.parametrize("channels_last", [False, True])
def test_upsampling_from_quarter_resolution_logits_is_the_full_resolution_softmax(channels_last):
    from torch.nn import functional as F

    from ltnet.model.upsampling import context_upsample, context_upsample_from_logits

    g = torch.Generator().manual_seed(11)
    disp = torch.rand(2, 1, 5, 7, generator=g) * 16
    logits = torch.randn(2, 144, 5, 7, generator=g) * 3
    if channels_last:
        logits = logits.contiguous(memory_format=torch.channels_last)
    expected = context_upsample(disp, torch.softmax(F.pixel_shuffle(logits, 4), dim=1))
    torch.testing.assert_close(context_upsample_from_logits(disp, logits), expected)
    # By hand at one pixel: full-resolution (4 * 2 + 1, 4 * 3 + 2) lies in 1/4 pixel (2, 3),
    # sub-pixel (1, 2), whose neighbour k has logit channel 16 k + 4 * 1 + 2.
    weights = torch.softmax(logits[0, [16 * k + 6 for k in range(9)], 2, 3], dim=0)
    neighbours = disp[0, 0, 1:4, 2:5].reshape(9)
    torch.testing.assert_close(context_upsample_from_logits(disp, logits)[0, 0, 9, 14], (weights * neighbours).sum())
    with pytest.raises(ValueError, match="logits must be"):
        context_upsample_from_logits(disp, logits[:, :9])


def _plain_with_context(max_disp: int, seed: int) -> FastLTNet:
    """A seeded plain FastLTNet with one context level that matters (its zero-started output
    convolution made non-zero) and non-trivial BatchNorm statistics, in eval mode."""
    torch.manual_seed(seed)
    model = FastLTNet(max_disp=max_disp, features="plain", context=1)
    with torch.no_grad():
        model.train()(*_pair(seed=seed + 1))
        torch.nn.init.normal_(model.hourglass.context_out.weight, std=0.05)
    return model.eval()


def test_narrowed_weights_compute_the_wide_network_with_its_volume_zero_beyond_the_range(tmp_path):
    from ltnet.model.fast import TARGET_CHANNELS, narrow_range

    wide = _plain_with_context(max_disp=128, seed=8)
    # By hand: the first layer's columns are 32 correlation bins, 4 x 32 target bins, 32 feature
    # channels; 64 px keeps bins 0-15 of the first five groups and every feature column.
    state = {k: v.clone() for k, v in wide.state_dict().items()}
    state["hourglass.stem.0.conv.weight"] = torch.arange(5 * 32 + 32, dtype=torch.float32).expand(32, -1)[
        ..., None, None
    ]
    kept = narrow_range(state, 64)["hourglass.stem.0.conv.weight"][0, :, 0, 0].long().tolist()
    assert kept == [g * 32 + d for g in range(5) for d in range(16)] + list(range(160, 192))
    # The narrowed network's hourglass on a 16-bin volume is the wide one's on that volume padded
    # with zeros to 32 bins, in its first 16 cost channels.
    narrow = FastLTNet(max_disp=64, features="plain", context=1)
    path = tmp_path / "wide.pt"
    wide.save(path)
    load_weights_into(narrow, path, "--init-weights")
    narrow.eval()
    g = torch.Generator().manual_seed(10)
    corr = torch.randn(1, 16, 16, 32, generator=g)
    target = torch.randn(1, TARGET_CHANNELS, 16, 16, 32, generator=g)
    feature = torch.randn(1, 32, 16, 32, generator=g)
    padded_corr = torch.cat([corr, torch.zeros_like(corr)], 1)
    padded_target = torch.cat([target, torch.zeros_like(target)], 2).reshape(1, TARGET_CHANNELS * 32, 16, 32)
    with torch.no_grad():
        expected = wide.hourglass(padded_corr, padded_target, feature)[:, :16]
        got = narrow.hourglass(corr, target.reshape(1, TARGET_CHANNELS * 16, 16, 32), feature)
    torch.testing.assert_close(got, expected)
    narrow.save(tmp_path / "narrow.pt")
    with pytest.raises(ValueError, match="trained for 64 px"):
        load_weights_into(
            FastLTNet(max_disp=128, features="plain", context=1), tmp_path / "narrow.pt", "--init-weights"
        )
    with pytest.raises(ValueError, match="cannot widen them"):
        narrow_range(narrow.state_dict(), 128)


def test_a_wider_hourglass_starts_as_the_narrower_checkpoint_and_its_new_channels_learn(tmp_path):
    narrow = _plain_with_context(max_disp=64, seed=12)
    source = tmp_path / "narrow.pt"
    narrow.save(source)
    wide = FastLTNet(max_disp=64, features="plain", context=1, hourglass_channels=(48, 64, 96))
    load_weights_into(wide, source, "--init-weights")
    left, right = _pair(height=128, width=256, seed=14)
    with torch.no_grad():
        torch.testing.assert_close(wide.eval()(left, right), narrow(left, right))
    # The old channels' weights are copied, the new channels' columns zero for the old outputs,
    # and the new channels' own filters keep their random start.
    stem = wide.hourglass.stem[1].conv.weight
    torch.testing.assert_close(stem[:32, :32], narrow.hourglass.stem[1].conv.weight)
    assert stem[:32, 32:].abs().sum() == 0 and stem[32:].abs().sum() > 0
    outputs = wide.train()(left, right)
    sum(o.mean() for o in outputs).backward()
    assert wide.hourglass.cost.weight.grad[:, 32:].abs().sum() > 0  # the zero columns learn
    path = tmp_path / "wide.pt"
    wide.eval().save(path)
    loaded = load_model(path, max_disp=64)
    assert loaded.hourglass_channels == (48, 64, 96) and loaded.metadata()["hourglass_channels"] == [48, 64, 96]
    with torch.no_grad():
        torch.testing.assert_close(loaded(left, right), wide(left, right))
    assert load_model(source, max_disp=64).hourglass_channels == (32, 48, 64)  # older checkpoints
    with pytest.raises(ValueError, match="hourglass_channels must be 3 positive ints"):
        FastLTNet(max_disp=64, hourglass_channels=(32, 48))


def test_warp_from_right_is_grid_sample_along_the_row_with_border_columns():
    g = torch.Generator().manual_seed(21)
    features = torch.randn(2, 5, 6, 17, generator=g)
    # Integer, fractional, beyond the left border and beyond the right one (negative disparity).
    disp = torch.rand(2, 1, 6, 17, generator=g) * 8
    disp[0, 0, 0] = 3.0
    disp[0, 0, 1] = 30.0
    disp[1, 0, 2] = -4.5
    warped = warp_from_right(features, disp)
    h, w = features.shape[-2:]
    x = (torch.arange(w).view(1, 1, w) - disp[:, 0]).clamp(0, w - 1)
    y = torch.arange(h, dtype=torch.float32).view(1, h, 1).expand_as(x)
    grid = torch.stack((2 * x / (w - 1) - 1, 2 * y / (h - 1) - 1), dim=-1)
    expected = torch.nn.functional.grid_sample(features, grid, mode="bilinear", align_corners=True)
    torch.testing.assert_close(warped, expected)
    # By hand: an integer disparity of 3 reads column x - 3, the first three read column 0.
    torch.testing.assert_close(warped[0, :, 0, 3:], features[0, :, 0, :-3])
    torch.testing.assert_close(warped[0, :, 0, :3], features[0, :, 0, :1].expand(5, 3))
    torch.testing.assert_close(warped[0, :, 1], features[0, :, 1, :1].expand(5, w))
    # The same on channels-last features.
    torch.testing.assert_close(warp_from_right(features.contiguous(memory_format=torch.channels_last), disp), expected)


def test_refinement_starts_as_the_checkpoint_without_it_then_learns(tmp_path):
    plain = _plain_with_context(max_disp=64, seed=12)
    source = tmp_path / "unrefined.pt"
    plain.save(source)
    torch.manual_seed(3)
    refined = FastLTNet(max_disp=64, features="plain", context=1, refine_channels=8)
    load_weights_into(refined, source, "--init-weights")
    left, right = _pair(height=128, width=256, seed=16)
    with torch.no_grad():
        # The residual convolution starts at zero: the same disparities as the source.
        torch.testing.assert_close(refined.eval()(left, right), plain(left, right))
    # Its stem projects the right view and then warps the projection: the same as the 1x1
    # BasicConv over the left view and the warped right one (the warp commutes with it).
    g = torch.Generator().manual_seed(17)
    x2_left, x2_right = torch.randn(1, 16, 32, 64, generator=g), torch.randn(1, 16, 32, 64, generator=g)
    half = torch.rand(1, 1, 32, 64, generator=g) * 6
    with torch.no_grad():
        expected = refined.refine.stem(torch.cat((x2_left, warp_from_right(x2_right, half)), dim=1))
        torch.testing.assert_close(refined.refine._stem(x2_left, x2_right, half), expected)
    outputs = refined.train()(left, right)
    outputs[0].mean().backward()
    assert refined.refine.residual.weight.grad.abs().sum() > 0
    # Once the residual is not zero, the refinement changes the disparity, and never below 0.
    with torch.no_grad():
        refined.refine.residual.weight.normal_(std=0.5)
        out = refined.eval()(left, right)
    assert (out - plain(left, right)).abs().max() > 0.1 and out.min() >= 0
    path = tmp_path / "refined.pt"
    refined.save(path)
    loaded = load_model(path, max_disp=64)
    assert loaded.refine_channels == 8 and loaded.metadata()["refine_channels"] == 8
    with torch.no_grad():
        torch.testing.assert_close(loaded(left, right), out)
        torch.testing.assert_close(optimize_for_inference(loaded)(left, right), out, atol=1e-3, rtol=1e-4)
    assert load_model(source, max_disp=64).refine is None  # checkpoints from before the option
    for bad in (-1, True, 2.0):
        with pytest.raises(ValueError, match="refine_channels must be an int >= 0"):
            FastLTNet(max_disp=64, refine_channels=bad)
