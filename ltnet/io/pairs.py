"""The stereo pairs to predict: reading one pair of image files, and pairing the files of folders.

A pair is an :class:`ImagePair`: its two image files and a name, unique among the pairs of one
call, after which its output files are named. Folder layouts known so far:

=================  =========================================  ===================================
function           layout                                     pair name
=================  =========================================  ===================================
``pair_folders``   ``LEFT/x.png`` with ``RIGHT/x.png``        ``x`` (the left file's stem)
``find_pairs``     one folder: ``x_left`` / ``x_right``,      ``x``
                   ``x_L`` / ``x_R``, ``left_x`` / ``right_x``
                   one folder: ``image_2/`` + ``image_3/``    the file's stem (KITTI)
                   (KITTI)
                   one folder of scene folders, each with     the scene folder's name
                   ``im0`` + ``im1`` (Middlebury)
``read_pair_list`` a text file: ``LEFT RIGHT`` per line       the left file's stem (made unique)
=================  =========================================  ===================================

Adding a layout is one function ``(...) -> list[ImagePair]`` that lists the files and ends with
:func:`check_pairs` (at least one pair, unique names). :func:`ltnet.predict.predict_pairs` takes
the list of any layout.

Shape letters: H x W image size.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._types import PathLike
from ..data.formats import read_image

__all__ = [
    "IMAGE_SUFFIXES",
    "ImagePair",
    "UnpairedImageWarning",
    "read_pair",
    "pair_folders",
    "find_pairs",
    "read_pair_list",
    "check_pairs",
]


# Image files considered in folders (what cv2.imread decodes), compared in lower case.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")
# An unpaired-image warning names this many images, and counts the rest.
UNPAIRED_NAMED = 5


class UnpairedImageWarning(UserWarning):
    """An image of a folder of pairs has no partner and is skipped (the warning names it)."""


def _warn_unpaired(fn: str, where: str, unpaired: list[str]) -> None:
    """One UnpairedImageWarning naming the first UNPAIRED_NAMED of ``unpaired``, at the caller's caller."""
    if not unpaired:
        return
    named = ", ".join(unpaired[:UNPAIRED_NAMED])
    if len(unpaired) > UNPAIRED_NAMED:
        named += f" and {len(unpaired) - UNPAIRED_NAMED} more"
    count = f"{len(unpaired)} image{'s' * (len(unpaired) != 1)}"
    warnings.warn(f"{fn}: {count} in {where} without a partner, skipped: {named}", UnpairedImageWarning, stacklevel=3)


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

    Images (suffixes :data:`IMAGE_SUFFIXES`, any case) of either folder without a same-named
    file in the other are left out, with an :class:`UnpairedImageWarning` naming them;
    sub-folders are not searched.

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
    pairs, unpaired = [], []
    names = {path.name for path in _images(left_dir)}
    for left in _images(left_dir):
        right = right_dir / left.name
        if right.is_file():
            pairs.append(ImagePair(left.stem, left, right))
        else:
            unpaired.append(f"{left} (no {right})")
    unpaired += [f"{right} (no {left_dir / right.name})" for right in _images(right_dir) if right.name not in names]
    if not pairs:
        raise ValueError(f"{fn}: no same-named images in {left_dir} and {right_dir}")
    _warn_unpaired(fn, f"{left_dir} and {right_dir}", unpaired)
    return check_pairs(pairs, str(left_dir))


# One-folder naming schemes of find_pairs: (left marker, right marker, where the marker sits).
NAME_SCHEMES = (("_left", "_right", "suffix"), ("_l", "_r", "suffix"), ("left_", "right_", "prefix"))
KITTI_FOLDERS = ("image_2", "image_3")
MIDDLEBURY_VIEWS = ("im0", "im1")


def _images(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def _named_pairs(folder: Path) -> dict[str, list[ImagePair]]:
    """The pairs of each naming scheme that matches at least one file pair of ``folder``."""
    images = _images(folder)
    by_stem = {p.stem.lower(): p for p in images}
    found: dict[str, list[ImagePair]] = {}
    for left_mark, right_mark, where in NAME_SCHEMES:
        pairs = []
        for path in images:
            stem = path.stem.lower()
            if where == "suffix" and stem.endswith(left_mark) and len(stem) > len(left_mark):
                name, partner = path.stem[: -len(left_mark)], stem[: -len(left_mark)] + right_mark
            elif where == "prefix" and stem.startswith(left_mark) and len(stem) > len(left_mark):
                name, partner = path.stem[len(left_mark) :], right_mark + stem[len(left_mark) :]
            else:
                continue
            if partner in by_stem:
                pairs.append(ImagePair(name, path, by_stem[partner]))
        if pairs:
            label = f"x{left_mark}/x{right_mark}" if where == "suffix" else f"{left_mark}x/{right_mark}x"
            found[f"files named {label}"] = pairs
    return found


def _middlebury_pairs(folder: Path) -> list[ImagePair]:
    pairs = []
    for scene in sorted(p for p in folder.iterdir() if p.is_dir()):
        views = {p.stem.lower(): p for p in _images(scene)}
        if all(view in views for view in MIDDLEBURY_VIEWS):
            pairs.append(ImagePair(scene.name, views[MIDDLEBURY_VIEWS[0]], views[MIDDLEBURY_VIEWS[1]]))
    return pairs


def _one_view_scenes(folder: Path) -> list[str]:
    """The scene folders of ``folder`` with one of Middlebury's two views: ``name/im0.png (no im1)``."""
    scenes = []
    for scene in sorted(p for p in folder.iterdir() if p.is_dir()):
        views = {p.stem.lower(): p for p in _images(scene)}
        present = [view for view in MIDDLEBURY_VIEWS if view in views]
        if len(present) == 1:
            missing = next(view for view in MIDDLEBURY_VIEWS if view not in views)
            scenes.append(f"{scene.name}/{views[present[0]].name} (no {missing})")
    return scenes


def find_pairs(folder: PathLike) -> list[ImagePair]:
    """The pairs of one folder, found by their names (the layouts of :mod:`ltnet.io.pairs`).

    Looks for KITTI's ``image_2/`` and ``image_3/`` sub-folders, Middlebury scene folders (each
    with ``im0`` and ``im1``), and files named ``x_left`` / ``x_right``, ``x_L`` / ``x_R`` or
    ``left_x`` / ``right_x`` (any case, any image suffix). Exactly one layout must match. The
    images it leaves out (no partner, or no name of the layout; Middlebury scenes with one view)
    are named in an :class:`UnpairedImageWarning`.

    Raises:
        NotADirectoryError: ``folder`` does not exist or is a file.
        ValueError: no layout matches, or several do (the message names them).
    """
    fn = "find_pairs"
    folder = _folder(fn, "folder", folder)
    layouts: dict[str, list[ImagePair]] = {}
    kitti = [folder / name for name in KITTI_FOLDERS]
    if all(path.is_dir() for path in kitti):
        layouts["KITTI image_2/image_3"] = pair_folders(*kitti)
    middlebury = _middlebury_pairs(folder)
    if middlebury:
        layouts["Middlebury scene folders (im0/im1)"] = middlebury
    layouts.update(_named_pairs(folder))
    if not layouts:
        raise ValueError(
            f"{fn}: no stereo pairs found in {folder}: expected files named x_left/x_right, x_L/x_R or "
            "left_x/right_x, KITTI's image_2/ and image_3/, or Middlebury scene folders with im0 and im1 "
            "(or give two folders LEFT_DIR RIGHT_DIR, or --pairs LIST)"
        )
    if len(layouts) > 1:
        counts = "; ".join(f"{name}: {len(pairs)} pairs" for name, pairs in layouts.items())
        raise ValueError(f"{fn}: {folder} matches several layouts ({counts}); give the pairs with --pairs LIST")
    ((layout, pairs),) = layouts.items()
    if layout.startswith("files named"):  # every other image of the folder
        paired = {path for pair in pairs for path in (pair.left, pair.right)}
        _warn_unpaired(fn, str(folder), [path.name for path in _images(folder) if path not in paired])
    elif layout.startswith("Middlebury"):  # the scene folders with one view
        _warn_unpaired(fn, str(folder), _one_view_scenes(folder))
    return check_pairs(pairs, str(folder))


def read_pair_list(path: PathLike) -> list[ImagePair]:
    """The pairs of a text file: one ``LEFT RIGHT`` pair of image paths per line, relative to the
    file's folder unless absolute; blank lines and lines starting with ``#`` are skipped. Pairs
    are named after the left file's stem, with the parent folder's name prefixed where two stems
    would clash.

    Raises:
        FileNotFoundError: the list or an image it names does not exist (line number given).
        ValueError: a line does not hold two paths, or the list holds no pair.
    """
    fn = "read_pair_list"
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{fn}: no such file: {path}")
    try:
        lines = path.read_text().splitlines()
    except UnicodeDecodeError as error:
        raise ValueError(f"{fn}: {path} is not a text file of image paths ({error.reason})") from None
    entries = []
    for number, line in enumerate(lines, start=1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        fields = text.split()
        if len(fields) != 2:
            raise ValueError(f"{fn}: {path}:{number}: expected 'LEFT RIGHT' (two paths), got {len(fields)} fields")
        files = [Path(f) if Path(f).is_absolute() else path.parent / f for f in fields]
        for file in files:
            if not file.is_file():
                raise FileNotFoundError(f"{fn}: {path}:{number}: no such image: {file}")
        entries.append(files)
    stems = [left.stem for left, _ in entries]
    pairs = [
        ImagePair(left.stem if stems.count(left.stem) == 1 else f"{left.parent.name}_{left.stem}", left, right)
        for left, right in entries
    ]
    return check_pairs(pairs, str(path))
