"""Shared timing and reporting helpers for the benchmarks."""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch


def measure(fn: Callable[[], object], *, min_time: float = 0.4, min_reps: int = 5, warmup: int = 2) -> dict:
    """Median and spread (min, max) of fn's wall time in milliseconds."""
    for _ in range(warmup):
        fn()
    times = []
    start = time.perf_counter()
    while len(times) < min_reps or time.perf_counter() - start < min_time:
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
        if len(times) >= 200:
            break
    return {"median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times), "reps": len(times)}


def cpu_model() -> str:
    """The CPU's name: /proc/cpuinfo's "model name" on x86, the core named by its numbers on ARM."""
    from ltnet.precision import read_cpuinfo

    return read_cpuinfo()[0] or platform.processor() or platform.machine() or "unknown"


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).resolve().parent,
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def machine_info() -> dict:
    return {
        "cpu": cpu_model(),
        "logical_cpus": os.cpu_count(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch": torch.__version__,
        "python": platform.python_version(),
        "commit": git_commit(),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
    }


def machine_record(threads: int | Sequence[int] | None = None) -> dict[str, Any]:
    """What a measurement ran on, for every bench JSON (its ``"machine_record"``): which kernels
    ran, not only which machine.

    Args:
        threads: the torch thread count(s) of the measurement. Default: torch's current one.

    Returns:
        ``cpu_model``, ``arch`` (platform.machine()), ``isa_flags`` ({flag: present} for the
        flags that pick oneDNN's and ATen's kernels, x86's and ARM's: ltnet.info.CPU_FLAGS),
        ``onednn_max_cpu_isa`` (the cap in force, ltnet.precision.onednn_isa_cap(); None: no
        cap) with ``onednn_isa_env`` (the variables as set), ``aten_cpu_capability`` (ATen's
        kernels' level, which ATEN_CPU_CAPABILITY sets), ``bf16_hardware`` (what runs bf16
        natively under that cap, or None), ``bf16_inference`` (whether bf16 runs at all),
        ``auto_precision`` (what precision "auto" picks here), ``torch``, ``threads``,
        ``logical_cpus``.
    """
    from ltnet.info import CPU_FLAGS
    from ltnet.precision import (
        ONEDNN_ISA_ENV,
        bf16_hardware,
        bf16_inference_supported,
        onednn_isa_cap,
        read_cpuinfo,
        resolve_precision,
    )

    model, flags = read_cpuinfo()
    if threads is None:
        threads = torch.get_num_threads()
    return {
        "cpu_model": model or platform.processor() or platform.machine() or "unknown",
        "arch": platform.machine(),
        "isa_flags": {flag: flag in flags for flag in CPU_FLAGS},
        "onednn_max_cpu_isa": onednn_isa_cap(),
        "onednn_isa_env": {name: os.environ[name] for name in ONEDNN_ISA_ENV if name in os.environ},
        "aten_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "bf16_hardware": bf16_hardware(),
        "bf16_inference": bf16_inference_supported(),
        "auto_precision": resolve_precision("auto")[0],
        "torch": torch.__version__,
        "threads": threads if isinstance(threads, int) else list(threads),
        "logical_cpus": os.cpu_count(),
    }


def print_table(rows: list[dict], columns: list[tuple[str, str, str]]) -> None:
    """columns: (key, header, format spec)."""

    def cell(row: dict, key: str, spec: str) -> str:
        if key not in row:
            return "-"  # a row without this measurement (e.g. the SGBM row of a bf16 column)
        return format(row[key], spec) if spec else str(row[key])

    cells = [[cell(row, key, spec) for key, _, spec in columns] for row in rows]
    widths = [max(len(h), *(len(c[i]) for c in cells)) if cells else len(h) for i, (_, h, _) in enumerate(columns)]
    print("| " + " | ".join(h.ljust(w) for (_, h, _), w in zip(columns, widths)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for c in cells:
        print("| " + " | ".join(v.rjust(w) for v, w in zip(c, widths)) + " |")


def write_json(path: str | None, payload: dict) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(payload, indent=2))
        print(f"wrote {path}")
