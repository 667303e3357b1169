"""Writing a predicted disparity: every output kind, one function per kind, and
:func:`write_outputs` for several at once.

==================  =======================  ===============================================
kind                default file             written by
==================  =======================  ===============================================
``png``             ``BASE.png``             :func:`ltnet.visualize.write_disparity_png`
``npy``             ``BASE.npy``             :func:`write_npy` (float32 disparity, pixels)
``pfm``             ``BASE.pfm``             :func:`ltnet.data.formats.write_pfm` (the same)
``png16``           ``BASE_disp16.png``      :func:`ltnet.data.formats.write_kitti_disparity`
``depth``           ``BASE_depth.npy``       :func:`write_depth` (metres, .npy or .pfm)
``ply``             ``BASE.ply``             :func:`write_point_cloud` (metres, coloured)
``confidence``      ``BASE_confidence.png``  :func:`write_confidence_png` (8-bit grey)
``confidence_npy``  ``BASE_confidence.npy``  :func:`write_npy` (float32 in [0, 1])
==================  =======================  ===============================================

``depth`` and ``ply`` need a :class:`~ltnet.io.calibration.Calibration`, the confidence kinds
the confidence map (``StereoMatcher.compute(..., return_confidence=True)``). With
``min_confidence`` every kind draws or stores the pixels below it as invalid: NaN in the float
files, 0 in the 16-bit PNG (KITTI's invalid value), black in the colour PNG, no point in the PLY.

BASE is a path without suffix (``out/pair``); each file's name adds the kind's suffix unless a
path is given for it.

Adding a kind is one :class:`OutputKind` row in :data:`OUTPUT_KINDS` and one line in
:func:`write_outputs` that calls its writer.

This module imports numpy and OpenCV inside its functions, so the command line reads
:data:`OUTPUT_KINDS` for its help without them.

Shape letters: H x W image size. Disparity is in pixels of the left view.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .._types import PathLike
from .atomic import atomic_write

if TYPE_CHECKING:
    import numpy as np

    from .calibration import Calibration

__all__ = [
    "OutputKind",
    "OUTPUT_KINDS",
    "WrittenOutputs",
    "DEFAULT_OUTPUTS",
    "DEPTH_SUFFIXES",
    "check_outputs",
    "check_writable",
    "output_paths",
    "write_npy",
    "write_depth",
    "write_point_cloud",
    "write_confidence_png",
    "needs_confidence",
    "check_min_confidence",
    "write_outputs",
]


@dataclass(frozen=True)
class OutputKind:
    """One kind of output file.

    Attributes:
        name: the kind's name in ``outputs=`` / ``kinds=``.
        suffix: added to the base path when no path is given for the file.
        description: what the file holds, for help texts.
        needs_calibration: whether writing it needs a calibration (depth, 3-D points).
        needs_confidence: whether writing it needs the confidence map.
    """

    name: str
    suffix: str
    description: str
    needs_calibration: bool = False
    needs_confidence: bool = False


OUTPUT_KINDS: dict[str, OutputKind] = {
    kind.name: kind
    for kind in (
        OutputKind("png", ".png", "colour-mapped disparity, 8-bit RGB"),
        OutputKind("npy", ".npy", "raw float32 disparity in pixels, .npy"),
        OutputKind("pfm", ".pfm", "raw float32 disparity in pixels, .pfm"),
        OutputKind("png16", "_disp16.png", "uint16 PNG of disparity x 256, KITTI's format (saturates at 256 px)"),
        OutputKind(
            "depth",
            "_depth.npy",
            "depth in metres, .npy or .pfm by suffix; NaN outside the depth range and below 1 px disparity",
            needs_calibration=True,
        ),
        OutputKind(
            "ply",
            ".ply",
            "coloured point cloud in metres, OpenCV camera frame (the points inside the depth range)",
            needs_calibration=True,
        ),
        OutputKind(
            "confidence", "_confidence.png", "confidence in [0, 1], 8-bit grey PNG (255 = 1)", needs_confidence=True
        ),
        OutputKind("confidence_npy", "_confidence.npy", "confidence in [0, 1], float32 .npy", needs_confidence=True),
    )
}
# What a prediction writes when no kinds are asked for.
DEFAULT_OUTPUTS = ("png",)
# write_depth picks the format by suffix.
DEPTH_SUFFIXES = (".npy", ".pfm")


class WrittenOutputs(dict):
    """What :func:`write_outputs` wrote: kind -> the file (a dict), and what depth and the point
    cloud left out.

    Attributes:
        depth_limits: the (near, far) metres that ``depth`` and ``ply`` kept
            (:meth:`Calibration.depth_limits`), or None when neither was written.
        depth_left_out: the pixels with a disparity that they left out (NaN in the depth map, no
            point in the PLY: outside ``depth_limits``), or None when neither was written.
    """

    depth_limits: tuple[float, float] | None = None
    depth_left_out: int | None = None


def check_outputs(
    kinds: str | Iterable[str], calibration: Calibration | None = None, fn: str = "check_outputs"
) -> tuple[str, ...]:
    """The output kinds as a tuple in :data:`OUTPUT_KINDS` order, checked before any work.

    Args:
        kinds: names of :data:`OUTPUT_KINDS` (one name alone is one kind).
        calibration: the calibration that ``depth`` and ``ply`` need, or None.
        fn: the caller's name, for the messages.

    Raises:
        ValueError: a kind is unknown, none is given, or ``depth`` / ``ply`` come without a
            calibration.
        TypeError: ``calibration`` is not a Calibration.
    """
    names = _kind_names(fn, kinds)
    if calibration is not None:
        from .calibration import Calibration

        if not isinstance(calibration, Calibration):
            raise TypeError(
                f"{fn}: calibration must be a Calibration (see read_calibration) or None, got "
                f"{type(calibration).__name__}"
            )
    needy = [name for name in names if OUTPUT_KINDS[name].needs_calibration]
    if needy and calibration is None:
        raise ValueError(
            f"{fn}: {' and '.join(needy)} {'needs' if len(needy) == 1 else 'need'} a calibration: "
            "calibration=Calibration(focal=..., baseline_m=...) or read_calibration(path)"
        )
    return names


def _kind_names(fn: str, kinds: str | Iterable[str]) -> tuple[str, ...]:
    """Known, non-empty output kinds in OUTPUT_KINDS order, without repeats."""
    requested = {kinds} if isinstance(kinds, str) else set(kinds)
    unknown = sorted(str(kind) for kind in requested - set(OUTPUT_KINDS))
    if unknown:
        raise ValueError(f"{fn}: unknown output kind {unknown[0]!r}; known: {', '.join(OUTPUT_KINDS)}")
    if not requested:
        raise ValueError(f"{fn}: no output kinds given; known: {', '.join(OUTPUT_KINDS)}")
    return tuple(name for name in OUTPUT_KINDS if name in requested)


def _depth_suffix(fn: str, path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in DEPTH_SUFFIXES:
        raise ValueError(f"{fn}: the depth file must end in {' or '.join(DEPTH_SUFFIXES)}, got {path}")
    return suffix


def output_paths(
    base_path: PathLike,
    kinds: str | Iterable[str] = DEFAULT_OUTPUTS,
    paths: Mapping[str, PathLike] | None = None,
) -> dict[str, Path]:
    """The file each output kind goes to: ``paths[kind]`` where given, else ``base_path`` plus
    the kind's suffix (``out/pair`` -> ``out/pair.png``, ``out/pair_disp16.png``, ...).

    Args:
        base_path: the files' common path without suffix.
        kinds: names of :data:`OUTPUT_KINDS`. Default: ``("png",)``.
        paths: explicit files by kind, for some of ``kinds``. Default: None.

    Returns:
        kind -> path, in :data:`OUTPUT_KINDS` order.

    Raises:
        ValueError: a kind is unknown, ``paths`` names a kind that is not asked for, or the
            depth file ends in neither .npy nor .pfm.
    """
    fn = "output_paths"
    names = _kind_names(fn, kinds)
    paths = dict(paths or {})
    extra = sorted(set(paths) - set(names))
    if extra:
        raise ValueError(f"{fn}: paths gives a file for {extra[0]!r}, which is not among the kinds {names}")
    base = Path(base_path)
    files = {
        name: Path(paths[name]) if name in paths else base.with_name(base.name + OUTPUT_KINDS[name].suffix)
        for name in names
    }
    if "depth" in files:
        _depth_suffix(fn, files["depth"])
    return files


def check_writable(paths: Iterable[PathLike], fn: str = "check_writable") -> None:
    """An OSError naming the file and the reason unless every path can be written: its nearest
    existing ancestor must be a folder we may write in, and the path itself no folder.

    Called before any work, so that a bad output path fails before inference, not after it.
    """
    for path in map(Path, paths):
        if path.is_dir():
            raise IsADirectoryError(f"{fn}: cannot write {path}: it is a folder; give a file name")
        ancestor = path.parent
        while not ancestor.exists() and ancestor != ancestor.parent:
            ancestor = ancestor.parent
        if not ancestor.is_dir():
            raise NotADirectoryError(f"{fn}: cannot write {path}: {ancestor} is a file, not a folder")
        if not os.access(ancestor, os.W_OK | os.X_OK):
            raise PermissionError(f"{fn}: cannot write {path}: no permission to write in {ancestor}")


def write_npy(path: PathLike, disparity: np.ndarray) -> None:
    """Write (H, W) disparity as a float32 ``.npy`` file at exactly ``path`` (np.save would add
    ``.npy`` to another suffix)."""
    import numpy as np

    with open(path, "wb") as file:
        np.save(file, np.asarray(disparity, dtype=np.float32))


def _left_out(disparity: np.ndarray, depth: np.ndarray) -> int:
    """Pixels with a disparity whose depth was dropped (NaN: outside the depth limits)."""
    import numpy as np

    return int((np.isfinite(disparity) & np.isnan(depth)).sum())


def write_depth(
    path: PathLike,
    disparity: np.ndarray,
    calibration: Calibration,
    *,
    depth_range: tuple[float, float] | None = None,
) -> int:
    """Write the depth of a disparity map in metres, as ``.npy`` or ``.pfm`` by the suffix:
    NaN outside :meth:`Calibration.depth_limits` (see :meth:`Calibration.depth`).

    Args:
        path: the file, ending in .npy or .pfm.
        disparity: (H, W) disparity in pixels of the left view.
        calibration: the pair's calibration (its size, where it has one, must be H x W).
        depth_range: (near, far) metres kept, instead of the calibration's ``depth_range``.
            Default: None (the calibration's, else any depth).

    Returns:
        the number of pixels with a finite disparity left out (NaN in the file).

    Raises:
        ValueError: another suffix, a bad ``depth_range``, or the calibration is for another
            image size.
    """
    from ..data.formats import write_pfm

    path = Path(path)
    suffix = _depth_suffix("write_depth", path)
    depth = calibration.depth(disparity, depth_range)
    if suffix == ".pfm":
        write_pfm(path, depth)
    else:
        write_npy(path, depth)
    return _left_out(disparity, depth)


def write_point_cloud(
    path: PathLike,
    disparity: np.ndarray,
    calibration: Calibration,
    image: np.ndarray | None = None,
    *,
    binary: bool = True,
    depth_range: tuple[float, float] | None = None,
) -> int:
    """Write the 3-D points (metres, OpenCV frame of the left camera) of every pixel whose depth
    lies within :meth:`Calibration.depth_limits` as a PLY file, coloured by ``image``.

    Args:
        path: the ``.ply`` file.
        disparity: (H, W) disparity in pixels of the left view.
        calibration: the pair's calibration (see :meth:`Calibration.point_cloud`).
        image: optional (H, W, 3) or (H, W) left image: uint8, or float in [0, 1].
        binary: binary little-endian (compact) or ASCII. Default: True.
        depth_range: (near, far) metres kept, instead of the calibration's ``depth_range``.
            Default: None (the calibration's, else any depth).

    Returns:
        the number of pixels with a finite disparity left out (no point in the file).
    """
    import numpy as np

    from ..data.formats import write_ply

    points, colors = calibration.point_cloud(disparity, image, depth_range)
    write_ply(path, points, colors, binary=binary)
    return int(np.isfinite(np.asarray(disparity)).sum()) - len(points)


def needs_confidence(kinds: str | Iterable[str], min_confidence: float | None = None) -> bool:
    """Whether writing ``kinds`` (with ``min_confidence``) needs the confidence map."""
    names = {kinds} if isinstance(kinds, str) else set(kinds)
    return min_confidence is not None or any(OUTPUT_KINDS[n].needs_confidence for n in names if n in OUTPUT_KINDS)


def write_confidence_png(path: PathLike, confidence: np.ndarray) -> None:
    """Write (H, W) confidence in [0, 1] as an 8-bit grey PNG (0 -> 0, 1 -> 255)."""
    import cv2
    import numpy as np

    grey = np.round(np.clip(np.nan_to_num(confidence, nan=0.0), 0.0, 1.0) * 255).astype(np.uint8)
    if not cv2.imwrite(str(path), grey):
        raise OSError(f"write_confidence_png: cannot write {path}")


def check_min_confidence(fn: str, min_confidence: Any) -> None:
    """A ValueError / TypeError unless ``min_confidence`` is None or a number in [0, 1]."""
    if min_confidence is None:
        return
    if isinstance(min_confidence, bool) or not isinstance(min_confidence, (int, float)):
        raise TypeError(f"{fn}: min_confidence must be a number in [0, 1], got {type(min_confidence).__name__}")
    if not 0 <= min_confidence <= 1:
        raise ValueError(f"{fn}: min_confidence must be in [0, 1], got {min_confidence}")


def write_outputs(
    disparity: np.ndarray,
    base_path: PathLike,
    kinds: str | Iterable[str] = DEFAULT_OUTPUTS,
    *,
    calibration: Calibration | None = None,
    image: np.ndarray | None = None,
    vmax: float | None = None,
    ply_binary: bool = True,
    paths: Mapping[str, PathLike] | None = None,
    confidence: np.ndarray | None = None,
    min_confidence: float | None = None,
    depth_range: tuple[float, float] | None = None,
) -> WrittenOutputs:
    """Write one disparity map as every kind asked for (see the table of :mod:`ltnet.io.outputs`).

    Everything is checked before the first file is written; missing folders are created. Each
    file is written whole or not at all (:func:`ltnet.io.atomic.atomic_write`).

    Args:
        disparity: (H, W) disparity in pixels of the left view.
        base_path: the files' common path without suffix (``out/pair``).
        kinds: names of :data:`OUTPUT_KINDS`. Default: ``("png",)``.
        calibration: the pair's calibration, needed for ``depth`` and ``ply``. Default: None.
        image: the (H, W, 3) left image, uint8 or float in [0, 1], to colour the point cloud.
            Default: None (points without colour).
        vmax: the disparity drawn with the last colour in ``png``; default: the image's 99th
            percentile (see :func:`~ltnet.visualize.colorize_disparity`).
        ply_binary: binary little-endian PLY, else ASCII. Default: True.
        paths: explicit files by kind (e.g. ``{"png": "disp.jpg"}``); the others are named after
            ``base_path``. Default: None.
        confidence: the (H, W) confidence in [0, 1], needed for the confidence kinds and for
            ``min_confidence``. Default: None.
        min_confidence: pixels of lower confidence are invalid in every output (NaN, 0, black,
            no point). Default: None (every pixel valid).
        depth_range: (near, far) metres that ``depth`` and ``ply`` keep, instead of the
            calibration's ``depth_range`` (see :meth:`Calibration.depth_limits`). Default: None
            (the calibration's, else any depth; never below 1 px of disparity).

    Returns:
        a :class:`WrittenOutputs`: kind -> the file written, in :data:`OUTPUT_KINDS` order, with
        the pixels that ``depth`` and ``ply`` left out.

    Raises:
        ValueError / TypeError: a kind, path, the disparity, the calibration or the depth range
            is invalid, or the calibration is for another image size (the message names it).
        OSError: a file cannot be written.
    """
    import numpy as np

    from ..data.formats import write_kitti_disparity, write_pfm
    from ..visualize import write_disparity_png

    fn = "write_outputs"
    names = check_outputs(kinds, calibration, fn=fn)
    files = output_paths(base_path, names, paths)
    disparity = np.asarray(disparity)
    if disparity.ndim != 2 or disparity.size == 0:
        raise ValueError(f"{fn}: disparity must be a non-empty (H, W) array, got shape {disparity.shape}")
    check_min_confidence(fn, min_confidence)
    if confidence is not None and (not isinstance(confidence, np.ndarray) or confidence.shape != disparity.shape):
        got = confidence.shape if isinstance(confidence, np.ndarray) else type(confidence).__name__
        raise ValueError(f"{fn}: confidence must be an array of the disparity's shape {disparity.shape}, got {got}")
    if needs_confidence(names, min_confidence) and confidence is None:
        raise ValueError(f"{fn}: the confidence outputs and min_confidence need confidence= (the confidence map)")
    if min_confidence is not None:
        disparity = np.where(confidence >= min_confidence, disparity, np.float32(np.nan)).astype(np.float32)
    written = WrittenOutputs()
    if calibration is not None and any(OUTPUT_KINDS[name].needs_calibration for name in names):
        calibration = calibration.for_size(*disparity.shape)  # a wrong size fails before any file
        written.depth_limits = calibration.depth_limits(depth_range)  # so does a bad range
        written.depth_left_out = _left_out(disparity, calibration.depth(disparity, depth_range))
    writers = {
        "png": lambda path: write_disparity_png(path, disparity, vmax=vmax),
        "npy": lambda path: write_npy(path, disparity),
        "pfm": lambda path: write_pfm(path, disparity),
        "png16": lambda path: write_kitti_disparity(path, disparity),
        "depth": lambda path: write_depth(path, disparity, calibration, depth_range=depth_range),
        "ply": lambda path: write_point_cloud(
            path, disparity, calibration, image, binary=ply_binary, depth_range=depth_range
        ),
        "confidence": lambda path: write_confidence_png(path, confidence),
        "confidence_npy": lambda path: write_npy(path, confidence),
    }
    check_writable(files.values(), fn)
    for path in files.values():
        path.parent.mkdir(parents=True, exist_ok=True)
    for name, path in files.items():
        with atomic_write(path) as temporary:  # a kill leaves the whole file or none
            writers[name](temporary)
    written.update(files)
    return written
