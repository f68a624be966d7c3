"""The tolerances of the rooms' clean-up after growing (the coplanar merge, then the planes taking
back their points) scored on folders of labelled rooms (docs/experiments/real-rooms.md, "A
development set that reproduces the failure" and "A plane takes back its points").

The clean-up is the pipeline's last step, so each room is grown once (lrgseg's defaults, the
clean-up off) and its labels before it are cached beside the folder; every setting then costs only
the clean-up and the scoring. ``--step`` says whose keywords a setting or grid gives (``merge``:
:func:`~lrgseg.grow.merge.merge_coplanar`, ``reclaim``: :func:`~lrgseg.grow.merge.reclaim_plane_points`;
the other step runs with its defaults)::

    python benchmarks/merge_tolerances.py tune HARD         # a grid on the first half, checked on the second
    python benchmarks/merge_tolerances.py check DEV... --setting '{"max_offset": 0.8}'
    python benchmarks/merge_tolerances.py tune HARD --step reclaim --grid '{"max_angle": [15, 30, 45]}'

Scores are NMI / AMI / ARI / PRC / RCL / mIoU on one point per 0.1 m voxel, mean over rooms.
"""

from __future__ import annotations

import argparse
import itertools
import json
import pickle
from pathlib import Path

import numpy as np

from lrgseg import io
from lrgseg.evaluation.scores import evaluate_scan
from lrgseg.grow.merge import merge_coplanar, reclaim_plane_points
from lrgseg.pipeline import Segmenter

VOXEL = 0.1
KEYS = ("nmi", "ami", "ari", "prc", "rcl", "miou")
#: the first grids of sessions 11 (merge) and 12 (reclaim); the second of each, around its best, was
#: given with --grid (real-rooms.md)
GRIDS = {
    "merge": {
        "max_offset": [0.3, 0.5, 0.8],
        "max_rms": [0.6, 1.0],
        "max_angle": [10, 15, 20],
        "max_colour": [0.12, 0.2],
        "max_gap": [8, 12],
    },
    "reclaim": {
        "max_offset": [0.3, 0.4],
        "min_points": [100, 300, 1000],
        "max_angle": [15, 30],
        "rounds": [3, 6],
    },
}


def pre_merge(folder: Path) -> list[tuple]:
    """(xyz, truth, scan, labels, inverse) of every room, grown without the clean-up (cached)."""
    cache = folder.with_name(folder.name + ".premerge.pkl")
    if cache.exists():
        return pickle.loads(cache.read_bytes())
    rooms = []
    for path in sorted(folder.glob("*.ply")):
        cloud = io.read(path)
        picked = Segmenter(voxel_size=VOXEL).for_cloud(cloud)
        segmenter = Segmenter(picked.options.replace(merge_planes=False))
        prepared = segmenter.prepare(cloud)
        labels = segmenter.segment_scan(prepared.scan)
        finite = prepared.finite
        rooms.append(
            (cloud.xyz[finite], cloud.fields["instance"][finite], prepared.scan, labels, prepared.scan.grid.inverse)
        )
    cache.write_bytes(pickle.dumps(rooms))
    return rooms


def score(rooms: list[tuple], step: str = "merge", **setting) -> np.ndarray:
    """Mean scores of ``rooms`` after the clean-up, ``step`` (merge or reclaim) run with ``setting``."""
    merge, reclaim = (setting, {}) if step == "merge" else ({}, setting)
    rows = [
        evaluate_scan(x, g, reclaim_plane_points(s, merge_coplanar(s, lab, **merge), **reclaim)[inv], VOXEL)
        for x, g, s, lab, inv in rooms
    ]
    return np.array([np.mean([r[k] for r in rows]) for k in KEYS])


def _show(name: str, values: np.ndarray) -> None:
    print(f"{name}: {' / '.join(f'{v:.3f}' for v in values)}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    tune = sub.add_parser("tune", help="the grid on the first half of the rooms, the best checked on the rest")
    tune.add_argument("folder", type=Path)
    tune.add_argument("--grid", type=json.loads, help="JSON: keyword -> values (default: the step's first grid)")
    check = sub.add_parser("check", help="one setting against the default on each folder")
    check.add_argument("folders", type=Path, nargs="+")
    check.add_argument("--setting", type=json.loads, required=True, help="JSON: the step's keywords")
    for command in (tune, check):
        command.add_argument("--step", choices=tuple(GRIDS), default="merge", help="whose keywords (default: merge)")
    args = parser.parse_args()
    if args.command == "check":
        for folder in args.folders:
            rooms = pre_merge(folder)
            _show(f"{folder} default", score(rooms))
            _show(f"{folder} {args.step} {json.dumps(args.setting)}", score(rooms, args.step, **args.setting))
        return
    rooms = pre_merge(args.folder)
    half = len(rooms) // 2
    tuning, checking = rooms[:half], rooms[half:]
    _show("tuning half, default", score(tuning))
    _show("checking half, default", score(checking))
    grid = args.grid or GRIDS[args.step]
    results = []
    for values in itertools.product(*grid.values()):
        setting = dict(zip(grid, values))
        results.append((score(tuning, args.step, **setting), setting))
    results.sort(key=lambda r: -r[0].mean())
    for values, setting in results[:8]:
        _show(f"tuning half, {json.dumps(setting)}", values)
    _show(f"checking half, {json.dumps(results[0][1])}", score(checking, args.step, **results[0][1]))


if __name__ == "__main__":
    main()
