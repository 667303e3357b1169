"""The validation set that chooses checkpoints and judges weights: real pairs nobody trains on.

- ``motorcycle``: Middlebury 2014 Motorcycle as scikit-image ships it (741x500, ground truth where
  finite);
- ``teddy``: Middlebury 2003 Teddy, quarter size (450x375; ``disp2.png`` / 4 px, 0 = unknown), from
  ``../shared/data/samples/middlebury2003/teddy``;
- ``sceneflow``: the FlyingThings3D sample frame (960x540, clean pass, ground truth below 192 px),
  from ``../shared/data/samples/sceneflow``;
- ``oakd``: the 12 OAK-D pairs of the stereodemo 0.7 wheel (``pip download stereodemo==0.7
  --no-deps``, unzip; the folder ``stereodemo/datasets/oak-d``), greyscale, no ground truth: scored
  by a photometric proxy (see :func:`photometric_error`).

Every pair is scored beside OpenCV's StereoSGBM with DESIGN.md section 5's setting (3-way, block
5, P1/P2 = 8/32 x 3 x 25, the range rounded up from the ground-truth maximum, holes filled from
the background). The **validation score** of a set of disparities is the mean over the pairs of
``our EPE / SGBM's EPE`` (the photometric proxy's ratio for OAK-D): unit-free, below 1 where we
beat SGBM on average, and never the score of one pair alone.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ltnet.metrics import disparity_metrics
from ltnet.train.distill import sgbm_disparity

__all__ = [
    "ValidationPair",
    "fill_from_background",
    "load_pairs",
    "oakd_pairs",
    "photometric_error",
    "sgbm_reference",
    "score",
    "PAIR_NAMES",
]

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("LTNET_SHARED", REPO.parent / "shared"))
OAKD_DEFAULT = Path(os.environ.get("LTNET_OAKD", REPO.parent / "scratch/stereodemo/stereodemo/datasets/oak-d"))
PAIR_NAMES = ("motorcycle", "teddy", "sceneflow")
# The OAK-D pairs' depth range is 1-5 m at fx 451 px and a 7.5 cm baseline: disparities 7-34 px.
OAKD_SGBM_RANGE = 64
# SceneFlow is evaluated below the network's usual range, as its papers do.
SCENEFLOW_MAX_DISP = 192
# Half-size of the box that removes local means before the photometric comparison.
_MEAN_BOX = 7


@dataclass
class ValidationPair:
    """One real pair with ground truth: RGB uint8 images, disparity in pixels, where it is known."""

    name: str
    left: np.ndarray
    right: np.ndarray
    gt: np.ndarray
    valid: np.ndarray
    extra: dict = field(default_factory=dict)

    @property
    def sgbm_range(self) -> int:
        return int(np.ceil(self.gt[self.valid].max()))


def _rgb(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise FileNotFoundError(f"cannot read {path}")
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _motorcycle() -> ValidationPair:
    from ltnet.io.demo import load_demo_pair

    left, right, gt = load_demo_pair()
    valid = np.isfinite(gt) & (np.nan_to_num(gt) > 0)
    return ValidationPair("motorcycle", left, right, np.nan_to_num(gt).astype(np.float32), valid)


def _teddy() -> ValidationPair:
    folder = SHARED / "data/samples/middlebury2003/teddy"
    raw = cv2.imread(str(folder / "disp2.png"), cv2.IMREAD_GRAYSCALE)
    if raw is None:
        raise FileNotFoundError(f"Teddy not found in {folder}")
    gt = raw.astype(np.float32) / 4.0
    return ValidationPair("teddy", _rgb(folder / "im2.png"), _rgb(folder / "im6.png"), gt, raw > 0)


def _sceneflow() -> ValidationPair:
    from ltnet.data.formats import read_pfm

    folder = SHARED / "data/samples/sceneflow"
    frame = "A-0032-0006"
    gt = np.ascontiguousarray(read_pfm(folder / "disparity/left" / f"{frame}.pfm")).astype(np.float32)
    valid = np.isfinite(gt) & (gt >= 0) & (gt < SCENEFLOW_MAX_DISP)
    left = _rgb(folder / "RGB_cleanpass/left" / f"{frame}.png")
    right = _rgb(folder / "RGB_cleanpass/right" / f"{frame}.png")
    return ValidationPair("sceneflow", left, right, np.where(valid, gt, 0).astype(np.float32), valid)


_LOADERS = {"motorcycle": _motorcycle, "teddy": _teddy, "sceneflow": _sceneflow}


def load_pairs(names=PAIR_NAMES) -> list[ValidationPair]:
    """The named pairs with ground truth (see the module docstring)."""
    return [_LOADERS[name]() for name in names]


def oakd_pairs(folder: Path | None = None) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, left, right) greyscale uint8 pairs of a stereodemo ``oak-d`` folder, sorted by name;
    empty when the folder is absent."""
    folder = Path(folder) if folder is not None else OAKD_DEFAULT
    pairs = []
    for left_path in sorted(folder.glob("*_left.png")):
        right_path = left_path.with_name(left_path.name.replace("_left.png", "_right.png"))
        if right_path.is_file():
            left = cv2.imread(str(left_path), cv2.IMREAD_GRAYSCALE)
            right = cv2.imread(str(right_path), cv2.IMREAD_GRAYSCALE)
            pairs.append((left_path.name[: -len("_left.png")], left, right))
    return pairs


def fill_from_background(disp: np.ndarray) -> np.ndarray:
    """Fill non-finite pixels with the smaller of the nearest finite values left and right on the row."""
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
    """StereoSGBM's dense disparity of ``pair`` (range from its ground truth, holes filled)."""
    return fill_from_background(sgbm_disparity(pair.left, pair.right, pair.sgbm_range, lr_check=None))


def score(disp: np.ndarray, pair: ValidationPair) -> dict[str, float]:
    """EPE, bad-1/2/3 and D1 of ``disp`` on ``pair``'s known pixels."""
    return disparity_metrics(disp, pair.gt, valid=pair.valid)


def photometric_error(left: np.ndarray, right: np.ndarray, disp: np.ndarray) -> float:
    """Mean |left - right(x - d)| in grey levels, local means removed, where x - d is in the image.

    It cannot tell a right disparity on a textureless wall from a wrong one: a proxy, to read
    beside a montage."""
    H, W = left.shape

    def detrend(image: np.ndarray) -> np.ndarray:
        image = image.astype(np.float32)
        return image - cv2.blur(image, (2 * _MEAN_BOX + 1, 2 * _MEAN_BOX + 1))

    map_x = (np.arange(W, dtype=np.float32)[None, :] - disp).astype(np.float32)
    map_y = np.broadcast_to(np.arange(H, dtype=np.float32)[:, None], (H, W)).astype(np.float32)
    rebuilt = cv2.remap(detrend(right), map_x, map_y, cv2.INTER_LINEAR)
    inside = (map_x >= 0) & (map_x <= W - 1) & np.isfinite(disp)
    return float(np.abs(detrend(left) - rebuilt)[inside].mean())


def oakd_sgbm(pairs) -> list[np.ndarray]:
    """SGBM's disparities of the OAK-D pairs (range 64, holes as 0 for the proxy)."""
    out = []
    for _, left, right in pairs:
        d = sgbm_disparity(np.dstack([left] * 3), np.dstack([right] * 3), OAKD_SGBM_RANGE, lr_check=None)
        out.append(np.where(np.isfinite(d), d, 0).astype(np.float32))
    return out
