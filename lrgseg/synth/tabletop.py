"""Table-top scenes seen by a Kinect-like RGB-D camera, after the mOSD scans.

A table (sometimes with the floor and a wall behind it) holds 1-12 boxes, cylinders, balls and bowls,
standing, lying, touching side by side and stacked, often in similar colours, viewed from 0.55-1.0 m
looking down 30-60 degrees. The camera is a 640x480 pinhole with a 57 degree horizontal field of view;
depth noise grows with z^2 (1.5 mm at 1 m, mostly spatially correlated), depth is quantised the way a
structured-light disparity is,
surfaces at grazing angles and points the projector cannot see (it sits 7.5 cm beside the camera) are
lost, and the cloud is thinned to the first point of each 5 mm voxel as the mOSD scans were.

The ``clutter`` variant (:data:`CLUTTER`) crowds 8-24 objects on the table, a third of them flat
(books, boards, lids and plates 0.8-4 cm thick), mostly touching a neighbour and often in near copies
of its colour: mOSD's cluttered scenes, where a flat object's top has the table's normal and only a
small step and its colour set it apart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from lrgseg.cloud import PointCloud

from . import scanner
from .semantics import BOWL, BOX, CYLINDER, FLOOR, SPHERE, TABLE, WALL
from .shapes import (
    Scene,
    box,
    cylinder,
    dot,
    footprint,
    mul,
    overlaps,
    palette,
    random_color,
    rot_y,
    rot_z,
    sphere,
)

FOCAL_BASELINE = 580.0 * 0.075  # Kinect focal length (px) times projector baseline (m)
WHITE = (0.0007, 0.0004)  # independent depth error: a + b z^2 (m)
SMOOTH = 0.0012  # spatially correlated depth error: SMOOTH z^2 (m)


@dataclass(frozen=True)
class Crowding:
    """How objects are chosen and placed: counts, the share of flat ones, layout odds, colour copies."""

    n_objects: tuple[int, int] = (1, 12)
    flat: float = 0.0  #: chance an object is flat (a book, board, lid or plate)
    modes: tuple[float, float, float] = (0.5, 0.3, 0.2)  #: odds of free-standing, touching, stacked
    similar: float = 0.3  #: chance an object's colour is a near copy of the previous object's
    spread: float = 1.0  #: scales the area objects are placed in


TABLETOP = Crowding()
CLUTTER = Crowding(n_objects=(8, 24), flat=0.35, modes=(0.2, 0.6, 0.2), similar=0.5, spread=1.4)


@dataclass
class _Placed:
    poly: np.ndarray
    z0: float
    z1: float
    yaw: float
    half: np.ndarray  # footprint half extents in its yaw frame
    flat_top: bool


def _object_color(rng: np.random.Generator, prev: np.ndarray | None, similar: float) -> dict:
    """Palette and texture of one object; with chance ``similar`` a near copy of the previous object's colour.

    The base colour fills about half the cells, the rest are print colours, in blocky (packaging)
    or smooth (painted, glossy) patterns from 1 to 6 cm.
    """
    if prev is not None and rng.random() < similar:
        base = np.clip(prev + rng.normal(0, 0.04, 3), 0, 1)
    else:
        base = random_color(rng)
    k = int(rng.integers(1, 5))
    pal = np.vstack([np.repeat(base[None], k, axis=0), [random_color(rng) for _ in range(k)]])
    return {
        "palette": pal,
        "texture": float(rng.uniform(0.01, 0.06)),
        "smooth": bool(rng.random() < 0.4),
        "mix": float(rng.choice([0.0, rng.uniform(0.3, 0.9)])),
    }


def _shape(rng: np.random.Generator, flat: float) -> tuple[str, np.ndarray, float]:
    """A random object: kind, footprint half extents (in its yaw frame) and height.

    With chance ``flat`` it is a flat box (book, board) or disc (lid, plate) 0.8-4 cm thick."""
    if flat and rng.random() < flat:
        height = float(np.exp(rng.uniform(np.log(0.008), np.log(0.04))))
        if rng.random() < 0.7:
            return "box", np.exp(rng.uniform(np.log(0.03), np.log(0.16), 2)), height
        r = rng.uniform(0.04, 0.12)
        return "cylinder", np.array([r, r]), height
    kind = rng.choice(["box", "cylinder", "lying_cylinder", "sphere", "bowl"], p=[0.5, 0.25, 0.08, 0.07, 0.1])
    if kind == "box":
        dims = np.exp(rng.uniform(np.log(0.04), np.log(0.3), 3))
        pose = rng.choice(["standing", "lying", "any"])
        dims = np.sort(dims)
        if pose == "standing":
            dims = dims[[0, 1, 2]]
        elif pose == "lying":
            dims = dims[[2, 1, 0]]
        else:
            dims = rng.permutation(dims)
        return "box", dims[:2] / 2, float(dims[2])
    if kind in ("cylinder", "lying_cylinder"):
        r, h = rng.uniform(0.025, 0.07), rng.uniform(0.06, 0.28)
        if kind == "cylinder":
            return kind, np.array([r, r]), h
        return kind, np.array([h / 2, r]), 2 * r
    r = rng.uniform(0.03, 0.08) if kind == "sphere" else rng.uniform(0.06, 0.12)
    return str(kind), np.array([r, r]), r if kind == "bowl" else 2 * r


def _add_object(scene: Scene, rng, kind: str, half: np.ndarray, height: float, xy, z0: float, yaw: float, colour):
    sem = {"box": BOX, "cylinder": CYLINDER, "lying_cylinder": CYLINDER, "sphere": SPHERE, "bowl": BOWL}[kind]
    look = dict(colour)
    obj = scene.add(sem, look.pop("palette"), rng, returns=float(rng.uniform(0.97, 1.0)), **look)
    c = np.array([xy[0], xy[1], z0 + height / 2])
    if kind == "box":
        obj.prims.append(box(c, [half[0], half[1], height / 2], yaw))
    elif kind == "cylinder":
        obj.prims.append(cylinder(c, half[0], height / 2))
    elif kind == "lying_cylinder":
        obj.prims.append(cylinder(c, half[1], half[0], rot=rot_z(yaw) @ rot_y(np.pi / 2)))
    elif kind == "sphere":
        obj.prims.append(sphere(c, half[0]))
    else:
        obj.prims.append(sphere([xy[0], xy[1], z0 + half[0]], half[0], bowl=True))


def _layout(scene: Scene, rng: np.random.Generator, n: int, region: np.ndarray, crowding: Crowding) -> None:
    """Place ``n`` objects free-standing, touching a neighbour side by side, or stacked on a box."""
    placed: list[_Placed] = []
    prev_colour = None
    for _ in range(n):
        kind, half, height = _shape(rng, crowding.flat)
        mode = rng.choice(["free", "touch", "stack"], p=list(crowding.modes)) if placed else "free"
        for _try in range(30):
            yaw = rng.uniform(0, np.pi)
            z0 = 0.0
            if mode == "free":
                xy = rng.uniform(-region, region)
            else:
                anchor = placed[int(rng.integers(len(placed)))]
                if mode == "stack":
                    if not anchor.flat_top or kind == "lying_cylinder":
                        mode = "free"
                        continue
                    z0 = anchor.z1
                    yaw = anchor.yaw + rng.choice([0.0, rng.uniform(-0.5, 0.5)])
                    lim = np.maximum(anchor.half - half * 0.5, 0)
                    off = rng.uniform(-lim, lim)
                else:
                    yaw = anchor.yaw if kind != "lying_cylinder" else anchor.yaw + rng.choice([0, np.pi / 2])
                    axis = int(rng.integers(2))
                    side = rng.choice([-1.0, 1.0])
                    gap = rng.uniform(0.0005, 0.004)
                    rel = yaw - anchor.yaw
                    along = abs(np.cos(rel)) * half[axis] + abs(np.sin(rel)) * half[1 - axis]
                    off = np.zeros(2)
                    off[axis] = side * (anchor.half[axis] + along + gap)
                    off[1 - axis] = rng.uniform(-0.5, 0.5) * anchor.half[1 - axis]
                    z0 = anchor.z0
                xy = anchor.poly.mean(axis=0) + rot_z(anchor.yaw)[:2, :2] @ off
            poly = footprint(xy, half, yaw)
            if any(p.z0 < z0 + height and z0 < p.z1 and overlaps(poly, p.poly, 0.0003) for p in placed):
                continue
            colour = _object_color(rng, prev_colour, crowding.similar)
            _add_object(scene, rng, kind, half, height, xy, z0, yaw, colour)
            prev_colour = colour["palette"][0]
            placed.append(_Placed(poly, z0, z0 + height, yaw, half, kind == "box"))
            break


def _camera(rng: np.random.Generator, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera centre and rotation (columns: right, down, forward in world) looking at ``target``."""
    dist, el, az = rng.uniform(0.55, 1.0), np.radians(rng.uniform(30, 60)), np.radians(rng.uniform(-35, 35))
    c = target + dist * np.array([np.cos(el) * np.sin(az), -np.cos(el) * np.cos(az), np.sin(el)])
    f = (target - c) / np.linalg.norm(target - c)
    right = np.cross(f, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    roll = np.radians(rng.normal(0, 2.5))
    right, down = np.cos(roll) * right + np.sin(roll) * down, -np.sin(roll) * right + np.cos(roll) * down
    return c, np.column_stack([right, down, f])


def _surroundings(scene: Scene, rng: np.random.Generator, near: float, far: float) -> None:
    """The table (one instance) from ``near`` m in front of the scene centre to ``far`` m behind it,
    and sometimes the floor below and a wall behind the table."""
    x0, x1, th = -rng.uniform(0.5, 1.1), rng.uniform(0.5, 1.1), rng.uniform(0.02, 0.05)
    tcol = random_color(rng, sat=(0.0, 0.25), val=(0.55, 0.95), hue=rng.uniform(0.05, 0.15))
    table = scene.add(TABLE, palette(rng, tcol, 4, 0.025), rng, texture=rng.uniform(0.01, 0.08), mix=0.4, smooth=True)
    table.prims.append(box([(x0 + x1) / 2, (far - near) / 2, -th / 2], [(x1 - x0) / 2, (far + near) / 2, th / 2]))
    height = rng.uniform(0.7, 0.8)
    if rng.random() < 0.6:
        fcol = random_color(rng, sat=(0.0, 0.4), val=(0.2, 0.7))
        floor = scene.add(FLOOR, palette(rng, fcol, 3, 0.03), rng, texture=0.1, mix=0.5, smooth=True)
        floor.prims.append(box([0, 0, -height - 0.05], [4, 4, 0.05]))
    if rng.random() < 0.5:
        wcol = random_color(rng, sat=(0.0, 0.2), val=(0.6, 0.95))
        wall = scene.add(WALL, palette(rng, wcol, 3, 0.015), rng, texture=0.2, mix=0.6, smooth=True)
        y = far + rng.uniform(0.0, 0.1)
        wall.prims.append(box([0, y + 0.05, 0.5 - height], [4, 0.05, 1.5]))


def _depth_error(rng: np.random.Generator, h: int, w: int, noise: float) -> np.ndarray:
    """Per-pixel standard-normal depth errors (h*w, 2): independent, and smooth over ~16 pixels.

    A structured-light camera matches disparity over a window, so most of its z^2 error is correlated
    between neighbouring pixels: a global sigma of 1.5 mm at 1 m, yet planes look locally flatter
    (mOSD table patches: ~0.9 mm at 0.7 m, ~1.1 mm at 1.3 m), which WHITE and SMOOTH reproduce.
    """
    if noise == 0:
        return np.zeros((h * w, 2))
    coarse = rng.normal(0, 1, (h // 16 + 2, w // 16 + 2))
    smooth = ndimage.zoom(coarse, 16, order=1)[:h, :w].ravel()
    return np.column_stack([rng.normal(0, 1, h * w), smooth]) * noise


def generate(
    rng: np.random.Generator,
    *,
    color: bool,
    intensity: bool,
    points_scale: float = 1.0,
    noise: float = 1.0,
    n_objects: int | None = None,
    frame: str = "camera",
    voxel: float | None = 0.005,
    crowding: Crowding = TABLETOP,
) -> PointCloud:
    """Build and scan one table-top scene; see :func:`lrgseg.synth.generate_scene` for the options."""
    scene = Scene()
    cam, rcam = _camera(rng, np.array([*rng.normal(0, 0.05, 2), 0.05]))
    # the camera stands in front of the table's near edge (or at most 10 cm over it), like mOSD's tripod
    near = rng.uniform(0.2, max(0.25, 0.1 - cam[1]))
    far = rng.uniform(0.3, 1.0)
    _surroundings(scene, rng, near, far)
    region = np.array([rng.uniform(0.1, 0.35), rng.uniform(0.08, max(0.1, min(0.25, near - 0.05, far - 0.05)))])
    region = region * crowding.spread
    low, high = crowding.n_objects
    n = int(rng.integers(low, high + 1)) if n_objects is None else int(n_objects)
    _layout(scene, rng, n, region, crowding)

    width, height = (np.array([640, 480]) * np.sqrt(points_scale)).round().astype(int)
    dirs = mul(scanner.pinhole_rays(int(width), int(height), 57.0), rcam.T)
    hits = scanner.cast(scene, cam, dirs, rng)
    keep = scanner.keep_mask(scene, hits, dirs, rng, rng.uniform(1.25, 1.8), (65.0, 85.0), min_range=0.45)
    err = _depth_error(rng, int(height), int(width), noise)[keep]
    hits, dirs = hits.select(keep), dirs[keep]
    t = hits.t
    if noise > 0:
        z = t * mul(dirs, rcam[:, 2])
        zn = z + err[:, 0] * (WHITE[0] + WHITE[1] * z * z) + err[:, 1] * SMOOTH * z * z
        zn = FOCAL_BASELINE / (np.round(FOCAL_BASELINE / zn * 8) / 8)  # disparity in 1/8 pixel steps
        t = t * zn / z
    xyz = cam + t[:, None] * dirs
    if voxel:  # thinned after the noise, as a real scan is
        sel = scanner.voxel_first(xyz, voxel / np.sqrt(points_scale))
        xyz, dirs, hits = xyz[sel], dirs[sel], hits.select(sel)
    # the projector 7.5 cm to the camera's side must light a point for the camera to measure it
    proj = cam + 0.075 * rcam[:, 0]
    to_pt = xyz - proj
    dist = np.sqrt(dot(to_pt, to_pt))
    lit = scanner.cast(scene, proj, to_pt / dist[:, None], rng).t > dist - 0.01
    xyz, dirs, hits = xyz[lit], dirs[lit], hits.select(lit)

    colors = None
    if color:
        base = scanner.texture_colors(scene, xyz, hits.prim)
        light = np.array([*rng.normal(0, 0.4, 2), 1.0])
        rgb = scanner.shade(base, hits.normal, dirs, light / np.linalg.norm(light), rng.uniform(0.35, 0.6))
        rgb = rgb * rng.uniform(0.9, 1.25) * (1 + rng.normal(0, 0.04, 3))  # exposure, white balance
        colors = rgb + rng.normal(0, 0.015 * noise, rgb.shape)
    inten = scanner.lidar_intensity(scene, hits, dirs, rng, noise) if intensity else None
    if frame == "camera":
        xyz = mul(xyz - cam, rcam)
    elif frame != "world":
        raise ValueError(f"frame must be 'camera' or 'world', not {frame!r}")
    return scanner.to_cloud(scene, xyz, hits.obj, colors, inten)
