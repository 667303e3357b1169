"""The scene builder's state and its common draws (camera, materials, poses, lights, planes)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..config import MAX_DISP_MARGIN, SyntheticConfig
from ..textures import BACKGROUND_P, FLAT, GRAIN_AMPLITUDE, GRAIN_PROB, NOISE, PROCEDURAL, PROCEDURAL_P
from .geometry import Camera, Plane, Shape
from .materials import Material
from .mipmaps import BANK_PER_KIND, Texture, bank_texture
from .scene import Scene

__all__ = ["SceneBuilder", "frame_about", "random_rotation", "unit"]


def unit(v: Any) -> np.ndarray:
    """``v`` scaled to length 1 (float64)."""
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation (rows = axes)."""
    q = rng.standard_normal(4)
    a, b, c, d = q / np.linalg.norm(q)
    return np.array(
        [
            [a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)],
            [2 * (b * c + a * d), a * a - b * b + c * c - d * d, 2 * (c * d - a * b)],
            [2 * (b * d - a * c), 2 * (c * d + a * b), a * a - b * b - c * c + d * d],
        ]
    )


def frame_about(up: np.ndarray, heading: np.ndarray, yaw: float) -> np.ndarray:
    """Axes (x horizontal, y horizontal, z = up) turned by ``yaw`` about ``up`` from ``heading``."""
    h = unit(heading - (heading @ up) * up)
    side = np.cross(up, h)
    x = np.cos(yaw) * h + np.sin(yaw) * side
    return np.array([x, np.cross(up, x), up])


class SceneBuilder:
    """What one scene is drawn with: the config, the rng, the camera pair, the natural pool and
    the shapes so far; materials, poses, lights and planes drawn for it, and the finished
    :class:`~.scene.Scene`. Lengths in units of the nearest depth. The objects
    (:mod:`.objects`) and layouts (:mod:`.layouts`) are drawn by functions that take it."""

    def __init__(self, config: SyntheticConfig, rng: np.random.Generator, natural: Sequence[Texture]) -> None:
        self.cfg, self.rng, self.natural = config, rng, natural
        H, W = config.height, config.width
        fov = np.deg2rad(rng.uniform(*config.fov))
        self.f = W / (2 * np.tan(fov / 2))
        self.cx = (W - 1) / 2 + rng.uniform(-0.03, 0.03) * W
        self.cy = (H - 1) / 2 + rng.uniform(-0.03, 0.03) * H
        d_max = float(config.max_disp) * (1 - MAX_DISP_MARGIN)
        self.d_top = d_max * rng.uniform(*config.disp_top)
        self.camera = Camera(H, W, self.f, self.cx, self.cy, self.d_top / self.f)
        self.shapes: list[Shape] = []
        self.H, self.W = H, W

    # ------------------------------------------------------------------ materials
    def material(
        self,
        z_ref: float,
        kinds: Sequence[int] | None = None,
        natural: bool | None = None,
        background: bool = False,
        macro: bool = False,
        specular: bool = True,
    ) -> Material:
        """A material for a surface at depth ``z_ref``: a photograph or a bank texture (of one of
        ``kinds``, or drawn with the background or foreground weights), its density, mapping, tint,
        contrast, grain and highlights; ``macro``: with low-frequency brightness variation."""
        rng, cfg = self.rng, self.cfg
        if kinds is None and natural is None and not background and cfg.flat_prob > 0:
            if rng.random() < cfg.flat_prob:  # a textureless foreground object
                kinds, natural = [FLAT], False
        if natural is None:
            natural = rng.random() < cfg.natural_prob
        perm = (0, 1, 2)
        photo = bool(natural and self.natural)
        if photo:
            texture = self.natural[int(rng.integers(len(self.natural)))]
            if rng.random() < 0.3:
                perm = tuple(rng.permutation(3))
            tint = rng.uniform(0.7, 1.2, 3)
        else:
            if kinds is None:
                kind = int(rng.choice(len(PROCEDURAL), p=BACKGROUND_P if background else PROCEDURAL_P))
            else:
                kind = int(kinds[int(rng.integers(len(kinds)))])
            texture = bank_texture(kind, int(rng.integers(BANK_PER_KIND)))
            tint = rng.uniform(0.75, 1.25, 3)
        rho = np.exp(rng.uniform(*np.log(cfg.texture_density)))
        density = rho * self.f / z_ref
        # Bank textures carry v1's grain already; photographs get it here, as v1 gives it them.
        grain = rng.uniform(*GRAIN_AMPLITUDE) if photo and rng.random() < GRAIN_PROB else 0.0
        spec, shin = 0.0, 32.0
        if specular and rng.random() < 0.4:
            spec, shin = rng.uniform(0.1, 0.6), float(np.exp(rng.uniform(np.log(8), np.log(200))))
        macro_spec = None
        if macro:
            macro_spec = (
                bank_texture(NOISE, int(rng.integers(BANK_PER_KIND))),
                density / rng.uniform(16, 64),
                rng.uniform(0.1, 0.45),
            )
        return Material(
            texture,
            density,
            rng.uniform(0, 2 * np.pi),
            rng.uniform(0, 4096, 2),
            tint,
            rng.uniform(0.6, 1.4),
            perm,
            grain,
            spec,
            shin,
            macro_spec,
        )

    # ------------------------------------------------------------------ environment helpers
    def corner_rays(self) -> list[tuple[tuple[float, float, float], np.ndarray]]:
        cam = self.camera
        xs, ys = (0.0, self.W - 1.0), (0.0, self.H - 1.0)
        return [
            (cam.origin(v), np.array([(x - self.cx) / self.f, (y - self.cy) / self.f, 1.0]))
            for v in (0, 1)
            for x in xs
            for y in ys
        ]

    def offset_for(self, normal: np.ndarray, q_max: float) -> float | None:
        """Offset c of the plane normal . P = c that the image corners of both views see at
        inverse depth <= q_max (the plane's largest disparity is q_max d_top); None if a corner
        does not see it (the plane's 1/Z is affine over the image, so corners bound it)."""
        c = 0.0
        for O, D in self.corner_rays():
            nd = float(normal @ D)
            if nd > 0:
                c = max(c, nd / q_max + float(normal @ O))
        return c

    def plane(self, normal: np.ndarray, offset: float, heading: np.ndarray, material: Material) -> Plane:
        normal = unit(normal)
        x = unit(np.cross(heading, normal)) if abs(heading @ normal) < 0.99 else unit(np.cross([1.0, 0, 0], normal))
        return Plane(normal * offset, np.array([x, np.cross(normal, x), normal]), material)

    def light(
        self, up: np.ndarray, right: np.ndarray, forward: np.ndarray, elevation: tuple[float, float]
    ) -> np.ndarray:
        rng = self.rng
        el = np.deg2rad(rng.uniform(*elevation))
        az = rng.uniform(0, 2 * np.pi)
        return unit(np.cos(el) * (np.cos(az) * right + np.sin(az) * forward) + np.sin(el) * up)

    def pose(self, horizon: tuple[float, float], roll: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Up, forward (horizontal) and right vectors of a camera whose horizon is at a row drawn
        from ``horizon`` (fractions of H), rolled by up to ``roll`` degrees."""
        rng = self.rng
        y_h = rng.uniform(*horizon) * self.H
        pitch = np.arctan((self.cy - y_h) / self.f)  # > 0: looking down
        up = np.array([0.0, -np.cos(pitch), -np.sin(pitch)])
        forward = np.array([0.0, -np.sin(pitch), np.cos(pitch)])
        a = np.deg2rad(rng.uniform(-roll, roll))
        Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        up, forward = Rz @ up, Rz @ forward
        return up, forward, np.cross(forward, up)

    def scene(self, **kwargs: Any) -> Scene:
        """The finished scene: textures placed on their shapes, shading drawn, ``kwargs`` (sky,
        light, receivers, water...) from the layout."""
        cfg, rng = self.cfg, self.rng
        # Small shapes' textures placed so that no folding is needed (faster, same look); a
        # material shared by several shapes (a table's parts) is placed for the largest.
        extents: dict[int, tuple[Material, float]] = {}
        for shape in self.shapes:
            if type(shape.material) is Material:
                material, extent = extents.get(id(shape.material), (shape.material, 0.0))
                extents[id(material)] = (material, max(extent, shape.uv_extent()))
        for material, extent in extents.values():
            if np.isfinite(extent):
                material.fit(extent, rng)
        return Scene(
            camera=self.camera,
            shapes=self.shapes,
            shading=cfg.materials,
            shadows=cfg.shadows,
            ambient=rng.uniform(0.25, 0.55),
            diffuse=rng.uniform(0.5, 0.9),
            light_rgb=rng.uniform(0.9, 1.1, 3).astype(np.float32),
            exposure=rng.uniform(0.35, 0.55),
            **kwargs,
        )

    def ground_point(self, down: np.ndarray, h: float, x: float, z: float) -> np.ndarray:
        """The point of the plane down . P = h at depth z below image column x."""
        X = (x - self.cx) * z / self.f
        # down . (X, Y, z) = h
        Y = (h - down[0] * X - down[2] * z) / down[1]
        return np.array([X, Y, z])
