"""A scene to render: the camera, its shapes, the sky and the light."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .geometry import Camera, Shape
from .mipmaps import LOD_TEXELS, cloud_noise

__all__ = ["Scene", "Sky"]


class Sky:
    """The sky at infinite depth (disparity 0): a colour for each ray direction, so both views
    agree: uniform, a gradient from the horizon up, or clouds on a layer far above."""

    def __init__(
        self,
        up: np.ndarray,
        right: np.ndarray,
        forward: np.ndarray,
        horizon: Any,
        zenith: Any,
        clouds: float,
        cloud_rgb: Any,
        cloud_density: float,
        focal: float,
        cloud_offset: tuple[float, float],
    ) -> None:
        self.up, self.right, self.forward = up, right, forward
        self.horizon = np.asarray(horizon, np.float32)
        self.zenith = np.asarray(zenith, np.float32)
        self.clouds, self.cloud_rgb = clouds, np.asarray(cloud_rgb, np.float32)
        self.cloud_density, self.focal, self.cloud_offset = cloud_density, focal, cloud_offset

    def colour(self, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray) -> np.ndarray:
        """(N, 3) colours for directions (N,)."""
        norm = np.sqrt(dx * dx + dy * dy + dz * dz)
        up = self.up
        e = (up[0] * dx + up[1] * dy + up[2] * dz) / norm
        ramp = np.sqrt(np.clip(e, 0, 1))[:, None]
        rgb = self.horizon + ramp * (self.zenith - self.horizon)
        if self.clouds > 0:
            lifted = np.flatnonzero(e > 0.02)
            el = e[lifted]
            # Where the ray meets a cloud layer one unit up, in its right/forward coordinates.
            px = (
                (self.right[0] * dx[lifted] + self.right[1] * dy[lifted] + self.right[2] * dz[lifted])
                / norm[lifted]
                / el
            )
            py = (
                (self.forward[0] * dx[lifted] + self.forward[1] * dy[lifted] + self.forward[2] * dz[lifted])
                / norm[lifted]
                / el
            )
            d = self.cloud_density
            lod = np.log2(np.maximum(d / (self.focal * el**2), 1e-6) / LOD_TEXELS)
            n = cloud_noise().sample(d * px + self.cloud_offset[0], d * py + self.cloud_offset[1], lod)[:, 0]
            # Thresholded noise, thinning out towards the horizon where the layer is far.
            cover = np.clip((n - (1 - self.clouds)) * 5, 0, 1) * np.clip(el * 6, 0, 1)
            rgb[lifted] += cover[:, None] * (self.cloud_rgb - rgb[lifted])
        return rgb


@dataclass
class Scene:
    """A scene to render: camera, shapes (layer ids 1.. when there is a sky, which is id 0,
    else 0..), sky, light and what receives shadows and reflections.

    Attributes:
        light: (3,) unit vector towards the (directional) light.
        ambient, diffuse: shading = ambient + diffuse * max(n . light, 0) * (not in shadow).
        light_rgb: (3,) light colour.
        shading: "none" (albedo only), "diffuse" (Lambert and shadows) or "all" (also specular
            highlights and water reflections, in the final images only).
        shadows: cast shadows onto the ``receivers`` (indices of Plane shapes).
        water: index of the shape (a Plane) whose material has water, or None.
        reflectivity: scale of the water's Fresnel reflectance.
        exposure: if set, both views are scaled by one factor (0.5..4) that brings the left
            view's mean grey to this value, as a camera's auto-exposure would.
    """

    camera: Camera
    shapes: list[Shape]
    sky: Sky | None = None
    light: np.ndarray = field(default_factory=lambda: np.array([0.0, -1.0, 0.0]))
    ambient: float = 0.4
    diffuse: float = 0.6
    light_rgb: np.ndarray = field(default_factory=lambda: np.ones(3, np.float32))
    shading: str = "diffuse"
    shadows: bool = True
    receivers: tuple[int, ...] = ()
    water: int | None = None
    reflectivity: float = 1.0
    # Ripples of the water's reflections: wave numbers (across, along), phase, tilt amplitudes.
    ripple: tuple[float, float, float, float, float] = (3.0, 9.0, 0.0, 0.004, 0.012)
    exposure: float | None = None

    @property
    def first_id(self) -> int:
        return 1 if self.sky is not None else 0
