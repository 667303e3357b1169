"""Test-time adaptation (ltnet.adapt) on real pairs with ground truth, beside StereoSGBM.

    python -m bench.adapt                      # shipped weights, 10 / 30 / 100 steps, SGBM
    python -m bench.adapt --choices            # design choices at 30 steps (one factor at a time)
    python -m bench.adapt --choices --only lr=1e-4,anchors=0 --pairs teddy --json out.json

Pairs: Motorcycle (Middlebury 2014 as scikit-image ships it, 741 x 500, ground truth where
finite) and Teddy (Middlebury 2003 quarter size, 450 x 375, ``disp2.png`` / 4, 0 = unknown,
from the shared data folder). Ground truth only scores; adaptation never sees it (the SGBM
row's search range comes from it, as in ``bench.accuracy``; the SGBM anchors of the adaptation
take theirs from the network's own starting prediction, ``ltnet.sgbm.sgbm_anchors``).

The steps table runs one adaptation of the longest step count and reads the shorter ones off
its callback: the weights after k updates are what ``adapt_to_pair(steps=k)`` would end with,
and the guard's choice among the first k + 1 weights is replayed from the check values. Scores:
EPE and bad-3 (``ltnet.metrics``) on every pixel with ground truth. Timings are wall time per
step (median over the steps after the first, which includes oneDNN's first-call set-up) and the
whole ``adapt_to_pair`` call for 30 steps; the machine is shared, so timings are noisy when
other work runs, while the scores do not depend on it.
"""

from __future__ import annotations

import dataclasses
import math
import statistics
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from ltnet.adapt import DEFAULT_LR, DEFAULT_PARAMETERS, DEFAULT_PRECISION, adapt_to_pair, default_loss
from ltnet.metrics import disparity_metrics
from ltnet.model import load_model
from ltnet.precision import autocast_precision
from ltnet.sgbm import sgbm_disparity
from ltnet.train import validation
from ltnet.train.validation import fill_from_background

from .harness import (
    add_max_disp,
    add_precision,
    add_threads,
    add_weights,
    machine_info,
    new_parser,
    print_table,
    write_json,
)

PAIRS = ("motorcycle", "teddy")
STEP_COUNTS = (10, 30, 100)
CHOICE_STEPS = 30
# The 30-step wall-time goal at 480 x 384 (Teddy's padded size).
GOAL_SECONDS_30 = 60.0
# Print every step (--verbose).
VERBOSE = False

# One factor at a time against the defaults: name -> overrides of adapt_to_pair's arguments
# (loss fields under "loss").
CHOICES: dict[str, dict[str, Any]] = {
    "defaults": {},
    "lr=1e-5": {"lr": 1e-5},
    "lr=2e-5": {"lr": 2e-5},
    "lr=5e-5": {"lr": 5e-5},
    "lr=1e-4": {"lr": 1e-4},
    "occlusion=none": {"loss": {"occlusion": "none"}},
    "occlusion=warp": {"loss": {"occlusion": "warp"}},
    "occlusion=other_view": {"loss": {"occlusion": "other_view"}},
    "occlusion=lr_check": {"loss": {"occlusion": "lr_check"}},
    "auto_mask=on": {"loss": {"auto_mask": True}},
    "auto_mask=off": {"loss": {"auto_mask": False}},
    "smoothness=0": {"loss": {"smoothness": 0.0}},
    "smoothness=1e-3": {"loss": {"smoothness": 1e-3}},
    "smoothness=1e-2": {"loss": {"smoothness": 1e-2}},
    "smoothness=1e-1": {"loss": {"smoothness": 1e-1}},
    "right_view=off": {"loss": {"photometric_right": 0.0}},
    "right_view=on": {"loss": {"photometric_right": 1.0}},
    "consistency=0.1": {"loss": {"consistency": 0.1}},
    "fill=0.01": {"loss": {"fill": 0.01}},
    "anchors=0": {"loss": {"anchors": 0.0}},
    "anchors=0.03": {"loss": {"anchors": 0.03}},
    "anchors=0.1": {"loss": {"anchors": 0.1}},
    "anchors=0.3": {"loss": {"anchors": 0.3}},
    "params=all": {"parameters": "all"},
    "params=after_backbone": {"parameters": "after_backbone"},
    "params=after_cost": {"parameters": "after_cost"},
    "params=final_refinement": {"parameters": "final_refinement"},
    "optimize=off": {"optimize": False},
    "weight_penalty=1": {"weight_change_penalty": 1.0},
    "guard=off": {"guard": False},
}


# -------------------------------------------------------------------------------------- data


def load_pair(name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(left, right, gt, valid) of a validation pair (:func:`ltnet.train.validation.load_pair`,
    from ``$LTNET_SHARED`` or ../shared): (H, W, 3) uint8 RGB images, (H, W) float32 ground
    truth in pixels and its (H, W) bool mask."""
    if name not in PAIRS:
        raise ValueError(f"bench.adapt: unknown pair {name!r}, expected one of {PAIRS}")
    pair = validation.load_pair(name)
    return pair.left, pair.right, pair.gt, pair.valid


def to_tensor(image: np.ndarray) -> torch.Tensor:
    """(H, W, 3) uint8 -> (1, 3, H, W) float32 in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1)[None].float() / 255.0


def score(disp: Any, gt: np.ndarray, valid: np.ndarray) -> dict[str, float]:
    metrics = disparity_metrics(np.asarray(disp, dtype=np.float32), gt, valid=valid)
    return {"epe": metrics["epe"], "bad1": metrics["bad1"], "bad3": metrics["bad3"]}


class Pair:
    """One benchmark pair with its tensors and SGBM scores."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.left, self.right, self.gt, self.valid = load_pair(name)
        self.left_t, self.right_t = to_tensor(self.left), to_tensor(self.right)
        self.size = f"{self.left.shape[1]}x{self.left.shape[0]}"

    def sgbm(self) -> dict[str, float]:
        search = int(np.ceil(self.gt[self.valid].max()))
        start = time.perf_counter()
        disp = fill_from_background(sgbm_disparity(self.left, self.right, search, lr_check=None))
        seconds = time.perf_counter() - start
        return {**score(disp, self.gt, self.valid), "seconds": seconds, "range": search}


# -------------------------------------------------------------------------------- adaptation


def _arguments(overrides: dict[str, Any]) -> dict[str, Any]:
    """adapt_to_pair keyword arguments for a choice."""
    overrides = dict(overrides)
    loss = dataclasses.replace(default_loss(), **overrides.pop("loss", {}))
    return {"loss": loss, **overrides}


def run_adaptation(model, pair: Pair, steps: int, counts: tuple[int, ...], overrides: dict[str, Any]) -> dict[str, Any]:
    """Adapt for ``steps`` steps; score the guard's choice after each of ``counts`` steps."""
    arguments = _arguments(overrides)
    guard = arguments.get("guard", True)
    scores: dict[int, dict[str, float]] = {}
    best = {"check": math.inf, "disp": None, "step": 0}

    def callback(step: int, disp: torch.Tensor, check: float) -> None:
        if VERBOSE:
            print(f"  {pair.name} step {step} check {check:.5f} at {time.strftime('%H:%M:%S')}", flush=True)
        if step == 0 or not guard or check < best["check"]:
            best.update(check=check, disp=disp[0, 0].numpy().copy(), step=step)
        if step in counts:
            scores[step] = {**score(best["disp"], pair.gt, pair.valid), "best_step": best["step"]}

    result = adapt_to_pair(model, pair.left_t, pair.right_t, steps=steps, callback=callback, **arguments)
    record = result.record
    later = record.seconds_per_step[1:] or record.seconds_per_step
    n30 = min(CHOICE_STEPS, steps)
    return {
        "scores": scores,
        "seconds_per_step": statistics.median(later) if later else math.nan,
        "seconds_first_step": record.seconds_per_step[0] if record.seconds_per_step else math.nan,
        "seconds_30": record.setup_seconds + sum(record.seconds_per_step[:n30]) + record.final_seconds,
        "loss_first": record.loss[0] if record.loss else math.nan,
        "loss_last": record.loss[-1] if record.loss else math.nan,
        "check_first": record.check[0],
        "check_best": min(record.check),
        "trainable": record.trainable,
    }


def starting_prediction(model, pair: Pair, precision: str) -> torch.Tensor:
    """The shipped weights' disparity (what adapt_to_pair(steps=0) returns), (H, W)."""
    return adapt_to_pair(model, pair.left_t, pair.right_t, steps=0, precision=precision).disp[0, 0]


# -------------------------------------------------------------------------------------- main


def steps_table(model, pairs: list[Pair], counts: tuple[int, ...], precision: str) -> list[dict[str, Any]]:
    rows = []
    for pair in pairs:
        start_time = time.perf_counter()
        start = starting_prediction(model, pair, precision)
        start_seconds = time.perf_counter() - start_time
        rows.append(
            {
                "pair": pair.name,
                "size": pair.size,
                "method": f"LTNet shipped ({precision})",
                **score(start, pair.gt, pair.valid),
                "s_per_step": math.nan,
                "seconds": start_seconds,
            }
        )
        run = run_adaptation(model, pair, max(counts), counts, {"precision": precision})
        for count in counts:
            seconds = run["seconds_30"] if count == CHOICE_STEPS else math.nan
            rows.append(
                {
                    "pair": pair.name,
                    "size": pair.size,
                    "method": f"+ adaptation, {count} steps",
                    **run["scores"][count],
                    "s_per_step": run["seconds_per_step"],
                    "seconds": seconds,
                }
            )
        sgbm = pair.sgbm()
        rows.append(
            {
                "pair": pair.name,
                "size": pair.size,
                "method": f"StereoSGBM (range {sgbm['range']})",
                "epe": sgbm["epe"],
                "bad1": sgbm["bad1"],
                "bad3": sgbm["bad3"],
                "s_per_step": math.nan,
                "seconds": sgbm["seconds"],
            }
        )
        print(f"{pair.name}: done", flush=True)
    return rows


def choices_table(
    model,
    pairs: list[Pair],
    names: list[str],
    precision: str,
    on_row: Callable[[list[dict[str, Any]]], None] | None = None,
) -> list[dict[str, Any]]:
    """One row per choice: scores and step time on each pair after CHOICE_STEPS steps;
    ``on_row(rows)`` after each (the JSON is rewritten as the table grows: runs are long)."""
    rows = []
    for name in names:
        row: dict[str, Any] = {"choice": name}
        for pair in pairs:
            overrides = {"precision": precision, **CHOICES[name]}
            run = run_adaptation(model, pair, CHOICE_STEPS, (CHOICE_STEPS,), overrides)
            scores = run["scores"][CHOICE_STEPS]
            row[f"{pair.name}_epe"] = scores["epe"]
            row[f"{pair.name}_bad3"] = scores["bad3"]
            row[f"{pair.name}_s_per_step"] = run["seconds_per_step"]
            row[f"{pair.name}_best_step"] = scores["best_step"]
            row[f"{pair.name}_run"] = run
        print(
            " ".join(
                f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items() if not k.endswith("_run")
            ),
            flush=True,
        )
        rows.append(row)
        if on_row is not None:
            on_row(rows)
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = new_parser(__doc__)
    add_weights(parser)
    add_max_disp(parser)
    add_threads(parser, 2)
    add_precision(parser, DEFAULT_PRECISION)
    parser.add_argument("--pairs", default=",".join(PAIRS), help=f"comma-separated, from {PAIRS}")
    parser.add_argument("--steps", default=",".join(map(str, STEP_COUNTS)), help="step counts of the steps table")
    parser.add_argument("--choices", action="store_true", help="run the design-choice table instead")
    parser.add_argument("--only", default=None, help=f"comma-separated choices, from {tuple(CHOICES)}")
    parser.add_argument("--verbose", action="store_true", help="print every step's check value and time")
    args = parser.parse_args(argv)
    global VERBOSE
    VERBOSE = args.verbose
    args.precision = autocast_precision(args.precision, "cpu")  # rows name what ran
    torch.set_num_threads(args.threads)
    model = load_model(args.weights, max_disp=args.max_disp)
    pairs = [Pair(name) for name in args.pairs.split(",")]
    machine = machine_info()
    info = {
        "threads": args.threads,
        "weights": args.weights or "default",
        "max_disp": args.max_disp,
        "precision": args.precision,
        "defaults": {"lr": DEFAULT_LR, "parameters": DEFAULT_PARAMETERS, "loss": dataclasses.asdict(default_loss())},
    }
    if args.choices:
        names = args.only.split(",") if args.only else list(CHOICES)
        unknown = [n for n in names if n not in CHOICES]
        if unknown:
            parser.error(f"unknown choices {unknown}; known: {tuple(CHOICES)}")
        payload = {**info, "steps": CHOICE_STEPS, "choices": {n: CHOICES[n] for n in names}}
        rows = choices_table(
            model,
            pairs,
            names,
            args.precision,
            on_row=lambda rows: write_json(args.json, {**payload, "rows": rows}, threads=args.threads, machine=machine),
        )
        columns = [("choice", "choice", "")]
        for pair in pairs:
            columns += [
                (f"{pair.name}_epe", f"{pair.name} EPE px", ".2f"),
                (f"{pair.name}_bad3", "bad-3 %", ".1f"),
                (f"{pair.name}_s_per_step", "s/step", ".2f"),
            ]
        print(f"{CHOICE_STEPS} steps, {args.precision}, {args.threads} threads, max_disp {args.max_disp}")
        print_table(rows, columns)
        return
    counts = tuple(sorted(int(s) for s in args.steps.split(",")))
    rows = steps_table(model, pairs, counts, args.precision)
    print(f"{args.precision}, {args.threads} threads, max_disp {args.max_disp}")
    print_table(
        rows,
        [
            ("pair", "pair", ""),
            ("size", "size", ""),
            ("method", "method", ""),
            ("epe", "EPE px", ".2f"),
            ("bad1", "bad-1 %", ".1f"),
            ("bad3", "bad-3 %", ".1f"),
            ("s_per_step", "s/step", ".2f"),
            ("seconds", "time s", ".1f"),
        ],
    )
    write_json(args.json, {**info, "rows": rows}, threads=args.threads, machine=machine)


if __name__ == "__main__":
    main()
