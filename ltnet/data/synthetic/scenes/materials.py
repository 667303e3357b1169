"""Materials: how a surface point gets its colour (texture mapping, tint, grain, highlights),
and the ground's compound materials (a road with its markings, a meandering river).
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from ..textures import TEXTURE_SIZE
from .mipmaps import LOD_TEXELS, Texture, grain_texture

__all__ = ["Material", "RiverMaterial", "RoadMaterial"]


class Material:
    """A texture mapped onto a surface, with its colour changes and specular response.

    Args:
        texture: the pyramid.
        density: texels per scene unit.
        angle, offset: rotation (radians) and texel offset of the mapping.
        tint: (3,) colour multiplier; contrast: factor around the texture's mean.
        perm: channel order (a permutation of 0, 1, 2).
        grain: amplitude of added pixel-scale grain (0: none).
        specular, shininess: Blinn-Phong highlight strength and exponent (view-dependent, only
            in the final images).
        macro: optional (texture, density, amount): low-frequency brightness variation.
    """

    def __init__(
        self,
        texture: Texture,
        density: float,
        angle: float = 0.0,
        offset: tuple[float, float] = (0.0, 0.0),
        tint: Any = (1.0, 1.0, 1.0),
        contrast: float = 1.0,
        perm: Any = (0, 1, 2),
        grain: float = 0.0,
        specular: float = 0.0,
        shininess: float = 32.0,
        macro: tuple[Texture, float, float] | None = None,
    ) -> None:
        self.texture = texture
        self.density = float(density)
        self.cos, self.sin = float(np.cos(angle)), float(np.sin(angle))
        self.offset = (float(offset[0]), float(offset[1]))
        self.tint = np.asarray(tint, np.float32)
        self.contrast = np.float32(contrast)
        self.perm = tuple(int(p) for p in perm)
        self.grain = float(grain)
        self.specular = float(specular)
        self.shininess = float(shininess)
        self.macro = macro
        self.fold = True
        self.saturation = 1.0

    def _colour_matrix(self) -> np.ndarray:
        """Channel order, saturation, contrast about the mean and tint as one 3 x 4 transform
        (built on first use: the builder may still change tint or saturation before)."""
        if getattr(self, "_matrix", None) is None:
            select = np.zeros((3, 3), np.float32)
            select[np.arange(3), list(self.perm)] = 1
            grey = np.tile(np.array([0.299, 0.587, 0.114], np.float32), (3, 1))
            mix = self.saturation * select + (1 - self.saturation) * grey
            M = np.zeros((3, 4), np.float32)
            M[:, :3] = (self.contrast * self.tint)[:, None] * mix
            M[:, 3] = (1 - self.contrast) * (mix @ self.texture.mean) * self.tint
            self._matrix = M
        return self._matrix

    def fit(self, extent: float, rng: np.random.Generator) -> None:
        """Place the texture so that surface coordinates within +-extent stay inside it (then
        sampling need not fold them); no change if they would not fit."""
        side = min(
            self.texture.atlas.shape[0],
            self.texture.period[0] / 2,
            self.texture.period[1] / 2,
            TEXTURE_SIZE if self.grain > 0 else np.inf,
        )
        reach = 1.5 * self.density * extent  # |c u - s v| <= sqrt(2) extent, with a margin
        if 2 * reach + 4 < side:
            self.offset = tuple(float(o) for o in rng.uniform(reach + 2, side - reach - 2, 2))
            self.fold = False

    def albedo(self, u: np.ndarray, v: np.ndarray, footprint: np.ndarray) -> np.ndarray:
        """Colours (N, 3) at surface coordinates u, v (N,) (scene units), where one pixel covers
        ``footprint`` (N,) scene units."""
        d = self.density
        tu = d * (self.cos * u - self.sin * v) + self.offset[0]
        tv = d * (self.sin * u + self.cos * v) + self.offset[1]
        lod = np.log2(np.maximum(d * footprint, 1e-6) / LOD_TEXELS)
        rgb = self.texture.sample(tu, tv, lod, self.fold)
        rgb = cv2.transform(rgb.reshape(-1, 1, 3), self._colour_matrix()).reshape(-1, 3)
        if self.grain > 0:
            rgb += np.float32(self.grain) * grain_texture().sample(tu, tv, lod, self.fold)
        if self.macro is not None:
            texture, density, amount = self.macro
            m = texture.sample(density * u, density * v, np.log2(np.maximum(density * footprint, 1e-6))).mean(
                1, keepdims=True
            )
            rgb *= 1 + np.float32(2 * amount) * (m - np.float32(0.5))
        return rgb

    def water_mask(self, u: np.ndarray, v: np.ndarray) -> np.ndarray | None:
        return None


class RoadMaterial(Material):
    """A road along the surface's v axis (|u - centre| < half width), verges beyond it, painted
    lines (solid at the edges, dashed between lanes)."""

    def __init__(
        self,
        road: Material,
        verge: Material,
        centre: float,
        half_width: float,
        lanes: int,
        line_width: float,
        dash: tuple[float, float],
        paint: Any,
    ) -> None:
        self.road, self.verge = road, verge
        self.specular, self.shininess = road.specular, road.shininess
        self.centre, self.half_width, self.lanes = centre, half_width, lanes
        self.line_width, self.dash, self.paint = line_width, dash, np.asarray(paint, np.float32)

    def albedo(self, u, v, footprint):
        x = u - self.centre
        on_road = np.abs(x) < self.half_width
        rgb = np.empty((u.size, 3), np.float32)
        for mat, sel in ((self.road, on_road), (self.verge, ~on_road)):
            idx = np.flatnonzero(sel)
            if idx.size:
                rgb[idx] = mat.albedo(u[idx], v[idx], footprint[idx])
        # Lines: the edges (solid) and the lane boundaries (dashed), as functions of the point.
        lane = 2 * self.half_width / self.lanes
        k = np.clip(np.round((x + self.half_width) / lane), 0, self.lanes)
        near = np.abs(x + self.half_width - k * lane) < self.line_width / 2
        edge = (k == 0) | (k == self.lanes)
        period, length = self.dash
        dashed = v - period * np.floor(v / period) < length
        paint = near & (edge | dashed)
        rgb[paint] = self.paint * (0.9 + 0.1 * rgb[paint])
        return rgb


class RiverMaterial(Material):
    """Water where |u - centre(v)| < half width (the river meanders along v), banks beyond."""

    def __init__(
        self, water: Material, bank: Material, centre: float, half_width: float, meander: tuple[float, float, float]
    ) -> None:
        self.water_material, self.bank = water, bank
        self.specular, self.shininess = water.specular, water.shininess
        self.centre, self.half_width, self.meander = centre, half_width, meander

    def water_mask(self, u, v):
        amplitude, freq, phase = self.meander
        return np.abs(u - self.centre - amplitude * np.sin(freq * v + phase)) < self.half_width

    def albedo(self, u, v, footprint):
        wet = self.water_mask(u, v)
        rgb = np.empty((u.size, 3), np.float32)
        for mat, sel in ((self.water_material, wet), (self.bank, ~wet)):
            idx = np.flatnonzero(sel)
            if idx.size:
                rgb[idx] = mat.albedo(u[idx], v[idx], footprint[idx])
        return rgb
