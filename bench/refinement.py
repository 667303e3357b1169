"""What bounds the full-resolution refinement, the largest part of an optimised bf16 forward.

    python -m bench.refinement                       # 320x640, 2 threads
    python -m bench.refinement --size 384x1248 --json out.json

The refinement (StereoDRNet's six dilated residual blocks of 32 channels) runs at the input's full
resolution: 12 3x3 convolutions on (1, 32, H, W) maps, six in-place LeakyReLUs after the residual
adds (oneDNN takes no activation after a fused add), a warp, two stems and a final convolution.
This times its parts one by one, each on the same input every repetition (the data stays in
cache), in bf16 channels-last as the optimised network runs them, and the optimised module
itself; "sum of the blocks' parts" adds the parts as the six blocks call them. A module much
slower than that sum loses its time between the calls (maps leaving the cache), not in any one
of them. "GB/s" counts the bytes a part reads and writes once; "GFLOP/s" 2 FLOPs per
multiply-add. Random weights: latency does not depend on them.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ltnet.model import LTNet
from ltnet.model.optimize import optimize_for_inference
from ltnet.model.refinement import REFINE_DILATIONS, REFINE_LEAKY_SLOPE

from .harness import add_threads, machine_info, measure, new_parser, parse_size, print_table, write_json

CHANNELS = 32


def _map(height: int, width: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.randn(1, CHANNELS, height, width, generator=g).to(torch.bfloat16)
    return x.contiguous(memory_format=torch.channels_last)


def parts(height: int, width: int) -> list[dict]:
    """Rows {part, ms, GB/s or GFLOP/s} for the refinement's building blocks at H x W."""
    x, h = _map(height, width, 1), _map(height, width, 2)
    weight = (
        (torch.randn(CHANNELS, CHANNELS, 3, 3) * 0.05).to(torch.bfloat16).contiguous(memory_format=torch.channels_last)
    )
    bias = torch.zeros(CHANNELS, dtype=torch.bfloat16)
    map_gb = x.numel() * x.element_size() / 1e9
    conv_gflop = 2 * CHANNELS * CHANNELS * 9 * height * width / 1e9
    pointwise = torch.ops.mkldnn._convolution_pointwise
    rows = []

    def row(name: str, fn, *, maps: int = 0, flops: float = 0.0) -> None:
        t = measure(fn)
        entry = {"part": name, "ms": t["median_ms"]}
        if maps:
            entry["GB/s"] = maps * map_gb / (t["median_ms"] / 1e3)
        if flops:
            entry["GFLOP/s"] = flops / (t["median_ms"] / 1e3)
        rows.append(entry)

    row("copy of one map (x.clone())", lambda: x.clone(), maps=2)
    row("LeakyReLU in place (ATen)", lambda: F.leaky_relu_(x, REFINE_LEAKY_SLOPE), maps=2)
    for d in sorted(set(REFINE_DILATIONS)):
        geometry = ([d, d], [1, 1], [d, d], 1)
        row(
            f"conv + LeakyReLU, dilation {d}",
            lambda g=geometry: pointwise(h, weight, bias, *g, "leaky_relu", [REFINE_LEAKY_SLOPE], ""),
            flops=conv_gflop,
        )
        row(
            f"conv + residual add, dilation {d}",
            lambda g=geometry: pointwise.binary(h, x, weight, bias, *g, "add", 1.0, None, [], ""),
            flops=conv_gflop,
        )
    return rows


def module_ms(height: int, width: int) -> float:
    """Median ms of the optimised bf16 refinement module on random inputs of H x W."""
    torch.manual_seed(0)
    refinement = optimize_for_inference(LTNet(max_disp=64).eval(), precision="bf16").refinement
    g = torch.Generator().manual_seed(3)
    disp = torch.rand(1, 1, height, width, generator=g) * 64
    left, right = torch.randn(1, 3, height, width, generator=g), torch.randn(1, 3, height, width, generator=g)
    with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
        return measure(lambda: refinement(disp, left, right))["median_ms"]


def main(argv: list[str] | None = None) -> None:
    parser = new_parser(__doc__)
    parser.add_argument("--size", default="320x640", help="HxW")
    add_threads(parser, 2)
    args = parser.parse_args(argv)
    height, width = parse_size(args.size)
    torch.set_num_threads(args.threads)
    info = machine_info()
    print(f"refinement parts on {info['cpu']}, torch {info['torch']}, {args.threads} threads, {height}x{width}, bf16")
    with torch.inference_mode():
        rows = parts(height, width)
    by_name = {r["part"]: r["ms"] for r in rows}
    blocks = sum(
        by_name[f"conv + LeakyReLU, dilation {d}"]
        + by_name[f"conv + residual add, dilation {d}"]
        + by_name["LeakyReLU in place (ATen)"]
        for d in REFINE_DILATIONS
    )
    rows.append({"part": "sum of the blocks' parts (6 blocks)", "ms": blocks})
    rows.append({"part": "optimised refinement module (all of it)", "ms": module_ms(height, width)})
    columns = [("part", "part", ""), ("ms", "ms", ".2f"), ("GB/s", "GB/s", ".1f"), ("GFLOP/s", "GFLOP/s", ".0f")]
    print_table(rows, columns)
    write_json(
        args.json,
        {"size": [height, width], "threads": args.threads, "rows": rows},
        threads=args.threads,
        machine=info,
    )


if __name__ == "__main__":
    main()
