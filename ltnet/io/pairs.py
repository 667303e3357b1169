"""The stereo pairs to predict: reading one pair of image files, and pairing the files of folders.

A pair is an :class:`ImagePair`: its two image files and a name, unique among the pairs of one
call, after which its output files are named. Folder layouts known so far:

=================  =========================================  ===================================
function           layout                                     pair name
=================  =========================================  ===================================
``pair_folders``   ``LEFT/x.png`` with ``RIGHT/x.png``        ``x`` (the left file's stem)
=================  =========================================  ===================================

Adding a layout is one function ``(...) -> list[ImagePair]`` that lists the files and ends with
:func:`check_pairs` (at least one pair, unique names). :func:`ltnet.predict.predict_pairs` takes
the list of any layout.

Shape letters: H x W image size.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..data.formats import read_image

__all__ = ["IMAGE_SUFFIXES", "ImagePair", "read_pair", "pair_folders", "check_pairs"]

PathLike = str | os.PathLike

# Image files considered in folders (what cv2.imread decodes), compared in lower case.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")


@dataclass(frozen=True)
class ImagePair:
    """The files of one rectified stereo pair.

    Attributes:
        name: the pair's id, unique among the pairs of one call; its output files are named
            after it (``<name>.png``, ``<name>.npy``, ...).
        left: the left image file.
        right: the right image file.
    """

    name: str
    left: Path
    right: Path


def read_pair(left_path: PathLike, right_path: PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read the two images of a rectified pair (8- or 16-bit files, grey, RGB or RGBA).

    Args:
        left_path: the left image file.
        right_path: the right image file.

    Returns:
        (left, right): (H, W, 3) float32 RGB in [0, 1] each (see
        :func:`ltnet.data.formats.read_image`).

    Raises:
        FileNotFoundError: a file does not exist.
        DataFormatError: a file is not an image (both name the file).
        ValueError: the two images differ in size.
    """
    left, right = read_image(left_path), read_image(right_path)
    if left.shape != right.shape:
        raise ValueError(
            f"read_pair: left and right must have the same shape, got {left_path} "
            f"{left.shape[1]} x {left.shape[0]} and {right_path} {right.shape[1]} x {right.shape[0]}"
        )
    return left, right


def check_pairs(pairs: Iterable[ImagePair], where: str) -> list[ImagePair]:
    """``pairs`` as a list, or a ValueError: it must hold at least one pair, and no two pairs may
    share a name (their output files would overwrite each other).

    Args:
        pairs: the pairs.
        where: what they came from, for the messages (e.g. ``"lefts/ and rights/"``).
    """
    pairs = list(pairs)
    for pair in pairs:
        if not isinstance(pair, ImagePair):
            raise TypeError(f"{where}: pairs must be ImagePair objects, got {type(pair).__name__}")
    if not pairs:
        raise ValueError(f"no pairs in {where}")
    names = [pair.name for pair in pairs]
    clashes = sorted({name for name in names if names.count(name) > 1})
    if clashes:
        raise ValueError(f"{where}: several images share the name {clashes[0]!r}; their outputs would clash")
    return pairs


def _folder(fn: str, argument: str, path: PathLike) -> Path:
    path = Path(path)
    if not path.is_dir():
        what = "does not exist" if not path.exists() else "is not a folder"
        raise NotADirectoryError(f"{fn}: {argument} {what}: {path}")
    return path


def pair_folders(left_dir: PathLike, right_dir: PathLike) -> list[ImagePair]:
    """Pair the same-named images of two folders: ``left_dir/x.png`` with ``right_dir/x.png``.

    Images of ``left_dir`` (suffixes :data:`IMAGE_SUFFIXES`, any case) without a same-named
    file in ``right_dir`` are left out; sub-folders are not searched.

    Args:
        left_dir: the folder of left images.
        right_dir: the folder of right images, another folder than ``left_dir``.

    Returns:
        the pairs in file-name order, each named after its left file's stem.

    Raises:
        NotADirectoryError: a folder does not exist or is a file.
        ValueError: both are the same folder, no image has a partner, or two left images share
            a stem (``x.png`` and ``x.jpg``: their outputs would clash).
    """
    fn = "pair_folders"
    left_dir, right_dir = _folder(fn, "left_dir", left_dir), _folder(fn, "right_dir", right_dir)
    if left_dir.resolve() == right_dir.resolve():
        raise ValueError(
            f"{fn}: left_dir and right_dir are the same folder ({left_dir}): every image would be paired with itself"
        )
    pairs = []
    for left in sorted(left_dir.iterdir()):
        if left.suffix.lower() in IMAGE_SUFFIXES and left.is_file():
            right = right_dir / left.name
            if right.is_file():
                pairs.append(ImagePair(left.stem, left, right))
    if not pairs:
        raise ValueError(f"{fn}: no same-named images in {left_dir} and {right_dir}")
    return check_pairs(pairs, str(left_dir))
