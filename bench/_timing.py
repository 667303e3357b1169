"""The old name of :mod:`bench.harness`, kept while bench/predict.py is written against it.

Remove this module once bench/predict.py imports bench.harness.
"""

from __future__ import annotations

from .harness import cpu_model, git_commit, machine_info, machine_record, measure, print_table, write_json

__all__ = ["cpu_model", "git_commit", "machine_info", "machine_record", "measure", "print_table", "write_json"]
