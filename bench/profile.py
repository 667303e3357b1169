"""Where one LTNet forward spends its time: per-module table, plain against optimised, fp32 and bf16.

    python -m bench.profile                                  # 320x640, max_disp 64, 2 threads
    python -m bench.profile --size 384x1248 --max-disp 192 --threads 1 2 --repeats 5 --json out.json

Rows: LTNet's top-level submodules (each summed over its calls: the feature extractor and the
hourglass run once per view), the four cost-volume operators (timed around their calls through
the model's operator namespace; not counted again in the module that calls them), "other" (the
glue in LTNet.forward: concatenations, softmax, superpixel upsampling) and the total. Columns: one
per configuration, the median over --repeats forwards after one warm-up, in milliseconds and as a
share of that configuration's total.

Configurations: the model as built ("plain"), optimize_for_inference ("optimised": BatchNorms
folded, channels-last convolutions of >= 16 channels), and the optimised model without
channels-last, to see where that pays; each in fp32 and in bf16 (CPU autocast, as StereoMatcher
runs it). Random weights: latency does not depend on them. Forward hooks cost a few microseconds
per module call, nothing at this scale.
"""

from __future__ import annotations

import contextlib
import statistics
import time
from collections import defaultdict
from collections.abc import Callable
from types import ModuleType

import torch

from ltnet.model import LTNet
from ltnet.model.optimize import optimize_for_inference

from .harness import add_max_disp, add_threads, machine_info, new_parser, parse_size, print_table, write_json

OPS = ("correlation_volumes", "geometry_target_volume", "topk_soft_argmin", "forward_warp")
OTHER, TOTAL = "other", "total"


class _TimedOps:
    """Stands in for the model's operator namespace and reports each op's wall time to a timer."""

    def __init__(self, ops: ModuleType, timer: ModuleTimer) -> None:
        self._ops = ops
        self._timer = timer

    def __getattr__(self, name: str) -> Callable:
        function = getattr(self._ops, name)
        if name not in OPS:
            return function

        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return function(*args, **kwargs)
            finally:
                self._timer.add_op(name, time.perf_counter() - start)

        return timed


class ModuleTimer:
    """Per-part wall times of one forward of an LTNet: top-level children and operators.

    The parts are disjoint and add up to the forward: an operator called inside a child (the
    warp inside ``consis_refinement``) counts for the operator, not for the child.

    Args:
        model: the LTNet (plain or optimised). Its operator namespace is swapped for a timed one
            while the timer is active (bench only: ``_ops`` is private to LTNet).
    """

    def __init__(self, model: LTNet) -> None:
        self.model = model
        self.times: dict[str, float] = defaultdict(float)
        self._current: str | None = None  # the top-level child running now

    def add_op(self, name: str, seconds: float) -> None:
        self.times[f"op {name}"] += seconds
        if self._current is not None:
            self.times[self._current] -= seconds  # the child's own time excludes it

    @contextlib.contextmanager
    def active(self):
        starts: dict[str, float] = {}
        handles = []
        for name, child in self.model.named_children():

            def before(module, args, name=name):
                self._current = name
                starts[name] = time.perf_counter()

            def after(module, args, output, name=name):
                self.times[name] += time.perf_counter() - starts.pop(name)
                self._current = None

            handles.append(child.register_forward_pre_hook(before))
            handles.append(child.register_forward_hook(after))
        ops = self.model._ops
        self.model._ops = _TimedOps(ops, self)
        try:
            yield self
        finally:
            self.model._ops = ops
            self._current = None
            for handle in handles:
                handle.remove()

    def run(self, left: torch.Tensor, right: torch.Tensor, precision: str) -> dict[str, float]:
        """One forward; {part: seconds}, with "other" and "total"."""
        self.times.clear()
        autocast = torch.autocast("cpu", dtype=torch.bfloat16) if precision == "bf16" else contextlib.nullcontext()
        with self.active(), torch.inference_mode(), autocast:
            start = time.perf_counter()
            self.model(left, right)
            total = time.perf_counter() - start
        parts = dict(self.times)
        parts[OTHER] = total - sum(parts.values())
        parts[TOTAL] = total
        return parts


def configurations(max_disp: int) -> dict[str, tuple[LTNet, str]]:
    """name -> (model, precision)."""
    torch.manual_seed(0)
    model = LTNet(max_disp=max_disp).eval()
    configs = {}
    for precision in ("fp32", "bf16"):
        configs[f"plain {precision}"] = (model, precision)
        configs[f"optimised {precision}"] = (optimize_for_inference(model, precision=precision), precision)
        configs[f"optimised {precision}, unfused"] = (
            optimize_for_inference(model, precision=precision, fuse=False),
            precision,
        )
        configs[f"optimised {precision}, no channels-last"] = (
            optimize_for_inference(model, precision=precision, channels_last=False),
            precision,
        )
    return configs


def profile(model: LTNet, precision: str, left: torch.Tensor, right: torch.Tensor, repeats: int) -> dict[str, float]:
    """{part: median milliseconds} over ``repeats`` forwards after one warm-up."""
    timer = ModuleTimer(model)
    timer.run(left, right, precision)  # warm-up: oneDNN picks its kernels on the first call
    runs = [timer.run(left, right, precision) for _ in range(repeats)]
    return {part: statistics.median(r.get(part, 0.0) for r in runs) * 1e3 for part in runs[0]}


def main(argv: list[str] | None = None) -> None:
    parser = new_parser(__doc__)
    parser.add_argument("--size", default="320x640", help="HxW, multiples of 32")
    add_max_disp(parser, 64)
    add_threads(parser, [2], many=True)
    parser.add_argument("--repeats", type=int, default=3, help="timed forwards per configuration")
    parser.add_argument("--configs", nargs="+", default=None, help="names of the configurations to run (omitted: all)")
    args = parser.parse_args(argv)
    height, width = parse_size(args.size)
    info = machine_info()
    print(f"LTNet per-module profile on {info['cpu']}, torch {info['torch']}, commit {info['commit']}")
    print(f"{height}x{width}, max_disp {args.max_disp}, median of {args.repeats} forwards, milliseconds (share)")
    g = torch.Generator().manual_seed(1)
    left, right = torch.randn(1, 3, height, width, generator=g), torch.randn(1, 3, height, width, generator=g)
    configs = configurations(args.max_disp)
    if args.configs:
        configs = {name: configs[name] for name in args.configs}
    results = []
    previous = torch.get_num_threads()
    try:
        for threads in args.threads:
            torch.set_num_threads(threads)
            table: dict[str, dict[str, float]] = {}
            for name, (model, precision) in configs.items():
                table[name] = profile(model, precision, left, right, args.repeats)
                print(f"  {threads}t {name:36s} {table[name][TOTAL]:9.1f} ms", flush=True)
            # Children in registration order that ran (the training heads do not in eval mode).
            children = [n for n, _ in LTNet(max_disp=args.max_disp).named_children()]
            ran = [n for n in children if any(n in t for t in table.values())]
            parts = ran + [f"op {op}" for op in OPS] + [OTHER, TOTAL]
            rows = []
            for part in parts:
                row = {"part": part}
                for name in configs:
                    ms = table[name].get(part, 0.0)
                    row[name] = f"{ms:.1f} ({100 * ms / table[name][TOTAL]:.0f}%)"
                rows.append(row)
            print(f"\n{threads} thread(s)")
            print_table(rows, [("part", "part", "")] + [(name, name, "") for name in configs])
            results.append({"threads": threads, "milliseconds": table})
    finally:
        torch.set_num_threads(previous)
    write_json(
        args.json,
        {"size": [height, width], "max_disp": args.max_disp, "repeats": args.repeats, "results": results},
        threads=args.threads,
        machine=info,
    )


if __name__ == "__main__":
    main()
