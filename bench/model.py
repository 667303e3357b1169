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

The real-time rows (``--realtime``: only those) time what a user runs, ``StereoMatcher`` on numpy
images (the packaged weights, ``precision="auto"``), for the default and the fast model, against
OpenCV's StereoSGBM (3-way, the validation set's settings: ``ltnet.sgbm.sgbm_disparity``
without the left-right check) in the same process with the same threads, on the Motorcycle pair
resized to each size; "x SGBM" is row time / SGBM time, SGBM and the fast model timed call by call
in turn (``harness.measure_alternating``) so that the machine's drift does not skew their ratio.
The fast model's GFLOP and its time per part (forward hooks on the optimised network's parts;
"operators and glue" is the rest) follow.

The "compiled" rows are the optimised network through ``torch.compile`` (inductor, freezing,
``dynamic=False``), compiled afresh for each size and thread count; "first call s" is that compile
plus one run, warm or cold depending on what inductor's on-disk cache already holds
(``--no-compile`` skips them). They measure a lever, not what StereoMatcher runs: on the 2-core
AMX machine they were no faster than the optimised eager network (docs/latency.md).
"""

from __future__ import annotations

import contextlib
import statistics
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from ltnet.model import LTNet
from ltnet.precision import bf16_inference_supported

from .harness import add_threads, machine_info, measure, measure_alternating, new_parser, print_table, write_json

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


# The columns every row of both tables has: (key, header, format).
TIMING_COLUMNS = (
    ("size", "size", ""),
    ("threads", "threads", ""),
    ("config", "configuration", ""),
    ("median_ms", "median ms", ".1f"),
    ("min_ms", "min ms", ".1f"),
    ("max_ms", "max ms", ".1f"),
)
# The refinement is timed when the network has one (``refine_channels``).
FAST_PARTS = ("feature", "decode", "match", "target", "hourglass", "guide", "upsample_weights", "refine")


def _demo_pair(height: int, width: int):
    import cv2

    from ltnet.io.demo import load_demo_pair

    left, right, _ = load_demo_pair()
    return tuple(cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA) for image in (left, right))


def fast_part_times(network, left, right, min_time: float) -> dict:
    """Median ms of each top-level part of a (optimised) FastLTNet forward, and the total."""
    spent: dict = {}
    handles = []
    names = [name for name in FAST_PARTS if getattr(network, name, None) is not None]
    for name in names:
        module = getattr(network, name)

        def pre(_module, _inputs, name=name):
            spent.setdefault("_start", {})[name] = time.perf_counter()

        def post(_module, _inputs, _output, name=name):
            spent[name] = spent.get(name, 0.0) + time.perf_counter() - spent["_start"][name]

        # The backbone (through its levels() method) and the upsampling-weight head (part by
        # part) are not called as modules: time their children instead.
        targets = list(module.children()) if name in ("feature", "guide") else [module]
        for target in targets:
            handles.append(target.register_forward_pre_hook(pre))
            handles.append(target.register_forward_hook(post))
    try:
        with torch.inference_mode():
            for _ in range(2):
                network(left, right)
            totals = {name: [] for name in (*names, "total")}
            start = time.perf_counter()
            while len(totals["total"]) < 5 or time.perf_counter() - start < min_time:
                spent.clear()
                t0 = time.perf_counter()
                network(left, right)
                totals["total"].append((time.perf_counter() - t0) * 1e3)
                for name in names:
                    totals[name].append(spent.get(name, 0.0) * 1e3)
    finally:
        for handle in handles:
            handle.remove()
    parts = {name: statistics.median(values) for name, values in totals.items()}
    parts["operators and glue"] = parts["total"] - sum(parts[name] for name in names)
    return parts


def realtime_rows(sizes: list[str], threads_list: list[int], min_time: float) -> tuple[list, list]:
    """(rows: SGBM, the fast and the default StereoMatcher per size and thread count; the fast
    model's FLOPs and per-part times)."""
    import warnings

    import cv2

    from ltnet.inference import StereoMatcher
    from ltnet.sgbm import sgbm_disparity

    rows, parts = [], []
    previous = cv2.getNumThreads()
    try:
        for size in sizes:
            H, W, max_disp = SIZES[size]
            left, right = _demo_pair(H, W)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # no shipped fast weights yet: random, timing is the same
                matchers = {
                    "fast model (StereoMatcher)": StereoMatcher(model="fast", max_disp=max_disp),
                    "default model (StereoMatcher)": StereoMatcher(max_disp=max_disp),
                }
            for threads in threads_list:
                torch.set_num_threads(threads)
                cv2.setNumThreads(threads)
                # SGBM and the fast model in turn (their ratio is the goal); the default model,
                # 30x slower, on its own.
                fast = matchers["fast model (StereoMatcher)"]
                paired = measure_alternating(
                    {
                        "sgbm": lambda l=left, r=right, d=max_disp: sgbm_disparity(l, r, d, lr_check=None),
                        "fast": lambda m=fast, l=left, r=right: m.compute(l, r),
                    },
                    min_time=2 * min_time,
                    min_reps=5,
                )
                sgbm = paired["sgbm"]
                sgbm_ms = sgbm["median_ms"]
                rows.append({"size": size, "threads": threads, "config": "StereoSGBM 3-way", "x_sgbm": 1.0, **sgbm})
                for name, matcher in matchers.items():
                    if matcher is fast:
                        timing = paired["fast"]
                    else:
                        timing = measure(
                            lambda m=matcher, l=left, r=right: m.compute(l, r), min_time=min_time, min_reps=3
                        )
                    row = {"size": size, "threads": threads, "config": f"{name}, {matcher.precision}", **timing}
                    row["x_sgbm"] = timing["median_ms"] / sgbm_ms
                    rows.append(row)
                    print(
                        f"  {size:13s} {threads}t {row['config']:40s} {row['median_ms']:8.1f} ms  "
                        f"{row['x_sgbm']:.2f}x SGBM",
                        flush=True,
                    )
                padded = fast.padded_size(H, W)
                x = torch.randn(2, 1, 3, *padded, generator=torch.Generator().manual_seed(0))
                with contextlib.nullcontext() if fast.precision == "fp32" else _context("bf16"):
                    times = fast_part_times(fast.network, x[0], x[1], min_time)
                flops = count_flops(fast.model, x[0], x[1])
                parts.append({"size": size, "threads": threads, "gflop": flops / 1e9, "parts_ms": times})
    finally:
        cv2.setNumThreads(previous)
    return rows, parts


def main(argv: list[str] | None = None) -> None:
    parser = new_parser(__doc__)
    parser.add_argument("--sizes", nargs="+", default=list(SIZES), choices=list(SIZES), help="HxW/max_disp")
    add_threads(parser, [1, 2], many=True)
    parser.add_argument("--min-time", type=float, default=2.0, help="seconds of timing per row")
    parser.add_argument("--no-compile", action="store_true", help="leave out the torch.compile rows")
    parser.add_argument("--realtime", action="store_true", help="only the real-time rows (SGBM, fast, default)")
    args = parser.parse_args(argv)
    info = machine_info()
    print(f"LTNet end-to-end benchmark on {info['cpu']}, torch {info['torch']}, commit {info['commit']}")
    rows = []
    previous = torch.get_num_threads()
    try:
        realtime, parts = realtime_rows(args.sizes, args.threads, args.min_time)
        print()
        print_table(
            realtime,
            [*TIMING_COLUMNS, ("x_sgbm", "x SGBM", ".2f")],
        )
        for entry in parts:
            cells = ", ".join(f"{name} {ms:.1f}" for name, ms in entry["parts_ms"].items())
            print(f"fast model {entry['size']} {entry['threads']}t: {entry['gflop']:.2f} GFLOP; ms per part: {cells}")
        print()
        for size in [] if args.realtime else args.sizes:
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
            *TIMING_COLUMNS,
            ("speedup", "speedup vs baseline", ".2f"),
            ("gflops", "GFLOP/s", ".0f"),
            ("first_call_s", "first call s", ".0f"),
        ],
    )
    write_json(
        args.json, {"realtime_rows": realtime, "fast_parts": parts, "rows": rows}, threads=args.threads, machine=info
    )


if __name__ == "__main__":
    main()
