"""One v2 pair: build a scene, render it (larger and area-averaged down when supersampled),
then the camera effects (:func:`generate`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import cv2
import numpy as np

from ..config import SyntheticConfig
from ..photometric import camera_pair, to_grey
from .layouts import build_scene
from .mipmaps import Texture
from .renderer import render

__all__ = ["generate"]


def _downsampled(out: dict[str, np.ndarray], height: int, width: int) -> dict[str, np.ndarray]:
    """A render brought down to height x width: colours area-averaged, ground truth (disparity,
    occlusion, layer ids) at each output pixel's centre, disparities in output pixels."""
    size = (width, height)
    factor = np.float32(width / out["disp"].shape[1])
    small = {}
    for key, value in out.items():
        if value.ndim == 3:  # colours
            small[key] = cv2.resize(value, size, interpolation=cv2.INTER_AREA)
        else:
            mask = value.dtype == np.bool_
            source = value.astype(np.uint8) if mask else value
            picked = cv2.resize(source, size, interpolation=cv2.INTER_NEAREST_EXACT)
            small[key] = picked.astype(bool) if mask else picked
    for key in ("disp", "disp_right"):
        # On a smooth surface the area average is the disparity at the pixel's centre; where the
        # pixel straddles a depth step it would be a value of neither surface, so the nearest
        # render pixel's is kept there.
        averaged = cv2.resize(out[key], size, interpolation=cv2.INTER_AREA)
        smooth = np.abs(averaged - small[key]) < np.float32(0.5)
        small[key] = np.where(smooth, averaged, small[key]) * factor
    return small


def generate(
    config: SyntheticConfig, rng: np.random.Generator, natural: Sequence[Texture] = ()
) -> dict[str, np.ndarray]:
    """One v2 pair in the output format of :meth:`~ltnet.data.synthetic.SyntheticStereo.generate`."""
    factor = 1.0
    if config.supersample_prob > 0 and rng.random() < config.supersample_prob:
        factor = float(rng.uniform(*config.supersample))
    if factor > 1.0:
        H, W = round(config.height * factor), round(config.width * factor)
        large = replace(config, height=H, width=W, max_disp=config.max_disp * W / config.width)
        scene = build_scene(large, rng, natural)
        out = _downsampled(render(scene), config.height, config.width)
    else:
        scene = build_scene(config, rng, natural)
        out = render(scene)
    grey = rng.random() < config.grey_prob
    extras = (out.pop("left_extra"), out.pop("right_extra"))
    if grey:
        out["left_clean"], out["right_clean"] = to_grey(out["left_clean"]), to_grey(out["right_clean"])
    if not config.photometric:
        out["left"], out["right"] = out["left_clean"].copy(), out["right_clean"].copy()
        return out
    H, W = config.height, config.width
    # The optical centre in output pixels (the scene may have been rendered larger).
    centre = (scene.camera.cx * W / scene.camera.width, scene.camera.cy * H / scene.camera.height)
    images = []
    for name, extra in zip(("left", "right"), extras):
        image = out[f"{name}_clean"] + extra
        images.append(to_grey(image) if grey else image)
    out["left"], out["right"] = camera_pair(images, config, rng, centre, grey)
    return out
