"""The one harness every benchmark uses: its parser and shared flags, the timing, the table and
the JSON with the machine it ran on.

A benchmark (``python -m bench.NAME``) builds its parser with :func:`new_parser` (``--json PATH``
included; help texts follow the ``ltnet`` commands' convention, defaults appended), adds the
shared flags it takes (:func:`add_threads`, :func:`add_weights`, :func:`add_max_disp`,
:func:`add_precision`), times with :func:`measure`, prints with :func:`print_table` and writes
with :func:`write_json`, which embeds :func:`machine_info` and :func:`machine_record`: the
machines differ from day to day, and a number means little without its CPU, ISA and commit.
"""

from __future__ import annotations

import argparse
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

from ltnet.cli.options import HelpFormatter
from ltnet.model.constants import DEFAULT_MAX_DISP
from ltnet.precision import PRECISION_CHOICES

__all__ = [
    "new_parser",
    "add_threads",
    "add_weights",
    "add_max_disp",
    "add_precision",
    "parse_size",
    "measure",
    "measure_alternating",
    "cpu_model",
    "git_commit",
    "machine_info",
    "machine_record",
    "print_table",
    "write_json",
]

# measure(): at most this many timed calls, however short each is.
MAX_REPS = 200


# ----------------------------------------------------------------------------------- flags


def new_parser(doc: str | None) -> argparse.ArgumentParser:
    """A benchmark's parser: ``doc`` (its module docstring) as the description, line breaks kept,
    and ``--json PATH``."""
    parser = argparse.ArgumentParser(description=doc, formatter_class=HelpFormatter)
    parser.add_argument(
        "--json", default=None, metavar="PATH", help="also write the results here, with the machine record"
    )
    return parser


def add_threads(
    parser: argparse.ArgumentParser, default: Any = None, *, many: bool = False, omitted: str = "torch's default"
) -> None:
    """``--threads N`` (torch threads), or with ``many`` ``--threads N [N ...]`` (one run per
    count); ``omitted`` says what leaving it out gives when ``default`` is None."""
    text = "torch thread counts, one run each" if many else "torch threads"
    if default is None:
        text += f" (omitted: {omitted})"
    parser.add_argument("--threads", type=int, nargs="+" if many else None, default=default, metavar="N", help=text)


def add_weights(parser: argparse.ArgumentParser) -> None:
    """``--weights FILE``: LTNet weights, the shipped ones when omitted (kept a string: it goes
    into the JSON as given)."""
    parser.add_argument("--weights", default=None, metavar="FILE", help="LTNet weights (omitted: the shipped ones)")


def add_max_disp(
    parser: argparse.ArgumentParser,
    default: Any = DEFAULT_MAX_DISP,
    *,
    type: type = int,
    help: str = "disparity search range in pixels",
) -> None:
    """``--max-disp N``: the disparity search range in pixels (``help`` for another meaning)."""
    parser.add_argument("--max-disp", type=type, default=default, metavar="N", help=help)


def add_precision(parser: argparse.ArgumentParser, default: str) -> None:
    """``--precision {auto,fp32,bf16}``."""
    parser.add_argument(
        "--precision", default=default, choices=PRECISION_CHOICES, help="auto: bf16 where the CPU runs it natively"
    )


def parse_size(text: str) -> tuple[int, int]:
    """``"320x640"`` -> (320, 640): height and width."""
    height, _, width = text.partition("x")
    return int(height), int(width)


# ---------------------------------------------------------------------------------- timing


def measure(fn: Callable[[], object], *, min_time: float = 0.4, min_reps: int = 5, warmup: int = 2) -> dict:
    """Median and spread of ``fn``'s wall time, after ``warmup`` untimed calls.

    Args:
        fn: the call to time, no arguments.
        min_time: time for at least this many seconds...
        min_reps: ...and at least this many calls (at most :data:`MAX_REPS`).
        warmup: untimed calls first (oneDNN picks its kernels on the first).

    Returns:
        ``median_ms``, ``min_ms``, ``max_ms`` (milliseconds) and ``reps``.
    """
    for _ in range(warmup):
        fn()
    times = []
    start = time.perf_counter()
    while len(times) < min_reps or time.perf_counter() - start < min_time:
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
        if len(times) >= MAX_REPS:
            break
    return {"median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times), "reps": len(times)}


def measure_alternating(
    fns: dict[str, Callable[[], object]], *, min_time: float = 0.4, min_reps: int = 5, warmup: int = 2
) -> dict[str, dict]:
    """:func:`measure` for several calls at once, one call of each in turn, so that a ratio of
    their times is not skewed by the machine's load drifting between two blocks of timing (on
    these shared machines a run's median moves by a third from one minute to the next).

    Args:
        fns: name -> the call to time.
        min_time: time for at least this many seconds in all...
        min_reps: ...and at least this many rounds (at most :data:`MAX_REPS`).
        warmup: untimed rounds first.

    Returns:
        name -> ``median_ms``, ``min_ms``, ``max_ms``, ``reps``.
    """
    for _ in range(warmup):
        for fn in fns.values():
            fn()
    times: dict[str, list[float]] = {name: [] for name in fns}
    start = time.perf_counter()
    rounds = 0
    while rounds < min_reps or time.perf_counter() - start < min_time:
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - t0) * 1e3)
        rounds += 1
        if rounds >= MAX_REPS:
            break
    return {
        name: {"median_ms": statistics.median(t), "min_ms": min(t), "max_ms": max(t), "reps": len(t)}
        for name, t in times.items()
    }


# --------------------------------------------------------------------------------- machine


def cpu_model() -> str:
    """The CPU's name: /proc/cpuinfo's "model name" on x86, the core named by its numbers on ARM."""
    from ltnet.precision import read_cpuinfo

    return read_cpuinfo()[0] or platform.processor() or platform.machine() or "unknown"


def git_commit() -> str:
    """The repository's short commit, or "unknown" outside a git checkout."""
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


def machine_info() -> dict[str, Any]:
    """The short summary the benchmarks print in their first line (the JSON's ``"machine"``):
    ``cpu``, ``logical_cpus``, ``cpu_capability``, ``torch``, ``python``, ``commit``, ``date``."""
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
        ``logical_cpus``, ``commit`` (:func:`git_commit`).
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
        "commit": git_commit(),
    }


# -------------------------------------------------------------------------------- reporting


def print_table(rows: list[dict], columns: Sequence[tuple[str, str, str]]) -> None:
    """One markdown table, numbers right-aligned.

    Args:
        rows: one dict per row; a key a row lacks shows as "-".
        columns: (key, header, format spec; "" for ``str``).
    """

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


def write_json(
    path: str | os.PathLike | None,
    payload: dict[str, Any],
    *,
    threads: int | Sequence[int] | None = None,
    machine: dict[str, Any] | None = None,
) -> None:
    """Write ``payload`` as JSON to ``path`` (nothing when None), after the machine it ran on.

    Args:
        path: the file (its folder is created); None: write nothing (``--json`` left out).
        payload: the results (``rows`` and what else the benchmark records).
        threads: the torch thread count(s) of the measurement, for :func:`machine_record`.
        machine: the :func:`machine_info` the benchmark printed at its start (default: a new one).

    The file holds ``machine`` and ``machine_record`` first, then ``payload``'s keys (a payload
    that brings its own ``machine`` or ``machine_record`` keeps it).
    """
    if not path:
        return
    record = {"machine": machine or machine_info(), "machine_record": machine_record(threads), **payload}
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(record, indent=2))
    print(f"wrote {path}")
