"""Tests of ltnet.model: the published checkpoint layout, golden outputs, gradients, checkpoints.

Golden data and weights live in the shared folder (``/work/shared`` next to the checkout, or
``$LTNET_SHARED``); tests that need it are skipped when it is absent. Inputs are kept small
(32 x 64, max_disp 32) except the golden 128 x 256 pair.
"""

from __future__ import annotations

import copy
import os
import pickle
from pathlib import Path

import pytest
import torch
from op_cases import native_ops_available

from ltnet.model import LTNet, MobileNetV2Backbone, imagenet_state_dict_to_backbone, load_imagenet_weights
from ltnet.model.loading import load_published, load_saved

SHARED = Path(os.environ.get("LTNET_SHARED", Path(__file__).resolve().parents[3] / "shared"))
GOLDEN = SHARED / "reference" / "golden"
KEY_LIST = SHARED / "reference" / "official_state_dict.txt"
IMAGENET = SHARED / "weights" / "mobilenet_v2-b0353104.pth"

# float32 agreement with the published outputs (pixels).
GOLDEN_ATOL = 1e-3
# Small inputs for everything else.
SMALL_SHAPE = (1, 3, 32, 64)
SMALL_MAX_DISP = 32

PARAMS_TOTAL = 3_689_017
PARAMS_WITHOUT_UNUSED_DECONV = 3_110_905
# Parameters the forward never uses: the published feature module's extra decoder, and BatchNorms
# that the published model creates but does not apply (bn=False layers).
UNUSED_PREFIXES = (
    "feature.deconv32_16.",
    "hourglass_fusion.conv1_up.bn.",
    "mid_8x.bn.",
    "mid_16x.0.bn.",
)


def _needs(path: Path) -> pytest.MarkDecorator:
    return pytest.mark.skipif(not path.exists(), reason=f"shared test data not found: {path} (set LTNET_SHARED)")


NATIVE = native_ops_available()
# Model tests run single-threaded by default: on a shared 2-core box, two OpenMP threads per
# process oversubscribe the cores and a small forward becomes ~30x slower. Thread-count
# independence is the kernel tests' concern.
TEST_THREADS = int(os.environ.get("LTNET_TEST_THREADS", "1"))
# The golden files were made with 2 threads. With rounding="floor" the LRR warp is discontinuous
# at integer positions x + d, and saturated top-2 soft-argmins give integer disparities: on the
# golden pair one right-view disparity is 9.0 at 1 thread and 8.999992 at 2 (convolution
# accumulation order), which moves one warp target and changes ~13 % of the output by up to 2 px.
# The floor comparisons therefore run with the golden thread count.
GOLDEN_THREADS = int(os.environ.get("LTNET_GOLDEN_THREADS", "2"))
# Golden tests use the native kernels where they are built, else the plain-torch operators.
USE_REFERENCE = not NATIVE


@pytest.fixture(autouse=True, scope="module")
def _threads():
    before = torch.get_num_threads()
    torch.set_num_threads(TEST_THREADS)
    yield
    torch.set_num_threads(before)


def _pair(seed: int = 0, shape: tuple[int, ...] = SMALL_SHAPE) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    return torch.randn(shape, generator=g), torch.randn(shape, generator=g)


def _small_model(seed: int = 0, **kwargs) -> LTNet:
    torch.manual_seed(seed)
    kwargs.setdefault("reference_ops", USE_REFERENCE)
    return LTNet(max_disp=SMALL_MAX_DISP, **kwargs)


def _published_keys() -> list[tuple[str, tuple[int, ...]]]:
    entries = []
    for line in KEY_LIST.read_text().splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        key, shape = line.split()
        entries.append((key, () if shape == "-" else tuple(int(s) for s in shape.split("x"))))
    return entries


def _random_published_state_dict() -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    sd = {}
    for key, shape in _published_keys():
        if key.endswith("num_batches_tracked"):
            sd[key] = torch.tensor(7)
        elif key.endswith("running_var"):
            sd[key] = torch.rand(shape, generator=g) + 0.5
        else:
            sd[key] = torch.randn(shape, generator=g)
    return sd


# -- golden outputs of the published implementation ------------------------------------------


@pytest.fixture(scope="module")
def golden(golden_dir):
    io = torch.load(golden_dir / "io_128x256.pt", weights_only=True)
    model = load_published(
        golden_dir / "published_seed7_maxdisp64.pt",
        max_disp=io["max_disp"],
        warp_rounding="floor",
        reference_ops=USE_REFERENCE,
    )
    return model, io


@_needs(GOLDEN)
class TestGolden:
    @pytest.fixture(autouse=True)
    def _golden_threads(self):
        before = torch.get_num_threads()
        torch.set_num_threads(GOLDEN_THREADS)
        yield
        torch.set_num_threads(before)

    def test_eval_floor_matches_published(self, golden):
        model, io = golden
        model.eval().warp_rounding = "floor"
        with torch.no_grad():
            out = model(io["left"], io["right"])
        assert out.shape == (1, 1, 128, 256)
        torch.testing.assert_close(out.squeeze(1), io["eval_floor"], atol=GOLDEN_ATOL, rtol=0)

    def test_eval_nearest_matches_published(self, golden):
        model, io = golden
        model.eval().warp_rounding = "nearest"
        try:
            with torch.no_grad():
                out = model(io["left"], io["right"])
        finally:
            model.warp_rounding = "floor"
        torch.testing.assert_close(out.squeeze(1), io["eval_nearest"], atol=GOLDEN_ATOL, rtol=0)

    def test_train_outputs_match_published(self, golden):
        model, io = golden
        # A copy: train mode updates the BatchNorm running statistics the eval tests rely on.
        model = copy.deepcopy(model).train()
        model.warp_rounding = "floor"
        with torch.no_grad():
            outs = model(io["left"], io["right"])
        assert len(outs) == len(io["train_floor"]) == 6
        for i, (ours, theirs) in enumerate(zip(outs, io["train_floor"])):
            assert ours.shape == theirs.shape, f"output {i}"
            torch.testing.assert_close(ours, theirs, atol=GOLDEN_ATOL, rtol=0, msg=f"train output {i}")


# -- the published checkpoint layout ---------------------------------------------------------


def test_parameter_count_matches_published():
    model = LTNet(max_disp=SMALL_MAX_DISP, reference_ops=True)
    total = sum(p.numel() for p in model.parameters())
    deconv = sum(p.numel() for n, p in model.named_parameters() if n.startswith("feature.deconv32_16."))
    assert total == PARAMS_TOTAL
    assert total - deconv == PARAMS_WITHOUT_UNUSED_DECONV


@_needs(KEY_LIST)
def test_state_dict_keys_and_shapes_equal_published_list():
    ours = {k: tuple(v.shape) for k, v in LTNet(max_disp=SMALL_MAX_DISP, reference_ops=True).state_dict().items()}
    assert ours == dict(_published_keys())


@_needs(KEY_LIST)
@pytest.mark.parametrize("wrap", ["raw", "model", "state_dict", "module_prefix"])
def test_from_official_loads_published_format(wrap, tmp_path):
    sd = _random_published_state_dict()
    obj = {
        "raw": sd,
        "model": {"model": sd, "epoch": 3},
        "state_dict": {"state_dict": sd},
        "module_prefix": {"module." + k: v for k, v in sd.items()},
    }[wrap]
    path = tmp_path / "published.ckpt"
    torch.save(obj, path)
    for source in (obj, path):
        model = load_published(source, max_disp=SMALL_MAX_DISP, reference_ops=True)
        assert model.warp_rounding == "floor"
        loaded = model.state_dict()
        assert set(loaded) == set(sd)
        assert all(torch.equal(loaded[k], sd[k].to(loaded[k].dtype)) for k in sd)


@_needs(KEY_LIST)
def test_from_official_names_missing_and_unexpected_keys():
    sd = _random_published_state_dict()
    del sd["desc.bias"]
    sd["extra.weight"] = torch.zeros(1)
    with pytest.raises(KeyError, match=r"missing.*desc\.bias.*unexpected.*extra\.weight"):
        load_published(sd, max_disp=SMALL_MAX_DISP, reference_ops=True)


def test_save_then_load_restores_weights_and_settings(tmp_path):
    model = _small_model(warp_rounding="floor").eval()
    path = tmp_path / "ours.pt"
    model.save(path)
    raw = torch.load(path, weights_only=True)
    assert raw["metadata"]["max_disp"] == SMALL_MAX_DISP
    assert raw["metadata"]["warp_rounding"] == "floor"
    assert "ltnet_version" in raw["metadata"]
    restored = load_saved(path, reference_ops=USE_REFERENCE).eval()
    assert restored.max_disp == SMALL_MAX_DISP and restored.warp_rounding == "floor"
    left, right = _pair()
    with torch.no_grad():
        torch.testing.assert_close(restored(left, right), model(left, right), atol=0, rtol=0)


def test_load_rejects_published_file_without_metadata(tmp_path):
    path = tmp_path / "bare.pt"
    torch.save(LTNet(max_disp=SMALL_MAX_DISP, reference_ops=True).state_dict(), path)
    with pytest.raises(ValueError, match="load_published"):
        load_saved(path, reference_ops=True)


# -- behaviour ------------------------------------------------------------------------------


@pytest.mark.skipif(not NATIVE, reason="native ltnet kernels are not built")
def test_native_and_reference_ops_give_same_output():
    native = _small_model(reference_ops=False).eval()
    reference = _small_model(reference_ops=True).eval()
    reference.load_state_dict(native.state_dict())
    left, right = _pair()
    with torch.no_grad():
        torch.testing.assert_close(native(left, right), reference(left, right), atol=1e-4, rtol=0)


def test_train_mode_returns_six_predictions_with_published_shapes():
    model = _small_model().train()
    left, right = _pair(shape=(2, 3, 32, 64))
    with torch.no_grad():
        outs = model(left, right)
    assert [tuple(o.shape) for o in outs] == [(2, 32, 64)] + [(2, 8, 16)] * 5
    assert all(bool((o >= 0).all()) for o in outs[:2])


def test_eval_mode_returns_b1hw_disparity():
    model = _small_model().eval()
    left, right = _pair(shape=(2, 3, 32, 64))
    with torch.no_grad():
        out = model(left, right)
    assert out.shape == (2, 1, 32, 64)
    assert bool(torch.isfinite(out).all()) and bool((out >= 0).all())


class TestForwardViews:
    def test_final_disparity_is_bit_identical_to_eval_forward(self):
        model = _small_model().eval()
        left, right = _pair(shape=(2, 3, 32, 64))
        with torch.no_grad():
            views = model.forward_views(left, right)
            disp = model(left, right)
        torch.testing.assert_close(views["disp"], disp, atol=0, rtol=0)

    def test_shapes_and_ranges(self):
        model = _small_model().eval()
        left, right = _pair(shape=(2, 3, 32, 64))
        with torch.no_grad():
            views = model.forward_views(left, right)
        assert views["disp"].shape == (2, 1, 32, 64)
        for key in ("disp_left_low", "disp_lrr_low", "disp_right_low", "topk_mass"):
            assert views[key].shape == (2, 1, 8, 16), key
        for key in ("disp_left_low", "disp_right_low"):
            # x4 bins: within [0, max_disp - 4] full-resolution pixels.
            assert bool((views[key] >= 0).all()) and bool((views[key] <= SMALL_MAX_DISP - 4).all()), key
        # The top-2 of D = 8 probabilities hold at least 2/8 and at most all of the mass.
        mass = views["topk_mass"]
        assert bool((mass >= 2 / 8 - 1e-6).all()) and bool((mass <= 1 + 1e-6).all())

    def test_low_disparities_are_the_lrr_inputs_and_output_times_four(self):
        model = _small_model().eval()
        left, right = _pair()
        seen = {}
        hook = model.consis_refinement.register_forward_hook(
            lambda module, args, output: seen.update(left=args[1], right=args[2], lrr=output)
        )
        try:
            with torch.no_grad():
                views = model.forward_views(left, right)
        finally:
            hook.remove()
        torch.testing.assert_close(views["disp_left_low"], seen["left"] * 4, atol=0, rtol=0)
        torch.testing.assert_close(views["disp_right_low"], seen["right"] * 4, atol=0, rtol=0)
        torch.testing.assert_close(views["disp_lrr_low"], seen["lrr"] * 4, atol=0, rtol=0)

    def test_train_mode_lrr_matches_the_training_output(self):
        model = _small_model().train()
        twin = copy.deepcopy(model)  # train mode updates BN statistics: one copy per call
        left, right = _pair(shape=(2, 3, 32, 64))
        with torch.no_grad():
            views = model.forward_views(left, right)
            outputs = twin(left, right)
        torch.testing.assert_close(views["disp"][:, 0], outputs[0], atol=0, rtol=0)
        torch.testing.assert_close(views["disp_lrr_low"][:, 0], outputs[1], atol=0, rtol=0)

    def test_gradient_reaches_the_right_view_disparity_path(self):
        model = _small_model().eval()
        left, right = _pair()
        model.forward_views(left, right)["disp_right_low"].sum().backward()
        # The right disparity depends on the shared hourglass, not on the full-resolution refinement.
        assert any(p.grad is not None for p in model.hourglass_fusion.parameters())
        assert all(p.grad is None for p in model.refinement.parameters())


def test_backward_reaches_every_used_parameter():
    model = _small_model().train()
    left, right = _pair()
    sum(o.mean() for o in model(left, right)).backward()
    unused = [n for n, _ in model.named_parameters() if n.startswith(UNUSED_PREFIXES)]
    assert len(unused) == 2 * 3 + 2 + 2 + 2  # deconv32_16: 2 convs + 2 BN (weight, bias); three unused BNs
    for name, p in model.named_parameters():
        if name.startswith(UNUSED_PREFIXES):
            assert p.grad is None, f"{name} is listed as unused but received a gradient"
        else:
            assert p.grad is not None and bool(p.grad.abs().sum() > 0), f"no gradient reached {name}"


def test_fixed_seed_output_is_the_same_across_constructions():
    left, right = _pair()
    outputs = []
    for _ in range(2):
        model = _small_model(seed=123).eval()
        with torch.no_grad():
            outputs.append(model(left, right))
    torch.testing.assert_close(outputs[0], outputs[1], atol=0, rtol=0)


def test_model_survives_pickle_and_deepcopy():
    model = _small_model().eval()
    left, right = _pair()
    for clone in (copy.deepcopy(model), pickle.loads(pickle.dumps(model))):
        assert clone.ops is model.ops
        with torch.no_grad():
            torch.testing.assert_close(clone(left, right), model(left, right), atol=0, rtol=0)


def test_raises_when_image_size_is_not_a_multiple_of_32():
    model = _small_model().eval()
    left, right = _pair(shape=(1, 3, 32, 72))
    with pytest.raises(ValueError, match="multiples of 32"):
        model(left, right)


@pytest.mark.parametrize("max_disp", [0, 48, 100])
def test_raises_when_max_disp_is_not_a_multiple_of_32(max_disp):
    with pytest.raises(ValueError, match="max_disp"):
        LTNet(max_disp=max_disp, reference_ops=True)


def test_raises_on_unknown_warp_rounding():
    with pytest.raises(ValueError, match="warp_rounding"):
        LTNet(max_disp=SMALL_MAX_DISP, warp_rounding="round", reference_ops=True)


# -- backbone ---------------------------------------------------------------------------------


@_needs(IMAGENET)
def test_backbone_loads_imagenet_weights_with_every_key_mapped():
    tv = torch.load(IMAGENET, map_location="cpu", weights_only=True)
    renamed, unused = imagenet_state_dict_to_backbone(tv)
    backbone = MobileNetV2Backbone()
    assert set(renamed) == set(backbone.state_dict())
    # Only stage 6, the 1280-channel head and the classifier are left out.
    assert all(k.startswith(("features.17.", "features.18.", "classifier.")) for k in unused)
    assert len(renamed) + len(unused) == len(tv)

    model = LTNet(max_disp=SMALL_MAX_DISP, reference_ops=True)
    left_out = load_imagenet_weights(model.feature, IMAGENET)
    assert left_out == unused
    loaded = model.feature.state_dict()
    assert all(torch.equal(loaded[k], v) for k, v in renamed.items())
