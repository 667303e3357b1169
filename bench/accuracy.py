"""Accuracy of LTNet weights on the real Motorcycle pair, beside OpenCV StereoSGBM.

    python -m bench.accuracy                          # the shipped default weights
    python -m bench.accuracy --weights runs/x/final.pt --json out.json

The pair is Middlebury 2014 Motorcycle as scikit-image ships it (skimage.data.stereo_motorcycle,
full size, ground truth where finite). LTNet runs through StereoMatcher in fp32 and bf16. SGBM is
DESIGN.md section 5's setting: 3-way, block 5, P1/P2 = 8/32 x 3 x 25, the disparity range rounded up
from the ground-truth maximum, holes filled from the background (the smaller of the nearest valid
disparities to the left and right on the row). Metrics: EPE, bad-1/2/3 (%), D1 (%), on every pixel
with ground truth.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ltnet.inference import StereoMatcher
from ltnet.io.demo import load_demo_pair
from ltnet.metrics import disparity_metrics
from ltnet.train.distill import sgbm_disparity

from ._timing import machine_info, print_table, write_json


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


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--weights", default=None, help="LTNet weights (default: the shipped ones)")
    parser.add_argument("--max-disp", type=int, default=192)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    left, right, gt = load_demo_pair()
    valid = np.isfinite(gt) & (np.nan_to_num(gt) > 0)
    rows = []

    def add(name, disp, seconds):
        m = disparity_metrics(disp, np.nan_to_num(gt), valid=valid)
        rows.append({"method": name, **{k: m[k] for k in ("epe", "bad1", "bad2", "bad3", "d1")},
                     "pixels": m["pixels"], "seconds": seconds})

    for precision in ("fp32", "bf16"):
        matcher = StereoMatcher(args.weights, max_disp=args.max_disp, precision=precision, threads=args.threads)
        matcher.compute(left, right)  # warm-up
        start = time.perf_counter()
        disp = matcher.compute(left, right)
        add(f"LTNet {precision}", disp, time.perf_counter() - start)
    range_px = int(np.ceil(np.nanmax(gt[valid])))
    start = time.perf_counter()
    sgbm = fill_from_background(sgbm_disparity(left, right, range_px, lr_check=None))
    add(f"StereoSGBM (range {range_px})", sgbm, time.perf_counter() - start)
    print(f"Motorcycle {left.shape[1]}x{left.shape[0]}, weights {args.weights or 'default'}, max_disp {args.max_disp}")
    print_table(rows, [("method", "method", ""), ("epe", "EPE px", ".2f"), ("bad1", "bad-1 %", ".1f"),
                       ("bad2", "bad-2 %", ".1f"), ("bad3", "bad-3 %", ".1f"), ("d1", "D1 %", ".1f"),
                       ("seconds", "time s", ".2f")])
    write_json(args.json, {"machine": machine_info(), "weights": args.weights, "rows": rows})


if __name__ == "__main__":
    main()
