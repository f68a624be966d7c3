"""Train an lrgseg network on your own labelled scans, then segment a scan with it.

Your scans need one instance id per point in a field (``instance`` by default; ``-1`` = unlabelled),
in any format lrgseg reads. Training simulates region growing on them (which points a correct
region would add or remove at every step) and fits the network on those steps; see
``lrgseg.training.train``. A run folder gets ``config.json`` (reproduces the run), ``log.jsonl`` (one line per
epoch) and ``model.pt``.

    python examples/train_on_your_scans.py my_scans/ --field instance --voxel-size 0.05 \
        --validation held_out/ --epochs 20 -o runs/my_model --try-on new_scan.laz

Then segment with it: ``lrgseg segment scan.laz --model runs/my_model/model.pt``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from lrgseg import io, segment
from lrgseg.errors import LrgsegError
from lrgseg.training.train import TrainConfig, train


def main() -> int:
    parser = argparse.ArgumentParser(description="Train lrgseg on labelled scans.")
    parser.add_argument("sources", nargs="+", help="labelled scan files, folders or globs")
    parser.add_argument("-o", "--out", type=Path, default=Path("runs/my_model"), help="run folder")
    parser.add_argument("--field", default="instance", help="ground-truth instance field of the scans")
    parser.add_argument("--voxel-size", type=float, default=0.1, help="voxel size in metres (default 0.1)")
    parser.add_argument("--validation", nargs="*", default=[], help="held-out labelled scans")
    parser.add_argument("--epochs", type=int, default=10)
    parser.add_argument("--device", default="auto")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--max-samples-per-scene",
        type=int,
        default=4000,
        help="growth steps recorded per scan (fewer: faster, rougher)",
    )
    parser.add_argument("--try-on", type=Path, help="segment this scan with the new model and write NAME.lrgseg.EXT")
    args = parser.parse_args()

    config = TrainConfig(
        sources=list(args.sources),
        validation=list(args.validation),
        out=str(args.out),
        epochs=args.epochs,
        device=args.device,
        seed=args.seed,
        field=args.field,
        voxel_size=args.voxel_size,
        max_samples_per_scene=args.max_samples_per_scene,
    )
    try:
        model = train(config)
        print(f"model: {model}")
        if args.try_on:
            cloud = io.read(args.try_on)
            labels = segment(cloud, voxel_size=args.voxel_size, model=model, device=args.device, seed=args.seed)
            target = args.try_on.with_name(f"{args.try_on.stem}.lrgseg{args.try_on.suffix}")
            io.write(cloud, target, labels=labels)
            print(f"{target}: {len(np.unique(labels[labels >= 0]))} instances")
    except LrgsegError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
