"""The generator both scene kinds share: :class:`SyntheticStereo`, one pair per seed."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from . import scenes
from .config import Seed, SyntheticConfig
from .layers import generate_layers
from .textures import TEXTURE_SIZE, natural_textures

__all__ = ["SyntheticStereo"]


class SyntheticStereo:
    """Generator of synthetic stereo pairs (see :mod:`ltnet.data.synthetic`).

    Args:
        config: scene parameters. Default: ``SyntheticConfig()`` (256 x 512, max_disp 192).
        textures: natural-image texture pool ((h, w, 3) float32 in [0, 1], sides >= 256).
            Default: :func:`~ltnet.data.synthetic.natural_textures` (scikit-image's sample images).

    Example:
        >>> pair = SyntheticStereo().generate(seed=0)
        >>> pair["left"].shape, pair["disp"].shape
        ((256, 512, 3), (256, 512))
    """

    def __init__(self, config: SyntheticConfig | None = None, textures: Sequence[np.ndarray] | None = None) -> None:
        self.config = config or SyntheticConfig()
        pool = natural_textures() if textures is None else tuple(textures)
        for i, t in enumerate(pool):
            if t.ndim != 3 or t.shape[2] != 3 or min(t.shape[:2]) < TEXTURE_SIZE:
                raise ValueError(
                    f"SyntheticStereo: textures[{i}] must be (h, w, 3) with h, w >= {TEXTURE_SIZE}, got {t.shape}"
                )
        self.textures = tuple(np.ascontiguousarray(t, dtype=np.float32) for t in pool)
        # The pool as mip pyramids, built when v2 first needs them.
        self._pyramids: tuple[scenes.Texture, ...] | None = None

    def generate(self, seed: Seed) -> dict[str, np.ndarray]:
        """Render one pair.

        Args:
            seed: an int or a sequence of ints (e.g. ``(dataset_seed, index)``).

        Returns:
            dict of numpy arrays: ``left``, ``right``, ``left_clean``, ``right_clean``
            ((H, W, 3) float32 in [0, 1]), ``disp``, ``disp_right`` ((H, W) float32 pixels),
            ``nocc``, ``nocc_right`` ((H, W) bool), ``layer``, ``layer_right`` ((H, W) int16).
        """
        rng = np.random.default_rng(seed)
        if self.config.scene == "v2":
            if self._pyramids is None:
                self._pyramids = scenes.natural_pyramids(self.textures)
            return scenes.generate(self.config, rng, self._pyramids)
        return generate_layers(self.config, rng, self.textures)
