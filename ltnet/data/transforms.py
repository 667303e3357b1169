"""Training and evaluation transforms on sample dicts (see :mod:`ltnet.data` for the keys).

Each transform is a callable ``sample -> sample`` that never modifies its input (it returns a
new dict, or the input itself when it has nothing to do). Geometric transforms move every map of
the sample with the images (disparities, validity, ``nocc``, ``water``...); photometric ones touch
only the images. Images must be in [0, 1] until :class:`Normalize`, which the standard pipelines apply last.

The paper's training pipeline (:func:`train_transform`), as the published LTNet trains:

1. :class:`RightViewGroundTruth`: ``disp_right`` = the left ground truth warped to the right view
   with ``ltnet.ops.forward_warp(..., to="right")`` (holes invalid), on the full frame so that the
   crop's borders make no false holes. Skipped where the sample already has ``disp_right``.
2. :class:`RandomCrop`: 256 x 512 (SceneFlow, Spring) or 320 x 640 (USVInland).
3. :class:`ColorJitter`: brightness, gamma, contrast, saturation, drawn for each view on its own.
4. :class:`RandomOcclusion`: a rectangle of the right image filled with its mean colour.
5. :class:`LowResGroundTruth`: ``disp_low`` etc. at 1/4 resolution by nearest resize (values stay
   in full-resolution pixels).
6. :class:`Normalize`: ImageNet mean / std.

Random draws use torch's global generator, which DataLoader seeds differently in every worker.
A ``generator=`` argument makes a transform reproducible in one process (tests); each DataLoader
worker would get a copy of it in the same state, i.e. the same augmentations, so leave it None
there.

Shape letters: H x W image size, h x w crop size.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
import torch.nn.functional as F

from ..model.constants import IMAGENET_MEAN, IMAGENET_STD, WARP_ROUNDINGS

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "IMAGE_KEYS",
    "PAPER_TRAIN_SETTINGS",
    "Compose",
    "RightViewGroundTruth",
    "RandomCrop",
    "FixedCrop",
    "ColorJitter",
    "RandomOcclusion",
    "LowResGroundTruth",
    "MaxDisparity",
    "Normalize",
    "train_transform",
    "paper_train_transform",
    "eval_transform",
]

Sample = dict[str, Any]

# Keys that hold (3, H, W) images; photometric transforms apply to "left"/"right" only.
IMAGE_KEYS = ("left", "right", "left_clean", "right_clean")
# ITU-R 601 luma, the grey that contrast and saturation blend with (as torchvision does).
_LUMA = (0.299, 0.587, 0.114)

# Crop and occlusion probability of the published training scripts, by dataset.
PAPER_TRAIN_SETTINGS: dict[str, dict[str, Any]] = {
    "sceneflow": {"crop_size": (256, 512), "occlusion_prob": 0.5},
    "usvinland": {"crop_size": (320, 640), "occlusion_prob": 0.2},
    "spring": {"crop_size": (256, 512), "occlusion_prob": 0.2},
}


def _uniform(low: float, high: float, generator: torch.Generator | None) -> float:
    return low + (high - low) * torch.rand((), generator=generator).item()


def _randint(low: int, high: int, generator: torch.Generator | None) -> int:
    """Uniform integer in [low, high]."""
    return int(torch.randint(low, high + 1, (), generator=generator).item())


def _size(sample: Sample) -> tuple[int, int]:
    if "left" not in sample:
        raise KeyError("transforms: the sample has no 'left' image")
    left = sample["left"]
    if not isinstance(left, torch.Tensor) or left.ndim != 3:
        got = getattr(left, "shape", type(left))
        raise ValueError(f"transforms: left must be a (3, H, W) tensor, got {got}")
    return left.shape[-2], left.shape[-1]


def _spatial_keys(sample: Sample) -> list[str]:
    """Keys of the tensors laid out like the image: (C, H, W) with the left image's H, W."""
    size = _size(sample)
    return [k for k, v in sample.items() if isinstance(v, torch.Tensor) and v.ndim == 3 and tuple(v.shape[-2:]) == size]


def _pair_tuple(value: int | Sequence[int], name: str, owner: str) -> tuple[int, int]:
    pair = (value, value) if isinstance(value, int) else tuple(value)
    if len(pair) != 2 or any(not isinstance(v, int) or v < 1 for v in pair):
        raise ValueError(f"{owner}: {name} must be a positive int or (height, width), got {value!r}")
    return pair  # type: ignore[return-value]


def _range(value: Sequence[float], name: str, owner: str, low: float = 0.0) -> tuple[float, float]:
    pair = tuple(float(v) for v in value)
    if len(pair) != 2 or not low <= pair[0] <= pair[1]:
        raise ValueError(f"{owner}: {name} must be (low, high) with {low} <= low <= high, got {value!r}")
    return pair  # type: ignore[return-value]


class Compose:
    """Apply transforms in order."""

    def __init__(self, transforms: Sequence[Callable[[Sample], Sample]]) -> None:
        self.transforms = list(transforms)

    def __call__(self, sample: Sample) -> Sample:
        for transform in self.transforms:
            sample = transform(sample)
        return sample

    def __repr__(self) -> str:
        inner = ", ".join(type(t).__name__ for t in self.transforms)
        return f"Compose([{inner}])"


class RightViewGroundTruth:
    """Derive the right view's ground truth from the left one by forward warping.

    ``disp_right`` = ``forward_warp(disp, to="right")`` with invalid left pixels skipped (where
    several land on one pixel the largest disparity wins, the nearer surface); ``valid_right`` is
    where something landed. A sample that already has ``disp_right`` (read from the dataset,
    or exact as in the synthetic data) or has no ``disp`` is returned unchanged.

    Args:
        rounding: ``forward_warp``'s rounding ("nearest", or "floor" as the published code).
    """

    def __init__(self, rounding: str = "nearest") -> None:
        if rounding not in WARP_ROUNDINGS:
            raise ValueError(f"RightViewGroundTruth: rounding must be one of {WARP_ROUNDINGS}, got {rounding!r}")
        self.rounding = rounding

    def __call__(self, sample: Sample) -> Sample:
        if "disp" not in sample or "disp_right" in sample:
            return sample
        from ltnet.ops import forward_warp  # loads the native extension only when needed

        disp = sample["disp"]
        valid = sample.get("valid")
        # forward_warp skips negative sources: that drops the invalid pixels.
        source = disp if valid is None else torch.where(valid.bool(), disp, torch.full_like(disp, -1.0))
        warped, landed = forward_warp(source.unsqueeze(0), to="right", rounding=self.rounding)
        out = dict(sample)
        out["disp_right"] = warped[0]
        out["valid_right"] = landed[0] > 0
        return out


def _pad_bottom_right(value: torch.Tensor, rows: int, cols: int) -> torch.Tensor:
    """(C, H, W) -> (C, H + rows, W + cols), zeros (False) added below and to the right.

    Only there: padding on the left would shift columns and change disparities.
    """
    padded = F.pad(
        value.unsqueeze(0).to(torch.float32 if value.dtype == torch.bool else value.dtype), (0, cols, 0, rows)
    )[0]
    return padded.bool() if value.dtype == torch.bool else padded


def _crop(sample: Sample, top: int, left: int, height: int, width: int) -> Sample:
    H, W = _size(sample)
    rows, cols = max(0, top + height - H), max(0, left + width - W)
    out = dict(sample)
    for key in _spatial_keys(sample):
        value = sample[key]
        if rows or cols:
            value = _pad_bottom_right(value, rows, cols)
        out[key] = value[:, top : top + height, left : left + width]
    return out


class RandomCrop:
    """Crop every map of the sample to the same random h x w window.

    A sample smaller than the crop is padded at the bottom / right (images 0, disparity 0,
    masks False) first.

    Args:
        size: (h, w), e.g. (256, 512) for SceneFlow, (320, 640) for USVInland.
        generator: torch generator for the position. Default: the global one.
    """

    def __init__(self, size: int | Sequence[int], generator: torch.Generator | None = None) -> None:
        self.size = _pair_tuple(size, "size", "RandomCrop")
        self.generator = generator

    def __call__(self, sample: Sample) -> Sample:
        H, W = _size(sample)
        h, w = self.size
        top = _randint(0, max(0, H - h), self.generator)
        left = _randint(0, max(0, W - w), self.generator)
        return _crop(sample, top, left, h, w)


class FixedCrop:
    """Crop every map to h x w at a fixed place (the published SceneFlow test crops 512 x 960 at
    the bottom right of the 540 x 960 frames).

    Args:
        size: (h, w).
        anchor: "bottom_right", "top_left" or "center".
    """

    def __init__(self, size: int | Sequence[int], anchor: str = "bottom_right") -> None:
        self.size = _pair_tuple(size, "size", "FixedCrop")
        if anchor not in ("bottom_right", "top_left", "center"):
            raise ValueError(f"FixedCrop: anchor must be 'bottom_right', 'top_left' or 'center', got {anchor!r}")
        self.anchor = anchor

    def __call__(self, sample: Sample) -> Sample:
        H, W = _size(sample)
        h, w = self.size
        if self.anchor == "top_left":
            top, left = 0, 0
        elif self.anchor == "center":
            top, left = max(0, (H - h) // 2), max(0, (W - w) // 2)
        else:
            top, left = max(0, H - h), max(0, W - w)
        return _crop(sample, top, left, h, w)


def _grey(image: torch.Tensor) -> torch.Tensor:
    weights = image.new_tensor(_LUMA).view(3, 1, 1)
    return (image * weights).sum(0, keepdim=True)


class ColorJitter:
    """Asymmetric colour jitter: each view gets its own brightness, gamma, contrast, saturation.

    Applied in that order, each clamped to [0, 1] (torchvision's definitions): brightness
    ``x * b``; gamma ``x ** g``; contrast ``mean + c (x - mean)`` with the grey image's mean;
    saturation ``grey + s (x - grey)``. Defaults are the published ranges.

    Args:
        brightness, gamma, contrast, saturation: (low, high) ranges of the factors.
        asymmetric: draw the factors for each view on its own (the paper); False uses the left
            view's factors for both.
        generator: torch generator. Default: the global one.
    """

    def __init__(
        self,
        brightness: Sequence[float] = (0.5, 2.0),
        gamma: Sequence[float] = (0.8, 1.2),
        contrast: Sequence[float] = (0.8, 1.2),
        saturation: Sequence[float] = (0.0, 1.4),
        asymmetric: bool = True,
        generator: torch.Generator | None = None,
    ) -> None:
        self.brightness = _range(brightness, "brightness", "ColorJitter")
        self.gamma = _range(gamma, "gamma", "ColorJitter", low=1e-3)
        self.contrast = _range(contrast, "contrast", "ColorJitter")
        self.saturation = _range(saturation, "saturation", "ColorJitter")
        self.asymmetric = asymmetric
        self.generator = generator

    def _factors(self) -> tuple[float, float, float, float]:
        return tuple(  # type: ignore[return-value]
            _uniform(*r, self.generator) for r in (self.brightness, self.gamma, self.contrast, self.saturation)
        )

    @staticmethod
    def apply(image: torch.Tensor, brightness: float, gamma: float, contrast: float, saturation: float) -> torch.Tensor:
        """Jitter one (3, H, W) image in [0, 1] with the given factors."""
        image = (image * brightness).clamp(0.0, 1.0)
        image = image.pow(gamma).clamp(0.0, 1.0)
        mean = _grey(image).mean()
        image = (mean + contrast * (image - mean)).clamp(0.0, 1.0)
        grey = _grey(image)
        return (grey + saturation * (image - grey)).clamp(0.0, 1.0)

    def __call__(self, sample: Sample) -> Sample:
        out = dict(sample)
        factors = self._factors()
        out["left"] = self.apply(sample["left"], *factors)
        if self.asymmetric:
            factors = self._factors()
        out["right"] = self.apply(sample["right"], *factors)
        return out


class RandomOcclusion:
    """With probability p, fill a random rectangle of the right image with its mean colour.

    Teaches the network to fill in where the right view shows no match; the ground truth is
    unchanged. Defaults are the published sizes (70..200 rows by 50..150 columns).

    Args:
        p: probability (published: 0.5 SceneFlow, 0.2 USVInland and Spring).
        height, width: (low, high) ranges of the rectangle's size in pixels.
        generator: torch generator. Default: the global one.
    """

    def __init__(
        self,
        p: float = 0.5,
        height: Sequence[int] = (70, 200),
        width: Sequence[int] = (50, 150),
        generator: torch.Generator | None = None,
    ) -> None:
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"RandomOcclusion: p must be in [0, 1], got {p}")
        self.p = p
        self.height = tuple(int(v) for v in _range(height, "height", "RandomOcclusion", low=1))
        self.width = tuple(int(v) for v in _range(width, "width", "RandomOcclusion", low=1))
        self.generator = generator

    def __call__(self, sample: Sample) -> Sample:
        if torch.rand((), generator=self.generator).item() >= self.p:
            return sample
        right = sample["right"]
        H, W = right.shape[-2:]
        h = min(H, _randint(*self.height, self.generator))
        w = min(W, _randint(*self.width, self.generator))
        top = _randint(0, H - h, self.generator)
        left = _randint(0, W - w, self.generator)
        right = right.clone()
        right[:, top : top + h, left : left + w] = right.mean(dim=(1, 2), keepdim=True)
        out = dict(sample)
        out["right"] = right
        return out


class LowResGroundTruth:
    """Add 1/factor-resolution ground truth by nearest resize: ``disp_low``, ``valid_low`` (and
    ``disp_right_low``, ``valid_right_low`` where the sample has the right view's).

    Nearest resize keeps the top-left pixel of each factor x factor block (``F.interpolate``'s and
    ``cv2.INTER_NEAREST``'s choice); the values stay in full-resolution pixels (the training
    outputs are compared in full-resolution units).

    Args:
        factor: the downsampling factor (4: the network's cost-volume resolution). H and W must
            be multiples of it.
    """

    def __init__(self, factor: int = 4) -> None:
        if not isinstance(factor, int) or factor < 1:
            raise ValueError(f"LowResGroundTruth: factor must be a positive int, got {factor!r}")
        self.factor = factor

    def __call__(self, sample: Sample) -> Sample:
        H, W = _size(sample)
        if H % self.factor or W % self.factor:
            raise ValueError(f"LowResGroundTruth: image size must be a multiple of {self.factor}, got {H}x{W}")
        size = (H // self.factor, W // self.factor)
        out = dict(sample)
        for key in ("disp", "valid", "disp_right", "valid_right"):
            if key in sample:
                value = sample[key]
                low = F.interpolate(value.unsqueeze(0).float(), size=size, mode="nearest")[0]
                out[f"{key}_low"] = low.bool() if value.dtype == torch.bool else low.to(value.dtype)
        return out


class MaxDisparity:
    """Mark ground truth at or beyond max_disp invalid (the cost volume cannot represent it).

    Applies to ``valid`` / ``valid_right`` and their ``_low`` versions; the disparity is set to
    0 there.

    Args:
        max_disp: the network's disparity range, pixels.
    """

    def __init__(self, max_disp: float) -> None:
        if not max_disp > 0:
            raise ValueError(f"MaxDisparity: max_disp must be > 0, got {max_disp}")
        self.max_disp = float(max_disp)

    def __call__(self, sample: Sample) -> Sample:
        out = dict(sample)
        for disp_key in ("disp", "disp_right", "disp_low", "disp_right_low"):
            valid_key = disp_key.replace("disp", "valid")
            if disp_key in sample and valid_key in sample:
                valid = sample[valid_key].bool() & (sample[disp_key] < self.max_disp)
                out[valid_key] = valid
                out[disp_key] = torch.where(valid, sample[disp_key], torch.zeros_like(sample[disp_key]))
        return out


class Normalize:
    """Normalise the images: ``(x - mean) / std`` per channel (ImageNet statistics by default).

    Args:
        mean, std: per-channel statistics of [0, 1] RGB.
        keys: the image keys to normalise. Default: every image key present.
    """

    def __init__(
        self,
        mean: Sequence[float] = IMAGENET_MEAN,
        std: Sequence[float] = IMAGENET_STD,
        keys: Sequence[str] = IMAGE_KEYS,
    ) -> None:
        if len(mean) != 3 or len(std) != 3 or any(s <= 0 for s in std):
            raise ValueError(f"Normalize: mean and std must be 3 values, std > 0; got {mean}, {std}")
        self.mean = torch.tensor(mean, dtype=torch.float32).view(3, 1, 1)
        self.std = torch.tensor(std, dtype=torch.float32).view(3, 1, 1)
        self.keys = tuple(keys)

    def __call__(self, sample: Sample) -> Sample:
        out = dict(sample)
        for key in self.keys:
            if key in sample:
                image = sample[key]
                out[key] = (image - self.mean.to(image)) / self.std.to(image)
        return out


def train_transform(
    crop_size: int | Sequence[int] = (256, 512),
    occlusion_prob: float = 0.5,
    jitter: bool = True,
    right_ground_truth: bool = True,
    low_res_factor: int | None = 4,
    max_disp: float | None = None,
    normalize: bool = True,
    rounding: str = "nearest",
    generator: torch.Generator | None = None,
) -> Compose:
    """The paper's training pipeline (see the module docstring for the steps).

    Args:
        crop_size: (h, w) of the random crop.
        occlusion_prob: probability of the right-image occlusion patch (0 turns it off).
        jitter: apply the asymmetric colour jitter.
        right_ground_truth: derive ``disp_right`` / ``valid_right`` by forward warping.
        low_res_factor: add the ``*_low`` ground truth at this factor (None: don't).
        max_disp: mark ground truth >= max_disp invalid (None: keep all).
        normalize: ImageNet normalisation last (False leaves the images in [0, 1]).
        rounding: forward_warp rounding for the right-view ground truth.
        generator: torch generator shared by the random steps. Default: the global one.

    Returns:
        A :class:`Compose`; call it on a dataset sample.
    """
    steps: list[Callable[[Sample], Sample]] = []
    if right_ground_truth:
        steps.append(RightViewGroundTruth(rounding))
    steps.append(RandomCrop(crop_size, generator))
    if jitter:
        steps.append(ColorJitter(generator=generator))
    if occlusion_prob > 0:
        steps.append(RandomOcclusion(occlusion_prob, generator=generator))
    if low_res_factor is not None:
        steps.append(LowResGroundTruth(low_res_factor))
    if max_disp is not None:
        steps.append(MaxDisparity(max_disp))
    if normalize:
        steps.append(Normalize())
    return Compose(steps)


def paper_train_transform(dataset: str, **overrides: Any) -> Compose:
    """:func:`train_transform` with the published crop and occlusion settings of a dataset.

    Args:
        dataset: "sceneflow", "usvinland" or "spring" (see :data:`PAPER_TRAIN_SETTINGS`).
        **overrides: any other :func:`train_transform` argument.
    """
    if dataset not in PAPER_TRAIN_SETTINGS:
        raise ValueError(
            f"paper_train_transform: dataset must be one of {sorted(PAPER_TRAIN_SETTINGS)}, got {dataset!r}"
        )
    return train_transform(**{**PAPER_TRAIN_SETTINGS[dataset], **overrides})


def eval_transform(
    crop_size: int | Sequence[int] | None = None,
    anchor: str = "bottom_right",
    right_ground_truth: bool = False,
    normalize: bool = True,
) -> Compose:
    """Evaluation pipeline: optional fixed crop, optional right-view ground truth, normalisation.

    Padding to a multiple of 32 is the model's business, not the data's.

    Args:
        crop_size: (h, w) of a :class:`FixedCrop`, or None for the full frame.
        anchor: where the crop sits.
        right_ground_truth: add ``disp_right`` by forward warping.
        normalize: ImageNet normalisation.
    """
    steps: list[Callable[[Sample], Sample]] = []
    if right_ground_truth:
        steps.append(RightViewGroundTruth())
    if crop_size is not None:
        steps.append(FixedCrop(crop_size, anchor))
    if normalize:
        steps.append(Normalize())
    return Compose(steps)
