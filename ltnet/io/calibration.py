"""Camera calibration of a rectified pair, its file formats, and disparity -> depth -> 3-D points.

Shape letters: H x W image size, N points. Disparity is in pixels of the left view, depth in the
unit of the baseline (metres for a :class:`Calibration`). Camera frame of the points: OpenCV's,
x to the right, y down, z forward (the left camera's optical axis).

Calibration files are read by :func:`read_calibration`, which recognises the format by the
file's content. Formats known so far (:data:`CALIBRATION_FORMATS`):

==========  ===============================================  ===================================
name        file                                             recognised by
==========  ===============================================  ===================================
middlebury  Middlebury 2014 / ETH3D two-view ``calib.txt``   ``key=value`` lines
stereodemo  stereodemo / OAK-D ``stereodemo_calibration``    a JSON object with ``fx``,
            ``.json`` (fx, cx0, cx1, cy, baseline_meters,    ``baseline_meters``
            depth_range)
opencv      OpenCV ``FileStorage`` YAML / XML with ``Q`` or  ``%YAML`` / ``<opencv_storage>``
            ``P1`` + ``P2`` from ``cv2.stereoRectify``
kitti       KITTI ``calib_cam_to_cam.txt`` (``P_rect_02``,   ``calib_time:`` / ``P_rect_0N:``
            ``P_rect_03``, ``S_rect_02``)                    lines
==========  ===============================================  ===================================

OpenCV calibrations carry the unit of the calibration target; ltnet reads the baseline as
metres and warns when it is above :data:`PLAUSIBLE_BASELINE_M` (a target measured in mm).

Depth maps and point clouds (:meth:`Calibration.depth`, :meth:`Calibration.point_cloud`) keep
only the depths inside a range: the ``depth_range`` argument, else the calibration's own
(:attr:`Calibration.depth_range`; stereodemo's JSON gives one), and never a pixel whose
disparity + doffs is below :data:`MIN_DISPARITY_PX` (its depth has no upper bound). The rest are
NaN in the depth map and absent from the point cloud. :func:`depth_from_disparity` is the bare
formula, without the range.

Adding a format is one reader ``(path) -> Calibration`` and one :class:`CalibrationFormat` entry
in :data:`CALIBRATION_FORMATS`, whose ``recognises`` looks at the file's first characters.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .._types import PathLike
from ..data.formats import DataFormatError, existing_file, read_middlebury_calib, read_text_file
from ..visualize import check_disparity

__all__ = [
    "Calibration",
    "CalibrationFormat",
    "CALIBRATION_FORMATS",
    "read_calibration",
    "PLAUSIBLE_BASELINE_M",
    "MIN_DISPARITY_PX",
    "check_depth_range",
    "depth_from_disparity",
    "point_cloud_from_depth",
]


_UINT8_MAX = 255
# read_calibration shows each format's recogniser this many characters of the file.
_SNIFF_CHARS = 4096
# Depth maps and point clouds keep no pixel whose disparity + doffs is below this. Within about
# one pixel of zero the disparity is inside the network's typical error (about 1 px EPE on the
# validation pairs), so its depth has no upper bound: a 0.01 px disparity is a point 100 x
# focal x baseline away (thousands of km on an OAK-D). The farthest depth kept is thus
# focal x baseline / 1 px (34 m on an OAK-D), or the depth range's far end when nearer.
MIN_DISPARITY_PX = 1.0


def check_depth_range(fn: str, depth_range: Any) -> tuple[float, float] | None:
    """``depth_range`` as ``(near, far)`` floats in metres, or None; a TypeError / ValueError
    naming ``fn`` unless it is None or two numbers with ``0 <= near < far`` (``far`` may be inf)."""
    if depth_range is None:
        return None
    if isinstance(depth_range, (str, bytes)) or not hasattr(depth_range, "__len__") or len(depth_range) != 2:
        raise TypeError(f"{fn}: depth_range must be (near, far) in metres or None, got {depth_range!r}")
    near, far = depth_range
    if not (_is_number(near) and _is_number(far)):
        raise TypeError(f"{fn}: depth_range must be two numbers (near, far) in metres, got {depth_range!r}")
    near, far = float(near), float(far)
    if not (math.isfinite(near) and near >= 0 and far > near):
        raise ValueError(f"{fn}: depth_range must be (near, far) metres with 0 <= near < far, got ({near:g}, {far:g})")
    return near, far


# ---------------------------------------------------------------------------------- geometry


def depth_from_disparity(disp: np.ndarray, focal: float, baseline: float, doffs: float = 0.0) -> np.ndarray:
    """Depth of each pixel of a rectified pair: ``baseline * focal / (disp + doffs)``.

    Args:
        disp: (H, W) disparity in pixels of the left view.
        focal: focal length in pixels (> 0).
        baseline: distance between the camera centres (> 0), in the unit wanted for depth.
        doffs: x-difference of the principal points, ``cx_right - cx_left`` in pixels (Middlebury's
            ``doffs``); 0 for images rectified to a common principal point. Default: 0.

    Returns:
        (H, W) float32 depth in the unit of ``baseline``; ``inf`` where ``disp + doffs <= 0``
        (at or beyond infinity), NaN where ``disp`` is not finite.
    """
    disp = check_disparity("depth_from_disparity", disp)
    for name, value in (("focal", focal), ("baseline", baseline)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"depth_from_disparity: {name} must be a positive number, got {value}")
    if not np.isfinite(doffs):
        raise ValueError(f"depth_from_disparity: doffs must be finite, got {doffs}")
    shifted = disp.astype(np.float64) + doffs
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(shifted > 0, baseline * focal / shifted, np.inf)
    depth[~np.isfinite(disp)] = np.nan
    return depth.astype(np.float32)


def point_cloud_from_depth(
    depth: np.ndarray,
    focal: float,
    cx: float,
    cy: float,
    image: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Back-project every pixel with a finite positive depth to a 3-D point (pinhole camera).

    ``x = (u - cx) * z / focal``, ``y = (v - cy) * z / focal``, ``z = depth`` (OpenCV frame).

    Args:
        depth: (H, W) depth, e.g. from :func:`depth_from_disparity`; pixels whose depth is not
            finite or not > 0 are skipped.
        focal: focal length in pixels (the same for x and y, as after rectification).
        cx: principal point column in pixels.
        cy: principal point row in pixels.
        image: optional (H, W, 3) or (H, W) colours of the pixels: uint8, or float in [0, 1].

    Returns:
        (points, colors): (N, 3) float32 in the unit of depth, and (N, 3) uint8 RGB (None
        without ``image``), in row-major pixel order.
    """
    depth = np.asarray(depth, dtype=np.float32)
    if depth.ndim != 2:
        raise ValueError(f"point_cloud_from_depth: depth must be (H, W), got shape {depth.shape}")
    if not (np.isfinite(focal) and focal > 0):
        raise ValueError(f"point_cloud_from_depth: focal must be a positive number, got {focal}")
    valid = np.isfinite(depth) & (depth > 0)
    v, u = np.nonzero(valid)
    z = depth[valid]
    points = np.stack([(u - cx) * z / focal, (v - cy) * z / focal, z], axis=1).astype(np.float32)
    if image is None:
        return points, None
    image = np.asarray(image)
    if image.shape[:2] != depth.shape:
        raise ValueError(f"point_cloud_from_depth: image must be {depth.shape} [x 3] like depth, got {image.shape}")
    if image.ndim == 2:
        image = image[..., None].repeat(3, axis=2)
    if image.dtype != np.uint8:
        image = np.round(np.clip(image, 0.0, 1.0) * _UINT8_MAX).astype(np.uint8)
    return points, np.ascontiguousarray(image[valid][:, :3])


# ------------------------------------------------------------------------------- calibration


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


@dataclass(frozen=True)
class Calibration:
    """What turns a rectified pair's disparity into depth and 3-D points (a pinhole camera pair).

    Attributes:
        focal: focal length in pixels, > 0 (the same for x and y, as after rectification).
        baseline_m: distance between the camera centres in metres, > 0.
        doffs: x-difference of the principal points, ``cx_right - cx_left`` in pixels
            (Middlebury's ``doffs``); 0 for images rectified to a common principal point.
            Default: 0.
        cx, cy: the left camera's principal point in pixels, or None for the image centre
            (``(W - 1) / 2``, ``(H - 1) / 2``). Default: None.
        width, height: the image size the calibration was made for, or None for any size.
            Default: None.
        depth_range: ``(near, far)`` in metres, the depths :meth:`depth` and
            :meth:`point_cloud` keep (``0 <= near < far``, ``far`` may be inf), or None for any
            (stereodemo's JSON gives one). Either way no pixel of disparity + doffs below
            :data:`MIN_DISPARITY_PX` is kept. Default: None.
        source: where it came from (a file name), for messages. Default: None.

    Raises:
        TypeError / ValueError: a value is not a number or out of range (the message names it).

    Example:
        >>> calib = Calibration(focal=700.0, baseline_m=0.12)
        >>> depth = calib.depth(disparity)  # doctest: +SKIP
    """

    focal: float
    baseline_m: float
    doffs: float = 0.0
    cx: float | None = None
    cy: float | None = None
    width: int | None = None
    height: int | None = None
    depth_range: tuple[float, float] | None = None
    source: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        # frozen: the checked tuple replaces what was given (a list from JSON, ints)
        object.__setattr__(self, "depth_range", check_depth_range("Calibration", self.depth_range))
        for name in ("focal", "baseline_m", "doffs", "cx", "cy"):
            value = getattr(self, name)
            if value is None and name in ("cx", "cy"):
                continue
            if not _is_number(value):
                raise TypeError(f"Calibration: {name} must be a number, got {type(value).__name__}")
            if not math.isfinite(value):
                raise ValueError(f"Calibration: {name} must be finite, got {value}")
        for name in ("focal", "baseline_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"Calibration: {name} must be > 0, got {getattr(self, name)}")
        if (self.width is None) != (self.height is None):
            raise ValueError(f"Calibration: width and height go together, got width={self.width} height={self.height}")
        for name in ("width", "height"):
            value = getattr(self, name)
            integer = isinstance(value, (int, np.integer)) and not isinstance(value, bool)
            if value is not None and (not integer or value < 1):
                raise ValueError(f"Calibration: {name} must be a positive int or None, got {value!r}")

    def for_size(self, height: int, width: int) -> Calibration:
        """This calibration for an H x W image: the size is checked against the one it was made
        for, and a missing principal point is put at the image centre.

        Raises:
            ValueError: the calibration is for another image size.
        """
        if self.width is not None and (self.height, self.width) != (height, width):
            raise ValueError(
                f"{self.source or 'the calibration'} is for {self.width} x {self.height} images, "
                f"got {width} x {height} (a calibration of another resolution)"
            )
        return replace(
            self,
            cx=(width - 1) / 2 if self.cx is None else self.cx,
            cy=(height - 1) / 2 if self.cy is None else self.cy,
        )

    def depth_limits(self, depth_range: tuple[float, float] | None = None) -> tuple[float, float]:
        """The (near, far) depths in metres that :meth:`depth` and :meth:`point_cloud` keep.

        Args:
            depth_range: (near, far) metres, overriding the calibration's :attr:`depth_range`;
                None: the calibration's, else (0, inf).

        Returns:
            (near, far): far is at most ``focal * baseline_m / MIN_DISPARITY_PX`` (the depth
            of the smallest disparity + doffs kept, :data:`MIN_DISPARITY_PX`).
        """
        given = check_depth_range("Calibration.depth_limits", depth_range)
        near, far = given or self.depth_range or (0.0, math.inf)
        return near, min(far, self.focal * self.baseline_m / MIN_DISPARITY_PX)

    def depth(self, disparity: np.ndarray, depth_range: tuple[float, float] | None = None) -> np.ndarray:
        """(H, W) disparity in pixels -> (H, W) float32 depth in metres, ``focal * baseline_m /
        (disparity + doffs)`` (:func:`depth_from_disparity`) where it lies within
        :meth:`depth_limits`, NaN elsewhere (outside the depth range, disparity + doffs below
        :data:`MIN_DISPARITY_PX`, or the disparity not finite).

        Args:
            disparity: (H, W) disparity in pixels of the left view.
            depth_range: (near, far) metres instead of the calibration's :attr:`depth_range`.
                Default: None (the calibration's, else any depth).

        Raises:
            ValueError: ``disparity`` is not (H, W), ``depth_range`` is not (near, far) with
                0 <= near < far, or the calibration is for another size.
        """
        disparity = check_disparity("Calibration.depth", disparity)
        near, far = self.depth_limits(depth_range)
        self.for_size(*disparity.shape)
        depth = depth_from_disparity(disparity, self.focal, self.baseline_m, self.doffs)
        # Compared in float64: the pixel at exactly MIN_DISPARITY_PX stays.
        with np.errstate(divide="ignore", invalid="ignore"):
            exact = self.focal * self.baseline_m / (disparity.astype(np.float64) + self.doffs)
            kept = np.isfinite(depth) & (exact >= near) & (exact <= far)
        depth[~kept] = np.nan
        return depth

    def point_cloud(
        self,
        disparity: np.ndarray,
        image: np.ndarray | None = None,
        depth_range: tuple[float, float] | None = None,
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The 3-D points in metres of every pixel whose depth :meth:`depth` keeps.

        Args:
            disparity: (H, W) disparity in pixels of the left view.
            image: optional (H, W, 3) or (H, W) colours (the left image): uint8, or float in [0, 1].
            depth_range: (near, far) metres instead of the calibration's :attr:`depth_range`.
                Default: None (the calibration's, else any depth).

        Returns:
            (points, colors): (N, 3) float32 metres in the left camera's OpenCV frame, and
            (N, 3) uint8 RGB (None without ``image``); see :func:`point_cloud_from_depth`.
        """
        disparity = check_disparity("Calibration.point_cloud", disparity)
        resolved = self.for_size(*disparity.shape)
        depth = resolved.depth(disparity, depth_range)
        return point_cloud_from_depth(depth, resolved.focal, resolved.cx, resolved.cy, image)


# ------------------------------------------------------------------------------ file formats


def _read_middlebury(path: Path) -> Calibration:
    calib = read_middlebury_calib(path)
    sized = "width" in calib and "height" in calib  # both optional in the file
    return Calibration(
        focal=calib["focal"],
        baseline_m=calib["baseline_m"],
        doffs=calib["doffs"],
        cx=calib["cx"],
        cy=calib["cy"],
        width=calib["width"] if sized else None,
        height=calib["height"] if sized else None,
        source=str(path),
    )


# A Middlebury calib.txt is key=value lines; no other format starts a line with "word=".
_MIDDLEBURY_LINE = re.compile(r"^\s*\w+\s*=", re.MULTILINE)


def _read_stereodemo(path: Path) -> Calibration:
    import json

    fn = "read_calibration"
    try:
        data = json.loads(read_text_file(fn, path))
    except json.JSONDecodeError as error:
        raise DataFormatError(f"{fn}: {path} is not valid JSON ({error})") from None
    missing = [key for key in ("fx", "cx0", "cy", "baseline_meters") if not isinstance(data, dict) or key not in data]
    if missing:
        raise DataFormatError(f"{fn}: {path} (stereodemo JSON) has no {', '.join(missing)}")
    values = {key: data[key] for key in ("fx", "cx0", "cx1", "cy", "baseline_meters", "width", "height") if key in data}
    bad = [key for key, value in values.items() if not _is_number(value)]
    if bad:
        raise DataFormatError(f"{fn}: {path}: {', '.join(bad)} must be numbers")
    sized = "width" in values and "height" in values
    return Calibration(
        focal=float(values["fx"]),
        baseline_m=float(values["baseline_meters"]),
        doffs=float(values.get("cx1", values["cx0"])) - float(values["cx0"]),
        cx=float(values["cx0"]),
        cy=float(values["cy"]),
        width=int(values["width"]) if sized else None,
        height=int(values["height"]) if sized else None,
        depth_range=data.get("depth_range"),  # [near, far] metres, where the file gives one
        source=str(path),
    )


# Above this an OpenCV baseline read as metres was most likely measured in millimetres.
PLAUSIBLE_BASELINE_M = 3.0


def _read_opencv(path: Path) -> Calibration:
    import warnings

    import cv2

    fn = "read_calibration"

    def matrix(name: str) -> np.ndarray | None:
        node = storage.getNode(name)
        return None if node.empty() else node.mat()

    try:
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        q, p1, p2 = matrix("Q"), matrix("P1"), matrix("P2")
        size = [storage.getNode(n).real() if not storage.getNode(n).empty() else None for n in ("width", "height")]
        storage.release()
    except (cv2.error, SystemError) as error:
        # OpenCV's parser reports a broken file as cv2.error, or through its Python binding as
        # SystemError; either way the file is not one it can read.
        detail = getattr(error, "msg", None) or str(error).splitlines()[0]
        raise DataFormatError(f"{fn}: {path} is not a readable OpenCV YAML / XML file ({detail})") from None
    if q is not None and q.shape == (4, 4):
        focal, cx, cy = float(q[2, 3]), -float(q[0, 3]), -float(q[1, 3])
        if q[3, 2] == 0:
            raise DataFormatError(f"{fn}: {path}: Q[3, 2] (-1 / Tx) is 0: not a stereoRectify Q matrix")
        tx = -1.0 / float(q[3, 2])
        baseline, doffs = abs(tx), -float(q[3, 3]) * tx
    elif p1 is not None and p2 is not None and p1.shape == p2.shape == (3, 4):
        focal, cx, cy = float(p1[0, 0]), float(p1[0, 2]), float(p1[1, 2])
        baseline = abs(float(p2[0, 3]) / float(p2[0, 0]) - float(p1[0, 3]) / float(p1[0, 0]))
        doffs = float(p2[0, 2]) - cx
    else:
        raise DataFormatError(f"{fn}: {path} has neither a 4x4 Q nor 3x4 P1 and P2 (cv2.stereoRectify's outputs)")
    if baseline > PLAUSIBLE_BASELINE_M:
        warnings.warn(
            f"{path}: baseline {baseline:g} read as metres; if the calibration target was measured in "
            "millimetres, give --focal / --baseline in metres instead",
            stacklevel=3,
        )
    sized = all(v is not None and v > 0 for v in size)
    return Calibration(
        focal=focal,
        baseline_m=baseline,
        doffs=doffs,
        cx=cx,
        cy=cy,
        width=int(size[0]) if sized else None,
        height=int(size[1]) if sized else None,
        source=str(path),
    )


def _read_kitti(path: Path) -> Calibration:
    fn = "read_calibration"
    values: dict[str, list[float]] = {}
    for line in path.read_text(errors="replace").splitlines():
        key, sep, rest = line.partition(":")
        if not sep or not key.strip().startswith(("P_rect_02", "P_rect_03", "S_rect_02")):
            continue
        try:
            values[key.strip()] = [float(v) for v in rest.split()]
        except ValueError:
            raise DataFormatError(f"{fn}: {path}: {key.strip()} must hold numbers") from None
    for key in ("P_rect_02", "P_rect_03"):
        if len(values.get(key, [])) != 12:
            raise DataFormatError(f"{fn}: {path} (KITTI calib_cam_to_cam) has no 3x4 {key}")
    p2, p3 = (np.array(values[k]).reshape(3, 4) for k in ("P_rect_02", "P_rect_03"))
    size = values.get("S_rect_02", [])
    sized = len(size) == 2
    return Calibration(
        focal=float(p2[0, 0]),
        baseline_m=float((p2[0, 3] - p3[0, 3]) / p2[0, 0]),
        doffs=float(p3[0, 2] - p2[0, 2]),
        cx=float(p2[0, 2]),
        cy=float(p2[1, 2]),
        width=int(size[0]) if sized else None,
        height=int(size[1]) if sized else None,
        source=str(path),
    )


_KITTI_LINE = re.compile(r"^(calib_time|P_rect_0\d|S_rect_0\d|K_0\d):", re.MULTILINE)


@dataclass(frozen=True)
class CalibrationFormat:
    """One calibration file format that :func:`read_calibration` knows.

    Attributes:
        name: the ``format=`` value that selects it.
        description: what the file looks like, for messages.
        recognises: ``(path, head) -> bool``, whether the file is of this format; ``head`` is
            the file's first characters as text.
        read: ``(path) -> Calibration``.
    """

    name: str
    description: str
    recognises: Callable[[Path, str], bool]
    read: Callable[[Path], Calibration]


CALIBRATION_FORMATS: dict[str, CalibrationFormat] = {
    entry.name: entry
    for entry in (
        CalibrationFormat(
            "middlebury",
            "Middlebury 2014 / ETH3D calib.txt: cam0=[f 0 cx; 0 f cy; 0 0 1], doffs=, baseline= in mm",
            lambda path, head: _MIDDLEBURY_LINE.search(head) is not None,
            _read_middlebury,
        ),
        CalibrationFormat(
            "stereodemo",
            "stereodemo / OAK-D JSON: fx, cx0, cx1, cy, baseline_meters (width, height)",
            lambda path, head: head.lstrip().startswith("{") and '"baseline_meters"' in head,
            _read_stereodemo,
        ),
        CalibrationFormat(
            "opencv",
            "OpenCV FileStorage YAML / XML from cv2.stereoRectify: Q, or P1 and P2",
            lambda path, head: head.lstrip().startswith(("%YAML", "<?xml", "<opencv_storage>")),
            _read_opencv,
        ),
        CalibrationFormat(
            "kitti",
            "KITTI calib_cam_to_cam.txt: P_rect_02, P_rect_03, S_rect_02",
            lambda path, head: _KITTI_LINE.search(head) is not None,
            _read_kitti,
        ),
    )
}


def _read_with(fn: str, entry: CalibrationFormat, path: Path) -> Calibration:
    """``entry.read(path)``; a value the Calibration refuses (NaN, a negative baseline) becomes
    a DataFormatError that names the file."""
    try:
        return entry.read(path)
    except DataFormatError:
        raise
    except (ValueError, TypeError) as error:
        raise DataFormatError(f"{fn}: {path} ({entry.name}): {error}") from None


def read_calibration(path: PathLike, format: str | None = None) -> Calibration:
    """Read a calibration file of any format in :data:`CALIBRATION_FORMATS`.

    Args:
        path: the file.
        format: a name of :data:`CALIBRATION_FORMATS`, or None to recognise it by content.
            Default: None.

    Returns:
        the :class:`Calibration`, with the image size it was made for where the file gives one.

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: ``format`` is not a known name.
        DataFormatError: the file is of no known format, or broken (the message names it).
    """
    fn = "read_calibration"
    if format is not None and format not in CALIBRATION_FORMATS:
        raise ValueError(f"{fn}: format must be one of {tuple(CALIBRATION_FORMATS)} or None, got {format!r}")
    path = existing_file(fn, path)
    if format is not None:
        return _read_with(fn, CALIBRATION_FORMATS[format], path)
    with open(path, encoding="utf-8", errors="replace") as file:
        head = file.read(_SNIFF_CHARS)
    for entry in CALIBRATION_FORMATS.values():
        if entry.recognises(path, head):
            return _read_with(fn, entry, path)
    known = "; ".join(f"{entry.name}: {entry.description}" for entry in CALIBRATION_FORMATS.values())
    raise DataFormatError(f"{fn}: {path} is not a calibration file of a known format ({known})")
