"""Outdoor lidar tiles: terrain, buildings, trees, cars, poles, fences and bushes.

A 60-100 m square tile of gently rolling terrain (one ground instance) crossed by a road, with 1-6
buildings (walls and flat or gabled roof = one instance), trees (trunk and a crown of 1-4 foliage
volumes = one instance, conifers as stacked blobs), cars parked along the road, street poles,
fences (posts and see-through mesh) and bushes and hedges. Foliage and fence mesh are volumes that
rays stop in at random depths, as lidar beams do. It is scanned by one of:

- ``mobile``: a car-mounted profiler driving along the road, one 360 degree scan line every few cm;
- ``terrestrial``: 2-4 tripod scans from the roadside;
- ``airborne``: parallel flight lines 300-1200 m up, +/-20 degree swaths, first returns only.
"""

from __future__ import annotations

import numpy as np

from lrgseg.cloud import PointCloud

from . import scanner
from .semantics import BUILDING, CAR, FENCE, GROUND, LOW_VEGETATION, POLE, TREE
from .shapes import (
    Prim,
    Scene,
    Terrain,
    box,
    cylinder,
    foliage,
    footprint,
    mul,
    overlaps,
    palette,
    random_color,
    rot_x,
    rot_z,
    unit,
)

SENSORS = ("mobile", "terrestrial", "airborne")


class _Tile:
    """Tile geometry: terrain, road line and the footprints placed so far."""

    def __init__(self, rng: np.random.Generator, size: float):
        self.S = size
        n = int(rng.integers(2, 7))
        self.terrain = Terrain(
            slope=rng.normal(0, 0.04, 2),
            offset=float(rng.uniform(-2, 2)),
            amp=rng.uniform(-3, 5, n),
            mean=rng.uniform(-0.2 * size, 1.2 * size, (n, 2)),
            sigma=rng.uniform(10, 40, n),
        )
        g = np.linspace(0, size, 9)
        self.terrain.ref = float(self.terrain.height(np.stack(np.meshgrid(g, g), -1).reshape(-1, 2))[0].mean())
        ang = rng.uniform(0, np.pi)
        self.road_dir = np.array([np.cos(ang), np.sin(ang)])
        self.road_n = np.array([-self.road_dir[1], self.road_dir[0]])
        self.road_c = np.full(2, size / 2) + self.road_n * rng.uniform(-0.2, 0.2) * size
        self.road_w = rng.uniform(6, 11)
        self.polys: list[np.ndarray] = []

    def h(self, xy) -> np.ndarray:
        return self.terrain.height(np.atleast_2d(np.asarray(xy, float)))[0]

    def road_dist(self, xy: np.ndarray) -> np.ndarray:
        """Signed distance of points (n, 2) from the road centre line."""
        return mul(np.atleast_2d(xy) - self.road_c, self.road_n)

    def free(self, poly: np.ndarray, road_margin: float | None = 1.0, margin: float = 0.5) -> bool:
        """Inside the tile, off the road (unless ``road_margin`` is None) and clear of what is placed."""
        if (poly.min(axis=0) < 0).any() or (poly.max(axis=0) > self.S).any():
            return False
        if road_margin is not None:
            d = self.road_dist(poly)
            if not (d.min() > self.road_w / 2 + road_margin or d.max() < -self.road_w / 2 - road_margin):
                return False
        return not any(overlaps(poly, p, margin) for p in self.polys)

    def spot(self, rng, half: np.ndarray, yaw: float, **kw) -> np.ndarray | None:
        for _ in range(30):
            xy = rng.uniform(0, self.S, 2)
            poly = footprint(xy, half, yaw)
            if self.free(poly, **kw):
                self.polys.append(poly)
                return xy
        return None


def _buildings(scene: Scene, tile: _Tile, rng: np.random.Generator) -> None:
    for _ in range(int(rng.integers(1, 7))):
        length, width, height = rng.uniform(8, 25), rng.uniform(7, 16), rng.uniform(3.5, 15)
        yaw = float(np.arctan2(tile.road_dir[1], tile.road_dir[0]) + rng.choice([0, np.pi / 2]) + rng.normal(0, 0.1))
        xy = tile.spot(rng, np.array([length / 2, width / 2]), yaw, road_margin=3.0, margin=2.0)
        if xy is None:
            continue
        hs = tile.h(footprint(xy, np.array([length / 2, width / 2]), yaw))
        z0, top = hs.min() - 0.5, hs.max() + height
        wall = random_color(rng, sat=(0.05, 0.4), val=(0.45, 0.9), hue=rng.uniform(0.0, 0.15))
        roof = random_color(rng, sat=(0.1, 0.6), val=(0.15, 0.6), hue=rng.choice([0.0, 0.03, 0.6]))
        bld = scene.add(
            BUILDING,
            palette(rng, wall, 4, 0.03),
            rng,
            texture=rng.uniform(0.3, 1.5),
            mix=0.5,
            reflectance=rng.uniform(0.3, 0.7),
            smooth=True,
        )
        bld.prims.append(box([*xy, (z0 + top) / 2], [length / 2, width / 2, (top - z0) / 2], yaw))
        roof_pal = palette(rng, roof, 3, 0.03)
        ov = rng.uniform(0.0, 0.6)
        if rng.random() < 0.5:  # flat roof slab with a small overhang
            p = box([*xy, top + 0.15], [length / 2 + ov, width / 2 + ov, 0.15], yaw)
            p.palette = roof_pal
            bld.prims.append(p)
        else:  # gabled: two slabs meeting at a ridge along the building's length
            pitch = rng.uniform(np.radians(20), np.radians(40))
            run = width / 2 + ov
            for side in (-1, 1):
                lc = np.array([0.0, side * run / 2])
                c = np.array([*(xy + rot_z(yaw)[:2, :2] @ lc), top + (width / 2 - run / 2) * np.tan(pitch) + 0.1])
                p = Prim(
                    "box",
                    c,
                    rot_z(yaw) @ rot_x(side * pitch),
                    np.array([length / 2 + ov, run / 2 / np.cos(pitch), 0.1]),
                )
                p.palette = roof_pal
                bld.prims.append(p)


def _tree(scene: Scene, tile: _Tile, rng: np.random.Generator, xy: np.ndarray) -> None:
    g = float(tile.h(xy)[0])
    conifer = rng.random() < 0.35
    trunk_h = rng.uniform(1.5, 4.5)
    r_crown = rng.uniform(1.5, 4.5) * (0.6 if conifer else 1.0)
    crown = palette(rng, random_color(rng, sat=(0.3, 0.8), val=(0.15, 0.5), hue=rng.uniform(0.2, 0.4)), 5, 0.05)
    tree = scene.add(
        TREE, crown, rng, texture=rng.uniform(0.3, 1.0), mix=0.2, reflectance=rng.uniform(0.3, 0.6), smooth=True
    )
    dens = rng.uniform(0.5, 2.5)
    if conifer:
        zc, rr = g + trunk_h, r_crown
        for _ in range(int(rng.integers(3, 5))):
            tree.prims.append(foliage([*(xy + rng.normal(0, 0.1, 2)), zc + rr], [rr, rr, rr * 1.3], dens))
            zc, rr = zc + rr * 1.2, rr * 0.7
        top = zc
    else:  # a crown envelope filled with 4-10 smaller, overlapping clumps of leaves
        zc = g + trunk_h + r_crown * 0.8
        env = r_crown * np.array([1.0, 1.0, rng.uniform(0.6, 1.0)])
        for _ in range(int(rng.integers(4, 11))):
            u = rng.normal(size=3)
            off = u / np.linalg.norm(u) * rng.random() ** (1 / 3) * env * 0.7
            rad = r_crown * rng.uniform(0.3, 0.6, 3) * [1, 1, rng.uniform(0.6, 1.0)]
            tree.prims.append(foliage([*(xy + off[:2]), zc + off[2]], rad, dens, rng.uniform(0, np.pi)))
        top = zc + env[2] * 0.7
    r = rng.uniform(0.1, 0.35)
    trunk = cylinder([*xy, (g - 0.3 + top) / 2], r, (top - g + 0.3) / 2)
    trunk.palette = palette(rng, random_color(rng, sat=(0.2, 0.5), val=(0.15, 0.4), hue=0.07), 3, 0.03)
    tree.prims.append(trunk)


def _vegetation(scene: Scene, tile: _Tile, rng: np.random.Generator) -> None:
    """Trees along the road and scattered, bushes and hedges."""
    for _ in range(int(rng.integers(4, 30))):
        if rng.random() < 0.5:  # roadside row
            s = rng.uniform(-tile.S, tile.S) * 0.7
            xy = (
                tile.road_c
                + tile.road_dir * s
                + tile.road_n * rng.choice([-1, 1]) * (tile.road_w / 2 + rng.uniform(1.5, 4))
            )
            poly = footprint(xy, np.array([1.0, 1.0]), 0)
            if not tile.free(poly, road_margin=0.5, margin=1.0):
                continue
            tile.polys.append(poly)
        else:
            xy = tile.spot(rng, np.array([1.0, 1.0]), 0.0, margin=2.0)
            if xy is None:
                continue
        _tree(scene, tile, rng, xy)
    for _ in range(int(rng.integers(0, 12))):
        green = random_color(rng, sat=(0.3, 0.8), val=(0.15, 0.55), hue=rng.uniform(0.18, 0.4))
        if rng.random() < 0.3:  # hedge
            half = np.array([rng.uniform(1.5, 8), rng.uniform(0.3, 0.6)])
            yaw = rng.uniform(0, np.pi)
            xy = tile.spot(rng, half, yaw)
            if xy is None:
                continue
            hh = rng.uniform(0.4, 1.0)
            veg = scene.add(
                LOW_VEGETATION, palette(rng, green, 4, 0.05), rng, texture=0.3, reflectance=0.4, smooth=True
            )
            g = tile.h(footprint(xy, half, yaw))
            veg.prims.append(
                foliage([*xy, g.mean() + hh - 0.2], [*half, hh + 0.2], rng.uniform(3, 8), yaw, shape="box")
            )
        else:
            rad = rng.uniform(0.4, 1.5)
            xy = tile.spot(rng, np.array([rad, rad]), 0.0)
            if xy is None:
                continue
            veg = scene.add(
                LOW_VEGETATION, palette(rng, green, 4, 0.05), rng, texture=0.3, reflectance=0.4, smooth=True
            )
            g = float(tile.h(xy)[0])
            for _ in range(int(rng.integers(1, 4))):
                rr = rad * rng.uniform(0.6, 1.0, 3) * [1, 1, 0.7]
                veg.prims.append(foliage([*(xy + rng.normal(0, rad * 0.3, 2)), g + rr[2] * 0.7], rr, rng.uniform(3, 8)))


def _street(scene: Scene, tile: _Tile, rng: np.random.Generator) -> None:
    """Cars parked along the road edges, street poles and fences."""
    road_yaw = float(np.arctan2(tile.road_dir[1], tile.road_dir[0]))
    for _ in range(int(rng.integers(0, 12))):
        length, width = rng.uniform(3.8, 4.9), rng.uniform(1.7, 1.95)
        side = rng.choice([-1, 1])
        xy = (
            tile.road_c
            + tile.road_dir * rng.uniform(-0.7, 0.7) * tile.S
            + tile.road_n * side * (tile.road_w / 2 - width / 2 - 0.3)
        )
        yaw = road_yaw + rng.normal(0, 0.03) + rng.choice([0, np.pi])
        poly = footprint(xy, np.array([length / 2, width / 2]), yaw)
        if not tile.free(poly, road_margin=None, margin=0.3):
            continue
        tile.polys.append(poly)
        g = float(tile.h(xy)[0])
        paint = random_color(rng, sat=(0.0, 0.9), val=(0.1, 0.95))
        car = scene.add(CAR, palette(rng, paint, 2, 0.02), rng, texture=0.5, mix=0.8, reflectance=rng.uniform(0.2, 0.8))
        hb = rng.uniform(0.55, 0.8)
        car.prims.append(box([*xy, g + 0.3 + hb / 2], [length / 2, width / 2, hb / 2], yaw))
        cab = box(
            [*(xy - rot_z(yaw)[:2, 0] * length * 0.08), g + 0.3 + hb + 0.27],
            [length * 0.27, width / 2 * 0.9, 0.27],
            yaw,
        )
        cab.palette = palette(rng, random_color(rng, sat=(0, 0.3), val=(0.05, 0.25)), 2, 0.02)
        car.prims.append(cab)
        for sx in (-1, 1):
            for sy in (-1, 1):
                wxy = xy + rot_z(yaw)[:2, :2] @ np.array([sx * length * 0.32, sy * (width / 2 - 0.12)])
                wheel = cylinder([*wxy, g + 0.33], 0.33, 0.11, rot=rot_z(yaw) @ rot_x(np.pi / 2))
                wheel.palette = np.array([[0.08, 0.08, 0.08]])
                car.prims.append(wheel)
    spacing = rng.uniform(15, 35)
    side = rng.choice([-1, 1])
    for s in np.arange(-tile.S, tile.S, spacing) + rng.uniform(0, spacing):
        xy = tile.road_c + tile.road_dir * s + tile.road_n * side * (tile.road_w / 2 + 0.7)
        poly = footprint(xy, np.array([0.3, 0.3]), 0)
        if not tile.free(poly, road_margin=None, margin=0.3):
            continue
        tile.polys.append(poly)
        g = float(tile.h(xy)[0])
        ph = rng.uniform(5, 10)
        pole = scene.add(
            POLE, palette(rng, random_color(rng, sat=(0, 0.2), val=(0.3, 0.8)), 2, 0.02), rng, reflectance=0.6
        )
        pole.prims.append(cylinder([*xy, g + ph / 2 - 0.2], rng.uniform(0.07, 0.15), ph / 2 + 0.2))
        arm = rng.uniform(1.0, 2.5)
        pole.prims.append(box([*(xy - tile.road_n * side * arm / 2), g + ph - 0.1], [0.08, arm / 2, 0.06], road_yaw))
    for _ in range(int(rng.integers(0, 4))):
        length, yaw = rng.uniform(8, 30), rng.uniform(0, np.pi)
        xy = tile.spot(rng, np.array([length / 2, 0.1]), yaw, margin=0.5)
        if xy is None:
            continue
        u = rot_z(yaw)[:2, 0]
        hf = rng.uniform(1.0, 2.0)
        fence = scene.add(
            FENCE, palette(rng, random_color(rng, sat=(0, 0.4), val=(0.2, 0.7)), 2, 0.02), rng, reflectance=0.5
        )
        ends = tile.h(np.array([xy - u * length / 2, xy + u * length / 2]))
        g = float(ends.mean())
        fence.prims.append(
            foliage(
                [*xy, g + hf / 2],
                [length / 2, 0.03, hf / 2 + abs(ends[1] - ends[0]) / 2],
                rng.uniform(2, 12),
                yaw,
                "box",
            )
        )
        for s in np.arange(-length / 2, length / 2 + 0.01, rng.uniform(2.0, 3.5)):
            pxy = xy + u * s
            gp = float(tile.h(pxy)[0])
            fence.prims.append(cylinder([*pxy, gp + hf / 2 - 0.2], 0.04, hf / 2 + 0.2))


def _rays(sensor: str, tile: _Tile, rng: np.random.Generator, n_points: float):
    """([(origin(s), dirs) per scan], noise sigma at 0 m, sigma per metre, max range) for a sensor.

    Mobile and airborne rays have one origin each; a terrestrial scan has one origin for all its rays.
    """
    S = tile.S
    if sensor == "airborne":
        alt = rng.uniform(300, 1200)
        spacing = 1 / np.sqrt(n_points / (S * S))
        g = np.arange(-2, S + 2, spacing)
        iy, ix = np.divmod(np.arange(len(g) ** 2), len(g))
        order = np.lexsort((ix % 8, iy % 8, ix // 8, iy // 8))  # 8x8 tiles keep ray chunks compact
        tgt = np.column_stack([g[ix[order]], g[iy[order]]]) + rng.uniform(-0.5, 0.5, (len(order), 2)) * spacing
        swath = alt * np.tan(np.radians(20))
        line_y = np.arange(-rng.uniform(0, swath), S + swath, swath * rng.uniform(1.0, 1.6))
        ly = line_y[np.abs(tgt[:, 1:2] - line_y).argmin(axis=1)]
        base = tile.terrain.ref
        origins = np.column_stack([tgt[:, 0] + rng.normal(0, 0.1, len(tgt)), ly, np.full(len(tgt), base + alt)])
        d = np.column_stack([tgt, np.full(len(tgt), base)]) - origins
        return [(origins, unit(d))], 0.03, 0.0, np.inf
    if sensor == "mobile":
        lane = tile.road_c + tile.road_n * rng.uniform(-0.3, 0.3) * tile.road_w
        s = np.linspace(-0.75 * S, 0.75 * S, max(int(n_points / 450), 10))
        pos = lane + s[:, None] * tile.road_dir
        inside = ((pos > -20) & (pos < S + 20)).all(axis=1)
        pos = pos[inside]
        n_per = int(n_points / 0.5 / max(len(pos), 1))
        ang = np.linspace(0, 2 * np.pi, n_per, endpoint=False)
        tilt = np.radians(rng.uniform(-20, 20))
        fwd = np.array([*tile.road_dir, 0.0])
        lat, up = np.array([*tile.road_n, 0.0]), np.array([0.0, 0.0, 1.0])
        up_t = np.cos(tilt) * up + np.sin(tilt) * fwd
        d_line = np.cos(ang)[:, None] * lat + np.sin(ang)[:, None] * up_t
        org = np.column_stack([pos, tile.h(pos) + rng.uniform(2.0, 2.8)])
        dirs = np.tile(d_line, (len(org), 1))
        return [(np.repeat(org, n_per, axis=0), dirs)], 0.008, 0.0002, rng.uniform(60, 120)
    ns = int(rng.integers(2, 5))
    scans = []
    n_el = int(np.sqrt(n_points / 0.5 / ns / 2.4))
    for _ in range(ns):
        xy = (
            tile.road_c
            + tile.road_dir * rng.uniform(-0.35, 0.35) * S
            + tile.road_n * rng.uniform(-0.6, 0.6) * tile.road_w
        )
        o = np.array([*xy, tile.h(xy)[0] + rng.uniform(1.5, 2.0)])
        scans.append((o, scanner.spherical_rays(int(2.4 * n_el), n_el, (-60.0, 85.0), rng)))
    return scans, 0.003, 0.0001, 150.0


def generate(
    rng: np.random.Generator,
    *,
    color: bool,
    intensity: bool,
    points_scale: float = 1.0,
    noise: float = 1.0,
    sensor: str | None = None,
    offset: str | tuple | None = None,
    size: float | None = None,
) -> PointCloud:
    """Build and scan one outdoor tile; see :func:`lrgseg.synth.generate_scene` for the options."""
    sensor = str(rng.choice(SENSORS)) if sensor is None else sensor
    if sensor not in SENSORS:
        raise ValueError(f"sensor must be one of {', '.join(SENSORS)}, not {sensor!r}")
    tile = _Tile(rng, float(rng.uniform(60, 100) if size is None else size))
    scene = Scene()
    grd = random_color(rng, sat=(0.2, 0.6), val=(0.2, 0.5), hue=rng.uniform(0.08, 0.3))
    ground = scene.add(
        GROUND, palette(rng, grd, 5, 0.05), rng, texture=rng.uniform(0.5, 3), mix=0.3, reflectance=0.35, smooth=True
    )
    ground.prims.append(Prim("terrain", np.zeros(3), np.eye(3), np.zeros(3), terrain=tile.terrain))
    _buildings(scene, tile, rng)
    _street(scene, tile, rng)
    _vegetation(scene, tile, rng)

    scans, s0, s1, max_range = _rays(sensor, tile, rng, rng.uniform(200e3, 500e3) * points_scale)
    parts = []
    for origins, dirs in scans:
        hits = scanner.cast(scene, origins, dirs, rng)
        keep = scanner.keep_mask(scene, hits, dirs, rng, max_range, (80.0, 89.5), min_range=0.5)
        hits, dirs = hits.select(keep), dirs[keep]
        t = hits.t + rng.normal(0, 1, len(hits.t)) * (s0 + s1 * hits.t) * noise
        xyz = (origins if origins.ndim == 1 else origins[keep]) + t[:, None] * dirs
        inside = ((xyz[:, :2] >= 0) & (xyz[:, :2] <= tile.S)).all(axis=1)
        parts.append((xyz[inside], dirs[inside], hits.select(inside)))
    xyz = np.concatenate([p[0] for p in parts])
    dirs = np.concatenate([p[1] for p in parts])
    hits = scanner.Hits(
        *(np.concatenate([getattr(p[2], f) for p in parts]) for f in ("t", "normal", "obj", "prim", "volume"))
    )

    rgb = None
    if color:
        base = scanner.texture_colors(scene, xyz, hits.prim)
        on_road = (hits.obj == 0) & (np.abs(tile.road_dist(xyz[:, :2])) < tile.road_w / 2)
        asphalt = random_color(rng, sat=(0, 0.1), val=(0.2, 0.45))
        base[on_road] = asphalt * (1 + rng.normal(0, 0.05, (int(on_road.sum()), 1)))
        sun = np.array([*rng.normal(0, 0.5, 2), 1.0])
        rgb = scanner.shade(base, hits.normal, dirs, sun / np.linalg.norm(sun), rng.uniform(0.4, 0.7))
        rgb = rgb * rng.uniform(0.9, 1.3) + rng.normal(0, 0.02 * noise, rgb.shape)
    inten = None
    if intensity:
        inten = scanner.lidar_intensity(scene, hits, dirs, rng, noise)
        on_road = (hits.obj == 0) & (np.abs(tile.road_dist(xyz[:, :2])) < tile.road_w / 2)
        inten[on_road] *= 0.5
    if isinstance(offset, str):
        if offset != "random":
            raise ValueError(f"offset must be None, 'random' or (dx, dy, dz), not {offset!r}")
        offset = (rng.uniform(3e5, 7e5), rng.uniform(4e6, 6e6), rng.uniform(0, 800))
    if offset is not None:
        xyz = xyz + np.asarray(offset, dtype=np.float64)
    return scanner.to_cloud(scene, xyz, hits.obj, rgb, inten)
