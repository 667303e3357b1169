"""The v2 scene builder's former address: :mod:`ltnet.data.synthetic.scenes` under its old name.

Generator v2 (``SyntheticConfig(scene="v2")``) lives in the package :mod:`ltnet.data.synthetic`;
this module re-exports its public names so that ``from ltnet.data import scenes`` keeps working.
"""

from __future__ import annotations

from .synthetic.scenes import (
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

__all__ = [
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
