"""Test-time adaptation as a training run: self-supervised fine-tuning on a folder of the
user's own pairs (no ground truth), with a held-out split that keeps the best weights.

:func:`adapt_to_folder` trains with :class:`~ltnet.train.trainer.Trainer` on crops of the
folder's pairs under the photometric loss of :func:`ltnet.adapt.adapt_to_pair` (without its
SGBM anchors), scores every snapshot on the held-out pairs, and writes ``adapted.pt``: the best
of those and the starting weights, so the result is never worse than the start by that score.
One pair at a time, no training run: :mod:`ltnet.adapt`.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any

import torch

from ltnet.adapt import default_loss
from ltnet.data.datasets import StereoDataset, StereoPair
from ltnet.data.formats import read_image
from ltnet.data.transforms import RandomCrop
from ltnet.io.pairs import find_pairs, pair_folders
from ltnet.losses.photometric import SelfSupervisedLoss
from ltnet.model.checkpoint import load_file
from ltnet.model.constants import DISP_MULTIPLE, SIZE_MULTIPLE, round_up
from ltnet.model.loading import load_model
from ltnet.model.optimize import to_channels_last

from .checkpoints import BEST_WEIGHTS, FINAL_WEIGHTS, save_weights_atomically
from .config import AdaptConfig, make_config
from .distributed import resolve_device
from .objectives import SelfSupervisedObjective
from .run_log import write_json
from .scorers import PhotometricScorer
from .trainer import TRAIN_CHANNELS_LAST_DIMS, TRAIN_CHANNELS_LAST_MIN_CHANNELS, Trainer

__all__ = ["adapt_to_folder", "default_loss_without_anchors", "START_WEIGHTS", "ADAPTED_WEIGHTS", "ADAPT_SUMMARY"]

# What an adaptation run writes in its folder, beside the trainer's files.
START_WEIGHTS = "start.pt"
ADAPTED_WEIGHTS = "adapted.pt"
ADAPT_SUMMARY = "adapt_summary.json"
# The run's options, read back on resume to refuse a run resumed with other weights or pairs.
ADAPT_OPTIONS = "adapt_options.json"
_FOLDER = AdaptConfig()


def _split(count: int, held_out: float, seed: int) -> tuple[list[int], list[int]]:
    """(train, held-out) indices: a seeded shuffle, at least one pair on each side."""
    if count < 2:
        raise ValueError(f"adapt_to_folder: needs at least 2 pairs (one held out), got {count}")
    order = torch.randperm(count, generator=torch.Generator().manual_seed(seed)).tolist()
    held = min(count - 1, max(1, round(count * held_out)))
    return sorted(order[held:]), sorted(order[:held])


def _crop_for(first_left: str, crop: tuple[int, int], max_disp: int) -> tuple[int, int]:
    """The training crop: ``crop`` shrunk to the first pair's image (multiples of 32, at least
    max_disp wide). Every pair must be at least that large (the crop says which is not)."""
    height, width = read_image(first_left).shape[:2]
    h = min(crop[0], height // SIZE_MULTIPLE * SIZE_MULTIPLE)
    w = min(crop[1], width // SIZE_MULTIPLE * SIZE_MULTIPLE)
    if h < SIZE_MULTIPLE or w < max(SIZE_MULTIPLE, max_disp):
        raise ValueError(
            f"adapt_to_folder: the images ({width} x {height}) are too small for crops of at least "
            f"{SIZE_MULTIPLE} x {max(SIZE_MULTIPLE, max_disp)} (max_disp {max_disp}); pass a smaller max_disp"
        )
    return h, w


def _weights_label(weights: Any) -> str | None:
    """How the starting weights were named, for the resume check (None: the shipped weights)."""
    if weights is None:
        return None
    if isinstance(weights, (str, os.PathLike)):
        return str(Path(weights).resolve())
    return f"<{type(weights).__name__}>"


def _check_resumed_options(path: Path, options: dict[str, Any]) -> None:
    """A run folder holds one adaptation: resuming it with other weights or pairs is refused."""
    recorded = json.loads(path.read_text())
    changed = [key for key in ("weights", "left_dir", "right_dir", "max_disp") if recorded.get(key) != options[key]]
    if changed:
        details = "; ".join(f"{key}: {recorded.get(key)!r} in the run, {options[key]!r} now" for key in changed)
        raise ValueError(
            f"adapt_to_folder: {path.parent} holds an adaptation of other inputs ({details}); "
            "pass the same ones to resume, or another out folder (or resume=False / --restart to start it over)"
        )


def _keep_adapted_weights(out: Path, kept_start: bool) -> Path:
    """Put the chosen weights at ``adapted.pt``: the start's when no step beat it, else the
    trainer's ``best.pt``, moved (not copied: one file per set of weights). A resumed run whose
    steps found nothing better has no new ``best.pt``: the earlier run's ``adapted.pt`` stays."""
    adapted = out / ADAPTED_WEIGHTS
    if kept_start:
        tmp = adapted.with_name(f".{adapted.name}.tmp-{os.getpid()}")
        tmp.write_bytes((out / START_WEIGHTS).read_bytes())
        os.replace(tmp, adapted)
    elif (out / BEST_WEIGHTS).is_file():
        os.replace(out / BEST_WEIGHTS, adapted)
    elif not adapted.is_file():
        raise RuntimeError(f"adapt_to_folder: {out} holds neither {BEST_WEIGHTS} nor {ADAPTED_WEIGHTS}")
    return adapted


def adapt_to_folder(
    left_dir: str | os.PathLike,
    right_dir: str | os.PathLike | None,
    out: str | os.PathLike,
    *,
    weights: Any = None,
    steps: int = _FOLDER.steps,
    lr: float = _FOLDER.lr,
    batch_size: int = _FOLDER.batch_size,
    crop: tuple[int, int] = _FOLDER.crop,
    max_disp: int = _FOLDER.max_disp,
    held_out: float = _FOLDER.held_out,
    val_every: int = _FOLDER.val_every,
    patience: int = _FOLDER.patience,
    weight_change_penalty: float = _FOLDER.weight_change_penalty,
    precision: str = _FOLDER.precision,
    seed: int = _FOLDER.seed,
    resume: bool = True,
    progress: bool = True,
    threads: int | None = None,
) -> dict[str, Any]:
    """Self-supervised fine-tuning on a folder of unlabelled rectified pairs (``ltnet adapt``).

    The pairs (``left_dir/x.png`` with ``right_dir/x.png``, :func:`ltnet.io.pairs.pair_folders`;
    with ``right_dir=None`` the pairs of the one folder ``left_dir`` found by their names,
    :func:`ltnet.io.pairs.find_pairs`) are split into a training part and a held-out part
    (``held_out``, at least one pair). The trainer (:class:`~ltnet.train.trainer.Trainer`:
    checkpoints, resume, logs, progress, signals) minimises
    :class:`~ltnet.train.objectives.SelfSupervisedObjective` on random crops of the training
    pairs, the network in eval mode, and scores the held-out pairs with
    :class:`~ltnet.train.scorers.PhotometricScorer` every ``val_every`` steps, keeping the best
    weights and stopping after ``patience`` scores without a better one.

    The guard rail: the starting weights are scored on the held-out pairs first; if no
    adaptation step beats them, ``adapted.pt`` is the starting weights and the summary says so.

    Writes in ``out``: ``start.pt`` (the starting weights), ``adapted.pt`` (the weights to use:
    an ``LTNet.save`` file for ``ltnet predict --weights`` and ``StereoMatcher(weights=...)``),
    ``adapt_summary.json``, ``adapt_options.json`` and the trainer's ``last.pt`` (to resume or
    extend the run), ``log.csv``, ``val.csv``, ``summary.json``: three weights files. The
    trainer's ``best.pt`` becomes ``adapted.pt``, and a finished run's ``final.pt`` is removed
    (``last.pt`` holds the same weights).

    Args:
        left_dir, right_dir: the two folders of the pairs, or one folder and None.
        out: the run folder.
        weights: the starting weights (see :func:`ltnet.model.load_model`). Default: the shipped ones.
        steps, lr, batch_size, crop, max_disp, held_out, val_every, patience,
            weight_change_penalty, precision, seed: see :class:`~ltnet.train.config.AdaptConfig`,
            which holds their defaults.
        resume: continue the run found in ``out`` (it must be of the same weights and folders);
            False starts it over. Default: True.
        progress: show the progress bar. Default: True.
        threads: torch threads (None: torch's default).

    Returns:
        the summary: the trainer's (steps, best, ...) and ``held_out_before`` / ``held_out_after``
        (the held-out photometric error of the starting and the adapted weights),
        ``kept_start`` (True when adaptation did not beat the start), ``adapted_weights``.

    Raises:
        ValueError: an option out of range, fewer than two pairs, images too small for the
            range, or ``out`` holding the run of other inputs.
        OSError: a folder or an image that cannot be read.
    """
    options = AdaptConfig(
        steps=steps,
        lr=lr,
        batch_size=batch_size,
        crop=tuple(crop),
        max_disp=max_disp,
        held_out=held_out,
        val_every=val_every,
        patience=patience,
        weight_change_penalty=weight_change_penalty,
        precision=precision,
        seed=seed,
    )
    options.validate()
    # The one rule of predict and adapt: any range, the network runs at the next multiple.
    network_max_disp = round_up(max_disp, DISP_MULTIPLE)
    if threads is not None:
        torch.set_num_threads(threads)
    pairs = find_pairs(left_dir) if right_dir is None else pair_folders(left_dir, right_dir)
    train_index, held_index = _split(len(pairs), held_out, seed)
    crop = _crop_for(pairs[0].left, options.crop, network_max_disp)
    stereo = [StereoPair(left=p.left, right=p.right, name=p.name) for p in pairs]
    train_set = StereoDataset([stereo[i] for i in train_index], transform=RandomCrop(crop))
    held_set = StereoDataset([stereo[i] for i in held_index])

    out_path = Path(out)
    out_path.mkdir(parents=True, exist_ok=True)
    inputs = {
        "weights": _weights_label(weights),
        "left_dir": str(Path(left_dir).resolve()),
        "right_dir": None if right_dir is None else str(Path(right_dir).resolve()),
        "max_disp": max_disp,
    }
    options_file, start_file = out_path / ADAPT_OPTIONS, out_path / START_WEIGHTS
    resuming = resume and start_file.is_file()
    if resuming and options_file.is_file():
        _check_resumed_options(options_file, inputs)
    if resuming:
        model = load_model(str(start_file), max_disp=network_max_disp, what="adapt_to_folder")
    else:
        model = load_model(weights, max_disp=network_max_disp, what="adapt_to_folder")
        save_weights_atomically(model, start_file)
    write_json(options_file, {**inputs, **dataclasses.asdict(options)})

    config = make_config(
        overrides={
            "dataset": "folders",
            "data_root": str(left_dir),
            "steps": steps,
            "batch_size": batch_size,
            "crop": crop,
            "max_disp": network_max_disp,
            "lr": lr,
            "val_every": val_every,
            "patience": patience,
            "precision": precision,
            "out": str(out_path),
            "resume": "auto" if resume else None,
            "progress": progress,
            "seed": seed,
            "checkpoint_every": val_every,
            "snapshot_every": 0,
            "log_every": min(10, val_every),
            "threads": threads,
            "jitter": False,
        }
    )
    start = [p.detach().clone() for p in model.parameters()]
    objective = SelfSupervisedObjective(
        network_max_disp,
        loss=default_loss_without_anchors(),
        precision=precision,
        start=start,
        weight_change_penalty=weight_change_penalty,
    )
    scorer = PhotometricScorer(objective)
    # The start is scored as the trainer scores every later step (its device, its layout: the
    # weights channels-last on the CPU, which the trainer would apply anyway), so that the guard
    # compares like with like. In bf16 the layout alone moves the score (other kernels, other
    # rounding: 5e-4 relative with emulated bf16 on an AVX2 EPYC; a re-score of best.pt in the
    # other layout was 1.1 % off on a Zen 4 EPYC), which can exceed a short run's gain.
    device = resolve_device(config.device, 0)
    model.to(device)
    if config.channels_last and device.type == "cpu":
        to_channels_last(model, TRAIN_CHANNELS_LAST_MIN_CHANNELS, TRAIN_CHANNELS_LAST_DIMS)
    before = scorer(model, held_set, device)["photometric"]
    trainer = Trainer(
        config, model=model, train_dataset=train_set, val_dataset=held_set, objective=objective, scorer=scorer
    )
    try:
        summary = trainer.fit()
    finally:
        trainer.close()
    best = summary.get("best") or {}
    after = best.get("photometric", math.inf)
    kept_start = not after < before
    adapted = _keep_adapted_weights(out_path, kept_start)
    load_file(adapted, "adapt_to_folder")  # what was written loads
    if summary.get("completed"):
        # last.pt (weights and Adam state) is all a longer run resumed from here needs.
        (out_path / FINAL_WEIGHTS).unlink(missing_ok=True)
        summary["final_weights"] = None
    summary["best_weights"] = str(adapted)
    write_json(out_path / "summary.json", summary)
    summary.update(
        held_out_before=before,
        held_out_after=min(before, after),
        kept_start=kept_start,
        adapted_weights=str(adapted),
        train_pairs=len(train_index),
        held_out_pairs=len(held_index),
        held_out_names=[pairs[i].name for i in held_index],
    )
    write_json(out_path / ADAPT_SUMMARY, summary)
    return summary


def default_loss_without_anchors() -> SelfSupervisedLoss:
    """The folder run's loss: :func:`default_loss` without the SGBM anchors (each crop would need
    its own SGBM run)."""
    loss = default_loss()
    loss.anchors = 0.0
    return loss
