"""Write the shipped default weights from a scored checkpoint: fp16 storage, with their record.

    python -m bench.checkpoints runs/stage3/ema_step_00001200.pt --bf16 --json runs/release_score.json
    python tools/release_weights.py runs/stage3/ema_step_00001200.pt runs/release_score.json \\
        --data "..." --training "..." --steps 3300

The record (checkpoint metadata) holds the validation scores that bench.checkpoints writes with
:mod:`ltnet.train.validation` (fp32 and bf16 per pair, the OAK-D proxy, the score against
StereoSGBM and SGBM's own numbers), so that
tests/model/test_default_weights.py can check the shipped file reproduces them. docs/default_weights.md
says which run and snapshot each shipped file came from.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ltnet.model.checkpoint import write_release_checkpoint
from ltnet.model.loading import FAST_WEIGHTS_RESOURCES

WEIGHTS = Path(__file__).resolve().parents[1] / "ltnet" / "weights"
# Per model: the packaged file and the document that records its runs.
RELEASES = {
    "default": (WEIGHTS / "ltnet_default.pt", "docs/default_weights.md"),
    "fast": (WEIGHTS / "ltnet_fast.pt", "docs/realtime.md"),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("checkpoint", help="the EMA snapshot to ship")
    parser.add_argument("scores", help="bench.checkpoints --bf16 --json output for that checkpoint")
    parser.add_argument("--data", required=True, help="what the weights were trained on")
    parser.add_argument("--training", required=True, help="how (runs, commands, machine)")
    parser.add_argument("--steps", type=int, required=True, help="training steps in all")
    parser.add_argument("--model", choices=tuple(RELEASES), default="default", help="which packaged file")
    parser.add_argument("--speed", help="the measured time, as `ltnet info` should print it (machine named)")
    parser.add_argument("--preliminary", action="store_true", help="mark the weights preliminary (users are warned)")
    parser.add_argument(
        "--max-disp", type=int, default=None, help="fast model: the trained range, which picks the packaged file"
    )
    parser.add_argument("--out", type=Path, default=None, help="default: the model's packaged file")
    args = parser.parse_args()
    out, doc = RELEASES[args.model]
    if args.model == "fast" and args.max_disp is not None:
        if args.max_disp not in FAST_WEIGHTS_RESOURCES:
            parser.error(
                f"--max-disp: the fast model ships ranges {sorted(FAST_WEIGHTS_RESOURCES)}, got {args.max_disp}"
            )
        out = WEIGHTS.parent.joinpath(*FAST_WEIGHTS_RESOURCES[args.max_disp])
    out = args.out or out

    report = json.loads(Path(args.scores).read_text())
    (row,) = [r for r in report["rows"] if Path(r["path"]).resolve() == Path(args.checkpoint).resolve()]
    sgbm = report["sgbm"]
    record = {
        "data": args.data,
        "training": args.training,
        "steps": args.steps,
        "preliminary": bool(args.preliminary),
        "validation_score": round(row["score"], 3),
    }
    # The pairs scored: a narrow range leaves out those whose ground truth reaches beyond it.
    pairs = [pair for pair in ("motorcycle", "teddy", "sceneflow") if f"{pair}_epe" in sgbm]
    record["validation_pairs"] = pairs + (["oakd"] if "oakd" in row else [])
    for pair in pairs:
        for metric in ("epe", "bad3", "epe_bf16"):
            if f"{pair}_{metric}" in row:
                record[f"{pair}_{metric}"] = round(row[f"{pair}_{metric}"], 2 if "epe" in metric else 1)
        record[f"sgbm_{pair}_epe"] = round(sgbm[f"{pair}_epe"], 2)
        record[f"sgbm_{pair}_bad3"] = round(sgbm[f"{pair}_bad3"], 1)
    if "oakd" in row:
        record["oakd_photometric"] = round(row["oakd"], 2)
        record["sgbm_oakd_photometric"] = round(sgbm["oakd"], 2)
    record["note"] = (
        f"synthetic training only; validation score {record['validation_score']} (mean error ratio to StereoSGBM "
        f"over {', '.join(record['validation_pairs'])}, below 1 beats it): Motorcycle EPE "
        f"{record['motorcycle_epe']} px / bad-3 {record['motorcycle_bad3']} % (SGBM {record['sgbm_motorcycle_epe']} / "
        f"{record['sgbm_motorcycle_bad3']}), Teddy {record['teddy_epe']} / {record['teddy_bad3']} (SGBM "
        f"{record['sgbm_teddy_epe']} / {record['sgbm_teddy_bad3']}); {doc}"
    )
    if args.speed:
        record["speed"] = args.speed
    write_release_checkpoint(args.checkpoint, out, **record)
    print(f"wrote {out}: {json.dumps(record, indent=1)}")


if __name__ == "__main__":
    main()
