"""The one door to a trained network: :func:`load_model` builds an LTNet from any checkpoint kind.

Every caller goes through here: :class:`~ltnet.inference.StereoMatcher`, the trainer's
``--init-weights``, evaluation, export and the CLI. :func:`load_published` (a checkpoint of the
published implementation) and :func:`load_saved` (a file ``model.save`` wrote, at its own range)
are the two narrower doors. Files are opened by :func:`ltnet.model.checkpoint.load_file`.
"""

from __future__ import annotations

import importlib.resources
import os
import warnings
from collections.abc import Mapping
from typing import Any

import torch

from . import checkpoint as ckpt
from .constants import DEFAULT_MAX_DISP, MODELS, WARP_ROUNDINGS, check_max_disp
from .ltnet import LTNet

__all__ = [
    "WeightsLike",
    "checkpoint_model",
    "packaged_metadata",
    "packaged_fast_ranges",
    "FAST_WEIGHTS_RESOURCES",
    "NoDefaultWeightsWarning",
    "PreliminaryWeightsWarning",
    "default_weights_available",
    "load_model",
    "load_published",
    "load_saved",
    "load_weights_into",
]

WeightsLike = str | os.PathLike | Mapping[str, Any] | None

# Packaged weights of each model (checkpoints with metadata), looked up inside the installed package.
DEFAULT_WEIGHTS_PACKAGE = "ltnet"
DEFAULT_WEIGHTS_RESOURCE = ("weights", "ltnet_default.pt")
# The fast model's cost head has one output a bin, so its weights are tied to their range: one
# file per trained range, and a search of max_disp px runs the smallest shipped range that
# covers it (64 px: a third of the 192 px volume, hourglass input and head).
FAST_WEIGHTS_RESOURCES = {64: ("weights", "ltnet_fast_64.pt"), DEFAULT_MAX_DISP: ("weights", "ltnet_fast.pt")}
WEIGHTS_RESOURCES = {"default": DEFAULT_WEIGHTS_RESOURCE, "fast": FAST_WEIGHTS_RESOURCES[DEFAULT_MAX_DISP]}
# Seed of the random initialisation used when no default weights are shipped: repeatable runs.
RANDOM_INIT_SEED = 0
NO_DEFAULT_WEIGHTS_MESSAGE = (
    "no trained default weights are shipped yet; using random weights — disparities are meaningless"
)
# The published code truncates in its warp; its checkpoints were trained with that.
PUBLISHED_WARP_ROUNDING = "floor"


class NoDefaultWeightsWarning(UserWarning):
    """No trained weights are packaged: the model is randomly initialised (filter it by class)."""


class PreliminaryWeightsWarning(UserWarning):
    """The packaged default weights are marked preliminary: far from the accuracy they should have
    (their metadata says how far); pass weights of your own for real work."""


def _resource(parts: tuple[str, ...]):
    resource = importlib.resources.files(DEFAULT_WEIGHTS_PACKAGE)
    for part in parts:  # one part per joinpath: Python 3.10 takes only one
        resource = resource.joinpath(part)
    return resource


def _default_weights(model: str = "default", max_disp: int | None = None):
    """The packaged weights file of ``model``; for "fast" with a ``max_disp``, the file of the
    smallest shipped range that covers it (the 192 px one when none does: it refuses wider)."""
    if model == "fast" and max_disp is not None:
        for trained in packaged_fast_ranges():
            if trained >= max_disp:
                return _resource(FAST_WEIGHTS_RESOURCES[trained])
    return _resource(WEIGHTS_RESOURCES[model])


def packaged_fast_ranges() -> list[int]:
    """The search ranges (px) of the fast-model weights files the package ships, ascending."""
    return [trained for trained, parts in sorted(FAST_WEIGHTS_RESOURCES.items()) if _resource(parts).is_file()]


def default_weights_available(model: str = "default") -> bool:
    """Whether the package ships trained weights for ``model`` ("default":
    ``ltnet/weights/ltnet_default.pt``, "fast": ``ltnet/weights/ltnet_fast.pt``)."""
    if model not in MODELS:
        raise ValueError(f"default_weights_available: model must be one of {MODELS}, got {model!r}")
    return _default_weights(model).is_file()


def packaged_metadata(model: str = "default", max_disp: int | None = None) -> dict[str, Any] | None:
    """The release record (checkpoint metadata) of the packaged weights of ``model``, or None
    when none are shipped; for "fast", those that a search of ``max_disp`` px runs (None: the
    192 px ones)."""
    if not default_weights_available(model):
        return None
    with importlib.resources.as_file(_default_weights(model, max_disp)) as path:
        return ckpt.read_checkpoint(ckpt.load_file(path, "packaged_metadata"))[1]


def checkpoint_model(metadata: Mapping[str, Any]) -> str:
    """Which network a checkpoint's metadata describes: "fast" or "default" (no entry)."""
    return str(metadata.get("model", "default"))


def _read(weights: str | os.PathLike | Mapping[str, Any], what: str) -> tuple[dict, dict, str]:
    """(state_dict, metadata, where) of a path or a loaded checkpoint object."""
    if isinstance(weights, (str, os.PathLike)):
        source, where = ckpt.load_file(weights, what), os.fspath(weights)
    elif isinstance(weights, Mapping):
        source, where = weights, "the weights dict"
    else:
        raise TypeError(
            f"{what}: weights must be a path, a state_dict / checkpoint dict or None, got {type(weights).__name__}"
        )
    try:
        state_dict, metadata = ckpt.read_checkpoint(source)
    except TypeError:
        keys = list(source)[:8] if isinstance(source, Mapping) else type(source).__name__
        raise ValueError(
            f"{what}: {where} is not an LTNet checkpoint: expected an ltnet checkpoint "
            "(LTNet.save: 'state_dict' and 'metadata') or a published state_dict (optionally under "
            f"'model' or 'state_dict'), got {keys}"
        ) from None
    return state_dict, metadata, where


def load_model(
    weights: WeightsLike = None,
    *,
    max_disp: int = DEFAULT_MAX_DISP,
    warp_rounding: str | None = None,
    reference_ops: bool = False,
    kind: str = "auto",
    what: str = "load_model",
    model: str | None = None,
) -> torch.nn.Module:
    """Build a network in eval mode from any checkpoint kind, recognised by its content.

    Args:
        weights: one of
            - a path to, or the loaded dict of, an ltnet checkpoint (``LTNet.save``, a training
              ``last.pt`` / ``step_*.pt`` or the packaged release file: a ``state_dict`` with
              ``metadata``);
            - a published LTNet checkpoint: a bare state_dict or one under ``"model"`` /
              ``"state_dict"``, keys optionally prefixed ``module.``;
            - a fast-model checkpoint (``FastLTNet.save``, metadata ``"model": "fast"``);
            - None: the packaged weights of ``model``, or, when none are shipped, a seeded random
              initialisation with a :class:`NoDefaultWeightsWarning`.
        max_disp: disparity search range in pixels, a positive multiple of 32. LTNet's weights
            do not depend on it (the 3-D convolutions slide over disparity), so it may differ
            from the value a checkpoint was trained with. The fast model runs at the range it
            was trained with; a wider ``max_disp`` is refused. Default: 192.
        warp_rounding: the LRR warp rounding, "nearest" or "floor". Default (None): what the
            checkpoint was trained with (its metadata; "floor" for published checkpoints).
        reference_ops: run the plain-torch operators instead of the native kernels.
        kind: "auto" (by content), "ltnet" (ours only) or "published" (published only).
        what: the caller's name, for the messages.
        model: "default" (LTNet) or "fast" (:class:`~ltnet.model.fast.FastLTNet`): which packaged
            weights ``weights=None`` loads; with a checkpoint, the network it must hold (None:
            whichever it holds).

    Returns:
        the LTNet (or FastLTNet), in eval mode, on the CPU.

    Raises:
        FileNotFoundError: ``weights`` is a path that does not exist.
        ValueError: ``weights`` is not a checkpoint of a known kind (or not of ``kind``), or
            ``max_disp`` / ``warp_rounding`` is invalid.
        KeyError: the state_dict does not fit LTNet (keys named in the message).
    """
    max_disp = check_max_disp(what, max_disp)
    if warp_rounding is not None and warp_rounding not in WARP_ROUNDINGS:
        raise ValueError(f"{what}: warp_rounding must be one of {WARP_ROUNDINGS}, got {warp_rounding!r}")
    if kind not in ("auto", "ltnet", "published"):
        raise ValueError(f"{what}: kind must be 'auto', 'ltnet' or 'published', got {kind!r}")
    if model is not None and model not in MODELS:
        raise ValueError(f"{what}: model must be one of {MODELS}, got {model!r}")
    if weights is None:
        return _load_default(max_disp, warp_rounding, reference_ops, what, model or "default")

    state_dict, metadata, where = _read(weights, what)
    if model is not None and checkpoint_model(metadata) != model:
        raise ValueError(
            f"{what}: model {model!r} was asked for, but {where} holds the {checkpoint_model(metadata)!r} model"
        )
    if checkpoint_model(metadata) == "fast":
        return _build_fast(state_dict, metadata, max_disp, reference_ops, kind, what, where)
    ours = "max_disp" in metadata  # LTNet.save writes it; published files have no metadata
    if kind == "ltnet" and not ours:
        raise ValueError(
            f"{what}: {where} has no LTNet metadata; for a published checkpoint use "
            "ltnet.model.load_published(path, max_disp=...)"
        )
    if kind == "published":
        ours = False
    if warp_rounding is None:
        warp_rounding = str(metadata.get("warp_rounding", "nearest")) if ours else PUBLISHED_WARP_ROUNDING
    model = LTNet(max_disp=max_disp, warp_rounding=warp_rounding, reference_ops=reference_ops)
    ckpt.check_state_dict_keys(model.state_dict(), state_dict, f"{what} ({where})")
    model.load_state_dict(state_dict)
    return model.eval()


def load_published(
    source: ckpt.PathOrStateDict,
    max_disp: int = DEFAULT_MAX_DISP,
    warp_rounding: str = PUBLISHED_WARP_ROUNDING,
    reference_ops: bool = False,
) -> LTNet:
    """An LTNet from a checkpoint of the published implementation, in training mode (as a new
    module is; ``.eval()`` for inference).

    The published model's max_disp is not stored in its state_dict: pass the value it was
    trained with. ``warp_rounding="floor"`` reproduces the published warp's truncation.

    Args:
        source: a path or a loaded object: a state_dict, ``{"model": ...}`` or
            ``{"state_dict": ...}``, keys optionally prefixed with ``module.``.
        max_disp: as in :class:`~ltnet.model.ltnet.LTNet`. Default: 192.
        warp_rounding: as in :class:`~ltnet.model.ltnet.LTNet`. Default: "floor".
        reference_ops: as in :class:`~ltnet.model.ltnet.LTNet`. Default: False.

    Raises:
        KeyError: keys missing, unexpected, or of other shapes (all named in the message).
    """
    what = "load_published"
    return load_model(
        source, max_disp=max_disp, warp_rounding=warp_rounding, reference_ops=reference_ops, kind="published", what=what
    ).train()


def load_saved(path: str | os.PathLike, reference_ops: bool = False) -> torch.nn.Module:
    """Rebuild a network that ``model.save(path)`` wrote (LTNet or the fast model), with the
    range and warp rounding it was saved with, in training mode as a new module is.

    Raises:
        ValueError: the file has no ltnet metadata (a published file: :func:`load_published`).
    """
    what = "load_saved"
    checkpoint = ckpt.load_file(path, what)
    _, metadata = ckpt.read_checkpoint(checkpoint)
    if "max_disp" not in metadata:
        raise ValueError(
            f"{what}: {os.fspath(path)} has no ltnet metadata; for a published checkpoint use "
            "ltnet.model.load_published(path, max_disp=...)"
        )
    return load_model(
        checkpoint, max_disp=int(metadata["max_disp"]), reference_ops=reference_ops, kind="ltnet", what=what
    ).train()


def _check_fast_range(trained: int, max_disp: int, what: str) -> None:
    if max_disp > trained:
        raise ValueError(
            f"{what}: the fast model searches at most {trained} px (the range it was trained with), "
            f"max_disp {max_disp} was asked for; use the default model for wider ranges"
        )


def _hourglass_channels(metadata: Mapping[str, Any]) -> tuple[int, ...]:
    from .fast import HOURGLASS_CHANNELS

    return tuple(int(c) for c in metadata.get("hourglass_channels", HOURGLASS_CHANNELS))


def _build_fast(
    state_dict: dict, metadata: Mapping[str, Any], max_disp: int, reference_ops: bool, kind: str, what: str, where: str
) -> torch.nn.Module:
    """A FastLTNet from its checkpoint. Its cost head has one output per disparity bin, so it runs
    at the range it was trained with; a smaller ``max_disp`` is served by clipping (the caller's
    job: :class:`~ltnet.inference.StereoMatcher` does it), a larger one is refused."""
    from .fast import FastLTNet

    if kind == "published":
        raise ValueError(f"{what}: {where} is a fast-model checkpoint, not a published LTNet one")
    trained = int(metadata["max_disp"])
    _check_fast_range(trained, max_disp, what)
    model = FastLTNet(
        max_disp=trained,
        reference_ops=reference_ops,
        features=str(metadata.get("features", "mobilenet")),
        context=int(metadata.get("context", 0)),
        hourglass_channels=_hourglass_channels(metadata),
        refine_channels=int(metadata.get("refine_channels", 0)),
    )
    ckpt.check_state_dict_keys(model.state_dict(), state_dict, f"{what} ({where})")
    model.load_state_dict(state_dict)
    return model.eval()


def _load_default(
    max_disp: int, warp_rounding: str | None, reference_ops: bool, what: str, model: str = "default"
) -> torch.nn.Module:
    resource = _default_weights(model, max_disp)
    if not resource.is_file():
        warnings.warn(NO_DEFAULT_WEIGHTS_MESSAGE, NoDefaultWeightsWarning, stacklevel=4)
        # fork_rng: seed the init without touching the caller's random stream.
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(RANDOM_INIT_SEED)
            if model == "fast":
                from .fast import FastLTNet

                _check_fast_range(DEFAULT_MAX_DISP, max_disp, what)
                return FastLTNet(max_disp=DEFAULT_MAX_DISP, reference_ops=reference_ops).eval()
            network = LTNet(max_disp=max_disp, warp_rounding=warp_rounding or "nearest", reference_ops=reference_ops)
        return network.eval()
    with importlib.resources.as_file(resource) as path:
        checkpoint = ckpt.load_file(path, what)
    network = load_model(
        checkpoint, max_disp=max_disp, warp_rounding=warp_rounding, reference_ops=reference_ops, what=what, model=model
    )
    metadata = checkpoint.get("metadata", {})
    if metadata.get("preliminary"):
        warnings.warn(
            f"the shipped {'default' if model == 'default' else model + '-model'} weights are preliminary: "
            f"{metadata.get('note', '')}",
            PreliminaryWeightsWarning,
            stacklevel=4,
        )
    return network


def load_weights_into(model: torch.nn.Module, weights: str | os.PathLike | Mapping[str, Any], what: str) -> None:
    """Load a checkpoint's weights (ours or published) into an existing LTNet, keeping its
    configuration (max_disp, warp rounding, device). A state_dict that does not fit raises a
    ValueError naming the keys: a user error, not a bug. A fast network starts from fast weights
    of a wider range through :func:`~ltnet.model.fast.narrow_range`.

    Args:
        model: the network to fill in place.
        weights: a path or a loaded checkpoint object (see :func:`load_model`).
        what: the caller (e.g. ``"--init-weights"``), for the messages.
    """
    state_dict, metadata, where = _read(weights, what)
    if (
        getattr(model, "model_name", "default") == "fast"
        and checkpoint_model(metadata) == "fast"
        and int(metadata.get("max_disp", model.max_disp)) != model.max_disp
    ):
        from .fast import narrow_range

        if int(metadata["max_disp"]) < model.max_disp:
            raise ValueError(
                f"{what}: {where} was trained for {metadata['max_disp']} px; a fast network for "
                f"{model.max_disp} px can start only from weights of that range or wider"
            )
        state_dict = narrow_range(state_dict, model.max_disp)
    if getattr(model, "model_name", "default") == "fast" and (
        checkpoint_model(metadata) != "fast"
        or metadata.get("features", "mobilenet") != model.features
        or int(metadata.get("context", 0)) != model.context
        or _hourglass_channels(metadata) != tuple(model.hourglass_channels)
        or int(metadata.get("refine_channels", 0)) != model.refine_channels
    ):
        _load_shared_into_fast(model, state_dict, f"{what} {where}")
        return
    try:
        ckpt.check_state_dict_keys(model.state_dict(), state_dict, f"{what} {where}")
    except KeyError as error:
        raise ValueError(str(error).strip("'\"")) from None
    model.load_state_dict(state_dict)


def _grown(old: torch.Tensor, new: torch.Tensor) -> torch.Tensor | None:
    """``old`` in the leading block of a copy of ``new`` (a wider layer's initialisation), with the
    columns of the new input channels zero for the old outputs: the old channels compute what they
    did, and the new ones, random, start with no effect on them yet receive gradient. None when
    ``new`` is not ``old`` widened."""
    if old.dim() != new.dim() or any(a < b for a, b in zip(new.shape, old.shape)):
        return None
    grown = new.detach().clone()
    if old.dim() >= 2:
        grown[: old.shape[0], old.shape[1] :] = 0
    grown[tuple(slice(0, n) for n in old.shape)] = old
    return grown


def _load_shared_into_fast(model: torch.nn.Module, state_dict: Mapping[str, torch.Tensor], what: str) -> None:
    """Start a FastLTNet from another network's checkpoint: every tensor whose name and shape the
    two share is copied, the rest keeps its initialisation. From an LTNet checkpoint that is the
    MobileNetV2 blocks (``feature.conv_stem``, ``feature.bn1``, ``feature.block0`` .. ``block2``,
    for ``features="mobilenet"``); from a fast checkpoint with other features, everything after
    the features (match, target, hourglass, upsampling weights); from one with other context
    levels, all but those levels (a new level's output starts at zero, so the network starts as
    the checkpoint's); with or without the refinement, all but it (its residual starts at zero
    too); into a wider hourglass, each narrower tensor fills the leading block
    (:func:`_grown`), so that the network again starts as the checkpoint's."""
    own = model.state_dict()
    shared = {k: v for k, v in state_dict.items() if k in own and tuple(v.shape) == tuple(own[k].shape)}
    for key, value in state_dict.items():
        if key.startswith("hourglass.") and key in own and key not in shared:
            grown = _grown(value, own[key])
            if grown is not None:
                shared[key] = grown
    if model.features == "mobilenet":
        missing = [k for k in own if k.startswith("feature.") and k not in shared]
        if missing:
            raise ValueError(f"{what}: not a checkpoint the fast network can start from; missing {missing[:5]}")
    if not shared:
        raise ValueError(f"{what}: shares no tensor with the fast network ({model.features} features)")
    model.load_state_dict(shared, strict=False)
