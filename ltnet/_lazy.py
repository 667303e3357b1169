"""Names of a package imported on first use (PEP 562), so importing the package stays cheap.

``ltnet``, ``ltnet.model`` and ``ltnet.io`` list their public names in a table and let this
module resolve them: ``import ltnet`` then imports neither torch nor OpenCV, and the command line
builds its parsers quickly.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable, Mapping
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(
    namespace: dict[str, Any], exports: Mapping[str, str], submodules: Iterable[str] = ()
) -> tuple[Callable[[str], Any], Callable[[], list[str]]]:
    """The ``__getattr__`` and ``__dir__`` of a package whose names load on first use.

    Args:
        namespace: the package's ``globals()``.
        exports: public name -> the module that defines it, absolute (``"ltnet.inference"``) or
            relative to ``package`` (``".loading"``).
        submodules: submodule names that ``package.<name>`` imports on first use.

    Returns:
        (__getattr__, __dir__) to assign at the package's module level. A name, once loaded, is
        stored in the package's globals, so later lookups do not come back here.
    """
    package = namespace["__name__"]
    submodules = tuple(submodules)

    def __getattr__(name: str) -> Any:
        if name in submodules:
            return importlib.import_module(f"{package}.{name}")
        if name not in exports:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(exports[name], package), name)
        namespace[name] = value  # later lookups skip this function
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(exports) | set(submodules))

    return __getattr__, __dir__
