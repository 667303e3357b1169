"""The three v2 layouts and their furniture, and :func:`build_scene`, which draws one.

``outdoor``: a ground plane of road, field or river to the horizon, sky, skylines at near-zero
disparity, upright objects, trees, poles and wires. ``indoor``: a room with floor, walls, ceiling,
a table with objects, posters. ``flying``: a slanted backdrop and floating objects, FlyingThings
style. Each also gets ``num_objects`` foreground objects, standing or floating.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..config import LAYOUTS, SyntheticConfig
from ..textures import FOLIAGE, NOISE, WATER
from .builder import SceneBuilder, frame_about, unit
from .geometry import Box, Cylinder, Plane, Skyline
from .materials import Material, RiverMaterial, RoadMaterial
from .mipmaps import Texture
from .objects import floating, inverse_depth, object_kind, push_back, standing, tree
from .scene import Scene, Sky

__all__ = ["build_scene", "flying", "indoor", "outdoor"]


def outdoor(builder: SceneBuilder) -> Scene:
    """Ground (road, field or river), skylines, poles and wires, objects standing or floating, trees, sky."""
    rng, cfg, H = builder.rng, builder.cfg, builder.H
    up, forward, right = builder.pose((0.2, 0.55), 3.0)
    down = -up
    g = rng.uniform(*cfg.ground_disp)
    h = builder.offset_for(down, g)
    # Ground coordinates: u across, v along a road / river turned a little from straight ahead.
    heading = frame_about(up, forward, rng.uniform(-0.35, 0.35))[0]
    ground_kind = str(rng.choice(["road", "field", "water"], p=[0.35, 0.3, 0.35]))
    z_near = 1 / g
    # Grass, earth, gravel: photographs or foliage, in muted colours.
    field = builder.material(z_near, kinds=[FOLIAGE], background=True, macro=True, specular=False)
    field.saturation = rng.uniform(0.3, 1.0)
    if ground_kind == "road":
        road = builder.material(z_near, kinds=[NOISE], natural=rng.random() < 0.4, background=True, macro=True)
        road.tint = np.full(3, rng.uniform(0.35, 0.8), np.float32) * rng.uniform(0.95, 1.05, 3).astype(np.float32)
        road.saturation = rng.uniform(0.0, 0.3)
        lanes = int(rng.integers(1, 4))
        half = h * rng.uniform(1.2, 2.2) * lanes
        material: Material = RoadMaterial(
            road,
            field,
            rng.uniform(-0.5, 0.5) * half,
            half,
            lanes,
            h * rng.uniform(0.05, 0.1),
            (h * rng.uniform(4, 8), h * rng.uniform(1.5, 3)),
            rng.uniform(0.8, 0.95, 3) * [1, 1, rng.uniform(0.5, 1)],
        )
    elif ground_kind == "water":
        water = builder.material(z_near, kinds=[WATER], natural=False, background=True)
        water.specular, water.shininess = rng.uniform(0.3, 0.9), rng.uniform(60, 400)
        width = h * rng.uniform(4, 40)
        material = RiverMaterial(
            water,
            field,
            rng.uniform(-0.3, 0.3) * width,
            width,
            (width * rng.uniform(0, 0.5), 2 * np.pi / (h * rng.uniform(20, 200)), rng.uniform(0, 2 * np.pi)),
        )
    else:
        material = field
    ground = Plane(down * h, _ground_axes(up, heading), material)
    builder.shapes.append(ground)
    receivers = [0]
    # Skylines: hills, tree lines, buildings at near-zero disparity.
    q_far = rng.uniform(0.004, 0.04)
    for layer in range(int(rng.integers(0, 3))):
        q = q_far * (1 + 1.5 * layer) * rng.uniform(0.8, 1.2)
        z = 1 / q
        base = down * h + forward * ((z - float(down[2] * h)) / forward[2])
        top_px = H * rng.uniform(0.03, 0.3)
        xs, heights = _profile(rng, z * builder.W / builder.f * 3, top_px * z / builder.f)
        axes = frame_about(up, forward, np.pi / 2 + rng.uniform(-0.3, 0.3))
        sky_axes = np.array([axes[0], up, np.cross(axes[0], up)])
        builder.shapes.append(
            Skyline(
                base,
                sky_axes,
                xs,
                heights,
                builder.material(z, kinds=[FOLIAGE, NOISE], background=True, specular=False),
            )
        )
    q_lo = q_far * 1.5
    # Poles and wires.
    if cfg.poles and rng.random() < 0.6:
        poles(builder, up, down, h, forward, heading, q_lo)
    count = int(rng.integers(cfg.num_objects[0], cfg.num_objects[1] + 1))
    for i in range(count):
        if rng.random() < 0.35:
            builder.shapes.append(floating(builder, q_lo, near=i == 0 and rng.random() < 0.7))
            continue
        q = rng.uniform(0.85, 1.0) if i == 0 and rng.random() < 0.7 else inverse_depth(builder, q_lo)
        z = 1 / q
        x = rng.uniform(-0.1 * builder.W, 1.05 * builder.W + q * builder.d_top)
        point = builder.ground_point(down, h, x, z)
        # At most most of the image tall: a near object must not hide the whole scene.
        size = min(h * np.exp(rng.uniform(np.log(0.15), np.log(3.0))), rng.uniform(0.3, 0.9) * H * z / builder.f)
        kind = object_kind(builder)
        if (
            kind in ("sphere", "cylinder")
            and "sphere" in cfg.objects
            and "cylinder" in cfg.objects
            and rng.random() < 0.3
        ):
            tree(builder, point, up, size * 2, forward)
            continue
        width = size * rng.uniform(0.3, 1.2)
        builder.shapes.append(push_back(standing(builder, kind, point, up, size, width, forward), forward))
    # The sky: uniform, a gradient or clouds.
    style = rng.choice(3, p=[0.25, 0.35, 0.4])
    horizon_rgb = rng.uniform([0.6, 0.65, 0.7], [0.95, 0.95, 1.0])
    zenith = horizon_rgb if style == 0 else rng.uniform([0.15, 0.3, 0.55], [0.55, 0.7, 0.95])
    if rng.random() < 0.15:  # overcast or dusk
        zenith = horizon_rgb * rng.uniform(0.6, 1.0, 3)
    sky = Sky(
        up,
        right,
        forward,
        horizon_rgb,
        zenith,
        rng.uniform(0.3, 0.7) if style == 2 else 0.0,
        np.full(3, rng.uniform(0.8, 1.0)) * rng.uniform(0.95, 1.0, 3),
        rng.uniform(4.0, 16.0),
        builder.f,
        tuple(rng.uniform(0, 1000, 2)),
    )
    light = builder.light(up, right, forward, (15, 75))
    ripple = (
        rng.uniform(1, 6) / h,
        rng.uniform(4, 16) / h,
        rng.uniform(0, 2 * np.pi),
        rng.uniform(0.0, 0.006),
        rng.uniform(0.003, 0.02),
    )
    return builder.scene(
        sky=sky,
        light=light,
        receivers=tuple(receivers),
        water=0 if ground_kind == "water" else None,
        reflectivity=rng.uniform(0.6, 1.0),
        ripple=ripple,
    )


def poles(builder: SceneBuilder, up, down, h, forward, heading, q_lo) -> None:
    """A row of poles along the road / bank, wires between their tops."""
    rng = builder.rng
    n = int(rng.integers(2, 7))
    side = rng.choice([-1, 1]) * h * rng.uniform(1.5, 8)
    across = _ground_axes(up, heading)[0]
    start = rng.uniform(1.5, 6) * h
    step = h * rng.uniform(4, 15)
    height = h * rng.uniform(2, 5)
    tops = []
    material = builder.material(start, kinds=[NOISE], natural=False)
    base0 = down * h  # the ground point below the camera
    for i in range(n):
        foot = base0 + across * side + heading * (start + i * step)
        if foot[2] < 1.05:
            continue
        r = max(h * rng.uniform(0.02, 0.05), 0.8 * foot[2] / builder.f)
        pole = Cylinder(foot + up * height / 2, frame_about(up, heading, 0.0), r, height / 2, material)
        builder.shapes.append(push_back(pole, heading))
        tops.append(pole.origin + up * height * 0.45)
    wire = builder.material(start, kinds=[NOISE], natural=False, specular=False)
    wire.tint = np.full(3, rng.uniform(0.1, 0.4), np.float32)
    for wires in range(int(rng.integers(1, 4))):
        drop = up * height * 0.08 * wires
        for a, b in zip(tops[:-1], tops[1:]):
            a, b = a - drop, b - drop
            sag = h * rng.uniform(0.05, 0.3)
            pts = [a + (b - a) * s - up * sag * 4 * s * (1 - s) for s in np.linspace(0, 1, 4)]
            for p, q in zip(pts[:-1], pts[1:]):
                segment(builder, p, q, wire)


def segment(builder: SceneBuilder, a: np.ndarray, b: np.ndarray, material: Material) -> None:
    """A thin cylinder from a to b, at least about one pixel wide."""
    axis = b - a
    length = np.linalg.norm(axis)
    z = unit(axis)
    x = unit(np.cross(z, [0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.cross(z, [1.0, 0.0, 0.0]))
    r = 0.6 * max(a[2], b[2]) / builder.f
    if min(a[2], b[2]) - r < 1.001:
        return
    wire = Cylinder((a + b) / 2, np.array([x, np.cross(z, x), z]), r, length / 2, material)
    wire.caster = False  # a wire's shadow is a line few pixels would show, at a cost per receiver
    builder.shapes.append(wire)


def indoor(builder: SceneBuilder) -> Scene:
    """A room (floor, ceiling, three walls), a table with objects, posters, objects standing or floating."""
    rng, cfg = builder.rng, builder.cfg
    up, forward, right = builder.pose((0.35, 0.65), 2.0)
    hfov = np.arctan(builder.W / 2 / builder.f)
    yaw = rng.uniform(-1, 1) * min(np.deg2rad(35), np.deg2rad(85) - hfov)
    room = frame_about(up, forward, yaw)  # rows: across, along, up
    across, along = room[1] * -1, room[0]
    # Room in units of the camera's height above the floor, then scaled to the near limit.
    dims = {
        "floor": (-up, 1.0),
        "ceiling": (up, rng.uniform(0.3, 1.5)),
        "left": (-across, rng.uniform(0.8, 4.0)),
        "right": (across, rng.uniform(0.8, 4.0)),
        "back": (along, rng.uniform(2.5, 10.0)),
    }
    g = rng.uniform(*cfg.ground_disp)
    scale = 0.0
    for normal, c in dims.values():
        for O, D in builder.corner_rays():
            nd = float(normal @ D)
            if nd > 0:
                scale = max(scale, (nd / g + float(normal @ O)) / c)
    receivers = []
    for name, (normal, c) in dims.items():
        z_ref = 1 / g
        natural = None if name in ("back", "left", "right") else (rng.random() < 0.4)
        material = builder.material(
            z_ref, natural=natural, background=True, macro=name == "floor", specular=name == "floor"
        )
        receivers.append(len(builder.shapes))
        builder.shapes.append(builder.plane(normal, c * scale, along if name in ("floor", "ceiling") else up, material))
    hc = scale  # camera height above the floor
    back = dims["back"][1] * scale
    floor_point = lambda x, z: builder.ground_point(-up, hc, x, z)  # noqa: E731
    q_lo = 1 / back
    count = int(rng.integers(cfg.num_objects[0], cfg.num_objects[1] + 1))
    placed = 0
    if rng.random() < 0.75:
        placed = table(builder, up, along, across, hc, q_lo, count)
    # Posters on the back wall.
    back_plane = builder.shapes[receivers[4]]
    for _ in range(int(rng.integers(0, 4))):
        x, y = rng.uniform(0.1, 0.9) * builder.W, rng.uniform(0.05, 0.6) * builder.H
        d = np.array([(x - builder.cx) / builder.f, (y - builder.cy) / builder.f, 1.0])
        t = back_plane.offset / float(back_plane.normal @ d)
        if not np.isfinite(t) or t <= 1:
            continue
        size = t / builder.f * builder.H * rng.uniform(0.1, 0.3)
        axes = np.array([back_plane.axes[0], back_plane.axes[1], back_plane.normal])
        half = (size * rng.uniform(0.6, 1.4), size, size * 0.02)
        builder.shapes.append(
            Box(
                d * t - back_plane.normal * size * 0.02,
                axes,
                half,
                builder.material(t, natural=True if builder.natural else None, specular=True),
            )
        )
    for i in range(placed, count):
        if rng.random() < 0.5:
            builder.shapes.append(floating(builder, q_lo, near=i == placed and rng.random() < 0.6))
            continue
        q = inverse_depth(builder, q_lo)
        point = floor_point(rng.uniform(-0.1, 1.1) * builder.W, 1 / q)
        size = min(
            hc * np.exp(rng.uniform(np.log(0.1), np.log(1.2))), rng.uniform(0.3, 0.9) * builder.H / q / builder.f
        )
        kind = object_kind(builder)
        builder.shapes.append(
            push_back(standing(builder, kind, point, up, size, size * rng.uniform(0.3, 1.5), along), along)
        )
    light = builder.light(up, right, forward, (30, 85))
    return builder.scene(light=light, receivers=tuple(receivers))


def table(builder: SceneBuilder, up, along, across, hc, q_lo, count) -> int:
    """A table (top and four legs) with objects on it; returns how many objects it holds."""
    rng = builder.rng
    z = 1 / inverse_depth(builder, max(q_lo, 0.15))
    centre_floor = builder.ground_point(-up, hc, rng.uniform(0.25, 0.75) * builder.W, z)
    top_h = hc * rng.uniform(0.45, 0.8)
    half = np.array([hc * rng.uniform(0.3, 0.8), hc * rng.uniform(0.25, 0.6), hc * 0.02])
    axes = frame_about(up, along, rng.uniform(-0.5, 0.5))
    material = builder.material(z)
    parts = [Box(centre_floor + up * top_h, axes, half, material)]
    leg = hc * 0.025
    for sx in (-1, 1):
        for sy in (-1, 1):
            foot = centre_floor + axes[0] * sx * (half[0] - 2 * leg) + axes[1] * sy * (half[1] - 2 * leg)
            parts.append(Box(foot + up * top_h / 2, axes, (leg, leg, top_h / 2), material))
    n = min(count, int(rng.integers(2, 7)))
    top_point = centre_floor + up * (top_h + half[2])
    for _ in range(n):
        point = top_point + axes[0] * rng.uniform(-0.8, 0.8) * half[0] + axes[1] * rng.uniform(-0.8, 0.8) * half[1]
        size = hc * np.exp(rng.uniform(np.log(0.05), np.log(0.35)))
        parts.append(standing(builder, object_kind(builder), point, up, size, size * rng.uniform(0.4, 1.2), along))
    z_min = min(p.corners()[:, 2].min() for p in parts)
    if z_min < 1.001:
        delta = along * (1.001 - z_min) / along[2]
        for p in parts:
            p.translate(delta)
    builder.shapes.extend(parts)
    return n


def flying(builder: SceneBuilder) -> Scene:
    """A slanted backdrop and floating objects."""
    rng, cfg = builder.rng, builder.cfg
    tilt = rng.uniform(-0.45, 0.45, 2)
    q_bg = rng.uniform(0.01, 0.35)
    for _ in range(8):
        normal = unit([tilt[0], tilt[1], 1.0])
        if all(float(normal @ D) > 0.05 for _, D in builder.corner_rays()):
            break
        tilt = tilt / 2
    c = builder.offset_for(normal, q_bg)
    builder.shapes.append(
        builder.plane(
            normal,
            c,
            np.array([0.0, -1.0, 0.0]),
            builder.material(1 / q_bg, background=True, macro=rng.random() < 0.5),
        )
    )
    count = int(rng.integers(cfg.num_objects[0], cfg.num_objects[1] + 1))
    for i in range(count):
        builder.shapes.append(floating(builder, q_bg * 1.05, near=i == 0 and rng.random() < 0.7))
    light = unit([rng.uniform(-1, 1), rng.uniform(-1, 0.3), -rng.uniform(0.3, 1.0)])
    return builder.scene(light=light, receivers=(0,))


def _ground_axes(up: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Frame of a ground plane: x across, y = ``heading`` (along), z = down (its normal)."""
    along = unit(heading - (heading @ up) * up)
    down = -up
    return np.array([np.cross(along, down), along, down])


def _noise_1d(rng: np.random.Generator, n: int) -> np.ndarray:
    """Fractal noise in [0, 1] at n points: octaves of linearly interpolated random values."""
    total = np.zeros(n)
    x = np.linspace(0, 1, n)
    persistence = rng.uniform(0.4, 0.75)
    for octave in range(int(rng.integers(3, 7))):
        knots = 4 * 2**octave + 1
        total += persistence**octave * np.interp(x, np.linspace(0, 1, knots), rng.random(knots))
    return (total - total.min()) / max(np.ptp(total), 1e-9)


def _profile(rng: np.random.Generator, extent: float, height: float) -> tuple[np.ndarray, np.ndarray]:
    """A skyline: heights (>= 0) at positions over [-extent, extent]: rolling hills, a tree
    line (bumpy) or buildings (steps)."""
    n = 512
    xs = np.linspace(-extent, extent, n)
    style = rng.choice(3)
    if style == 0:
        heights = height * (0.2 + 0.8 * _noise_1d(rng, n))
    elif style == 1:
        heights = height * (0.4 + 0.3 * _noise_1d(rng, n) + 0.3 * rng.random(n) ** 2)
    else:
        edges = np.sort(rng.uniform(-extent, extent, int(rng.integers(8, 40))))
        levels = height * rng.uniform(0.1, 1.0, edges.size + 1)
        heights = levels[np.searchsorted(edges, xs)]
        # Duplicate each edge so interp makes vertical walls.
        xs = np.concatenate([xs, edges - 1e-6 * extent, edges + 1e-6 * extent])
        heights = np.concatenate([heights, levels[:-1], levels[1:]])
        order = np.argsort(xs, kind="stable")
        xs, heights = xs[order], heights[order]
    return xs.astype(np.float64), heights.astype(np.float64)


# The layout functions by their names in LAYOUTS.
_LAYOUTS = {"outdoor": outdoor, "indoor": indoor, "flying": flying}


def build_scene(config: SyntheticConfig, rng: np.random.Generator, natural: Sequence[Texture] = ()) -> Scene:
    """Draw one scene of the configured layouts from ``rng``."""
    builder = SceneBuilder(config, rng, natural)
    weights = np.asarray(config.layout_weights, np.float64)
    if config.layout != "mixed":
        layout = config.layout
    else:
        layout = LAYOUTS[int(rng.choice(len(LAYOUTS), p=weights / weights.sum()))]
    return _LAYOUTS[layout](builder)
