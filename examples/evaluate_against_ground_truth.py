"""Segment labelled scans in memory and score lrgseg against their ground truth, per scan and on average.

Use this to decide whether lrgseg (and which settings) works on your data before you run it on
everything: it needs a few scans that carry a ground-truth instance field, segments each one with the
given settings and prints the paper's scores (NMI, AMI, ARI, PRC, RCL, mIoU on one point per voxel,
AP, and the same on all points).

    python examples/evaluate_against_ground_truth.py examples/sample_tabletop.ply --gt-field gt_instance
    python examples/evaluate_against_ground_truth.py labelled_scans/ --gt-field instance --csv scores.csv \
        --search beam-ml --method lrgnet

``lrgseg evaluate`` scores files that were already segmented; this script shows the same scores from
Python, with the segmentation in the loop.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from lrgseg import io
from lrgseg.api import segment
from lrgseg.errors import LrgsegError
from lrgseg.features import suggest_voxel_size
from lrgseg.metrics import (
    METRICS,
    evaluate_scan,
    mean_row,
    pair_files,
    print_table,
    table,
    write_csv,
    write_json,
)


def score_scans(
    paths: list[Path],
    *,
    gt_field: str,
    voxel_size: float | None = None,
    search: str = "greedy",
    method: str = "lrgnet",
    seed: int = 0,
) -> list[dict[str, object]]:
    """One score row per scan, then the mean row; segments and scores each scan on the same voxel size."""
    rows = []
    for path in paths:
        cloud = io.read(path)
        if gt_field not in cloud.fields:
            raise LrgsegError(f"{path}: no field {gt_field!r} (fields: {', '.join(cloud.fields)})")
        xyz = cloud.local_xyz()
        size = voxel_size if voxel_size is not None else suggest_voxel_size(xyz[cloud.finite_mask()])
        pred = segment(cloud, voxel_size=size, search=search, method=method, seed=seed)
        rows.append({"scan": path.stem, **evaluate_scan(xyz, cloud.fields[gt_field], pred, size)})
    return rows + [mean_row(rows)]


def main() -> int:
    parser = argparse.ArgumentParser(description="Score lrgseg against ground-truth instance labels.")
    parser.add_argument("inputs", type=Path, nargs="+", help="labelled scans, or folders of them")
    parser.add_argument(
        "--gt-field", default="instance", help="ground-truth instance field (default: instance)"
    )
    parser.add_argument("--voxel-size", type=float, default=None, help="default: lrgseg's choice per scan")
    parser.add_argument("--search", default="greedy")
    parser.add_argument("--method", default="lrgnet")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--csv", type=Path, help="also write the rows as CSV")
    parser.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = parser.parse_args()
    try:
        paths = [gt for item in args.inputs for gt, _ in pair_files(item)]
        rows = score_scans(
            paths,
            gt_field=args.gt_field,
            voxel_size=args.voxel_size,
            search=args.search,
            method=args.method,
            seed=args.seed,
        )
    except LrgsegError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print_table(
        table(
            rows,
            title=f"lrgseg {args.method} ({args.search}) vs {args.gt_field}",
            columns=[*METRICS, "points", "gt_instances", "pred_instances"],
        )
    )
    if args.csv:
        write_csv(rows, args.csv)
    if args.json:
        write_json(rows, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
