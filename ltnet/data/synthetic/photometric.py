"""What a camera does to a rendered view, drawn per view from the scene's random stream.

v1 (:func:`photometric`): gain, bias, gamma, blur and noise. v2 (:func:`camera_pair`,
:func:`camera_effects`): exposure and white balance, vignetting, defocus, gamma,
signal-dependent noise and JPEG. Both read the photometric fields of :class:`SyntheticConfig`.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from .config import SyntheticConfig

__all__ = ["camera_effects", "camera_pair", "photometric", "to_grey"]


def photometric(image: np.ndarray, config: SyntheticConfig, rng: np.random.Generator) -> np.ndarray:
    """One v1 view's photometric change: gain (and per-channel gain), bias, gamma, blur, noise."""
    gain = (rng.uniform(*config.gain) * rng.uniform(0.95, 1.05, 3)).astype(np.float32)
    bias = np.float32(rng.uniform(-config.bias, config.bias))
    out = np.clip(image * gain + bias, 0.0, 1.0)
    out = cv2.pow(out, float(rng.uniform(*config.gamma)))
    if rng.random() < config.blur_prob:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(*config.blur_sigma))
    sigma = rng.uniform(*config.noise_sigma)
    if sigma > 0:
        # Uniform luminance noise with standard deviation sigma: a third of the cost of
        # Gaussian colour noise (numpy's normal draws dominate the generator otherwise).
        noise = rng.random(out.shape[:2] + (1,), dtype=np.float32)
        out = out + np.float32(sigma * np.sqrt(12.0)) * (noise - np.float32(0.5))
    return np.clip(out, 0.0, 1.0, out=out)


def camera_effects(
    image: np.ndarray, config: SyntheticConfig, rng: np.random.Generator, vignette: np.ndarray | None, grey: bool
) -> np.ndarray:
    """One view through its camera: exposure and white balance, vignetting, defocus, gamma,
    signal-dependent noise, 8-bit JPEG."""
    cfg = config
    H, W = image.shape[:2]
    gain = rng.uniform(*cfg.gain) * np.exp(rng.normal(0, cfg.white_balance, 3))
    if grey:
        gain[:] = gain[0]
    out = image * gain.astype(np.float32) + np.float32(rng.uniform(-cfg.bias, cfg.bias))
    if vignette is not None:
        out *= vignette[..., None]
    np.clip(out, 0.0, 1.0, out=out)
    if rng.random() < cfg.blur_prob:
        out = cv2.GaussianBlur(out, (0, 0), rng.uniform(*cfg.blur_sigma))
    out = cv2.pow(out, float(rng.uniform(*cfg.gamma)))
    sigma = rng.uniform(*cfg.noise_sigma)
    if sigma > 0:
        channels = 1 if grey else 3
        # Uniform noise of unit variance: a third of the cost of numpy's Gaussian draws.
        noise = rng.random((H, W, channels), dtype=np.float32) - np.float32(0.5)
        # Shot noise grows with the signal, read noise does not: variance sigma^2 at mid grey.
        out += np.float32(sigma * np.sqrt(12.0)) * np.sqrt(np.float32(0.3) + np.float32(1.4) * out) * noise
    np.clip(out, 0.0, 1.0, out=out)
    if rng.random() < cfg.jpeg_prob:
        quality = int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1))
        data = np.rint(out * 255).astype(np.uint8)
        if grey:
            data = data[..., 0]
        ok, buf = cv2.imencode(".jpg", data, [cv2.IMWRITE_JPEG_QUALITY, quality])
        decoded = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        out = decoded.astype(np.float32).reshape(H, W, -1) * np.float32(1 / 255)
        if out.shape[2] == 1:
            out = np.repeat(out, 3, 2)
    elif grey:
        out = np.repeat(out[..., :1], 3, 2)
    return out


def to_grey(image: np.ndarray) -> np.ndarray:
    """The luma of an (H, W, 3) image in all three channels."""
    luma = image @ np.array([0.299, 0.587, 0.114], np.float32)
    return np.repeat(luma[..., None], 3, 2)


def camera_pair(
    images: Sequence[np.ndarray],
    config: SyntheticConfig,
    rng: np.random.Generator,
    centre: tuple[float, float],
    grey: bool,
) -> list[np.ndarray]:
    """Both views of a v2 pair through their cameras: one vignetting strength for the pair (each
    lens a little different), then :func:`camera_effects` per view.

    Args:
        images: the left and right (H, W, 3) float32 images (clean colours plus highlights and
            reflections; luma in all channels for a grey scene).
        centre: the optical centre (cx, cy) in output pixels.
    """
    H, W = config.height, config.width
    strength = rng.uniform(*config.vignetting)
    vignette = None
    if strength > 0:
        yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
        cx, cy = centre
        r2 = ((xx - cx) ** 2 + (yy - cy) ** 2) / np.float32((W / 2) ** 2 + (H / 2) ** 2)
    out = []
    for image in images:
        if strength > 0:
            # Each lens of the pair vignettes a little differently.
            vignette = 1 - np.float32(strength * rng.uniform(0.85, 1.15)) * r2 ** np.float32(rng.uniform(1.0, 2.0))
        out.append(camera_effects(image, config, rng, vignette, grey))
    return out
