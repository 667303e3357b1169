"""End-to-end LTNet latency on CPU: native kernels and inference optimisations against the baseline.

    python -m bench.model                      # both sizes, 1 and 2 threads
    python -m bench.model --sizes 320x640/64 --threads 2 --json out.json

The baseline stands in for the published implementation (~1.0 s measured at 320x640 / max_disp 64
on 2 cores of this machine kind): the same network on the plain-torch reference ops, fp32, eval
mode, no inference optimisations. Each row is one configuration at one size and thread count;
"speedup" is baseline time / row time measured in the same run. GFLOP/s counts the convolutions
and matmuls (torch.utils.flop_counter, 2 FLOPs per multiply-add) over the measured time.
Random weights: latency does not depend on them. "optimised" is what StereoMatcher runs
(``optimize_for_inference``: BatchNorm folded, channels-last, activations and residual adds fused
into the convolutions); "optimised unfused" the same without the fusion (``fuse=False``).

The "compiled" rows are the optimised network through ``torch.compile`` (inductor, freezing,
``dynamic=False``), compiled afresh for each size and thread count; "first call s" is that compile
plus one run, warm or cold depending on what inductor's on-disk cache already holds
(``--no-compile`` skips them). They measure a lever, not what StereoMatcher runs: on the 2-core
AMX machine they were no faster than the optimised eager network (docs/latency.md).
"""

from __future__ import annotations

import argparse
import contextlib
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from ltnet.model import LTNet
from ltnet.precision import bf16_inference_supported

from ._timing import machine_info, measure, print_table, write_json

SIZES = {"320x640/64": (320, 640, 64), "384x1248/192": (384, 1248, 192)}


def _optimizer():
    try:
        from ltnet.model.optimize import optimize_for_inference
    except ImportError:
        return None
    return optimize_for_inference


def configurations(max_disp: int, compiled: bool = True) -> dict:
    """name -> (model, precision, compile it)."""
    torch.manual_seed(0)
    baseline = LTNet(max_disp=max_disp, reference_ops=True).eval()
    native = LTNet(max_disp=max_disp).eval()
    native.load_state_dict(baseline.state_dict())
    configs = {
        "baseline (reference ops, fp32)": (baseline, "fp32", False),
        "native ops, fp32": (native, "fp32", False),
        "native ops, bf16": (native, "bf16", False),
    }
    optimize = _optimizer()
    # oneDNN refuses the optimised bf16 convolutions on AVX2-only CPUs: fp32 alone there.
    precisions = ("fp32", "bf16") if bf16_inference_supported() else ("fp32",)
    if optimize is not None:
        for precision in precisions:
            unfused = optimize(native, precision=precision, fuse=False)
            configs[f"optimised unfused, {precision}"] = (unfused, precision, False)
            configs[f"optimised, {precision}"] = (optimize(native, precision=precision), precision, False)
        if compiled:
            for precision in precisions:
                configs[f"compiled, {precision}"] = (configs[f"optimised, {precision}"][0], precision, True)
    return configs


def _context(precision: str):
    if precision == "bf16":
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def count_flops(model, left, right) -> int:
    counter = FlopCounterMode(display=False)
    with torch.inference_mode(), counter:
        model(left, right)
    return counter.get_total_flops()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", nargs="+", default=list(SIZES), choices=list(SIZES))
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--min-time", type=float, default=2.0, help="seconds of timing per row (default 2)")
    parser.add_argument("--json", default=None)
    parser.add_argument("--no-compile", action="store_true", help="leave out the torch.compile rows")
    args = parser.parse_args(argv)
    info = machine_info()
    print(f"LTNet end-to-end benchmark on {info['cpu']}, torch {info['torch']}, commit {info['commit']}")
    rows = []
    previous = torch.get_num_threads()
    try:
        for size in args.sizes:
            H, W, max_disp = SIZES[size]
            g = torch.Generator().manual_seed(1)
            left, right = torch.randn(1, 3, H, W, generator=g), torch.randn(1, 3, H, W, generator=g)
            configs = configurations(max_disp, compiled=not args.no_compile)
            flops = count_flops(configs["native ops, fp32"][0], left, right)
            for threads in args.threads:
                torch.set_num_threads(threads)
                baseline_ms = None
                for name, (model, precision, compiled) in configs.items():
                    first_call_s = None
                    if compiled:
                        torch._dynamo.reset()  # compile for this size and thread count afresh
                        model = torch.compile(model, dynamic=False, options={"freezing": True})

                    def run(model=model, precision=precision, left=left, right=right):
                        with torch.inference_mode(), _context(precision):
                            model(left, right)

                    if compiled:
                        start = time.perf_counter()
                        run()
                        first_call_s = time.perf_counter() - start
                    timing = measure(run, min_time=args.min_time, min_reps=3, warmup=1)
                    ms = timing["median_ms"]
                    baseline_ms = baseline_ms or ms
                    row = {
                        "size": size,
                        "config": name,
                        "threads": threads,
                        "median_ms": ms,
                        "min_ms": timing["min_ms"],
                        "max_ms": timing["max_ms"],
                        "reps": timing["reps"],
                        "speedup": baseline_ms / ms,
                        "gflops": flops / ms / 1e6,
                    }
                    if compiled:
                        row["first_call_s"] = first_call_s
                    rows.append(row)
                    print(
                        f"  {size:13s} {threads}t {name:32s} {ms:9.1f} ms  x{row['speedup']:.2f}  "
                        f"{row['gflops']:.0f} GFLOP/s" + (f"  (first call {first_call_s:.0f} s)" if compiled else ""),
                        flush=True,
                    )
    finally:
        torch.set_num_threads(previous)
    print()
    print_table(
        rows,
        [
            ("size", "size", ""),
            ("threads", "threads", ""),
            ("config", "configuration", ""),
            ("median_ms", "median ms", ".1f"),
            ("min_ms", "min ms", ".1f"),
            ("max_ms", "max ms", ".1f"),
            ("speedup", "speedup vs baseline", ".2f"),
            ("gflops", "GFLOP/s", ".0f"),
            ("first_call_s", "first call s", ".0f"),
        ],
    )
    write_json(args.json, {"machine": info, "conv_flops": {s: None for s in args.sizes}, "rows": rows})


if __name__ == "__main__":
    main()
