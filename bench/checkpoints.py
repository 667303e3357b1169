"""Score training checkpoints on the validation set, to choose the one to ship.

    python -m bench.checkpoints runs/x/ema_step_*.pt --json scores.json --montage m.png
    python -m bench.checkpoints ltnet/weights/ltnet_default.pt --bf16

The set and its score are :mod:`ltnet.train.validation`'s: Motorcycle, Teddy and the SceneFlow frame
(EPE, bad-3 against the ground truth) and the OAK-D pairs (photometric proxy; ``--oakd DIR`` or
``$LTNET_OAKD``, skipped when absent). The **score** of a checkpoint is the mean over the four
of its error divided by StereoSGBM's: below 1 where it beats SGBM on average. A pair whose
ground truth reaches beyond ``--max-disp`` is left out, with a line that says so (weights for a
64 px search are scored on Motorcycle, Teddy and OAK-D). The montage shows, per OAK-D pair, the
left image, each checkpoint's disparity and SGBM's on one colour scale.
"""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np

from ltnet.train.validation import load_pairs, oakd_pairs, score_weights, sgbm_references
from ltnet.visualize import colorize_disparity

from .harness import add_max_disp, add_threads, new_parser, print_table, write_json


def _label(path: str) -> str:
    match = re.search(r"step_0*(\d+)", Path(path).name)
    prefix = "ema " if Path(path).name.startswith("ema_") else ""
    return f"{Path(path).parent.name}@{prefix}{match.group(1)}" if match else str(path)


def main(argv: list[str] | None = None) -> None:
    parser = new_parser(__doc__)
    parser.add_argument("weights", nargs="+", help="checkpoints or weight files (ours or published)")
    parser.add_argument(
        "--oakd",
        type=Path,
        default=None,
        metavar="DIR",
        help="a stereodemo oak-d folder (omitted: $LTNET_OAKD or the scratch copy)",
    )
    parser.add_argument("--bf16", action="store_true", help="also score the pairs in bf16")
    add_max_disp(parser)
    parser.add_argument("--scale", type=float, default=1.0, help="StereoMatcher's scale")
    add_threads(parser, omitted="the process's setting")
    parser.add_argument("--montage", default=None, metavar="PATH", help="write the OAK-D montage here")
    args = parser.parse_args(argv)

    oakd = oakd_pairs(args.oakd)
    pairs = []
    for pair in load_pairs():
        reach = float(pair.gt[pair.valid].max())
        if reach > args.max_disp:
            print(f"  {pair.name} left out: its ground truth reaches {reach:.0f} px, beyond --max-disp {args.max_disp}")
        else:
            pairs.append(pair)
    refs = sgbm_references(pairs, oakd)
    sgbm_row = {"weights": "StereoSGBM", "score": 1.0, **({"oakd": refs.oakd_error} if oakd else {})}
    for name, m in refs.metrics.items():
        sgbm_row[f"{name}_epe"], sgbm_row[f"{name}_bad3"] = m["epe"], m["bad3"]
    rows, columns = [], []
    for weights in args.weights:
        row = {"weights": _label(weights), "path": str(weights)}
        result = score_weights(
            weights, refs, max_disp=args.max_disp, threads=args.threads, bf16=args.bf16, scale=args.scale
        )
        row.update(result.metrics)
        if oakd:
            columns.append(result.oakd_disps)
        rows.append(row)
        print(f"  {row['weights']}: score {row['score']:.3f}", flush=True)
    table = [("weights", "weights", ""), ("score", "score (vs SGBM)", ".3f")]
    for pair in refs.pairs:
        table += [(f"{pair.name}_epe", f"{pair.name} EPE", ".2f"), (f"{pair.name}_bad3", "bad-3 %", ".1f")]
        if args.bf16:
            table += [(f"{pair.name}_epe_bf16", "bf16 EPE", ".2f")]
    if oakd:
        table += [("oakd", "OAK-D photometric", ".2f")]
    print_table([sgbm_row, *rows], table)
    write_json(args.json, {"sgbm": sgbm_row, "rows": rows}, threads=args.threads)
    if args.montage and oakd:
        scale = 40.0  # px: the OAK-D range, so every panel shares one colour map
        tiles = []
        for i, (_name, left, _) in enumerate(oakd):
            panels = [cv2.cvtColor(left, cv2.COLOR_GRAY2BGR)]
            panels += [colorize_disparity(disps[i], vmax=scale)[..., ::-1] for disps in columns]
            panels.append(colorize_disparity(refs.oakd_disps[i], vmax=scale)[..., ::-1])
            tiles.append(cv2.resize(np.hstack(panels), None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))
        cv2.imwrite(args.montage, np.vstack(tiles))
        print(
            f"montage: {args.montage} (rows: {', '.join(n for n, _, _ in oakd)}; columns: left, "
            f"{', '.join(r['weights'] for r in rows)}, SGBM)"
        )


if __name__ == "__main__":
    main()
