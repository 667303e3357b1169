"""bench.regions' occlusion mask on hand-made ground truth."""

from __future__ import annotations

import numpy as np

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
