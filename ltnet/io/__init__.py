"""Prediction I/O: the pairs to predict, their calibration, and the files a prediction writes.

Submodules: :mod:`~ltnet.io.pairs` (reading a pair of images, pairing the files of folders),
:mod:`~ltnet.io.calibration` (:class:`Calibration`, calibration files, disparity -> depth ->
points), :mod:`~ltnet.io.outputs` (every output kind: colour PNG, npy, pfm, 16-bit PNG, depth,
PLY), :mod:`~ltnet.io.video` (stereo video through a matcher), :mod:`~ltnet.io.demo` (the
Motorcycle pair), :mod:`~ltnet.io.atomic` (files written whole or not at all).
:func:`ltnet.predict.predict_folder` puts them together with a
:class:`~ltnet.inference.StereoMatcher`.

Names are imported on first use: the command line reads :data:`OUTPUT_KINDS` without numpy.
"""

from __future__ import annotations

from .._lazy import lazy_exports

# public name -> the submodule that defines it
_EXPORTS = {
    "IMAGE_SUFFIXES": ".pairs",
    "ImagePair": ".pairs",
    "UnpairedImageWarning": ".pairs",
    "read_pair": ".pairs",
    "pair_folders": ".pairs",
    "find_pairs": ".pairs",
    "read_pair_list": ".pairs",
    "check_pairs": ".pairs",
    "Calibration": ".calibration",
    "CalibrationFormat": ".calibration",
    "CALIBRATION_FORMATS": ".calibration",
    "read_calibration": ".calibration",
    "depth_from_disparity": ".calibration",
    "point_cloud_from_depth": ".calibration",
    "read_middlebury_calib": "ltnet.data.formats",  # the file format lives with the others
    "OutputKind": ".outputs",
    "OUTPUT_KINDS": ".outputs",
    "WrittenOutputs": ".outputs",
    "DEFAULT_OUTPUTS": ".outputs",
    "DEPTH_SUFFIXES": ".outputs",
    "check_outputs": ".outputs",
    "check_writable": ".outputs",
    "output_paths": ".outputs",
    "write_npy": ".outputs",
    "write_depth": ".outputs",
    "write_point_cloud": ".outputs",
    "write_confidence_png": ".outputs",
    "needs_confidence": ".outputs",
    "check_min_confidence": ".outputs",
    "write_outputs": ".outputs",
    "VideoResult": ".video",
    "video_frames": ".video",
    "predict_video": ".video",
    "MOTORCYCLE_CALIBRATION": ".demo",
    "load_demo_pair": ".demo",
    "atomic_write": ".atomic",
    "remove_partial_files": ".atomic",
}
_SUBMODULES = ("pairs", "calibration", "outputs", "video", "demo", "atomic")

__all__ = [*_EXPORTS, *_SUBMODULES]

__getattr__, __dir__ = lazy_exports(globals(), _EXPORTS, _SUBMODULES)
