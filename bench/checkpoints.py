"""Score training checkpoints on the validation set, to choose the one to ship.

    python -m bench.checkpoints runs/x/ema_step_*.pt --json scores.json --montage m.png
    python -m bench.checkpoints ltnet/weights/ltnet_default.pt --bf16

The set and its score are :mod:`bench.validation`'s: Motorcycle, Teddy and the SceneFlow frame
(EPE, bad-3 against the ground truth) and the OAK-D pairs (photometric proxy; ``--oakd DIR`` or
``$LTNET_OAKD``, skipped when absent). The **score** of a checkpoint is the mean over the four
of its error divided by StereoSGBM's: below 1 where it beats SGBM on average. The montage shows,
per OAK-D pair, the left image, each checkpoint's disparity and SGBM's on one colour scale.
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import cv2
import numpy as np

from ltnet.inference import StereoMatcher
from ltnet.visualize import colorize_disparity

from ._timing import machine_info, machine_record, print_table, write_json
from .validation import load_pairs, oakd_pairs, oakd_sgbm, photometric_error, score, sgbm_reference


def _label(path: str) -> str:
    match = re.search(r"step_0*(\d+)", Path(path).name)
    prefix = "ema " if Path(path).name.startswith("ema_") else ""
    return f"{Path(path).parent.name}@{prefix}{match.group(1)}" if match else str(path)


def references(oakd: list) -> dict:
    """SGBM's scores on every pair: the denominators of the validation score."""
    pairs = load_pairs()
    sgbm = {p.name: score(sgbm_reference(p), p) for p in pairs}
    out = {"pairs": pairs, "sgbm": sgbm}
    if oakd:
        disps = oakd_sgbm(oakd)
        out["oakd_disps"] = disps
        out["sgbm_oakd"] = float(np.mean([photometric_error(l, r, d) for (_, l, r), d in zip(oakd, disps)]))
    return out


def score_weights(
    weights, refs: dict, oakd: list, *, max_disp: int = 192, threads=None, bf16: bool = False, scale: float = 1.0
) -> dict:
    """One row: per-pair EPE / bad-3 (fp32, and bf16 with ``bf16``), the OAK-D proxy, the score."""
    row: dict = {}
    ratios = []
    for precision in ("fp32", "bf16") if bf16 else ("fp32",):
        matcher = StereoMatcher(weights, max_disp=max_disp, precision=precision, threads=threads, scale=scale)
        suffix = "" if precision == "fp32" else "_bf16"
        for pair in refs["pairs"]:
            m = score(matcher.compute(pair.left, pair.right), pair)
            row[f"{pair.name}_epe{suffix}"], row[f"{pair.name}_bad3{suffix}"] = m["epe"], m["bad3"]
            if precision == "fp32":
                ratios.append(m["epe"] / refs["sgbm"][pair.name]["epe"])
        if precision == "fp32" and oakd:
            disps = [matcher.compute(l, r) for _, l, r in oakd]
            row["oakd"] = float(np.mean([photometric_error(l, r, d) for (_, l, r), d in zip(oakd, disps)]))
            row["_oakd_disps"] = disps
            ratios.append(row["oakd"] / refs["sgbm_oakd"])
    row["score"] = float(np.mean(ratios))
    return row


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("weights", nargs="+", help="checkpoints or weight files (ours or published)")
    parser.add_argument("--oakd", type=Path, default=None, help="a stereodemo oak-d folder")
    parser.add_argument("--bf16", action="store_true", help="also score the pairs in bf16")
    parser.add_argument("--max-disp", type=int, default=192)
    parser.add_argument("--scale", type=float, default=1.0, help="StereoMatcher's scale (default 1)")
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--json", default=None)
    parser.add_argument("--montage", default=None, help="write the OAK-D montage here")
    args = parser.parse_args(argv)

    oakd = oakd_pairs(args.oakd)
    refs = references(oakd)
    sgbm_row = {"weights": "StereoSGBM", "score": 1.0, **({"oakd": refs["sgbm_oakd"]} if oakd else {})}
    for name, m in refs["sgbm"].items():
        sgbm_row[f"{name}_epe"], sgbm_row[f"{name}_bad3"] = m["epe"], m["bad3"]
    rows, columns = [], []
    for weights in args.weights:
        row = {"weights": _label(weights), "path": str(weights)}
        row.update(
            score_weights(
                weights, refs, oakd, max_disp=args.max_disp, threads=args.threads, bf16=args.bf16, scale=args.scale
            )
        )
        if "_oakd_disps" in row:
            columns.append(row.pop("_oakd_disps"))
        rows.append(row)
        print(f"  {row['weights']}: score {row['score']:.3f}", flush=True)
    table = [("weights", "weights", ""), ("score", "score (vs SGBM)", ".3f")]
    for pair in refs["pairs"]:
        table += [(f"{pair.name}_epe", f"{pair.name} EPE", ".2f"), (f"{pair.name}_bad3", "bad-3 %", ".1f")]
        if args.bf16:
            table += [(f"{pair.name}_epe_bf16", "bf16 EPE", ".2f")]
    if oakd:
        table += [("oakd", "OAK-D photometric", ".2f")]
    print_table([sgbm_row, *rows], table)
    record = {"machine": machine_info(), "machine_record": machine_record(args.threads), "sgbm": sgbm_row, "rows": rows}
    write_json(args.json, record)
    if args.montage and oakd:
        scale = 40.0  # px: the OAK-D range, so every panel shares one colour map
        tiles = []
        for i, (_name, left, _) in enumerate(oakd):
            panels = [cv2.cvtColor(left, cv2.COLOR_GRAY2BGR)]
            panels += [colorize_disparity(disps[i], vmax=scale)[..., ::-1] for disps in columns]
            panels.append(colorize_disparity(refs["oakd_disps"][i], vmax=scale)[..., ::-1])
            tiles.append(cv2.resize(np.hstack(panels), None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))
        cv2.imwrite(args.montage, np.vstack(tiles))
        print(
            f"montage: {args.montage} (rows: {', '.join(n for n, _, _ in oakd)}; columns: left, "
            f"{', '.join(r['weights'] for r in rows)}, SGBM)"
        )


if __name__ == "__main__":
    main()
