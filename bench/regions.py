"""Where the errors are: EPE and bad-3 by region on the validation pairs, beside StereoSGBM.

    python -m bench.regions                                  # the shipped weights
    python -m bench.regions --weights runs/x/ema_step_00002600.pt --scale 1.25 --json out.json

Regions, from the ground truth and the left image (each valid pixel in exactly one of the last
four; "non-occluded" is the union of the last three):

- occluded: a pixel of larger disparity lands on the same right-view column (to the nearest
  pixel), or the match falls outside the right image;
- disparity edges: within 2 px of a step in the ground truth (Canny on it), not occluded;
- low texture: the quarter of the remaining pixels with the least horizontal gradient energy
  (Sobel, 9x9 box);
- rest: textured, away from edges and occlusions.

"bad-3 points" is each region's share of the pair's bad-3 percentage: the four add up to it.

``--by disparity`` splits the valid pixels by their true disparity instead, in bins of 32 px
(0-32, 32-64, ...): where in the range the errors are (the SceneFlow frame's come from one region
near 90 px, docs/default_weights.md).

    python -m bench.regions --by disparity --pairs sceneflow --weights runs/x/final.pt
"""

from __future__ import annotations

import cv2
import numpy as np

from ltnet.inference import StereoMatcher
from ltnet.train.validation import PAIR_NAMES, ValidationPair, load_pairs, sgbm_reference

from .harness import add_max_disp, add_threads, add_weights, new_parser, print_table, write_json

REGIONS = ("occluded", "disparity edges", "low texture", "rest")
DISPARITY_BIN = 32


def occluded_from_ground_truth(gt: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Pixels whose right-view column (x - d, rounded) is taken by a pixel of larger disparity,
    or lies left of the image."""
    H, W = gt.shape
    occluded = np.zeros((H, W), dtype=bool)
    columns = np.rint(np.arange(W)[None, :] - gt).astype(np.int64)
    for y in range(H):
        taken = np.zeros(W, dtype=bool)
        for x in np.argsort(-gt[y], kind="stable"):  # nearest first: they win the column
            if not valid[y, x]:
                continue
            c = columns[y, x]
            if c < 0 or c >= W or taken[c]:
                occluded[y, x] = True
            else:
                taken[c] = True
    return occluded


def region_masks(pair: ValidationPair) -> dict[str, np.ndarray]:
    valid = pair.valid
    occluded = valid & occluded_from_ground_truth(pair.gt, valid)
    steps = cv2.Canny((np.clip(pair.gt, 0, 127.5) * 2).astype(np.uint8), 5, 10) > 0
    edges = valid & ~occluded & (cv2.dilate(steps.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0)
    grey = cv2.cvtColor(pair.left, cv2.COLOR_RGB2GRAY).astype(np.float32)
    energy = cv2.blur(np.abs(cv2.Sobel(grey, cv2.CV_32F, 1, 0)), (9, 9))
    remaining = valid & ~occluded & ~edges
    low = remaining & (energy < np.percentile(energy[remaining], 25))
    return {"occluded": occluded, "disparity edges": edges, "low texture": low, "rest": remaining & ~low}


def disparity_bins(pair: ValidationPair, width: int = DISPARITY_BIN) -> dict[str, np.ndarray]:
    """Valid pixels by true disparity, [k width, (k + 1) width) px, up to the largest present."""
    top = int(np.ceil((pair.gt[pair.valid].max() + 1e-6) / width)) if pair.valid.any() else 0
    return {
        f"{k * width}-{(k + 1) * width} px": pair.valid & (pair.gt >= k * width) & (pair.gt < (k + 1) * width)
        for k in range(top)
    }


def region_rows(pair: ValidationPair, disps: dict[str, np.ndarray], by: str = "region") -> list[dict]:
    """One row per region (``by="region"``: all, non-occluded and the four of the module
    docstring) or per true-disparity bin (``by="disparity"``: all and the bins)."""
    total = int(pair.valid.sum())
    if by == "disparity":
        regions = {"all": pair.valid, **disparity_bins(pair)}
    else:
        masks = region_masks(pair)
        regions = {"all": pair.valid, "non-occluded": pair.valid & ~masks["occluded"], **masks}
    rows = []
    for name, mask in regions.items():
        row = {"pair": pair.name, "region": name, "share": 100.0 * mask.sum() / total}
        for method, disp in disps.items():
            error = np.abs(disp - pair.gt)[mask]
            row[f"{method}_epe"] = float(error.mean()) if error.size else float("nan")
            row[f"{method}_bad3"] = 100.0 * float((error > 3).mean()) if error.size else float("nan")
            row[f"{method}_points"] = 100.0 * float((error > 3).sum()) / total
        rows.append(row)
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = new_parser(__doc__)
    add_weights(parser)
    parser.add_argument(
        "--pairs", nargs="+", default=["motorcycle", "teddy"], choices=PAIR_NAMES, help="validation pairs"
    )
    add_max_disp(parser)
    parser.add_argument("--scale", type=float, default=1.0, help="StereoMatcher's scale")
    parser.add_argument("--by", choices=("region", "disparity"), default="region", help="rows per region or per bin")
    add_threads(parser, omitted="the process's setting")
    args = parser.parse_args(argv)
    matcher = StereoMatcher(args.weights, max_disp=args.max_disp, threads=args.threads, scale=args.scale)
    rows = []
    for pair in load_pairs(args.pairs):
        disps = {"ltnet": matcher.compute(pair.left, pair.right), "sgbm": sgbm_reference(pair)}
        rows += region_rows(pair, disps, args.by)
    print(f"weights {args.weights or 'default'}, max_disp {args.max_disp}, scale {args.scale}")
    print_table(
        rows,
        [
            ("pair", "pair", ""),
            ("region", "region", ""),
            ("share", "pixels %", ".1f"),
            ("ltnet_epe", "LTNet EPE", ".2f"),
            ("ltnet_bad3", "bad-3 %", ".1f"),
            ("sgbm_epe", "SGBM EPE", ".2f"),
            ("sgbm_bad3", "bad-3 %", ".1f"),
            ("ltnet_points", "bad-3 points LTNet", ".2f"),
            ("sgbm_points", "SGBM", ".2f"),
        ],
    )
    write_json(args.json, {"weights": args.weights, "scale": args.scale, "rows": rows}, threads=args.threads)


if __name__ == "__main__":
    main()
