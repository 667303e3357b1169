"""Checkpoint files: published LTNet state_dicts and our own (state_dict + metadata).

Our format is a dict ``{"state_dict": {...}, "metadata": {"max_disp", "warp_rounding",
"ltnet_version", "format"}}``, loadable with ``torch.load(..., weights_only=True)``.
A published checkpoint is a bare state_dict, or one wrapped as ``{"model": ...}`` /
``{"state_dict": ...}``, possibly with the ``module.`` prefix of DataParallel / DDP.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from typing import Any

import torch

__all__ = [
    "CHECKPOINT_FORMAT",
    "load_file",
    "PathOrStateDict",
    "unwrap_state_dict",
    "read_checkpoint",
    "write_checkpoint",
    "write_release_checkpoint",
    "check_state_dict_keys",
]

# Written into our checkpoints' metadata, so a future layout change can be recognised.
CHECKPOINT_FORMAT = "ltnet-checkpoint-v1"
# Prefix added by torch.nn.DataParallel / DistributedDataParallel.
_WRAPPER_PREFIX = "module."
# First bytes of torch.save files: a zip archive (the default since torch 1.6), or a bare pickle.
_ZIP_MAGIC = b"PK\x03\x04"
_PICKLE_MAGIC = b"\x80"
# Keys under which training scripts commonly nest the state_dict.
_NESTING_KEYS = ("state_dict", "model")

PathOrStateDict = str | os.PathLike | Mapping[str, Any]


def load_file(path: str | os.PathLike, what: str = "checkpoint") -> Any:
    """``torch.load`` of a checkpoint file onto the CPU, as data only: the one place that opens
    checkpoint files (ours, published, training states, ImageNet weights).

    Args:
        path: the file.
        what: who asks (a function or a command-line option), for the messages.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        ValueError: ``path`` is a folder, or not a file that ``torch.load`` reads.
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise FileNotFoundError(f"{what}: weights file not found: {path}")
    if os.path.isdir(path):
        raise ValueError(f"{what}: {path} is a folder, expected a checkpoint file (.pt / .pth)")
    with open(path, "rb") as file:
        head = file.read(len(_ZIP_MAGIC))
    if not head.startswith(_ZIP_MAGIC) and not head.startswith(_PICKLE_MAGIC):
        raise ValueError(
            f"{what}: cannot read weights file {path}: it is not a PyTorch checkpoint "
            "(torch.save writes a zip archive; this file starts with other bytes)"
        )
    try:
        # weights_only: a checkpoint is data, never code to run.
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises several kinds for a damaged or foreign file
        text = str(error).strip()
        if "weights_only" in text or "Weights only load failed" in text:
            reason = "it holds Python objects other than tensors and plain data, which are not loaded"
        else:
            reason = f"torch.load: {text.splitlines()[0] if text else type(error).__name__}"
        raise ValueError(f"{what}: cannot read weights file {path}: {reason}") from None


def unwrap_state_dict(obj: Mapping[str, Any]) -> dict[str, torch.Tensor]:
    """Return the bare state_dict inside a checkpoint object.

    Accepts a state_dict, or a dict holding it under ``"state_dict"`` or ``"model"``; strips a
    leading ``module.`` from every key when all keys carry it.

    Raises:
        TypeError: ``obj`` holds no mapping of tensors.
    """
    for key in _NESTING_KEYS:
        if isinstance(obj, Mapping) and key in obj and isinstance(obj[key], Mapping):
            obj = obj[key]
            break
    if not isinstance(obj, Mapping) or not all(torch.is_tensor(v) for v in obj.values()):
        raise TypeError(
            "checkpoint: expected a state_dict (a mapping of names to tensors), optionally under "
            f"'state_dict' or 'model', got {type(obj).__name__}"
        )
    if obj and all(k.startswith(_WRAPPER_PREFIX) for k in obj):
        return {k[len(_WRAPPER_PREFIX) :]: v for k, v in obj.items()}
    return dict(obj)


def read_checkpoint(source: PathOrStateDict) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Read a checkpoint file or object.

    Args:
        source: a path, or an already loaded checkpoint object.

    Returns:
        (state_dict, metadata); metadata is empty for published checkpoints.
    """
    obj = load_file(source) if isinstance(source, (str, os.PathLike)) else source
    metadata = dict(obj.get("metadata", {})) if isinstance(obj, Mapping) else {}
    return unwrap_state_dict(obj), metadata


def write_checkpoint(
    path: str | os.PathLike, state_dict: Mapping[str, torch.Tensor], metadata: Mapping[str, Any]
) -> None:
    """Write ``{"state_dict": ..., "metadata": ...}`` to ``path``."""
    meta = dict(metadata)
    meta.setdefault("format", CHECKPOINT_FORMAT)
    torch.save({"state_dict": dict(state_dict), "metadata": meta}, path)


def write_release_checkpoint(
    source: PathOrStateDict,
    path: str | os.PathLike,
    dtype: torch.dtype = torch.float16,
    **metadata: Any,
) -> None:
    """Write a compact copy of an LTNet checkpoint for shipping: floating tensors in ``dtype``.

    The model loads it as usual (``load_state_dict`` casts back to float32). Use ``metadata`` to
    record how the weights were made (data, steps, score); the source's own metadata is kept.

    Args:
        source: an LTNet checkpoint (``LTNet.save``, or a training ``last.pt``) or its dict.
        path: where to write it.
        dtype: storage dtype of the floating tensors. Default: float16 (half the size).
        **metadata: extra metadata entries.
    """
    state_dict, source_metadata = read_checkpoint(source)
    if "max_disp" not in source_metadata:
        raise ValueError("write_release_checkpoint: the source has no LTNet metadata (max_disp)")
    compact = {k: v.to(dtype) if v.is_floating_point() else v for k, v in state_dict.items()}
    write_checkpoint(path, compact, {**source_metadata, **metadata, "storage_dtype": str(dtype)})


def check_state_dict_keys(
    expected: Mapping[str, torch.Tensor], given: Mapping[str, torch.Tensor], what: str = "checkpoint"
) -> None:
    """Raise a KeyError naming missing / unexpected keys and shape mismatches, if any.

    Args:
        expected: the model's own state_dict.
        given: the state_dict to load.
        what: the caller, for the message.
    """
    missing = sorted(set(expected) - set(given))
    unexpected = sorted(set(given) - set(expected))
    mismatched = [
        f"{k}: expected {tuple(expected[k].shape)}, got {tuple(given[k].shape)}"
        for k in expected
        if k in given and expected[k].shape != given[k].shape
    ]
    problems = []
    if missing:
        problems.append(f"{len(missing)} missing (e.g. {missing[:5]})")
    if unexpected:
        problems.append(f"{len(unexpected)} unexpected (e.g. {unexpected[:5]})")
    if mismatched:
        problems.append(f"{len(mismatched)} with other shapes (e.g. {mismatched[:3]})")
    if problems:
        raise KeyError(f"{what}: the state_dict does not fit LTNet: " + "; ".join(problems))
