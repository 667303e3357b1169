"""Training checkpoints: the files in a run's folder, their format, atomic writes, resuming.

Files in ``config.out``:

- ``last.pt``: the full training state (:func:`training_state`: weights, optimiser, scheduler,
  step, RNG states, config), written atomically (temporary file, fsync, rename), so a run killed
  at any moment resumes from the previous one. It is also a valid weights file for
  ``ltnet evaluate --weights`` / :class:`~ltnet.inference.StereoMatcher` (its ``state_dict`` and
  ``metadata`` are those of :meth:`LTNet.save`).
- ``step_<N>.pt``: the same, every ``snapshot_every`` steps (the newest ``keep_snapshots``).
- ``final.pt``: the final weights alone (:meth:`LTNet.save`); ``best.pt`` the best validation's.

Files are read through :func:`ltnet.model.checkpoint.load_file`.
"""

from __future__ import annotations

import os
import random
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn as nn

from .config import TrainConfig

__all__ = [
    "TRAIN_CHECKPOINT_FORMAT",
    "LAST_CHECKPOINT",
    "FINAL_WEIGHTS",
    "BEST_WEIGHTS",
    "SNAPSHOT_PATTERN",
    "RESUME_CHECKED_KEYS",
    "atomic_torch_save",
    "save_weights_atomically",
    "training_state",
    "restore_training_state",
    "rng_state",
    "set_rng_state",
    "load_training_checkpoint",
    "find_resume_checkpoint",
    "resume_checkpoint",
    "config_changes",
    "prune_snapshots",
    "AVERAGE_SNAPSHOT_PATTERN",
]

TRAIN_CHECKPOINT_FORMAT = "ltnet-train-v1"
LAST_CHECKPOINT = "last.pt"
FINAL_WEIGHTS = "final.pt"
BEST_WEIGHTS = "best.pt"
SNAPSHOT_PATTERN = "step_{:08d}.pt"
# Matches every SNAPSHOT_PATTERN name; zero-padded steps sort by name.
SNAPSHOT_GLOB = "step_*.pt"
# With a weight average (--ema-decay) each snapshot also writes the averaged weights, an
# LTNet.save file that StereoMatcher and load_model take.
AVERAGE_SNAPSHOT_PATTERN = "ema_step_{:08d}.pt"
AVERAGE_SNAPSHOT_GLOB = "ema_step_*.pt"
# Options whose change between a checkpoint and the resumed run is worth a warning.
RESUME_CHECKED_KEYS = ("dataset", "max_disp", "batch_size", "crop", "lr", "schedule", "seed")


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save`` to a temporary file in the same folder, fsync, then rename over ``path``:
    readers see the old file or the new one, never a partial one."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as file:
            torch.save(obj, file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    try:  # make the rename itself durable
        fd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError:
        pass


def save_weights_atomically(model: nn.Module, path: Path) -> None:
    """``model.save`` (:meth:`LTNet.save`) to a temporary file, then rename it over ``path``."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        model.save(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def rng_state() -> dict[str, Any]:
    """torch's, numpy's and Python's global RNG states (and CUDA's when in use), as tensors and
    plain values: checkpoints stay loadable with ``weights_only=True``."""
    np_state = np.random.get_state()
    state = {
        "torch": torch.get_rng_state(),
        # numpy's key as a tensor: checkpoints stay loadable with weights_only=True.
        "numpy": [
            np_state[0],
            torch.from_numpy(np_state[1].astype(np.int64)),
            int(np_state[2]),
            int(np_state[3]),
            float(np_state[4]),
        ],
        "python": random.getstate(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Mapping[str, Any]) -> None:
    """Restore the RNG states :func:`rng_state` returned."""
    torch.set_rng_state(state["torch"])
    name, key, pos, has_gauss, gauss = state["numpy"]
    np.random.set_state((name, key.numpy().astype(np.uint32), pos, has_gauss, gauss))
    version, internal, gauss_next = state["python"]
    random.setstate((version, tuple(internal), gauss_next))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def training_state(
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    *,
    step: int,
    elapsed_s: float,
    best: Mapping[str, Any] | None,
    world_size: int,
    config: TrainConfig,
    average: Any = None,
) -> dict[str, Any]:
    """The training checkpoint (what ``last.pt`` and ``step_<N>.pt`` hold).

    Args:
        model: the network (not its DDP wrapper: the keys carry no ``module.`` prefix).
        optimizer, scheduler: their states are saved.
        step: optimiser steps done.
        elapsed_s: training seconds so far.
        best: the best validation so far (``{<score name>: value, "step": N}``) or None.
        world_size: processes of the run.
        config: the run's config.
        average: the run's :class:`~ltnet.train.averaging.WeightAverage`, or None.
    """
    metadata = model.metadata() if hasattr(model, "metadata") else {}
    return {
        "format": TRAIN_CHECKPOINT_FORMAT,
        "state_dict": model.state_dict(),
        "metadata": metadata,
        "optimizer": optimizer.state_dict(),
        "scheduler": scheduler.state_dict(),
        "step": step,
        "elapsed_s": elapsed_s,
        "best": best,
        "world_size": world_size,
        "rng": rng_state(),
        "config": config.to_dict(),
        **({"average": average.state_dict()} if average is not None else {}),
    }


def restore_training_state(
    state: Mapping[str, Any], model: nn.Module, optimizer: torch.optim.Optimizer, scheduler: Any, average: Any = None
) -> dict[str, Any]:
    """Load a :func:`training_state` into ``model``, ``optimizer``, ``scheduler``, the RNGs and
    ``average`` (a checkpoint without an average restarts it from the loaded weights).

    Returns:
        ``{"step": int, "elapsed_s": float, "best": dict or None}``: the run's progress.
    """
    model.load_state_dict(state["state_dict"])
    optimizer.load_state_dict(state["optimizer"])
    scheduler.load_state_dict(state["scheduler"])
    if average is not None:
        if "average" in state:
            average.load_state_dict(state["average"])
        else:
            average.model.load_state_dict(model.state_dict())
    set_rng_state(state["rng"])
    return {"step": int(state["step"]), "elapsed_s": float(state.get("elapsed_s", 0.0)), "best": state.get("best")}


def load_training_checkpoint(path: Path) -> dict[str, Any]:
    """A training checkpoint file's contents.

    Raises:
        ValueError: the file is not a training checkpoint (e.g. ``final.pt``: weights only).
    """
    from ltnet.model.checkpoint import load_file

    state = load_file(path, "--resume")
    if not isinstance(state, Mapping) or state.get("format") != TRAIN_CHECKPOINT_FORMAT:
        raise ValueError(f"{path} is not a training checkpoint (no optimiser state): resume needs last.pt or step_*.pt")
    return dict(state)


def find_resume_checkpoint(out: str | os.PathLike) -> tuple[Path, dict[str, Any]] | None:
    """The newest loadable training checkpoint in ``out``: ``last.pt`` or the newest snapshot
    ``step_*.pt`` that loads, whichever is further; None when there is none. Unreadable files
    (truncated by a full disk, say) are skipped with a warning."""
    out = Path(out)

    def load(path: Path) -> dict[str, Any] | None:
        try:
            return load_training_checkpoint(path)
        except Exception as error:  # a truncated or foreign file: fall back to an older one
            warnings.warn(f"resume: skipping {path}: {str(error).splitlines()[0]}", stacklevel=3)
            return None

    found = []
    last = out / LAST_CHECKPOINT
    if last.is_file() and (state := load(last)) is not None:
        found.append((last, state))
    for path in sorted(out.glob(SNAPSHOT_GLOB), reverse=True):
        if (state := load(path)) is not None:
            found.append((path, state))
            break
    if not found:
        return None
    return max(found, key=lambda item: item[1]["step"])


def resume_checkpoint(resume: str, out: str | os.PathLike) -> tuple[Path, dict[str, Any]] | None:
    """The checkpoint ``--resume`` names: with "auto" :func:`find_resume_checkpoint` of ``out``
    (None: nothing to resume, a fresh start), else the file ``resume``.

    Raises:
        FileNotFoundError: ``resume`` is a path that does not exist.
        ValueError: it is not a training checkpoint.
    """
    if resume == "auto":
        return find_resume_checkpoint(out)
    path = Path(resume)
    if not path.is_file():
        raise FileNotFoundError(f"--resume: no such checkpoint: {path}")
    return path, load_training_checkpoint(path)


def config_changes(previous: Mapping[str, Any], config: TrainConfig) -> list[str]:
    """``"key old -> new"`` for each of :data:`RESUME_CHECKED_KEYS` that differs between a
    checkpoint's config (``previous``, a :meth:`TrainConfig.to_dict`) and ``config``."""
    current = config.to_dict()
    return [
        f"{key} {previous[key]!r} -> {getattr(config, key)!r}"
        for key in RESUME_CHECKED_KEYS
        if key in previous and previous[key] != current[key]
    ]


def prune_snapshots(out: str | os.PathLike, keep: int) -> None:
    """Delete all but the newest ``keep`` snapshots ``step_*.pt`` in ``out`` (0: keep all)."""
    if keep:
        for pattern in (SNAPSHOT_GLOB, AVERAGE_SNAPSHOT_GLOB):
            for old in sorted(Path(out).glob(pattern))[:-keep]:
                old.unlink()
