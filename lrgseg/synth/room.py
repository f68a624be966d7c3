"""Indoor rooms after S3DIS, scanned by 1-3 terrestrial laser scanners.

A 4-10 m x 3.5-7 m room, 2.7-3.6 m high: floor, ceiling and four walls (each wall its own instance,
all in the same paint), doors and windows with frames, boards, ceiling beams and wall columns, then
furniture: tables (sometimes pushed together in a row, same colour), chairs around them, bookcases
with books, sofas, and clutter (stacked cardboard boxes, bins, plants, monitors and boxes on tables).
Each scanner sweeps a full dome from a tripod, so density falls with range, furniture casts scan
shadows and the undersides of tables are seen only from low angles.
"""

from __future__ import annotations

import numpy as np

from lrgseg.cloud import PointCloud

from . import scanner
from .semantics import (
    BEAM,
    BOARD,
    BOOKCASE,
    CEILING,
    CHAIR,
    CLUTTER,
    COLUMN,
    DOOR,
    FLOOR,
    SOFA,
    TABLE,
    WALL,
    WINDOW,
)
from .shapes import Obj, Scene, box, cylinder, foliage, footprint, overlaps, palette, random_color


def _rot2(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


class _Room:
    """The room's geometry and what is already placed on its floor and walls (for collision tests)."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.L, self.W, self.H = rng.uniform(4, 10), rng.uniform(3.5, 7), rng.uniform(2.7, 3.6)
        L, W = self.L, self.W
        # walls: origin corner, tangent u, inward normal n, length
        self.walls = [
            (np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]), L),
            (np.array([L, 0.0]), np.array([0.0, 1.0]), np.array([-1.0, 0.0]), W),
            (np.array([L, W]), np.array([-1.0, 0.0]), np.array([0.0, -1.0]), L),
            (np.array([0.0, W]), np.array([0.0, -1.0]), np.array([1.0, 0.0]), W),
        ]
        self.floor: list[np.ndarray] = []
        self.on_wall: list[list[tuple[float, float, float, float]]] = [[] for _ in range(4)]

    def inside(self, poly: np.ndarray, margin: float = 0.0) -> bool:
        return bool(
            (poly.min(axis=0) >= margin).all() and (poly.max(axis=0) <= [self.L - margin, self.W - margin]).all()
        )

    def floor_free(self, poly: np.ndarray, margin: float = 0.03, ignore: int = 0) -> bool:
        """Inside the room and clear of everything but the last ``ignore`` footprints."""
        others = self.floor[: len(self.floor) - ignore]
        return self.inside(poly) and not any(overlaps(poly, p, margin) for p in others)

    def wall_slot(self, w: int, width: float, z0: float, z1: float, tries: int = 20) -> float | None:
        """A free position (centre along the wall) for something ``width`` wide between heights z0 and z1."""
        length = self.walls[w][3]
        if width > length - 0.2:
            return None
        for _ in range(tries):
            s = self.rng.uniform(width / 2 + 0.1, length - width / 2 - 0.1)
            if all(
                s + width / 2 + 0.05 < a or s - width / 2 - 0.05 > b or z1 < c or z0 > d
                for a, b, c, d in self.on_wall[w]
            ):
                self.on_wall[w].append((s - width / 2, s + width / 2, z0, z1))
                return s
        return None

    def against_wall(
        self, w: int, width: float, depth: float, height: float, gap: float
    ) -> tuple[np.ndarray, float] | None:
        """Claim a free floor footprint ``width`` x ``depth`` standing ``gap`` off wall ``w`` and up to
        ``height`` on it; its centre's xy and yaw, or None where there is no room."""
        s = self.wall_slot(w, width, 0, height)
        if s is None:
            return None
        xy, yaw = self.frame(w, s, depth / 2 + gap)
        poly = footprint(xy, np.array([width / 2, depth / 2]), yaw)
        if not self.floor_free(poly, 0.0):
            return None
        self.floor.append(poly)
        return xy, yaw

    def frame(self, w: int, s: float, out: float) -> tuple[np.ndarray, float]:
        """World xy of the point ``s`` along wall ``w`` and ``out`` metres into the room, and the wall's yaw."""
        o, u, n, _ = self.walls[w]
        return o + u * s + n * out, float(np.arctan2(u[1], u[0]))


def _part(obj: Obj, xy: np.ndarray, yaw: float, local: tuple, half: tuple, pal=None, rounding: float = 0.0) -> None:
    """Append a box given in an object's own frame (origin ``xy`` on the floor, turned by ``yaw``)."""
    c = np.array([*(xy + _rot2(yaw) @ np.asarray(local[:2], float)), local[2]])
    p = box(c, half, yaw, rounding=rounding)
    p.palette = pal
    obj.prims.append(p)


def _leg(obj: Obj, xy: np.ndarray, yaw: float, local: tuple, r: float, h: float) -> None:
    obj.prims.append(cylinder([*(xy + _rot2(yaw) @ np.asarray(local, float)), h / 2], r, h / 2))


def _shell(scene: Scene, room: _Room, rng: np.random.Generator) -> None:
    """Floor, ceiling and walls (one instance each), all walls in one paint."""
    L, W, H = room.L, room.W, room.H
    th = rng.uniform(0.15, 0.3)
    fcol = random_color(rng, sat=(0.0, 0.5), val=(0.2, 0.6))
    floor = scene.add(
        FLOOR, palette(rng, fcol, 4, 0.03), rng, texture=rng.uniform(0.05, 0.5), mix=0.4, reflectance=0.3, smooth=True
    )
    floor.prims.append(box([L / 2, W / 2, -0.05], [L / 2 + th, W / 2 + th, 0.05]))
    ccol = random_color(rng, sat=(0.0, 0.1), val=(0.75, 0.95))
    ceil = scene.add(
        CEILING, palette(rng, ccol, 3, 0.03), rng, texture=rng.choice([0.6, 1.2]), mix=0.5, reflectance=0.7
    )
    ceil.prims.append(box([L / 2, W / 2, H + 0.05], [L / 2 + th, W / 2 + th, 0.05]))
    wcol = random_color(rng, sat=(0.0, 0.3), val=(0.6, 0.95))
    for o, u, n, length in room.walls:
        wall = scene.add(
            WALL,
            palette(rng, wcol + rng.normal(0, 0.01, 3), 3, 0.015),
            rng,
            texture=0.3,
            mix=0.6,
            reflectance=0.6,
            smooth=True,
        )
        c = o + u * length / 2 - n * th / 2
        wall.prims.append(box([*c, H / 2], [length / 2 + th, th / 2, H / 2], float(np.arctan2(u[1], u[0]))))


def _wall_fixtures(scene: Scene, room: _Room, rng: np.random.Generator) -> None:
    """Columns, beams, doors (leaf + frame), windows (pane + frame) and boards."""
    H = room.H
    for _ in range(int(rng.integers(0, 4))):
        w = int(rng.integers(4))
        size, out = rng.uniform(0.3, 0.6), rng.uniform(0.15, 0.5)
        s = room.wall_slot(w, size, 0, H)
        if s is None:
            continue
        xy, yaw = room.frame(w, s, out / 2)
        col = scene.add(COLUMN, palette(rng, scene.objects[-1].palette[0], 3, 0.02), rng, texture=0.3, mix=0.6)
        col.prims.append(box([*xy, H / 2], [size / 2, out / 2, H / 2], yaw))
        room.floor.append(footprint(xy, np.array([size / 2, out / 2]), yaw))
    for _ in range(int(rng.integers(0, 3))):
        along_x = rng.random() < 0.5
        span, pos_max = (room.W, room.L) if along_x else (room.L, room.W)
        width, depth = rng.uniform(0.25, 0.5), rng.uniform(0.3, 0.6)
        pos = rng.uniform(0.5, pos_max - 0.5)
        c = [pos, room.W / 2, H - depth / 2] if along_x else [room.L / 2, pos, H - depth / 2]
        beam = scene.add(
            BEAM, palette(rng, random_color(rng, sat=(0, 0.15), val=(0.6, 0.9)), 3, 0.02), rng, texture=0.3, mix=0.6
        )
        beam.prims.append(box(c, [width / 2, span / 2, depth / 2] if along_x else [span / 2, width / 2, depth / 2]))
    for _ in range(int(rng.integers(1, 3))):
        w = int(rng.integers(4))
        width, height = rng.choice([rng.uniform(0.8, 1.0), rng.uniform(1.5, 1.9)]), rng.uniform(2.0, 2.3)
        s = room.wall_slot(w, width + 0.1, 0, height)
        if s is None:
            continue
        leaf = random_color(rng, sat=(0.1, 0.6), val=(0.3, 0.9), hue=rng.uniform(0.02, 0.12))
        door = scene.add(DOOR, palette(rng, leaf, 3, 0.02), rng, texture=0.1, mix=0.5, reflectance=0.5)
        fr = palette(rng, random_color(rng, sat=(0, 0.2), val=(0.4, 0.9)), 2, 0.01)
        _framed(door, room, w, s, width, 0.0, height, rng.uniform(0.01, 0.04), fr, rng)
    for _ in range(int(rng.integers(0, 4))):
        w = int(rng.integers(4))
        width, z0 = rng.uniform(0.8, 2.5), rng.uniform(0.7, 1.1)
        z1 = min(z0 + rng.uniform(0.9, 1.6), H - 0.2)
        s = room.wall_slot(w, width + 0.1, z0, z1)
        if s is None:
            continue
        glass = random_color(rng, sat=(0.1, 0.4), val=(0.15, 0.5), hue=rng.uniform(0.5, 0.65))
        win = scene.add(
            WINDOW, palette(rng, glass, 4, 0.08), rng, texture=0.2, mix=0.6, reflectance=0.2, returns=0.6, smooth=True
        )
        fr = palette(rng, random_color(rng, sat=(0, 0.15), val=(0.6, 0.95)), 2, 0.01)
        _framed(win, room, w, s, width, z0, z1, rng.uniform(-0.05, 0.02), fr, rng)
    for _ in range(int(rng.integers(0, 3))):
        w = int(rng.integers(4))
        width, z0 = rng.uniform(1.0, 3.0), rng.uniform(0.8, 1.0)
        z1 = z0 + rng.uniform(0.9, 1.3)
        s = room.wall_slot(w, width, z0, z1)
        if s is None:
            continue
        col = (
            random_color(rng, sat=(0, 0.05), val=(0.85, 1.0))
            if rng.random() < 0.7
            else random_color(rng, val=(0.1, 0.3))
        )
        board = scene.add(BOARD, palette(rng, col, 3, 0.02), rng, texture=0.2, mix=0.7, reflectance=0.8)
        d = rng.uniform(0.01, 0.03)
        xy, yaw = room.frame(w, s, d / 2)
        board.prims.append(box([*xy, (z0 + z1) / 2], [width / 2, d / 2, (z1 - z0) / 2], yaw))


def _framed(
    obj: Obj, room: _Room, w: int, s: float, width: float, z0: float, z1: float, pane_out: float, fr, rng
) -> None:
    """A door leaf or window pane standing ``pane_out`` proud of the wall, inside a frame 3-6 cm proud."""
    b, fo = rng.uniform(0.04, 0.08), rng.uniform(0.03, 0.06)
    xy, yaw = room.frame(w, s, pane_out / 2 if pane_out > 0 else 0.005)
    pane = box([*xy, (z0 + z1) / 2], [width / 2, max(abs(pane_out), 0.01) / 2, (z1 - z0) / 2], yaw)
    obj.prims.append(pane)
    for ds, dz, hw, hh in (
        (-width / 2, 0, b / 2, (z1 - z0) / 2 + b / 2),
        (width / 2, 0, b / 2, (z1 - z0) / 2 + b / 2),
        (0, (z1 - z0) / 2, width / 2 + b / 2, b / 2),
    ) + (((0, -(z1 - z0) / 2, width / 2 + b / 2, b / 2),) if z0 > 0 else ()):
        xyf, _ = room.frame(w, s + ds, fo / 2)
        p = box([*xyf, (z0 + z1) / 2 + dz], [hw, fo / 2, hh], yaw)
        p.palette = fr
        obj.prims.append(p)


def _chair(scene: Scene, rng, xy: np.ndarray, yaw: float, style: dict) -> None:
    """A chair whose back is on its local -y side (facing +y), legged or on an office pedestal."""
    obj = scene.add(CHAIR, style["pal"], rng, texture=0.05, mix=0.5, reflectance=0.3)
    sw, sd, hs, bh = style["w"], style["d"], style["h"], style["back"]
    _part(obj, xy, yaw, (0, 0, hs), (sw / 2, sd / 2, 0.03))
    _part(obj, xy, yaw, (0, -sd / 2 + 0.02, hs + 0.03 + bh / 2), (sw / 2 * 0.95, 0.02, bh / 2))
    if style["office"]:
        obj.prims.append(cylinder([*xy, (hs - 0.03 + 0.08) / 2], 0.03, (hs - 0.03 - 0.08) / 2))
        obj.prims.append(
            cylinder(
                [*xy, 0.05],
                0.3,
                0.03,
            )
        )
    else:
        for sx in (-1, 1):
            for sy in (-1, 1):
                _leg(obj, xy, yaw, (sx * (sw / 2 - 0.03), sy * (sd / 2 - 0.03)), 0.014, hs - 0.03)


def _tables_and_chairs(scene: Scene, room: _Room, rng: np.random.Generator) -> None:
    """1-4 groups of 1-3 identical tables in a row (touching), with chairs along their long sides."""
    for _ in range(int(rng.integers(1, 7))):
        n = int(rng.choice([1, 1, 2, 3]))
        tl, tw, h = rng.uniform(1.0, 2.0), rng.uniform(0.6, 1.0), rng.uniform(0.7, 0.78)
        yaw = rng.choice([0.0, np.pi / 2]) + rng.normal(0, 0.03)
        u = _rot2(yaw) @ np.array([1.0, 0.0])
        for _try in range(15):
            c0 = rng.uniform([0.8, 0.8], [room.L - 0.8, room.W - 0.8])
            poly = footprint(c0, np.array([n * tl / 2 + 0.05, tw / 2 + 0.05]), yaw)
            if room.floor_free(poly, 0.5):
                break
        else:
            continue
        centers = [c0 + u * (i - (n - 1) / 2) * (tl + rng.uniform(0.0, 0.005)) for i in range(n)]
        room.floor.append(poly)
        tcol = random_color(rng, sat=(0.0, 0.5), val=(0.3, 0.9), hue=rng.uniform(0.03, 0.12))
        style = {
            "pal": palette(rng, random_color(rng, sat=(0.1, 0.8), val=(0.1, 0.7)), 3, 0.03),
            "w": rng.uniform(0.42, 0.5),
            "d": rng.uniform(0.42, 0.5),
            "h": rng.uniform(0.42, 0.48),
            "back": rng.uniform(0.3, 0.5),
            "office": rng.random() < 0.5,
        }
        for c in centers:
            table = scene.add(
                TABLE, palette(rng, tcol, 3, 0.02), rng, texture=0.1, mix=0.6, reflectance=0.5, smooth=True
            )
            th = rng.uniform(0.025, 0.05)
            _part(table, c, yaw, (0, 0, h - th / 2), (tl / 2, tw / 2, th / 2))
            for sx in (-1, 1):
                for sy in (-1, 1):
                    _part(
                        table,
                        c,
                        yaw,
                        (sx * (tl / 2 - 0.06), sy * (tw / 2 - 0.06), (h - th) / 2),
                        (0.025, 0.025, (h - th) / 2),
                    )
            for side in (-1, 1):
                if rng.random() < 0.25:
                    continue
                cxy = c + _rot2(yaw) @ np.array([rng.uniform(-0.2, 0.2) * tl, side * (tw / 2 + rng.uniform(0.1, 0.4))])
                cyaw = yaw + (0 if side < 0 else np.pi) + rng.normal(0, 0.25)
                cpoly = footprint(cxy, np.array([0.3, 0.3]), cyaw)
                if room.floor_free(cpoly, 0.02, ignore=1):
                    room.floor.insert(len(room.floor) - 1, cpoly)
                    _chair(scene, rng, cxy, cyaw, style)
            _table_clutter(scene, rng, c, yaw, tl, tw, h)


def _table_clutter(scene: Scene, rng, c: np.ndarray, yaw: float, tl: float, tw: float, h: float) -> None:
    """Monitors, laptops and boxes standing on a table, each its own clutter instance."""
    for _ in range(int(rng.integers(0, 3))):
        pal = palette(rng, random_color(rng, val=(0.05, 0.9)), 3, 0.05)
        obj = scene.add(CLUTTER, pal, rng, texture=0.03, mix=0.3, reflectance=0.3)
        lxy = (rng.uniform(-0.35, 0.35) * tl, rng.uniform(-0.3, 0.3) * tw)
        if rng.random() < 0.5:  # monitor on a stand
            sw, sh = rng.uniform(0.4, 0.6), rng.uniform(0.25, 0.4)
            _part(obj, c, yaw, (lxy[0], lxy[1], h + 0.01), (0.1, 0.08, 0.01))
            _part(obj, c, yaw, (lxy[0], lxy[1], h + 0.1), (0.02, 0.02, 0.1))
            _part(obj, c, yaw, (lxy[0], lxy[1] + 0.03, h + 0.12 + sh / 2), (sw / 2, 0.015, sh / 2))
        else:
            d = rng.uniform(0.05, 0.35, 3)
            _part(obj, c, yaw + rng.uniform(-0.3, 0.3), (lxy[0], lxy[1], h + d[2] / 2), tuple(d / 2))


def _wall_furniture(scene: Scene, room: _Room, rng: np.random.Generator) -> None:
    """Bookcases (with books) and sofas standing against walls."""
    for _ in range(int(rng.integers(0, 5))):
        w = int(rng.integers(4))
        width, depth, height = rng.uniform(0.8, 2.0), rng.uniform(0.3, 0.42), rng.uniform(1.5, 2.2)
        placed = room.against_wall(w, width, depth, height, 0.01)
        if placed is None:
            continue
        xy, yaw = placed
        wood = random_color(rng, sat=(0.1, 0.6), val=(0.2, 0.85), hue=rng.uniform(0.03, 0.12))
        bc = scene.add(BOOKCASE, palette(rng, wood, 3, 0.02), rng, texture=0.1, mix=0.7, reflectance=0.4)
        t = 0.02
        for sx in (-1, 1):
            _part(bc, xy, yaw, (sx * (width / 2 - t / 2), 0, height / 2), (t / 2, depth / 2, height / 2))
        _part(bc, xy, yaw, (0, -depth / 2 + 0.005, height / 2), (width / 2, 0.005, height / 2))
        levels = np.linspace(0.05, height - t / 2, int(rng.integers(3, 7)))
        for z in levels:
            _part(bc, xy, yaw, (0, 0, z), (width / 2, depth / 2, t / 2))
        for z0, z1 in zip(levels[:-1], levels[1:]):
            x = -width / 2 + t
            while x < width / 2 - t - 0.05:
                run = min(rng.uniform(0.05, 0.5), width / 2 - t - x)
                if rng.random() < 0.7:
                    bh, bd = (z1 - z0 - t) * rng.uniform(0.55, 0.95), depth * rng.uniform(0.6, 0.9)
                    books = np.array([random_color(rng, val=(0.1, 0.9)) for _ in range(5)])
                    _part(
                        bc,
                        xy,
                        yaw,
                        (x + run / 2, -depth / 2 + 0.01 + bd / 2, z0 + t / 2 + bh / 2),
                        (run / 2, bd / 2, bh / 2),
                        books,
                    )
                x += run
    for _ in range(int(rng.integers(0, 2))):
        w = int(rng.integers(4))
        width, depth = rng.uniform(1.5, 2.4), rng.uniform(0.8, 0.95)
        placed = room.against_wall(w, width, depth, 0.85, 0.02)
        if placed is None:
            continue
        xy, yaw = placed
        sofa = scene.add(
            SOFA,
            palette(rng, random_color(rng, val=(0.15, 0.8)), 3, 0.03),
            rng,
            texture=0.04,
            mix=0.6,
            reflectance=0.3,
            smooth=True,
        )
        arm = rng.uniform(0.12, 0.25)
        _part(sofa, xy, yaw, (0, 0.05, 0.22), (width / 2 - arm, depth / 2 - 0.05, 0.22))
        _part(sofa, xy, yaw, (0, -depth / 2 + 0.1, 0.42), (width / 2 - arm, 0.1, 0.42))
        for sx in (-1, 1):
            _part(sofa, xy, yaw, (sx * (width / 2 - arm / 2), 0, 0.3), (arm / 2, depth / 2, 0.3))


def _floor_clutter(scene: Scene, room: _Room, rng: np.random.Generator) -> None:
    """Stacks of cardboard boxes (touching, same brown), bins and potted plants on the floor."""
    for _ in range(int(rng.integers(1, 10))):
        kind = rng.choice(["boxes", "bin", "plant"], p=[0.5, 0.3, 0.2])
        # clutter gathers along walls
        w = int(rng.integers(4))
        xy, yaw = room.frame(w, rng.uniform(0.3, room.walls[w][3] - 0.3), rng.uniform(0.3, 1.0))
        if kind == "boxes":
            d = rng.uniform(0.25, 0.7, 3)
            n = int(rng.integers(1, 4))
            xy, _ = room.frame(w, rng.uniform(0.5, room.walls[w][3] - 0.5), d[1] / 2 + rng.uniform(0.0, 0.3))
            if not room.floor_free(footprint(xy, d[:2] / 2, yaw)):
                continue
            room.floor.append(footprint(xy, d[:2] / 2, yaw))
            brown = random_color(rng, sat=(0.3, 0.6), val=(0.4, 0.75), hue=rng.uniform(0.06, 0.1))
            z = 0.0
            for _ in range(n):
                b = scene.add(CLUTTER, palette(rng, brown + rng.normal(0, 0.02, 3), 3, 0.02), rng, texture=0.1, mix=0.7)
                dd = d * rng.uniform(0.8, 1.0, 3)
                b.prims.append(box([*xy, z + dd[2] / 2], dd / 2, yaw + rng.normal(0, 0.1)))
                z += dd[2]
        else:
            r = rng.uniform(0.12, 0.25)
            if not room.floor_free(footprint(xy, np.array([r, r]), 0)):
                continue
            room.floor.append(footprint(xy, np.array([r, r]), 0))
            obj = scene.add(CLUTTER, palette(rng, random_color(rng), 3, 0.03), rng, texture=0.05, mix=0.5)
            hb = rng.uniform(0.3, 0.6)
            obj.prims.append(cylinder([*xy, hb / 2], r, hb / 2))
            if kind == "plant":
                leaves = palette(
                    rng, random_color(rng, sat=(0.4, 0.8), val=(0.2, 0.5), hue=rng.uniform(0.22, 0.38)), 4, 0.05
                )
                p = foliage(
                    [*xy, hb + rng.uniform(0.3, 0.6)], rng.uniform(0.25, 0.5, 3) * [1, 1, 1.3], rng.uniform(15, 40)
                )
                p.palette = leaves
                obj.prims.append(p)


def generate(
    rng: np.random.Generator,
    *,
    color: bool,
    intensity: bool,
    points_scale: float = 1.0,
    noise: float = 1.0,
    n_scanners: int | None = None,
) -> PointCloud:
    """Build and scan one room; see :func:`lrgseg.synth.generate_scene` for the options."""
    room = _Room(rng)
    scene = Scene()
    _shell(scene, room, rng)
    _wall_fixtures(scene, room, rng)
    _wall_furniture(scene, room, rng)
    _tables_and_chairs(scene, room, rng)
    _floor_clutter(scene, room, rng)

    ns = int(rng.integers(1, 4)) if n_scanners is None else int(n_scanners)
    total = rng.uniform(110e3, 320e3) * points_scale
    n_el = max(int(np.sqrt(total / ns / 2.3)), 8)
    light = np.array([0.0, 0.0, 1.0]) + rng.normal(0, 0.3, 3)
    light /= np.linalg.norm(light)
    ambient = rng.uniform(0.5, 0.8)
    sigma = rng.uniform(0.001, 0.004) * noise
    parts = []
    for _ in range(ns):
        for _try in range(50):
            pos = rng.uniform([0.5, 0.5], [room.L - 0.5, room.W - 0.5])
            if room.floor_free(footprint(pos, np.array([0.25, 0.25]), 0)):
                break
        origin = np.array([*pos, rng.uniform(1.2, 1.7)])
        dirs = scanner.spherical_rays(int(2.3 * n_el), n_el, (-65.0, 88.0), rng)
        hits = scanner.cast(scene, origin, dirs, rng)
        keep = scanner.keep_mask(scene, hits, dirs, rng, 30.0, (75.0, 88.0), min_range=0.4)
        hits, dirs = hits.select(keep), dirs[keep]
        t = hits.t + rng.normal(0, 1, len(hits.t)) * (sigma + 0.0003 * noise * hits.t)
        xyz = origin + t[:, None] * dirs
        rgb = None
        if color:
            base = scanner.texture_colors(scene, xyz, hits.prim)
            rgb = scanner.shade(base, hits.normal, dirs, light, ambient) * rng.uniform(0.85, 1.2)
            rgb = rgb * (1 + rng.normal(0, 0.03, 3)) + rng.normal(0, 0.02 * noise, rgb.shape)
        inten = scanner.lidar_intensity(scene, hits, dirs, rng, noise) if intensity else None
        parts.append((xyz, hits.obj, rgb, inten))
    xyz = np.concatenate([p[0] for p in parts])
    obj = np.concatenate([p[1] for p in parts])
    rgb = np.concatenate([p[2] for p in parts]) if color else None
    inten = np.concatenate([p[3] for p in parts]) if intensity else None
    return scanner.to_cloud(scene, xyz, obj, rgb, inten)
