"""Geometry of v2: the rectified camera pair and the primitives rays are cast at.

Primitives are intersected analytically (spheres, boxes, capped cylinders, planes, cut-out
planes, skylines) or by marching (height fields); each maps its hit points to local normals
and surface coordinates, from which its material gives the colour.
"""

from __future__ import annotations

import copy
import functools
import itertools
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from .materials import Material
from .mipmaps import lookup

__all__ = [
    "Box",
    "Camera",
    "Cutout",
    "Cylinder",
    "HeightField",
    "Plane",
    "Shape",
    "Skyline",
    "Sphere",
    "Vec",
]

# Hits closer than this along a ray are ignored (scene units: the nearest surface is at Z = 1).
_T_MIN = 1e-4


# ------------------------------------------------------------------------------------- camera


@dataclass(frozen=True)
class Camera:
    """A rectified pinhole pair (see :mod:`ltnet.data.synthetic.scenes`): image size, focal length and
    principal point in pixels, baseline in scene units."""

    height: int
    width: int
    focal: float
    cx: float
    cy: float
    baseline: float

    def origin(self, view: int) -> tuple[float, float, float]:
        """Centre of the left (view 0) or right (view 1) camera."""
        return (0.0 if view == 0 else float(self.baseline), 0.0, 0.0)

    @functools.cached_property
    def gx(self) -> np.ndarray:
        return ((np.arange(self.width) - self.cx) / self.focal).astype(np.float32)

    @functools.cached_property
    def gy(self) -> np.ndarray:
        return ((np.arange(self.height) - self.cy) / self.focal).astype(np.float32)

    @property
    def full(self) -> tuple[slice, slice]:
        return slice(0, self.height), slice(0, self.width)

    def bbox(self, corners: np.ndarray | None, view: int) -> tuple[slice, slice] | None:
        """Rows and columns of the pixels whose rays can meet the convex hull of ``corners``
        (K, 3); the whole image for None or points near the camera plane, None if off-screen."""
        if corners is None:
            return self.full
        z = corners[:, 2]
        if (z <= 1e-3).any():
            return self.full
        x = self.focal * (corners[:, 0] - self.origin(view)[0]) / z + self.cx
        y = self.focal * corners[:, 1] / z + self.cy
        x0, x1 = max(int(np.floor(x.min())), 0), min(int(np.ceil(x.max())) + 1, self.width)
        y0, y1 = max(int(np.floor(y.min())), 0), min(int(np.ceil(y.max())) + 1, self.height)
        if x1 <= x0 or y1 <= y0:
            return None
        return slice(y0, y1), slice(x0, x1)


# ------------------------------------------------------------------------------------- shapes

Vec = tuple[Any, Any, Any]


class Shape:
    """A primitive: a local frame (``origin``; rows of ``axes`` = its x, y, z axes in camera
    coordinates), a local bounding box (``lo``, ``hi``; None: unbounded) and a material.

    ``intersect(O, D)`` takes ray origins and directions as 3-tuples of scalars or broadcastable
    float32 arrays and returns the nearest ray parameter t > 0 of a hit (inf: none), float32.
    ``surface(p)`` takes local hit points and returns local normals and surface coordinates.
    """

    two_sided = False
    caster = True

    def __init__(self, origin: Any, axes: Any, lo: Any, hi: Any, material: Material | None) -> None:
        self.material = material
        self.lo = None if lo is None else np.asarray(lo, np.float64)
        self.hi = None if hi is None else np.asarray(hi, np.float64)
        self._set_frame(np.asarray(origin, np.float64), np.asarray(axes, np.float64))

    def _set_frame(self, origin: np.ndarray, axes: np.ndarray) -> None:
        self.origin, self.axes = origin, axes
        # Python floats: numpy keeps the pixel arrays float32 when scaled by them.
        self._o = [float(v) for v in origin]
        self._R = [[float(v) for v in row] for row in axes]

    def corners(self) -> np.ndarray | None:
        if self.lo is None:
            return None
        local = np.array(list(itertools.product(*zip(self.lo, self.hi))))
        return self.origin + local @ self.axes

    def bounding_sphere(self) -> tuple[np.ndarray, float]:
        centre = self.origin + ((self.lo + self.hi) / 2) @ self.axes
        return centre, float(np.linalg.norm(self.hi - self.lo) / 2)

    def uv_extent(self) -> float:
        """Largest |surface coordinate| on the shape (inf: unbounded)."""
        return np.inf if self.lo is None else self.bounding_sphere()[1]

    def translate(self, delta: np.ndarray) -> None:
        self._set_frame(self.origin + delta, self.axes)

    def mirrored(self, normal: np.ndarray, offset: float) -> Shape:
        """The shape reflected in the plane normal . P = offset (for water reflections); its
        local coordinates, hence its texture, are those of the original point."""
        M = np.eye(3) - 2 * np.outer(normal, normal)
        twin = copy.copy(self)
        twin._set_frame(M @ self.origin + 2 * offset * np.asarray(normal), self.axes @ M)
        return twin

    def to_local(self, O: Vec, D: Vec | None = None) -> tuple[Vec, Vec | None]:
        R, o = self._R, self._o
        rel = (O[0] - o[0], O[1] - o[1], O[2] - o[2])
        Ol = tuple(R[i][0] * rel[0] + R[i][1] * rel[1] + R[i][2] * rel[2] for i in range(3))
        if D is None:
            return Ol, None
        Dl = tuple(R[i][0] * D[0] + R[i][1] * D[1] + R[i][2] * D[2] for i in range(3))
        return Ol, Dl

    def to_world(self, n: Vec) -> Vec:
        R = self._R
        return tuple(R[0][j] * n[0] + R[1][j] * n[1] + R[2][j] * n[2] for j in range(3))

    def intersect(self, O: Vec, D: Vec) -> np.ndarray:
        raise NotImplementedError

    def surface(self, p: Vec) -> tuple[Vec, tuple[np.ndarray, np.ndarray]]:
        raise NotImplementedError


def _hit(valid: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.where(valid & (t > _T_MIN), t, np.float32(np.inf)).astype(np.float32, copy=False)


class Plane(Shape):
    """The infinite plane z = 0 of its frame (normal = local z); surface coordinates = local x, y."""

    two_sided = True
    caster = False

    def __init__(self, origin: Any, axes: Any, material: Material) -> None:
        super().__init__(origin, axes, None, None, material)

    @property
    def normal(self) -> np.ndarray:
        return self.axes[2]

    @property
    def offset(self) -> float:
        """c of the plane normal . P = c."""
        return float(self.axes[2] @ self.origin)

    def _plane_t(self, O: Vec, D: Vec) -> tuple[np.ndarray, Vec, Vec]:
        Ol, Dl = self.to_local(O, D)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -Ol[2] / Dl[2]
        return np.asarray(t, np.float32), Ol, Dl

    def intersect(self, O, D):
        # Only the normal's components matter: t = (c - n . O) / (n . D).
        n = self._R[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.asarray(
                (self.offset - (n[0] * O[0] + n[1] * O[1] + n[2] * O[2])) / (n[0] * D[0] + n[1] * D[1] + n[2] * D[2]),
                np.float32,
            )
        return _hit(np.isfinite(t), t)

    def surface(self, p):
        zero = np.zeros_like(p[0])
        return (zero, zero, zero + 1), (p[0], p[1])


class Cutout(Plane):
    """A rectangle |x| < half_u, |y| < half_v of its plane, cut out by a binary mask
    ((m, m) uint8, 255 = solid, row 0 at y = -half_v)."""

    caster = True

    def __init__(self, origin, axes, half_u: float, half_v: float, mask: np.ndarray, material: Material) -> None:
        Shape.__init__(self, origin, axes, (-half_u, -half_v, -1e-3), (half_u, half_v, 1e-3), material)
        self.half_u, self.half_v = float(half_u), float(half_v)
        self.mask = mask

    def intersect(self, O, D):
        t, Ol, Dl = self._plane_t(O, D)
        with np.errstate(invalid="ignore"):
            u = Ol[0] + t * Dl[0]
            v = Ol[1] + t * Dl[1]
            inside = (np.abs(u) < self.half_u) & (np.abs(v) < self.half_v) & (t > _T_MIN)
        hit = np.zeros(np.broadcast_shapes(np.shape(u), np.shape(t)), bool)
        idx = np.nonzero(inside)
        if idx[0].size:
            m = self.mask.shape[0]
            mu = (np.broadcast_to(u, hit.shape)[idx] / self.half_u + 1) * (m / 2) - 0.5
            mv = (np.broadcast_to(v, hit.shape)[idx] / self.half_v + 1) * (m / 2) - 0.5
            hit[idx] = lookup(self.mask, mu, mv, cv2.BORDER_CONSTANT) > 127
        return _hit(hit, np.broadcast_to(t, hit.shape))


class Skyline(Plane):
    """The part of its plane below a height profile: local y <= interp(x; xs, heights)
    (hills, tree lines, buildings on the horizon)."""

    caster = False

    def __init__(self, origin, axes, xs: np.ndarray, heights: np.ndarray, material: Material) -> None:
        super().__init__(origin, axes, material)
        self.xs, self.heights = xs, heights

    def intersect(self, O, D):
        t, Ol, Dl = self._plane_t(O, D)
        with np.errstate(invalid="ignore"):
            u = np.asarray(Ol[0] + t * Dl[0])
            v = Ol[1] + t * Dl[1]
            below = v <= np.interp(np.nan_to_num(u), self.xs, self.heights)
        return _hit(below & np.isfinite(t), t)


class Sphere(Shape):
    """A sphere of ``radius`` about ``origin``, textured by triplanar projection in its frame
    (the three axis-aligned planar maps, weighted by the normal): no seam, no pole, and a
    projection only ever magnifies the texture, so the mip level from depth and slant holds."""

    def __init__(self, origin, axes, radius: float, material: Material) -> None:
        r = float(radius)
        super().__init__(origin, axes, (-r, -r, -r), (r, r, r), material)
        self.radius = r

    def intersect(self, O, D):
        o = self._o
        rel = (O[0] - o[0], O[1] - o[1], O[2] - o[2])
        a = D[0] * D[0] + D[1] * D[1] + D[2] * D[2]
        tc = -(rel[0] * D[0] + rel[1] * D[1] + rel[2] * D[2]) / a
        # Distance from the centre to the ray's closest point: no cancellation for thin spheres.
        px, py, pz = rel[0] + tc * D[0], rel[1] + tc * D[1], rel[2] + tc * D[2]
        h2 = self.radius**2 - (px * px + py * py + pz * pz)
        with np.errstate(invalid="ignore"):
            t = tc - np.sqrt(h2 / a)
        return _hit(h2 >= 0, np.asarray(t, np.float32))

    def surface(self, p):
        r = self.radius
        n = (p[0] / r, p[1] / r, p[2] / r)
        # A high power keeps the blend zones (2-3 texture samples) narrow.
        w = [(c * c) ** 4 for c in n]
        total = w[0] + w[1] + w[2]
        return n, [(w[0] / total, p[1], p[2]), (w[1] / total, p[0], p[2]), (w[2] / total, p[0], p[1])]


class Box(Shape):
    """A box |x| <= hx, |y| <= hy, |z| <= hz of its frame; each face maps the texture flat."""

    def __init__(self, origin, axes, half: Any, material: Material) -> None:
        h = np.asarray(half, np.float64)
        super().__init__(origin, axes, -h, h, material)
        self.half = [float(v) for v in h]

    def intersect(self, O, D):
        Ol, Dl = self.to_local(O, D)
        near, far = None, None
        with np.errstate(divide="ignore", invalid="ignore"):
            for i in range(3):
                inv = 1.0 / np.asarray(Dl[i], np.float32)
                t1 = (-self.half[i] - Ol[i]) * inv
                t2 = (self.half[i] - Ol[i]) * inv
                lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
                near = lo if near is None else np.maximum(near, lo)
                far = hi if far is None else np.minimum(far, hi)
            return _hit(near <= far, near)

    def surface(self, p):
        ratios = np.stack([np.abs(p[i]) / self.half[i] for i in range(3)])
        face = np.argmax(ratios, 0)
        n = tuple(np.where(face == i, np.sign(p[i]), 0).astype(np.float32) for i in range(3))
        u = np.where(face == 0, p[1], p[0])
        v = np.where(face == 2, p[1], p[2])
        return n, (u, v)


class Cylinder(Shape):
    """A capped cylinder of ``radius`` around its local z axis, |z| <= half_height."""

    def __init__(self, origin, axes, radius: float, half_height: float, material: Material) -> None:
        r, hz = float(radius), float(half_height)
        super().__init__(origin, axes, (-r, -r, -hz), (r, r, hz), material)
        self.radius, self.half_height = r, hz

    def uv_extent(self) -> float:
        return max(np.pi * self.radius, self.half_height)

    def intersect(self, O, D):
        (ox, oy, oz), (dx, dy, dz) = self.to_local(O, D)
        r, hz = self.radius, self.half_height
        with np.errstate(divide="ignore", invalid="ignore"):
            a = dx * dx + dy * dy
            tc = -(ox * dx + oy * dy) / a
            px, py = ox + tc * dx, oy + tc * dy
            h2 = r * r - (px * px + py * py)
            ts = np.asarray(tc - np.sqrt(h2 / a), np.float32)
            side = (h2 >= 0) & (np.abs(oz + ts * dz) <= hz) & (ts > _T_MIN)
            # The cap facing the ray.
            tcap = np.asarray((np.where(dz > 0, -hz, hz) - oz) / dz, np.float32)
            cx, cy = ox + tcap * dx, oy + tcap * dy
            cap = (cx * cx + cy * cy <= r * r) & (tcap > _T_MIN)
        t = np.where(side, ts, np.float32(np.inf))
        t = np.where(cap & (tcap < t), tcap, t)
        return t.astype(np.float32, copy=False)

    def surface(self, p):
        r, hz = self.radius, self.half_height
        rho = np.sqrt(p[0] ** 2 + p[1] ** 2)
        cap = (hz - np.abs(p[2])) < (r - rho)
        safe = np.maximum(rho, 1e-12)
        n = (np.where(cap, 0, p[0] / safe), np.where(cap, 0, p[1] / safe), np.where(cap, np.sign(p[2]), 0))
        u = np.where(cap, p[0], np.abs(np.arctan2(p[1], p[0])) * r)
        v = np.where(cap, p[1], p[2])
        return tuple(c.astype(np.float32) for c in n), (u, v)


class HeightField(Shape):
    """A mound: the solid 0 <= z <= h(x, y) over |x| < half_u, |y| < half_v, with
    h = (1 - (x/half_u)^2) (1 - (y/half_v)^2) (base + sum_k amp_k cos(kx_k x + ky_k y + phase_k)),
    zero on its border. Found by marching the ray through the bounding box and refining the first
    crossing (Illinois false position)."""

    _STEPS = 12
    _REFINE = 6

    def __init__(
        self,
        origin,
        axes,
        half_u: float,
        half_v: float,
        base: float,
        amps: Any,
        waves: Any,
        phases: Any,
        material: Material,
    ) -> None:
        self.half_u, self.half_v, self.base = float(half_u), float(half_v), float(base)
        self.amps = [float(a) for a in amps]
        self.waves = [(float(k[0]), float(k[1])) for k in waves]
        self.phases = [float(p) for p in phases]
        peak = self.base + sum(abs(a) for a in self.amps)
        super().__init__(origin, axes, (-half_u, -half_v, 0.0), (half_u, half_v, peak), material)

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        s = self.base
        for a, (kx, ky), ph in zip(self.amps, self.waves, self.phases):
            s = s + a * np.cos(kx * x + ky * y + ph)
        return (1 - (x / self.half_u) ** 2) * (1 - (y / self.half_v) ** 2) * s

    def intersect(self, O, D):
        (ox, oy, oz), (dx, dy, dz) = self.to_local(O, D)
        shape = np.broadcast_shapes(*(np.shape(c) for c in (ox, oy, oz, dx, dy, dz)))
        lo, hi = self.lo, self.hi
        near, far = None, None
        with np.errstate(divide="ignore", invalid="ignore"):
            for i, (o, d) in enumerate(((ox, dx), (oy, dy), (oz, dz))):
                inv = 1.0 / np.asarray(d, np.float32)
                t1, t2 = (float(lo[i]) - o) * inv, (float(hi[i]) - o) * inv
                a, b = np.minimum(t1, t2), np.maximum(t1, t2)
                near = a if near is None else np.maximum(near, a)
                far = b if far is None else np.minimum(far, b)
            near = np.broadcast_to(np.maximum(near, _T_MIN), shape)
            far = np.broadcast_to(far, shape)
            idx = np.nonzero(near <= far)
        out = np.full(shape, np.inf, np.float32)
        if not idx[0].size:
            return out
        comp = [np.broadcast_to(np.asarray(c, np.float32), shape)[idx] for c in (ox, oy, oz, dx, dy, dz)]
        ox, oy, oz, dx, dy, dz = comp
        t0, t1 = near[idx].astype(np.float32), far[idx].astype(np.float32)

        def gap(t):  # > 0 above the surface, <= 0 inside the solid
            return oz + t * dz - self.height(ox + t * dx, oy + t * dy)

        steps = t0 + (t1 - t0) * np.linspace(0, 1, self._STEPS + 1, dtype=np.float32)[:, None]
        g = gap(steps)
        inside = g <= 0
        first = np.argmax(inside, 0)
        found = inside.any(0)
        cols = np.arange(first.size)
        # Entered through a wall or the base: the hit is the box entry itself.
        at_entry = found & (first == 0)
        ta = steps[np.maximum(first - 1, 0), cols]
        tb = steps[first, cols]
        ga = g[np.maximum(first - 1, 0), cols]
        gb = g[first, cols]
        refine = found & ~at_entry
        for _ in range(self._REFINE):
            with np.errstate(divide="ignore", invalid="ignore"):
                tm = np.where(refine, tb - gb * (tb - ta) / (gb - ga), tb)
            tm = np.clip(tm, np.minimum(ta, tb), np.maximum(ta, tb))
            gm = gap(tm)
            below = gm <= 0
            # Illinois: halve the stale end's value so the bracket shrinks from both sides.
            ga = np.where(below, ga * 0.5, gm)
            ta = np.where(below, ta, tm)
            tb = np.where(below, tm, tb)
            gb = np.where(below, gm, gb * 0.5)
        t = np.where(at_entry, steps[0], tb)
        out[idx] = np.where(found, t, np.inf)
        return out

    def surface(self, p):
        x, y, z = p
        U, V = x / self.half_u, y / self.half_v
        s = self.base
        su, sv = 0.0, 0.0
        for a, (kx, ky), ph in zip(self.amps, self.waves, self.phases):
            arg = kx * x + ky * y + ph
            s = s + a * np.cos(arg)
            su = su - a * kx * np.sin(arg)
            sv = sv - a * ky * np.sin(arg)
        w = (1 - U**2) * (1 - V**2)
        hx = -2 * U / self.half_u * (1 - V**2) * s + w * su
        hy = -2 * V / self.half_v * (1 - U**2) * s + w * sv
        top = z > 1e-4 * (self.hi[2] - self.lo[2])
        norm = np.sqrt(hx * hx + hy * hy + 1)
        # The base (z = 0) faces down.
        n = (np.where(top, -hx / norm, 0), np.where(top, -hy / norm, 0), np.where(top, 1 / norm, -1))
        return tuple(c.astype(np.float32) for c in n), (x, y)
