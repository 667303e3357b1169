"""Rendering a v2 scene: ray casting both views, shading, cast shadows, water reflections and
the visibility (non-occlusion) masks (:func:`render`).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from .geometry import Camera, Cutout, Plane, Shape, Vec
from .scene import Scene

__all__ = ["render"]

# The right view must find a left pixel's point at this relative depth to call it visible.
_VISIBLE_RTOL = 1e-3


@dataclass
class _View:
    depth: np.ndarray  # (H, W) float32, ray parameter = Z; inf for the sky
    layer: np.ndarray  # (H, W) int16
    boxes: list  # per shape: (rows, cols) slices or None


def _cast(
    scene: Scene,
    view: int,
    dirs: tuple[np.ndarray, np.ndarray] | None = None,
    depth: np.ndarray | None = None,
    t_min: np.ndarray | None = None,
) -> _View:
    """Nearest hits of the rays of one view: (depth, layer id, each shape's screen box).

    dirs: (H, W) ray slopes x and y instead of the camera's pixel grid; depth: initial depth
    (0 where no ray is cast); t_min: per-pixel hits to ignore up to this ray parameter."""
    cam = scene.camera
    O = cam.origin(view)
    shapes = scene.shapes
    if depth is None:
        depth = np.full((cam.height, cam.width), np.inf, np.float32)
    layer = np.full((cam.height, cam.width), 0 if scene.sky is not None else -1, np.int16)
    boxes = []
    for k, shape in enumerate(shapes):
        box = None if shape is None else cam.bbox(shape.corners(), view)
        boxes.append(box)
        if box is None:
            continue
        rows, cols = box
        if dirs is None:
            D = (cam.gx[cols][None, :], cam.gy[rows][:, None], 1.0)
        else:
            D = (dirs[0][rows, cols], dirs[1][rows, cols], 1.0)
        t = shape.intersect(O, D)
        if t_min is not None:
            t = np.where(t > t_min[rows, cols], t, np.float32(np.inf))
        zone = depth[rows, cols]
        closer = t < zone
        zone[closer] = t[closer]
        layer[rows, cols][closer] = k + scene.first_id
    return _View(depth, layer, boxes)


def _pixels(v: _View, layer_id: int, box: tuple[slice, slice]) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = box
    yy, xx = np.nonzero(v.layer[rows, cols] == layer_id)
    return yy + rows.start, xx + cols.start


def _points(cam: Camera, view: int, v: _View, yy: np.ndarray, xx: np.ndarray) -> Vec:
    """Hit points (camera coordinates) of pixels (yy, xx) of a view."""
    t = v.depth[yy, xx]
    return (cam.origin(view)[0] + t * cam.gx[xx], t * cam.gy[yy], t)


def _dot(a: Vec, b: Any) -> np.ndarray:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _footprint(P: Vec, n: Vec, focal: float, baseline: float) -> np.ndarray:
    """Length on the surface (normal n) at P of one pixel step along an image row, the larger
    of the two cameras': max over views of max(|dP/dx|, |dP/dy| / 2).

    Both views sample a surface along the same curves (the epipolar planes, image rows), so the
    texture must be band-limited along rows for the sparser of the two samplings (a face seen
    at a grazing angle by one camera only) for the views to agree; the half weight of the column
    direction only tempers vertical aliasing. A function of the point, like the colour.

    For a ray D = (P - O) / Z from camera centre O, dP/dx = (Z / f) (e_x - D n_x / (n . D)), so
    |dP/dx|^2 (f / Z)^2 = 1 + a (a |D|^2 - 2 D_x) with a = n_x / (n . D); the right camera's D
    is the left one's less (b / Z, 0, 0).
    """
    iz = 1 / P[2]
    dx, dy = P[0] * iz, P[1] * iz
    nD = n[0] * dx + n[1] * dy + n[2]
    DD = dx * dx + dy * dy + 1
    shift = np.float32(baseline) * iz
    with np.errstate(divide="ignore", invalid="ignore"):
        a = n[0] / nD
        scale = 1 + a * (a * DD - 2 * dx)
        dxr = dx - shift
        ar = n[0] / (nD - n[0] * shift)
        np.fmax(scale, 1 + ar * (ar * (DD - shift * (dx + dxr)) - 2 * dxr), out=scale)
        ay = n[1] / nD
        np.fmax(scale, 0.25 * (1 + ay * (ay * DD - 2 * dy)), out=scale)
        # Grazing rays (n . D -> 0) are capped at 32 pixels' worth; fmin also maps NaN there.
        np.fmin(scale, np.float32(1024), out=scale)
    return (np.sqrt(np.maximum(scale, 0)) * (P[2] / np.float32(focal))).astype(np.float32, copy=False)


def _shade(
    scene: Scene,
    shape: Shape,
    P: Vec,
    O: tuple[float, float, float],
    lit: np.ndarray,
    light: np.ndarray,
    want_extra: bool,
) -> tuple[np.ndarray, np.ndarray | None, Vec]:
    """Colours (N, 3) of points P of ``shape`` (the view-independent part), the view's
    highlights (N, 3) or None, and the world normals."""
    cam = scene.camera
    pl, _ = shape.to_local(P)
    nl, uv = shape.surface(pl)
    n = shape.to_world(nl)
    if shape.two_sided:
        # Turned towards the left camera, in both views: the shading stays a function of the point.
        sign = np.where(_dot(n, P) > 0, np.float32(-1), np.float32(1))
        n = (n[0] * sign, n[1] * sign, n[2] * sign)
    footprint = _footprint(P, n, cam.focal, cam.baseline)
    if isinstance(uv, list):  # weighted projections
        rgb = np.zeros((footprint.size, 3), np.float32)
        for w, u, v in uv:
            sel = np.flatnonzero(w > 0.01)
            if sel.size:
                part = shape.material.albedo(u[sel].astype(np.float32), v[sel].astype(np.float32), footprint[sel])
                rgb[sel] += w[sel, None].astype(np.float32) * part
        rgb /= np.maximum(sum(np.where(w > 0.01, w, 0) for w, _, _ in uv), 1e-6)[:, None].astype(np.float32)
    else:
        u, v = uv
        rgb = shape.material.albedo(u.astype(np.float32, copy=False), v.astype(np.float32, copy=False), footprint)
    if scene.shading == "none":
        return rgb, None, n
    lx, ly, lz = (float(c) for c in light)
    ndl = n[0] * lx + n[1] * ly + n[2] * lz
    diffuse = np.maximum(ndl, 0) * lit
    rgb *= (np.float32(scene.ambient) + np.float32(scene.diffuse) * diffuse)[:, None]
    rgb *= scene.light_rgb
    extra = None
    material = shape.material
    if want_extra and scene.shading == "all" and material.specular > 0:
        V = (O[0] - P[0], O[1] - P[1], O[2] - P[2])
        vn = np.sqrt(_dot(V, V))
        H = (V[0] / vn + lx, V[1] / vn + ly, V[2] / vn + lz)
        hn = np.sqrt(_dot(H, H))
        ndh = np.maximum(_dot(n, H) / hn, 0)
        spec = np.float32(material.specular) * ndh**material.shininess * (ndl > 0) * lit
        extra = spec[:, None] * scene.light_rgb
    return rgb, extra, n


def _clip_near(polygon: Sequence[np.ndarray], z0: float) -> np.ndarray | None:
    """The part Z >= z0 of a convex polygon (vertices in order), or None if it is all nearer."""
    out = []
    for a, b in zip(polygon, polygon[1:] + polygon[:1]):
        if a[2] >= z0:
            out.append(a)
        if (a[2] >= z0) != (b[2] >= z0):
            out.append(a + (b - a) * (z0 - a[2]) / (b[2] - a[2]))
    return np.array(out) if out else None


def _shadows(scene: Scene, view: int, v: _View) -> np.ndarray:
    """1 where a receiver pixel sees the light, 0 in a cast shadow (other pixels 1)."""
    cam = scene.camera
    lit = np.ones((cam.height, cam.width), np.float32)
    if not scene.shadows or scene.shading == "none":
        return lit
    L = np.asarray(scene.light, np.float64)
    casters = [s for s in scene.shapes if s.caster and s.lo is not None]
    spheres = [s.bounding_sphere() for s in casters]
    Ld = tuple(float(c) for c in L)
    for r in scene.receivers:
        plane = scene.shapes[r]
        n, c = plane.normal, plane.offset
        nL = float(n @ L)
        if abs(nL) < 0.05:
            continue
        e1, e2 = plane.axes[0], plane.axes[1]
        rid = r + scene.first_id
        for caster, (centre, radius) in zip(casters, spheres):
            s0 = (float(n @ centre) - c) / nL
            if s0 <= 0:
                continue
            S = centre - s0 * L
            a = radius / abs(nL)
            quad = [S + i * a * e1 + j * a * e2 for i, j in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
            # Nothing visible is nearer than Z = 1: clip there, or a shadow reaching behind the
            # camera would box the whole image.
            corners = _clip_near(quad, 1.0)
            if corners is None:
                continue
            box = cam.bbox(corners, view)
            if box is None:
                continue
            yy, xx = _pixels(v, rid, box)
            if not yy.size:
                continue
            P = _points(cam, view, v, yy, xx)
            blocked = np.isfinite(caster.intersect(P, Ld))
            lit[yy[blocked], xx[blocked]] = 0
    return lit


def _shade_view(scene: Scene, view: int, v: _View) -> tuple[np.ndarray, np.ndarray, Any]:
    """Clean image (H, W, 3), highlights (H, W, 3), and the water pixels' data for reflections."""
    cam = scene.camera
    H, W = cam.height, cam.width
    image = np.zeros((H, W, 3), np.float32)
    extra = np.zeros((H, W, 3), np.float32)
    # Flat views: one index array per scatter instead of two.
    image_flat, extra_flat = image.reshape(-1, 3), extra.reshape(-1, 3)
    O = cam.origin(view)
    lit = _shadows(scene, view, v).ravel()
    water = None
    if scene.sky is not None:
        yy, xx = np.nonzero(v.layer == 0)
        image[yy, xx] = scene.sky.colour(cam.gx[xx], cam.gy[yy], np.ones(yy.size, np.float32))
    for k, shape in enumerate(scene.shapes):
        box = v.boxes[k]
        if box is None:
            continue
        yy, xx = _pixels(v, k + scene.first_id, box)
        if not yy.size:
            continue
        flat = yy * W + xx
        P = _points(cam, view, v, yy, xx)
        rgb, spec, n = _shade(scene, shape, P, O, lit[flat], scene.light, True)
        image_flat[flat] = rgb
        if spec is not None:
            extra_flat[flat] = spec
        if k == scene.water and scene.shading == "all":
            pl, _ = shape.to_local(P)
            wet = shape.material.water_mask(pl[0], pl[1])
            if wet is not None and wet.any():
                water = (yy[wet], xx[wet], tuple(c[wet] for c in P), tuple(c[wet] for c in n))
    return image, extra, water


def _reflect(scene: Scene, view: int, water: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Colours reflected by the water pixels: the scene mirrored in the water plane, ray-cast
    from this view through ripple-perturbed directions at half resolution (ripples blur
    reflections anyway; it halves the cost of water scenes); returns (yy, xx, rgb (N, 3),
    fresnel (N,)) for the water pixels."""
    cam = scene.camera
    yy, xx, P, n = water
    plane = scene.shapes[scene.water]
    normal, offset = plane.normal, plane.offset
    M = np.eye(3) - 2 * np.outer(normal, normal)
    O = cam.origin(view)
    # Ray (i, j) of the half camera passes through full-resolution point (2j + 0.5, 2i + 0.5).
    Hh, Wh = (cam.height + 1) // 2, (cam.width + 1) // 2
    half = Camera(Hh, Wh, cam.focal / 2, (cam.cx - 0.5) / 2, (cam.cy - 0.5) / 2, cam.baseline)
    wet = np.zeros((Hh, Wh), bool)
    wet[yy // 2, xx // 2] = True
    hy, hx = np.nonzero(wet)
    dx0, dy0 = half.gx[hx], half.gy[hy]
    tw = plane.intersect(O, (dx0, dy0, 1.0))
    tw = np.where(np.isfinite(tw), tw, np.float32(0))  # a block centre above the horizon
    pl, _ = plane.to_local((O[0] + tw * dx0, tw * dy0, tw))
    # Ripples tilt the reflected rays (more vertically: reflections streak downwards).
    kx, ky, ph, ax, ay = scene.ripple
    dxh = np.zeros((Hh, Wh), np.float32)
    dyh = np.zeros((Hh, Wh), np.float32)
    dxh[hy, hx] = dx0 + np.float32(ax) * np.sin(kx * pl[0] + ky * pl[1] + ph)
    dyh[hy, hx] = dy0 + np.float32(ay) * np.sin(0.7 * ky * pl[0] - 1.3 * kx * pl[1] + 2 * ph)
    t_min = np.zeros((Hh, Wh), np.float32)
    t_min[hy, hx] = tw * np.float32(1.0001)
    depth = np.zeros((Hh, Wh), np.float32)  # 0: never hit; inf: look for the nearest hit
    depth[hy, hx] = np.inf
    twins = [s.mirrored(normal, offset) if k != scene.water else None for k, s in enumerate(scene.shapes)]
    mirror = copy.copy(scene)
    mirror.camera, mirror.shapes, mirror.light = half, twins, M @ np.asarray(scene.light)
    v = _cast(mirror, view, dirs=(dxh, dyh), depth=depth, t_min=t_min)
    rgb = np.zeros((Hh, Wh, 3), np.float32)
    hit = v.layer[hy, hx]
    miss = np.flatnonzero(hit < scene.first_id)
    if scene.sky is not None and miss.size:  # the sky in the mirrored direction
        d = M @ np.stack([dxh[hy[miss], hx[miss]], dyh[hy[miss], hx[miss]], np.ones(miss.size, np.float32)])
        rgb[hy[miss], hx[miss]] = scene.sky.colour(*d.astype(np.float32))
    for k, twin in enumerate(twins):
        sel = np.flatnonzero(hit == k + scene.first_id) if twin is not None else ()
        if not len(sel):
            continue
        iy, ix = hy[sel], hx[sel]
        t = v.depth[iy, ix]
        Q = (O[0] + t * dxh[iy, ix], t * dyh[iy, ix], t)
        rgb[iy, ix], _, _ = _shade(mirror, twin, Q, O, np.ones(sel.size, np.float32), mirror.light, False)
    # Spread into the dry neighbours (normalised blur), so upsampling mixes in no black.
    weight = cv2.GaussianBlur(wet.astype(np.float32), (0, 0), 0.8)
    rgb = cv2.GaussianBlur(rgb, (0, 0), 0.8) / np.maximum(weight, 1e-6)[..., None]
    rgb = cv2.resize(rgb, (cam.width, cam.height), interpolation=cv2.INTER_LINEAR)[yy, xx]
    # Schlick's Fresnel term for water (F0 = 0.02) at the angle to this view.
    V = (O[0] - P[0], O[1] - P[1], O[2] - P[2])
    cos = np.abs(_dot(n, V)) / np.sqrt(_dot(V, V))
    fresnel = (0.02 + 0.98 * (1 - cos) ** 5) * np.float32(scene.reflectivity)
    return yy, xx, rgb, np.clip(fresnel, 0, 1).astype(np.float32)


def _non_occluded(scene: Scene, view: int, v: _View, other: _View, disp: np.ndarray) -> np.ndarray:
    """Pixels whose point the other view sees: its match lies inside that view, between two
    pixels of the same shape, and the other camera's ray through the point meets that shape
    first at the point itself (no self-occlusion)."""
    cam = scene.camera
    H, W = disp.shape
    sign = -1.0 if view == 0 else 1.0
    target = np.arange(W, dtype=np.float32)[None, :] + np.float32(sign) * disp
    lo = np.floor(target).astype(np.int64)
    hi = np.where(target == lo, lo, lo + 1)
    inside = (lo >= 0) & (hi <= W - 1)
    lo_c, hi_c = np.clip(lo, 0, W - 1), np.clip(hi, 0, W - 1)
    same = (np.take_along_axis(other.layer, lo_c, 1) == v.layer) & (np.take_along_axis(other.layer, hi_c, 1) == v.layer)
    nocc = inside & same & (v.layer >= 0)
    O = cam.origin(1 - view)
    for k, shape in enumerate(scene.shapes):
        if isinstance(shape, Plane) and not isinstance(shape, Cutout):
            continue  # a plane never hides itself
        box = v.boxes[k]
        if box is None:
            continue
        rows, cols = box
        yy, xx = np.nonzero(nocc[rows, cols] & (v.layer[rows, cols] == k + scene.first_id))
        if not yy.size:
            continue
        yy, xx = yy + rows.start, xx + cols.start
        P = _points(cam, view, v, yy, xx)
        D = ((P[0] - O[0]) / P[2], P[1] / P[2], np.ones_like(P[2]))
        t = shape.intersect(O, D)
        nocc[yy, xx] = t >= P[2] * np.float32(1 - _VISIBLE_RTOL)
    return nocc


def render(scene: Scene, reflections: bool = True) -> dict[str, np.ndarray]:
    """Render both views of ``scene``.

    Args:
        scene: what to render.
        reflections: ray-cast the water's reflections (shading "all" and a scene.water only).

    Returns:
        dict with ``left_clean``, ``right_clean`` ((H, W, 3) float32, the view-independent
        colours, clipped to [0, 1]), ``left_extra``, ``right_extra`` ((H, W, 3) float32:
        highlights and reflections to add in the final images; zero unless shading="all"),
        ``disp``, ``disp_right`` ((H, W) float32 pixels, f b / Z, 0 for the sky), ``nocc``,
        ``nocc_right`` ((H, W) bool), ``layer``, ``layer_right`` ((H, W) int16).
    """
    cam = scene.camera
    fb = float(cam.focal) * float(cam.baseline)
    views = [_cast(scene, view) for view in (0, 1)]
    out: dict[str, np.ndarray] = {}
    disps = []
    for v in views:
        with np.errstate(divide="ignore"):
            disps.append((np.float32(fb) / v.depth).astype(np.float32))
    gain = None
    for view, (v, name) in enumerate(zip(views, ("left", "right"))):
        image, extra, water = _shade_view(scene, view, v)
        if reflections and water is not None:
            yy, xx, rgb, fresnel = _reflect(scene, view, water)
            # Stored as the change the reflection makes: final = clean + extra.
            base = image[yy, xx]
            extra[yy, xx] += fresnel[:, None] * (rgb - base)
        if scene.exposure is not None:
            # One factor for both views (from the left one), so the clean pair stays consistent.
            if gain is None:
                gain = np.float32(np.clip(scene.exposure / max(float(image.mean()), 1e-3), 0.5, 4.0))
            image *= gain
            extra *= gain
        out[f"{name}_clean"] = np.clip(image, 0.0, 1.0, out=image)
        out[f"{name}_extra"] = extra
    out["disp"], out["disp_right"] = disps
    out["nocc"] = _non_occluded(scene, 0, views[0], views[1], disps[0])
    out["nocc_right"] = _non_occluded(scene, 1, views[1], views[0], disps[1])
    out["layer"], out["layer_right"] = views[0].layer, views[1].layer
    return out
