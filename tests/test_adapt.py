"""Test-time adaptation (ltnet.adapt) on a small random LTNet and tiny pairs."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from ltnet.adapt import PARAMETER_SETS, adapt_to_pair
from ltnet.inference import _fill_network_input
from ltnet.losses.photometric import SelfSupervisedLoss
from ltnet.model import LTNet
from ltnet.model.inputs import prepare_pair
from ltnet.sgbm import sgbm_anchors

MAX_DISP = 32
HEIGHT, WIDTH = 30, 60  # padded to 32 x 64 inside
TRUE_DISP = 3


# Small cases: one thread runs them faster than two (conftest.one_thread).
pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def model() -> LTNet:
    torch.manual_seed(0)
    return LTNet(max_disp=MAX_DISP).eval()


@pytest.fixture(scope="module")
def pair() -> tuple[torch.Tensor, torch.Tensor]:
    """A smooth random scene at disparity 3: left(x) = right(x - 3)."""
    g = torch.Generator().manual_seed(0)
    coarse = torch.rand(1, 3, HEIGHT // 3, (WIDTH + TRUE_DISP) // 3 + 1, generator=g)
    scene = torch.nn.functional.interpolate(coarse, size=(HEIGHT, WIDTH + TRUE_DISP), mode="bilinear")
    return scene[..., :WIDTH].contiguous(), scene[..., TRUE_DISP:].contiguous()


def _state(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in model.state_dict().items()}


def test_leaves_the_callers_model_untouched(model, pair):
    before = _state(model)
    flags = [p.requires_grad for p in model.parameters()]
    model.train()
    try:
        adapt_to_pair(model, *pair, steps=2, lr=1e-3, precision="fp32")
        assert model.training  # its mode too
    finally:
        model.eval()
    for key, value in model.state_dict().items():
        assert torch.equal(value, before[key]), key
    assert [p.requires_grad for p in model.parameters()] == flags


def test_output_has_the_input_size_and_the_record_its_steps(model, pair):
    result = adapt_to_pair(model, *pair, steps=3, lr=1e-4, precision="fp32")
    assert result.disp.shape == (1, 1, HEIGHT, WIDTH) and result.disp.dtype == torch.float32
    assert bool((result.disp >= 0).all())
    record = result.record
    assert len(record.loss) == len(record.parts) == len(record.seconds_per_step) == 3
    assert len(record.check) == 4
    assert record.trainable == sum(p.numel() for p in result.model.parameters())
    assert record.total_seconds >= sum(record.seconds_per_step) > 0


def test_zero_steps_return_the_models_own_prediction(model, pair):
    net_left, net_right = prepare_pair(*pair, MAX_DISP)
    with torch.no_grad():
        expected = model(net_left, net_right)[..., :HEIGHT, :WIDTH]
    plain = adapt_to_pair(model, *pair, steps=0, precision="fp32", optimize=False)
    torch.testing.assert_close(plain.disp, expected, atol=0, rtol=0)
    assert plain.record.best_step == 0
    # The folded copy computes the same function up to float rounding.
    folded = adapt_to_pair(model, *pair, steps=0, precision="fp32", optimize=True)
    torch.testing.assert_close(folded.disp, expected, atol=1e-3, rtol=0)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.model.modules())


def test_prepare_pair_matches_the_matchers_input(pair):
    left, _ = pair
    net_left, _ = prepare_pair(left, left, MAX_DISP)
    buffer = torch.empty(1, 3, 32, 64)
    _fill_network_input(buffer, left[0].permute(1, 2, 0).numpy())
    torch.testing.assert_close(net_left, buffer, atol=1e-6, rtol=0)


def test_self_supervised_check_improves_and_the_guard_keeps_the_best(model, pair):
    seen = {}
    result = adapt_to_pair(
        model, *pair, steps=6, lr=1e-3, precision="fp32", callback=lambda s, d, c: seen.update({s: (d, c)})
    )
    record = result.record
    assert record.check == [seen[s][1] for s in range(7)]
    assert min(record.check) < record.check[0]
    assert record.best_step == int(np.argmin(record.check))
    torch.testing.assert_close(result.disp, seen[record.best_step][0], atol=0, rtol=0)


def test_returned_model_holds_the_chosen_weights(model, pair):
    result = adapt_to_pair(model, *pair, steps=4, lr=1e-3, precision="fp32")
    net_left, net_right = prepare_pair(*pair, MAX_DISP)
    with torch.no_grad():
        again = result.model(net_left, net_right)[..., :HEIGHT, :WIDTH]
    torch.testing.assert_close(again, result.disp, atol=1e-5, rtol=0)
    assert not any(p.requires_grad for p in result.model.parameters())


def test_guard_returns_the_start_when_every_step_makes_it_worse(model, pair):
    # A learning rate this large wrecks the weights at the first step.
    result = adapt_to_pair(model, *pair, steps=2, lr=10.0, precision="fp32")
    start = adapt_to_pair(model, *pair, steps=0, precision="fp32")
    assert result.record.best_step == 0
    torch.testing.assert_close(result.disp, start.disp, atol=0, rtol=0)
    # Without the guard: the last weights evaluated (adaptation stops where the loss diverges).
    unguarded = adapt_to_pair(model, *pair, steps=2, lr=10.0, precision="fp32", guard=False)
    assert unguarded.record.best_step == len(unguarded.record.check) - 1 > 0


@pytest.mark.parametrize("parameters", ["after_cost", "final_refinement"])
def test_only_the_chosen_modules_change(model, pair, parameters):
    result = adapt_to_pair(
        model, *pair, steps=2, lr=1e-3, precision="fp32", parameters=parameters, guard=False, optimize=False
    )
    before = dict(model.named_parameters())
    changed = {name.split(".", 1)[0] for name, p in result.model.named_parameters() if not torch.equal(p, before[name])}
    assert changed and changed <= set(PARAMETER_SETS[parameters])
    assert result.record.trainable < sum(p.numel() for p in model.parameters())


def test_weight_change_penalty_keeps_the_weights_closer_to_the_start(model, pair):
    def change(result):
        start = {n: p.detach() for n, p in model.named_parameters()}
        return sum(float(((p - start[n]) ** 2).sum()) for n, p in result.model.named_parameters())

    options = dict(steps=4, lr=1e-3, precision="fp32", guard=False, optimize=False)
    free = adapt_to_pair(model, *pair, **options)
    held = adapt_to_pair(model, *pair, weight_change_penalty=1e3, **options)
    assert change(held) < change(free)
    assert "weight_change" in held.record.parts[-1]


def test_anchors_pull_the_disparity_towards_them(model, pair):
    anchor = torch.full((1, 1, HEIGHT, WIDTH), float("inf"))
    anchor[..., ::2, ::2] = 6.0
    only_anchors = SelfSupervisedLoss(photometric=0.0, photometric_right=0.0, smoothness=0.0, anchors=1.0)
    result = adapt_to_pair(
        model, *pair, steps=5, lr=1e-3, precision="fp32", loss=only_anchors, anchor=anchor, guard=False
    )
    start = adapt_to_pair(model, *pair, steps=0, precision="fp32")
    valid = torch.isfinite(anchor)
    assert float((result.disp - 6.0)[valid].abs().mean()) < float((start.disp - 6.0)[valid].abs().mean())
    assert result.record.parts[-1]["anchors"] < result.record.parts[0]["anchors"]


def test_sgbm_anchors_are_sparse_and_near_the_true_disparity(pair):
    left, right = pair
    anchors = sgbm_anchors(left, right, torch.full((1, 1, HEIGHT, WIDTH), 10.0))
    assert anchors.shape == (1, 1, HEIGHT, WIDTH) and anchors.dtype == torch.float32
    found = torch.isfinite(anchors)
    # The search range is 16 (10 x 1.2 rounded up): SGBM leaves the first 16 columns empty.
    assert not found[..., :16].any() and found.any()
    assert float((anchors[found] - TRUE_DISP).abs().median()) < 1.0


def test_default_sgbm_anchors_enter_the_loss(model, pair):
    result = adapt_to_pair(model, *pair, steps=2, lr=1e-4, precision="fp32")
    assert "anchors" in result.record.parts[0]
    off = adapt_to_pair(model, *pair, steps=1, lr=1e-4, precision="fp32", anchor=None)
    assert "anchors" not in off.record.parts[0]


@pytest.mark.bf16_training
def test_auto_records_the_precision_that_ran(monkeypatch, model, pair):
    import ltnet.precision

    monkeypatch.setattr(ltnet.precision, "bf16_hardware", lambda: None)  # a CPU that would emulate bf16
    assert adapt_to_pair(model, *pair, steps=1, lr=1e-4, precision="auto").record.precision == "fp32"
    monkeypatch.setattr(ltnet.precision, "bf16_hardware", lambda: "amx_bf16")
    assert adapt_to_pair(model, *pair, steps=1, lr=1e-4, precision="auto").record.precision == "bf16"


@pytest.mark.bf16_training
def test_bf16_runs_and_stays_finite(model, pair):
    result = adapt_to_pair(model, *pair, steps=2, lr=1e-4, precision="bf16")
    assert result.disp.dtype == torch.float32 and bool(torch.isfinite(result.disp).all())
    assert result.record.precision == "bf16"


class TestBadInput:
    def test_images(self, model, pair):
        left, right = pair
        with pytest.raises(ValueError, match=r"adapt_to_pair: left must be \(B, 3, H, W\)"):
            adapt_to_pair(model, left[:, :1], right, steps=0)
        with pytest.raises(ValueError, match="adapt_to_pair: right must have the shape of left"):
            adapt_to_pair(model, left, right[..., :40], steps=0)
        with pytest.raises(TypeError, match="adapt_to_pair: left must be a floating tensor"):
            adapt_to_pair(model, (left * 255).to(torch.uint8), right, steps=0)
        with pytest.raises(ValueError, match=r"adapt_to_pair: right must be in \[0, 1\]"):
            adapt_to_pair(model, left, right * 255, steps=0)
        with pytest.raises(TypeError, match="adapt_to_pair: left must be a tensor"):
            adapt_to_pair(model, left[0].permute(1, 2, 0).numpy(), right, steps=0)

    def test_options(self, model, pair):
        with pytest.raises(ValueError, match="adapt_to_pair: steps must be an int >= 0"):
            adapt_to_pair(model, *pair, steps=-1)
        with pytest.raises(ValueError, match="adapt_to_pair: lr must be a finite number > 0"):
            adapt_to_pair(model, *pair, lr=0.0)
        with pytest.raises(ValueError, match="adapt_to_pair: precision must be one of"):
            adapt_to_pair(model, *pair, precision="fp16")
        with pytest.raises(ValueError, match="adapt_to_pair: parameters must be one of"):
            adapt_to_pair(model, *pair, parameters="backbone", steps=0)
        with pytest.raises(ValueError, match="adapt_to_pair: weight_change_penalty must be"):
            adapt_to_pair(model, *pair, weight_change_penalty=-1.0)
        with pytest.raises(ValueError, match="adapt_to_pair: anchor must be a tensor, 'sgbm' or None"):
            adapt_to_pair(model, *pair, steps=0, anchor="census")
        with pytest.raises(ValueError, match=r"adapt_to_pair: anchor must be \(B, 1, H, W\)"):
            adapt_to_pair(model, *pair, steps=0, anchor=torch.zeros(1, 1, 8, 8))
        with pytest.raises(TypeError, match="adapt_to_pair: model must be an LTNet"):
            adapt_to_pair(torch.nn.Conv2d(3, 1, 1), *pair, steps=0)
        with pytest.raises(TypeError, match="adapt_to_pair: optimize must be a bool"):
            adapt_to_pair(model, *pair, steps=0, optimize="yes")
        with pytest.raises(TypeError, match="adapt_to_pair: loss must be a SelfSupervisedLoss"):
            adapt_to_pair(model, *pair, steps=0, loss=copy.copy)
