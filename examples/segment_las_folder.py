"""Segment every LAS/LAZ tile of a folder from Python and write labelled copies to another folder.

Each output keeps everything of its input (header, VLRs, CRS, scales, offsets, raw integer X/Y/Z,
every dimension) and adds the labels as an int32 LAS 1.4 Extra Bytes field (``ClusterID`` by default,
PDAL's name; ``-1`` = no instance). Tiles are segmented one at a time, so memory stays at one tile.

    python examples/segment_las_folder.py tiles/ -o labelled/ --voxel-size 0.3
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from lrgseg import Segmenter, io
from lrgseg.errors import LrgsegError


def segment_folder(
    folder: Path,
    out_dir: Path,
    *,
    field: str = "ClusterID",
    voxel_size: float | None = None,
    search: str = "greedy",
    method: str = "lrgnet",
    seed: int = 0,
    force: bool = False,
) -> list[tuple[Path, int, int, float]]:
    """Segment ``folder/*.las|*.laz`` into ``out_dir``; one (output, points, instances, seconds) per tile.

    One :class:`~lrgseg.Segmenter` serves every tile, so the network is loaded once."""
    segmenter = Segmenter(voxel_size=voxel_size, search=search, method=method, seed=seed)
    tiles = sorted(p for p in folder.iterdir() if p.suffix.lower() in (".las", ".laz"))
    if not tiles:
        raise LrgsegError(f"{folder}: no .las or .laz files")
    out_dir.mkdir(parents=True, exist_ok=True)
    done = []
    for tile in tiles:
        target = out_dir / tile.name
        if target.exists() and not force:
            raise LrgsegError(f"{target}: exists (use --force to replace it)")
        start = time.perf_counter()
        cloud = io.read(tile)
        labels = segmenter.segment(cloud)
        io.write(cloud, target, labels=labels, field=field)
        instances = len(np.unique(labels[labels >= 0]))
        done.append((target, len(cloud), instances, time.perf_counter() - start))
    return done


def main() -> int:
    parser = argparse.ArgumentParser(description="Segment a folder of LAS/LAZ tiles with lrgseg.")
    parser.add_argument("folder", type=Path, help="folder with .las/.laz tiles")
    parser.add_argument("-o", "--output", type=Path, required=True, help="folder for the labelled tiles")
    parser.add_argument("--field", default="ClusterID", help="label field name (default: ClusterID)")
    parser.add_argument("--voxel-size", type=float, default=None, help="voxel size in file units (default: auto)")
    parser.add_argument("--search", default="greedy")
    parser.add_argument("--method", default="lrgnet", help="lrgnet (default) or a classical baseline")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--force", action="store_true", help="replace existing outputs")
    args = parser.parse_args()
    try:
        results = segment_folder(
            args.folder,
            args.output,
            field=args.field,
            voxel_size=args.voxel_size,
            search=args.search,
            method=args.method,
            seed=args.seed,
            force=args.force,
        )
    except LrgsegError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for target, points, instances, seconds in results:
        print(f"{target}: {points} points, {instances} instances, {seconds:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
