"""Loads the compiled kernels (ltnet._C) after checking they match the torch that is installed."""

from __future__ import annotations

__all__ = ["BUILT_WITH_TORCH", "check_torch_release", "load"]


def _release(version: str) -> str:
    return version.split("+")[0]


try:
    from ._build_info import TORCH_VERSION as BUILT_WITH_TORCH
except ImportError:  # a source checkout that was never built
    BUILT_WITH_TORCH = None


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


def check_torch_release() -> None:
    """Raise an ImportError when the kernels are not built, or were built against another torch
    release (a kernel built against one torch and loaded by another can fail with undefined symbols).
    """
    if BUILT_WITH_TORCH is None:
        raise ImportError(
            "ltnet: the native kernels are not built. Install the package with `pip install .` "
            "(or `make install`), not by putting the source tree on sys.path."
        )
    running = _running_torch_version()
    if _release(BUILT_WITH_TORCH) != _release(running):
        raise ImportError(
            f"ltnet: the native kernels were built against torch {BUILT_WITH_TORCH} but torch "
            f"{running} is running. Reinstall ltnet with this torch "
            "(`pip install --no-build-isolation .`) or install torch "
            f"{_release(BUILT_WITH_TORCH)}."
        )


def load() -> None:
    """Import ltnet._C, which registers the torch.ops.ltnet operators (after
    :func:`check_torch_release`)."""
    check_torch_release()
    import torch  # noqa: F401  (must be imported before the extension: _C links against its libraries)

    from . import _C  # noqa: F401  (registers the operators)
