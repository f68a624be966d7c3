"""Furnished rooms reconstructed from handheld RGB-D video, after ScanNet.

The room is :mod:`.room`'s shell (floor, ceiling, four walls) with wall piers that make corners and
recesses (each pier its own wall instance, as annotators split walls), doors, windows with curtains
and radiators under them, pictures, and home furniture: sofas with arms, seat and back cushions (throw
pillows separate), beds with a duvet and pillows, desks with a monitor and a keyboard (separate) and a
chair pushed under, cabinets with doors, bookcases full of books, tables with chairs, lamps, and bags,
clothes, boxes and bins on the floor.

1-3 ceiling lamps light the room (inverse-square falloff: bright near a lamp, dim in the corners).
A camera (160x120 depth frames, 58 degrees wide) is carried around the room at head height, looking
at the walls and down at the furniture. Each depth frame has a structured-light sensor's faults:
noise growing with z^2 (partly correlated over the image), disparity quantisation, no return beyond
3.5-4.5 m, at grazing incidence, on glass and on dark surfaces. Colour frames change exposure and
white balance from frame to frame (auto-exposure brightens frames of dim corners), some are
motion-blurred, and colour is registered a pixel or two
off the depth. The poses given to the fusion drift by a few millimetres per frame, as visual
odometry does. Open3D's TSDF fusion (``open3d.t.geometry.VoxelBlockGrid``: the legacy
``ScalableTSDFVolume`` extracts empty meshes in Open3D 0.20) fuses the frames into a mesh (2 cm voxels); its
vertices, with their fused colours, are randomly subsampled to ``n_points`` (50,000) like the
evaluation protocol's rooms. Labels come from the nearest true surface point of any frame; vertices
more than 4 cm from every true point (fusion ghosts) and a quarter of the small clutter objects are
left unannotated (-1), as in real annotations. Needs Open3D.
"""

from __future__ import annotations

import copy

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from lrgseg.cloud import PointCloud
from lrgseg.errors import LrgsegError
from lrgseg.optional import optional_import

from . import scanner
from .room import _chair, _framed, _leg, _part, _Room, _rot2, _shell, _tables_and_chairs, _wall_furniture
from .semantics import BOARD, BOOKCASE, CLUTTER, DOOR, SOFA, TABLE, WALL, WINDOW
from .shapes import Scene, box, cylinder, dot, footprint, mul, palette, random_color
from .tabletop import FOCAL_BASELINE, SMOOTH, WHITE, _depth_error

WIDTH, HEIGHT, FOV = 160, 120, 58.0
TSDF_VOXEL = 0.02
BLOCKS = 60_000  #: TSDF blocks of 8^3 voxels the fusion may allocate (a 10 x 7 m room uses up to ~25,000)
MIN_WEIGHT = 1.5  #: surfaces seen in fewer frames are not extracted (single-frame noise)
UNLABELLED_CLUTTER = 0.25  #: share of small clutter objects annotators leave out


def _piers(scene: Scene, room: _Room, rng: np.random.Generator, wall_colour: np.ndarray) -> None:
    """0-2 wall piers (a chimney breast, a duct casing): separate wall pieces that make corners."""
    for _ in range(int(rng.integers(0, 3))):
        w = int(rng.integers(4))
        width, out = rng.uniform(0.4, 1.4), rng.uniform(0.15, 0.6)
        s = room.wall_slot(w, width, 0, room.H)
        if s is None:
            continue
        xy, yaw = room.frame(w, s, out / 2)
        pier = scene.add(WALL, palette(rng, wall_colour, 3, 0.015), rng, texture=0.3, mix=0.6, smooth=True)
        pier.prims.append(box([*xy, room.H / 2], [width / 2, out / 2, room.H / 2], yaw))
        room.floor.append(footprint(xy, np.array([width / 2, out / 2]), yaw))


def _wall_items(scene: Scene, room: _Room, rng: np.random.Generator) -> None:
    """Doors, windows with curtains and a radiator below, and pictures."""
    for _ in range(int(rng.integers(1, 3))):
        w = int(rng.integers(4))
        width, height = rng.uniform(0.8, 1.0), rng.uniform(2.0, 2.2)
        s = room.wall_slot(w, width + 0.1, 0, height)
        if s is None:
            continue
        leaf = random_color(rng, sat=(0.0, 0.5), val=(0.3, 0.95), hue=rng.uniform(0.02, 0.12))
        door = scene.add(DOOR, palette(rng, leaf, 3, 0.02), rng, texture=0.1, mix=0.5)
        _framed(
            door,
            room,
            w,
            s,
            width,
            0.0,
            height,
            rng.uniform(0.01, 0.04),
            palette(rng, random_color(rng, sat=(0, 0.2), val=(0.5, 0.95)), 2, 0.01),
            rng,
        )
    for _ in range(int(rng.integers(0, 3))):
        w = int(rng.integers(4))
        width, z0 = rng.uniform(0.8, 1.8), rng.uniform(0.8, 1.0)
        z1 = min(z0 + rng.uniform(1.0, 1.4), room.H - 0.2)
        s = room.wall_slot(w, width + 0.7, 0.0, z1)
        if s is None:
            continue
        glass = random_color(rng, sat=(0.1, 0.4), val=(0.3, 0.9), hue=rng.uniform(0.5, 0.65))
        win = scene.add(WINDOW, palette(rng, glass, 4, 0.08), rng, texture=0.2, mix=0.6, returns=0.3, smooth=True)
        _framed(
            win,
            room,
            w,
            s,
            width,
            z0,
            z1,
            rng.uniform(-0.05, 0.02),
            palette(rng, random_color(rng, sat=(0, 0.15), val=(0.6, 0.95)), 2, 0.01),
            rng,
        )
        if rng.random() < 0.7:  # radiator under the window
            rad = scene.add(
                CLUTTER,
                palette(rng, random_color(rng, sat=(0, 0.05), val=(0.8, 0.95)), 2, 0.01),
                rng,
                texture=0.03,
                mix=0.3,
            )
            rw, rh = width * rng.uniform(0.6, 1.0), min(z0 - 0.2, rng.uniform(0.4, 0.6))
            xy, yaw = room.frame(w, s, 0.06)
            rad.prims.append(box([*xy, 0.12 + rh / 2], [rw / 2, 0.04, rh / 2], yaw))
        if rng.random() < 0.6:  # curtains on both sides: pleats of thin boxes
            cloth = palette(rng, random_color(rng, sat=(0.1, 0.7), val=(0.2, 0.9)), 3, 0.03)
            for side in (-1, 1):
                curtain = scene.add(CLUTTER, cloth, rng, texture=0.08, mix=0.6, smooth=True)
                cw, n = rng.uniform(0.25, 0.4), int(rng.integers(3, 6))
                for k in range(n):
                    along = s + side * (width / 2 + cw * (k + 0.5) / n)
                    xy, yaw = room.frame(w, along, 0.1 + 0.03 * (k % 2))
                    curtain.prims.append(
                        box(
                            [*xy, (z1 + 0.15) / 2 + 0.05],
                            [cw / n / 2 + 0.01, 0.015, (z1 + 0.05) / 2],
                            yaw,
                            rounding=0.015,
                        )
                    )
    for _ in range(int(rng.integers(0, 4))):
        w = int(rng.integers(4))
        width, height, z0 = rng.uniform(0.3, 1.2), rng.uniform(0.3, 0.9), rng.uniform(1.2, 1.6)
        s = room.wall_slot(w, width, z0, z0 + height)
        if s is None:
            continue
        pic = scene.add(BOARD, palette(rng, random_color(rng, val=(0.1, 0.9)), 5, 0.15), rng, texture=0.06)
        d = rng.uniform(0.015, 0.04)
        xy, yaw = room.frame(w, s, d / 2)
        pic.prims.append(box([*xy, z0 + height / 2], [width / 2, d / 2, height / 2], yaw))


def _sofa(scene: Scene, room: _Room, rng: np.random.Generator) -> None:
    """A sofa against a wall: base, back, arms and seat/back cushions in one instance; throw pillows apart."""
    w = int(rng.integers(4))
    width, depth = rng.uniform(1.6, 2.6), rng.uniform(0.8, 1.0)
    placed = room.against_wall(w, width, depth, 0.9, 0.03)
    if placed is None:
        return
    xy, yaw = placed
    fabric = palette(rng, random_color(rng, sat=(0.0, 0.6), val=(0.15, 0.8)), 3, 0.03)
    sofa = scene.add(SOFA, fabric, rng, texture=0.05, mix=0.6, smooth=True)
    arm, seat_h = rng.uniform(0.12, 0.25), rng.uniform(0.38, 0.45)
    inner = width / 2 - arm
    _part(sofa, xy, yaw, (0, 0.05, 0.12), (inner, depth / 2 - 0.05, 0.12), rounding=0.05)
    _part(sofa, xy, yaw, (0, -depth / 2 + 0.09, 0.45), (inner, 0.09, 0.45), rounding=0.06)
    for sx in (-1, 1):
        _part(sofa, xy, yaw, (sx * (width / 2 - arm / 2), 0, 0.32), (arm / 2, depth / 2, 0.32), rounding=0.06)
    n = int(rng.integers(2, 4))
    for k in range(n):
        x = -inner + (k + 0.5) * 2 * inner / n
        _part(
            sofa,
            xy,
            yaw,
            (x, 0.08, (0.24 + seat_h) / 2),
            (inner / n - 0.01, depth / 2 - 0.2, (seat_h - 0.24) / 2),
            rounding=0.05,
        )
        _part(sofa, xy, yaw, (x, -depth / 2 + 0.25, seat_h + 0.22), (inner / n - 0.01, 0.07, 0.22), rounding=0.05)
    for _ in range(int(rng.integers(0, 3))):
        pillow = scene.add(
            CLUTTER, palette(rng, random_color(rng, val=(0.2, 0.95)), 3, 0.05), rng, texture=0.05, mix=0.4
        )
        _part(
            pillow,
            xy,
            yaw + rng.normal(0, 0.3),
            (rng.uniform(-0.7, 0.7) * inner, -depth / 2 + 0.38, seat_h + 0.2),
            (0.2, 0.06, 0.18),
            rounding=0.05,
        )


def _bed(scene: Scene, room: _Room, rng: np.random.Generator) -> None:
    """A bed with its head against a wall: frame, headboard, mattress and duvet; pillows apart."""
    w = int(rng.integers(4))
    width, length = rng.choice([rng.uniform(0.9, 1.2), rng.uniform(1.4, 1.9)]), rng.uniform(1.9, 2.2)
    placed = room.against_wall(w, width, length, 1.1, 0.02)
    if placed is None:
        return
    xy, yaw = placed
    bed = scene.add(
        SOFA,
        palette(rng, random_color(rng, sat=(0.1, 0.5), val=(0.2, 0.8), hue=rng.uniform(0.03, 0.12)), 3, 0.02),
        rng,
        texture=0.1,
        mix=0.6,
    )
    top = rng.uniform(0.45, 0.6)
    _part(bed, xy, yaw, (0, 0, 0.15), (width / 2, length / 2, 0.15), rounding=0.03)
    _part(bed, xy, yaw, (0, -length / 2 + 0.03, 0.55), (width / 2, 0.03, 0.55), rounding=0.02)
    duvet = palette(rng, random_color(rng, sat=(0.0, 0.6), val=(0.4, 0.95)), 4, 0.04)
    _part(
        bed,
        xy,
        yaw,
        (0, 0.15, (0.3 + top) / 2 + 0.02),
        (width / 2 + 0.03, length / 2 - 0.12, (top - 0.3) / 2 + 0.03),
        duvet,
        rounding=0.08,
    )
    for k in range(1 if width < 1.3 else 2):
        pillow = scene.add(
            CLUTTER, palette(rng, random_color(rng, sat=(0, 0.3), val=(0.6, 1.0)), 2, 0.02), rng, texture=0.05, mix=0.6
        )
        x = 0 if width < 1.3 else (k - 0.5) * width / 2
        _part(
            pillow, xy, yaw, (x, -length / 2 + 0.3, top + 0.07), (min(0.35, width / 4 + 0.1), 0.2, 0.07), rounding=0.06
        )


def _things_on(scene: Scene, rng: np.random.Generator, xy: np.ndarray, yaw: float, half: tuple, top: float) -> None:
    """0-4 small objects (books, cups, boxes) on a surface ``half`` = (x, y) half extents at height ``top``."""
    for _ in range(int(rng.integers(0, 5))):
        thing = scene.add(
            CLUTTER, palette(rng, random_color(rng, val=(0.1, 0.95)), 3, 0.05), rng, texture=0.03, mix=0.4
        )
        local = (rng.uniform(-0.8, 0.8) * half[0], rng.uniform(-0.7, 0.7) * half[1])
        if rng.random() < 0.5:
            d = np.array([rng.uniform(0.05, 0.25), rng.uniform(0.05, 0.2), rng.uniform(0.02, 0.2)])
            _part(thing, xy, yaw + rng.uniform(-0.5, 0.5), (*local, top + d[2] / 2), tuple(d / 2))
        else:
            r, h = rng.uniform(0.03, 0.06), rng.uniform(0.08, 0.25)
            c = xy + _rot2(yaw) @ np.asarray(local)
            thing.prims.append(cylinder([*c, top + h / 2], r, h / 2))


def _desk(scene: Scene, room: _Room, rng: np.random.Generator) -> None:
    """A desk against a wall with a monitor and a keyboard on it and a chair pushed under."""
    w = int(rng.integers(4))
    width, depth, h = rng.uniform(1.0, 1.6), rng.uniform(0.55, 0.75), rng.uniform(0.72, 0.76)
    placed = room.against_wall(w, width, depth, h + 0.5, 0.02)
    if placed is None:
        return
    xy, yaw = placed
    desk = scene.add(
        TABLE,
        palette(rng, random_color(rng, sat=(0.0, 0.5), val=(0.2, 0.95)), 3, 0.02),
        rng,
        texture=0.1,
        mix=0.6,
        smooth=True,
    )
    _part(desk, xy, yaw, (0, 0, h - 0.015), (width / 2, depth / 2, 0.015))
    for sx in (-1, 1):
        _part(desk, xy, yaw, (sx * (width / 2 - 0.02), 0, (h - 0.03) / 2), (0.02, depth / 2 - 0.02, (h - 0.03) / 2))
    dark = palette(rng, random_color(rng, sat=(0, 0.1), val=(0.03, 0.2)), 2, 0.01)
    monitor = scene.add(CLUTTER, dark, rng, texture=0.05, mix=0.8)
    mw = rng.uniform(0.45, 0.65)
    _part(monitor, xy, yaw, (0, -depth / 2 + 0.15, h + 0.01), (0.1, 0.08, 0.01))
    _part(monitor, xy, yaw, (0, -depth / 2 + 0.15, h + 0.1), (0.02, 0.02, 0.1))
    _part(monitor, xy, yaw, (0, -depth / 2 + 0.18, h + 0.14 + 0.17), (mw / 2, 0.02, 0.17))
    keyboard = scene.add(
        CLUTTER, palette(rng, random_color(rng, sat=(0, 0.1), val=(0.05, 0.9)), 2, 0.02), rng, texture=0.02, mix=0.5
    )
    _part(keyboard, xy, yaw, (rng.uniform(-0.1, 0.1), 0.05, h + 0.012), (0.22, 0.07, 0.012))
    _things_on(scene, rng, xy + _rot2(yaw) @ np.array([0.0, 0.1]), yaw, (width / 2 - 0.1, 0.15), h)
    style = {
        "pal": palette(rng, random_color(rng, sat=(0.1, 0.8), val=(0.05, 0.6)), 3, 0.03),
        "w": 0.48,
        "d": 0.48,
        "h": 0.46,
        "back": rng.uniform(0.35, 0.5),
        "office": True,
    }
    cxy = xy + _rot2(yaw) @ np.array([rng.uniform(-0.2, 0.2), depth / 2 + rng.uniform(-0.1, 0.25)])
    cpoly = footprint(cxy, np.array([0.3, 0.3]), yaw)
    if not room.floor_free(cpoly, 0.02, ignore=1):
        return
    room.floor.append(cpoly)
    _chair(scene, rng, cxy, yaw + np.pi + rng.normal(0, 0.3), style)


def _cabinets_and_lamps(scene: Scene, room: _Room, rng: np.random.Generator) -> None:
    """Cabinets (a body and door panels with handles, one instance) and floor lamps."""
    for _ in range(int(rng.integers(0, 3))):
        w = int(rng.integers(4))
        width, depth, height = (
            rng.uniform(0.5, 1.6),
            rng.uniform(0.35, 0.6),
            rng.choice([rng.uniform(0.5, 0.9), rng.uniform(1.6, 2.1)]),
        )
        placed = room.against_wall(w, width, depth, height, 0.01)
        if placed is None:
            continue
        xy, yaw = placed
        wood = palette(rng, random_color(rng, sat=(0.0, 0.5), val=(0.2, 0.95), hue=rng.uniform(0.03, 0.12)), 3, 0.02)
        cab = scene.add(BOOKCASE, wood, rng, texture=0.1, mix=0.7)
        _part(cab, xy, yaw, (0, -0.01, height / 2), (width / 2, depth / 2 - 0.01, height / 2))
        n = max(1, int(round(width / 0.5)))
        for k in range(n):
            x = -width / 2 + (k + 0.5) * width / n
            _part(cab, xy, yaw, (x, depth / 2 - 0.005, height / 2), (width / n / 2 - 0.005, 0.008, height / 2 - 0.02))
            _part(
                cab,
                xy,
                yaw,
                (x + (width / n / 2 - 0.05) * (1 if k % 2 else -1), depth / 2 + 0.02, height * 0.6),
                (0.01, 0.015, 0.06),
                np.array([[0.6, 0.6, 0.6]]),
            )
        if height < 1.0:
            _things_on(scene, rng, xy, yaw, (width / 2, depth / 2), height)
    for _ in range(int(rng.integers(0, 3))):
        w = int(rng.integers(4))
        xy, _ = room.frame(w, rng.uniform(0.3, room.walls[w][3] - 0.3), rng.uniform(0.25, 0.5))
        if not room.floor_free(footprint(xy, np.array([0.2, 0.2]), 0)):
            continue
        room.floor.append(footprint(xy, np.array([0.2, 0.2]), 0))
        lamp = scene.add(
            CLUTTER, palette(rng, random_color(rng, sat=(0, 0.4), val=(0.6, 1.0)), 2, 0.02), rng, texture=0.05, mix=0.6
        )
        h = rng.uniform(1.3, 1.7)
        lamp.prims.append(cylinder([*xy, 0.015], 0.15, 0.015))
        _leg(lamp, xy, 0.0, (0, 0), 0.012, h)
        lamp.prims.append(cylinder([*xy, h + 0.1], rng.uniform(0.15, 0.25), 0.12))


def _floor_things(scene: Scene, room: _Room, rng: np.random.Generator) -> None:
    """Bags, piles of clothes and boxes lying on the floor (each its own clutter instance)."""
    for _ in range(int(rng.integers(1, 8))):
        xy = rng.uniform([0.3, 0.3], [room.L - 0.3, room.W - 0.3])
        yaw = rng.uniform(0, np.pi)
        d = rng.choice(
            [
                np.array([rng.uniform(0.2, 0.5), rng.uniform(0.2, 0.4), rng.uniform(0.03, 0.1)]),  # clothes
                np.array([rng.uniform(0.25, 0.45), rng.uniform(0.12, 0.25), rng.uniform(0.25, 0.45)]),
            ]
        )  # bag
        poly = footprint(xy, d[:2] / 2, yaw)
        if not room.floor_free(poly):
            continue
        room.floor.append(poly)
        thing = scene.add(
            CLUTTER, palette(rng, random_color(rng, val=(0.05, 0.9)), 3, 0.06), rng, texture=0.05, mix=0.4, smooth=True
        )
        thing.prims.append(box([*xy, d[2] / 2], d / 2, yaw, rounding=0.04))


def build_room(rng: np.random.Generator) -> tuple[Scene, _Room]:
    """A furnished home room; walls, floor and ceiling come first in ``scene.objects``."""
    room = _Room(rng)
    scene = Scene()
    _shell(scene, room, rng)
    _piers(scene, room, rng, scene.objects[2].palette[0])
    _wall_items(scene, room, rng)
    for _ in range(int(rng.integers(0, 2))):
        _bed(scene, room, rng)
    for _ in range(int(rng.integers(0, 3))):
        _sofa(scene, room, rng)
    for _ in range(int(rng.integers(0, 3))):
        _desk(scene, room, rng)
    _cabinets_and_lamps(scene, room, rng)
    _wall_furniture(scene, room, rng)
    if rng.random() < 0.7:
        _tables_and_chairs(scene, room, rng)
    _floor_things(scene, room, rng)
    return scene, room


def _look_at(forward: np.ndarray) -> np.ndarray:
    """Camera rotation (columns: right, down, ahead in world coordinates) for a z-up world."""
    f = forward / np.linalg.norm(forward)
    right = np.cross(f, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return np.column_stack([right, np.cross(f, right), f])


def _camera_path(room: _Room, rng: np.random.Generator, n_frames: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """Poses (position, rotation) of a hand-held camera walked once or twice around the room."""
    centre = np.array([room.L / 2, room.W / 2])
    radius = np.array([room.L, room.W]) * rng.uniform(0.15, 0.32)
    phase, turns = rng.uniform(0, 2 * np.pi), rng.uniform(1.0, 1.6)
    poses = []
    for k in range(n_frames):
        a = phase + 2 * np.pi * turns * k / n_frames
        pos = centre + radius * [np.cos(a), np.sin(a)] + rng.normal(0, 0.1, 2)
        if not room.floor_free(footprint(pos, np.array([0.15, 0.15]), 0), 0.0):
            continue
        yaw = a + rng.normal(0, 0.6) if rng.random() < 0.6 else rng.uniform(0, 2 * np.pi)  # mostly at the walls
        pitch = -np.radians(rng.uniform(10, 65))
        forward = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)])
        poses.append((np.array([*pos, rng.uniform(1.1, 1.6)]), _look_at(forward)))
    return poses


def _lamps(room: _Room, rng: np.random.Generator) -> list[tuple[np.ndarray, float]]:
    """1-3 ceiling lights (position, power): indoor light falls off with distance, so one wall is
    bright near a lamp and dim in the far corner, and surfaces under furniture are dark."""
    return [
        (
            np.array([rng.uniform(0.5, room.L - 0.5), rng.uniform(0.5, room.W - 0.5), room.H - 0.15]),
            rng.uniform(1.5, 3.5),
        )
        for _ in range(int(rng.integers(1, 4)))
    ]


def _irradiance(xyz, normal, dirs, lamps, ambient) -> np.ndarray:
    """Light reaching each point: ambient plus Lambertian inverse-square terms of the lamps (no shadows)."""
    n = np.where((dot(normal, dirs) > 0)[:, None], -normal, normal)  # towards the camera
    total = np.full(len(xyz), ambient)
    for lamp, power in lamps:
        to_lamp = lamp - xyz
        d2 = np.maximum(dot(to_lamp, to_lamp), 0.25)
        total += power * np.clip(dot(n, to_lamp), 0, None) / d2**1.5
    return total


def _frame(scene, pos, rot, rng, noise, lamps, ambient, max_range):
    """One depth frame (HEIGHT, WIDTH) with the sensor's faults, its colour image and its true hits."""
    rays = scanner.pinhole_rays(WIDTH, HEIGHT, FOV)
    dirs = mul(rays, rot.T)
    hits = scanner.cast(scene, pos, dirs, rng)
    keep = scanner.keep_mask(scene, hits, dirs, rng, max_range, (70.0, 88.0), min_range=0.4)
    hit = hits.obj >= 0
    base = np.zeros((len(dirs), 3))
    xyz_true = pos + np.where(hit, hits.t, 0)[:, None] * dirs
    base[hit] = scanner.texture_colors(scene, xyz_true[hit], hits.prim[hit])
    keep &= rng.random(len(keep)) < np.clip(base.max(axis=1) / 0.12, 0.3, 1.0)  # dark surfaces return less
    z = np.where(hit, hits.t, 0) * rays[:, 2]
    if noise > 0:
        err = _depth_error(rng, HEIGHT, WIDTH, noise)
        zn = z + err[:, 0] * (WHITE[0] + WHITE[1] * z * z) * 2 + err[:, 1] * SMOOTH * z * z * 2
        z = np.where(keep, FOCAL_BASELINE / (np.round(FOCAL_BASELINE / np.maximum(zn, 0.1) * 8) / 8), 0)
    depth = np.where(keep, z, 0).reshape(HEIGHT, WIDTH).astype(np.float32)
    rgb = base * _irradiance(xyz_true, hits.normal, dirs, lamps, ambient)[:, None]
    level = np.median(rgb[hit].mean(axis=1)) if hit.any() else 0.4
    exposure = np.clip(0.4 / max(level, 1e-3), 0.5, 3.0) * rng.lognormal(0, 0.1)  # auto-exposure, per frame
    rgb = rgb * exposure * (1 + rng.normal(0, 0.05, 3))  # and white balance
    rgb = (rgb + rng.normal(0, 0.02 * noise, rgb.shape)).reshape(HEIGHT, WIDTH, 3)
    if rng.random() < 0.3:  # motion blur along the image rows or columns
        rgb = ndimage.uniform_filter1d(rgb, int(rng.integers(2, 6)), axis=int(rng.integers(2)))
    sel = np.flatnonzero(hit & keep)
    return depth, rgb, xyz_true[sel], hits.obj[sel]


def generate(
    rng: np.random.Generator,
    *,
    color: bool,
    intensity: bool,
    points_scale: float = 1.0,
    noise: float = 1.0,
    n_points: int = 50_000,
    n_frames: int | None = None,
    misregistration: float = 0.0,
    soft: float = 0.0,
) -> PointCloud:
    """Build a room, film it and fuse the frames; see :func:`lrgseg.synth.generate_scene` for the options.

    ``misregistration`` (metres): a failed loop closure.  From a frame between 40 % and 70 % of the
    walk on, the poses given to the fusion are shifted by this much in a random horizontal direction
    and turned by as much at 3 m, so that surfaces filmed before and after are fused apart, and the
    misplaced copies are annotated as the objects they show.  The room, the camera and every frame
    stay those of the same seed without it.

    ``soft``: upholstery, cushions, mattresses, pillows, curtains and bags get edges rounded to this
    many times their natural radius (2-8 cm at 1; 0 keeps the boxes); the room stays the seed's."""
    o3d = optional_import("open3d", "open3d", "scene kind 'scannet'")
    o3c = o3d.core
    scene, room = build_room(rng)
    for prim in (p for o in scene.objects for p in o.prims):
        prim.rounding = min(prim.rounding * soft, float(prim.size.min()))
    n_frames = int(n_frames or rng.integers(90, 140))
    lamps = _lamps(room, rng)
    ambient, max_range = rng.uniform(0.15, 0.35), rng.uniform(3.5, 4.5)
    shift = rng.integers(-2, 3, 2)  # colour registered a pixel or two off the depth
    f = (WIDTH / 2) / np.tan(np.radians(FOV) / 2)
    intrinsic = o3c.Tensor([[f, 0, WIDTH / 2 - 0.5], [0, f, HEIGHT / 2 - 0.5], [0, 0, 1]], o3c.float64)
    volume = o3d.t.geometry.VoxelBlockGrid(
        ("tsdf", "weight", "color"),
        (o3c.float32, o3c.float32, o3c.float32),
        (1, 1, 3),
        voxel_size=TSDF_VOXEL,
        block_resolution=8,
        block_count=BLOCKS,
    )
    drift_t, drift_r = np.zeros(3), np.zeros(3)
    true_xyz, true_obj = [], []
    path = _camera_path(room, rng, n_frames)
    jump_frame, jump_t, jump_r = _loop_failure(copy.deepcopy(rng), len(path), misregistration)
    for k, (pos, rot) in enumerate(path):
        depth, rgb, xyz, obj = _frame(scene, pos, rot, rng, noise, lamps, ambient, max_range)
        rgb = np.roll(rgb, tuple(shift), axis=(0, 1))
        drift_t += rng.normal(0, 0.002 * noise, 3)
        drift_r += rng.normal(0, 0.0007 * noise, 3)
        off_t, off_r = (jump_t, jump_r) if k >= jump_frame else (0.0, 0.0)
        est_rot = _small_rotation(drift_r + off_r) @ rot
        if k >= jump_frame:  # annotators label the misplaced copy as the object it shows
            xyz = (xyz - pos) @ rot @ est_rot.T + pos + drift_t + off_t
        true_xyz.append(xyz[::3])
        true_obj.append(obj[::3])
        extrinsic = np.eye(4)
        extrinsic[:3, :3] = est_rot.T
        extrinsic[:3, 3] = -est_rot.T @ (pos + drift_t + off_t)
        extrinsic = o3c.Tensor(extrinsic, o3c.float64)
        depth_image = o3d.t.geometry.Image(o3c.Tensor(depth))
        colour_image = o3d.t.geometry.Image(o3c.Tensor(np.clip(rgb, 0, 1).astype(np.float32)))
        blocks = volume.compute_unique_block_coordinates(depth_image, intrinsic, extrinsic, 1.0, max_range)
        volume.integrate(blocks, depth_image, colour_image, intrinsic, extrinsic, 1.0, max_range)
    mesh = volume.extract_triangle_mesh(weight_threshold=MIN_WEIGHT)
    xyz = mesh.vertex.positions.numpy().astype(np.float64)
    if len(xyz) == 0:
        raise LrgsegError("the reconstruction is empty")
    rgb = mesh.vertex.colors.numpy().astype(np.float64)
    order = np.lexsort(xyz.T[::-1])  # the fusion's threads emit vertices in varying order
    xyz, rgb = xyz[order], rgb[order]
    pick = rng.choice(len(xyz), min(len(xyz), max(int(n_points * points_scale), 1)), replace=False)
    pick.sort()
    xyz, rgb = xyz[pick], rgb[pick]
    tree_xyz, tree_obj = np.concatenate(true_xyz), np.concatenate(true_obj)
    dist, idx = cKDTree(tree_xyz).query(xyz, workers=-1)
    obj = np.where(dist < 0.04, tree_obj[idx], -1)
    small = [i for i, o in enumerate(scene.objects) if o.semantic == CLUTTER and rng.random() < UNLABELLED_CLUTTER]
    obj[np.isin(obj, small)] = -1
    inten = None
    if intensity:  # a camera has no intensity: grey from colour, as some converters write it
        inten = rgb.mean(axis=1).astype(np.float32)
    return _labelled_cloud(scene, xyz, obj, rgb if color else None, inten)


def _loop_failure(rng: np.random.Generator, frames: int, size: float) -> tuple[int, np.ndarray, np.ndarray]:
    """(first frame, shift, rotation vector) of a failed loop closure of ``size`` metres (none at 0);
    ``rng`` is a copy, so that the room's own draws stay as they are."""
    if size <= 0:
        return frames, np.zeros(3), np.zeros(3)
    heading = rng.uniform(0, 2 * np.pi)
    yaw = size / 3.0 * rng.choice([-1.0, 1.0])
    shift = size * np.array([np.cos(heading), np.sin(heading), 0.0])
    return int(frames * rng.uniform(0.4, 0.7)), shift, np.array([0.0, 0.0, yaw])


def _small_rotation(v: np.ndarray) -> np.ndarray:
    """The rotation by the small rotation vector ``v`` (Rodrigues)."""
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.eye(3)
    k = v / angle
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx


def _labelled_cloud(scene: Scene, xyz, obj, colors, intensity) -> PointCloud:
    """Like :func:`scanner.to_cloud`, but unannotated points (-1) keep -1 in both fields."""
    cloud = scanner.to_cloud(scene, xyz, np.where(obj >= 0, obj, 0), colors, intensity)
    inst, sem = cloud.fields["instance"], cloud.fields["semantic"]
    annotated = obj >= 0
    uniq, inst_new = np.unique(obj[annotated], return_inverse=True)
    inst[:] = -1
    inst[annotated] = inst_new
    sem[~annotated] = -1
    return cloud
