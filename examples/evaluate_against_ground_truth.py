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

from lrgseg import Segmenter
from lrgseg.errors import LrgsegError
from lrgseg.evaluation.benchmark import benchmark
from lrgseg.evaluation.report import pair_files, print_table, table, write_csv, write_json
from lrgseg.evaluation.scores import METRICS


def score_scans(paths: list[Path], segmenter: Segmenter, *, gt_field: str) -> list[dict[str, object]]:
    """One score row per scan, then the mean row; each scan is segmented and scored on the same voxels."""
    return benchmark(paths, {"lrgseg": segmenter}, gt_field=gt_field, isolate=False)


def main() -> int:
    parser = argparse.ArgumentParser(description="Score lrgseg against ground-truth instance labels.")
    parser.add_argument("inputs", type=Path, nargs="+", help="labelled scans, or folders of them")
    parser.add_argument("--gt-field", default="instance", help="ground-truth instance field (default: instance)")
    parser.add_argument("--voxel-size", type=float, default=None, help="default: lrgseg's choice per scan")
    parser.add_argument("--search", default="greedy")
    parser.add_argument("--method", default="lrgnet")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--csv", type=Path, help="also write the rows as CSV")
    parser.add_argument("--json", type=Path, help="also write the rows as JSON")
    args = parser.parse_args()
    try:
        paths = [gt for item in args.inputs for gt, _ in pair_files(item)]
        segmenter = Segmenter(voxel_size=args.voxel_size, search=args.search, method=args.method, seed=args.seed)
        rows = score_scans(paths, segmenter, gt_field=args.gt_field)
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
