"""The shipped fast-model weights (ltnet/weights/ltnet_fast.pt): present, recorded, chosen by
``model="fast"``, and as accurate on real pairs as their record says (docs/realtime.md).

The independent bound: the seeded random FastLTNet scores EPE RANDOM_INIT_EPE on Motorcycle at
max_disp 192 (measured); trained weights must at least halve it. The recorded per-pair EPE of
the release (bench.checkpoints, fp32) must be reproduced.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from ltnet.inference import NoDefaultWeightsWarning, PreliminaryWeightsWarning, StereoMatcher
from ltnet.io.demo import load_demo_pair
from ltnet.metrics import disparity_metrics
from ltnet.model.fast import FastLTNet

# EPE of the seeded random FastLTNet on the full Motorcycle pair at max_disp 192 (measured).
RANDOM_INIT_EPE = 15.5


@pytest.fixture(scope="module")
def metadata(shipped_metadata) -> dict:
    return shipped_metadata("fast")


def _matcher() -> StereoMatcher:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PreliminaryWeightsWarning)
        return StereoMatcher(model="fast", max_disp=192, precision="fp32")


def test_ship_with_the_record_of_how_they_were_made(metadata):
    for key in ("model", "max_disp", "data", "training", "steps", "motorcycle_epe", "teddy_epe", "storage_dtype"):
        assert key in metadata, key
    assert metadata["model"] == "fast" and metadata["storage_dtype"] == str(torch.float16)


def test_model_fast_loads_them_and_warns_exactly_when_marked_preliminary(metadata):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        matcher = StereoMatcher(model="fast", max_disp=192)
    kinds = [w.category for w in caught]
    assert isinstance(matcher.model, FastLTNet) and matcher.trained
    assert NoDefaultWeightsWarning not in kinds
    assert (PreliminaryWeightsWarning in kinds) == bool(metadata.get("preliminary"))


def test_motorcycle_as_recorded_and_far_better_than_chance(metadata):
    left, right, gt = load_demo_pair()
    valid = np.isfinite(gt) & (np.nan_to_num(gt) > 0)
    epe = disparity_metrics(_matcher().compute(left, right), np.nan_to_num(gt), valid=valid)["epe"]
    assert epe < RANDOM_INIT_EPE / 2
    assert epe == pytest.approx(metadata["motorcycle_epe"], abs=0.05)


def test_teddy_as_recorded(metadata, teddy_pair):
    left, right, gt = teddy_pair
    epe = disparity_metrics(_matcher().compute(left, right), gt, valid=gt > 0)["epe"]
    assert epe == pytest.approx(metadata["teddy_epe"], abs=0.05)


def test_ltnet_info_lists_both_models_with_their_records(metadata):
    from ltnet.info import runtime_info

    info = runtime_info()
    assert f"validation score {metadata['validation_score']}" in info["fast_model"]
    assert f"Motorcycle EPE {metadata['motorcycle_epe']} px" in info["fast_model"]
    assert str(metadata["speed"]) in info["fast_model"]
    assert info["default_model"].startswith("shipped")
