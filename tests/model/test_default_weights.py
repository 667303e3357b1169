"""The shipped default weights: present, documented, loaded by default, and better than chance.

The accuracy bound is independent of the weights' own record: the seeded random initialisation
(what StereoMatcher used before weights shipped) scores EPE ~37 px on this pair; trained weights
must at least halve that. The recorded score must also be reproducible.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from ltnet.inference import (
    NoDefaultWeightsWarning,
    PreliminaryWeightsWarning,
    StereoMatcher,
)
from ltnet.io.demo import load_demo_pair
from ltnet.metrics import disparity_metrics

# EPE of the seeded random initialisation on the full Motorcycle pair at max_disp 192 (measured).
RANDOM_INIT_EPE = 37.4


@pytest.fixture(scope="module")
def metadata(shipped_metadata) -> dict:
    return shipped_metadata("default")


def test_ship_with_the_record_of_how_they_were_made(metadata):
    for key in ("max_disp", "data", "steps", "motorcycle_epe", "motorcycle_bad3", "storage_dtype"):
        assert key in metadata, key
    assert metadata["storage_dtype"] == str(torch.float16)


def test_load_by_default_and_warn_exactly_when_marked_preliminary(metadata):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        matcher = StereoMatcher(max_disp=192)
    kinds = [w.category for w in caught]
    assert matcher.trained and NoDefaultWeightsWarning not in kinds
    assert (PreliminaryWeightsWarning in kinds) == bool(metadata.get("preliminary"))


def test_score_on_the_motorcycle_pair_as_recorded_and_far_better_than_chance(metadata):
    left, right, gt = load_demo_pair()
    valid = np.isfinite(gt) & (np.nan_to_num(gt) > 0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PreliminaryWeightsWarning)
        disp = StereoMatcher(max_disp=192).compute(left, right)
    epe = disparity_metrics(disp, np.nan_to_num(gt), valid=valid)["epe"]
    assert epe < RANDOM_INIT_EPE / 2
    assert epe == pytest.approx(metadata["motorcycle_epe"], abs=0.05)


@pytest.mark.parametrize("pair", ["motorcycle", "teddy"])
@pytest.mark.bf16_inference
def test_bf16_inference_stays_within_0_05_px_epe_of_fp32(pair, request):
    # The goal for the shipped weights (the disparity regression stays float32 under bf16). The
    # SceneFlow frame is left out: its EPE moves by px with rounding alone (docs/default_weights.md).
    left, right, gt = load_demo_pair() if pair == "motorcycle" else request.getfixturevalue("teddy_pair")
    valid = np.isfinite(gt) & (np.nan_to_num(gt) > 0)
    epe = {}
    for precision in ("fp32", "bf16"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PreliminaryWeightsWarning)
            disp = StereoMatcher(max_disp=192, precision=precision).compute(left, right)
        epe[precision] = disparity_metrics(disp, np.nan_to_num(gt), valid=valid)["epe"]
    assert abs(epe["bf16"] - epe["fp32"]) < 0.05, epe


@pytest.mark.parametrize("pair", ["motorcycle", "teddy"])
def test_scale_1_25_lowers_epe_on_the_indoor_pairs(pair, request):
    # What docs/default_weights.md reports for StereoMatcher(scale=1.25): on pairs whose
    # disparities are small against the range, the network resolves them better at 1.25x the size.
    left, right, gt = load_demo_pair() if pair == "motorcycle" else request.getfixturevalue("teddy_pair")
    valid = np.isfinite(gt) & (np.nan_to_num(gt) > 0)
    epe = {}
    for scale in (1.0, 1.25):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", PreliminaryWeightsWarning)
            disp = StereoMatcher(max_disp=192, scale=scale).compute(left, right)
        assert disp.shape == gt.shape
        epe[scale] = disparity_metrics(disp, np.nan_to_num(gt), valid=valid)["epe"]
    assert epe[1.25] < epe[1.0] - 0.1, epe
