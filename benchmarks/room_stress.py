"""Stressed copies of labelled room scans, to test whether a fault real scans have and the generator's
rooms lack is what makes the network lose to classical growing on real rooms (issue 17).

Each fault is applied after the fact to every ``.ply`` of a folder, seeded by the file's name, and
written with the same ``instance`` and ``semantic`` fields to a new folder::

    python benchmarks/room_stress.py texture DEV OUT      # printed patterns on 60 % of the objects
    python benchmarks/room_stress.py holes DEV OUT        # unseen upper walls, blobs of missing surface
    python benchmarks/room_stress.py warp DEV OUT         # smooth 1.5 cm waviness of every surface
    python benchmarks/room_stress.py warp DEV OUT --amplitude 0.04
    python benchmarks/room_stress.py ghost DEV OUT        # half the room's surfaces doubled, 2-5 cm off
    python benchmarks/room_stress.py thin DEV OUT --share 0.4   # 40 % of the points: a 2.5x larger room
    python benchmarks/room_stress.py decimate DEV OUT --share 0.15  # flat areas thinned to 15 %, detail kept
    python benchmarks/room_stress.py turn DEV OUT [--tilt 3]   # walls 15-75 degrees off the grid's axes

then ``lrgseg bench OUT --methods lrgnet,smoothness --voxel-size 0.1 --score-voxel-size 0.1``.
"""

from __future__ import annotations

import argparse
import zlib
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from lrgseg.cloud import PointCloud
from lrgseg.io import read, write

KEPT_FIELDS = ("instance", "semantic")


def texture(cloud: PointCloud, rng: np.random.Generator, *, share: float = 0.6, contrast: float = 0.25) -> PointCloud:
    """Each labelled object, with probability ``share``, printed with 2-4 colours in cells (or stripes)
    of 3-30 cm in a random orientation, up to ``contrast`` from its own colour (mostly brightness):
    fabrics, posters, wood and book spines."""
    xyz = cloud.local_xyz()
    colors = cloud.colors.astype(np.float64)
    scale = 255.0 if colors.max() > 1.5 else 1.0
    colors = colors / scale
    instance = cloud.fields["instance"]
    for label in np.unique(instance):
        if rng.random() > share:
            continue
        mine = instance == label
        cell, amplitude, n_colours = rng.uniform(0.03, 0.3), rng.uniform(0.05, contrast), rng.integers(2, 5)
        offsets = rng.normal(0, 1, (n_colours, 3)) * 0.3 + rng.normal(0, 1, (n_colours, 1))
        offsets *= amplitude / np.abs(offsets).max()
        local = xyz[mine] @ np.linalg.qr(rng.normal(size=(3, 3)))[0] / cell
        if rng.random() < 0.3:
            key = np.floor(local[:, 0]).astype(np.int64)
        else:
            key = np.floor(local).astype(np.int64) @ np.array([73856093, 19349663, 83492791])
        colors[mine] += offsets[np.abs(key) % n_colours]
    return _with(cloud, cloud.xyz, (np.clip(colors, 0, 1) * scale).astype(cloud.colors.dtype))


def holes(cloud: PointCloud, rng: np.random.Generator, *, blobs: tuple[int, int] = (15, 40)) -> PointCloud:
    """In 70 % of the rooms everything above 1.6-2.4 m is gone (a hand-held camera rarely films the
    upper walls and ceiling), and 15-40 blobs of surface 0.15-0.5 m in radius are missing."""
    xyz = cloud.local_xyz()
    keep = np.ones(len(xyz), dtype=bool)
    if rng.random() < 0.7:
        keep &= xyz[:, 2] < xyz[:, 2].min() + rng.uniform(1.6, 2.4)
    tree = cKDTree(xyz)
    for centre in rng.choice(len(xyz), rng.integers(blobs[0], blobs[1] + 1), replace=False):
        keep[tree.query_ball_point(xyz[centre], rng.uniform(0.15, 0.5))] = False
    return _with(cloud, cloud.xyz[keep], cloud.colors[keep], keep)


def warp(cloud: PointCloud, rng: np.random.Generator, *, amplitude: float = 0.015) -> PointCloud:
    """Every point moved by a smooth field of six plane waves (wavelengths 0.3-1.5 m, random directions,
    up to ``amplitude`` each): uneven walls, sagging cushions, a reconstruction's warps."""
    xyz = cloud.local_xyz()
    shift = np.zeros_like(xyz)
    for _ in range(6):
        wave, direction = rng.normal(size=3), rng.normal(size=3)
        wave, direction = wave / np.linalg.norm(wave), direction / np.linalg.norm(direction)
        phase = 2 * np.pi * xyz @ wave / rng.uniform(0.3, 1.5) + rng.uniform(0, 2 * np.pi)
        shift += direction * rng.uniform(0.3, 1.0) * amplitude * np.sin(phase)[:, None]
    return _with(cloud, cloud.xyz + shift, cloud.colors)


def ghost(cloud: PointCloud, rng: np.random.Generator) -> PointCloud:
    """On one side of a random vertical plane through the room, half the points appear a second time
    2-5 cm away (one random shift): a misregistered stretch of the camera path that loop closure missed,
    fused as a second layer of every surface there."""
    xyz = cloud.local_xyz()
    side = rng.normal(size=3)
    side[2] = 0
    doubled = np.flatnonzero(((xyz - xyz.mean(axis=0)) @ side > 0) & (rng.random(len(xyz)) < 0.5))
    shift = rng.normal(size=3)
    shift *= rng.uniform(0.02, 0.05) / np.linalg.norm(shift)
    rows = np.concatenate([np.arange(len(xyz)), doubled])
    moved = cloud.xyz[rows].copy()
    moved[len(xyz) :] += shift
    return _with(cloud, moved, cloud.colors[rows], rows)


def thin(cloud: PointCloud, rng: np.random.Generator, *, share: float = 0.4) -> PointCloud:
    """A random ``share`` of the points: the same 50,000-point budget spread over a room 1 / ``share``
    times larger in surface, as the large rooms of a real set are."""
    keep = rng.random(len(cloud)) < share
    return _with(cloud, cloud.xyz[keep], cloud.colors[keep], keep)


def decimate(cloud: PointCloud, rng: np.random.Generator, *, share: float = 0.15) -> PointCloud:
    """Flat areas thinned to ``share`` of their points, creases, edges and small objects kept: the
    vertex density of a quadric-decimated mesh (ScanNet's annotated meshes), which spends its vertices
    where the surface bends. A point's chance to stay rises with its surface variation over its 32
    nearest neighbours, from ``share`` on a plane to 1 at 0.04 (a sharp crease)."""
    xyz = cloud.local_xyz()
    _, near = cKDTree(xyz).query(xyz, k=32)
    local = xyz[near] - xyz[near].mean(axis=1, keepdims=True)
    eigenvalues = np.linalg.eigvalsh(np.einsum("nki,nkj->nij", local, local))
    variation = eigenvalues[:, 0] / np.maximum(eigenvalues.sum(axis=1), 1e-12)
    chance = share + (1 - share) * np.minimum(variation / 0.04, 1)
    keep = rng.random(len(xyz)) < chance
    return _with(cloud, cloud.xyz[keep], cloud.colors[keep], keep)


def turn(cloud: PointCloud, rng: np.random.Generator, *, tilt: float = 0.0) -> PointCloud:
    """The room turned about its vertical axis by 15-75 degrees (its walls off the voxel grid's axes,
    as a scan's are unless it was aligned) and tipped by up to ``tilt`` degrees (a reconstruction whose
    gravity was estimated, not measured)."""
    xyz = cloud.local_xyz()
    centre = xyz.mean(axis=0)
    yaw = np.radians(rng.uniform(15, 75))
    c, s = np.cos(yaw), np.sin(yaw)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    if tilt:
        axis = np.array([*rng.normal(size=2), 0.0])
        axis /= np.linalg.norm(axis)
        angle = np.radians(rng.uniform(-tilt, tilt))
        k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        rot = (np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k) @ rot
    return _with(cloud, (xyz - centre) @ rot.T + centre + (cloud.xyz[0] - xyz[0]), cloud.colors)


def _with(cloud: PointCloud, xyz: np.ndarray, colors: np.ndarray, keep: np.ndarray | None = None) -> PointCloud:
    """A cloud of ``xyz`` and ``colors`` with the source's label fields (of the ``keep`` points, a mask or rows)."""
    fields = {name: cloud.fields[name] if keep is None else cloud.fields[name][keep] for name in KEPT_FIELDS}
    return PointCloud.from_arrays(xyz, colors=colors, **fields)


FAULTS = {
    "texture": texture,
    "holes": holes,
    "warp": warp,
    "ghost": ghost,
    "thin": thin,
    "decimate": decimate,
    "turn": turn,
}
OPTIONS = {"amplitude": "warp", "share": ("thin", "decimate"), "tilt": "turn"}  #: each fault's own option


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("fault", choices=sorted(FAULTS))
    parser.add_argument("source", type=Path, help="a folder of labelled .ply rooms (lrgseg synth scannet)")
    parser.add_argument("out", type=Path)
    parser.add_argument("--amplitude", type=float, help="warp only: the waves' amplitude in metres (0.015)")
    parser.add_argument(
        "--share",
        type=float,
        help="thin: the share of the points kept (0.4); decimate: the share kept on flat areas (0.15)",
    )
    parser.add_argument("--tilt", type=float, help="turn only: the largest tip off vertical in degrees (0)")
    args = parser.parse_args()
    options = {name: getattr(args, name) for name in OPTIONS if getattr(args, name) is not None}
    for name in options:
        if args.fault not in OPTIONS[name]:
            parser.error(f"--{name} is not an option of {args.fault}")
    args.out.mkdir(parents=True, exist_ok=True)
    for path in sorted(args.source.glob("*.ply")):
        rng = np.random.default_rng([zlib.crc32(path.name.encode()), zlib.crc32(args.fault.encode())])
        stressed = FAULTS[args.fault](read(path), rng, **options)
        write(stressed, args.out / path.name)
        print(f"{path.name}: {len(stressed):,} points", flush=True)


if __name__ == "__main__":
    main()
