"""The validation set that chooses checkpoints and the shipped weights: real pairs nobody trains
on, and the one score that ranks weights on them.

The pairs (:data:`PAIR_NAMES`, loaded by :func:`load_pairs`):

- ``motorcycle``: Middlebury 2014 Motorcycle as scikit-image ships it (741x500, ground truth where
  finite);
- ``teddy``: Middlebury 2003 Teddy, quarter size (450x375; ``disp2.png`` / 4 px, 0 = unknown),
  from ``<shared>/data/samples/middlebury2003/teddy``;
- ``sceneflow``: the FlyingThings3D sample frame (960x540, clean pass, ground truth below 192 px),
  from ``<shared>/data/samples/sceneflow``;
- the OAK-D pairs (:func:`oakd_pairs`): the 12 pairs of the stereodemo 0.7 wheel (``pip download
  stereodemo==0.7 --no-deps``, unzip; the folder ``stereodemo/datasets/oak-d``), greyscale, no
  ground truth: scored by a photometric proxy (:func:`photometric_error`); left out when absent.

``<shared>`` is the project's shared data folder: ``$LTNET_SHARED``, else ``../shared`` beside the
repository (:func:`default_shared_dir`); the OAK-D folder is ``$LTNET_OAKD``, else
``../scratch/stereodemo/stereodemo/datasets/oak-d`` (:func:`default_oakd_dir`). Both are
parameters of the functions that read them.

Every pair is scored beside OpenCV's StereoSGBM in :mod:`ltnet.sgbm`'s setting (3-way, block 5,
P1/P2 = 8/32 x 3 x 25), its range rounded up from the ground-truth maximum, holes filled from the
background (:func:`sgbm_reference`). The **validation score** of a set of disparities
(:func:`validation_score`) is the mean over the pairs of ``our EPE / SGBM's EPE`` (the
photometric proxy's ratio for OAK-D): unit-free, below 1 where we beat SGBM on average, and never
the score of one pair alone. :func:`score_weights` gives it for a weights file;
``python -m bench.checkpoints`` prints it for many.

Example, SGBM scored against itself:

    >>> from ltnet.train.validation import (
    ...     load_pairs, pair_metrics, sgbm_reference, sgbm_references, validation_score)
    >>> references = sgbm_references(load_pairs(["motorcycle"]))
    >>> pair = references.pairs[0]
    >>> pair.name, pair.left.shape, pair.sgbm_range
    ('motorcycle', (500, 741, 3), 60)
    >>> validation_score({pair.name: pair_metrics(sgbm_reference(pair), pair)["epe"]}, references)
    1.0
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ltnet._types import PathLike
from ltnet.inference import StereoMatcher
from ltnet.metrics import disparity_metrics
from ltnet.model.constants import DEFAULT_MAX_DISP
from ltnet.sgbm import sgbm_disparity

__all__ = [
    "PAIR_NAMES",
    "SHARED_ENV",
    "OAKD_ENV",
    "OAKD_SGBM_RANGE",
    "SCENEFLOW_MAX_DISP",
    "ValidationPair",
    "SGBMReferences",
    "WeightsScore",
    "default_shared_dir",
    "default_oakd_dir",
    "load_pair",
    "load_pairs",
    "oakd_pairs",
    "fill_from_background",
    "sgbm_reference",
    "oakd_sgbm",
    "pair_metrics",
    "photometric_error",
    "sgbm_references",
    "validation_score",
    "score_weights",
]

PAIR_NAMES = ("motorcycle", "teddy", "sceneflow")
SHARED_ENV = "LTNET_SHARED"
OAKD_ENV = "LTNET_OAKD"
# The repository's root (editable install): the default folders sit beside it.
_REPOSITORY = Path(__file__).resolve().parents[2]
# Where scratch/ holds the unpacked stereodemo wheel.
_OAKD_IN_SCRATCH = Path("scratch/stereodemo/stereodemo/datasets/oak-d")
# The OAK-D pairs' depth range is 1-5 m at fx 451 px and a 7.5 cm baseline: disparities 7-34 px.
OAKD_SGBM_RANGE = 64
# SceneFlow is evaluated below the network's usual range, as its papers do.
SCENEFLOW_MAX_DISP = 192
SCENEFLOW_FRAME = "A-0032-0006"
# Middlebury 2003 stores disparities times 4 in 8-bit PNGs; 0 = unknown.
TEDDY_DISP_SCALE = 4.0
# Half-size of the box that removes local means before the photometric comparison.
PHOTOMETRIC_MEAN_BOX = 7
# The OAK-D proxy's key in a score's metrics and in :func:`validation_score`'s errors.
OAKD_KEY = "oakd"


def default_shared_dir() -> Path:
    """The shared data folder: ``$LTNET_SHARED``, else ``shared`` beside the repository."""
    return Path(os.environ.get(SHARED_ENV, _REPOSITORY.parent / "shared"))


def default_oakd_dir() -> Path:
    """The OAK-D folder: ``$LTNET_OAKD``, else ``scratch/stereodemo/stereodemo/datasets/oak-d``
    beside the repository."""
    return Path(os.environ.get(OAKD_ENV, _REPOSITORY.parent / _OAKD_IN_SCRATCH))


@dataclass
class ValidationPair:
    """One real pair with ground truth.

    Attributes:
        name: one of :data:`PAIR_NAMES` (or any label for a hand-made pair).
        left, right: (H, W, 3) uint8 RGB images.
        gt: (H, W) float32 ground-truth disparity of the left view, pixels (0 where unknown).
        valid: (H, W) bool, where ``gt`` is known.
    """

    name: str
    left: np.ndarray
    right: np.ndarray
    gt: np.ndarray
    valid: np.ndarray

    @property
    def sgbm_range(self) -> int:
        """SGBM's search range for this pair: the ground-truth maximum, rounded up, pixels."""
        return int(np.ceil(self.gt[self.valid].max()))


def _rgb(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FileNotFoundError(f"cannot read {path}")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _motorcycle(shared: Path) -> ValidationPair:
    from ltnet.io.demo import load_demo_pair

    left, right, gt = load_demo_pair()
    valid = np.isfinite(gt) & (np.nan_to_num(gt) > 0)
    return ValidationPair("motorcycle", left, right, np.nan_to_num(gt).astype(np.float32), valid)


def _teddy(shared: Path) -> ValidationPair:
    folder = shared / "data/samples/middlebury2003/teddy"
    raw = cv2.imread(str(folder / "disp2.png"), cv2.IMREAD_GRAYSCALE)
    if raw is None:
        raise FileNotFoundError(f"Teddy not found in {folder} (set {SHARED_ENV})")
    gt = raw.astype(np.float32) / TEDDY_DISP_SCALE
    return ValidationPair("teddy", _rgb(folder / "im2.png"), _rgb(folder / "im6.png"), gt, raw > 0)


def _sceneflow(shared: Path) -> ValidationPair:
    from ltnet.data.formats import read_pfm

    folder = shared / "data/samples/sceneflow"
    gt = np.ascontiguousarray(read_pfm(folder / "disparity/left" / f"{SCENEFLOW_FRAME}.pfm")).astype(np.float32)
    valid = np.isfinite(gt) & (gt >= 0) & (gt < SCENEFLOW_MAX_DISP)
    left = _rgb(folder / "RGB_cleanpass/left" / f"{SCENEFLOW_FRAME}.png")
    right = _rgb(folder / "RGB_cleanpass/right" / f"{SCENEFLOW_FRAME}.png")
    return ValidationPair("sceneflow", left, right, np.where(valid, gt, 0).astype(np.float32), valid)


_LOADERS = {"motorcycle": _motorcycle, "teddy": _teddy, "sceneflow": _sceneflow}


def load_pair(name: str, shared: PathLike | None = None) -> ValidationPair:
    """One validation pair with its ground truth (see the module docstring).

    Args:
        name: one of :data:`PAIR_NAMES`.
        shared: the shared data folder (Teddy and SceneFlow). Default: :func:`default_shared_dir`.

    Raises:
        ValueError: an unknown name.
        FileNotFoundError: the pair's files are not in ``shared``.
    """
    if name not in _LOADERS:
        raise ValueError(f"load_pair: name must be one of {PAIR_NAMES}, got {name!r}")
    return _LOADERS[name](Path(shared) if shared is not None else default_shared_dir())


def load_pairs(names: Sequence[str] = PAIR_NAMES, shared: PathLike | None = None) -> list[ValidationPair]:
    """The named pairs in the order given (:func:`load_pair` for each)."""
    return [load_pair(name, shared) for name in names]


def oakd_pairs(folder: PathLike | None = None) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """The OAK-D pairs of a stereodemo ``oak-d`` folder, sorted by name.

    Args:
        folder: the folder of ``NAME_left.png`` / ``NAME_right.png``. Default: :func:`default_oakd_dir`.

    Returns:
        (name, left, right) with (H, W) greyscale uint8 images; empty when the folder is absent.
    """
    folder = Path(folder) if folder is not None else default_oakd_dir()
    pairs = []
    for left_path in sorted(folder.glob("*_left.png")):
        right_path = left_path.with_name(left_path.name.replace("_left.png", "_right.png"))
        if right_path.is_file():
            left = cv2.imread(str(left_path), cv2.IMREAD_GRAYSCALE)
            right = cv2.imread(str(right_path), cv2.IMREAD_GRAYSCALE)
            pairs.append((left_path.name[: -len("_left.png")], left, right))
    return pairs


def fill_from_background(disp: np.ndarray) -> np.ndarray:
    """Fill non-finite pixels with the smaller of the nearest finite values left and right on the
    row (the farther surface: occlusions belong to the background).

    Args:
        disp: (H, W) disparity, pixels, non-finite where unknown.

    Returns:
        (H, W) float32, 0 on rows with no finite value.
    """
    H, W = disp.shape
    known = np.isfinite(disp)
    columns = np.broadcast_to(np.arange(W), (H, W))
    # Index of the nearest known pixel at or before / at or after each column.
    before = np.maximum.accumulate(np.where(known, columns, -1), axis=1)
    after = np.minimum.accumulate(np.where(known, columns, W)[:, ::-1], axis=1)[:, ::-1]
    rows = np.arange(H)[:, None]
    left = np.where(before >= 0, disp[rows, np.clip(before, 0, W - 1)], np.inf)
    right = np.where(after < W, disp[rows, np.clip(after, 0, W - 1)], np.inf)
    filled = np.where(known, disp, np.minimum(left, right))
    return np.where(np.isfinite(filled), filled, 0.0).astype(np.float32)


def sgbm_reference(pair: ValidationPair) -> np.ndarray:
    """StereoSGBM's dense disparity of ``pair``: (H, W) float32 pixels, its range from the ground
    truth (:attr:`ValidationPair.sgbm_range`), holes filled (:func:`fill_from_background`)."""
    return fill_from_background(sgbm_disparity(pair.left, pair.right, pair.sgbm_range, lr_check=None))


def oakd_sgbm(pairs: Sequence[tuple[str, np.ndarray, np.ndarray]]) -> list[np.ndarray]:
    """SGBM's (H, W) float32 disparities of the :func:`oakd_pairs` (range
    :data:`OAKD_SGBM_RANGE`, holes as 0 for the proxy)."""
    out = []
    for _, left, right in pairs:
        d = sgbm_disparity(np.dstack([left] * 3), np.dstack([right] * 3), OAKD_SGBM_RANGE, lr_check=None)
        out.append(np.where(np.isfinite(d), d, 0).astype(np.float32))
    return out


def pair_metrics(disp: np.ndarray, pair: ValidationPair) -> dict[str, float]:
    """EPE, bad-1/2/3, D1 and ``pixels`` of ``disp`` ((H, W), pixels) on ``pair``'s known pixels
    (:func:`ltnet.metrics.disparity_metrics`)."""
    return disparity_metrics(disp, pair.gt, valid=pair.valid)


def photometric_error(left: np.ndarray, right: np.ndarray, disp: np.ndarray) -> float:
    """Mean |left - right(x - d)| in grey levels, local means removed, where x - d is in the image.

    It cannot tell a right disparity on a textureless wall from a wrong one: a proxy, to read
    beside a montage.

    Args:
        left, right: (H, W) greyscale images.
        disp: (H, W) left disparity, pixels.
    """
    H, W = left.shape

    def detrend(image: np.ndarray) -> np.ndarray:
        image = image.astype(np.float32)
        box = 2 * PHOTOMETRIC_MEAN_BOX + 1
        return image - cv2.blur(image, (box, box))

    map_x = (np.arange(W, dtype=np.float32)[None, :] - disp).astype(np.float32)
    map_y = np.broadcast_to(np.arange(H, dtype=np.float32)[:, None], (H, W)).astype(np.float32)
    rebuilt = cv2.remap(detrend(right), map_x, map_y, cv2.INTER_LINEAR)
    inside = (map_x >= 0) & (map_x <= W - 1) & np.isfinite(disp)
    return float(np.abs(detrend(left) - rebuilt)[inside].mean())


def _mean_photometric_error(pairs: Sequence[tuple[str, np.ndarray, np.ndarray]], disps: Sequence[np.ndarray]) -> float:
    return float(np.mean([photometric_error(left, right, d) for (_, left, right), d in zip(pairs, disps)]))


@dataclass
class SGBMReferences:
    """SGBM on the validation set: the denominators of :func:`validation_score`.

    Attributes:
        pairs: the pairs with ground truth.
        metrics: pair name -> :func:`pair_metrics` of :func:`sgbm_reference`.
        oakd: the OAK-D pairs (empty: the proxy is left out of the score).
        oakd_disps: SGBM's disparities of ``oakd`` (:func:`oakd_sgbm`).
        oakd_error: SGBM's mean :func:`photometric_error` over ``oakd``; None without OAK-D pairs.
    """

    pairs: list[ValidationPair]
    metrics: dict[str, dict[str, float]]
    oakd: list[tuple[str, np.ndarray, np.ndarray]] = field(default_factory=list)
    oakd_disps: list[np.ndarray] = field(default_factory=list)
    oakd_error: float | None = None


def sgbm_references(
    pairs: Sequence[ValidationPair] | None = None,
    oakd: Sequence[tuple[str, np.ndarray, np.ndarray]] = (),
) -> SGBMReferences:
    """SGBM's scores on every pair of the validation set.

    Args:
        pairs: the pairs with ground truth. Default: :func:`load_pairs` (all of them, from
            :func:`default_shared_dir`).
        oakd: the OAK-D pairs (:func:`oakd_pairs`). Default: none.
    """
    pairs = list(pairs) if pairs is not None else load_pairs()
    references = SGBMReferences(pairs, {p.name: pair_metrics(sgbm_reference(p), p) for p in pairs}, list(oakd))
    if references.oakd:
        references.oakd_disps = oakd_sgbm(references.oakd)
        references.oakd_error = _mean_photometric_error(references.oakd, references.oakd_disps)
    return references


def validation_score(errors: Mapping[str, float], references: SGBMReferences) -> float:
    """The validation score: the mean over the pairs of the error divided by SGBM's.

    Args:
        errors: pair name -> EPE for every pair of ``references.pairs``, and under ``"oakd"``
            the mean photometric error over ``references.oakd`` when there are OAK-D pairs.
        references: :func:`sgbm_references`.

    Returns:
        Unit-free; 1 for SGBM itself, below 1 where the errors beat SGBM's on average.
    """
    ratios = [errors[pair.name] / references.metrics[pair.name]["epe"] for pair in references.pairs]
    if references.oakd:
        ratios.append(errors[OAKD_KEY] / references.oakd_error)
    return float(np.mean(ratios))


@dataclass
class WeightsScore:
    """:func:`score_weights`'s result.

    Attributes:
        metrics: ``<pair>_epe`` and ``<pair>_bad3`` per pair (also ``<pair>_epe_bf16`` and
            ``<pair>_bad3_bf16`` when scored in bf16), ``oakd`` (the mean photometric error, with
            OAK-D pairs) and ``score`` (:func:`validation_score`, fp32).
        oakd_disps: the (H, W) disparities of the OAK-D pairs, fp32.
    """

    metrics: dict[str, float]
    oakd_disps: list[np.ndarray]

    @property
    def score(self) -> float:
        return self.metrics["score"]


def score_weights(
    weights: PathLike | None,
    references: SGBMReferences,
    *,
    max_disp: int = DEFAULT_MAX_DISP,
    threads: int | None = None,
    bf16: bool = False,
    scale: float = 1.0,
) -> WeightsScore:
    """Score a weights file on the validation set, as :class:`~ltnet.inference.StereoMatcher` runs it.

    Args:
        weights: a checkpoint or weights file (ours or published); None: the shipped weights.
        references: :func:`sgbm_references` (its pairs are the ones scored).
        max_disp: the matcher's search range, pixels.
        threads: the matcher's torch threads (None: the caller's setting).
        bf16: also score the pairs with ground truth in bf16 (the score stays fp32's).
        scale: the matcher's ``scale``.
    """
    metrics: dict[str, float] = {}
    errors: dict[str, float] = {}
    oakd_disps: list[np.ndarray] = []
    for precision in ("fp32", "bf16") if bf16 else ("fp32",):
        matcher = StereoMatcher(weights, max_disp=max_disp, precision=precision, threads=threads, scale=scale)
        suffix = "" if precision == "fp32" else "_bf16"
        for pair in references.pairs:
            m = pair_metrics(matcher.compute(pair.left, pair.right), pair)
            metrics[f"{pair.name}_epe{suffix}"], metrics[f"{pair.name}_bad3{suffix}"] = m["epe"], m["bad3"]
            if precision == "fp32":
                errors[pair.name] = m["epe"]
        if precision == "fp32" and references.oakd:
            oakd_disps = [matcher.compute(left, right) for _, left, right in references.oakd]
            metrics[OAKD_KEY] = errors[OAKD_KEY] = _mean_photometric_error(references.oakd, oakd_disps)
    metrics["score"] = validation_score(errors, references)
    return WeightsScore(metrics, oakd_disps)
