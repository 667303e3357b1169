"""Training-step benchmark: ``ltnet train``'s step against the published-code stand-in, per part.

    python -m bench.train                                   # 2x256x512 and 2x192x384, fp32 and bf16
    python -m bench.train --sizes 2x192x384 --precisions bf16 --steps 4 --json out.json
    python -m bench.train --sizes 2x256x512 --precisions bf16 --profile   # + where the time goes

"ours" is the step of ``ltnet train``: a :class:`~ltnet.train.trainer.Trainer` on synthetic data
(its DataLoader, its objective, its Adam, the fast path the config enables by default). The
baseline stands in for the published implementation as in ``bench.model``: the same network on
the plain-torch reference operators, channels-first, the same loss (smooth-L1 on the six outputs)
and a default ``torch.optim.Adam``, on the very same batch. The two alternate step by step in one
process from the same initial weights, so the machine's noise hits both alike.

Per step the table splits the time into data (waiting for the DataLoader's next batch; ours only:
the baseline reuses that batch), forward (network + loss), backward and optimiser (gradient norm,
Adam, schedule). "step" is forward + backward + optimiser; the speed-up compares steps. The data
path is timed on its own too: rendering one batch of synthetic pairs with their training
transform, in the training process.

``--profile`` adds, per configuration, one profiled step of each (``torch.profiler``, after the
timed steps) grouped into convolution (forward and backward, oneDNN), BatchNorm, activations,
copies and casts, ltnet's operators and the rest, and the bound that profile puts on the speed-up:
the baseline's step divided by the time our step spends in convolution alone, that is the speed-up
if everything but convolution took no time at all.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from collections.abc import Mapping
from typing import Any

import torch

from ltnet.model import LTNet
from ltnet.train.config import make_config
from ltnet.train.objectives import SupervisedObjective
from ltnet.train.trainer import Trainer

from .harness import add_threads, machine_info, new_parser, print_table, write_json

SIZES = {"2x256x512": (2, 256, 512), "2x192x384": (2, 192, 384)}
MAX_DISP = 192
# Goals of the training-throughput issue at 2 x 256x512 / 192, 2 threads: step speed-up over the baseline.
GOALS = {("2x256x512", "bf16"): 2.0, ("2x256x512", "fp32"): 1.4}


def _now() -> float:
    return time.perf_counter()


class PartTimer:
    """Times one optimiser step in parts: forward (objective), backward, optimiser."""

    def __init__(self, network, model, objective, optimizer, scheduler=None) -> None:
        self.network, self.model, self.objective = network, model, objective
        self.optimizer, self.scheduler = optimizer, scheduler

    def __call__(self, batch: Mapping[str, Any]) -> dict[str, float]:
        t0 = _now()
        loss, _ = self.objective(self.network, batch)
        t1 = _now()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        t2 = _now()
        params = [p for p in self.model.parameters() if p.grad is not None]
        norm = torch.nn.utils.get_total_norm([p.grad for p in params])
        if torch.isfinite(norm):
            self.optimizer.step()
        if self.scheduler is not None:
            self.scheduler.step()
        t3 = _now()
        return {"forward": t1 - t0, "backward": t2 - t1, "optimizer": t3 - t2}


# Profile categories, first match wins, on the operator names torch.profiler reports.
PROFILE_GROUPS = (
    ("ltnet operators", ("ltnet::",)),
    ("convolution", ("conv",)),
    ("batch norm", ("batch_norm",)),
    ("activation", ("leaky_relu", "relu", "elu", "threshold")),
    ("copy / cast", ("copy_", "_to_copy", "contiguous", "clone", "to_dense", "reorder")),
)


def _group(name: str) -> str:
    lowered = name.lower()
    for group, needles in PROFILE_GROUPS:
        if any(needle in lowered for needle in needles):
            return group
    return "other"


def profile_step(timer: PartTimer, batch: Mapping[str, Any]) -> dict[str, Any]:
    """Self CPU seconds of one step by group, and its ten costliest operators."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        timer(batch)
    groups: dict[str, float] = {group: 0.0 for group, _ in PROFILE_GROUPS}
    groups["other"] = 0.0
    ops = []
    for event in prof.key_averages():
        seconds = event.self_cpu_time_total / 1e6
        groups[_group(event.key)] += seconds
        ops.append((seconds, event.key))
    ops.sort(reverse=True)
    return {"groups": groups, "total_s": sum(groups.values()), "top": [[key, s] for s, key in ops[:10]]}


def _trainer(size: str, precision: str, workers: int, out: str) -> Trainer:
    batch, height, width = SIZES[size]
    config = make_config(
        overrides={
            "dataset": "synthetic",
            "crop": (height, width),
            "batch_size": batch,
            "max_disp": MAX_DISP,
            "precision": precision,
            "workers": workers,
            "steps": 10_000,
            "lr": 1e-4,
            "out": out,
            "progress": False,
            "checkpoint_every": 1_000_000,
            "snapshot_every": 0,
            "jitter": False,
            "seed": 0,
        }
    )
    return Trainer(config)


def render_seconds(trainer: Trainer, batches: int) -> float:
    """Median seconds to make one batch of training samples in this process (render + transform)."""
    dataset = trainer.loader.dataset
    size = trainer.config.batch_size
    times = []
    for b in range(batches):
        t0 = _now()
        for i in range(size):
            dataset[(0, 10_000 + b * size + i)]
        times.append(_now() - t0)
    return statistics.median(times)


def bench(size: str, precision: str, steps: int, workers: int, profiled: bool = False) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as out:
        trainer = _trainer(size, precision, workers, out)
        trainer.network.train()
        baseline_model = LTNet(max_disp=MAX_DISP, reference_ops=True)
        baseline_model.load_state_dict(trainer.model.state_dict())
        baseline_model.train()
        baseline = PartTimer(
            baseline_model,
            baseline_model,
            SupervisedObjective(MAX_DISP, precision=precision),
            torch.optim.Adam(baseline_model.parameters(), lr=1e-4),
        )
        ours = PartTimer(trainer.network, trainer.model, trainer.objective, trainer.optimizer, trainer.scheduler)
        loader = iter(trainer.loader)
        parts: dict[str, list[dict[str, float]]] = {"ours": [], "baseline": []}
        for step in range(steps + 1):  # the first step of each warms oneDNN's kernel caches up
            t0 = _now()
            batch = next(loader)
            wait = _now() - t0
            timed_ours = {**ours(batch), "data": wait}
            timed_baseline = {**baseline(batch), "data": 0.0}
            if step:
                parts["ours"].append(timed_ours)
                parts["baseline"].append(timed_baseline)
        profiles = {}
        if profiled:
            profiles = {"ours": profile_step(ours, batch), "baseline": profile_step(baseline, batch)}
        render = render_seconds(trainer, 3)
        trainer.close()
    row: dict[str, Any] = {"size": size, "precision": precision, "workers": workers, "steps": steps, "render_s": render}
    for who, timings in parts.items():
        for part in ("data", "forward", "backward", "optimizer"):
            row[f"{who}_{part}_s"] = statistics.median(t[part] for t in timings)
        row[f"{who}_step_s"] = statistics.median(t["forward"] + t["backward"] + t["optimizer"] for t in timings)
    row["speedup"] = row["baseline_step_s"] / row["ours_step_s"]
    goal = GOALS.get((size, precision))
    row["goal"] = f"{goal:.1f}x" if goal else "-"
    row["met"] = ("yes" if row["speedup"] >= goal else "no") if goal else "-"
    if profiles:
        row["profile"] = profiles
        ours_profile = profiles["ours"]
        conv_share = ours_profile["groups"]["convolution"] / ours_profile["total_s"]
        row["ours_conv_share"] = conv_share
        row["baseline_conv_share"] = profiles["baseline"]["groups"]["convolution"] / profiles["baseline"]["total_s"]
        # Amdahl: the step cannot get shorter than its convolutions (oneDNN's, not ours).
        row["conv_bound"] = row["baseline_step_s"] / (row["ours_step_s"] * conv_share)
    return row


def print_profiles(rows: list[dict[str, Any]]) -> None:
    groups = [group for group, _ in PROFILE_GROUPS] + ["other"]
    table = []
    for row in rows:
        if "profile" not in row:
            continue
        for who in ("baseline", "ours"):
            profiled = row["profile"][who]
            cells = {"size": row["size"], "precision": row["precision"], "who": who, "total": profiled["total_s"]}
            cells.update({group: profiled["groups"][group] for group in groups})
            table.append(cells)
    if not table:
        return
    print("One profiled step, self CPU seconds by group (profiler overhead included):")
    print_table(
        table,
        [("size", "batch", ""), ("precision", "precision", ""), ("who", "", "")]
        + [(group, group, ".2f") for group in groups]
        + [("total", "total", ".2f")],
    )
    print()
    print_table(
        [row for row in rows if "conv_bound" in row],
        [
            ("size", "batch", ""),
            ("precision", "precision", ""),
            ("ours_conv_share", "ours: convolution share", ".2f"),
            ("baseline_conv_share", "baseline: convolution share", ".2f"),
            ("speedup", "speed-up", ".2f"),
            ("conv_bound", "bound if only convolution were left", ".2f"),
            ("goal", "goal", ""),
        ],
    )
    for row in rows:
        if "profile" in row:
            top = ", ".join(f"{key} {s:.2f}" for key, s in row["profile"]["ours"]["top"])
            print(f"  ours {row['size']} {row['precision']}, costliest operators (s): {top}")


def main(argv: list[str] | None = None) -> None:
    parser = new_parser(__doc__)
    parser.add_argument("--sizes", nargs="+", default=list(SIZES), choices=list(SIZES), help="batch x H x W")
    parser.add_argument(
        "--precisions", nargs="+", default=["bf16", "fp32"], choices=["fp32", "bf16"], help="training precisions"
    )
    parser.add_argument("--steps", type=int, default=5, help="timed steps per configuration")
    add_threads(parser, 2)
    parser.add_argument("--workers", type=int, default=1, help="DataLoader workers of ours")
    parser.add_argument("--profile", action="store_true", help="profile one step of each and group its time")
    args = parser.parse_args(argv)
    info = machine_info()
    print(
        f"LTNet training-step benchmark on {info['cpu']}, torch {info['torch']}, commit {info['commit']}, "
        f"{args.threads} threads"
    )
    previous = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    rows = []
    try:
        for size in args.sizes:
            for precision in args.precisions:
                row = bench(size, precision, args.steps, args.workers, args.profile)
                rows.append(row)
                print(
                    f"  {size} {precision}: ours {row['ours_step_s']:.2f} s, baseline {row['baseline_step_s']:.2f} s, "
                    f"x{row['speedup']:.2f}",
                    flush=True,
                )
    finally:
        torch.set_num_threads(previous)
    print()
    seconds = ".2f"
    print_table(
        rows,
        [
            ("size", "batch", ""),
            ("precision", "precision", ""),
            ("baseline_forward_s", "baseline fwd s", seconds),
            ("baseline_backward_s", "bwd s", seconds),
            ("baseline_optimizer_s", "opt s", seconds),
            ("baseline_step_s", "step s", seconds),
            ("ours_data_s", "ours data wait s", ".3f"),
            ("ours_forward_s", "fwd s", seconds),
            ("ours_backward_s", "bwd s", seconds),
            ("ours_optimizer_s", "opt s", seconds),
            ("ours_step_s", "step s", seconds),
            ("speedup", "speed-up", ".2f"),
            ("goal", "goal", ""),
            ("met", "met", ""),
        ],
    )
    print()
    print_table(
        rows,
        [
            ("size", "batch", ""),
            ("precision", "precision", ""),
            ("workers", "workers", ""),
            ("render_s", "render + transform of one batch, s", ".3f"),
            ("ours_data_s", "step's wait for data, s", ".3f"),
        ],
    )
    print()
    print_profiles(rows)
    write_json(
        args.json, {"threads": args.threads, "max_disp": MAX_DISP, "rows": rows}, threads=args.threads, machine=info
    )


if __name__ == "__main__":
    main()
