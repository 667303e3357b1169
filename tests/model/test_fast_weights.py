"""The shipped fast-model weights (ltnet/weights/ltnet_fast.pt for a 192 px search,
ltnet_fast_64.pt for 64 px and less): present, recorded, chosen by ``model="fast"`` and the search
range, and as accurate on real pairs as their record says (docs/realtime.md).

The independent bound: a seeded random FastLTNet (torch.manual_seed(0)) scores EPE
RANDOM_INIT_EPE on Motorcycle (measured per range); trained weights must at least halve it. The
recorded per-pair EPE of each release (bench.checkpoints, fp32) must be reproduced.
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
from ltnet.model.loading import packaged_fast_ranges, packaged_metadata

# The ranges shipped: one weights file each (the cost head is tied to its range).
RANGES = (64, 192)
# EPE of the seeded random FastLTNet on the full Motorcycle pair (measured): 192 px with
# MobileNetV2 features 15.5, 64 px with plain ones 21.2.
RANDOM_INIT_EPE = {64: 21.2, 192: 15.5}


@pytest.fixture(scope="module", params=RANGES, ids=lambda r: f"{r}px")
def shipped(request) -> tuple[int, dict]:
    metadata = packaged_metadata("fast", request.param)
    assert metadata is not None and metadata["max_disp"] == request.param
    return request.param, metadata


def _matcher(max_disp: int) -> StereoMatcher:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PreliminaryWeightsWarning)
        return StereoMatcher(model="fast", max_disp=max_disp, precision="fp32")


def test_both_ranges_ship_and_a_search_runs_the_narrowest_that_covers_it():
    assert packaged_fast_ranges() == list(RANGES)
    for asked, runs in ((1, 64), (64, 64), (65, 192), (192, 192)):
        assert _matcher(asked).model.max_disp == runs, asked
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PreliminaryWeightsWarning)
        # scale 0.5 halves the search the network does: 128 px at half size is a 64 px search.
        assert StereoMatcher(model="fast", max_disp=128, scale=0.5).model.max_disp == 64
        with pytest.raises(ValueError, match="searches at most 192 px"):
            StereoMatcher(model="fast", max_disp=193)


def test_ship_with_the_record_of_how_they_were_made(shipped):
    _, metadata = shipped
    for key in ("model", "max_disp", "data", "training", "steps", "motorcycle_epe", "teddy_epe", "storage_dtype"):
        assert key in metadata, key
    assert metadata["model"] == "fast" and metadata["storage_dtype"] == str(torch.float16)


def test_model_fast_loads_them_and_warns_exactly_when_marked_preliminary(shipped):
    max_disp, metadata = shipped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        matcher = StereoMatcher(model="fast", max_disp=max_disp)
    kinds = [w.category for w in caught]
    assert isinstance(matcher.model, FastLTNet) and matcher.trained
    assert NoDefaultWeightsWarning not in kinds
    assert (PreliminaryWeightsWarning in kinds) == bool(metadata.get("preliminary"))


def test_motorcycle_as_recorded_and_far_better_than_chance(shipped):
    max_disp, metadata = shipped
    left, right, gt = load_demo_pair()
    valid = np.isfinite(gt) & (np.nan_to_num(gt) > 0)
    epe = disparity_metrics(_matcher(max_disp).compute(left, right), np.nan_to_num(gt), valid=valid)["epe"]
    assert epe < RANDOM_INIT_EPE[max_disp] / 2
    assert epe == pytest.approx(metadata["motorcycle_epe"], abs=0.05)


def test_teddy_as_recorded(shipped, teddy_pair):
    max_disp, metadata = shipped
    left, right, gt = teddy_pair
    epe = disparity_metrics(_matcher(max_disp).compute(left, right), gt, valid=gt > 0)["epe"]
    assert epe == pytest.approx(metadata["teddy_epe"], abs=0.05)


def test_ltnet_info_lists_both_models_with_their_records(shipped):
    from ltnet.info import runtime_info

    max_disp, metadata = shipped
    info = runtime_info()
    assert f"{max_disp} px: shipped" in info["fast_model"]
    assert f"validation score {metadata['validation_score']}" in info["fast_model"]
    assert f"Motorcycle EPE {metadata['motorcycle_epe']} px" in info["fast_model"]
    assert str(metadata["speed"]) in info["fast_model"]
    assert info["default_model"].startswith("shipped")
