"""Where a method loses instances on labelled rooms, and classical growing tuned on the same rooms.

``breakdown`` segments each room as ``lrgseg segment`` would and, for every labelled instance (all
points, not the one-per-voxel protocol), finds its best-matching segment: best IoU, share of the
instance it covers (low: split into pieces) and its purity (low: swallowed by a larger segment),
grouped by semantic class and by size.  ``tune`` grid-searches the smoothness baseline (PCL
RegionGrowing semantics) on the rooms, scored by the protocol at 0.1 m, as the hidden rooms'
PCL figures were tuned on them::

    python benchmarks/room_breakdown.py breakdown DEV [--options '{"model": "rooms"}']
    python benchmarks/room_breakdown.py tune DEV
"""

from __future__ import annotations

import argparse
import itertools
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from lrgseg.baselines import run_baseline
from lrgseg.evaluation.scores import evaluate_scan
from lrgseg.io import read
from lrgseg.pipeline import Segmenter
from lrgseg.synth.semantics import SEMANTIC_CLASSES

METRICS = ("nmi", "ami", "ari", "prc", "rcl", "miou")
SIZES = ((0, 200), (200, 1000), (1000, 5000), (5000, None))


def matches(gt: np.ndarray, pred: np.ndarray, semantic: np.ndarray) -> list[dict]:
    """Per labelled instance: its class, size, best IoU, pieces (segments holding >= 10 % of it) and
    the cover and purity of the best-IoU segment."""
    pred_sizes = dict(zip(*np.unique(pred, return_counts=True)))
    out = []
    for label in np.unique(gt[gt >= 0]):
        mine = gt == label
        size = int(mine.sum())
        ids, counts = np.unique(pred[mine], return_counts=True)
        best = {"iou": 0.0, "cover": 0.0, "purity": 0.0}
        for segment, common in zip(ids, counts):
            if segment < 0:
                continue
            iou = common / (size + pred_sizes[segment] - common)
            if iou > best["iou"]:
                best = {"iou": iou, "cover": common / size, "purity": common / pred_sizes[segment]}
        classes = semantic[mine][semantic[mine] >= 0]
        name = SEMANTIC_CLASSES[int(np.bincount(classes).argmax())] if len(classes) else "unlabelled"
        out.append({"class": name, "points": size, "pieces": int((counts >= 0.1 * size).sum()), **best})
    return out


def _row(name: str, rows: list[dict]) -> str:
    mean = {k: np.mean([r[k] for r in rows]) for k in ("iou", "pieces", "cover", "purity")}
    recall = np.mean([r["iou"] > 0.5 for r in rows])
    return (
        f"{name:12s} {len(rows):4d} {mean['iou']:6.3f} {recall:6.3f} {mean['pieces']:6.2f} "
        f"{mean['cover']:6.2f} {mean['purity']:6.2f}"
    )


def breakdown(folder: Path, options: dict) -> None:
    segmenter = Segmenter(**{"voxel_size": 0.1, **options})
    rows = []
    for path in sorted(folder.glob("*.ply")):
        cloud = read(path)
        pred = segmenter.segment(cloud)
        rows += matches(cloud.fields["instance"], pred, cloud.fields["semantic"])
    print(f"{'class':12s} {'n':>4s} {'mIoU':>6s} {'RCL':>6s} {'pieces':>6s} {'cover':>6s} {'purity':>6s}")
    by_class = defaultdict(list)
    for r in rows:
        by_class[r["class"]].append(r)
    for name, group in sorted(by_class.items(), key=lambda kv: -sum(r["points"] for r in kv[1])):
        print(_row(name, group))
    for low, high in SIZES:
        group = [r for r in rows if r["points"] >= low and (high is None or r["points"] < high)]
        print(_row(f"{low}-{high or ''} pts", group))
    print(_row("all", rows))


def tune(folder: Path) -> None:
    prepared = []
    for path in sorted(folder.glob("*.ply")):
        cloud = read(path)
        prep = Segmenter(method="smoothness", voxel_size=0.1).prepare(cloud)
        prepared.append((cloud.local_xyz()[prep.finite], cloud.fields["instance"][prep.finite], prep.scan))
    results = []
    grid = itertools.product((5, 8, 10, 15, 20, 30), (0.05, 0.1, 1.0), (15, 30), (15, 30))
    for angle, curvature, normals_k, neighbors_k in grid:
        params = {"angle": angle, "curvature": curvature, "normals_k": normals_k, "neighbors_k": neighbors_k}
        scores = [
            [
                evaluate_scan(xyz, gt, scan.grid.expand(run_baseline("smoothness", scan, **params)), 0.1)[k]
                for k in METRICS
            ]
            for xyz, gt, scan in prepared
        ]
        mean = np.mean(scores, axis=0)
        results.append((float(mean.mean()), params, mean))
        print(json.dumps(params), " ".join(f"{v:.3f}" for v in mean), f"mean {mean.mean():.3f}", flush=True)
    best = max(results, key=lambda r: r[0])
    print("best by the mean of the six:", json.dumps(best[1]), " / ".join(f"{v:.3f}" for v in best[2]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    one = commands.add_parser("breakdown")
    one.add_argument("folder", type=Path)
    one.add_argument("--options", default="{}", help="Segmenter options as JSON (default: lrgseg's defaults)")
    grid = commands.add_parser("tune")
    grid.add_argument("folder", type=Path)
    args = parser.parse_args()
    if args.command == "breakdown":
        breakdown(args.folder, json.loads(args.options))
    else:
        tune(args.folder)


if __name__ == "__main__":
    main()
