"""How far tiles move the labels: one pass against tiled runs of the same merge, on every point.

Builds a merge from copies of a real LAS/LAZ sample (default: autzen_trim.laz tiled 4 x 3, 1.32 M
points), segments it once in one pass and once per tiling with the command line's defaults
otherwise, and prints each tiled run's agreement with the one pass (ARI, NMI, mIoU on every point,
and ARI off the ground: the classified ground is one instance by default, the same in both) beside
its wall and CPU time, in one run.

    python benchmarks/tile_agreement.py --tiles 600,1200,1200:240,2400 --work /tmp/agreement
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import laspy
import numpy as np
from merge_scaling import SAMPLE, run_measured

from lrgseg.classes import GROUND
from lrgseg.evaluation.scores import scores
from lrgseg.pipeline import DEFAULT_BUFFER_FRACTION
from lrgseg.scale.merge import tile_copies


def read(path: Path, field: str) -> np.ndarray:
    with laspy.open(path) as reader:
        return np.concatenate([np.asarray(p[field]) for p in reader.chunk_iterator(1 << 20)])


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tiles", default="1200,2400", help="Comma-separated SIZE or SIZE:BUFFER (file units).")
    parser.add_argument("--copies", default="4x3", help="The merge: NX x NY copies of the sample.")
    parser.add_argument("--method", default="lrgnet")
    parser.add_argument("--sample", type=Path, default=SAMPLE)
    parser.add_argument("--work", type=Path, required=True, help="Folder for the merge and outputs.")
    parser.add_argument("--extra", default="", help="Extra lrgseg segment options, e.g. '--no-ground-instance'.")
    args = parser.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    nx, ny = (int(v) for v in args.copies.split("x"))
    merge = args.work / f"merge_{nx}x{ny}.laz"
    if not merge.exists():
        tile_copies(args.sample, merge, nx, ny)
    lrgseg = str(Path(sys.executable).parent / "lrgseg")

    def run(name: str, options: list[str]) -> tuple[np.ndarray, float, float]:
        out = args.work / f"{merge.stem}.{name}.laz"
        command = [lrgseg, "segment", str(merge), "-o", str(out), "--method", args.method, "-f", "-q", *options]
        wall, cpu, _, code = run_measured(command)
        if code:
            raise SystemExit(f"{name}: lrgseg failed with exit status {code}")
        return read(out, "instance"), wall, cpu

    whole, wall, cpu = run("whole", ["--tile-size", "0", *args.extra.split()])
    off_ground = read(merge, "classification") != GROUND
    print(f"{len(whole):,} points, {args.method}; one pass: {wall:.1f} s wall, {cpu:.1f} CPU s")
    print(
        f"{'tile':>6} {'buffer':>7} {'ARI':>7} {'NMI':>7} {'mIoU':>7} {'ARI off ground':>14} {'wall s':>7} {'CPU s':>7}"
    )
    for spec in args.tiles.split(","):
        size, _, buffer = spec.partition(":")
        options = ["--tile-size", size] + (["--tile-buffer", buffer] if buffer else []) + args.extra.split()
        tiled, wall, cpu = run(f"t{size}b{buffer or 'auto'}", options)
        s = scores(tiled, whole)
        ari_off = scores(tiled[off_ground], whole[off_ground])["ari"]
        shown = buffer or f"{DEFAULT_BUFFER_FRACTION * float(size):g}"
        print(
            f"{size:>6} {shown:>7} {s['ari']:>7.4f} {s['nmi']:>7.4f} {s['miou']:>7.4f} {ari_off:>14.4f} "
            f"{wall:>7.1f} {cpu:>7.1f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
