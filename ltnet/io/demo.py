"""The demo pair: Middlebury 2014 Motorcycle as it ships inside scikit-image, with its calibration.

Shape letters: H x W image size.
"""

from __future__ import annotations

import numpy as np

from .calibration import Calibration

__all__ = ["MOTORCYCLE_CALIBRATION", "load_demo_pair"]

# skimage's Motorcycle (Middlebury 2014, down-sampled 4x; skimage's docstring): focal and
# principal point in pixels, doffs = cx_right - cx_left, baseline in metres.
MOTORCYCLE_CALIBRATION = Calibration(
    focal=994.978,
    baseline_m=0.193001,
    doffs=31.086,
    cx=311.193,
    cy=254.877,
)


def load_demo_pair() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Middlebury 2014 Motorcycle pair that ships inside scikit-image (no download).

    Returns:
        (left, right, gt): (500, 741, 3) uint8 RGB images and (500, 741) float32 ground-truth
        disparity of the left view in pixels, NaN where unknown. Its calibration is
        :data:`MOTORCYCLE_CALIBRATION`.

    Raises:
        ImportError: scikit-image is not installed (``pip install ltnet[demo]``).
    """
    try:
        from skimage import data
    except ImportError:
        raise ImportError(
            "the demo pair comes from scikit-image, which is not installed: pip install scikit-image (or ltnet[demo])"
        ) from None
    left, right, gt = data.stereo_motorcycle()
    return left, right, np.asarray(gt, dtype=np.float32)
