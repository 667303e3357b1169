"""Readers and writers for the image and disparity file formats of the stereo datasets.

Every reader takes a path and returns numpy arrays; disparities are float32 in pixels of the view
they belong to, with a boolean validity mask beside them where the format marks unknown pixels:

======================  =====================================  ==================================
format                  encoding                               invalid pixels
======================  =====================================  ==================================
PFM (SceneFlow, ETH3D)  float32, rows stored bottom to top     non-finite (Middlebury/ETH3D: inf)
KITTI 2012/2015 PNG     uint16, disparity = value / 256        value 0
USVInland PNG           uint8, disparity = value / 255 * 50    value 0 (no LiDAR return)
Spring ``.dsp5``        HDF5 dataset ``disparity``, float      NaN
======================  =====================================  ==================================

A missing file raises ``FileNotFoundError`` and a file that is not in the expected format raises
:class:`DataFormatError`; both messages name the function and the file.

Shape letters: H x W image size. Images are returned as float32 RGB (H, W, 3) in [0, 1].
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from .._types import PathLike

__all__ = [
    "DataFormatError",
    "existing_file",
    "KITTI_DISP_SCALE",
    "USVINLAND_DISP_MAX",
    "read_image",
    "read_pfm",
    "write_pfm",
    "read_kitti_disparity",
    "write_kitti_disparity",
    "read_usvinland_disparity",
    "write_usvinland_disparity",
    "read_spring_disparity",
    "write_spring_disparity",
    "read_middlebury_disparity",
    "read_eth3d_disparity",
    "read_mask_png",
    "read_disparity",
    "read_middlebury_calib",
    "read_text_file",
    "write_ply",
]


# KITTI stores disparity * 256 in a uint16 PNG (devkit readme).
KITTI_DISP_SCALE = 256.0
# USVInland stores disparity / 50 * 255 in an 8-bit PNG: 255 means 50 px.
USVINLAND_DISP_MAX = 50.0
_UINT8_MAX = 255.0
_UINT16_MAX = 65535.0


class DataFormatError(ValueError):
    """A data file exists but is not in the format its reader expects (message names the file)."""


def existing_file(fn: str, path: PathLike) -> Path:
    """``path`` as a Path when it is a file; else FileNotFoundError naming ``fn`` and the path."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{fn}: no such file: {path}")
    return path


def _imread(fn: str, path: PathLike, flags: int) -> np.ndarray:
    path = existing_file(fn, path)
    # cv2.imread cannot open non-ASCII paths on every platform; imdecode of the bytes can.
    data = np.fromfile(str(path), dtype=np.uint8)
    image = cv2.imdecode(data, flags) if data.size else None
    if image is None:
        raise DataFormatError(f"{fn}: cannot decode image file {path} (corrupt or not an image)")
    return image


# ----------------------------------------------------------------------------------------- images


def read_image(path: PathLike) -> np.ndarray:
    """Read an 8- or 16-bit image file (PNG, JPEG, WebP, ...) as RGB.

    Grey images are repeated to three channels and an alpha channel is dropped (the SceneFlow
    sample PNGs are RGBA).

    Args:
        path: the image file.

    Returns:
        (H, W, 3) float32 RGB in [0, 1].
    """
    image = _imread("read_image", path, cv2.IMREAD_UNCHANGED)
    scale = _UINT16_MAX if image.dtype == np.uint16 else _UINT8_MAX
    if image.dtype not in (np.uint8, np.uint16):
        raise DataFormatError(f"read_image: {path}: expected an 8- or 16-bit image, got dtype {image.dtype}")
    if image.ndim == 2:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    elif image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    elif image.shape[2] == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    else:
        raise DataFormatError(f"read_image: {path}: expected 1, 3 or 4 channels, got {image.shape[2]}")
    return image.astype(np.float32) / np.float32(scale)


def read_mask_png(path: PathLike) -> np.ndarray:
    """Read a single-channel 8-bit mask PNG as its raw values.

    Args:
        path: the mask file (e.g. Middlebury/ETH3D ``mask0nocc.png``: 255 = non-occluded,
            128 = occluded, 0 = unknown; SceneFlow occlusion PNGs: 255 = occluded).

    Returns:
        (H, W) uint8.
    """
    mask = _imread("read_mask_png", path, cv2.IMREAD_UNCHANGED)
    if mask.ndim == 3:
        # Some tools save masks as grey RGB; all channels are equal then.
        mask = mask[..., 0]
    if mask.dtype != np.uint8:
        raise DataFormatError(f"read_mask_png: {path}: expected an 8-bit mask, got {mask.dtype}")
    return mask


# -------------------------------------------------------------------------------------------- PFM

_PFM_MAX_HEADER = 256


def _pfm_header(fn: str, path: Path, raw: bytes) -> tuple[int, int, int, float, int]:
    """Parse 'PF|Pf <ws> W <ws> H <ws> scale <one ws>' -> (channels, W, H, scale, data offset)."""
    match = re.match(rb"(P[Ff])\s+(\d+)\s+(\d+)\s+([-+0-9.eE]+)\s", raw[:_PFM_MAX_HEADER])
    if match is None:
        raise DataFormatError(
            f"{fn}: {path} is not a PFM file (expected 'PF' or 'Pf', width, height, scale; "
            f"file starts with {raw[:16]!r})"
        )
    channels = 3 if match.group(1) == b"PF" else 1
    width, height = int(match.group(2)), int(match.group(3))
    try:
        scale = float(match.group(4))
    except ValueError:
        raise DataFormatError(f"{fn}: {path}: PFM scale {match.group(4)!r} is not a number") from None
    if width == 0 or height == 0 or scale == 0:
        raise DataFormatError(
            f"{fn}: {path}: PFM header gives size {width}x{height} and scale {scale}; "
            "expected a positive size and a non-zero scale"
        )
    return channels, width, height, scale, match.end()


def read_pfm(path: PathLike) -> np.ndarray:
    """Read a PFM file (SceneFlow, Middlebury, ETH3D disparities).

    The values are returned as stored: the header's scale only gives the byte order (negative =
    little-endian), as every stereo dataset uses it. Non-finite values (Middlebury's inf) are kept.

    Args:
        path: the ``.pfm`` file.

    Returns:
        (H, W) float32 for a grey ('Pf') file, (H, W, 3) float32 for a colour ('PF') file, rows top
        to bottom.
    """
    path = existing_file("read_pfm", path)
    raw = path.read_bytes()
    channels, width, height, scale, offset = _pfm_header("read_pfm", path, raw)
    count = width * height * channels
    expected = offset + 4 * count
    if len(raw) < expected:
        raise DataFormatError(
            f"read_pfm: {path} is truncated: header says {width}x{height}x{channels} float32 "
            f"({4 * count} bytes of data), the file has {len(raw) - offset}"
        )
    dtype = np.dtype("<f4") if scale < 0 else np.dtype(">f4")
    data = np.frombuffer(raw, dtype=dtype, count=count, offset=offset)
    shape = (height, width, channels) if channels == 3 else (height, width)
    # PFM stores the bottom row first.
    return np.ascontiguousarray(data.reshape(shape)[::-1]).astype(np.float32, copy=False)


def write_pfm(path: PathLike, array: Any, scale: float = 1.0) -> None:
    """Write a float array as a little-endian PFM file.

    Args:
        path: the file to write (its folder must exist).
        array: (H, W), (1, H, W), (H, W, 1) or (H, W, 3) numbers: a numpy array or a CPU tensor.
            Written as float32; non-finite values are kept (inf marks unknown pixels, as in
            Middlebury).
        scale: the header's scale magnitude (>0); readers of disparity files ignore it. Default: 1.

    Raises:
        ValueError: ``array`` has another shape or is empty, or ``scale`` is not positive.
    """
    if hasattr(array, "detach"):
        array = array.detach().cpu().numpy()
    data = np.asarray(array)
    if data.ndim == 3 and data.shape[0] == 1:
        data = data[0]
    elif data.ndim == 3 and data.shape[2] == 1:
        data = data[..., 0]
    if not (data.ndim == 2 or (data.ndim == 3 and data.shape[2] == 3)) or data.size == 0:
        raise ValueError(f"write_pfm: array must be (H, W), (1, H, W) or (H, W, 3), got {tuple(data.shape)}")
    if not np.issubdtype(data.dtype, np.number) or np.iscomplexobj(data):
        raise ValueError(f"write_pfm: array must hold real numbers, got dtype {data.dtype}")
    if not scale > 0:
        raise ValueError(f"write_pfm: scale must be > 0, got {scale}")
    height, width = data.shape[:2]
    magic = "PF" if data.ndim == 3 else "Pf"
    header = f"{magic}\n{width} {height}\n{-float(scale)}\n".encode("ascii")
    body = np.ascontiguousarray(data[::-1], dtype="<f4").tobytes()
    with open(path, "wb") as file:
        file.write(header)
        file.write(body)


# ------------------------------------------------------------------------------------------ KITTI


def read_kitti_disparity(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a KITTI 2012/2015 disparity PNG (uint16, disparity * 256, 0 = no ground truth).

    Args:
        path: e.g. ``training/disp_occ_0/000000_10.png``.

    Returns:
        (disp, valid): (H, W) float32 pixels (0 where invalid) and (H, W) bool.
    """
    raw = _imread("read_kitti_disparity", path, cv2.IMREAD_UNCHANGED)
    if raw.dtype != np.uint16 or raw.ndim != 2:
        raise DataFormatError(
            f"read_kitti_disparity: {path}: expected a single-channel uint16 PNG, got "
            f"{raw.dtype} with shape {raw.shape}"
        )
    return raw.astype(np.float32) / np.float32(KITTI_DISP_SCALE), raw > 0


def write_kitti_disparity(path: PathLike, disp: np.ndarray, valid: np.ndarray | None = None) -> None:
    """Write a disparity map in the KITTI format (the benchmark's submission format too).

    Args:
        path: the ``.png`` file to write.
        disp: (H, W) disparity in pixels, 0 <= disp < 256.
        valid: optional (H, W) bool; pixels outside it are written as 0 (no ground truth).
    """
    disp = np.asarray(disp, dtype=np.float64)
    if disp.ndim != 2:
        raise ValueError(f"write_kitti_disparity: disp must be (H, W), got {disp.shape}")
    value = np.clip(np.round(np.nan_to_num(disp, nan=0.0) * KITTI_DISP_SCALE), 0, _UINT16_MAX)
    value = value.astype(np.uint16)
    if valid is not None:
        value[~np.asarray(valid, dtype=bool)] = 0
    if not cv2.imwrite(str(path), value):
        raise OSError(f"write_kitti_disparity: cannot write {path}")


# -------------------------------------------------------------------------------------- USVInland


def read_usvinland_disparity(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a USVInland disparity map (8-bit PNG, disparity = value / 255 * 50, sparse LiDAR).

    Args:
        path: e.g. ``Disp_Map/H05_1_0000000600.png``.

    Returns:
        (disp, valid): (H, W) float32 pixels and (H, W) bool, valid where value > 0 (the LiDAR
        ground truth is sparse; 0 means no return).
    """
    raw = _imread("read_usvinland_disparity", path, cv2.IMREAD_UNCHANGED)
    if raw.ndim == 3:
        raw = raw[..., 0]  # saved as grey RGB by some tools: the channels are equal
    if raw.dtype != np.uint8:
        raise DataFormatError(f"read_usvinland_disparity: {path}: expected an 8-bit PNG, got {raw.dtype}")
    disp = raw.astype(np.float32) * np.float32(USVINLAND_DISP_MAX / _UINT8_MAX)
    return disp, raw > 0


def write_usvinland_disparity(path: PathLike, disp: np.ndarray) -> None:
    """Write (H, W) disparity in pixels (0..50) in the USVInland 8-bit format (for tests, labels)."""
    disp = np.asarray(disp, dtype=np.float64)
    if disp.ndim != 2:
        raise ValueError(f"write_usvinland_disparity: disp must be (H, W), got {disp.shape}")
    value = np.clip(np.round(disp * _UINT8_MAX / USVINLAND_DISP_MAX), 0, _UINT8_MAX)
    if not cv2.imwrite(str(path), value.astype(np.uint8)):
        raise OSError(f"write_usvinland_disparity: cannot write {path}")


# ----------------------------------------------------------------------------------------- Spring


def _h5py(fn: str):
    try:
        import h5py
    except ImportError as error:  # optional: only Spring needs it
        raise ImportError(f"{fn}: reading Spring .dsp5 files needs h5py (pip install h5py)") from error
    return h5py


def read_spring_disparity(path: PathLike, subsample: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Read a Spring disparity file (``.dsp5``: HDF5 with a dataset ``disparity``).

    Spring's ground truth has twice the image resolution in each direction (3840 x 2160 for
    1920 x 1080 images); ``subsample`` keeps every second value in each direction so that the map
    matches the images, as the Spring authors suggest for training.

    Args:
        path: e.g. ``train/0001/disp1_left/disp1_left_0001.dsp5``.
        subsample: take ``[::2, ::2]``. Default: True.

    Returns:
        (disp, valid): (H, W) float32 pixels (0 where invalid) and (H, W) bool, invalid where NaN
        or infinite.
    """
    path = existing_file("read_spring_disparity", path)
    h5py = _h5py("read_spring_disparity")
    try:
        with h5py.File(path, "r") as file:
            if "disparity" not in file:
                raise DataFormatError(
                    f"read_spring_disparity: {path} has no dataset 'disparity' (keys: {sorted(file.keys())})"
                )
            disp = np.asarray(file["disparity"][()], dtype=np.float32)
    except OSError as error:  # h5py raises OSError for files that are not HDF5
        raise DataFormatError(f"read_spring_disparity: cannot read {path} as HDF5: {error}") from None
    if disp.ndim != 2:
        raise DataFormatError(f"read_spring_disparity: {path}: expected a 2-D 'disparity', got shape {disp.shape}")
    if subsample:
        disp = disp[::2, ::2]
    valid = np.isfinite(disp)
    return np.ascontiguousarray(np.where(valid, disp, 0.0).astype(np.float32)), valid


def write_spring_disparity(path: PathLike, disp: np.ndarray) -> None:
    """Write (H, W) float disparity (NaN = invalid) as a Spring ``.dsp5`` file."""
    h5py = _h5py("write_spring_disparity")
    disp = np.asarray(disp, dtype=np.float32)
    if disp.ndim != 2:
        raise ValueError(f"write_spring_disparity: disp must be (H, W), got {disp.shape}")
    with h5py.File(path, "w") as file:
        file.create_dataset("disparity", data=disp, compression="gzip")


# ------------------------------------------------------------------------------ Middlebury, ETH3D


def read_middlebury_disparity(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a Middlebury 2014 disparity PFM (``disp0GT.pfm``, ``disp0.pfm``; inf = unknown).

    Returns:
        (disp, valid): (H, W) float32 pixels (0 where invalid) and (H, W) bool.
    """
    disp = read_pfm(path)
    if disp.ndim != 2:
        raise DataFormatError(f"read_middlebury_disparity: {path}: expected a grey 'Pf' PFM")
    valid = np.isfinite(disp)
    return np.where(valid, disp, np.float32(0)), valid


def read_eth3d_disparity(path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read an ETH3D two-view disparity PFM (``disp0GT.pfm``): the Middlebury format (inf =
    unknown), read by :func:`read_middlebury_disparity`.

    Returns:
        (disp, valid): (H, W) float32 pixels (0 where invalid) and (H, W) bool.
    """
    return read_middlebury_disparity(path)


# ------------------------------------------------------------------------------------- by suffix


def read_disparity(path: PathLike, png_scale: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Read a disparity file by its suffix (what the list-file dataset uses).

    ``.pfm``: valid where finite; ``.dsp5``: Spring; ``.png``: 16-bit = KITTI (value / 256),
    8-bit = raw pixel values, 0 = invalid, unless ``png_scale`` (pixels per stored unit) is given.
    ``.npy``: float array, valid where finite.

    Args:
        path: the file.
        png_scale: pixels per PNG unit (1/256 for KITTI, 50/255 for USVInland). Default: by depth.

    Returns:
        (disp, valid): (H, W) float32 pixels (0 where invalid) and (H, W) bool.
    """
    suffix = Path(path).suffix.lower()
    if suffix == ".pfm":
        disp = read_pfm(path)
        if disp.ndim != 2:
            raise DataFormatError(f"read_disparity: {path}: expected a grey 'Pf' PFM")
    elif suffix == ".dsp5":
        return read_spring_disparity(path)
    elif suffix == ".png":
        raw = _imread("read_disparity", path, cv2.IMREAD_UNCHANGED)
        if raw.ndim != 2 or raw.dtype not in (np.uint8, np.uint16):
            raise DataFormatError(
                f"read_disparity: {path}: expected a single-channel 8- or 16-bit PNG, got "
                f"{raw.dtype} with shape {raw.shape}"
            )
        if png_scale is None:
            png_scale = 1.0 / KITTI_DISP_SCALE if raw.dtype == np.uint16 else 1.0
        return raw.astype(np.float32) * np.float32(png_scale), raw > 0
    elif suffix == ".npy":
        existing_file("read_disparity", path)
        try:
            disp = np.load(path, allow_pickle=False)
        except ValueError as error:
            raise DataFormatError(f"read_disparity: cannot read {path}: {error}") from None
        disp = np.asarray(disp, dtype=np.float32)
        if disp.ndim != 2:
            raise DataFormatError(f"read_disparity: {path}: expected (H, W), got {disp.shape}")
    else:
        raise DataFormatError(
            f"read_disparity: {path}: unknown disparity format {suffix!r} (expected .pfm, .png, .dsp5 or .npy)"
        )
    valid = np.isfinite(disp)
    return np.where(valid, disp, np.float32(0)), valid


def write_ply(
    path: PathLike,
    points: np.ndarray,
    colors: np.ndarray | None = None,
    binary: bool = True,
) -> None:
    """Write a point cloud as a PLY file (MeshLab, CloudCompare, Open3D read it).

    Args:
        path: the ``.ply`` file to write.
        points: (N, 3) coordinates, written as float32 x, y, z.
        colors: optional (N, 3) uint8 RGB, written as uchar red, green, blue.
        binary: binary little-endian (compact, fast) or ASCII (readable). Default: True.
    """
    points = np.asarray(points, dtype=np.float32)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"write_ply: points must be (N, 3), got shape {points.shape}")
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        colors = np.asarray(colors)
        if colors.shape != points.shape or colors.dtype != np.uint8:
            raise ValueError(
                f"write_ply: colors must be (N, 3) uint8 like points {points.shape}, got {colors.shape} {colors.dtype}"
            )
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vertices = np.empty(len(points), dtype=fields)
    vertices["x"], vertices["y"], vertices["z"] = points.T
    if colors is not None:
        vertices["red"], vertices["green"], vertices["blue"] = colors.T
    ply_types = {"<f4": "float", "u1": "uchar"}
    header = [
        "ply",
        f"format {'binary_little_endian' if binary else 'ascii'} 1.0",
        "comment written by ltnet",
        f"element vertex {len(points)}",
        *(f"property {ply_types[kind]} {name}" for name, kind in fields),
        "end_header",
    ]
    with open(Path(path), "wb") as file:
        file.write(("\n".join(header) + "\n").encode("ascii"))
        if binary:
            file.write(vertices.tobytes())
        elif len(points):
            table = points.astype(np.float64)
            fmt = ["%.7g"] * 3
            if colors is not None:
                table = np.hstack([table, colors])
                fmt += ["%d"] * 3
            np.savetxt(file, table, fmt=fmt)


# Middlebury's calib.txt gives the baseline in millimetres.
MM_PER_M = 1000.0


def read_middlebury_calib(path: PathLike) -> dict[str, Any]:
    """Parse a Middlebury 2014 (or ETH3D two-view) ``calib.txt``.

    Depth in millimetres is ``baseline * focal / (disparity + doffs)``; :func:`read_calibration`
    turns the file into a :class:`Calibration` (metres).

    Args:
        path: the ``calib.txt`` file: ``key=value`` lines, the cameras as
            ``cam0=[f 0 cx; 0 f cy; 0 0 1]``.

    Returns:
        dict with ``cam0``, ``cam1`` ((3, 3) float64 arrays), ``focal`` (cam0's f, pixels),
        ``cx``, ``cy``, ``baseline`` (mm, as in the file), ``baseline_m`` (metres), ``doffs``
        (x-difference of the principal points, pixels), ``width``, ``height``, ``ndisp``,
        ``isint`` (ints), ``vmin``, ``vmax``, ``dyavg``, ``dymax`` (floats) where present, and any
        other key as a float (or its text if it is not a number).

    Raises:
        FileNotFoundError: the file does not exist.
        DataFormatError: a line is not ``key=value``, a matrix is not 3x3, or cam0 or baseline is
            missing.
    """
    path = existing_file("read_middlebury_calib", path)
    calib: dict[str, Any] = {}
    int_keys = {"width", "height", "ndisp", "isint"}
    for number, line in enumerate(read_text_file("read_middlebury_calib", path).splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        key, sep, value = line.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not key:
            raise DataFormatError(f"read_middlebury_calib: {path}:{number}: expected 'key=value', got {line!r}")
        if value.startswith("["):
            try:
                rows = [[float(v) for v in row.split()] for row in value.strip("[]").split(";")]
                matrix = np.array(rows, dtype=np.float64)
            except ValueError:
                matrix = np.empty(0)
            if matrix.shape != (3, 3):
                raise DataFormatError(
                    f"read_middlebury_calib: {path}:{number}: {key} must be a 3x3 matrix, got {value!r}"
                )
            calib[key] = matrix
            continue
        try:
            calib[key] = int(float(value)) if key in int_keys else float(value)
        except ValueError:
            calib[key] = value
    for required in ("cam0", "baseline"):
        if required not in calib:
            raise DataFormatError(f"read_middlebury_calib: {path} has no '{required}=' line")
    calib["focal"] = float(calib["cam0"][0, 0])
    calib["cx"] = float(calib["cam0"][0, 2])
    calib["cy"] = float(calib["cam0"][1, 2])
    calib["baseline_m"] = float(calib["baseline"]) / MM_PER_M
    calib.setdefault("doffs", float(calib["cam1"][0, 2] - calib["cam0"][0, 2]) if "cam1" in calib else 0.0)
    return calib


def read_text_file(fn: str, path: Path) -> str:
    """The file as UTF-8 text, or a DataFormatError naming ``fn`` and the file (a binary file,
    another encoding)."""
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise DataFormatError(
            f"{fn}: {path} is not a text file (byte {error.start} is not UTF-8: {error.reason})"
        ) from None
