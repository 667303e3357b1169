"""Prediction I/O: the pairs to predict, their calibration, and the files a prediction writes.

Submodules: :mod:`~ltnet.io.calibration` (:class:`Calibration`, calibration files, disparity ->
depth -> points).

Names are imported on first use.
"""

from __future__ import annotations

from .._lazy import lazy_exports

# public name -> the submodule that defines it
_EXPORTS = {
    "Calibration": ".calibration",
    "CalibrationFormat": ".calibration",
    "CALIBRATION_FORMATS": ".calibration",
    "read_calibration": ".calibration",
    "read_middlebury_calib": ".calibration",
    "depth_from_disparity": ".calibration",
    "point_cloud_from_depth": ".calibration",
}
_SUBMODULES = ("calibration",)

__all__ = [*_EXPORTS, *_SUBMODULES]

__getattr__, __dir__ = lazy_exports(globals(), _EXPORTS, _SUBMODULES)
