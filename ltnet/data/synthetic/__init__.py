"""Synthetic rectified stereo pairs with exact dense disparity for both views (FlyingThings spirit).

Two generators share this package's config, outputs and dataset: ``SyntheticConfig(scene="layers")``
(the default, v1: planar layers in front of a wall, :mod:`.layers`) and ``scene="v2"``, ray-cast
3-D scenes (outdoor ground and sky, rooms, floating objects; curved surfaces, shading, reflections,
camera effects), :mod:`.scenes`; see ``docs/synthetic_v2.md``. Textures mix natural images shipped
with scikit-image (when it is installed) with procedural ones. After rendering, each view gets its
own photometric change or camera effects.

Everything is drawn from ``numpy.random.default_rng(seed)``, so a seed gives the same pair on any
machine and in any DataLoader worker.

Outputs of :meth:`SyntheticStereo.generate` (numpy, H x W the configured size):

- ``left``, ``right``: (H, W, 3) float32 RGB in [0, 1], with photometric differences.
- ``left_clean``, ``right_clean``: the same before the photometric step (exactly consistent).
- ``disp``, ``disp_right``: (H, W) float32, pixels, 0 <= d < max_disp, dense (every pixel).
- ``nocc``, ``nocc_right``: (H, W) bool, the pixel's surface is visible in the other view, with
  both pixels around its match on that same surface (so bilinear sampling there is exact).
- ``layer``, ``layer_right``: (H, W) int16 id of the visible layer (0 = background; v2: the
  visible primitive, 0 = the sky outdoors, then the ground / room / backdrop, then objects).

Modules, each importing only those above it: :mod:`.config` (:class:`SyntheticConfig` and the
vocabulary: layouts, object kinds, materials), :mod:`.textures` (the natural pool and the
procedural makers both generators use), :mod:`.masks` (2-D silhouettes), :mod:`.photometric`
(what the camera does to each view, v1 and v2), :mod:`.layers` (generator v1), :mod:`.scenes`
(generator v2, a package), :mod:`.generator` (:class:`SyntheticStereo`) and :mod:`.dataset`
(:class:`SyntheticStereoDataset`).
"""

from __future__ import annotations

from .config import SyntheticConfig
from .dataset import SyntheticStereoDataset
from .generator import SyntheticStereo
from .scenes import (
    LAYOUTS,
    MATERIALS,
    OBJECT_KINDS,
    Box,
    Camera,
    Cutout,
    Cylinder,
    HeightField,
    Material,
    Plane,
    RiverMaterial,
    RoadMaterial,
    Scene,
    Shape,
    Sky,
    Skyline,
    Sphere,
    Texture,
    build_scene,
    generate,
    natural_pyramids,
    render,
)
from .textures import natural_textures

__all__ = [
    # both generators
    "SyntheticConfig",
    "SyntheticStereo",
    "SyntheticStereoDataset",
    "natural_textures",
    # generator v2 (ltnet.data.synthetic.scenes)
    "Camera",
    "Texture",
    "Material",
    "RoadMaterial",
    "RiverMaterial",
    "Shape",
    "Plane",
    "Cutout",
    "Skyline",
    "Sphere",
    "Box",
    "Cylinder",
    "HeightField",
    "Sky",
    "Scene",
    "render",
    "build_scene",
    "generate",
    "natural_pyramids",
    "LAYOUTS",
    "OBJECT_KINDS",
    "MATERIALS",
]
