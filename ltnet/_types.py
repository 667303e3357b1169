"""Type aliases shared across the package (one definition each)."""

from __future__ import annotations

import os

__all__ = ["PathLike"]

# A file system path as the public functions accept it.
PathLike = str | os.PathLike
