"""``ltnet info``: versions, native kernels, weights, threads and CPU features."""

from __future__ import annotations

import argparse

from ..exit_codes import EXIT_OK
from .options import new_parser

__all__ = ["add_info_parser", "run_info"]


def add_info_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """``ltnet info``: versions, native kernels, weights, threads and CPU features."""
    parser = new_parser(
        subparsers,
        "info",
        help="versions, native kernels, threads, CPU features",
        description="Print what decides whether and how fast ltnet runs here (paste it into bug reports).",
    )
    parser.set_defaults(handler=run_info)
    return parser


def run_info(args: argparse.Namespace) -> int:
    """Handler of ``ltnet info``."""
    from ..info import runtime_info

    info = runtime_info()
    labels = {
        "ltnet": "ltnet",
        "torch": "torch",
        "built_with_torch": "built with torch",
        "native_kernels": "native kernels",
        "default_weights": "default weights",
        "default_model": "default model",
        "fast_model": "fast model",
        "threads": "torch threads",
        "cpu": "cpu",
        "cpu_capability": "cpu capability",
        "cpu_flags": "cpu flags",
        "auto_precision": "precision auto",
    }
    width = max(map(len, labels.values()))
    for key, label in labels.items():
        print(f"{label:<{width}}  {info[key]}")
    return EXIT_OK
