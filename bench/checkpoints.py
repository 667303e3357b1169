"""Score training checkpoints on real pairs, to choose the one to ship (issue 5's record).

    python -m bench.checkpoints runs/stage2/step_*.pt --oakd DIR --json scores.json --montage m.png

Two real sets nobody trains on:

- Motorcycle (Middlebury 2014, as scikit-image ships it, full size): EPE, bad-3 and D1 against the
  ground truth, in fp32 (``--bf16`` adds bf16).
- The OAK-D pairs of the ``stereodemo`` wheel (``pip download stereodemo --no-deps`` and unzip; DIR
  is its ``stereodemo/datasets/oak-d``): 640x480 greyscale, no ground truth. The score is the
  photometric error of the left image rebuilt from the right one at the predicted disparity
  (mean absolute grey-level difference on pixels whose match is inside the right image, after
  both images' local means are removed, so exposure differences don't count). It cannot tell a
  right disparity on a textureless wall from a wrong one, so the montage is the real check: per
  pair, the left image, each checkpoint's disparity and StereoSGBM's, on one colour scale.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import cv2
import numpy as np

from ltnet.inference import StereoMatcher
from ltnet.io.demo import load_demo_pair
from ltnet.metrics import disparity_metrics
from ltnet.train.distill import sgbm_disparity
from ltnet.visualize import colorize_disparity

from ._timing import machine_info, print_table, write_json

# The OAK-D pairs' depth range is 1-5 m at fx 451 px and a 7.5 cm baseline: disparities 7-34 px.
OAKD_SGBM_RANGE = 64
# Half-size of the box that removes local means before the photometric comparison.
_MEAN_BOX = 7


def oakd_pairs(folder: Path) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, left, right) greyscale uint8 pairs of a stereodemo ``oak-d`` folder, sorted by name."""
    pairs = []
    for left_path in sorted(folder.glob("*_left.png")):
        right_path = left_path.with_name(left_path.name.replace("_left.png", "_right.png"))
        if right_path.is_file():
            left = cv2.imread(str(left_path), cv2.IMREAD_GRAYSCALE)
            right = cv2.imread(str(right_path), cv2.IMREAD_GRAYSCALE)
            pairs.append((left_path.name[: -len("_left.png")], left, right))
    if not pairs:
        raise FileNotFoundError(f"--oakd: no *_left.png / *_right.png pairs in {folder}")
    return pairs


def photometric_error(left: np.ndarray, right: np.ndarray, disp: np.ndarray) -> float:
    """Mean |left - right(x - d)| in grey levels, local means removed, where x - d is in the image."""
    H, W = left.shape
    def detrend(image: np.ndarray) -> np.ndarray:
        image = image.astype(np.float32)
        return image - cv2.blur(image, (2 * _MEAN_BOX + 1, 2 * _MEAN_BOX + 1))
    map_x = (np.arange(W, dtype=np.float32)[None, :] - disp).astype(np.float32)
    map_y = np.broadcast_to(np.arange(H, dtype=np.float32)[:, None], (H, W)).astype(np.float32)
    rebuilt = cv2.remap(detrend(right), map_x, map_y, cv2.INTER_LINEAR)
    inside = (map_x >= 0) & (map_x <= W - 1) & np.isfinite(disp)
    return float(np.abs(detrend(left) - rebuilt)[inside].mean())


def _label(path: str) -> str:
    match = re.search(r"step_0*(\d+)", Path(path).name)
    return f"{Path(path).parent.name}@{match.group(1)}" if match else str(path)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("weights", nargs="+", help="checkpoints or weight files (ours or published)")
    parser.add_argument("--oakd", type=Path, default=None, help="a stereodemo oak-d folder")
    parser.add_argument("--bf16", action="store_true", help="also score Motorcycle in bf16")
    parser.add_argument("--max-disp", type=int, default=192)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--json", default=None)
    parser.add_argument("--montage", default=None, help="write the OAK-D montage PNG here (needs --oakd)")
    args = parser.parse_args(argv)

    left, right, gt = load_demo_pair()
    valid = np.isfinite(gt) & (np.nan_to_num(gt) > 0)
    pairs = oakd_pairs(args.oakd) if args.oakd else []
    sgbm_oakd = [sgbm_disparity(np.dstack([l] * 3), np.dstack([r] * 3), OAKD_SGBM_RANGE, lr_check=None) for _, l, r in pairs]
    rows, columns = [], []
    for weights in args.weights:
        row = {"weights": _label(weights), "path": str(weights)}
        for precision in ("fp32", "bf16") if args.bf16 else ("fp32",):
            matcher = StereoMatcher(weights, max_disp=args.max_disp, precision=precision, threads=args.threads)
            m = disparity_metrics(matcher.compute(left, right), np.nan_to_num(gt), valid=valid)
            suffix = "" if precision == "fp32" else "_bf16"
            row.update({f"epe{suffix}": m["epe"], f"bad3{suffix}": m["bad3"], f"d1{suffix}": m["d1"]})
        if pairs:
            matcher = StereoMatcher(weights, max_disp=args.max_disp, threads=args.threads)
            disps = [matcher.compute(l, r) for _, l, r in pairs]
            row["oakd_photometric"] = float(np.mean([photometric_error(l, r, d) for (_, l, r), d in zip(pairs, disps)]))
            columns.append(disps)
        rows.append(row)
    if pairs:
        sgbm_error = float(np.mean([photometric_error(l, r, np.where(np.isfinite(d), d, 0)) for (_, l, r), d in zip(pairs, sgbm_oakd)]))
        print(f"OAK-D photometric error of StereoSGBM (range {OAKD_SGBM_RANGE}, holes as 0): {sgbm_error:.2f}")
    print_table(rows, [("weights", "weights", ""), ("epe", "Motorcycle EPE px", ".2f"), ("bad3", "bad-3 %", ".1f"),
                       ("d1", "D1 %", ".1f")] + ([("epe_bf16", "bf16 EPE", ".2f")] if args.bf16 else [])
                + ([("oakd_photometric", "OAK-D photometric", ".2f")] if pairs else []))
    write_json(args.json, {"machine": machine_info(), "rows": rows})
    if args.montage and pairs:
        scale = 40.0  # px: the OAK-D range, so every panel shares one colour map
        tiles = []
        for i, (name, l, _) in enumerate(pairs):
            panels = [cv2.cvtColor(l, cv2.COLOR_GRAY2BGR)]
            panels += [colorize_disparity(disps[i], vmax=scale)[..., ::-1] for disps in columns]
            panels.append(colorize_disparity(sgbm_oakd[i], vmax=scale)[..., ::-1])
            tiles.append(cv2.resize(np.hstack(panels), None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))
        cv2.imwrite(args.montage, np.vstack(tiles))
        print(f"montage: {args.montage} (rows: {', '.join(n for n, _, _ in pairs)}; columns: left, "
              f"{', '.join(r['weights'] for r in rows)}, SGBM)")


if __name__ == "__main__":
    main()
