"""Accuracy of LTNet weights on the real validation pairs, beside OpenCV StereoSGBM.

    python -m bench.accuracy                          # the shipped default weights
    python -m bench.accuracy --weights runs/x/final.pt --pairs teddy --json out.json

The pairs are :mod:`ltnet.train.validation`'s: Motorcycle (Middlebury 2014, full size as scikit-image
ships it), Teddy (Middlebury 2003, quarter size) and the SceneFlow sample frame. LTNet runs
through StereoMatcher in fp32 and bf16. SGBM is :mod:`ltnet.sgbm`'s setting: 3-way, block 5,
P1/P2 = 8/32 x 3 x 25, the disparity range rounded up from the ground-truth maximum, holes filled
from the background (the smaller of the nearest valid disparities to the left and right on the
row). Metrics: EPE, bad-1/2/3 (%), D1 (%), on every pixel with ground truth; time of one call
after a warm-up.
"""

from __future__ import annotations

import time

from ltnet.inference import StereoMatcher
from ltnet.precision import bf16_inference_supported
from ltnet.train.validation import PAIR_NAMES, load_pairs, pair_metrics, sgbm_reference

from .harness import add_max_disp, add_threads, add_weights, new_parser, print_table, write_json


def main(argv: list[str] | None = None) -> None:
    parser = new_parser(__doc__)
    add_weights(parser)
    parser.add_argument("--pairs", nargs="+", default=list(PAIR_NAMES), choices=PAIR_NAMES, help="validation pairs")
    add_max_disp(parser)
    add_threads(parser, omitted="the process's setting")
    parser.add_argument("--scales", type=float, nargs="+", default=[1.0, 1.25], help="StereoMatcher scales to score")
    args = parser.parse_args(argv)
    rows = []

    def add(pair, name, disp, seconds):
        m = pair_metrics(disp, pair)
        rows.append(
            {
                "pair": pair.name,
                "method": name,
                **{k: m[k] for k in ("epe", "bad1", "bad2", "bad3", "d1")},
                "pixels": m["pixels"],
                "seconds": seconds,
            }
        )

    matchers = {
        f"{p}" if s == 1 else f"{p} scale {s:g}": StereoMatcher(
            args.weights, max_disp=args.max_disp, precision=p, threads=args.threads, scale=s
        )
        for s in args.scales
        for p in ("fp32", "bf16")
        if p == "fp32" or bf16_inference_supported()  # oneDNN refuses bf16 on AVX2-only CPUs
    }
    for pair in load_pairs(args.pairs):
        for precision, matcher in matchers.items():
            matcher.compute(pair.left, pair.right)  # warm-up
            start = time.perf_counter()
            disp = matcher.compute(pair.left, pair.right)
            add(pair, f"LTNet {precision}", disp, time.perf_counter() - start)
        start = time.perf_counter()
        sgbm = sgbm_reference(pair)
        add(pair, f"StereoSGBM (range {pair.sgbm_range})", sgbm, time.perf_counter() - start)
    print(f"weights {args.weights or 'default'}, max_disp {args.max_disp}")
    print_table(
        rows,
        [
            ("pair", "pair", ""),
            ("method", "method", ""),
            ("epe", "EPE px", ".2f"),
            ("bad1", "bad-1 %", ".1f"),
            ("bad2", "bad-2 %", ".1f"),
            ("bad3", "bad-3 %", ".1f"),
            ("d1", "D1 %", ".1f"),
            ("seconds", "time s", ".2f"),
        ],
    )
    write_json(args.json, {"weights": args.weights, "rows": rows}, threads=args.threads)


if __name__ == "__main__":
    main()
