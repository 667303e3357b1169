"""The synthetic generators side by side: speed, disparity distribution, occlusions, texture detail.

    python -m bench.synthetic                                   # v1 ("layers") and v2, 256x512
    python -m bench.synthetic --pairs 32 --json out.json
    python -m bench.synthetic --montage docs/synthetic_v2.jpg   # 8 v2 pairs: left, right, disparity
    python -m bench.synthetic --arg layout=outdoor --arg materials=diffuse   # a v2 variant

Per generator, over ``--pairs`` seeds (one thread, CPU time of ``generate``, after warm-up pairs
that also fill the texture caches): the median render time per pair; the deciles of the left
disparity as fractions of max_disp; the fraction of left pixels occluded in the right view
(1 - nocc); the 1 px-shift texture measure of tests/data/test_synthetic.py (mean |right_clean sampled
1 px off the ground truth - left_clean| over non-occluded pixels, median over pairs), over all
such pixels and over those off the sky (disparity > 0).
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import cv2
import numpy as np

from ltnet.data.synthetic import SyntheticConfig, SyntheticStereo
from ltnet.train.config import parse_key_value
from ltnet.visualize import colorize_disparity

from .harness import add_max_disp, new_parser, print_table, write_json


def shift_detail(pair: dict, shift: float = 1.0) -> tuple[float, float]:
    """Mean change of the clean right image sampled ``shift`` px off the ground truth, against
    the clean left image: over non-occluded pixels, and over those with disparity > 0."""
    H, W = pair["disp"].shape
    columns = np.arange(W, dtype=np.float32)[None, :] - pair["disp"] - np.float32(shift)
    rows = np.repeat(np.arange(H, dtype=np.float32)[:, None], W, 1)
    warped = cv2.remap(pair["right_clean"], columns, rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    change = np.abs(warped - pair["left_clean"]).mean(-1)
    nocc = pair["nocc"]
    textured = nocc & (pair["disp"] > 0)
    return float(change[nocc].mean()), float(change[textured].mean()) if textured.any() else float("nan")


def profile(name: str, config: SyntheticConfig, seeds: range) -> dict:
    generator = SyntheticStereo(config)
    for seed in range(1000, 1003):  # warm-up: texture caches, pyramids
        generator.generate(seed)
    times, disps, occluded, detail_all, detail_textured = [], [], [], [], []
    for seed in seeds:
        start = time.process_time()
        pair = generator.generate(seed)
        times.append(time.process_time() - start)
        disps.append(pair["disp"].ravel() / config.max_disp)
        occluded.append(1 - pair["nocc"].mean())
        a, t = shift_detail(pair)
        detail_all.append(a)
        detail_textured.append(t)
    d = np.concatenate(disps)
    return {
        "generator": name,
        "median_ms": 1e3 * float(np.median(times)),
        "max_ms": 1e3 * float(np.max(times)),
        "deciles": [float(q) for q in np.quantile(d, np.linspace(0.1, 0.9, 9))],
        "above_0.7": float((d > 0.7).mean()),
        "below_0.2": float((d < 0.2).mean()),
        "occluded": float(np.mean(occluded)),
        "detail_1px": float(np.median(detail_all)),
        "detail_1px_textured": float(np.nanmedian(detail_textured)),
    }


def montage(config: SyntheticConfig, seeds: Sequence[int], path: str, scale: float = 0.5) -> None:
    """One row per pair: left, right, left disparity (turbo, 0..max_disp), as a JPEG or PNG."""
    generator = SyntheticStereo(config)
    rows = []
    for seed in seeds:
        pair = generator.generate(seed)
        cells = [
            np.rint(pair["left"] * 255).astype(np.uint8),
            np.rint(pair["right"] * 255).astype(np.uint8),
            colorize_disparity(pair["disp"], vmax=config.max_disp),
        ]
        row = np.concatenate(
            [c for cell in cells for c in (cell, np.full((cell.shape[0], 4, 3), 255, np.uint8))][:-1], 1
        )
        rows += [row, np.full((4, row.shape[1], 3), 255, np.uint8)]
    image = np.concatenate(rows[:-1], 0)
    image = cv2.resize(image, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    cv2.imwrite(path, cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 80])
    print(f"wrote {path}")


def main(argv: list[str] | None = None) -> None:
    parser = new_parser(__doc__)
    parser.add_argument("--pairs", type=int, default=16, help="seeds per generator")
    parser.add_argument("--size", type=int, nargs=2, default=(256, 512), metavar=("H", "W"), help="pair size")
    add_max_disp(parser, 192.0, type=float, help="the generators' largest disparity in pixels")
    parser.add_argument(
        "--arg",
        action="append",
        type=parse_key_value,
        default=None,
        metavar="KEY=VALUE",
        help="a SyntheticConfig field for v2, as --dataset-arg takes it (repeatable)",
    )
    parser.add_argument("--montage", default=None, metavar="PATH", help="write a montage of 8 v2 pairs here and stop")
    parser.add_argument("--montage-seeds", type=int, nargs="+", default=list(range(8)), help="the montage's seeds")
    args = parser.parse_args(argv)
    v2_args = dict(args.arg or ())  # a None default: the help shows no empty default
    cv2.setNumThreads(1)
    base = dict(height=args.size[0], width=args.size[1], max_disp=args.max_disp)
    v2 = SyntheticConfig(**base, scene="v2", **v2_args)
    if args.montage:
        montage(v2, args.montage_seeds, args.montage)
        return
    seeds = range(args.pairs)
    rows = [profile("v1 layers", SyntheticConfig(**base), seeds), profile("v2 " + v2.layout, v2, seeds)]
    for row in rows:
        row["deciles_text"] = " ".join(f"{q:.2f}" for q in row["deciles"])
    print_table(
        rows,
        [
            ("generator", "generator", ""),
            ("median_ms", "ms/pair", ".0f"),
            ("max_ms", "max ms", ".0f"),
            ("deciles_text", "disparity deciles / max_disp", ""),
            ("above_0.7", ">0.7", ".3f"),
            ("below_0.2", "<0.2", ".3f"),
            ("occluded", "occluded", ".3f"),
            ("detail_1px", "1px detail", ".4f"),
            ("detail_1px_textured", "1px detail off sky", ".4f"),
        ],
    )
    write_json(
        args.json,
        {
            "size": args.size,
            "max_disp": args.max_disp,
            "pairs": args.pairs,
            "v2_args": v2_args,
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()
