"""How well ``StereoMatcher.compute(..., return_confidence=True)`` ranks its own errors.

    python -m bench.confidence                          # the shipped weights, "auto" (bf16 on AMX)
    python -m bench.confidence --weights W --precision fp32 --json out.json

On the validation pairs with ground truth (Motorcycle, Teddy, the SceneFlow frame:
:mod:`ltnet.train.validation`), for the confidence and for each of its two cues alone
(:data:`ltnet.confidence.CUES`): the EPE of the more confident half of the pixels against the
rest (the ratio: how much worse the less confident half is), and the sparsification curve: the EPE
of the pixels kept when only the most confident fraction is kept, beside the oracle that keeps
the pixels of lowest true error (the best any confidence could do). AUC: the mean of the curve
over the fractions; lower is better, the oracle's is the floor.
"""

from __future__ import annotations

import numpy as np
import torch

from ltnet.confidence import CUES, confidence_from_views
from ltnet.inference import StereoMatcher, _fill_network_input, _prepare_image
from ltnet.train.validation import load_pairs

from .harness import add_max_disp, add_precision, add_threads, add_weights, new_parser, print_table, write_json

KEPT_FRACTIONS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)


def views_of(matcher: StereoMatcher, left: np.ndarray, right: np.ndarray) -> dict[str, torch.Tensor]:
    """The network's two-view outputs for one pair, cropped to it, as ``compute`` runs it."""
    left_rgb, right_rgb = _prepare_image("left", left), _prepare_image("right", right)
    height, width = left_rgb.shape[:2]
    padded = matcher.padded_size(height, width)
    x_left, x_right = torch.empty((1, 3) + padded), torch.empty((1, 3) + padded)
    _fill_network_input(x_left, left_rgb)
    _fill_network_input(x_right, right_rgb)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=matcher.precision == "bf16"):
        views = matcher.network.forward_views(x_left, x_right)
    return {"height": height, "width": width, **views}


def sparsification(error: np.ndarray, order: np.ndarray) -> list[float]:
    """EPE of the first ``f`` of the pixels in ``order`` for each kept fraction ``f``."""
    ranked = error[order]
    return [float(ranked[: max(1, round(f * ranked.size))].mean()) for f in KEPT_FRACTIONS]


def main(argv: list[str] | None = None) -> None:
    parser = new_parser(__doc__)
    add_weights(parser)
    add_precision(parser, "auto")
    add_max_disp(parser)
    add_threads(parser, 2)
    args = parser.parse_args(argv)

    torch.set_num_threads(args.threads)
    matcher = StereoMatcher(args.weights, max_disp=args.max_disp, precision=args.precision)
    rows, curves = [], {}
    for pair in load_pairs():
        views = views_of(matcher, pair.left, pair.right)
        h, w = views.pop("height"), views.pop("width")
        disp = views["disp"][0, 0, :h, :w].float().numpy()
        error = np.abs(disp - pair.gt)[pair.valid]
        oracle = sparsification(error, np.argsort(error, kind="stable"))
        curves[pair.name] = {"oracle": oracle}
        for cue in CUES:
            confidence = confidence_from_views(views, cue)[0, 0, :h, :w].numpy()[pair.valid]
            order = np.argsort(-confidence, kind="stable")
            curve = sparsification(error, order)
            half = order[: error.size // 2]
            rest = np.ones(error.size, bool)
            rest[half] = False
            curves[pair.name][cue] = curve
            rows.append(
                {
                    "pair": pair.name,
                    "cue": cue,
                    "epe_all": float(error.mean()),
                    "epe_confident_half": float(error[half].mean()),
                    "epe_rest": float(error[rest].mean()),
                    "ratio": float(error[rest].mean() / max(error[half].mean(), 1e-9)),
                    "epe_top_30": curve[2],
                    "auc": float(np.mean(curve)),
                    "oracle_auc": float(np.mean(oracle)),
                }
            )
    print(f"{matcher.precision}, max_disp {args.max_disp}, weights {args.weights or 'shipped'}")
    print_table(
        rows,
        [
            ("pair", "pair", ""),
            ("cue", "cue", ""),
            ("epe_all", "EPE all px", ".2f"),
            ("epe_confident_half", "confident half", ".2f"),
            ("epe_rest", "rest", ".2f"),
            ("ratio", "rest / confident", ".1f"),
            ("epe_top_30", "EPE of top 30 %", ".2f"),
            ("auc", "AUC", ".2f"),
            ("oracle_auc", "oracle AUC", ".2f"),
        ],
    )
    write_json(
        args.json,
        {
            "weights": args.weights,
            "precision": matcher.precision,
            "kept_fractions": KEPT_FRACTIONS,
            "rows": rows,
            "curves": curves,
        },
        threads=args.threads,
    )


if __name__ == "__main__":
    main()
