"""ONNX export of LTNet through the plain-torch operators.

The native kernels are ``torch.ops.ltnet.*`` custom ops that no ONNX runtime knows. The exported
graph is traced from the plain-torch references (``ltnet.ops.reference``) instead, which are
made of standard operators only (Conv, ScatterElements with max reduction, ArgMax, GridSample,
...): the file runs in any ONNX runtime, without a custom domain. The BatchNorms are folded
first (:func:`ltnet.model.optimize.optimize_for_inference`), so the graph holds plain
convolutions.

The exporter is torch's ``torch.onnx.export(..., dynamo=True)`` (``torch.export`` then
onnxscript); it needs the ``onnx`` and ``onnxscript`` packages (``pip install ltnet[export]``).
It translates the references as they are. The legacy TorchScript exporter (``dynamo=False``,
deprecated) does not: it has no translation for ``Tensor.unfold`` on a traced width (the target
volume) nor for ``scatter_reduce(include_self=False)`` (the warp).

Shape letters: B batch, H x W image.

Example:
    >>> from ltnet.model import LTNet
    >>> from ltnet.export import export_onnx
    >>> export_onnx(LTNet(max_disp=64), "ltnet.onnx", height=320, width=640)  # doctest: +SKIP
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import warnings
from collections.abc import Iterator
from pathlib import Path

import torch
import torch.nn as nn

from .model.constants import SIZE_MULTIPLE
from .model.optimize import optimize_for_inference

__all__ = ["DEFAULT_OPSET", "MIN_OPSET", "INPUT_NAMES", "OUTPUT_NAMES", "export_onnx"]

# ScatterElements with reduction="max" (the reference forward_warp) exists from opset 18 on.
MIN_OPSET = 18
DEFAULT_OPSET = 18
INPUT_NAMES = ("left", "right")
OUTPUT_NAMES = ("disparity",)
# Batch of the example inputs: torch.export specialises a dimension whose example size is 1.
EXAMPLE_BATCH = 2
_EXAMPLE_SEED = 0


def _check_arguments(model: nn.Module, height: int, width: int, opset: int) -> None:
    fn = "export_onnx"
    if not hasattr(model, "reference_ops"):
        raise TypeError(f"{fn}: model must be an LTNet (with a reference_ops switch), got {type(model).__name__}")
    for name, value in (("height", height), ("width", width)):
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError(f"{fn}: {name} must be an int, got {type(value).__name__}")
        if value < SIZE_MULTIPLE or value % SIZE_MULTIPLE:
            raise ValueError(f"{fn}: {name} must be a positive multiple of {SIZE_MULTIPLE}, got {value}")
    max_disp = getattr(model, "max_disp", None)
    if max_disp is not None and max_disp > width:
        raise ValueError(f"{fn}: width ({width}) must be at least the model's max_disp ({max_disp})")
    if isinstance(opset, bool) or not isinstance(opset, int) or opset < MIN_OPSET:
        raise ValueError(f"{fn}: opset must be an int >= {MIN_OPSET} (ScatterElements max), got {opset!r}")


def _require_exporter() -> None:
    missing = []
    for package in ("onnx", "onnxscript"):
        try:
            __import__(package)
        except ImportError:
            missing.append(package)
    if missing:
        raise ImportError(
            f"export_onnx: the ONNX exporter needs {' and '.join(missing)}: "
            "pip install onnx onnxscript (or ltnet[export])"
        )


@contextlib.contextmanager
def _quiet(verbose: bool) -> Iterator[None]:
    """Keep the exporter's chatter out of a non-verbose export: progress lines on stdout,
    log lines about unrelated torchvision ops, and warnings about torch's own internals."""
    with warnings.catch_warnings():
        # Both inputs share the batch axis; the exporter says so once per extra input.
        warnings.filterwarnings("ignore", message=r"# The axis name: batch will not be used")
        if verbose:
            yield
            return
        warnings.filterwarnings("ignore", category=FutureWarning, module="copyreg")
        logger = logging.getLogger("torch.onnx")
        level = logger.level
        logger.setLevel(logging.ERROR)
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                yield
        finally:
            logger.setLevel(level)


def export_onnx(
    model: nn.Module,
    path: str | os.PathLike,
    height: int,
    width: int,
    opset: int = DEFAULT_OPSET,
    *,
    verbose: bool = False,
) -> Path:
    """Write an eval-mode LTNet as a self-contained ONNX file with a dynamic batch axis.

    The graph has inputs ``left`` and ``right`` (B, 3, H, W) float32, ImageNet-normalised RGB as
    for :class:`ltnet.model.LTNet`, and the output ``disparity`` (B, 1, H, W) float32 in pixels
    of the left view. B is dynamic; H and W are fixed to ``height`` x ``width`` (pad other sizes
    as :class:`ltnet.inference.StereoMatcher` does). ``model`` is not changed: a folded copy on
    the reference operators is traced.

    Args:
        model: an :class:`ltnet.model.LTNet` (any mode; the export is of eval mode).
        path: the .onnx file to write (weights inside the file).
        height: H, a positive multiple of 32.
        width: W, a positive multiple of 32 and >= ``model.max_disp``.
        opset: ONNX opset, >= 18. Default: 18.
        verbose: print the exporter's progress. Default: False.

    Returns:
        ``path`` as a :class:`pathlib.Path`.

    Raises:
        TypeError / ValueError: an argument is invalid (the message names it).
        ImportError: ``onnx`` or ``onnxscript`` is not installed.
    """
    _check_arguments(model, height, width, opset)
    _require_exporter()
    path = Path(path)
    # Folded (fewer nodes to trace and translate), contiguous (nothing for the trace to keep).
    exported = optimize_for_inference(model, precision="fp32", channels_last=False, fuse=False)
    exported.reference_ops = True
    generator = torch.Generator().manual_seed(_EXAMPLE_SEED)
    example = tuple(torch.randn(EXAMPLE_BATCH, 3, height, width, generator=generator) for _ in INPUT_NAMES)
    batch = torch.export.Dim("batch", min=1)
    path.parent.mkdir(parents=True, exist_ok=True)
    with _quiet(verbose), torch.no_grad():
        program = torch.onnx.export(
            exported,
            example,
            dynamo=True,
            opset_version=opset,
            input_names=list(INPUT_NAMES),
            output_names=list(OUTPUT_NAMES),
            dynamic_shapes={name: {0: batch} for name in INPUT_NAMES},
            external_data=False,
            verbose=verbose,
        )
    program.save(str(path), external_data=False)
    return path
