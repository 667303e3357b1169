"""The paper's two-stage offline distillation, and the teachers that make its labels.

Stage 1 trains the student on dense teacher disparities ("hard labels"), water removed; stage 2
fine-tunes the result on the ground truth at lr 1e-4 (the paper: 300 epochs at 1e-3 from the
SceneFlow model, then 50 epochs at 1e-4 from the best stage-1 model).

Teacher labels are files, one per training image, under a folder: ``<label_dir>/<sample
name>.pfm`` (``.npy`` and ``.png`` are read too; non-finite or, for PNG, 0 = no label). The
sample name is the dataset's ``name`` (for list files and USVInland the left image's path
relative to the root, without suffix), so labels from any teacher, CroCo-Stereo included, are
written under those names. :func:`generate_teacher_labels` writes them with

- a trained LTNet checkpoint (ours or published; any file :func:`ltnet.inference.load_model` reads),
- OpenCV's StereoSGBM with a left-right consistency check (no label where it fails), or
- a Python callable ``module:function`` taking ``(left, right)`` as (H, W, 3) float32 RGB in
  [0, 1] (and ``max_disp=`` if it has that parameter), returning the (H, W) left disparity in
  pixels, non-finite where it has none.

Water (the sample's ``water`` map, USVInland, or a mask folder) is removed from the labels when
they are written and again when they are read.
"""

from __future__ import annotations

import importlib
import inspect
import os
import sys
from collections.abc import Callable, Mapping
from pathlib import Path, PurePosixPath
from typing import Any

import numpy as np
import torch
from torch.utils.data import Dataset

from ltnet.model.constants import DEFAULT_MAX_DISP
from ltnet.sgbm import sgbm_disparity

from .config import DistillConfig, TrainConfig

__all__ = [
    "LABEL_SUFFIXES",
    "TeacherLabelDataset",
    "label_path",
    "find_label",
    "make_teacher",
    "generate_teacher_labels",
    "run_distillation",
]

# Label file kinds looked for, in this order; labels are written as PFM (inf = no label).
LABEL_SUFFIXES = (".pfm", ".npy", ".png")


def _safe_relative(name: str) -> PurePosixPath:
    """The sample name as a relative path inside the label folder (no root, no '..')."""
    parts = [p for p in PurePosixPath(str(name).replace("\\", "/")).parts if p not in ("", ".", "..", "/")]
    if not parts:
        raise ValueError(f"teacher labels: sample name {name!r} gives no file name")
    return PurePosixPath(*parts)


def label_path(label_dir: str | os.PathLike, name: str, suffix: str = ".pfm") -> Path:
    """Where the label of sample ``name`` is written: ``<label_dir>/<name><suffix>``."""
    relative = _safe_relative(name)
    return Path(label_dir) / relative.parent / (relative.name + suffix)


def find_label(label_dir: str | os.PathLike, name: str) -> Path:
    """The existing label file of sample ``name`` (``.pfm``, ``.npy`` or ``.png``).

    Raises:
        FileNotFoundError: none exists (the message gives the expected path).
    """
    for suffix in LABEL_SUFFIXES:
        path = label_path(label_dir, name, suffix)
        if path.is_file():
            return path
    raise FileNotFoundError(
        f"teacher labels: no label for sample {name!r}: expected {label_path(label_dir, name)} "
        f"(or {', '.join(LABEL_SUFFIXES[1:])}); make them with `ltnet teacher-labels`"
    )


def _read_water_mask(water_dir: str | os.PathLike, name: str, shape: tuple[int, int]) -> np.ndarray:
    from ltnet.data.formats import read_mask_png

    path = label_path(water_dir, name, ".png")
    mask = read_mask_png(path) > 0
    if mask.shape != shape:
        raise ValueError(f"teacher labels: water mask {path} is {mask.shape}, the image is {shape}")
    return mask


def _sample_names(dataset: Dataset) -> list[str] | None:
    """Names of a dataset's samples without reading them, where the dataset knows them."""
    if hasattr(dataset, "pairs"):
        return [p.name for p in dataset.pairs]
    if isinstance(dataset, torch.utils.data.Subset):
        names = _sample_names(dataset.dataset)
        return None if names is None else [names[i] for i in dataset.indices]
    return None


class TeacherLabelDataset(Dataset):
    """A dataset whose ground truth is replaced by teacher labels (stage 1 of the distillation).

    Each item is ``base[i]`` (raw: build ``base`` without a transform) with ``disp`` / ``valid``
    from the sample's label file, water pixels invalid, and the right view's ground truth
    dropped (the training transform derives it from the label); then ``transform``.

    Args:
        base: the training set, without transform.
        label_dir: the label folder (see the module docstring).
        transform: the training transform.
        water_masks: a folder of ``<name>.png`` water masks (non-zero = water) for samples
            without a ``water`` map; None: only the samples' own maps.
        exclude_water: make water pixels unlabelled. Default: True.
        png_scale: pixels per unit of PNG labels (default: by bit depth, as ``read_disparity``).

    Raises:
        FileNotFoundError: a sample has no label (checked up front where names are known).
    """

    def __init__(
        self,
        base: Dataset,
        label_dir: str | os.PathLike,
        transform: Any = None,
        water_masks: str | os.PathLike | None = None,
        exclude_water: bool = True,
        png_scale: float | None = None,
    ) -> None:
        self.base = base
        self.label_dir = Path(label_dir)
        if not self.label_dir.is_dir():
            raise FileNotFoundError(f"teacher labels: no such folder: {self.label_dir}")
        self.transform = transform
        self.water_masks = water_masks
        self.exclude_water = exclude_water
        self.png_scale = png_scale
        names = _sample_names(base)
        if names is not None:
            for name in names:
                find_label(self.label_dir, name)

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, index: int) -> dict[str, Any]:
        from ltnet.data.formats import read_disparity

        sample = dict(self.base[index])
        name = sample["name"]
        disp, valid = read_disparity(find_label(self.label_dir, name), self.png_scale)
        size = tuple(sample["left"].shape[-2:])
        if disp.shape != size:
            raise ValueError(f"teacher labels: the label of {name!r} is {disp.shape}, the image is {size}")
        if self.exclude_water:
            if "water" in sample:
                valid = valid & ~sample["water"][0].numpy()
            elif self.water_masks is not None:
                valid = valid & ~_read_water_mask(self.water_masks, name, size)
        valid = valid & np.isfinite(disp) & (disp >= 0)
        sample["disp"] = torch.from_numpy(np.where(valid, disp, 0).astype(np.float32)).unsqueeze(0)
        sample["valid"] = torch.from_numpy(valid).unsqueeze(0)
        for key in ("disp_right", "valid_right", "nocc", "nocc_right"):
            sample.pop(key, None)  # they describe the ground truth, not the label
        return self.transform(sample) if self.transform is not None else sample


# ---------------------------------------------------------------------------- teachers


def make_teacher(
    spec: str, max_disp: int = DEFAULT_MAX_DISP, device: str = "auto"
) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """A teacher from its command-line spelling.

    Args:
        spec: "sgbm"; a checkpoint file (LTNet, ours or published); or ``module:function``.
        max_disp: the disparity range.
        device: where an LTNet teacher runs ("auto": CUDA when available).

    Returns:
        ``teacher(left, right) -> (H, W) float32 disparity`` on (H, W, 3) float RGB in [0, 1].

    Raises:
        ValueError: ``spec`` is none of these.
    """
    if spec.lower() == "sgbm":
        return lambda left, right: sgbm_disparity(left, right, max_disp)
    if Path(spec).is_file():
        from ltnet.inference import StereoMatcher

        matcher = StereoMatcher(spec, max_disp=max_disp)
        if device == "cuda" or (device == "auto" and torch.cuda.is_available()):
            matcher.model.cuda()
        return lambda left, right: matcher.compute(left, right)
    module_name, sep, function_name = spec.partition(":")
    if sep and module_name and function_name:
        if os.getcwd() not in sys.path:
            sys.path.insert(0, os.getcwd())  # a teacher module next to the user's data
        try:
            function = getattr(importlib.import_module(module_name), function_name)
        except (ImportError, AttributeError) as error:
            raise ValueError(f"--teacher {spec}: cannot import {function_name} from {module_name}: {error}") from None
        takes_max_disp = "max_disp" in inspect.signature(function).parameters
        if takes_max_disp:
            return lambda left, right: function(left, right, max_disp=max_disp)
        return function
    raise ValueError(f"--teacher must be 'sgbm', an LTNet checkpoint file or module:function, got {spec!r}")


def _image(sample: Mapping[str, Any], key: str) -> np.ndarray:
    return np.ascontiguousarray(sample[key].permute(1, 2, 0).numpy())


def generate_teacher_labels(
    dataset: Dataset,
    out_dir: str | os.PathLike,
    teacher: Callable[[np.ndarray, np.ndarray], Any],
    *,
    exclude_water: bool = True,
    water_masks: str | os.PathLike | None = None,
    overwrite: bool = False,
    progress: bool = False,
) -> dict[str, int]:
    """Write one teacher label per pair: ``<out_dir>/<sample name>.pfm``, inf where unlabelled.

    Args:
        dataset: the pairs, raw (no transform: images in [0, 1], full frames).
        out_dir: the label folder.
        teacher: see :func:`make_teacher`.
        exclude_water: leave water pixels unlabelled (the sample's ``water`` map or ``water_masks``).
        water_masks: a folder of ``<name>.png`` water masks (non-zero = water).
        overwrite: replace existing labels (default: keep them, so an interrupted run resumes).
        progress: show a tqdm bar.

    Returns:
        ``{"written": n, "skipped": m}``.
    """
    from ltnet.data.formats import write_pfm

    out_dir = Path(out_dir)
    counts = {"written": 0, "skipped": 0}
    indices = range(len(dataset))
    if progress:
        from tqdm import tqdm

        indices = tqdm(indices, desc="ltnet teacher-labels", unit="pair", dynamic_ncols=True)
    names = _sample_names(dataset)
    for index in indices:
        if names is not None and not overwrite and label_path(out_dir, names[index]).is_file():
            counts["skipped"] += 1
            continue
        sample = dataset[index]
        path = label_path(out_dir, sample["name"])
        if path.is_file() and not overwrite:
            counts["skipped"] += 1
            continue
        left, right = _image(sample, "left"), _image(sample, "right")
        disp = teacher(left, right)
        disp = disp.detach().cpu().numpy() if torch.is_tensor(disp) else np.asarray(disp)
        disp = np.squeeze(disp).astype(np.float32)
        if disp.shape != left.shape[:2]:
            raise ValueError(
                f"teacher-labels: the teacher returned {disp.shape} for {sample['name']!r}, expected {left.shape[:2]}"
            )
        disp = np.where(np.isfinite(disp) & (disp >= 0), disp, np.float32(np.inf))
        if exclude_water:
            if "water" in sample:
                disp[sample["water"][0].numpy()] = np.inf
            elif water_masks is not None:
                disp[_read_water_mask(water_masks, sample["name"], disp.shape)] = np.inf
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        write_pfm(tmp, disp)
        os.replace(tmp, path)  # a label is complete or absent
        counts["written"] += 1
    return counts


# ---------------------------------------------------------------------------- two stages


def run_distillation(
    config: TrainConfig,
    distill: DistillConfig,
    stage1_dataset: Dataset | None = None,
    stage2_dataset: Dataset | None = None,
) -> dict[str, Any]:
    """Stage 1 on teacher labels, then stage 2 on ground truth from stage 1's weights.

    Stage 1 runs ``config`` (its lr, schedule, init) for ``distill.stage_length(1)`` into
    ``config.out/stage1``; stage 2 starts from stage 1's ``best.pt`` (when validating) or
    ``final.pt``, at ``distill.stage2_lr``, into ``config.out/stage2``. Each stage resumes from
    its own checkpoints, and a finished stage is not run again.

    Args:
        config: the training config (dataset = the ground-truth training set).
        distill: the distillation settings.
        stage1_dataset: override the stage-1 set (default: the config's dataset with labels).
        stage2_dataset: override the stage-2 set (default: the config's dataset).

    Returns:
        ``{"stage1": summary, "stage2": summary, "weights": path of the final weights}``.
    """
    from .checkpoints import BEST_WEIGHTS, FINAL_WEIGHTS
    from .data import build_train_dataset, make_train_transform
    from .trainer import Trainer

    out = Path(config.out)
    stage1 = config.replace(out=str(out / "stage1"), resume="auto", **distill.stage_length(1))
    if stage1_dataset is None:
        stage1_dataset = TeacherLabelDataset(
            build_train_dataset(stage1, transform=None),
            distill.teacher_labels,
            transform=make_train_transform(stage1),
            water_masks=distill.water_masks,
            exclude_water=distill.exclude_water,
            png_scale=distill.label_png_scale,
        )
    summary1 = Trainer(stage1, train_dataset=stage1_dataset).fit()
    if not summary1["completed"]:
        return {"stage1": summary1, "stage2": None, "weights": None}
    best = Path(stage1.out) / BEST_WEIGHTS
    start = best if summary1.get("best") and best.is_file() else Path(stage1.out) / FINAL_WEIGHTS
    stage2 = config.replace(
        out=str(out / "stage2"),
        resume="auto",
        lr=distill.stage2_lr,
        init_weights=str(start),
        init_imagenet=None,
        **distill.stage_length(2),
    )
    summary2 = Trainer(stage2, train_dataset=stage2_dataset).fit()
    weights = Path(stage2.out) / FINAL_WEIGHTS if summary2["completed"] else None
    return {"stage1": summary1, "stage2": summary2, "weights": weights}
