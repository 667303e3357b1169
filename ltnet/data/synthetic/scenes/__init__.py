"""Generator v2 of :mod:`ltnet.data.synthetic` (``SyntheticConfig(scene="v2")``): ray-cast 3-D scenes.

Geometry. A rectified pinhole pair: both cameras have focal ``f`` and principal point ``(cx, cy)``;
the left one sits at the origin, the right one at ``(b, 0, 0)``, both looking along +z (x right,
y down). Every pixel of every view casts its own ray ``((x - cx) / f, (y - cy) / f, 1)`` from its
camera, so a hit's ray parameter is its depth Z and its disparity is exactly ``f b / Z`` in
either view. Primitives are intersected analytically (spheres, boxes, capped cylinders, planes,
cut-out planes, skylines) or by marching (height fields), each over the pixels of its screen
bounding box, keeping the nearest hit: a depth test, so occlusions are exact in both views.
Nothing is antialiased (one ray per pixel): each pixel shows the one surface its disparity
belongs to, so the ground truth is exact up to object edges (which are jagged; the camera
step's defocus softens them in the training images).

Appearance. A surface's colour is a function of its 3-D point alone: texture coordinates come
from the hit point in the primitive's own frame, the mip level from its depth and slant as seen
from the left camera, Lambertian shading and cast shadows from one directional light. So both
views give a point the same colour (``left_clean``, ``right_clean``). What depends on the view
comes after: specular highlights, water reflections (the scene mirrored in the water plane,
ray-cast again) and the camera (exposure, white balance, vignetting, defocus, gamma, noise,
JPEG), each drawn per view (``left``, ``right``).

Scale. Lengths are in units of the nearest allowed depth: every visible surface has Z >= 1
(objects are pushed back, rooms and ground planes scaled until it holds), and the baseline is
``b = d_top / f`` for the scene's largest disparity ``d_top < max_disp``. So disparities stay in
[0, d_top] by construction, with nothing clipped.

Layouts: ``outdoor`` (a ground plane of road, field or river to the horizon, sky, skylines at
near-zero disparity, upright objects, trees, poles and wires), ``indoor`` (a room with floor,
walls, ceiling, a table with objects, posters) and ``flying`` (a slanted backdrop and floating
objects, FlyingThings style). Each also gets ``num_objects`` foreground objects, standing or
floating.

Textures: scikit-image's photographs (the natural pool of :mod:`~ltnet.data.synthetic.textures`) and the
generator's procedural textures, as mip pyramids. Procedural textures come from a bank generated
on first use from fixed seeds (8 per kind), so a scene costs no texture synthesis and a seed
still gives the same pair in every process; each use gets its own rotation, scale, offset, tint,
contrast and pixel-scale grain.

Modules, each importing only those above it: :mod:`.mipmaps` (textures as mip pyramids, the
texture bank), :mod:`.materials`, :mod:`.geometry` (the camera pair and the primitives),
:mod:`.scene` (sky and scene), :mod:`.renderer` (:func:`render`), :mod:`.builder` (the scene
builder's state and common draws), :mod:`.objects`, :mod:`.layouts` (:func:`build_scene`) and
:mod:`.pipeline` (:func:`generate`: build, render, supersample, camera effects).
"""

from __future__ import annotations

from ..config import LAYOUTS, MATERIALS, OBJECT_KINDS
from .geometry import Box, Camera, Cutout, Cylinder, HeightField, Plane, Shape, Skyline, Sphere
from .layouts import build_scene
from .materials import Material, RiverMaterial, RoadMaterial
from .mipmaps import Texture, natural_pyramids
from .pipeline import generate
from .renderer import render
from .scene import Scene, Sky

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
