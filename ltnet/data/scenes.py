"""The v2 scene builder's former address: ``ltnet.data.scenes`` is :mod:`ltnet.data.synthetic.scenes`.

Generator v2 (``SyntheticConfig(scene="v2")``) lives in the package :mod:`ltnet.data.synthetic`;
this module makes its old name the same module object, so ``from ltnet.data import scenes``
keeps working without a second list of names to keep in step.
"""

from __future__ import annotations

import sys

from .synthetic import scenes as _scenes

sys.modules[__name__] = _scenes
