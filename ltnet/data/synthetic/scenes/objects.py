"""The objects of a v2 scene: spheres, cylinders, boxes, mounds and cut-outs, floating or
standing on a support, and trees; each drawn with a :class:`~.builder.SceneBuilder`.
"""

from __future__ import annotations

import numpy as np

from ..masks import cutout_mask
from ..textures import FOLIAGE, NOISE
from .builder import SceneBuilder, frame_about, random_rotation, unit
from .geometry import Box, Cutout, Cylinder, HeightField, Shape, Sphere

__all__ = ["floating", "inverse_depth", "make", "object_kind", "push_back", "standing", "tree"]


def inverse_depth(builder: SceneBuilder, q_lo: float) -> float:
    """Disparity as a fraction of d_top: many far objects, a few near ones."""
    return q_lo + (1 - q_lo) * builder.rng.random() ** builder.cfg.disp_power


def object_kind(builder: SceneBuilder) -> str:
    """One of the configured object kinds (boxes a little more often, mounds less)."""
    kinds = builder.cfg.objects
    weights = np.array([{"sphere": 1.0, "cylinder": 1.0, "box": 1.2, "bumps": 0.4, "cutout": 1.0}[k] for k in kinds])
    return str(kinds[int(builder.rng.choice(len(kinds), p=weights / weights.sum()))])


def make(builder: SceneBuilder, kind: str, centre: np.ndarray, radius: float, axes: np.ndarray, z_ref: float) -> Shape:
    """A shape of ``kind`` whose bounding sphere is (centre, radius)."""
    rng = builder.rng
    material = builder.material(z_ref)
    if kind == "sphere":
        return Sphere(centre, axes, radius, material)
    if kind == "box":
        half = unit(rng.uniform(0.15, 1.0, 3)) * radius
        return Box(centre, axes, half, material)
    if kind == "cylinder":
        alpha = rng.uniform(0.2, 1.35)
        return Cylinder(centre, axes, radius * np.cos(alpha), radius * np.sin(alpha), material)
    if kind == "bumps":
        dims = unit([rng.uniform(0.6, 1.0), rng.uniform(0.6, 1.0), rng.uniform(0.15, 0.5)]) * radius
        a, b, half_h = dims
        peak = 2 * half_h
        n = int(rng.integers(2, 4))
        amps = rng.uniform(0.05, 0.2, n) * peak
        base = peak - amps.sum()
        waves = rng.uniform(-1, 1, (n, 2)) * (2 * np.pi / np.array([a, b])) * rng.uniform(0.5, 1.5)
        origin = centre - half_h * axes[2]
        return HeightField(origin, axes, a, b, base, amps, waves, rng.uniform(0, 2 * np.pi, n), material)
    beta = rng.uniform(0.5, 1.07)
    return Cutout(centre, axes, radius * np.cos(beta), radius * np.sin(beta), cutout_mask(rng), material)


def push_back(shape: Shape, direction: np.ndarray) -> Shape:
    """Move ``shape`` along ``direction`` until all of it is at depth >= 1."""
    z = shape.corners()[:, 2].min()
    if z < 1.001:
        shape.translate(direction * (1.001 - z) / direction[2])
    return shape


def floating(builder: SceneBuilder, q_lo: float, near: bool = False) -> Shape:
    """An object of a random kind, size and orientation anywhere in view, at inverse depth >= q_lo
    (a fraction of d_top; ``near``: in the nearest 15 %)."""
    rng, W, H = builder.rng, builder.W, builder.H
    q = rng.uniform(0.85, 1.0) if near else inverse_depth(builder, q_lo)
    z = 1 / q
    d = q * builder.d_top
    x = rng.uniform(-0.1 * W, 1.05 * W + d)
    y = rng.uniform(-0.1 * H, 1.1 * H)
    r_px = H * np.exp(rng.uniform(np.log(0.03), np.log(0.3)))
    centre = np.array([(x - builder.cx) * z / builder.f, (y - builder.cy) * z / builder.f, z])
    radius = r_px * z / builder.f
    shape = make(builder, object_kind(builder), centre, radius, random_rotation(rng), z)
    return push_back(shape, np.array([0.0, 0.0, 1.0]))


def standing(
    builder: SceneBuilder,
    kind: str,
    ground_point: np.ndarray,
    up: np.ndarray,
    height: float,
    width: float,
    heading: np.ndarray,
) -> Shape:
    """An upright object of ``kind`` on a support plane at ``ground_point``."""
    rng = builder.rng
    z_ref = max(float(ground_point[2]), 1.0)
    yaw = rng.uniform(-np.pi, np.pi)
    axes = frame_about(up, heading, yaw)
    material = builder.material(z_ref)
    if kind == "sphere":
        r = width / 2
        return Sphere(ground_point + up * r * rng.uniform(0.4, 1.0), random_rotation(rng), r, material)
    if kind == "cylinder":
        return Cylinder(ground_point + up * height / 2, axes, width / 2, height / 2, material)
    if kind == "box":
        half = np.array([width / 2, width / 2 * rng.uniform(0.3, 1.5), height / 2])
        return Box(ground_point + up * height / 2, axes, half, material)
    if kind == "bumps":
        a, b = width / 2, width / 2 * rng.uniform(0.6, 1.4)
        peak = min(height, width) * rng.uniform(0.3, 0.8)
        n = int(rng.integers(2, 4))
        amps = rng.uniform(0.05, 0.2, n) * peak
        waves = rng.uniform(-1, 1, (n, 2)) * (2 * np.pi / np.array([a, b])) * rng.uniform(0.5, 1.5)
        return HeightField(
            ground_point - up * 0.02 * peak,
            axes,
            a,
            b,
            peak - amps.sum(),
            amps,
            waves,
            rng.uniform(0, 2 * np.pi, n),
            material,
        )
    # Cut-outs stand facing the camera, give or take.
    facing = frame_about(up, heading, np.pi / 2 + rng.uniform(-0.8, 0.8))
    cut_axes = np.array([facing[0], up, np.cross(facing[0], up)])
    mask_kind = str(rng.choice(["tree", "fence", "polygon", "branch"], p=[0.4, 0.25, 0.2, 0.15]))
    return Cutout(
        ground_point + up * height / 2,
        cut_axes,
        width / 2,
        height / 2,
        cutout_mask(rng, mask_kind),
        builder.material(z_ref, kinds=[FOLIAGE]) if mask_kind == "tree" else material,
    )


def tree(builder: SceneBuilder, point: np.ndarray, up: np.ndarray, height: float, forward: np.ndarray) -> None:
    """A trunk and one to three foliage spheres standing at ``point``, added to the builder's shapes."""
    rng = builder.rng
    z_ref = max(float(point[2]), 1.0)
    trunk_r = height * rng.uniform(0.015, 0.05)
    trunk_h = height * rng.uniform(0.4, 0.7)
    trunk = Cylinder(
        point + up * trunk_h / 2,
        frame_about(up, forward, 0.0),
        trunk_r,
        trunk_h / 2,
        builder.material(z_ref, kinds=[NOISE]),
    )
    shapes = [trunk]
    crown_r = height * rng.uniform(0.15, 0.35)
    foliage = builder.material(z_ref, kinds=[FOLIAGE], natural=False, specular=False)
    for _ in range(int(rng.integers(1, 4))):
        offset = up * (trunk_h + crown_r * rng.uniform(-0.2, 0.6)) + unit(rng.standard_normal(3)) * crown_r * 0.4
        shapes.append(Sphere(point + offset, random_rotation(rng), crown_r * rng.uniform(0.6, 1.0), foliage))
    # Keep the tree together when it must move back.
    z = min(s.corners()[:, 2].min() for s in shapes)
    if z < 1.001:
        delta = forward * (1.001 - z) / forward[2]
        for s in shapes:
            s.translate(delta)
    builder.shapes.extend(shapes)
