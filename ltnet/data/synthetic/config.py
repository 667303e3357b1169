"""What a synthetic scene may be: :class:`SyntheticConfig` and its vocabulary.

The layouts, object kinds and material levels of generator v2 are named here, so that the
config validates itself without importing the generators.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

__all__ = ["LAYOUTS", "MATERIALS", "MAX_DISP_MARGIN", "OBJECT_KINDS", "Seed", "SyntheticConfig"]

Seed = int | Sequence[int]

# Relative margin below max_disp that no disparity reaches.
MAX_DISP_MARGIN = 1e-4

LAYOUTS = ("outdoor", "indoor", "flying")
OBJECT_KINDS = ("sphere", "cylinder", "box", "bumps", "cutout")
MATERIALS = ("none", "diffuse", "all")


@dataclass(frozen=True)
class SyntheticConfig:
    """Parameters of the synthetic scenes.

    Attributes:
        height, width: image size H x W (>= 16).
        max_disp: every disparity is < max_disp (pixels, <= width).
        num_shapes: (low, high) number of foreground shapes.
        background_disp: (low, high) fraction of max_disp for the background plane's disparity.
        max_slope: largest |b|, |c| of a foreground plane (disparity change per pixel, < 0.5).
        background_slope: largest |b|, |c| of the background plane.
        natural_prob: probability that a layer's texture is a natural image (if available).
        photometric: apply the per-view photometric change, blur and noise.
        gain: (low, high) per-view gain range (a further +-5 % per channel).
        bias: largest per-view additive offset.
        gamma: (low, high) per-view gamma range.
        blur_prob: probability of a Gaussian blur of each view.
        blur_sigma: (low, high) blur sigma, pixels.
        noise_sigma: (low, high) per-view Gaussian noise standard deviation.

    Generator v2 (``scene="v2"``, :mod:`ltnet.data.synthetic.scenes`; the photometric fields above apply to
    it too, the v1 geometry fields do not):

    Attributes:
        scene: "layers" (v1: planar layers in front of a wall) or "v2" (ray-cast 3-D scenes).
        layout: "mixed" (drawn by layout_weights) or one of "outdoor", "indoor", "flying".
        layout_weights: weights of outdoor, indoor, flying in a mixed layout.
        num_objects: (low, high) foreground objects per scene (standing or floating), besides
            the layout's own furniture (ground, walls, table, skylines, poles).
        objects: kinds of objects drawn, from "sphere", "cylinder", "box", "bumps" (height-field
            mounds), "cutout" (planar silhouettes: trees, fences, branches); curved ones off =
            ("box", "cutout").
        poles: outdoor poles and the wires between them.
        materials: "none" (texture colour only), "diffuse" (Lambertian shading and shadows) or
            "all" (also specular highlights and water reflections, which differ between views).
        shadows: cast shadows onto the ground, floor, walls and backdrop.
        disp_top: (low, high) the scene's largest disparity as a fraction of max_disp.
        disp_power: objects' disparities are d_top (q_lo + (1 - q_lo) u^disp_power) for uniform
            u: larger means more far objects (real depth is heavy at small disparities).
        ground_disp: (low, high) the ground's (floor's) largest disparity, at the image bottom,
            as a fraction of the scene's largest disparity.
        fov: (low, high) horizontal field of view, degrees.
        texture_density: (low, high) texels per pixel at an object's depth (log-uniform; beyond
            1.6 a coarser mip level shows).
        grey_prob: probability of a greyscale scene (luma in all 3 channels, both views).
        vignetting: (low, high) darkening at the image corners (each view +-15 %).
        white_balance: standard deviation of the per-view, per-channel log gain.
        jpeg_prob: probability that a view is JPEG-compressed.
        jpeg_quality: (low, high) JPEG quality.
        supersample_prob: probability that a scene is rendered larger and area-averaged down to
            H x W, as a camera's pixels integrate light: edges become mixed pixels and textures
            lose their aliasing. The ground truth is the disparity at each output pixel's centre
            (the nearest render pixel), divided by the factor. 0 (the default) draws nothing
            from the random stream, so scenes stay those of earlier releases.
        supersample: (low, high) render-size factor when a scene is supersampled, >= 1.
        flat_prob: probability that a foreground object is textureless (a near-uniform colour,
            shaded like any other): large surfaces with nothing to match inside, whose
            disparity must come from their edges. 0 (the default) draws nothing from the
            random stream, so scenes stay those of earlier releases.
    """

    height: int = 256
    width: int = 512
    max_disp: float = 192.0
    num_shapes: tuple[int, int] = (10, 24)
    background_disp: tuple[float, float] = (0.0, 0.3)
    max_slope: float = 0.15
    background_slope: float = 0.08
    natural_prob: float = 0.45
    photometric: bool = True
    gain: tuple[float, float] = (0.8, 1.2)
    bias: float = 0.03
    gamma: tuple[float, float] = (0.85, 1.15)
    blur_prob: float = 0.5
    blur_sigma: tuple[float, float] = (0.3, 1.2)
    noise_sigma: tuple[float, float] = (0.0, 0.02)
    scene: str = "layers"
    layout: str = "mixed"
    layout_weights: tuple[float, float, float] = (0.45, 0.3, 0.25)
    num_objects: tuple[int, int] = (10, 30)
    objects: tuple[str, ...] = ("sphere", "cylinder", "box", "bumps", "cutout")
    poles: bool = True
    materials: str = "all"
    shadows: bool = True
    disp_top: tuple[float, float] = (0.5, 1.0)
    disp_power: float = 1.0
    ground_disp: tuple[float, float] = (0.3, 1.0)
    fov: tuple[float, float] = (40.0, 90.0)
    texture_density: tuple[float, float] = (0.6, 2.5)
    grey_prob: float = 0.2
    vignetting: tuple[float, float] = (0.0, 0.4)
    white_balance: float = 0.05
    jpeg_prob: float = 0.4
    jpeg_quality: tuple[int, int] = (60, 95)
    supersample_prob: float = 0.0
    supersample: tuple[float, float] = (1.5, 2.5)
    flat_prob: float = 0.0

    def __post_init__(self) -> None:
        # --dataset-arg gives TOML arrays as lists; keep the config hashable and comparable.
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, list):
                object.__setattr__(self, f.name, tuple(value))

        def ordered(name: str, low: float = 0.0) -> None:
            lo, hi = getattr(self, name)
            if not low <= lo <= hi:
                raise ValueError(
                    f"SyntheticConfig: {name} must be (low, high) with {low} <= low <= high, got {(lo, hi)}"
                )

        if self.height < 16 or self.width < 16:
            raise ValueError(f"SyntheticConfig: height and width must be >= 16, got {self.height}x{self.width}")
        if not 1 <= self.max_disp <= self.width:
            raise ValueError(f"SyntheticConfig: max_disp must be in [1, width={self.width}], got {self.max_disp}")
        ordered("num_shapes")
        ordered("background_disp")
        if self.background_disp[1] >= 1:
            raise ValueError(f"SyntheticConfig: background_disp must be < 1, got {self.background_disp}")
        if not 0 <= self.max_slope < 0.5 or not 0 <= self.background_slope < 0.5:
            raise ValueError(
                f"SyntheticConfig: max_slope and background_slope must be in [0, 0.5), got "
                f"{self.max_slope}, {self.background_slope}"
            )
        for name in ("gain", "gamma", "blur_sigma", "noise_sigma"):
            ordered(name)
        self._check_v2(ordered)

    def _check_v2(self, ordered: Any) -> None:
        def fail(name: str, expected: str) -> None:
            raise ValueError(f"SyntheticConfig: {name} must be {expected}, got {getattr(self, name)!r}")

        if self.scene not in ("layers", "v2"):
            fail("scene", '"layers" or "v2"')
        if self.layout not in ("mixed",) + LAYOUTS:
            fail("layout", f"one of {('mixed',) + LAYOUTS}")
        weights = self.layout_weights
        if len(weights) != len(LAYOUTS) or min(weights) < 0 or sum(weights) <= 0:
            fail("layout_weights", f"{len(LAYOUTS)} weights >= 0 (outdoor, indoor, flying) with a positive sum")
        ordered("num_objects")
        if not self.objects or any(kind not in OBJECT_KINDS for kind in self.objects):
            fail("objects", f"a non-empty list from {OBJECT_KINDS}")
        if self.materials not in MATERIALS:
            fail("materials", f"one of {MATERIALS}")
        for name in ("disp_top", "ground_disp"):
            ordered(name)
            low, high = getattr(self, name)
            if not (0 < low and high <= 1):
                fail(name, "(low, high) with 0 < low <= high <= 1")
        if not self.disp_power > 0:
            fail("disp_power", "> 0")
        ordered("fov", 10.0)
        if self.fov[1] > 150:
            fail("fov", "(low, high) degrees with 10 <= low <= high <= 150")
        ordered("texture_density")
        if self.texture_density[0] <= 0:
            fail("texture_density", "(low, high) with 0 < low <= high")
        for name in ("grey_prob", "jpeg_prob", "natural_prob", "blur_prob", "supersample_prob", "flat_prob"):
            if not 0 <= getattr(self, name) <= 1:
                fail(name, "a probability in [0, 1]")
        ordered("vignetting")
        if self.vignetting[1] >= 1:
            fail("vignetting", "(low, high) with 0 <= low <= high < 1")
        if self.white_balance < 0:
            fail("white_balance", ">= 0")
        ordered("jpeg_quality", 1)
        if self.jpeg_quality[1] > 100:
            fail("jpeg_quality", "(low, high) with 1 <= low <= high <= 100")
        ordered("supersample", 1.0)
