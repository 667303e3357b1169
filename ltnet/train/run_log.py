"""What a training run reports besides its checkpoints: CSV logs, JSON files, the progress bar and
TensorBoard. Only the main process (rank 0) writes.

Files in ``config.out``:

- ``log.csv``: one row every ``log_every`` steps (:func:`log_columns`: the loss and the
  objective's components, gradient norm, skipped steps, lr, throughput);
- ``val.csv``: one row per validation (the scorer's columns);
- ``config.json``: the resolved configuration and the machine; ``summary.json``: the outcome;
- ``tensorboard/`` with ``--tensorboard``.

This module imports no torch: the tensors it is given are summed, not inspected.
"""

from __future__ import annotations

import csv
import json
import os
import sys
import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "PROGRESS_INTERVAL_S",
    "TRAIN_LOG",
    "VAL_LOG",
    "log_columns",
    "CsvLog",
    "write_json",
    "StepWindow",
    "RunLog",
]

TRAIN_LOG = "log.csv"
VAL_LOG = "val.csv"
# The tqdm bar redraws at most this often (seconds): cheap in a log file too.
PROGRESS_INTERVAL_S = 1.0
# log.csv columns around the objective's components.
_LEADING_COLUMNS = ("step", "epoch", "lr", "loss")
_TRAILING_COLUMNS = ("grad_norm", "skipped", "pairs_per_s", "s_per_step", "elapsed_s")


def log_columns(components: Sequence[str]) -> tuple[str, ...]:
    """The columns of ``log.csv`` for an objective that logs ``components`` besides its loss."""
    return (*_LEADING_COLUMNS, *components, *_TRAILING_COLUMNS)


class CsvLog:
    """Append-only CSV with a fixed header; rows past a step can be dropped (resume)."""

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.path, self.columns = path, tuple(columns)

    def truncate_after(self, step: int) -> None:
        """Drop the rows of steps after ``step`` (they will be run again)."""
        if not self.path.is_file():
            return
        with open(self.path, newline="") as file:
            rows = [row for row in csv.DictReader(file) if int(float(row.get("step") or 0)) <= step]
        tmp = self.path.with_name(f".{self.path.name}.tmp")
        with open(tmp, "w", newline="") as file:
            writer = csv.DictWriter(file, self.columns, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(rows)
        os.replace(tmp, self.path)

    def append(self, row: Mapping[str, Any]) -> None:
        new = not self.path.is_file() or self.path.stat().st_size == 0
        with open(self.path, "a", newline="") as file:
            writer = csv.DictWriter(file, self.columns, extrasaction="ignore")
            if new:
                writer.writeheader()
            writer.writerow({k: _fmt(v) for k, v in row.items()})


def _fmt(value: Any) -> Any:
    if isinstance(value, float):
        return f"{value:.6g}"
    return value


def write_json(path: Path, obj: Any) -> None:
    """``obj`` as indented JSON, written to a temporary file and renamed over ``path``."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=2, default=str) + "\n")
    os.replace(tmp, path)


class StepWindow:
    """The logged values summed over the steps since the last log row, and the training time
    they took (:meth:`pause` takes out what was not training, e.g. a validation)."""

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.sums: dict[str, Any] = {}
        self.steps = 0
        self.start = time.perf_counter()

    def add(self, values: Mapping[str, Any]) -> None:
        """Add one step's values (scalar tensors, summed in float32)."""
        for key, value in values.items():
            self.sums[key] = self.sums.get(key, 0.0) + value.float()
        self.steps += 1

    def seconds(self) -> float:
        """Training seconds since the window started."""
        return time.perf_counter() - self.start

    def pause(self, seconds: float) -> None:
        """Leave ``seconds`` out of the window's time."""
        self.start += seconds


class RunLog:
    """``log.csv``, ``val.csv``, the progress bar and TensorBoard of one run.

    Args:
        out: the run's folder.
        train_columns: the columns of ``log.csv`` (:func:`log_columns`).
        val_columns: the columns of ``val.csv`` (``step`` and the scorer's).
        is_main: this process writes (rank 0); on the others every call but :meth:`open` and
            :meth:`close` does nothing.
    """

    def __init__(self, out: Path, train_columns: Sequence[str], val_columns: Sequence[str], is_main: bool) -> None:
        self.out = Path(out)
        self.is_main = is_main
        self.train = CsvLog(self.out / TRAIN_LOG, train_columns)
        self.val = CsvLog(self.out / VAL_LOG, val_columns)
        self.bar: Any = None
        self.writer: Any = None

    def truncate_after(self, step: int) -> None:
        """Drop both logs' rows after ``step`` (a resumed run runs them again)."""
        if self.is_main:
            self.train.truncate_after(step)
            self.val.truncate_after(step)

    def open(self, total: int, initial: int, progress: bool, tensorboard: bool, desc: str = "ltnet train") -> None:
        """Start the progress bar (at ``initial`` of ``total`` steps) and, with ``tensorboard``,
        the TensorBoard writer (a warning when the package is missing)."""
        from tqdm import tqdm

        self.writer = self._tensorboard() if tensorboard and self.is_main else None
        self.bar = tqdm(
            total=total,
            initial=initial,
            desc=desc,
            unit="step",
            dynamic_ncols=True,
            mininterval=PROGRESS_INTERVAL_S,
            disable=not (progress and self.is_main),
            file=sys.stderr,
        )

    def _tensorboard(self) -> Any:
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:
            warnings.warn(
                "--tensorboard: the tensorboard package is not installed; logging to log.csv only", stacklevel=3
            )
            return None
        return SummaryWriter(str(self.out / "tensorboard"))

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None
        if self.writer is not None:
            self.writer.close()
            self.writer = None

    def train_row(self, row: Mapping[str, Any], postfix: Mapping[str, str], scalars: Sequence[str]) -> None:
        """A row of ``log.csv``; ``postfix`` goes to the progress bar, the ``scalars`` of ``row``
        to TensorBoard (``train/<name>``)."""
        if self.is_main:
            self.train.append(row)
        if self.bar is not None:
            self.bar.set_postfix(refresh=False, **postfix)
        if self.writer is not None:
            for key in scalars:
                self.writer.add_scalar(f"train/{key}", row[key], row["step"])

    def val_row(self, step: int, result: Mapping[str, float], scalars: Sequence[str]) -> None:
        """A row of ``val.csv``; the ``scalars`` of ``result`` to TensorBoard (``val/<name>``)."""
        if self.is_main:
            self.val.append({"step": step, **result})
        if self.writer is not None:
            for key in scalars:
                self.writer.add_scalar(f"val/{key}", result[key], step)

    def advance(self) -> None:
        """One more step on the progress bar."""
        if self.bar is not None:
            self.bar.update(1)
