"""bench.regions' occlusion mask on hand-made ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from bench.regions import occluded_from_ground_truth


def test_the_nearer_pixel_wins_the_right_view_column_and_matches_outside_the_image_are_occluded():
    # Row of 6: x = 2 and 3 at 3 px (x - d = -1: outside; 0), the others at 0 px. Pixel 3 lands on
    # column 0 and hides pixel 0 (disparity 0, column 0); pixel 2 falls outside the right image.
    gt = np.array([[0, 0, 3, 3, 0, 0]], dtype=np.float32)
    valid = np.ones_like(gt, dtype=bool)
    expected = np.array([[True, False, True, False, False, False]])
    np.testing.assert_array_equal(occluded_from_ground_truth(gt, valid), expected)


def test_invalid_pixels_neither_occlude_nor_are_occluded():
    gt = np.array([[0, 0, 3, 3, 0, 0]], dtype=np.float32)
    valid = np.array([[True, True, True, False, True, True]])
    # Pixel 3 (invalid) no longer takes column 0, so pixel 0 is visible.
    expected = np.array([[False, False, True, False, False, False]])
    np.testing.assert_array_equal(occluded_from_ground_truth(gt, valid), expected)


def test_disparity_bins_split_the_valid_pixels_by_true_disparity():
    from bench.regions import disparity_bins, region_rows
    from ltnet.train.validation import ValidationPair

    gt = np.array([[0.0, 31.9, 32.0, 64.0, 70.0, 5.0]], dtype=np.float32)
    valid = np.array([[True, True, True, True, True, False]])
    image = np.zeros((1, 6, 3), dtype=np.uint8)
    pair = ValidationPair("hand", image, image, gt, valid)
    bins = disparity_bins(pair)
    assert list(bins) == ["0-32 px", "32-64 px", "64-96 px"]
    np.testing.assert_array_equal(bins["0-32 px"], [[True, True, False, False, False, False]])
    np.testing.assert_array_equal(bins["32-64 px"], [[False, False, True, False, False, False]])
    np.testing.assert_array_equal(bins["64-96 px"], [[False, False, False, True, True, False]])
    # A prediction 4 px off on the 64-96 bin only: its EPE there is 4, elsewhere 0.
    prediction = gt + np.array([[0, 0, 0, 4, 4, 0]], dtype=np.float32)
    rows = {r["region"]: r for r in region_rows(pair, {"ltnet": prediction}, by="disparity")}
    assert rows["64-96 px"]["ltnet_epe"] == 4.0 and rows["0-32 px"]["ltnet_epe"] == 0.0
    assert rows["all"]["ltnet_epe"] == pytest.approx(8.0 / 5) and rows["64-96 px"]["share"] == 40.0
