"""Stereo datasets in the layouts their authors publish, as ``torch.utils.data.Dataset`` objects.

Every dataset yields the sample dict described in :mod:`ltnet.data` (``left``, ``right``, ``disp``,
``valid``, ``name`` and, where the data has them, ``disp_right``/``valid_right``, ``nocc``,
``water``), images in [0, 1] until a transform normalises them. The file list is built once in
the constructor (a missing folder fails there, naming it); the files themselves are read in
``__getitem__``, where a missing or corrupt file raises an error naming it.

Shape letters: H x W image size.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from .._types import PathLike
from .formats import (
    DataFormatError,
    read_disparity,
    read_eth3d_disparity,
    read_image,
    read_kitti_disparity,
    read_mask_png,
    read_middlebury_disparity,
    read_pfm,
    read_spring_disparity,
    read_usvinland_disparity,
)

__all__ = [
    "StereoPair",
    "StereoDataset",
    "SceneFlow",
    "USVInland",
    "Spring",
    "KITTI",
    "Middlebury2014",
    "ETH3D",
    "ListFileDataset",
    "make_sample",
    "make_usvinland_folds",
    "write_usvinland_split_files",
    "water_mask_from_segmentation",
    "DATASETS",
    "build_dataset",
]

Transform = Callable[[dict[str, Any]], dict[str, Any]]
DispReader = Callable[[Path], tuple[np.ndarray, np.ndarray]]

# Middlebury/ETH3D mask0nocc.png: 255 = visible in both views, 128 = occluded, 0 = unknown.
NOCC_MASK_VALUE = 255


@dataclass(frozen=True)
class StereoPair:
    """Where one sample's files are.

    Attributes:
        left, right: the image files.
        name: the sample's id (the left image's path relative to the dataset root, no suffix).
        disp: the left-view disparity file, or None (no ground truth).
        disp_right: the right-view disparity file, or None.
        extra: other per-sample files by sample key (e.g. ``{"nocc": .../mask0nocc.png}``).
    """

    left: Path
    right: Path
    name: str
    disp: Path | None = None
    disp_right: Path | None = None
    extra: dict[str, Path] = field(default_factory=dict)


def _chw(image: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1)))


def _map(array: np.ndarray, dtype: torch.dtype) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(array)).to(dtype).unsqueeze(0)


def make_sample(
    left: np.ndarray,
    right: np.ndarray,
    name: str,
    disp: np.ndarray | None = None,
    valid: np.ndarray | None = None,
    disp_right: np.ndarray | None = None,
    valid_right: np.ndarray | None = None,
    masks: dict[str, np.ndarray] | None = None,
    source: str = "make_sample",
) -> dict[str, Any]:
    """Build the sample dict from numpy arrays, checking that every map has the image's size.

    Args:
        left, right: (H, W, 3) float32 RGB in [0, 1].
        name: the sample's id.
        disp, valid: optional (H, W) left-view disparity (pixels) and validity; invalid pixels
            of ``disp`` are set to 0. ``valid`` defaults to all True (dense ground truth).
        disp_right, valid_right: the same for the right view.
        masks: other (H, W) boolean maps by key (``nocc``, ``water``...).
        source: named in error messages (the files the arrays came from).

    Returns:
        The sample dict: ``left``/``right`` (3, H, W) float32, ``disp`` (1, H, W) float32,
        ``valid`` (1, H, W) bool, ..., ``name`` str.
    """
    if left.ndim != 3 or left.shape[2] != 3:
        raise DataFormatError(f"{source}: left image must be (H, W, 3), got {left.shape}")
    if right.shape != left.shape:
        raise DataFormatError(f"{source}: right image is {right.shape[:2]}, left image is {left.shape[:2]}")
    size = left.shape[:2]
    sample: dict[str, Any] = {"left": _chw(left), "right": _chw(right)}

    def check(key: str, array: np.ndarray) -> None:
        if array.shape != size:
            raise DataFormatError(f"{source}: {key} is {array.shape}, expected the image size {size}")

    for key, d, v in (("disp", disp, valid), ("disp_right", disp_right, valid_right)):
        if d is None:
            continue
        check(key, d)
        v = np.ones(size, dtype=bool) if v is None else np.asarray(v, dtype=bool)
        check(key.replace("disp", "valid"), v)
        sample[key] = _map(np.where(v, d, 0).astype(np.float32), torch.float32)
        sample[key.replace("disp", "valid")] = _map(v, torch.bool)
    for key, mask in (masks or {}).items():
        check(key, mask)
        sample[key] = _map(np.asarray(mask, dtype=bool), torch.bool)
    sample["name"] = name
    return sample


class StereoDataset(Dataset):
    """A list of :class:`StereoPair` read with one disparity reader.

    Subclasses build the list; this class reads the files and applies the transform.

    Args:
        pairs: the samples.
        disp_reader: ``path -> (disp, valid)`` for the disparity files.
        transform: applied to each sample dict (see :mod:`ltnet.data.transforms`). Default: none.
        mask_readers: ``key -> (path -> (H, W) bool)`` for the files in ``StereoPair.extra``.
    """

    def __init__(
        self,
        pairs: Sequence[StereoPair],
        disp_reader: DispReader = read_disparity,
        transform: Transform | None = None,
        mask_readers: dict[str, Callable[[Path], np.ndarray]] | None = None,
    ) -> None:
        self.pairs = list(pairs)
        self.disp_reader = disp_reader
        self.transform = transform
        self.mask_readers = dict(mask_readers or {})

    def __len__(self) -> int:
        return len(self.pairs)

    def read(self, index: int) -> dict[str, Any]:
        """The sample before the transform (images in [0, 1])."""
        pair = self.pairs[index]
        left, right = read_image(pair.left), read_image(pair.right)
        disp = valid = disp_right = valid_right = None
        if pair.disp is not None:
            disp, valid = self.disp_reader(pair.disp)
        if pair.disp_right is not None:
            disp_right, valid_right = self.disp_reader(pair.disp_right)
        masks = {}
        for key, path in pair.extra.items():
            if key not in self.mask_readers:
                raise KeyError(f"{type(self).__name__}: no reader for the extra file kind {key!r}")
            masks[key] = self._fit(self.mask_readers[key](path), left.shape[:2], key, path)
        return make_sample(
            left,
            right,
            pair.name,
            disp,
            valid,
            disp_right,
            valid_right,
            masks,
            source=f"{type(self).__name__}[{index}] ({pair.left})",
        )

    def _fit(self, mask: np.ndarray, size: tuple[int, int], key: str, path: Path) -> np.ndarray:
        return mask  # subclasses may resize (USVInland segmentation)

    def __getitem__(self, index: int) -> dict[str, Any]:
        if not -len(self) <= index < len(self):
            raise IndexError(f"{type(self).__name__}: index {index} out of range for {len(self)} samples")
        sample = self.read(index % len(self))
        return self.transform(sample) if self.transform is not None else sample

    def __repr__(self) -> str:
        return f"{type(self).__name__}({len(self)} samples)"


def _require_dir(cls: str, path: Path, what: str) -> Path:
    if not path.is_dir():
        raise FileNotFoundError(f"{cls}: {what} not found: {path}")
    return path


def _name(path: Path, root: Path) -> str:
    try:
        rel = path.relative_to(root)
    except ValueError:
        rel = path
    return rel.with_suffix("").as_posix()


def _nocc_reader(path: Path) -> np.ndarray:
    return read_mask_png(path) == NOCC_MASK_VALUE


# -------------------------------------------------------------------------------------- SceneFlow

_SCENEFLOW_SUBSETS = ("flyingthings3d", "driving", "monkaa")
# Folder names the subsets are unpacked into (the published LTNet layout uses the first).
_SCENEFLOW_DIRS = {
    "flyingthings3d": ("FlyingThings3D", "flyingthings3d", "FlyingThings"),
    "driving": ("Driving", "driving"),
    "monkaa": ("Monkaa", "monkaa"),
}
_IMAGE_SUFFIXES = (".png", ".webp", ".jpg")


def _sceneflow_subset(first_component: str) -> str:
    if first_component in ("TRAIN", "TEST"):
        return "flyingthings3d"
    if first_component.endswith("_focallength"):
        return "driving"
    return "monkaa"


class SceneFlow(StereoDataset):
    """SceneFlow (FlyingThings3D, Driving, Monkaa) as Freiburg publishes it: PNG frames, PFM disparity.

    Assumed layout (the archives' own folders; each subset may sit in its own folder under
    ``root`` named ``FlyingThings3D``/``Driving``/``Monkaa``, or ``root`` itself may hold one or
    several subsets' merged ``frames_*`` and ``disparity`` folders)::

        frames_finalpass/TRAIN/A/0000/left/0006.png              FlyingThings3D (TRAIN, TEST)
        frames_finalpass/15mm_focallength/scene_forwards/fast/left/0001.png   Driving
        frames_finalpass/a_rain_of_stones_x2/left/0000.png       Monkaa
        disparity/<the same path>.pfm                            (left and right views)

    ``frames_cleanpass`` replaces ``frames_finalpass`` for the clean pass; ``.webp`` frames (the
    WebP release) are read too. Driving and Monkaa have no test split: they belong to "train".

    Args:
        root: the folder described above.
        subset: "all", one of "flyingthings3d", "driving", "monkaa", or a list of them.
        split: "train" or "test" (FlyingThings3D's TRAIN / TEST). Default: "train".
        render_pass: "finalpass" (the paper's setting) or "cleanpass".
        right_disparity: also read the published right-view disparity as ``disp_right`` (by
            default the training transform derives it from the left one, as the paper does).
        transform: applied to each sample.
    """

    def __init__(
        self,
        root: PathLike,
        subset: str | Sequence[str] = "all",
        split: str = "train",
        render_pass: str = "finalpass",
        right_disparity: bool = False,
        transform: Transform | None = None,
    ) -> None:
        root = _require_dir("SceneFlow", Path(root), "root folder")
        if subset == "all":
            subsets = set(_SCENEFLOW_SUBSETS)
        else:
            subsets = {subset} if isinstance(subset, str) else set(subset)
        unknown = subsets - set(_SCENEFLOW_SUBSETS)
        if unknown:
            raise ValueError(f"SceneFlow: subset must be 'all' or in {_SCENEFLOW_SUBSETS}, got {sorted(unknown)}")
        if split not in ("train", "test"):
            raise ValueError(f"SceneFlow: split must be 'train' or 'test', got {split!r}")
        if render_pass not in ("finalpass", "cleanpass"):
            raise ValueError(f"SceneFlow: render_pass must be 'finalpass' or 'cleanpass', got {render_pass!r}")
        frames = f"frames_{render_pass}"
        candidates = [root] + [root / d for names in _SCENEFLOW_DIRS.values() for d in names]
        bases = [c for c in dict.fromkeys(candidates) if (c / frames).is_dir()]
        if not bases:
            raise FileNotFoundError(
                f"SceneFlow: no {frames} folder in {root} or its FlyingThings3D/Driving/Monkaa "
                "subfolders (see the SceneFlow docstring for the layout)"
            )
        pairs = []
        for base in bases:
            for left in sorted(p for p in (base / frames).rglob("*") if p.suffix in _IMAGE_SUFFIXES):
                rel = left.relative_to(base / frames)
                if len(rel.parts) < 2 or rel.parts[-2] != "left":
                    continue
                kind = _sceneflow_subset(rel.parts[0])
                if kind not in subsets:
                    continue
                in_test = kind == "flyingthings3d" and rel.parts[0] == "TEST"
                if in_test != (split == "test"):
                    continue
                right_rel = rel.parent.parent / "right" / rel.name
                disp = base / "disparity" / rel.with_suffix(".pfm")
                pairs.append(
                    StereoPair(
                        left=left,
                        right=base / frames / right_rel,
                        name=_name(left, root),
                        disp=disp,
                        disp_right=(base / "disparity" / right_rel.with_suffix(".pfm")) if right_disparity else None,
                    )
                )
        if not pairs:
            raise FileNotFoundError(
                f"SceneFlow: no {split} frames of {sorted(subsets)} under {[str(b / frames) for b in bases]}"
            )
        super().__init__(pairs, _read_sceneflow_disparity, transform)


def _read_sceneflow_disparity(path: Path) -> tuple[np.ndarray, np.ndarray]:
    disp = read_pfm(path)
    if disp.ndim != 2:
        raise DataFormatError(f"SceneFlow: {path}: expected a grey 'Pf' PFM disparity")
    # SceneFlow disparities are positive; a few renders hold negative or non-finite values.
    valid = np.isfinite(disp) & (disp >= 0)
    return np.where(valid, disp, np.float32(0)), valid


# -------------------------------------------------------------------------------------- USVInland

_USV_IMAGES = "Low_Res_640_320"
_USV_DIRS = ("Left_Img_Rectified", "Right_Img_Rectified", "Disp_Map")
_USV_SEGMENTATION = "Segmentation"
_USV_SEG_DIR = "Left_Img_Rectified_Seg_gt"
USVINLAND_FOLDS = 5


def water_mask_from_segmentation(segmentation: np.ndarray) -> np.ndarray:
    """Water pixels of a USVInland segmentation PNG.

    Follows the published LTNet reader: in the RGB segmentation image, water is where the red
    channel is 0.

    Args:
        segmentation: (H, W, 3) RGB, any numeric dtype (or (H, W) grey, read as R = G = B).

    Returns:
        (H, W) bool.
    """
    red = segmentation if segmentation.ndim == 2 else segmentation[..., 0]
    return red == 0


def _read_usvinland_water(path: Path) -> np.ndarray:
    return water_mask_from_segmentation(read_image(path))


class USVInland(StereoDataset):
    """USVInland stereo matching (180 rectified pairs, 640 x 320, sparse LiDAR disparity).

    Assumed layout (the dataset's ``Stereo Matching`` archive, as the published LTNet reads it)::

        Stereo Matching/Low_Res_640_320/Left_Img_Rectified/H05_1_0000000600.jpg
        Stereo Matching/Low_Res_640_320/Right_Img_Rectified/H05_1_0000000600.jpg
        Stereo Matching/Low_Res_640_320/Disp_Map/H05_1_0000000600.png     (8-bit, / 255 * 50)
        Stereo Matching/Segmentation/Left_Img_Rectified_Seg_gt/H05_1_0000000600.png

    Splits: the published 5-fold files ``usvinland_train_<k>.txt`` / ``usvinland_val_<k>.txt``
    (and the 8:2 split ``usvinland_train.txt`` / ``usvinland_val.txt``), lines
    ``Left_Img_Rectified/x.jpg Right_Img_Rectified/x.jpg Disp_Map/x.png`` relative to
    ``Low_Res_640_320``. :func:`write_usvinland_split_files` writes such files.

    Args:
        root: the ``Stereo Matching`` folder or its ``Low_Res_640_320`` folder.
        split: "all" (every pair, no split file), "train" or "val".
        fold: 1..5 for the k-fold files, None for the 8:2 split. Ignored for split="all".
        split_dir: where the split files are. Default: the ``Low_Res_640_320`` folder.
        water: add ``water`` ((1, H, W) bool) from the left segmentation PNG (a missing PNG is an
            error). Segmentations of another size are resized (nearest) to the image.
        transform: applied to each sample.
    """

    def __init__(
        self,
        root: PathLike,
        split: str = "all",
        fold: int | None = None,
        split_dir: PathLike | None = None,
        water: bool = True,
        transform: Transform | None = None,
    ) -> None:
        root = _require_dir("USVInland", Path(root), "root folder")
        images = root / _USV_IMAGES if (root / _USV_IMAGES).is_dir() else root
        for sub in _USV_DIRS:
            _require_dir("USVInland", images / sub, f"folder {sub}")
        if split not in ("all", "train", "val"):
            raise ValueError(f"USVInland: split must be 'all', 'train' or 'val', got {split!r}")
        if fold is not None and not 1 <= fold <= USVINLAND_FOLDS:
            raise ValueError(f"USVInland: fold must be None or 1..{USVINLAND_FOLDS}, got {fold}")
        if split == "all":
            lefts = sorted(p for p in (images / _USV_DIRS[0]).iterdir() if p.suffix.lower() in (".jpg", ".png"))
            lines = [
                (f"{_USV_DIRS[0]}/{p.name}", f"{_USV_DIRS[1]}/{p.name}", f"{_USV_DIRS[2]}/{p.stem}.png") for p in lefts
            ]
        else:
            split_file = Path(split_dir or images) / (
                f"usvinland_{split}.txt" if fold is None else f"usvinland_{split}_{fold}.txt"
            )
            lines = _read_list_file(split_file, "USVInland")
        seg_root = images.parent / _USV_SEGMENTATION / _USV_SEG_DIR
        pairs = []
        for entry in lines:
            left = images / entry[0]
            extra = {"water": seg_root / f"{left.stem}.png"} if water else {}
            pairs.append(
                StereoPair(
                    left=left,
                    right=images / entry[1],
                    name=_name(left, images),
                    disp=images / entry[2] if len(entry) > 2 else None,
                    extra=extra,
                )
            )
        super().__init__(pairs, read_usvinland_disparity, transform, {"water": _read_usvinland_water})

    def _fit(self, mask: np.ndarray, size: tuple[int, int], key: str, path: Path) -> np.ndarray:
        if mask.shape == size:
            return mask
        resized = cv2.resize(mask.astype(np.uint8), (size[1], size[0]), interpolation=cv2.INTER_NEAREST)
        return resized.astype(bool)


def make_usvinland_folds(names: Sequence[str], k: int = USVINLAND_FOLDS, seed: int = 0) -> list[list[str]]:
    """Split names into k disjoint random folds of equal size (the paper's 5-fold protocol).

    Args:
        names: the sample names (e.g. the 180 frame names).
        k: the number of folds (>= 2, <= len(names)).
        seed: the permutation's seed.

    Returns:
        k lists of names; fold i is the validation set of round i. When len(names) is not a
        multiple of k the remainder goes to the first folds.
    """
    if not 2 <= k <= len(names):
        raise ValueError(f"make_usvinland_folds: k must be in [2, {len(names)}], got {k}")
    order = np.random.default_rng(seed).permutation(len(names))
    return [[names[i] for i in sorted(chunk)] for chunk in np.array_split(order, k)]


def write_usvinland_split_files(
    root: PathLike, out_dir: PathLike, k: int = USVINLAND_FOLDS, seed: int = 0
) -> list[Path]:
    """Write ``usvinland_{train,val}_{1..k}.txt`` for the pairs under ``root`` (see :class:`USVInland`).

    Returns:
        The written files, train and val per fold.
    """
    every = USVInland(root, split="all", water=False)
    lines = {
        p.name: f"{_USV_DIRS[0]}/{p.left.name} {_USV_DIRS[1]}/{p.right.name} {_USV_DIRS[2]}/{p.left.stem}.png"
        for p in every.pairs
    }
    names = sorted(lines)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for i, val in enumerate(make_usvinland_folds(names, k, seed), start=1):
        held = set(val)
        for split, chosen in (("train", [n for n in names if n not in held]), ("val", val)):
            path = out_dir / f"usvinland_{split}_{i}.txt"
            path.write_text("".join(lines[n] + "\n" for n in chosen))
            written.append(path)
    return written


# ----------------------------------------------------------------------------------------- Spring


class Spring(StereoDataset):
    """Spring (rendered scenes of the open movie "Spring", 1920 x 1080).

    Assumed layout (the published archives)::

        train/0001/frame_left/frame_left_0001.png
        train/0001/frame_right/frame_right_0001.png
        train/0001/disp1_left/disp1_left_0001.dsp5       (HDF5 'disparity', 2x resolution, NaN invalid)
        train/0001/disp1_right/disp1_right_0001.dsp5
        test/0003/frame_left/frame_left_0001.png          (no ground truth)

    The ground truth is read at image resolution (every second value, see
    :func:`~ltnet.data.formats.read_spring_disparity`).

    Args:
        root: the folder holding ``train`` and/or ``test``.
        split: "train" or "test".
        scenes: only these scene folders (e.g. ``["0001", "0002"]``). Default: all.
        right_disparity: also read ``disp1_right`` as ``disp_right``.
        transform: applied to each sample.
    """

    def __init__(
        self,
        root: PathLike,
        split: str = "train",
        scenes: Iterable[str] | None = None,
        right_disparity: bool = False,
        transform: Transform | None = None,
    ) -> None:
        if split not in ("train", "test"):
            raise ValueError(f"Spring: split must be 'train' or 'test', got {split!r}")
        root = Path(root)
        base = _require_dir("Spring", root / split, f"{split} folder")
        wanted = None if scenes is None else set(scenes)
        pairs = []
        for scene in sorted(p for p in base.iterdir() if p.is_dir()):
            if wanted is not None and scene.name not in wanted:
                continue
            for left in sorted((scene / "frame_left").glob("frame_left_*.png")):
                frame = left.stem.removeprefix("frame_left_")
                has_gt = split == "train"
                pairs.append(
                    StereoPair(
                        left=left,
                        right=scene / "frame_right" / f"frame_right_{frame}.png",
                        name=_name(left, root),
                        disp=scene / "disp1_left" / f"disp1_left_{frame}.dsp5" if has_gt else None,
                        disp_right=scene / "disp1_right" / f"disp1_right_{frame}.dsp5"
                        if has_gt and right_disparity
                        else None,
                    )
                )
        if not pairs:
            raise FileNotFoundError(f"Spring: no frame_left/frame_left_*.png under {base}")
        super().__init__(pairs, read_spring_disparity, transform)


# ------------------------------------------------------------------------------------------ KITTI

_KITTI_LAYOUT = {
    # year: (left, right, disparity with occluded pixels, non-occluded only)
    2012: ("colored_0", "colored_1", "disp_occ", "disp_noc"),
    2015: ("image_2", "image_3", "disp_occ_0", "disp_noc_0"),
}


class KITTI(StereoDataset):
    """KITTI stereo 2012 / 2015 (uint16 PNG disparity / 256, 0 = no ground truth).

    Assumed layout (``data_stereo_flow`` for 2012, ``data_scene_flow`` for 2015)::

        training/colored_0/000000_10.png   training/image_2/000000_10.png     left
        training/colored_1/000000_10.png   training/image_3/000000_10.png     right
        training/disp_occ/000000_10.png    training/disp_occ_0/000000_10.png  all pixels
        training/disp_noc/000000_10.png    training/disp_noc_0/000000_10.png  non-occluded
        testing/...                        (images only)

    Only the ``_10`` frames have ground truth; those are the samples.

    Args:
        root: the folder holding ``training`` / ``testing``.
        year: 2012 or 2015.
        split: "training" or "testing".
        occluded: ground truth from ``disp_occ`` (all pixels, the benchmark's "all") rather than
            ``disp_noc``.
        nocc: add ``nocc`` = where ``disp_noc`` has ground truth (training only).
        transform: applied to each sample.
    """

    def __init__(
        self,
        root: PathLike,
        year: int = 2015,
        split: str = "training",
        occluded: bool = True,
        nocc: bool = False,
        transform: Transform | None = None,
    ) -> None:
        if year not in _KITTI_LAYOUT:
            raise ValueError(f"KITTI: year must be 2012 or 2015, got {year!r}")
        if split not in ("training", "testing"):
            raise ValueError(f"KITTI: split must be 'training' or 'testing', got {split!r}")
        left_dir, right_dir, occ_dir, noc_dir = _KITTI_LAYOUT[year]
        root = Path(root)
        base = _require_dir("KITTI", root / split, f"{split} folder")
        lefts = sorted(_require_dir("KITTI", base / left_dir, f"folder {left_dir}").glob("*_10.png"))
        if not lefts:
            raise FileNotFoundError(f"KITTI: no *_10.png images in {base / left_dir}")
        has_gt = split == "training"
        pairs = [
            StereoPair(
                left=left,
                right=base / right_dir / left.name,
                name=_name(left, root),
                disp=base / (occ_dir if occluded else noc_dir) / left.name if has_gt else None,
                extra={"nocc": base / noc_dir / left.name} if has_gt and nocc else {},
            )
            for left in lefts
        ]
        super().__init__(pairs, read_kitti_disparity, transform, {"nocc": lambda p: read_kitti_disparity(p)[1]})


# ----------------------------------------------------------------------------- Middlebury, ETH3D


class Middlebury2014(StereoDataset):
    """Middlebury 2014 (MiddEval3 layout, or the full dataset's scene folders).

    Assumed layout::

        MiddEval3/trainingQ/Motorcycle/im0.png, im1.png, disp0GT.pfm, disp1GT.pfm,
                                       mask0nocc.png, calib.txt      (also trainingH/F, testQ/H/F)
        <full 2014 dataset>/Motorcycle-perfect/im0.png, im1.png, disp0.pfm, disp1.pfm, calib.txt

    Disparities are PFM with inf = unknown; ``mask0nocc.png`` is 255 where the pixel is visible in
    both views (-> ``nocc``).

    Args:
        root: the MiddEval3 folder (then ``split`` picks ``trainingQ``...), or a folder of scene
            folders.
        split: the resolution/split folder ("trainingQ", "trainingH", "trainingF", "testQ"...).
            Used only when ``root/split`` exists.
        right_image: the right image's file name ("im1.png"; the full dataset also has
            "im1E.png", "im1L.png" under other exposure / lighting).
        right_disparity: also read ``disp1GT.pfm``/``disp1.pfm`` as ``disp_right``.
        nocc: add ``nocc`` from ``mask0nocc.png`` where the scene has one.
        transform: applied to each sample.
    """

    def __init__(
        self,
        root: PathLike,
        split: str = "trainingQ",
        right_image: str = "im1.png",
        right_disparity: bool = False,
        nocc: bool = True,
        transform: Transform | None = None,
    ) -> None:
        root = _require_dir("Middlebury2014", Path(root), "root folder")
        base = root / split if (root / split).is_dir() else root
        scenes = sorted(p for p in base.iterdir() if (p / "im0.png").is_file())
        if not scenes:
            raise FileNotFoundError(f"Middlebury2014: no scene folders with im0.png in {base}")
        pairs = []
        for scene in scenes:
            disp = next((scene / n for n in ("disp0GT.pfm", "disp0.pfm") if (scene / n).is_file()), None)
            disp1 = next((scene / n for n in ("disp1GT.pfm", "disp1.pfm") if (scene / n).is_file()), None)
            if right_disparity and disp is not None and disp1 is None:
                raise FileNotFoundError(
                    f"Middlebury2014: right_disparity=True but {scene} has no disp1GT.pfm / disp1.pfm"
                )
            mask = scene / "mask0nocc.png"
            pairs.append(
                StereoPair(
                    left=scene / "im0.png",
                    right=scene / right_image,
                    name=_name(scene / "im0.png", root),
                    disp=disp,
                    disp_right=disp1 if right_disparity else None,
                    extra={"nocc": mask} if nocc and disp is not None and mask.is_file() else {},
                )
            )
        super().__init__(pairs, read_middlebury_disparity, transform, {"nocc": _nocc_reader})

    def calib(self, index: int) -> dict[str, Any]:
        """The scene's ``calib.txt`` (see :func:`~ltnet.data.formats.read_middlebury_calib`)."""
        # Imported here: ltnet.io (prediction I/O) sits above ltnet.data and imports it.
        from .formats import read_middlebury_calib

        return read_middlebury_calib(self.pairs[index].left.parent / "calib.txt")


class ETH3D(StereoDataset):
    """ETH3D two-view stereo (grey images, PFM ground truth with inf = unknown).

    Assumed layout (the published archives unpacked side by side)::

        two_view_training/delivery_area_1l/im0.png, im1.png, calib.txt
        two_view_training_gt/delivery_area_1l/disp0GT.pfm, mask0nocc.png
        two_view_test/<scene>/im0.png, im1.png                      (no ground truth)

    The ground-truth files may also sit in the scene folder itself.

    Args:
        root: the folder holding ``two_view_training`` (and ``_gt``, ``two_view_test``).
        split: "training" or "test".
        nocc: add ``nocc`` from ``mask0nocc.png`` (255 = visible in both views).
        transform: applied to each sample.
    """

    def __init__(
        self,
        root: PathLike,
        split: str = "training",
        nocc: bool = True,
        transform: Transform | None = None,
    ) -> None:
        if split not in ("training", "test"):
            raise ValueError(f"ETH3D: split must be 'training' or 'test', got {split!r}")
        root = Path(root)
        base = _require_dir("ETH3D", root / f"two_view_{split}", f"two_view_{split} folder")
        gt_base = root / f"two_view_{split}_gt"
        scenes = sorted(p for p in base.iterdir() if (p / "im0.png").is_file())
        if not scenes:
            raise FileNotFoundError(f"ETH3D: no scene folders with im0.png in {base}")
        pairs = []
        for scene in scenes:
            gt = gt_base / scene.name if (gt_base / scene.name).is_dir() else scene
            has_gt = split == "training"
            pairs.append(
                StereoPair(
                    left=scene / "im0.png",
                    right=scene / "im1.png",
                    name=_name(scene / "im0.png", root),
                    disp=gt / "disp0GT.pfm" if has_gt else None,
                    extra={"nocc": gt / "mask0nocc.png"} if has_gt and nocc else {},
                )
            )
        super().__init__(pairs, read_eth3d_disparity, transform, {"nocc": _nocc_reader})


# -------------------------------------------------------------------------------------- list file


def _read_list_file(path: Path, owner: str) -> list[list[str]]:
    """Lines 'left right [disparity]' (blank lines and '#' comments skipped)."""
    if not path.is_file():
        raise FileNotFoundError(f"{owner}: no such list file: {path}")
    entries = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split()
        if len(fields) not in (2, 3):
            raise DataFormatError(
                f"{owner}: {path}:{number}: expected 'left right [disparity]', got {len(fields)} fields"
            )
        if entries and len(fields) != len(entries[0]):
            raise DataFormatError(
                f"{owner}: {path}:{number}: {len(fields)} fields, but the first entry has "
                f"{len(entries[0])} (give a disparity on every line or on none)"
            )
        entries.append(fields)
    if not entries:
        raise DataFormatError(f"{owner}: list file {path} has no entries")
    return entries


class ListFileDataset(StereoDataset):
    """Pairs from a list file: one ``left right [disparity]`` per line, relative to ``root``.

    Paths may be absolute; they must not contain whitespace. Blank lines and lines starting with
    ``#`` are skipped. Disparity files are read by suffix (:func:`~ltnet.data.formats.read_disparity`):
    PFM (valid where finite), PNG (16-bit: / 256 as KITTI, 8-bit: raw pixels, 0 = invalid, or
    ``png_scale``), ``.dsp5``, ``.npy``. The published LTNet file lists (SceneFlow, KITTI, Spring)
    are such files.

    Args:
        root: the folder the paths are relative to.
        list_file: the list file.
        png_scale: pixels per PNG value (e.g. 50/255 for USVInland). Default: by bit depth.
        transform: applied to each sample.
    """

    def __init__(
        self,
        root: PathLike,
        list_file: PathLike,
        png_scale: float | None = None,
        transform: Transform | None = None,
    ) -> None:
        root = Path(root)
        entries = _read_list_file(Path(list_file), "ListFileDataset")
        pairs = [
            StereoPair(
                left=root / e[0],
                right=root / e[1],
                name=Path(e[0]).with_suffix("").as_posix(),
                disp=root / e[2] if len(e) == 3 else None,
            )
            for e in entries
        ]
        super().__init__(pairs, lambda p: read_disparity(p, png_scale), transform)


# ---------------------------------------------------------------------------------------- factory


def _synthetic(**kwargs: Any) -> Dataset:
    from .synthetic import SyntheticStereoDataset  # numpy-only module, no reason to load it early

    return SyntheticStereoDataset(**kwargs)


DATASETS: dict[str, Callable[..., Dataset]] = {
    "sceneflow": SceneFlow,
    "flyingthings3d": lambda **kw: SceneFlow(subset="flyingthings3d", **kw),
    "driving": lambda **kw: SceneFlow(subset="driving", **kw),
    "monkaa": lambda **kw: SceneFlow(subset="monkaa", **kw),
    "usvinland": USVInland,
    "spring": Spring,
    "kitti2012": lambda **kw: KITTI(year=2012, **kw),
    "kitti2015": lambda **kw: KITTI(year=2015, **kw),
    "middlebury2014": Middlebury2014,
    "eth3d": ETH3D,
    "list": ListFileDataset,
    "synthetic": _synthetic,
}


def build_dataset(name: str, **kwargs: Any) -> Dataset:
    """Build a dataset by name.

    Args:
        name: one of :data:`DATASETS` ("sceneflow", "flyingthings3d", "driving", "monkaa",
            "usvinland", "spring", "kitti2012", "kitti2015", "middlebury2014", "eth3d", "list",
            "synthetic"); case-insensitive, "-" and "_" ignored.
        **kwargs: the dataset's arguments (``root=...``, ``transform=...``...).

    Returns:
        The dataset.

    Example:
        >>> from ltnet.data import build_dataset, train_transform
        >>> ds = build_dataset("synthetic", length=4, transform=train_transform())
        >>> ds[0]["left"].shape
        torch.Size([3, 256, 512])
    """
    key = name.lower().replace("-", "").replace("_", "")
    if key not in DATASETS:
        raise ValueError(f"build_dataset: unknown dataset {name!r}; expected one of {sorted(DATASETS)}")
    return DATASETS[key](**kwargs)
