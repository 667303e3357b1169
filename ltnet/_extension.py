"""Loads the compiled kernels (ltnet._C) after checking that the installed torch can load them.

The kernels use only torch's stable ABI, compiled for the oldest torch release they support
(TORCH_MINIMUM, written into ``_build_info.py`` at build time), so any torch from that release on
loads them, whichever torch built them (BUILT_WITH_TORCH).
"""

from __future__ import annotations

import re

__all__ = ["BUILT_WITH_TORCH", "TORCH_MINIMUM", "check_torch_version", "load"]

try:
    from ._build_info import TORCH_MINIMUM
    from ._build_info import TORCH_VERSION as BUILT_WITH_TORCH
except ImportError:  # a source checkout that was never built
    BUILT_WITH_TORCH = None
    TORCH_MINIMUM = None


def _major_minor(version: str) -> tuple[int, int]:
    match = re.match(r"(\d+)\.(\d+)", version)
    return (int(match.group(1)), int(match.group(2))) if match else (0, 0)


def _running_torch_version() -> str:
    """The torch that runs (or will run) in this process, without importing it when it is not yet
    imported: ``import ltnet`` stays quick."""
    import sys

    if "torch" in sys.modules:
        return sys.modules["torch"].__version__
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("torch")
    except PackageNotFoundError:
        raise ImportError("ltnet: torch is not installed (pip install torch)") from None


def check_torch_version() -> None:
    """Raise an ImportError when the kernels are not built, or when the installed torch is older
    than the oldest release whose stable ABI the kernels were compiled for (TORCH_MINIMUM).
    """
    if BUILT_WITH_TORCH is None or TORCH_MINIMUM is None:
        raise ImportError(
            "ltnet: the native kernels are not built. Install the package with `pip install .` "
            "(or `make install`), not by putting the source tree on sys.path."
        )
    running = _running_torch_version()
    if _major_minor(running) < _major_minor(TORCH_MINIMUM):
        raise ImportError(
            f"ltnet: the native kernels need torch >= {TORCH_MINIMUM} (the oldest release whose stable "
            f"ABI they use), but torch {running} is running. Install a newer torch "
            f"(`pip install 'torch>={TORCH_MINIMUM}'`)."
        )


def load() -> None:
    """Import ltnet._C, which registers the torch.ops.ltnet operators (after
    :func:`check_torch_version`)."""
    check_torch_version()
    import torch  # noqa: F401  (must be imported before the extension: _C links against its libraries)

    from . import _C  # noqa: F401  (registers the operators)
