"""ltnet.train.validation: the validation pairs, SGBM's references and the score that chooses the
shipped weights."""

from __future__ import annotations

import numpy as np
import pytest

from ltnet.train.validation import (
    PAIR_NAMES,
    SGBMReferences,
    ValidationPair,
    fill_from_background,
    load_pair,
    load_pairs,
    oakd_pairs,
    pair_metrics,
    sgbm_reference,
    sgbm_references,
    validation_score,
)

# (H, W) of each pair as the module docstring describes it.
PAIR_SIZES = {"motorcycle": (500, 741), "teddy": (375, 450), "sceneflow": (540, 960)}


def _hand_pair(name: str) -> ValidationPair:
    image = np.zeros((1, 2, 3), dtype=np.uint8)
    return ValidationPair(name, image, image, np.ones((1, 2), np.float32), np.ones((1, 2), bool))


def test_the_pairs_load_with_their_names_and_shapes(shared_dir):
    pairs = load_pairs(shared=shared_dir)
    assert [p.name for p in pairs] == list(PAIR_NAMES)
    for pair in pairs:
        size = PAIR_SIZES[pair.name]
        assert pair.left.shape == pair.right.shape == (*size, 3) and pair.left.dtype == np.uint8
        assert pair.gt.shape == pair.valid.shape == size
        assert pair.gt.dtype == np.float32 and pair.valid.dtype == bool and pair.valid.any()


def test_sgbm_scores_one_against_itself(shared_dir):
    (teddy,) = load_pairs(["teddy"], shared=shared_dir)
    references = sgbm_references([teddy])
    errors = {"teddy": pair_metrics(sgbm_reference(teddy), teddy)["epe"]}
    assert validation_score(errors, references) == 1.0


def test_the_score_is_the_mean_error_ratio_over_the_pairs_and_the_oakd_proxy():
    references = SGBMReferences(
        pairs=[_hand_pair("a"), _hand_pair("b")],
        metrics={"a": {"epe": 2.0}, "b": {"epe": 1.0}},
        oakd=[("x", np.zeros((1, 2), np.uint8), np.zeros((1, 2), np.uint8))],
        oakd_error=4.0,
    )
    # ratios 0.5, 3 and 2: mean 11 / 6
    assert validation_score({"a": 1.0, "b": 3.0, "oakd": 8.0}, references) == pytest.approx(11 / 6)
    without_oakd = SGBMReferences(pairs=references.pairs, metrics=references.metrics)
    assert validation_score({"a": 1.0, "b": 3.0}, without_oakd) == pytest.approx(1.75)


def test_the_shared_folder_is_a_parameter(tmp_path):
    with pytest.raises(FileNotFoundError, match=str(tmp_path)):
        load_pair("teddy", tmp_path)


def test_raises_on_an_unknown_pair():
    with pytest.raises(ValueError, match="load_pair: name must be one of"):
        load_pair("kitti")


def test_no_oakd_pairs_where_the_folder_is_absent(tmp_path):
    assert oakd_pairs(tmp_path / "absent") == []


def test_holes_take_the_smaller_of_their_row_neighbours():
    inf = np.inf
    disp = np.array([[inf, 3.0, inf, 1.0, inf], [inf, inf, inf, inf, inf]], dtype=np.float32)
    expected = np.array([[3.0, 3.0, 1.0, 1.0, 1.0], [0.0, 0.0, 0.0, 0.0, 0.0]], dtype=np.float32)
    np.testing.assert_array_equal(fill_from_background(disp), expected)
