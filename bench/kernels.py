"""Microbenchmark of the four operators: native kernels against the plain-torch references.

    python -m bench.kernels                 # full table (inference and training shapes, 1 and 2 threads)
    python -m bench.kernels --quick         # inference shape only, 2 threads, shorter timing
    python -m bench.kernels --json out.json

Shapes: inference = 320x640 image at max_disp 192 (80x160 features, D = 48); training = batch 2,
256x512 (64x128 features, D = 48). C = 48 for the correlation, C = 8 for the target volume.
Baselines, timed in the same run: the reference (ltnet.ops.reference, the contract in plain torch,
exact ties and rounding), and for top-k and the warp also "plain": the fastest plain torch we
could write for the op (module PLAIN below), which is what their goals are measured against.
"""

from __future__ import annotations

import torch

import ltnet.ops as ops
from ltnet.ops import reference

from .harness import add_threads, machine_info, measure, new_parser, print_table, write_json

SHAPES = {
    # name: (B, H, W, D) at feature resolution (1/4 of the image)
    "infer 320x640/192": (1, 80, 160, 48),
    "train 2x256x512/192": (2, 64, 128, 48),
}
CORRELATION_CHANNELS = 48
TARGET_CHANNELS = 8
GOALS_FORWARD = {
    "correlation_volumes": 5.0,
    "geometry_target_volume": 2.5,
    "topk_soft_argmin": 3.0,
    "forward_warp": 5.0,
}
GOAL_FORWARD_BACKWARD = 2.0


class PLAIN:
    """The fastest plain-torch versions of two ops, a speed baseline (not the contract: ties and
    rounding follow torch). Measured alternatives on 2 cores at 80x160, D = 48: torch.topk(2, dim=1)
    + softmax is ~2x slower than two max passes forward and backward; topk on a permuted last dim and
    topk(sorted=False) are no faster."""

    @staticmethod
    def topk_soft_argmin(cost: torch.Tensor, k: int = 2) -> torch.Tensor:
        if k != 2:
            values, index = cost.topk(k, dim=1)
            return (torch.softmax(values, dim=1) * index.to(cost.dtype)).sum(1, keepdim=True)
        # two max passes; softmax of two values = sigmoid of their difference
        best, first = cost.max(dim=1, keepdim=True)
        second_best, second = cost.scatter(1, first, float("-inf")).max(dim=1, keepdim=True)
        p_second = torch.sigmoid(second_best - best)
        return first.to(cost.dtype) + p_second * (second - first).to(cost.dtype)

    @staticmethod
    def forward_warp(disp: torch.Tensor, to: str, rounding: str = "nearest") -> tuple[torch.Tensor, torch.Tensor]:
        # scatter_reduce(amax) into W + 1 columns (the last one takes the skipped sources)
        W = disp.shape[-1]
        columns = torch.arange(W, dtype=disp.dtype)
        position = columns + disp if to == "left" else columns - disp
        if rounding == "nearest":
            position = position + 0.5
        target = torch.floor(position)
        keep = (disp >= 0) & torch.isfinite(disp) & (target >= 0) & (target < W)
        target = torch.where(keep, target, W).long()
        shape = disp.shape[:-1] + (W + 1,)
        warped = disp.new_zeros(shape).scatter_reduce(-1, target, torch.where(keep, disp, 0.0), "amax")
        valid = disp.new_zeros(shape).scatter(-1, target, 1.0)
        return warped[..., :W], valid[..., :W]


def make_cases(B: int, H: int, W: int, D: int) -> dict:
    """Per op: (inputs, differentiable input indices, call(impl, *inputs) -> tuple of outputs)."""
    g = torch.Generator().manual_seed(0)
    feats = [torch.randn(B, CORRELATION_CHANNELS, H, W, generator=g) for _ in range(2)]
    attn = torch.rand(B, TARGET_CHANNELS, D, H, W, generator=g)
    target = torch.randn(B, TARGET_CHANNELS, H, W, generator=g)
    cost = torch.randn(B, D, H, W, generator=g)
    disp = torch.rand(B, 1, H, W, generator=g) * D
    return {
        "correlation_volumes": ((*feats,), lambda impl, a, b: impl.correlation_volumes(a, b, D)),
        "geometry_target_volume": ((attn, target), lambda impl, a, t: (impl.geometry_target_volume(a, t, "left"),)),
        "topk_soft_argmin": ((cost,), lambda impl, c: (impl.topk_soft_argmin(c, 2),)),
        "forward_warp": ((disp,), lambda impl, d: impl.forward_warp(d, "left", "nearest")[:1]),
    }


def forward_backward(call, impl, inputs):
    leaves = [x.detach().requires_grad_() for x in inputs]
    outputs = call(impl, *leaves)
    grads = [torch.ones_like(o) for o in outputs]

    def run():
        outs = call(impl, *leaves)
        torch.autograd.grad(outs, leaves, grads)

    return run


def run(shapes: list[str], threads: list[int], min_time: float) -> list[dict]:
    rows = []
    previous_threads = torch.get_num_threads()
    try:
        for shape_name in shapes:
            cases = make_cases(*SHAPES[shape_name])
            for op_name, (inputs, call) in cases.items():
                for n in threads:
                    torch.set_num_threads(n)
                    for mode in ("forward", "forward+backward"):
                        timings = {}
                        impls = [("native", ops), ("reference", reference)]
                        if hasattr(PLAIN, op_name):
                            impls.append(("plain", PLAIN))
                        for impl_name, impl in impls:
                            if mode == "forward":

                                def fn(impl=impl, call=call, inputs=inputs):
                                    with torch.no_grad():
                                        call(impl, *inputs)
                            else:
                                fn = forward_backward(call, impl, inputs)
                            timings[impl_name] = measure(fn, min_time=min_time)
                        native, ref = timings["native"], timings["reference"]
                        plain = timings.get("plain")
                        goal = GOALS_FORWARD[op_name] if mode == "forward" else GOAL_FORWARD_BACKWARD
                        ratio = ref["median_ms"] / native["median_ms"]
                        plain_ratio = plain["median_ms"] / native["median_ms"] if plain else None
                        # the goal counts against the plain baseline where there is one
                        judged = plain_ratio if plain else ratio
                        rows.append(
                            {
                                "op": op_name,
                                "shape": shape_name,
                                "mode": mode,
                                "threads": n,
                                "native_ms": native["median_ms"],
                                "native_min_ms": native["min_ms"],
                                "native_max_ms": native["max_ms"],
                                "reference_ms": ref["median_ms"],
                                "reference_min_ms": ref["min_ms"],
                                "reference_max_ms": ref["max_ms"],
                                "speedup": ratio,
                                "plain_ms": plain["median_ms"] if plain else None,
                                "plain_min_ms": plain["min_ms"] if plain else None,
                                "plain_max_ms": plain["max_ms"] if plain else None,
                                "plain_speedup": plain_ratio,
                                "goal": goal,
                                "goal_baseline": "plain" if plain else "reference",
                                "meets_goal": "yes" if judged >= goal else ("no" if n == 2 else "-"),
                            }
                        )
                        against_plain = f"  plain {plain['median_ms']:8.2f} ms  x{plain_ratio:.2f}" if plain else ""
                        print(
                            f"  {op_name:24s} {shape_name:20s} {mode:17s} {n}t  native {native['median_ms']:8.2f} ms"
                            f"  reference {ref['median_ms']:8.2f} ms  x{ratio:.2f}{against_plain}",
                            flush=True,
                        )
    finally:
        torch.set_num_threads(previous_threads)
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = new_parser(__doc__)
    parser.add_argument("--quick", action="store_true", help="inference shape, 2 threads, short timing")
    add_threads(parser, many=True, omitted="1 2; 2 with --quick")
    args = parser.parse_args(argv)
    shapes = [next(iter(SHAPES))] if args.quick else list(SHAPES)
    threads = args.threads or ([2] if args.quick else [1, 2])
    info = machine_info()
    print(
        f"ltnet kernel benchmark on {info['cpu']} ({info['logical_cpus']} logical CPUs), torch {info['torch']}, "
        f"commit {info['commit']}"
    )
    rows = run(shapes, threads, min_time=0.2 if args.quick else 0.5)
    print()
    # rows without a plain baseline show "-" there
    plain_columns = (("plain_ms", ".3f"), ("plain_speedup", ".2f"))
    shown = [
        {**row, **{key: "-" if row[key] is None else format(row[key], spec) for key, spec in plain_columns}}
        for row in rows
    ]
    print_table(
        shown,
        [
            ("op", "op", ""),
            ("shape", "shape", ""),
            ("mode", "mode", ""),
            ("threads", "threads", ""),
            ("native_ms", "native ms", ".3f"),
            ("reference_ms", "reference ms", ".3f"),
            ("speedup", "speedup", ".2f"),
            ("plain_ms", "plain ms", ""),
            ("plain_speedup", "vs plain", ""),
            ("goal", "goal (2 threads)", ".1f"),
            ("goal_baseline", "goal vs", ""),
            ("meets_goal", "met", ""),
        ],
    )
    write_json(args.json, {"rows": rows}, threads=threads, machine=info)


if __name__ == "__main__":
    main()
